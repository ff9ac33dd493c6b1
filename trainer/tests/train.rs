//! Training end to end on a small generated dataset (see `common`): LMP, then TACO-RL from
//! that LMP, and CQL+HER train for a few hundred steps and their losses fall; checkpoints
//! reload into identical networks; runs are deterministic per seed on the CPU; an interrupted
//! run resumes from its latest checkpoint.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

mod common;

use std::path::Path;

use taco_trainer::checkpoint::Checkpoint;
use taco_trainer::config::Algorithm;
use taco_trainer::models::{Lmp, ObsDims};
use taco_trainer::tacorl::TacoRlLearner;
use taco_trainer::train::{self, Quiet, TrainError, resolve_checkpoint};
use tch::nn::VarStore;

/// (first, last) value of `key` over the run's train lines, and whether val lines exist.
fn curve(run: &Path, key: &str) -> (f64, f64, bool) {
    let text = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let train: Vec<f64> = lines
        .iter()
        .filter(|l| l["split"] == "train")
        .map(|l| l[key].as_f64().unwrap_or_else(|| panic!("no {key} in {l}")))
        .collect();
    let val = lines.iter().any(|l| l["split"] == "val");
    (train[0], train[train.len() - 1], val)
}

const DIMS: ObsDims = ObsDims {
    robot_obs: 15,
    scene_obs: 24,
};

#[test]
fn lmp_then_tacorl_learn_from_images() {
    let _serial = common::serial();
    let dir = tempfile::tempdir().unwrap();
    let sets = [
        "lmp.steps=300",
        "run.log_every=20",
        "run.val_every=100",
        "run.checkpoint_every=100",
    ];
    let lmp_cfg = common::config("cpu", &sets);
    let lmp = train::train(
        &common::options(Algorithm::Lmp, lmp_cfg.clone(), dir.path(), "lmp"),
        &mut Quiet,
    )
    .unwrap();
    let (first, last, has_val) = curve(&dir.path().join("lmp"), "loss");
    assert!(
        last < first * 0.5,
        "LMP loss did not fall: {first} → {last}"
    );
    assert!(has_val);
    let (kl0, _, _) = curve(&dir.path().join("lmp"), "kl");
    assert!(kl0.is_finite());
    assert_eq!(lmp.steps, 300);
    assert!(
        lmp.data_wait_fraction < 0.5,
        "the loader was the bottleneck: {}",
        lmp.data_wait_fraction
    );

    // The checkpoint rebuilds the network from its own config and reloads bit-exactly.
    let ck = resolve_checkpoint(&dir.path().join("lmp")).unwrap();
    assert_eq!(ck.meta.step, 300);
    assert_eq!(ck.meta.model, "lmp");
    let obs = ck.meta.observation.as_ref().unwrap();
    assert_eq!(obs.modalities[0].name, "rgb_static");
    assert_eq!(
        (obs.modalities[0].height, obs.modalities[0].width),
        (64, 64)
    );
    assert_eq!(ck.meta.action.as_ref().unwrap().pos_scale_m, 0.04);
    assert_eq!(ck.meta.dataset.as_ref().unwrap().name, "play");
    let cfg = taco_trainer::TrainConfig::from_json(&ck.meta.config).unwrap();
    assert_eq!(cfg, lmp_cfg);
    let mut vs = VarStore::new(tch::Device::Cpu);
    let _ = Lmp::new(&vs.root(), &cfg, &DIMS);
    ck.load_into(&mut vs).unwrap();
    let saved = tch::Tensor::read_safetensors(&ck.weights).unwrap();
    let vars = vs.variables();
    for (name, t) in &saved {
        assert!(vars[name].equal(t), "{name} differs after reload");
    }

    // TACO-RL starts from it: the actor is the prior, the encoders are copies.
    let mut init = TacoRlLearner::new(&cfg, &DIMS, tch::Device::Cpu);
    init.init_from_lmp(&vs).unwrap();
    let tv = init.vs.variables();
    for (name, t) in &vars {
        if let Some(rest) = name.strip_prefix("plan_proposal.") {
            assert!(
                tv[&format!("actor.plan_proposal.{rest}")].equal(t),
                "{name}"
            );
        }
        if let Some(rest) = name.strip_prefix("perceptual.") {
            assert!(tv[&format!("actor.perceptual.{rest}")].equal(t), "{name}");
            assert!(tv[name].equal(t), "{name}");
        }
        if let Some(rest) = name.strip_prefix("goal_encoder.") {
            assert!(
                tv[&format!("target_q1.goal_encoder.{rest}")].equal(t),
                "{name}"
            );
        }
    }

    let rl_cfg = common::config(
        "cpu",
        &[
            "rl.steps=240",
            "rl.bc_epochs=0.3",
            "run.log_every=20",
            "run.val_every=120",
            "run.checkpoint_every=120",
        ],
    );
    let mut opts = common::options(Algorithm::Tacorl, rl_cfg, dir.path(), "tacorl");
    opts.lmp = Some(dir.path().join("lmp"));
    let rl = train::train(&opts, &mut Quiet).unwrap();
    assert_eq!(rl.steps, 240);
    let run = dir.path().join("tacorl");
    let (b0, b1, has_val) = curve(&run, "q1_bellman");
    assert!(b1 < b0, "TACO-RL Bellman error did not fall: {b0} → {b1}");
    assert!(has_val);
    let (d0, d1, _) = curve(&run, "decoder_nll");
    assert!(d1 < d0 + 0.5, "decoder fine-tuning diverged: {d0} → {d1}");
    // The behaviour-cloning warm start ended and the actor then maximised Q.
    let (bc0, bc1, _) = curve(&run, "bc");
    assert!(bc0 > 0.5 && bc1 == 0.0, "bc {bc0} → {bc1}");
    // About 27 % of goals are positives (0.9 × 0.3).
    let (p0, _, _) = curve(&run, "positives");
    assert!((0.0..=0.7).contains(&p0));
    let tck = resolve_checkpoint(&run).unwrap();
    assert_eq!(tck.meta.model, "tacorl");
    assert!(
        tck.meta
            .init_from
            .as_deref()
            .unwrap()
            .ends_with("lmp-00000300.json")
    );
}

