//! Derived datasets on disk (`derived/<rate>hz/`, DESIGN.md §6): what a derived episode file
//! holds, and `stats.json`, which is both the statistics the trainer normalises with and the
//! record of what was derived from what (so a rerun derives only new or changed episodes).
//!
//! A derived episode is an MCAP file with
//! - `step`: one [`taco_proto::DerivedStep`] (JSON, schema `taco.DerivedStep`) per grid step,
//!   log_time = publish_time = the step's grid time, sequence = the step index;
//! - `camera/<name>/rgb`, `camera/<name>/depth`: the frame picked for each step (nearest in
//!   time), log_time = the grid time, publish_time = the frame's own stamp, sequence = the step;
//!   resized frames are `foxglove.RawImage`, others the recorded bytes as they were;
//! - a `derived` metadata record: source episode, its SHA-256, the rate, the resize settings,
//!   the `scene_obs` layout, the action scaling and the clip counts.
//!
//! Written as `<id>.mcap.partial` and renamed over the old file when complete: a derived file
//! can always be made again from its raw episode, so replacing it is allowed (a raw one never).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use taco_proto::{DerivedStep, WireMessage};

use crate::episode::{EpisodeError, io_err};

/// Channel of the steps.
pub const STEP_TOPIC: &str = "step";
/// Name of the metadata record describing a derived episode.
pub const DERIVED_RECORD: &str = "derived";
/// File name of the statistics (and derivation record) of a derived rate.
pub const STATS_FILE: &str = "stats.json";
/// Version of `stats.json`.
pub const STATS_VERSION: u32 = 1;

/// The channel of a camera stream (`static/rgb` → `camera/static/rgb`).
pub fn camera_topic(stream: &str) -> String {
    format!("camera/{stream}")
}

/// Mean, spread and quantiles of one field, per dimension.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FieldStats {
    pub dims: usize,
    pub count: u64,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    /// Quantile → value per dimension (`q01`, `q05`, `q50`, `q95`, `q99`).
    pub quantiles: BTreeMap<String, Vec<f64>>,
}

/// The quantiles reported for every field.
pub const QUANTILES: [(&str, f64); 5] = [
    ("q01", 0.01),
    ("q05", 0.05),
    ("q50", 0.50),
    ("q95", 0.95),
    ("q99", 0.99),
];

impl FieldStats {
    /// Statistics of `columns[d]` = every value of dimension `d`. Quantiles by linear
    /// interpolation between order statistics (numpy's default).
    pub fn from_columns(columns: &mut [Vec<f64>]) -> Self {
        let dims = columns.len();
        let count = columns.first().map_or(0, Vec::len) as u64;
        let mut s = Self {
            dims,
            count,
            ..Self::default()
        };
        let mut quantiles: BTreeMap<String, Vec<f64>> = BTreeMap::new();
        for col in columns.iter_mut() {
            col.sort_by(f64::total_cmp);
            let n = col.len() as f64;
            let mean = if col.is_empty() {
                0.0
            } else {
                col.iter().sum::<f64>() / n
            };
            let var = if col.is_empty() {
                0.0
            } else {
                col.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n
            };
            s.mean.push(mean);
            s.std.push(var.sqrt());
            s.min.push(col.first().copied().unwrap_or(0.0));
            s.max.push(col.last().copied().unwrap_or(0.0));
            for (name, q) in QUANTILES {
                quantiles
                    .entry(name.to_owned())
                    .or_default()
                    .push(quantile_sorted(col, q));
            }
        }
        s.quantiles = quantiles;
        s
    }
}

/// The `q` quantile of sorted values (0 for none).
pub fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    match sorted.len() {
        0 => 0.0,
        1 => sorted[0],
        n => {
            let pos = q.clamp(0.0, 1.0) * (n - 1) as f64;
            let lo = pos.floor() as usize;
            let hi = (lo + 1).min(n - 1);
            sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
        }
    }
}

/// Alignment between the grid and one camera stream's picked frames, ms.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct AlignmentStats {
    pub p50_ms: f64,
    pub p95_ms: f64,
    pub max_ms: f64,
}

/// What was derived from one raw episode.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DerivedEntry {
    pub episode_id: String,
    pub source_bytes: u64,
    /// Modification time of the raw file, ns since the epoch (a quick change check before
    /// the hash).
    pub source_mtime_ns: u64,
    pub source_sha256: String,
    pub derived_bytes: u64,
    pub steps: u64,
    /// Values clipped to [−1, 1] per dimension (6: position, euler), world and TCP frame.
    pub clipped_world: Vec<u64>,
    pub clipped_gripper: Vec<u64>,
}

