//! The training loop shared by the three algorithms: open (or build) the cache, split
//! episodes, start the prefetching loader, step the [`Learner`], log JSON-lines metrics,
//! validate, checkpoint, and resume an interrupted run from its latest checkpoint (weights,
//! optimizer moments and step), losing at most one checkpoint interval.
//!
//! ```text
//! <run dir>/config.toml              the resolved config (a rerun must match it to resume)
//!           metrics.jsonl            {"split": "train"|"val", "step", losses…, samples_per_s…}
//!           checkpoints/<algo>-<step>.safetensors | .optim.safetensors | .json
//!           checkpoints/latest       id of the newest complete checkpoint
//! ```

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use tch::nn::VarStore;
use tch::{Device, Tensor};

use crate::cache::{Cache, CacheError};
use crate::checkpoint::{Checkpoint, CheckpointError, CheckpointMeta, DatasetRef};
use crate::config::{Algorithm, ConfigError, TrainConfig};
use crate::knn::KnnSpec;
use crate::learner::{Learner, Metrics, build_learner, main_loss, mean_metrics};
use crate::loader::{Batch, BatchBuilder, FinishOn, Loader, LoaderError, split_episodes};
use crate::models::ObsDims;
use crate::rng::Rng;
use crate::tacorl::TacoRlLearner;

mod spec;

pub use spec::{action_spec, latest_checkpoint, observation_spec_with, resolve_checkpoint};
use spec::{derive_params, observation_spec};

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Cache(#[from] CacheError),
    #[error(transparent)]
    Loader(#[from] LoaderError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "run {run} was started with another config ({reason}); resume with the same settings or use a new --name"
    )]
    ConfigChanged { run: PathBuf, reason: String },
    /// The latest checkpoint's stored config does not read back.
    #[error(
        "run {run} was started with another config ({source}); resume with the same settings or use a new --name"
    )]
    SavedConfig {
        run: PathBuf,
        #[source]
        source: ConfigError,
    },
    #[error("TACO-RL needs a trained LMP: {0}")]
    Lmp(String),
    #[error("TACO-RL needs a trained LMP: {0}")]
    LmpCheckpoint(#[source] CheckpointError),
    #[error("TACO-RL needs a trained LMP: {0}")]
    LmpConfig(#[source] ConfigError),
    #[error("TACO-RL cannot start from this LMP: {0}")]
    LmpWeights(#[from] crate::cql::CopyError),
    #[error("{path}: {source}")]
    OptimState {
        path: PathBuf,
        #[source]
        source: crate::optim::OptimStateError,
    },
    #[error("the loader thread stopped")]
    LoaderStopped,
    #[error(transparent)]
    Select(#[from] crate::select::SelectError),
    #[error("training diverged at step {step}: {metric} is {value}")]
    Diverged {
        step: u64,
        metric: String,
        value: f64,
    },
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> TrainError + '_ {
    move |source| TrainError::Io {
        path: path.to_owned(),
        source,
    }
}

/// What to train, on what, where.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub algorithm: Algorithm,
    pub config: TrainConfig,
    /// A derived directory (`<dataset>/derived/15hz`) or a dataset directory.
    pub data: PathBuf,
    /// Where caches live; default `<derived dir>/../../cache` beside the dataset.
    pub cache_root: Option<PathBuf>,
    pub run_dir: PathBuf,
    pub device: Device,
    /// TACO-RL: an LMP run directory or checkpoint JSON.
    pub lmp: Option<PathBuf>,
    /// Overrides the algorithm's `steps`.
    pub steps: Option<u64>,
    pub rate_hz: u32,
}

/// Callbacks for progress and checkpoints (the CLI draws bars and announces on Zenoh).
pub trait Observer {
    fn stage(&mut self, _name: &str, _done: u64, _total: u64) {}
    fn step(&mut self, _step: u64, _total: u64, _metrics: &Metrics) {}
    fn checkpoint(&mut self, _checkpoint: &Checkpoint) {}
}

/// An observer that does nothing.
#[derive(Debug, Default)]
pub struct Quiet;
impl Observer for Quiet {}

/// What a run did.
#[derive(Debug, Clone)]
pub struct TrainReport {
    pub algorithm: Algorithm,
    pub resumed_from: Option<u64>,
    pub steps: u64,
    pub checkpoint: Checkpoint,
    /// Mean training loss (the algorithm's main one) of the first and last log interval.
    pub first_loss: Option<f64>,
    pub last_loss: Option<f64>,
    pub last_val: Option<Metrics>,
    pub samples_per_s: f64,
    /// Fraction of wall time the update waited for the loader.
    pub data_wait_fraction: f64,
    pub config: TrainConfig,
    /// The best-judged checkpoint, when checkpoints were judged ([`crate::select`]).
    pub selected: Option<String>,
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), TrainError> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes)
        .and_then(|()| std::fs::rename(&tmp, path))
        .map_err(io_err(path))
}

