//! `taco bench train`: samples/s of one LMP and one TACO-RL update (past the BC warm start,
//! so the actor maximises Q through both critics) for the `cpu` and `paper` presets, against
//! the same networks and update written in PyTorch (`bench/train_torch.py`, run with the full
//! torch wheel of `make bench-setup`) at the same batch size and thread count, in the same run.
//! Both sides time the update on a batch already in memory; taco's update is then timed again
//! fed by its prefetching loader from the memory-mapped cache, reporting how long it waited.
//! For the cpu preset, the same samples are also timed as one update accumulated over
//! micro-batches (`data.accumulate_batches`), against the one-batch update of the same run.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context as _, ensure};
use serde_json::{Value, json};
use taco_trainer::cache::Cache;
use taco_trainer::config::{Algorithm, TrainConfig};
use taco_trainer::knn::KnnSpec;
use taco_trainer::learner::build_learner;
use taco_trainer::loader::{BatchBuilder, BatchKind, FinishOn, Loader};
use taco_trainer::models::ObsDims;

use super::Case;

/// The benchmark interpreter (`make bench-setup` installs it).
fn python() -> anyhow::Result<PathBuf> {
    let p = PathBuf::from(".venv-bench/bin/python");
    ensure!(
        p.is_file(),
        "{} is missing: run `make bench-setup` (installs the full torch 2.13 wheel for the PyTorch baseline)",
        p.display()
    );
    Ok(p)
}

fn dataset(dir: &Path, scale: f64) -> anyhow::Result<PathBuf> {
    let args = taco_sim::generate::GenerateArgs {
        minutes: (2.0 * scale).max(1.0),
        seed: 11,
        out: dir.to_owned(),
        dataset: "bench".into(),
        robot: "r1".into(),
        start_unix_s: Some(1_797_206_400),
        episode_s: vec![30.0, 45.0],
    };
    taco_sim::generate::generate(&args, |_, _| {}).context("generating play")?;
    let layout = taco_dataset::DatasetLayout::new(dir, "bench")?;
    let config = taco_collector::derive::DeriveConfig {
        resize: [
            ("static".to_owned(), (128, 128)),
            ("gripper".to_owned(), (84, 84)),
        ]
        .into(),
        ..Default::default()
    };
    taco_collector::derive::derive_dataset(&layout, &config, |_, _, _| {}).context("deriving")?;
    Ok(layout.derived_dir(15))
}

struct Measured {
    update_samples_per_s: f64,
    /// The same samples as `accumulate` micro-batches per update.
    accumulated_samples_per_s: Option<f64>,
    loader_samples_per_s: f64,
    wait_fraction: f64,
    torch: Value,
}

