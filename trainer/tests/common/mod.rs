//! The shared fixture: a few minutes of simulated play, derived at 15 Hz (64² static, 48²
//! gripper camera), made once per test binary.

#![allow(dead_code, clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use taco_trainer::config::{Algorithm, TrainConfig};
use taco_trainer::train::RunOptions;

pub fn dataset() -> &'static Path {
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

/// libtorch's random generator is process-global: tests that train take turns, so that a
/// seeded run sees only its own draws.
pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

pub fn derived() -> PathBuf {
    dataset().join("derived/15hz")
}

pub fn config(preset: &str, sets: &[&str]) -> TrainConfig {
    let sets: Vec<String> = sets.iter().map(|s| (*s).to_owned()).collect();
    TrainConfig::resolve(preset, None, &sets).unwrap()
}

pub fn options(algorithm: Algorithm, config: TrainConfig, dir: &Path, name: &str) -> RunOptions {
    RunOptions {
        algorithm,
        config,
        data: dataset().to_owned(),
        cache_root: Some(dir.join("cache")),
        run_dir: dir.join(name),
        device: tch::Device::Cpu,
        lmp: None,
        steps: None,
        rate_hz: 15,
    }
}