#[test]
fn cql_her_learns_from_state() {
    let _serial = common::serial();
    let dir = tempfile::tempdir().unwrap();
    let cfg = common::config(
        "state",
        &[
            "cql_her.steps=300",
            "rl.bc_epochs=0.2",
            "run.log_every=20",
            "run.val_every=150",
        ],
    );
    let report = train::train(
        &common::options(Algorithm::CqlHer, cfg, dir.path(), "cql"),
        &mut Quiet,
    )
    .unwrap();
    assert_eq!(report.steps, 300);
    let (b0, b1, _) = curve(&dir.path().join("cql"), "q1_bellman");
    assert!(b1 < b0, "CQL+HER Bellman error did not fall: {b0} → {b1}");
    let (a0, a1, _) = curve(&dir.path().join("cql"), "alpha");
    assert!(
        a0 > 0.0 && a1 > 0.0 && a1 != a0,
        "entropy temperature not tuned: {a0} → {a1}"
    );
}

fn weights(ck: &Checkpoint) -> Vec<(String, tch::Tensor)> {
    let mut w = tch::Tensor::read_safetensors(&ck.weights).unwrap();
    w.sort_by(|a, b| a.0.cmp(&b.0));
    w
}

#[test]
fn runs_are_deterministic_and_resume() {
    let _serial = common::serial();
    let dir = tempfile::tempdir().unwrap();
    let cfg = common::config(
        "state",
        &[
            "run.checkpoint_every=20",
            "run.log_every=10",
            "run.val_every=20",
            "seed=5",
        ],
    );
    let opts = |name: &str, steps: u64| {
        let mut o = common::options(Algorithm::Lmp, cfg.clone(), dir.path(), name);
        o.steps = Some(steps);
        o
    };
    let a = train::train(&opts("a", 60), &mut Quiet).unwrap();
    let b = train::train(&opts("b", 60), &mut Quiet).unwrap();
    let (wa, wb) = (weights(&a.checkpoint), weights(&b.checkpoint));
    assert_eq!(wa.len(), wb.len());
    for ((na, ta), (_, tb)) in wa.iter().zip(&wb) {
        assert!(
            ta.equal(tb),
            "{na} differs between two runs with the same seed"
        );
    }

    // Interrupted after the checkpoint at 40, then run again to 60: it resumes from 40
    // with the optimizer state, and the metrics continue without duplicates.
    let first = train::train(&opts("c", 40), &mut Quiet).unwrap();
    assert_eq!(first.resumed_from, None);
    let resumed = train::train(&opts("c", 60), &mut Quiet).unwrap();
    assert_eq!(resumed.resumed_from, Some(40));
    assert_eq!(resumed.steps, 60);
    let text = std::fs::read_to_string(dir.path().join("c/metrics.jsonl")).unwrap();
    let steps: Vec<u64> = text
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|l| l["split"] == "train")
        .map(|l| l["step"].as_u64().unwrap())
        .collect();
    assert_eq!(steps, vec![10, 20, 30, 40, 50, 60]);
    let state = tch::Tensor::read_safetensors(resumed.checkpoint.optim_path()).unwrap();
    let adam_steps = state
        .iter()
        .find(|(n, _)| n == "lmp.steps")
        .unwrap()
        .1
        .int64_value(&[0]);
    assert_eq!(adam_steps, 60, "Adam's step count did not carry over");

    // Resuming with another config is refused rather than mixing two runs.
    let mut other = opts("c", 80);
    other.config.lmp.lr *= 2.0;
    assert!(matches!(
        train::train(&other, &mut Quiet),
        Err(TrainError::ConfigChanged { .. })
    ));

    // TACO-RL without an LMP says what it needs.
    let err = train::train(
        &common::options(Algorithm::Tacorl, cfg.clone(), dir.path(), "t"),
        &mut Quiet,
    )
    .unwrap_err();
    assert!(err.to_string().contains("--lmp"), "{err}");
}