fn measure(
    derived: &Path,
    cache_root: &Path,
    preset: &str,
    algorithm: Algorithm,
    steps: usize,
    threads: i32,
    accumulate: Option<usize>,
) -> anyhow::Result<Measured> {
    let cfg = TrainConfig::preset(preset)?;
    let mut cache = Cache::build_or_open(derived, cache_root, &cfg, |_, _| {})?;
    let episodes: Vec<usize> = (0..cache.meta.episodes.len()).collect();
    let cpu = taco_trainer::select_device(taco_trainer::DevicePreference::Cpu)?;
    let (kind, knn) = match algorithm {
        Algorithm::Lmp => (BatchKind::Windows, None),
        _ => (
            BatchKind::WindowsWithGoals,
            Some(cache.knn(&KnnSpec::of(&cfg.rl), "all", &episodes, cpu, |_, _| {})?),
        ),
    };
    let dims = ObsDims {
        robot_obs: cache.dim("robot_obs"),
        scene_obs: cache.dim("scene_obs"),
    };
    taco_trainer::device::manual_seed(0);
    let mut learner = build_learner(algorithm, &cfg, &dims, cpu);
    let mut builder = BatchBuilder::new(&cache, &cfg, kind, &episodes, knn.as_ref(), 1)?;
    // The update on a batch in memory (augmented, as in training).
    let batch = builder.next_batch();
    // Past the behaviour-cloning epochs: the full Q-maximising update.
    let epoch = 1e9;
    for _ in 0..2 {
        learner.step(std::slice::from_ref(&batch), epoch);
    }
    let b = batch.size as f64;
    let micro = accumulate.map(|n| batch.chunks(n));
    if let Some(micro) = &micro {
        ensure!(
            micro.iter().map(|m| m.size).sum::<usize>() == batch.size,
            "the batch does not split into equal micro-batches"
        );
        learner.step(micro, epoch);
    }
    let cfg_path = cache_root.join(format!("{preset}.json"));
    std::fs::write(&cfg_path, serde_json::to_vec(&cfg.to_json())?)?;
    // Alternating rounds, best of each side: this VM's speed drifts by ±15 % over a minute.
    let (mut update_sps, mut torch_best): (f64, Option<Value>) = (0.0, None);
    let mut accumulated_sps: Option<f64> = None;
    for _ in 0..ROUNDS {
        let t = Instant::now();
        for _ in 0..steps {
            learner.step(std::slice::from_ref(&batch), epoch);
        }
        update_sps = update_sps.max(steps as f64 * b / t.elapsed().as_secs_f64());
        if let Some(micro) = &micro {
            let t = Instant::now();
            for _ in 0..steps {
                learner.step(micro, epoch);
            }
            let sps = steps as f64 * b / t.elapsed().as_secs_f64();
            accumulated_sps = Some(accumulated_sps.map_or(sps, |best| best.max(sps)));
        }
        let torch = run_torch(&cfg_path, algorithm, steps, threads, &dims)?;
        let sps = |v: &Option<Value>| {
            v.as_ref()
                .and_then(|v| v["samples_per_s"].as_f64())
                .unwrap_or(0.0)
        };
        if torch["samples_per_s"].as_f64().unwrap_or(0.0) > sps(&torch_best) {
            torch_best = Some(torch);
        }
    }

    let mut loader = Loader::spawn(
        builder,
        cfg.data.prefetch,
        FinishOn::for_training(cpu, threads),
    );
    let _ = loader.recv();
    let waited0 = loader.waited;
    let t = Instant::now();
    for _ in 0..steps {
        let batch = loader.recv().context("loader stopped")?.finish(cpu);
        learner.step(std::slice::from_ref(&batch), epoch);
    }
    let loader_s = t.elapsed().as_secs_f64();
    ensure!(
        taco_trainer::device::threads() == threads,
        "the loader changed the trainer's thread count"
    );
    let waited = (loader.waited - waited0).as_secs_f64();
    drop(loader);
    let torch = torch_best.context("no PyTorch round ran")?;
    Ok(Measured {
        update_samples_per_s: update_sps,
        accumulated_samples_per_s: accumulated_sps,
        loader_samples_per_s: steps as f64 * b / loader_s,
        wait_fraction: waited / loader_s,
        torch,
    })
}

/// Micro-batches of the accumulated cases: the cpu preset's 32 as 4 × 8.
const ACCUMULATE: usize = 4;

