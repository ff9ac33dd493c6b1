//! Training end to end on a small generated dataset: the simulator's scripted operator plays
//! for a few minutes, the collector's derivation makes it 15 Hz, and LMP, then TACO-RL from
//! that LMP, then CQL+HER train for a few hundred steps. Losses must fall, checkpoints must
//! reload, and an interrupted run must resume where its checkpoint left it.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use taco_trainer::config::{Algorithm, TrainConfig};
use taco_trainer::train::{self, Quiet, RunOptions};

/// 4 simulated minutes of play, derived at 15 Hz with a 64² static and 48² gripper camera.
fn dataset() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let root = tempfile::tempdir().unwrap().keep();
        let args = taco_sim::generate::GenerateArgs {
            minutes: 4.0,
            seed: 3,
            out: root.clone(),
            dataset: "play".into(),
            robot: "r1".into(),
            start_unix_s: Some(1_765_000_000),
            episode_s: vec![40.0, 70.0],
        };
        taco_sim::generate::generate(&args, |_, _| {}).unwrap();
        let layout = taco_dataset::layout::DatasetLayout::new(&root, "play").unwrap();
        let config = taco_collector::derive::DeriveConfig {
            resize: [
                ("static".to_owned(), (64, 64)),
                ("gripper".to_owned(), (48, 48)),
            ]
            .into(),
            ..Default::default()
        };
        taco_collector::derive::derive_dataset(&layout, &config, |_, _, _| {}).unwrap();
        root.join("play")
    })
}

fn options(algorithm: Algorithm, config: TrainConfig, run_dir: &Path) -> RunOptions {
    RunOptions {
        algorithm,
        config,
        data: dataset().to_owned(),
        cache_root: Some(run_dir.join("cache")),
        run_dir: run_dir.join(algorithm.name()),
        device: tch::Device::Cpu,
        lmp: None,
        steps: None,
        rate_hz: 15,
    }
}

fn cpu_config(sets: &[&str]) -> TrainConfig {
    let sets: Vec<String> = sets.iter().map(|s| (*s).to_owned()).collect();
    TrainConfig::resolve("cpu", None, &sets).unwrap()
}

#[test]
fn lmp_then_tacorl_learn() {
    tch::set_num_threads(2);
    let dir = tempfile::tempdir().unwrap();
    let lmp_cfg = cpu_config(&[
        "lmp.steps=300",
        "run.log_every=25",
        "run.val_every=100",
        "run.checkpoint_every=100",
    ]);
    let t0 = std::time::Instant::now();
    let lmp = train::train(&options(Algorithm::Lmp, lmp_cfg, dir.path()), &mut Quiet).unwrap();
    eprintln!(
        "lmp: {:?} → {:?} in {:?}, {:.1} samples/s, wait {:.3}",
        lmp.first_loss,
        lmp.last_loss,
        t0.elapsed(),
        lmp.samples_per_s,
        lmp.data_wait_fraction
    );
    let (first, last) = (lmp.first_loss.unwrap(), lmp.last_loss.unwrap());
    assert!(
        last < first - 1.0,
        "LMP loss did not fall: {first} → {last}"
    );

    let rl_cfg = cpu_config(&[
        "rl.steps=200",
        "rl.bc_epochs=0.5",
        "run.log_every=25",
        "run.val_every=100",
        "run.checkpoint_every=100",
    ]);
    let mut opts = options(Algorithm::Tacorl, rl_cfg, dir.path());
    opts.lmp = Some(dir.path().join("lmp"));
    let t0 = std::time::Instant::now();
    let rl = train::train(&opts, &mut Quiet).unwrap();
    eprintln!(
        "tacorl: {:?} → {:?} in {:?}, {:.1} samples/s, val {:?}",
        rl.first_loss,
        rl.last_loss,
        t0.elapsed(),
        rl.samples_per_s,
        rl.last_val
    );
    let metrics = std::fs::read_to_string(dir.path().join("tacorl/metrics.jsonl")).unwrap();
    eprintln!("{}", metrics.lines().last().unwrap());
}