/// Keeps the lines of `metrics.jsonl` up to `step` (a resumed run rewrites what followed).
fn truncate_metrics(path: &Path, step: u64) -> Result<(), TrainError> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(());
    };
    let kept: String = text
        .lines()
        .filter(|l| {
            serde_json::from_str::<serde_json::Value>(l)
                .ok()
                .and_then(|v| v.get("step")?.as_u64())
                .is_some_and(|s| s <= step)
        })
        .map(|l| format!("{l}\n"))
        .collect();
    write_atomic(path, kept.as_bytes())
}

/// Trains to the algorithm's step count, resuming from the run's latest checkpoint.
pub fn train(opts: &RunOptions, observer: &mut dyn Observer) -> Result<TrainReport, TrainError> {
    train_judged(opts, observer, None)
}

/// TACO-RL adopts the architecture and inputs of the LMP it starts from: its checkpoint,
/// with `cfg` changed to match; `None` for the other algorithms.
fn adopt_lmp(
    algorithm: Algorithm,
    lmp: Option<&Path>,
    cfg: &mut TrainConfig,
) -> Result<Option<Checkpoint>, TrainError> {
    Ok(match (algorithm, lmp) {
        (Algorithm::Tacorl, Some(path)) => {
            let ck = resolve_checkpoint(path).map_err(TrainError::LmpCheckpoint)?;
            if ck.meta.model != "lmp" {
                return Err(TrainError::Lmp(format!(
                    "{} is a {} checkpoint",
                    ck.meta_path.display(),
                    ck.meta.model
                )));
            }
            let lmp_cfg = TrainConfig::from_json(&ck.meta.config).map_err(TrainError::LmpConfig)?;
            cfg.model = lmp_cfg.model;
            cfg.data.modalities = lmp_cfg.data.modalities;
            cfg.data.images = lmp_cfg.data.images;
            cfg.data.min_window = lmp_cfg.data.min_window;
            cfg.data.max_window = lmp_cfg.data.max_window;
            cfg.data.action_frame = lmp_cfg.data.action_frame;
            Some(ck)
        }
        (Algorithm::Tacorl, None) => {
            return Err(TrainError::Lmp("pass --lmp <run dir or checkpoint>".into()));
        }
        _ => None,
    })
}

/// The run directory with its config written, and its latest checkpoint (whose config and
/// algorithm must be this run's).
fn open_run(
    run_dir: &Path,
    algorithm: Algorithm,
    cfg: &TrainConfig,
) -> Result<Option<Checkpoint>, TrainError> {
    let ck_dir = run_dir.join("checkpoints");
    std::fs::create_dir_all(&ck_dir).map_err(io_err(&ck_dir))?;
    let config_path = run_dir.join("config.toml");
    let config_text = format!("# algorithm = {}\n{}", algorithm.name(), cfg.to_toml());
    let latest = ck_dir
        .join("latest")
        .is_file()
        .then(|| latest_checkpoint(&ck_dir))
        .transpose()?;
    if let Some(ck) = &latest {
        let saved =
            TrainConfig::from_json(&ck.meta.config).map_err(|source| TrainError::SavedConfig {
                run: run_dir.to_owned(),
                source,
            })?;
        if saved != *cfg || ck.meta.model != algorithm.name() {
            return Err(TrainError::ConfigChanged {
                run: run_dir.to_owned(),
                reason: format!(
                    "latest checkpoint {} is {} with a different config",
                    ck.meta.id, ck.meta.model
                ),
            });
        }
    }
    write_atomic(&config_path, config_text.as_bytes())?;
    Ok(latest)
}

/// The data a run trains on: the cache, the episode split and a kNN table per split.
struct DataPlan {
    cache: Cache,
    train_eps: Vec<usize>,
    val_eps: Vec<usize>,
    knn_train: Option<Tensor>,
    knn_val: Option<Tensor>,
    dims: ObsDims,
}