#[test]
fn accumulated_updates_take_every_micro_batch() {
    let _serial = common::serial();
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, accumulate: usize| {
        let cfg = common::config(
            "state",
            &[
                "run.log_every=10",
                "run.val_every=10",
                &format!("data.accumulate_batches={accumulate}"),
            ],
        );
        let mut o = common::options(Algorithm::Lmp, cfg, dir.path(), name);
        o.steps = Some(10);
        let report = train::train(&o, &mut Quiet).unwrap();
        let state = tch::Tensor::read_safetensors(report.checkpoint.optim_path()).unwrap();
        let adam_steps = state
            .iter()
            .find(|(n, _)| n == "lmp.steps")
            .unwrap()
            .1
            .int64_value(&[0]);
        (curve(&dir.path().join(name), "epoch").1, adam_steps)
    };
    let (epoch1, steps1) = run("one", 1);
    let (epoch3, steps3) = run("three", 3);
    // One optimizer step per update either way; three micro-batches' samples per update.
    assert_eq!((steps1, steps3), (10, 10));
    assert!(
        epoch1 > 0.0 && (epoch3 / epoch1 - 3.0).abs() < 1e-9,
        "{epoch1} vs {epoch3}"
    );
}

/// A judge whose verdict is fixed per step: it favours step 40 of 120.
struct Favour40(Vec<u64>);

impl taco_trainer::select::Judge for Favour40 {
    fn describe(&self) -> String {
        "test judge favouring step 40".into()
    }
    fn judge(
        &mut self,
        ck: &Checkpoint,
    ) -> Result<taco_trainer::select::Judgement, taco_trainer::select::JudgeError> {
        self.0.push(ck.meta.step);
        Ok(taco_trainer::select::Judgement {
            score: if ck.meta.step == 40 { 0.9 } else { 0.1 },
            rollouts: 7,
            details: serde_json::json!({"step": ck.meta.step}),
        })
    }
}

/// Checkpoint selection: every `select.every_steps` the checkpoint is judged and its score
/// logged; the best survives pruning, is named `selected`, says so in its JSON and is what a
/// run folder resolves to; a resumed run continues from `latest`, not from the selected one.
#[test]
fn the_best_judged_checkpoint_is_kept_selected_and_served() {
    let _serial = common::serial();
    let dir = tempfile::tempdir().unwrap();
    let sets = [
        "lmp.steps=120",
        "run.log_every=20",
        "run.val_every=40",
        "run.checkpoint_every=20",
        "run.keep_checkpoints=1",
        "select.every_steps=40",
        "select.keep_best=1",
    ];
    let cfg = common::config("state", &sets);
    let opts = common::options(Algorithm::Lmp, cfg, dir.path(), "lmp");
    let mut judge = Favour40(Vec::new());
    let report = train::train_judged(&opts, &mut Quiet, Some(&mut judge)).unwrap();
    assert_eq!(judge.0, vec![40, 80, 120]);
    assert_eq!(report.selected.as_deref(), Some("lmp-00000040"));
    let ck_dir = dir.path().join("lmp/checkpoints");
    // Pruning kept the newest and the best only.
    let mut ids: Vec<String> = std::fs::read_dir(&ck_dir)
        .unwrap()
        .filter_map(|e| e.unwrap().file_name().into_string().ok())
        .filter_map(|n| n.strip_suffix(".safetensors").map(str::to_owned))
        .filter(|n| !n.ends_with(".optim"))
        .collect();
    ids.sort();
    assert_eq!(
        ids,
        vec!["lmp-00000040".to_owned(), "lmp-00000120".to_owned()]
    );
    let served = resolve_checkpoint(&dir.path().join("lmp")).unwrap();
    assert_eq!(served.meta.id, "lmp-00000040");
    let how = served.meta.selection.as_ref().unwrap();
    assert_eq!(how["by"], "test judge favouring step 40");
    assert_eq!(how["of_judged"], 3);
    assert_eq!(train::latest_checkpoint(&ck_dir).unwrap().meta.step, 120);
    let sel = taco_trainer::select::Selection::read(&ck_dir)
        .unwrap()
        .unwrap();
    assert_eq!(sel.selected.as_ref().unwrap().score, 0.9);
    let logged = std::fs::read_to_string(dir.path().join("lmp/metrics.jsonl")).unwrap();
    let scores: Vec<f64> = logged
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|l| l["split"] == "select")
        .map(|l| l["success"].as_f64().unwrap())
        .collect();
    assert_eq!(scores, vec![0.9, 0.1, 0.1]);

    // Longer: resumes from step 120 (latest), judges on, keeps the selection.
    let mut more = opts.clone();
    more.steps = Some(160);
    let mut judge = Favour40(Vec::new());
    let report = train::train_judged(&more, &mut Quiet, Some(&mut judge)).unwrap();
    assert_eq!(report.resumed_from, Some(120));
    assert_eq!(judge.0, vec![160]);
    assert_eq!(report.selected.as_deref(), Some("lmp-00000040"));
}
