//! `taco train <lmp|tacorl|cql-her>`: flags → [`taco_trainer::train::RunOptions`], progress
//! bars, and the checkpoint announcements and fetch service on Zenoh while it runs.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use anyhow::Context as _;
use taco_trainer::checkpoint::Checkpoint;
use taco_trainer::config::{Algorithm, TrainConfig};
use taco_trainer::learner::{Metrics, main_loss};
use taco_trainer::node;
use taco_trainer::train::{self, Observer, RunOptions};

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// lmp, tacorl or cql-her.
    pub algorithm: Algorithm,
    /// A derived dataset: the dataset directory (`<root>/<dataset>`) or its `derived/15hz`.
    #[arg(long)]
    pub data: PathBuf,
    /// paper, cpu or state.
    #[arg(long, default_value = "cpu")]
    pub preset: String,
    /// TOML file overriding any config field.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// `key=value` overrides (TOML values), e.g. `--set lmp.lr=3e-4 --set data.batch_size=16`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Run name: the run lives in `<runs>/<name>` and checkpoints are announced as
    /// `taco/models/<name>/checkpoint`. Default: the algorithm.
    #[arg(long)]
    pub name: Option<String>,
    #[arg(long, default_value = "runs")]
    pub runs: PathBuf,
    /// Where training caches go (default: `<dataset>/cache`).
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// TACO-RL: the LMP run directory or checkpoint JSON to start from.
    #[arg(long)]
    pub lmp: Option<PathBuf>,
    /// auto, cpu, cuda or cuda:N.
    #[arg(long, default_value = "auto")]
    pub device: taco_trainer::DevicePreference,
    #[arg(long)]
    pub seed: Option<u64>,
    /// Optimizer steps (default: the config's).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Rate of the derived dataset.
    #[arg(long, default_value_t = 15)]
    pub rate_hz: u32,
    /// libtorch intra-op threads (default: one per core).
    #[arg(long)]
    pub threads: Option<i32>,
    /// First mirror the dataset from the dataset service into `--data` (`<root>/<dataset>`),
    /// as `taco dataset pull` does: verified, resumable, unchanged files kept.
    #[arg(long)]
    pub pull: bool,
    /// Seconds to wait for each reply of the dataset service (with `--pull`).
    #[arg(long, default_value_t = 10.0)]
    pub pull_timeout_s: f64,
    /// Do not announce or serve checkpoints on Zenoh.
    #[arg(long)]
    pub no_announce: bool,
    #[command(flatten)]
    pub bus: taco_bus::BusArgs,
}

struct Bars {
    stage: indicatif::ProgressBar,
    steps: indicatif::ProgressBar,
    checkpoints: tokio::sync::mpsc::UnboundedSender<Checkpoint>,
    algorithm: Algorithm,
}

impl Observer for Bars {
    fn stage(&mut self, name: &str, done: u64, total: u64) {
        self.stage.set_message(name.to_owned());
        self.stage.set_length(total);
        self.stage.set_position(done);
    }

    fn step(&mut self, step: u64, total: u64, m: &Metrics) {
        self.stage.finish_and_clear();
        self.steps.set_length(total);
        self.steps.set_position(step);
        let loss = main_loss(self.algorithm);
        let value = m
            .get(loss)
            .or_else(|| m.get("q1_loss"))
            .copied()
            .unwrap_or(f64::NAN);
        self.steps.set_message(format!(
            "{loss} {value:.3}, {:.0} samples/s, waits {:.0}%",
            m.get("samples_per_s").copied().unwrap_or(0.0),
            100.0 * m.get("data_wait_fraction").copied().unwrap_or(0.0)
        ));
        tracing::debug!(step, ?m, "train step");
    }

    fn checkpoint(&mut self, c: &Checkpoint) {
        let _ = self.checkpoints.send(c.clone());
    }
}

