//! Proves the libtorch setup end to end: build a tiny network, train it, save a safetensors
//! checkpoint, reload it into a fresh network and get bit-identical weights and outputs.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use tch::Device;
use tch::nn::{self, Module};

use taco_trainer::{Checkpoint, CheckpointMeta, smoke};

#[test]
fn train_save_reload_round_trips() {
    tch::set_num_threads(1);
    let dir = tempfile::tempdir().unwrap();
    let mut losses = Vec::new();
    let report = smoke::run(200, dir.path(), |_, loss| losses.push(loss)).unwrap();

    assert_eq!(losses.len(), 200);
    assert!(
        report.last_loss < report.first_loss * 0.1,
        "training did not learn: loss {} -> {}",
        report.first_loss,
        report.last_loss
    );
    assert!(report.checkpoint.weights.exists());
    assert_eq!(report.variables, 4);
    assert!(report.reload_identical);

    // Independently of the smoke run's own check: a fresh network differs before loading and
    // matches after.
    let reopened = Checkpoint::open(dir.path(), &report.checkpoint.meta.id).unwrap();
    assert_eq!(reopened.meta, report.checkpoint.meta);
    let mut vs = nn::VarStore::new(Device::Cpu);
    let fresh = smoke::network(&vs.root());
    // An input well inside the training distribution (x ~ N(0, 1)); the target is sum(x) = 1.
    let x = tch::Tensor::from_slice(&[0.5f32, -0.25, 0.25, 0.5]).view([1, 4]);
    let before = fresh.forward(&x).double_value(&[0, 0]);
    reopened.load_into(&mut vs).unwrap();
    let after = fresh.forward(&x).double_value(&[0, 0]);
    assert_ne!(before, after);
    assert!(
        (after - 1.0).abs() < 0.3,
        "reloaded network predicts {after}, expected about 1"
    );
}

#[test]
fn load_refuses_a_network_of_another_shape() {
    let dir = tempfile::tempdir().unwrap();
    let vs = nn::VarStore::new(Device::Cpu);
    let _ = smoke::network(&vs.root());
    let meta = CheckpointMeta {
        id: "shape".into(),
        model: "smoke".into(),
        step: 0,
        config: serde_json::Value::Null,
        metrics: serde_json::Value::Null,
        saved_ns: 0,
        dataset: None,
        observation: None,
        action: None,
        init_from: None,
        selection: None,
    };
    let ckpt = Checkpoint::save(dir.path(), &vs, meta).unwrap();
    let mut other = nn::VarStore::new(Device::Cpu);
    let _ = nn::linear(other.root() / "l1", 4, 8, Default::default());
    assert!(ckpt.load_into(&mut other).is_err());
}

#[test]
fn bad_ids_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    for id in ["", "../up", "a/b", ".hidden"] {
        assert!(Checkpoint::open(dir.path(), id).is_err(), "{id:?} accepted");
    }
}