/// Opens (or builds) the cache and the neighbour tables; a resumed run must find the dataset
/// its latest checkpoint was trained on.
fn plan_data(
    opts: &RunOptions,
    cfg: &TrainConfig,
    latest: Option<&Checkpoint>,
    observer: &mut dyn Observer,
) -> Result<DataPlan, TrainError> {
    let (algorithm, run_dir) = (opts.algorithm, &opts.run_dir);
    let derived = crate::cache::derived_dir(&opts.data, opts.rate_hz)?;
    let cache_root = opts.cache_root.clone().unwrap_or_else(|| {
        derived
            .parent()
            .and_then(Path::parent)
            .map_or_else(|| derived.join("cache"), |d| d.join("cache"))
    });
    let mut cache = Cache::build_or_open(&derived, &cache_root, cfg, |d, t| {
        observer.stage("cache", d, t);
    })?;
    let (train_eps, val_eps) = split_episodes(cache.meta.episodes.len(), cfg.data.val_fraction);
    // One neighbour table per split: training goals come from training frames only.
    let spec = KnnSpec::of(&cfg.rl);
    let mut knn_of = |split: &str, episodes: &[usize]| -> Result<Option<Tensor>, TrainError> {
        if algorithm == Algorithm::Lmp || episodes.is_empty() {
            return Ok(None);
        }
        let stage = format!("knn {split}");
        Ok(Some(cache.knn(
            &spec,
            split,
            episodes,
            opts.device,
            |d, t| {
                observer.stage(&stage, d as u64, t as u64);
            },
        )?))
    };
    let knn_train = knn_of("train", &train_eps)?;
    let knn_val = knn_of("validation", &val_eps)?;
    if let Some(ck) = latest {
        let trained_on = ck.meta.dataset.as_ref().map(|d| d.stats_sha256.as_str());
        if trained_on != Some(cache.meta.stats_sha256.as_str()) {
            return Err(TrainError::ConfigChanged {
                run: run_dir.clone(),
                reason: "the dataset changed since its latest checkpoint (stats.json differs)"
                    .into(),
            });
        }
    }
    let dims = ObsDims {
        robot_obs: cache.dim("robot_obs"),
        scene_obs: cache.dim("scene_obs"),
    };
    Ok(DataPlan {
        cache,
        train_eps,
        val_eps,
        knn_train,
        knn_val,
        dims,
    })
}

/// The learner, from the latest checkpoint (weights and optimizer state) or the LMP it
/// starts from, or fresh; seeded by the step it starts at.
fn build_networks(
    opts: &RunOptions,
    cfg: &TrainConfig,
    dims: &ObsDims,
    latest: Option<&Checkpoint>,
    lmp_checkpoint: Option<&Checkpoint>,
) -> Result<Box<dyn Learner>, TrainError> {
    let algorithm = opts.algorithm;
    let resumed_from = latest.map(|c| c.meta.step);
    tch::manual_seed(seed_for(cfg, resumed_from.unwrap_or(0)));
    let mut learner = build_learner(algorithm, cfg, dims, opts.device);
    if let Some(ck) = latest {
        ck.load_into(learner.var_store_mut())?;
        let state: HashMap<String, Tensor> = Tensor::read_safetensors(ck.optim_path())
            .map_err(|source| CheckpointError::Torch {
                path: ck.optim_path(),
                source,
            })?
            .into_iter()
            .collect();
        for opt in learner.optimizers() {
            opt.load_state(&state)
                .map_err(|source| TrainError::OptimState {
                    path: ck.optim_path(),
                    source,
                })?;
        }
    } else if let Some(lmp) = lmp_checkpoint {
        let mut lmp_vs = VarStore::new(opts.device);
        let _ = crate::models::Lmp::new(&lmp_vs.root(), cfg, dims);
        lmp.load_into(&mut lmp_vs)?;
        let mut concrete = TacoRlLearner::new(cfg, dims, opts.device);
        concrete.init_from_lmp(&lmp_vs)?;
        learner = Box::new(concrete);
    }
    Ok(learner)
}

/// A seed of the run's `stream`-th random stream.
fn seed_for(cfg: &TrainConfig, stream: u64) -> i64 {
    Rng::stream(cfg.seed, stream).next_u64() as i64
}

