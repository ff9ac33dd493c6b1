//! `taco export lerobot`: a derived dataset (or the episodes a selection keeps) as a
//! LeRobotDataset v3 directory that LeRobot's own `LeRobotDataset(repo_id, root=DIR)` opens.
//!
//! Each derived step is one frame: `observation.state` = `robot_obs`,
//! `observation.environment_state` = `scene_obs` (when the episodes have one), `action` = the
//! chosen relative action or the absolute target, all float32; `timestamp` = frame / fps (the
//! derived grid is regular; the recorded stamps stay in taco's files). Each rgb camera is a
//! video feature `observation.images.<camera>`, one MP4 per episode. One task per episode,
//! from its curation (notes, else tags). Depth streams are left out: LeRobot 0.4's features
//! have no depth video.
//!
//! Written into `<out>.partial/` and renamed to `<out>` when complete: a failed export leaves
//! no directory that looks like a dataset. The way back, a LeRobot dataset into taco's raw
//! layout, is [`import`] (`taco import lerobot`).

mod episode_rows;
pub mod import;
pub mod meta;
pub mod video;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde_json::{Value, json};
use taco_dataset::derived::{self, DerivedItem, DerivedStats, STATS_FILE};
use taco_dataset::{DatasetLayout, EpisodeId, Sidecar};

use crate::parquet_table::{Table, TableError};
use episode_rows::{DataColumns, Streams};
use meta::{CameraFeature, EpisodeRow, PixelStats};
use video::{VideoCodec, VideoError};

/// Which action LeRobot's `action` holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ActionField {
    /// Relative, in the robot base frame, scaled to [−1, 1] (`rel_actions_world`).
    RelWorld,
    /// Relative, in the previous target's TCP frame (`rel_actions_gripper`).
    RelGripper,
    /// The absolute target: position m, euler xyz rad, gripper ±1 (`actions`).
    Absolute,
}

impl ActionField {
    fn names(self) -> [&'static str; 7] {
        match self {
            Self::Absolute => [
                "x_m",
                "y_m",
                "z_m",
                "roll_rad",
                "pitch_rad",
                "yaw_rad",
                "gripper",
            ],
            _ => ["dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"],
        }
    }

    fn of(self, step: &taco_proto::DerivedStep) -> &[f64] {
        match self {
            Self::RelWorld => &step.rel_actions_world,
            Self::RelGripper => &step.rel_actions_gripper,
            Self::Absolute => &step.actions,
        }
    }

    fn field(self) -> &'static str {
        match self {
            Self::RelWorld => "rel_actions_world",
            Self::RelGripper => "rel_actions_gripper",
            Self::Absolute => "actions",
        }
    }
}

/// `--success`: the curation verdict an episode must have.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SuccessFilter {
    Yes,
    No,
    Unknown,
}

/// Flags of `taco export lerobot`.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct ExportArgs {
    /// Dataset root (holds `<dataset>/derived/<rate>hz/`).
    #[arg(long, default_value = "data")]
    pub root: PathBuf,
    #[arg(long, default_value = "play")]
    pub dataset: String,
    /// The derived rate to export (it becomes LeRobot's fps).
    #[arg(long = "rate", default_value_t = 15)]
    pub rate_hz: u32,
    /// The LeRobot dataset directory to create (must not exist).
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value_t = ActionField::RelWorld)]
    pub action: ActionField,
    /// How camera streams are encoded (`lossless` decodes to the exported pixels exactly).
    #[arg(long, value_enum, default_value_t = VideoCodec::H264)]
    pub video: VideoCodec,
    /// Keep only episodes with this tag (repeat: all of them).
    #[arg(long)]
    pub tag: Vec<String>,
    /// Keep only episodes with this verdict.
    #[arg(long, value_enum)]
    pub success: Option<SuccessFilter>,
    /// Export excluded episodes too (left out by default, as training leaves them out).
    #[arg(long)]
    pub include_excluded: bool,
    /// `robot_type` of info.json.
    #[arg(long, default_value = "taco")]
    pub robot_type: String,
    /// The ffmpeg to encode with.
    #[arg(long, default_value = "ffmpeg")]
    pub ffmpeg: PathBuf,
}