/// `derived/<rate>hz/stats.json`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DerivedStats {
    pub version: u32,
    pub dataset: String,
    pub rate_hz: u32,
    /// The settings the files were derived with (rate, resize, scaling); a change derives
    /// everything again.
    pub params: serde_json::Value,
    pub episodes: BTreeMap<String, DerivedEntry>,
    pub steps: u64,
    /// `robot_obs`, `scene_obs`, `actions`, `rel_actions_world`, `rel_actions_gripper`.
    pub fields: BTreeMap<String, FieldStats>,
    /// Clipped values per dimension over every episode, per relative-action field.
    pub clip_counts: BTreeMap<String, Vec<u64>>,
    /// `scene_obs` layout (names of its values), when the episodes have one.
    pub scene_obs_fields: Vec<String>,
    pub camera_alignment: BTreeMap<String, AlignmentStats>,
}

/// Why a derived file or `stats.json` could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum DerivedError {
    #[error(transparent)]
    Episode(#[from] EpisodeError),
    /// `stats.json` does not parse (or the stats do not serialize).
    #[error("{path}: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    /// The derived file is not a readable MCAP file.
    #[error("{path}: {source}")]
    Mcap {
        path: PathBuf,
        #[source]
        source: mcap::McapError,
    },
    /// A step of the derived file does not decode.
    #[error("{path}: {source}")]
    Step {
        path: PathBuf,
        #[source]
        source: taco_proto::DecodeError,
    },
    /// The [`for_each_item`] visitor found the file unusable.
    #[error("{path}: {source}")]
    Visit {
        path: PathBuf,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    #[error("writing {path}: {source}")]
    Write {
        path: PathBuf,
        #[source]
        source: crate::SidecarError,
    },
}

impl DerivedStats {
    /// Reads `stats.json`; `None` when there is none.
    pub fn read(path: &Path) -> Result<Option<Self>, DerivedError> {
        let bytes = match std::fs::read(path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(io_err("reading", path)(e).into()),
        };
        serde_json::from_slice(&bytes)
            .map(Some)
            .map_err(|source| DerivedError::Json {
                path: path.to_owned(),
                source,
            })
    }

    /// Writes `stats.json` atomically.
    pub fn write(&self, path: &Path) -> Result<(), DerivedError> {
        let mut json = serde_json::to_vec_pretty(self).map_err(|source| DerivedError::Json {
            path: path.to_owned(),
            source,
        })?;
        json.push(b'\n');
        crate::sidecar::write_atomically(path, &json).map_err(|source| DerivedError::Write {
            path: path.to_owned(),
            source,
        })
    }
}

/// One message of a derived episode, as [`for_each_item`] streams it.
#[derive(Debug)]
pub enum DerivedItem<'a> {
    Step(DerivedStep),
    /// A camera frame: `stream` is `static/rgb`, `gripper/depth`…; `seq` the step index;
    /// `encoding` the channel's message type (`foxglove.RawImage`, `foxglove.CompressedImage`).
    Frame {
        stream: &'a str,
        seq: u64,
        encoding: &'a str,
        data: &'a [u8],
    },
}

/// Streams every step and frame of a derived episode in file order, reading only what passes
/// (memory stays at one chunk). `visit` may stop the read with an error (any error, or a
/// message: `?` converts both), reported as the file being unusable.
pub fn for_each_item(
    path: &Path,
    mut visit: impl FnMut(DerivedItem<'_>) -> Result<(), Box<dyn std::error::Error + Send + Sync>>,
) -> Result<(), DerivedError> {
    let file = File::open(path).map_err(io_err("opening", path))?;
    for m in mcap::io::MessageReader::new(BufReader::with_capacity(1 << 20, file)) {
        let m = m.map_err(|source| DerivedError::Mcap {
            path: path.to_owned(),
            source,
        })?;
        let item = if m.channel.topic == STEP_TOPIC {
            DerivedItem::Step(DerivedStep::decode(&m.data).map_err(|source| {
                DerivedError::Step {
                    path: path.to_owned(),
                    source,
                }
            })?)
        } else if let Some(stream) = m.channel.topic.strip_prefix("camera/") {
            DerivedItem::Frame {
                stream,
                seq: u64::from(m.sequence),
                encoding: m
                    .channel
                    .metadata
                    .get(crate::episode::ZENOH_ENCODING_KEY)
                    .map_or("", String::as_str),
                data: &m.data,
            }
        } else {
            continue;
        };
        visit(item).map_err(|source| DerivedError::Visit {
            path: path.to_owned(),
            source,
        })?;
    }
    Ok(())
}

/// Every step of a derived episode, in order.
pub fn read_steps(path: &Path) -> Result<Vec<DerivedStep>, DerivedError> {
    let mut steps = Vec::new();
    for_each_item(path, |item| {
        if let DerivedItem::Step(s) = item {
            steps.push(s);
        }
        Ok(())
    })?;
    steps.sort_by_key(|s| s.seq);
    Ok(steps)
}
