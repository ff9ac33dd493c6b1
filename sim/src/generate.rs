//! `taco sim generate`: hours of play data without waiting for them. Runs [`crate::fast`] and
//! writes each episode the operator records (menu press to menu press) as a raw MCAP file in
//! the dataset layout of DESIGN.md §6, with the same topics and bytes a live recording of
//! `taco/<robot>/**` holds. An episode the operator discards (menu held) goes to `trash/`.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use taco_dataset::compression::CompressionChoice;
use taco_dataset::episode::{self, EpisodeError};
use taco_dataset::recording::{self, EpisodeRecording, FinishError, RecordedEpisode};
use taco_dataset::{DatasetLayout, EpisodeId};
use taco_proto::{KeyError, Keys};

use crate::cameras::CameraRig;
use crate::fast::{self, FastConfig, FastError, FastItem};
use crate::operator::{OperatorConfig, OperatorEvent};

/// Flags of `taco sim generate`.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct GenerateArgs {
    /// Simulated minutes of play.
    #[arg(long)]
    pub minutes: f64,
    /// Seed of the operator: the same seed and start time give the same files.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Dataset root; episodes go to `<out>/<dataset>/raw/`.
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value = "sim-play")]
    pub dataset: String,
    #[arg(long, default_value = "r1")]
    pub robot: String,
    /// Unix time (seconds) the simulated clock starts at; default: now.
    #[arg(long)]
    pub start_unix_s: Option<u64>,
    /// Shortest and longest episode, seconds (the paper's operators recorded 1–3 minutes).
    #[arg(long, num_args = 2, value_names = ["MIN", "MAX"], default_values_t = [60.0, 180.0])]
    pub episode_s: Vec<f64>,
}