pub async fn run(args: TrainArgs) -> anyhow::Result<()> {
    if let Some(t) = args.threads {
        taco_trainer::device::set_threads(t);
    }
    let overrides = match &args.config {
        Some(p) => {
            Some(std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?)
        }
        None => None,
    };
    let mut sets = args.sets.clone();
    if let Some(seed) = args.seed {
        sets.push(format!("seed={seed}"));
    }
    let config = TrainConfig::resolve(&args.preset, overrides.as_deref(), &sets)?;
    let device = taco_trainer::select_device(args.device)?;
    let name = args
        .name
        .clone()
        .unwrap_or_else(|| args.algorithm.name().replace('_', "-"));
    taco_proto::validate_id("model", &name)?;
    let run_dir = args.runs.join(&name);
    let opts = RunOptions {
        algorithm: args.algorithm,
        config,
        data: args.data.clone(),
        cache_root: args.cache.clone(),
        run_dir: run_dir.clone(),
        device,
        lmp: args.lmp.clone(),
        steps: args.steps,
        rate_hz: args.rate_hz,
    };

    let bus = if args.no_announce && !args.pull {
        None
    } else {
        Some(crate::open_bus(&args.bus).await?)
    };
    if let (true, Some(bus)) = (args.pull, &bus) {
        let (root, dataset) = match (
            args.data.parent(),
            args.data.file_name().and_then(|n| n.to_str()),
        ) {
            (Some(root), Some(name)) => (root.to_owned(), name.to_owned()),
            _ => anyhow::bail!("--pull needs --data <root>/<dataset>"),
        };
        anyhow::ensure!(
            args.pull_timeout_s.is_finite() && args.pull_timeout_s > 0.0,
            "--pull-timeout-s must be positive"
        );
        let layout = taco_dataset::DatasetLayout::new(&root, &dataset)?;
        let report = crate::pull_into(
            bus,
            &layout,
            std::time::Duration::from_secs_f64(args.pull_timeout_s),
        )
        .await?;
        println!(
            "pulled {dataset}: {} files fetched, {} unchanged ({:.1} MB)",
            report.fetched,
            report.unchanged,
            report.bytes_fetched as f64 / 1e6
        );
    }
    let bus = match bus {
        Some(b) if args.no_announce => {
            b.close().await?;
            None
        }
        other => other,
    };
    let latest: node::Latest = Arc::new(Mutex::new(None));
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<Checkpoint>();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = bus.clone().map(|bus| {
        let (name, dir, latest) = (name.clone(), run_dir.join("checkpoints"), latest.clone());
        tokio::spawn(async move {
            let stop = async {
                let _ = stop_rx.await;
            };
            node::serve(&bus, &name, dir, latest, stop).await
        })
    });
    let announcer = {
        let (bus, name, latest) = (bus.clone(), name.clone(), latest.clone());
        tokio::spawn(async move {
            let mut seq = 0;
            while let Some(ck) = rx.recv().await {
                let Some(bus) = &bus else { continue };
                let ann = tokio::task::spawn_blocking({
                    let (name, ck) = (name.clone(), ck.clone());
                    move || node::announcement(&name, &ck, seq)
                })
                .await;
                seq += 1;
                match ann {
                    Ok(Ok(a)) => {
                        if let Err(e) = node::announce(bus, &a, &latest).await {
                            tracing::warn!(error = %e, "checkpoint not announced");
                        }
                    }
                    Ok(Err(e)) => tracing::warn!(error = %e, "checkpoint not announced"),
                    Err(e) => tracing::warn!(error = %e, "checkpoint not announced"),
                }
            }
        })
    };

    let bars = Bars {
        stage: crate::progress_bar("prepare", "{pos}/{len} {msg}"),
        steps: crate::progress_bar(args.algorithm.name(), "{pos}/{len} {msg} eta {eta}"),
        checkpoints: tx,
        algorithm: args.algorithm,
    };
    // Checkpoint selection by rollouts, when the config asks for it.
    let sel = &opts.config.select;
    let mut judge = if sel.every_steps > 0 {
        let check =
            taco_policy_server::select::RolloutCheck::new(taco_policy_server::select::CheckSpec {
                seed: sel.seed,
                minutes: sel.minutes,
                per_task: sel.per_task,
                parallel: 16,
                rate_hz: args.rate_hz,
            })
            .context("preparing the checkpoint selection's goal set")?;
        println!(
            "checkpoints judged every {} steps by {}",
            sel.every_steps,
            taco_trainer::select::Judge::describe(&check)
        );
        Some(check)
    } else {
        None
    };
    let report = tokio::task::spawn_blocking(move || {
        let mut bars = bars;
        let judge = judge
            .as_mut()
            .map(|j| j as &mut dyn taco_trainer::select::Judge);
        let r = train::train_judged(&opts, &mut bars, judge);
        bars.steps.finish_and_clear();
        bars.stage.finish_and_clear();
        r
    })
    .await
    .context("the training thread failed")??;
    // The sender went with the observer: the announcer drains and ends.
    let _ = announcer.await;
    let _ = stop_tx.send(());
    if let Some(s) = server {
        let _ = s.await;
    }
    if let Some(bus) = bus {
        bus.close().await?;
    }

    let ck = &report.checkpoint;
    if let Some(from) = report.resumed_from {
        println!("resumed from step {from}");
    }
    println!(
        "{} trained to step {} ({:.0} samples/s, {:.1}% waiting for data); {} {:?} → {:?}",
        report.algorithm.name(),
        report.steps,
        report.samples_per_s,
        100.0 * report.data_wait_fraction,
        main_loss(report.algorithm),
        report.first_loss,
        report.last_loss
    );
    if let Some(v) = &report.last_val {
        println!("validation: {}", serde_json::to_string(v)?);
    }
    println!("checkpoint {} ({})", ck.meta.id, ck.meta_path.display());
    if let Some(best) = &report.selected {
        println!(
            "selected by rollouts: {best} (served for this run; see checkpoints/selection.json)"
        );
    }
    println!("metrics {}", run_dir.join("metrics.jsonl").display());
    Ok(())
}
