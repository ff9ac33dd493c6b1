//! The learning stage: brief LMP and TACO-RL training on the demo's episodes.

#[cfg(feature = "torch")]
use anyhow::{Context as _, ensure};

#[cfg(feature = "torch")]
use super::{DEMO_DATASET, bar};
#[cfg(feature = "torch")]
use crate::in_process::StepsBar;

/// `taco train lmp`, then `taco train tacorl` from it, briefly (the `state` preset) on the
/// demo's recordings.
#[cfg(feature = "torch")]
pub(super) fn train_stage(out: &std::path::Path) -> anyhow::Result<Vec<String>> {
    use taco_trainer::config::{Algorithm, TrainConfig};
    use taco_trainer::train::{self, RunOptions};
    let runs = out.join("runs");
    let device = taco_trainer::select_device(taco_trainer::DevicePreference::Cpu)?;
    let sets = [
        "run.log_every=20",
        "run.val_every=100",
        "run.checkpoint_every=100",
    ]
    .map(str::to_owned);
    let mut lines = Vec::new();
    for (algorithm, name, steps) in [
        (Algorithm::Lmp, "demo-lmp", 300),
        (Algorithm::Tacorl, "demo-tacorl", 200),
    ] {
        // Each demo trains afresh on what the dataset now holds.
        let run_dir = runs.join(name);
        let _ = std::fs::remove_dir_all(&run_dir);
        let opts = RunOptions {
            algorithm,
            config: TrainConfig::resolve("state", None, &sets)?,
            data: out.join("data").join(DEMO_DATASET),
            cache_root: Some(out.join("cache")),
            run_dir: run_dir.clone(),
            device,
            lmp: (algorithm == Algorithm::Tacorl).then(|| runs.join("demo-lmp")),
            steps: Some(steps),
            rate_hz: 15,
        };
        let mut pb = StepsBar(bar(steps, algorithm.name()));
        let report = train::train(&opts, &mut pb)
            .with_context(|| format!("training {}", algorithm.name()))?;
        pb.0.finish_and_clear();
        let (first, last) = (
            report.first_loss.unwrap_or(f64::NAN),
            report.last_loss.unwrap_or(f64::NAN),
        );
        if algorithm == Algorithm::Lmp {
            ensure!(
                last < first,
                "LMP did not learn on the demo data: loss {first:.3} -> {last:.3}"
            );
        }
        lines.push(format!(
            "{:<7} {} steps, {} {first:.3} -> {last:.3}, {:.0} samples/s, {:.1}% waiting for data; {}",
            algorithm.name(),
            report.steps,
            taco_trainer::learner::main_loss(algorithm),
            report.samples_per_s,
            100.0 * report.data_wait_fraction,
            report.checkpoint.meta_path.display()
        ));
    }
    Ok(lines)
}

#[cfg(not(feature = "torch"))]
pub(super) fn train_stage(_: &std::path::Path) -> anyhow::Result<Vec<String>> {
    Ok(vec!["skipped: built without the `torch` feature".into()])
}
