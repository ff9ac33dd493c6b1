//! The acting networks are the learner's: for each algorithm, every variable a
//! [`PolicyNet`] reads is one its learner trains, with the same shape, and a checkpoint's
//! weights load into it strictly.

#![allow(clippy::unwrap_used)] // a test fails loudly

use std::collections::BTreeSet;

use taco_trainer::config::{Algorithm, TrainConfig};
use taco_trainer::learner::build_learner;
use taco_trainer::models::ObsDims;
use taco_trainer::policy::PolicyNet;
use tch::Device;
use tch::nn::VarStore;

#[test]
fn each_algorithm_acts_with_the_networks_its_learner_trains() {
    let cfg = TrainConfig::resolve(
        "cpu",
        None,
        &[
            "data.modalities=[\"rgb_static\",\"rgb:gripper\",\"robot_obs\"]".into(),
            "data.images.\"rgb:gripper\"={height=48, width=48, shift_pad=2}".into(),
        ],
    )
    .unwrap();
    let dims = ObsDims {
        robot_obs: 15,
        scene_obs: 0,
    };
    for (algorithm, modules) in [
        (
            Algorithm::Lmp,
            vec![
                "action_decoder",
                "goal_encoder",
                "perceptual",
                "plan_proposal",
                "plan_recognition",
            ],
        ),
        (
            Algorithm::Tacorl,
            vec!["action_decoder", "actor", "perceptual"],
        ),
        (Algorithm::CqlHer, vec!["actor"]),
    ] {
        let learner = build_learner(algorithm, &cfg, &dims, Device::Cpu);
        let trained = learner.var_store().variables();
        let vs = VarStore::new(Device::Cpu);
        let net = PolicyNet::new(algorithm, &vs.root(), &cfg, &dims);
        let read = vs.variables();
        assert!(!read.is_empty());
        for (name, t) in &read {
            let Some(w) = trained.get(name) else {
                panic!("{algorithm:?}: the policy reads {name}, which the learner does not train");
            };
            assert_eq!(t.size(), w.size(), "{algorithm:?}: {name}");
        }
        let tops: BTreeSet<&str> = read.keys().map(|n| n.split('.').next().unwrap()).collect();
        assert_eq!(
            tops.into_iter().collect::<Vec<_>>(),
            modules,
            "{algorithm:?}"
        );
        assert!(
            read.keys().any(|n| n.contains("rgb:gripper.conv1")),
            "{algorithm:?}"
        );
        assert_eq!(net.is_flat(), algorithm == Algorithm::CqlHer);
        // The learner's weights load into it (what a served checkpoint does).
        let mut served = vs;
        served.copy(learner.var_store()).unwrap();
    }
}