/// Why an export failed (nothing is left at `--out` then).
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("invalid dataset name: {0}")]
    Dataset(#[from] taco_proto::KeyError),
    #[error(transparent)]
    Derived(#[from] derived::DerivedError),
    #[error(
        "{dir} has no {STATS_FILE}: derive the dataset at {rate_hz} Hz first (taco derive --rate {rate_hz})"
    )]
    NotDerived { dir: PathBuf, rate_hz: u32 },
    #[error("{0} exists: choose a new --out (an export never writes over a directory)")]
    OutExists(PathBuf),
    #[error("no derived episode matches the selection ({0})")]
    NothingSelected(String),
    #[error("{op} {path}")]
    Io {
        op: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Sidecar(#[from] taco_dataset::SidecarError),
    #[error(transparent)]
    Table(#[from] TableError),
    #[error(transparent)]
    Video(#[from] VideoError),
    #[error("episode {episode}: {what}")]
    Episode { episode: String, what: String },
    #[error("encoding {path}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
}

fn io_err<'a>(op: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> ExportError + 'a {
    move |source| ExportError::Io {
        op,
        path: path.to_owned(),
        source,
    }
}

/// What an export wrote.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct ExportReport {
    pub out: PathBuf,
    /// taco episode id of each LeRobot episode index.
    pub episodes: Vec<String>,
    pub frames: u64,
    pub tasks: Vec<String>,
    pub cameras: Vec<String>,
    /// Streams of the derived files that have no LeRobot feature (depth).
    pub left_out: Vec<String>,
    pub wall_s: f64,
}

/// The task string of an episode: the first line of its notes, else its tags, else `play`.
pub fn task_of(sidecar: &Sidecar) -> String {
    let note = sidecar.notes.lines().map(str::trim).find(|l| !l.is_empty());
    match note {
        Some(n) => n.to_owned(),
        None if !sidecar.tags.is_empty() => sidecar.tags.join(", "),
        None => "play".into(),
    }
}

fn selected(args: &ExportArgs, s: &Sidecar) -> bool {
    (args.include_excluded || !s.excluded)
        && args.tag.iter().all(|t| s.tags.contains(t))
        && match args.success {
            None => true,
            Some(SuccessFilter::Yes) => s.success == Some(true),
            Some(SuccessFilter::No) => s.success == Some(false),
            Some(SuccessFilter::Unknown) => s.success.is_none(),
        }
}

/// Exports the derived dataset of `args`; `progress(done, total)` after each episode.
pub fn export(
    args: &ExportArgs,
    mut progress: impl FnMut(usize, usize),
) -> Result<ExportReport, ExportError> {
    let started = Instant::now();
    let layout = DatasetLayout::new(&args.root, &args.dataset)?;
    let derived_dir = layout.derived_dir(args.rate_hz);
    let stats = DerivedStats::read(&derived_dir.join(STATS_FILE))?.ok_or_else(|| {
        ExportError::NotDerived {
            dir: derived_dir.clone(),
            rate_hz: args.rate_hz,
        }
    })?;
    if args.out.exists() {
        return Err(ExportError::OutExists(args.out.clone()));
    }
    let mut chosen = Vec::new();
    for name in stats.episodes.keys() {
        let id: EpisodeId = name.parse().map_err(|e| ExportError::Episode {
            episode: name.clone(),
            what: format!("not an episode id: {e}"),
        })?;
        let sidecar = Sidecar::read(&layout.sidecar(&id))?
            .unwrap_or_else(|| Sidecar::blank(&id, &args.dataset));
        if selected(args, &sidecar) {
            chosen.push((id, sidecar));
        }
    }
    if chosen.is_empty() {
        return Err(ExportError::NothingSelected(format!(
            "{} derived; tags {:?}, success {:?}, excluded {}",
            stats.episodes.len(),
            args.tag,
            args.success,
            if args.include_excluded {
                "kept"
            } else {
                "left out"
            }
        )));
    }
    let partial = PathBuf::from(format!("{}.partial", args.out.display()));
    if partial.exists() {
        std::fs::remove_dir_all(&partial).map_err(io_err("removing", &partial))?;
    }
    std::fs::create_dir_all(&partial).map_err(io_err("creating", &partial))?;
    let result = write_all(args, &layout, &stats, &chosen, &partial, &mut progress);
    let mut report = match result {
        Ok(r) => r,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&partial);
            return Err(e);
        }
    };
    std::fs::rename(&partial, &args.out).map_err(io_err("renaming into place", &args.out))?;
    report.out = args.out.clone();
    report.wall_s = started.elapsed().as_secs_f64();
    Ok(report)
}