#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    #[error(transparent)]
    Episode(#[from] EpisodeError),
    #[error(transparent)]
    Finish(#[from] FinishError),
    #[error(transparent)]
    Fast(#[from] FastError<FinishError>),
    #[error(transparent)]
    Key(#[from] KeyError),
    #[error("invalid flags: {0}")]
    Flags(String),
}

/// What a run produced.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GenerateReport {
    pub episodes: Vec<RecordedEpisode>,
    pub discarded: Vec<PathBuf>,
    pub ticks: u64,
    pub sim_s: f64,
    pub wall_s: f64,
    pub tasks_started: u64,
}

/// Runs the generator; `progress(ticks_done, ticks_total)` after each tick.
pub fn generate(
    args: &GenerateArgs,
    mut progress: impl FnMut(u64, u64),
) -> Result<GenerateReport, GenerateError> {
    if !(args.minutes.is_finite() && args.minutes > 0.0 && args.minutes <= 10_000.0) {
        return Err(GenerateError::Flags(format!(
            "--minutes {} must be in (0, 10000]",
            args.minutes
        )));
    }
    let (lo, hi) = match args.episode_s.as_slice() {
        [lo, hi] if lo.is_finite() && hi.is_finite() && *lo > 0.0 && lo <= hi => (*lo, *hi),
        other => {
            return Err(GenerateError::Flags(format!(
                "--episode-s {other:?} must be two positive numbers, MIN ≤ MAX"
            )));
        }
    };
    // Up to 2200-01-01: stamps stay far from u64 overflow whatever the run length.
    if args.start_unix_s.is_some_and(|s| s > 7_258_118_400) {
        return Err(GenerateError::Flags(
            "--start-unix-s must be before 2200-01-01 (7258118400)".into(),
        ));
    }
    let keys = Keys::new("taco", &args.robot)?;
    let layout = DatasetLayout::new(&args.out, &args.dataset)?;
    let start_stamp_ns = match args.start_unix_s {
        Some(s) => s.saturating_mul(1_000_000_000),
        None => taco_proto::now_ns() / 1_000_000_000 * 1_000_000_000,
    };
    let operator = OperatorConfig {
        seed: args.seed,
        episode_s: (lo, hi),
        ..OperatorConfig::default()
    };
    let config = FastConfig {
        operator: operator.clone(),
        duration_s: args.minutes * 60.0,
        start_stamp_ns,
    };
    let attachments = attachments(args, &operator);
    let mut report = GenerateReport::default();
    let mut current: Option<EpisodeRecording> = None;
    let mut last_finished: Option<EpisodeId> = None;
    let mut counter: u32 = 0;
    // Zstd, not the live recorder's measurement: the probe times codecs on this machine's
    // CPU, and generated files must be byte-identical for a seed (the simulator's state and
    // rendered images are what zstd is chosen for live anyway).
    let compression = CompressionChoice::default_zstd();
    let wall = Instant::now();

    let sink = |item: FastItem<'_>| -> Result<(), FinishError> {
        match item {
            FastItem::Wire {
                key,
                encoding,
                stamp_ns,
                seq,
                payload,
            } => {
                if let Some(rec) = current.as_mut() {
                    // The simulated clock is both the producer's and the "receiver's".
                    rec.write(key, encoding, stamp_ns, stamp_ns, seq, payload)?;
                }
            }
            FastItem::Operator { event, stamp_ns } => match event {
                OperatorEvent::RecordStart if current.is_none() => {
                    // A discard refers to the episode just stopped, never an older one.
                    last_finished = None;
                    counter += 1;
                    let id = EpisodeId::new(stamp_ns, &args.robot, counter)
                        .map_err(EpisodeError::from)?;
                    let metadata = start_metadata(&layout, &id, args, stamp_ns);
                    let mut rec =
                        EpisodeRecording::start(&layout, id, stamp_ns, metadata, &compression)?;
                    for (name, media, data) in &attachments {
                        rec.attach(name, media, data.as_bytes())?;
                    }
                    current = Some(rec);
                }
                OperatorEvent::RecordStop => {
                    if let Some(rec) = current.take() {
                        let id = rec.id().clone();
                        report.episodes.push(finish(rec, stamp_ns, "record_stop")?);
                        last_finished = Some(id);
                    }
                }
                OperatorEvent::DiscardLast => {
                    if let Some(id) = last_finished.take() {
                        report
                            .discarded
                            .push(episode::discard(&layout, &id).map_err(FinishError::from)?);
                        report.episodes.retain(|e| e.path != layout.raw(&id));
                    }
                }
                OperatorEvent::TaskStarted { .. } => report.tasks_started += 1,
                _ => {}
            },
        }
        Ok(())
    };
    let fast_report = fast::run(&config, &keys, sink, &mut progress)?;
    if let Some(rec) = current.take() {
        let end = start_stamp_ns + fast_report.sim_time_ns;
        report.episodes.push(finish(rec, end, "end_of_run")?);
    }
    report.ticks = fast_report.ticks;
    report.sim_s = fast_report.sim_time_ns as f64 * 1e-9;
    report.wall_s = wall.elapsed().as_secs_f64();
    Ok(report)
}

/// The `episode_start` record of a generated episode: what a live one has, with the
/// generator's provenance.
fn start_metadata(
    layout: &DatasetLayout,
    id: &EpisodeId,
    args: &GenerateArgs,
    start_ns: u64,
) -> BTreeMap<String, String> {
    let extra = BTreeMap::from([
        (
            "calibration_id".to_owned(),
            "none: the fast generator drives the robot with the operator's targets".to_owned(),
        ),
        ("seed".to_owned(), args.seed.to_string()),
        ("clock".to_owned(), "simulated".to_owned()),
    ]);
    let operator = format!("scripted (seed {})", args.seed);
    recording::start_metadata(layout, id, SOURCE, start_ns, Some(&operator), extra)
}

/// The `source` of generated episodes in their metadata and sidecars.
pub const SOURCE: &str = "sim-generate";

fn finish(
    rec: EpisodeRecording,
    end_ns: u64,
    ended_by: &str,
) -> Result<RecordedEpisode, FinishError> {
    let extra = BTreeMap::from([("ended_by".to_owned(), ended_by.to_owned())]);
    rec.finish(end_ns, BTreeMap::new(), extra)
}

/// The cameras (intrinsics and extrinsics) and the generator's settings, as JSON attachments.
fn attachments(args: &GenerateArgs, operator: &OperatorConfig) -> Vec<(String, String, String)> {
    let cameras: Vec<serde_json::Value> = CameraRig::both()
        .iter()
        .map(|rig| {
            let cal = rig.calibration(0);
            let ext = rig.extrinsics(0);
            let t = ext.translation.unwrap_or_default();
            let q = ext.rotation.unwrap_or_default();
            serde_json::json!({
                "name": rig.name,
                "frame_id": cal.frame_id,
                "width": cal.width, "height": cal.height,
                "k": cal.k, "p": cal.p, "distortion_model": cal.distortion_model, "d": cal.d,
                "extrinsics": {
                    "parent_frame_id": ext.parent_frame_id,
                    "translation_m": [t.x, t.y, t.z],
                    "rotation_xyzw": [q.x, q.y, q.z, q.w],
                },
            })
        })
        .collect();
    let generator = serde_json::json!({
        "seed": args.seed,
        "minutes": args.minutes,
        "episode_s": args.episode_s,
        "operator": format!("{operator:?}"),
        "software_version": env!("CARGO_PKG_VERSION"),
    });
    vec![
        (
            "cameras.json".into(),
            "application/json".into(),
            serde_json::to_string_pretty(&cameras).unwrap_or_default(),
        ),
        (
            "generator.json".into(),
            "application/json".into(),
            serde_json::to_string_pretty(&generator).unwrap_or_default(),
        ),
    ]
}