/// [`train`] with checkpoint selection: with `select.every_steps` > 0 and a `judge`, every
/// checkpoint at a multiple of it (and the last) is judged; the best `select.keep_best` are
/// kept from pruning and the best is named in `checkpoints/selected`. A judge that fails is an
/// error of the run (a score silently missing would select on the others).
pub fn train_judged(
    opts: &RunOptions,
    observer: &mut dyn Observer,
    mut judge: Option<&mut dyn crate::select::Judge>,
) -> Result<TrainReport, TrainError> {
    let mut cfg = opts.config.clone();
    let algorithm = opts.algorithm;

    let lmp_checkpoint = adopt_lmp(algorithm, opts.lmp.as_deref(), &mut cfg)?;
    let total_steps = opts.steps.unwrap_or(match algorithm {
        Algorithm::Lmp => cfg.lmp.steps,
        Algorithm::Tacorl => cfg.rl.steps,
        Algorithm::CqlHer => cfg.cql_her.steps,
    });

    let run_dir = &opts.run_dir;
    let ck_dir = run_dir.join("checkpoints");
    let latest = open_run(run_dir, algorithm, &cfg)?;
    let DataPlan {
        cache,
        train_eps,
        val_eps,
        knn_train,
        knn_val,
        dims,
    } = plan_data(opts, &cfg, latest.as_ref(), observer)?;
    let resumed_from = latest.as_ref().map(|c| c.meta.step);
    let mut learner = build_networks(opts, &cfg, &dims, latest.as_ref(), lmp_checkpoint.as_ref())?;
    let metrics_path = run_dir.join("metrics.jsonl");
    match resumed_from {
        Some(step) => truncate_metrics(&metrics_path, step)?,
        None => {
            let _ = std::fs::remove_file(&metrics_path);
        }
    }
    let mut metrics_file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&metrics_path)
        .map_err(io_err(&metrics_path))?;

    let kind = learner.batch_kind();
    let start_step = resumed_from.unwrap_or(0);
    let builder = BatchBuilder::new(
        &cache,
        &cfg,
        kind,
        &train_eps,
        knn_train.as_ref(),
        seed_for(&cfg, 1_000_000 + start_step) as u64,
    )?;
    let samples_per_pass = builder.samples().max(1) as f64;
    let accumulate = cfg.data.accumulate_batches;
    // Samples per update: every micro-batch of it.
    let batch_size = builder.batch_size() * accumulate;
    // Built once (it copies the kNN table) and reseeded before each pass, so that every
    // validation sees the same batches.
    let val_seed = seed_for(&cfg, 7) as u64;
    let mut val_builder = (!val_eps.is_empty())
        .then(|| BatchBuilder::new(&cache, &cfg, kind, &val_eps, knn_val.as_ref(), val_seed).ok())
        .flatten();
    if let Some(b) = &mut val_builder {
        b.augment = false;
    }
    if val_builder.is_none() {
        tracing::warn!(
            "no validation windows: every held-out episode is too short (or none is held out)"
        );
    }
    let mut loader = Loader::spawn(
        builder,
        cfg.data.prefetch,
        FinishOn::for_training(opts.device, tch::get_num_threads()),
    );

    let dataset = DatasetRef {
        name: cache.meta.dataset.clone(),
        stats_sha256: cache.meta.stats_sha256.clone(),
        rate_hz: cache.meta.rate_hz,
        episodes: cache.meta.episodes.len(),
        frames: cache.meta.frames,
        derive_params: derive_params(&cache),
    };
    let action = action_spec(&cfg, cache.meta.rate_hz, &dataset.derive_params);
    let observation = observation_spec(&cfg, &cache);

    let mut validate = |learner: &dyn Learner| -> Option<Metrics> {
        let b = val_builder.as_mut()?;
        b.reseed(val_seed);
        let list: Vec<Metrics> = (0..cfg.run.val_batches.max(1))
            .map(|_| learner.validate(&b.next_raw().finish(opts.device)))
            .collect();
        Some(mean_metrics(&list))
    };
    let write_line = |file: &mut std::fs::File, split: &str, step: u64, m: &Metrics| {
        let mut line = serde_json::json!({ "split": split, "step": step, "algorithm": algorithm.name(), "time_ns": taco_proto::now_ns() });
        if let Some(obj) = line.as_object_mut() {
            for (k, v) in m {
                obj.insert(k.clone(), serde_json::json!(v));
            }
        }
        let _ = writeln!(file, "{line}");
        let _ = file.flush();
    };

    let save = |learner: &mut dyn Learner,
                step: u64,
                metrics: &Metrics|
     -> Result<Checkpoint, TrainError> {
        let id = format!("{}-{step:08}", algorithm.name().replace('_', "-"));
        let state: Vec<(String, Tensor)> = learner
            .optimizers()
            .iter()
            .flat_map(|o| o.state())
            .collect();
        let meta = CheckpointMeta {
            id: id.clone(),
            model: algorithm.name().into(),
            step,
            config: cfg.to_json(),
            metrics: serde_json::json!(metrics),
            saved_ns: taco_proto::now_ns(),
            dataset: Some(dataset.clone()),
            observation: Some(observation.clone()),
            action: Some(action.clone()),
            init_from: lmp_checkpoint
                .as_ref()
                .map(|c| c.meta_path.display().to_string()),
            selection: None,
        };
        let ck = Checkpoint::save_with_state(&ck_dir, learner.var_store(), &state, meta)?;
        write_atomic(&ck_dir.join("latest"), id.as_bytes())?;
        Ok(ck)
    };
    let select_every = cfg.select.every_steps;
    let mut selection = match (&judge, select_every) {
        (Some(j), n) if n > 0 => {
            Some(crate::select::Selection::read(&ck_dir)?.unwrap_or_else(|| {
                crate::select::Selection::new(j.describe(), n, cfg.select.keep_best)
            }))
        }
        _ => None,
    };

    let mut step = start_step;
    let mut interval: Vec<Metrics> = Vec::new();
    let mut interval_start = Instant::now();
    let mut interval_wait = loader.waited;
    let run_start = Instant::now();
    let run_wait = loader.waited;
    let (mut first_loss, mut last_loss, mut last_val) = (None, None, None);
    let mut last_ck = latest;
    let main = main_loss(algorithm);
    while step < total_steps {
        let batches = (0..accumulate)
            .map(|_| Some(loader.recv()?.finish(opts.device)))
            .collect::<Option<Vec<Batch>>>()
            .ok_or(TrainError::LoaderStopped)?;
        let epoch = step as f64 * batch_size as f64 / samples_per_pass;
        let m = learner.step(&batches, epoch);
        step += 1;
        if let Some((k, v)) = m.iter().find(|(_, v)| !v.is_finite()) {
            return Err(TrainError::Diverged {
                step,
                metric: k.clone(),
                value: *v,
            });
        }
        interval.push(m);
        if step % cfg.run.log_every == 0 || step == total_steps {
            let elapsed = interval_start.elapsed().as_secs_f64().max(1e-9);
            let waited = (loader.waited - interval_wait).as_secs_f64();
            let mut mean = mean_metrics(&interval);
            mean.insert(
                "samples_per_s".into(),
                interval.len() as f64 * batch_size as f64 / elapsed,
            );
            mean.insert("data_wait_fraction".into(), waited / elapsed);
            mean.insert("epoch".into(), epoch);
            if let Some(v) = mean.get(main) {
                first_loss.get_or_insert(*v);
                last_loss = Some(*v);
            }
            write_line(&mut metrics_file, "train", step, &mean);
            observer.step(step, total_steps, &mean);
            interval.clear();
            interval_start = Instant::now();
            interval_wait = loader.waited;
        }
        if (step % cfg.run.val_every == 0 || step == total_steps)
            && let Some(v) = validate(learner.as_ref())
        {
            write_line(&mut metrics_file, "val", step, &v);
            last_val = Some(v);
        }
        if step % cfg.run.checkpoint_every == 0 || step == total_steps {
            let mut figures = last_val.clone().unwrap_or_default();
            if let Some(l) = last_loss {
                figures.insert(format!("train_{main}"), l);
            }
            let ck = save(learner.as_mut(), step, &figures)?;
            if let (Some(sel), Some(j)) = (selection.as_mut(), judge.as_deref_mut())
                && (step % select_every == 0 || step == total_steps)
            {
                observer.stage("rollouts", 0, 1);
                let m = sel.judge(j, &ck, &ck_dir)?;
                write_line(&mut metrics_file, "select", step, &m);
                observer.stage("rollouts", 1, 1);
            }
            let keep: Vec<String> = selection
                .as_ref()
                .map(|s| s.protected())
                .unwrap_or_default();
            crate::checkpoint::prune(&ck_dir, cfg.run.keep_checkpoints, &ck.meta.id, &keep);
            observer.checkpoint(&ck);
            last_ck = Some(ck);
        }
    }
    let checkpoint = match last_ck {
        Some(c) => c,
        None => {
            let ck = save(learner.as_mut(), step, &Metrics::new())?;
            observer.checkpoint(&ck);
            ck
        }
    };
    let wall = run_start.elapsed().as_secs_f64().max(1e-9);
    let done = step - start_step;
    Ok(TrainReport {
        algorithm,
        resumed_from,
        steps: step,
        checkpoint,
        first_loss,
        last_loss,
        last_val,
        samples_per_s: done as f64 * batch_size as f64 / wall,
        data_wait_fraction: (loader.waited - run_wait).as_secs_f64() / wall,
        config: cfg,
        selected: selection.and_then(|s| s.selected.map(|j| j.id)),
    })
}