fn write_all(
    args: &ExportArgs,
    layout: &DatasetLayout,
    stats: &DerivedStats,
    chosen: &[(EpisodeId, Sidecar)],
    dir: &Path,
    progress: &mut impl FnMut(usize, usize),
) -> Result<ExportReport, ExportError> {
    let fps = args.rate_hz;
    let env_dims = stats.fields.get("scene_obs").map_or(0, |f| f.dims);
    let mut report = ExportReport::default();
    let mut cameras: Vec<CameraFeature> = Vec::new();
    let mut pixel_stats = BTreeMap::new();
    let mut tasks: Vec<String> = Vec::new();
    let mut rows: Vec<EpisodeRow> = Vec::new();
    let mut data = DataColumns::default();
    let mut value_columns: BTreeMap<&str, Vec<Vec<f64>>> = BTreeMap::new();
    let mut data_file = 0;
    let row_bytes = 4 * (15 + env_dims + 7 + 1) + 8 * 4;
    for (index, (id, sidecar)) in chosen.iter().enumerate() {
        let episode = id.to_string();
        let path = layout.derived(args.rate_hz, id);
        let mut steps = Vec::new();
        let mut episode_pixels = BTreeMap::new();
        let mut streams = Streams {
            dir,
            args,
            index,
            encoders: BTreeMap::new(),
            left_out: &mut report.left_out,
            pixel_stats: &mut episode_pixels,
        };
        let mut seen_cameras = Vec::new();
        derived::for_each_item(&path, |item| {
            match item {
                DerivedItem::Step(s) => steps.push(s),
                DerivedItem::Frame {
                    stream,
                    seq,
                    encoding,
                    data,
                } => {
                    if let Some(cam) = streams.frame(stream, seq, encoding, data)? {
                        seen_cameras.push(cam);
                    }
                }
            }
            Ok(())
        })?;
        let bad = |what: String| ExportError::Episode {
            episode: episode.clone(),
            what,
        };
        steps.sort_by_key(|s| s.seq);
        if steps.iter().enumerate().any(|(i, s)| s.seq != i as u64) {
            return Err(bad("its steps are not numbered 0, 1, 2, …".into()));
        }
        let n = steps.len() as u64;
        for (key, enc) in std::mem::take(&mut streams.encoders) {
            let frames = enc.finish()?;
            if frames != n {
                return Err(bad(format!("{key}: {frames} frames for {n} steps")));
            }
        }
        let seen: Vec<CameraFeature> = seen_cameras
            .into_iter()
            .map(|(key, width, height)| CameraFeature { key, width, height })
            .collect();
        if index == 0 {
            cameras = seen;
        } else if seen != cameras {
            return Err(bad(format!(
                "cameras {seen:?} differ from the first episode's {cameras:?} (one dataset has one set of features)"
            )));
        }
        let task = task_of(sidecar);
        let task_index = match tasks.iter().position(|t| *t == task) {
            Some(i) => i,
            None => {
                tasks.push(task.clone());
                tasks.len() - 1
            }
        };
        if data.rows() > 0 && data.rows() * row_bytes > meta::DATA_FILE_SIZE_MB << 20 {
            write_table(dir, "data", data_file, &data.table(env_dims))?;
            data_file += 1;
        }
        let from_index = report.frames;
        let mut episode_columns: BTreeMap<&str, Vec<Vec<f64>>> = BTreeMap::new();
        for (i, s) in steps.iter().enumerate() {
            if s.scene_obs.len() != env_dims {
                return Err(bad(format!(
                    "step {i}: scene_obs has {} values, stats.json says {env_dims}",
                    s.scene_obs.len()
                )));
            }
            let action = args.action.of(s);
            data.state.extend(s.robot_obs.iter().map(|v| *v as f32));
            data.env.extend(s.scene_obs.iter().map(|v| *v as f32));
            data.action.extend(action.iter().map(|v| *v as f32));
            data.timestamp.push((i as f64 / f64::from(fps)) as f32);
            data.frame_index.push(i as i64);
            data.episode_index.push(index as i64);
            data.index.push((from_index + i as u64) as i64);
            data.task_index.push(task_index as i64);
            let timestamp = [f64::from(*data.timestamp.last().unwrap_or(&0.0))];
            for (field, xs) in [
                ("observation.state", &s.robot_obs[..]),
                ("observation.environment_state", &s.scene_obs[..]),
                ("action", action),
                ("timestamp", &timestamp[..]),
            ] {
                let cols = episode_columns
                    .entry(field)
                    .or_insert_with(|| vec![Vec::new(); xs.len()]);
                for (c, v) in cols.iter_mut().zip(xs) {
                    c.push(f64::from(*v as f32));
                }
            }
        }
        // The episode's own statistics (LeRobot's dataset tools aggregate them when episodes
        // are deleted, split or merged), then the dataset's.
        let mut episode_stats = serde_json::Map::new();
        for (field, cols) in episode_columns {
            if cols.is_empty() {
                continue;
            }
            episode_stats.insert(field.to_owned(), meta::vector_stats(&mut cols.clone()));
            let all = value_columns
                .entry(field)
                .or_insert_with(|| vec![Vec::new(); cols.len()]);
            for (a, c) in all.iter_mut().zip(cols) {
                a.extend(c);
            }
        }
        for (key, p) in episode_pixels {
            episode_stats.insert(key.clone(), p.to_json());
            pixel_stats
                .entry(key)
                .or_insert_with(PixelStats::default)
                .merge(&p);
        }
        rows.push(EpisodeRow {
            task,
            length: n,
            data_file,
            from_index,
            stats: episode_stats,
        });
        report.frames += n;
        report.episodes.push(episode);
        progress(index + 1, chosen.len());
    }
    write_table(dir, "data", data_file, &data.table(env_dims))?;
    write_table(
        dir,
        "meta/episodes",
        0,
        &meta::episodes_table(&rows, &cameras, fps),
    )?;
    let tasks_path = dir.join("meta/tasks.parquet");
    meta::tasks_table(&tasks).write(&tasks_path)?;

    let mut features = BTreeMap::new();
    let names = |ns: &[&str]| Value::from(ns.iter().map(|s| Value::from(*s)).collect::<Vec<_>>());
    features.insert(
        "observation.state".to_owned(),
        meta::feature("float32", &[15], &names(&meta::ROBOT_OBS_NAMES)),
    );
    if env_dims > 0 {
        let scene: Vec<&str> = stats.scene_obs_fields.iter().map(String::as_str).collect();
        let scene_names = if scene.len() == env_dims {
            names(&scene)
        } else {
            Value::Null
        };
        features.insert(
            "observation.environment_state".to_owned(),
            meta::feature("float32", &[env_dims], &scene_names),
        );
    }
    features.insert(
        "action".to_owned(),
        meta::feature("float32", &[7], &names(&args.action.names())),
    );
    let mut stats_json = serde_json::Map::new();
    for (field, mut cols) in value_columns {
        if !cols.is_empty() {
            stats_json.insert(field.to_owned(), meta::vector_stats(&mut cols));
        }
    }
    for (key, s) in &pixel_stats {
        stats_json.insert(key.clone(), s.to_json());
    }
    let info = meta::info_json(
        fps,
        &args.robot_type,
        rows.len(),
        report.frames,
        tasks.len(),
        &features,
        &cameras,
        args.video,
    );
    let mut info = info;
    info["taco"] = json!({
        "dataset": args.dataset,
        "action": args.action.field(),
        "episodes": report.episodes,
        "derive_params": stats.params,
    });
    write_json(&dir.join("meta/info.json"), &info)?;
    write_json(&dir.join("meta/stats.json"), &Value::Object(stats_json))?;
    report.tasks = tasks;
    report.cameras = cameras.into_iter().map(|c| c.key).collect();
    Ok(report)
}

fn write_table(dir: &Path, prefix: &str, index: usize, table: &Table) -> Result<(), ExportError> {
    let path = dir.join(meta::chunk_file_path(prefix, index, "parquet"));
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(io_err("creating", parent))?;
    }
    table.write(&path)?;
    Ok(())
}

fn write_json(path: &Path, value: &Value) -> Result<(), ExportError> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(io_err("creating", parent))?;
    }
    let text = serde_json::to_vec_pretty(value).map_err(|source| ExportError::Json {
        path: path.to_owned(),
        source,
    })?;
    std::fs::write(path, text).map_err(io_err("writing", path))
}