/// One benchmarked (preset, algorithm) and the names of its cases.
struct Planned {
    preset: &'static str,
    algorithm: Algorithm,
    /// Timed updates per round at scale 1.
    steps: f64,
    name: &'static str,
    fed: &'static str,
    /// Micro-batches and the case name of the accumulated update, where timed.
    accumulated: Option<(usize, &'static str)>,
}

/// Rounds of (taco, PyTorch) per case.
const ROUNDS: usize = 3;

/// One run of the PyTorch twin; its JSON line.
fn run_torch(
    cfg_path: &Path,
    algorithm: Algorithm,
    steps: usize,
    threads: i32,
    dims: &ObsDims,
) -> anyhow::Result<Value> {
    let out = std::process::Command::new(python()?)
        .arg("bench/train_torch.py")
        .arg("--config")
        .arg(cfg_path)
        .args([
            "--algorithm",
            algorithm.name(),
            "--steps",
            &steps.to_string(),
            "--threads",
            &threads.to_string(),
        ])
        .args([
            "--robot-obs",
            &dims.robot_obs.to_string(),
            "--scene-obs",
            &dims.scene_obs.to_string(),
        ])
        .output()
        .context("running bench/train_torch.py")?;
    ensure!(
        out.status.success(),
        "bench/train_torch.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).context("bench/train_torch.py printed no JSON")
}

pub fn cases(scale: f64) -> anyhow::Result<(Value, Vec<Case>)> {
    let py = python()?;
    let dir = tempfile::tempdir()?;
    let derived = dataset(dir.path(), scale)?;
    let threads = taco_trainer::device::threads();
    let mut cases = Vec::new();
    let mut runs = Vec::new();
    let plan = [
        Planned {
            preset: "cpu",
            algorithm: Algorithm::Lmp,
            steps: 30.0,
            name: "LMP update, cpu preset",
            fed: "LMP update, cpu preset, fed by the loader",
            accumulated: Some((
                ACCUMULATE,
                "LMP update, cpu preset, as 4 micro-batches of 8",
            )),
        },
        Planned {
            preset: "cpu",
            algorithm: Algorithm::Tacorl,
            steps: 20.0,
            name: "TACO-RL update, cpu preset",
            fed: "TACO-RL update, cpu preset, fed by the loader",
            accumulated: Some((
                ACCUMULATE,
                "TACO-RL update, cpu preset, as 4 micro-batches of 8",
            )),
        },
        Planned {
            preset: "paper",
            algorithm: Algorithm::Lmp,
            steps: 3.0,
            name: "LMP update, paper preset",
            fed: "LMP update, paper preset, fed by the loader",
            accumulated: None,
        },
        Planned {
            preset: "paper",
            algorithm: Algorithm::Tacorl,
            steps: 3.0,
            name: "TACO-RL update, paper preset",
            fed: "TACO-RL update, paper preset, fed by the loader",
            accumulated: None,
        },
    ];
    for p in plan {
        let (preset, algorithm) = (p.preset, p.algorithm);
        let steps = ((p.steps * scale).round() as usize).max(2);
        let t = Instant::now();
        let m = measure(
            &derived,
            dir.path(),
            preset,
            algorithm,
            steps,
            threads,
            p.accumulated.map(|a| a.0),
        )
        .with_context(|| format!("{preset} {}", algorithm.name()))?;
        let torch_sps = m.torch["samples_per_s"].as_f64().unwrap_or(f64::NAN);
        cases.push(Case {
            name: p.name,
            unit: "samples/s",
            taco: m.update_samples_per_s,
            baseline_name: "PyTorch, same networks and update",
            baseline: torch_sps,
            lower_is_better: false,
        });
        cases.push(Case {
            name: p.fed,
            unit: "samples/s",
            taco: m.loader_samples_per_s,
            baseline_name: "the same update on a batch in memory",
            baseline: m.update_samples_per_s,
            lower_is_better: false,
        });
        if let (Some((_, name)), Some(sps)) = (p.accumulated, m.accumulated_samples_per_s) {
            cases.push(Case {
                name,
                unit: "samples/s",
                taco: sps,
                baseline_name: "the same samples as one batch",
                baseline: m.update_samples_per_s,
                lower_is_better: false,
            });
        }
        runs.push(json!({
            "preset": preset, "algorithm": algorithm.name(), "steps": steps,
            "taco_update_samples_per_s": m.update_samples_per_s,
            "taco_with_loader_samples_per_s": m.loader_samples_per_s,
            "loader_wait_fraction": m.wait_fraction,
            "accumulate_batches": p.accumulated.map(|a| a.0),
            "taco_accumulated_samples_per_s": m.accumulated_samples_per_s,
            "pytorch": m.torch,
            "speedup_vs_pytorch": m.update_samples_per_s / torch_sps,
            "wall_s": t.elapsed().as_secs_f64(),
        }));
        std::thread::sleep(Duration::from_millis(200));
    }
    Ok((
        json!({ "threads": threads, "python": py.display().to_string(), "runs": runs }),
        cases,
    ))
}
