//! LeRobot v3's metadata: `meta/info.json` (features, fps, paths), `meta/stats.json`,
//! `meta/tasks.parquet` (a pandas frame indexed by the task string) and the episode table
//! (`meta/episodes/chunk-*/file-*.parquet`: where each episode's rows and video lie).

use std::collections::BTreeMap;

use serde_json::{Value, json};
use taco_dataset::derived::quantile_sorted;

use super::video::VideoCodec;
use crate::parquet_table::{Column, Table};

/// The format version LeRobot checks on load (`CODEBASE_VERSION`).
pub const CODEBASE_VERSION: &str = "v3.0";
/// Files per chunk directory, LeRobot's default.
pub const CHUNK_SIZE: usize = 1000;
/// A data file is closed at an episode boundary once it holds about this much, MB.
pub const DATA_FILE_SIZE_MB: usize = 100;
pub const DATA_PATH: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
pub const VIDEO_PATH: &str = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";

/// `chunk-CCC/file-FFF` of the `index`th file.
pub fn chunk_file(index: usize) -> (usize, usize) {
    (index / CHUNK_SIZE, index % CHUNK_SIZE)
}

pub fn chunk_file_path(prefix: &str, index: usize, ext: &str) -> String {
    let (c, f) = chunk_file(index);
    format!("{prefix}/chunk-{c:03}/file-{f:03}.{ext}")
}

/// The `robot_obs` layout (CALVIN's), as `names` of `observation.state`.
pub const ROBOT_OBS_NAMES: [&str; 15] = [
    "tcp_x_m",
    "tcp_y_m",
    "tcp_z_m",
    "tcp_roll_rad",
    "tcp_pitch_rad",
    "tcp_yaw_rad",
    "gripper_width_m",
    "joint_1_rad",
    "joint_2_rad",
    "joint_3_rad",
    "joint_4_rad",
    "joint_5_rad",
    "joint_6_rad",
    "joint_7_rad",
    "gripper_action",
];

/// A camera exported as a video feature.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CameraFeature {
    /// `observation.images.<camera>`.
    pub key: String,
    pub width: u32,
    pub height: u32,
}

/// Per-dimension statistics in LeRobot's `stats.json` shape (min, max, mean, std, count and
/// the quantiles LeRobot computes: q01, q10, q50, q90, q99; exact here, not histogram-based).
pub fn vector_stats(columns: &mut [Vec<f64>]) -> Value {
    let mut out = serde_json::Map::new();
    let mut per = |name: &str, f: &dyn Fn(&[f64]) -> f64, cols: &[Vec<f64>]| {
        out.insert(
            name.to_owned(),
            cols.iter().map(|c| f(c)).collect::<Vec<_>>().into(),
        );
    };
    for c in columns.iter_mut() {
        c.sort_by(f64::total_cmp);
    }
    let mean = |c: &[f64]| c.iter().sum::<f64>() / c.len().max(1) as f64;
    per("min", &|c| c.first().copied().unwrap_or(0.0), columns);
    per("max", &|c| c.last().copied().unwrap_or(0.0), columns);
    per("mean", &mean, columns);
    per(
        "std",
        &|c| {
            let m = mean(c);
            (c.iter().map(|x| (x - m).powi(2)).sum::<f64>() / c.len().max(1) as f64).sqrt()
        },
        columns,
    );
    for (name, q) in [
        ("q01", 0.01),
        ("q10", 0.10),
        ("q50", 0.50),
        ("q90", 0.90),
        ("q99", 0.99),
    ] {
        per(name, &|c| quantile_sorted(c, q), columns);
    }
    out.insert("count".into(), json!([columns.first().map_or(0, Vec::len)]));
    Value::Object(out)
}

/// Running per-channel statistics of a camera's pixels, in [0, 1] as LeRobot normalises them.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PixelStats {
    sum: [f64; 3],
    sum_sq: [f64; 3],
    min: [u8; 3],
    max: [u8; 3],
    pixels: u64,
    frames: u64,
}

impl PixelStats {
    pub fn add(&mut self, rgb: &[u8]) {
        if self.frames == 0 {
            self.min = [u8::MAX; 3];
        }
        let (mut sum, mut sq) = ([0u64; 3], [0u64; 3]);
        for px in rgb.chunks_exact(3) {
            for c in 0..3 {
                let v = px[c];
                sum[c] += u64::from(v);
                sq[c] += u64::from(v) * u64::from(v);
                self.min[c] = self.min[c].min(v);
                self.max[c] = self.max[c].max(v);
            }
        }
        for c in 0..3 {
            self.sum[c] += sum[c] as f64;
            self.sum_sq[c] += sq[c] as f64;
        }
        self.pixels += (rgb.len() / 3) as u64;
        self.frames += 1;
    }

    /// Adds another's pixels (another episode's) to these.
    pub fn merge(&mut self, other: &Self) {
        if other.frames == 0 {
            return;
        }
        if self.frames == 0 {
            *self = other.clone();
            return;
        }
        for c in 0..3 {
            self.sum[c] += other.sum[c];
            self.sum_sq[c] += other.sum_sq[c];
            self.min[c] = self.min[c].min(other.min[c]);
            self.max[c] = self.max[c].max(other.max[c]);
        }
        self.pixels += other.pixels;
        self.frames += other.frames;
    }

    /// `{min, max, mean, std}` with shape (3, 1, 1) and the frame `count`.
    pub fn to_json(&self) -> Value {
        let n = self.pixels.max(1) as f64;
        let chan = |f: &dyn Fn(usize) -> f64| json!([[[f(0)]], [[f(1)]], [[f(2)]]]);
        let mean = |c: usize| self.sum[c] / n / 255.0;
        json!({
            "min": chan(&|c| f64::from(self.min[c]) / 255.0),
            "max": chan(&|c| f64::from(self.max[c]) / 255.0),
            "mean": chan(&mean),
            "std": chan(&|c| ((self.sum_sq[c] / n / 65025.0) - mean(c).powi(2)).max(0.0).sqrt()),
            "count": [self.frames],
        })
    }
}

/// One feature of `info.json`.
pub fn feature(dtype: &str, shape: &[usize], names: &Value) -> Value {
    json!({"dtype": dtype, "shape": shape, "names": names})
}

/// `meta/info.json`.
#[allow(clippy::too_many_arguments)]
pub fn info_json(
    fps: u32,
    robot_type: &str,
    episodes: usize,
    frames: u64,
    tasks: usize,
    data_features: &BTreeMap<String, Value>,
    cameras: &[CameraFeature],
    codec: VideoCodec,
) -> Value {
    let mut features = serde_json::Map::new();
    for (k, v) in data_features {
        features.insert(k.clone(), v.clone());
    }
    let (codec_name, pix_fmt) = codec.info();
    for cam in cameras {
        features.insert(
            cam.key.clone(),
            json!({
                "dtype": "video",
                "shape": [cam.height, cam.width, 3],
                "names": ["height", "width", "channels"],
                "info": {
                    "video.height": cam.height,
                    "video.width": cam.width,
                    "video.codec": codec_name,
                    "video.pix_fmt": pix_fmt,
                    "video.is_depth_map": false,
                    "video.fps": fps,
                    "video.channels": 3,
                    "has_audio": false,
                },
            }),
        );
    }
    for (k, dtype) in [
        ("timestamp", "float32"),
        ("frame_index", "int64"),
        ("episode_index", "int64"),
        ("index", "int64"),
        ("task_index", "int64"),
    ] {
        features.insert(k.into(), feature(dtype, &[1], &Value::Null));
    }
    json!({
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot_type,
        "total_episodes": episodes,
        "total_frames": frames,
        "total_tasks": tasks,
        "chunks_size": CHUNK_SIZE,
        "data_files_size_in_mb": DATA_FILE_SIZE_MB,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": {"train": format!("0:{episodes}")},
        "data_path": DATA_PATH,
        "video_path": if cameras.is_empty() { Value::Null } else { VIDEO_PATH.into() },
        "features": features,
    })
}

/// `meta/tasks.parquet`: a `task_index` column, indexed by the task string as pandas wrote
/// it (LeRobot reads the task back as the index label).
pub fn tasks_table(tasks: &[String]) -> Table {
    let mut t = Table::default();
    t.push(
        "task_index",
        Column::Int64((0..tasks.len() as i64).collect()),
    );
    t.push("__index_level_0__", Column::Text(tasks.to_vec()));
    let pandas = json!({
        "index_columns": ["__index_level_0__"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": null},
            {"name": null, "field_name": "__index_level_0__", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": null},
        ],
        "creator": {"library": "taco", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.0",
    });
    t.metadata.push(("pandas".into(), pandas.to_string()));
    t
}

/// Where one exported episode lies.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRow {
    pub task: String,
    pub length: u64,
    pub data_file: usize,
    pub from_index: u64,
    /// Feature → statistic → values, as `stats.json` has them: the `stats/<feature>/<stat>`
    /// columns.
    pub stats: serde_json::Map<String, Value>,
}

/// `stats/<feature>/<stat>` columns from each row's statistics (every row has the same
/// features): `count` as int64 lists, (3, 1, 1) image statistics as nested lists, the rest as
/// float64 lists — the types LeRobot's own writer gives them.
fn stats_columns(t: &mut Table, rows: &[EpisodeRow]) {
    let Some(first) = rows.first() else {
        return;
    };
    for (feature, stats) in &first.stats {
        let Some(stats) = stats.as_object() else {
            continue;
        };
        for (stat, sample) in stats {
            let values = |r: &EpisodeRow| r.stats[feature][stat].clone();
            let floats = |v: &Value| -> Vec<f64> {
                v.as_array()
                    .map(|a| a.iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect())
                    .unwrap_or_default()
            };
            let name = format!("stats/{feature}/{stat}");
            let column = if stat == "count" {
                Column::Int64List {
                    width: 1,
                    values: rows
                        .iter()
                        .map(|r| values(r)[0].as_i64().unwrap_or(0))
                        .collect(),
                }
            } else if sample[0].is_array() {
                // [[[r]], [[g]], [[b]]]
                Column::Float64Channels(
                    rows.iter()
                        .map(|r| {
                            let v = values(r);
                            std::array::from_fn(|c| v[c][0][0].as_f64().unwrap_or(f64::NAN))
                        })
                        .collect(),
                )
            } else {
                let width = sample.as_array().map_or(0, Vec::len);
                Column::Float64List {
                    width,
                    values: rows.iter().flat_map(|r| floats(&values(r))).collect(),
                }
            };
            t.push(name, column);
        }
    }
}

/// The episode table: one row per episode, videos at `chunk_file(episode_index)`, each
/// video starting at 0 s.
pub fn episodes_table(rows: &[EpisodeRow], cameras: &[CameraFeature], fps: u32) -> Table {
    let n = rows.len();
    let ints = |f: &dyn Fn(usize, &EpisodeRow) -> i64| {
        Column::Int64(rows.iter().enumerate().map(|(i, r)| f(i, r)).collect())
    };
    let mut t = Table::default();
    t.push("episode_index", ints(&|i, _| i as i64));
    t.push(
        "tasks",
        Column::TextList(rows.iter().map(|r| vec![r.task.clone()]).collect()),
    );
    t.push("length", ints(&|_, r| r.length as i64));
    t.push(
        "data/chunk_index",
        ints(&|_, r| chunk_file(r.data_file).0 as i64),
    );
    t.push(
        "data/file_index",
        ints(&|_, r| chunk_file(r.data_file).1 as i64),
    );
    t.push("dataset_from_index", ints(&|_, r| r.from_index as i64));
    t.push(
        "dataset_to_index",
        ints(&|_, r| (r.from_index + r.length) as i64),
    );
    for cam in cameras {
        let k = &cam.key;
        t.push(
            format!("videos/{k}/chunk_index"),
            ints(&|i, _| chunk_file(i).0 as i64),
        );
        t.push(
            format!("videos/{k}/file_index"),
            ints(&|i, _| chunk_file(i).1 as i64),
        );
        t.push(
            format!("videos/{k}/from_timestamp"),
            Column::Float64(vec![0.0; n]),
        );
        t.push(
            format!("videos/{k}/to_timestamp"),
            Column::Float64(
                rows.iter()
                    .map(|r| r.length as f64 / f64::from(fps))
                    .collect(),
            ),
        );
    }
    stats_columns(&mut t, rows);
    t.push("meta/episodes/chunk_index", Column::Int64(vec![0; n]));
    t.push("meta/episodes/file_index", Column::Int64(vec![0; n]));
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn files_roll_into_chunks_of_a_thousand() {
        assert_eq!(chunk_file(0), (0, 0));
        assert_eq!(chunk_file(1001), (1, 1));
        assert_eq!(
            chunk_file_path("videos/observation.images.static", 7, "mp4"),
            "videos/observation.images.static/chunk-000/file-007.mp4"
        );
    }

    #[test]
    fn pixel_stats_are_per_channel_in_unit_range() {
        let mut s = PixelStats::default();
        s.add(&[0, 255, 10, 255, 255, 30]);
        let j = s.to_json();
        assert_eq!(j["min"][0][0][0], 0.0);
        assert_eq!(j["max"][2][0][0], 30.0 / 255.0);
        assert_eq!(j["mean"][1][0][0], 1.0);
        assert_eq!(j["std"][1][0][0], 0.0);
        assert_eq!(j["count"][0], 1);
    }

    #[test]
    fn vector_stats_match_numpy_on_a_small_column() {
        let j = vector_stats(&mut [vec![3.0, 1.0, 2.0, 4.0]]);
        assert_eq!(j["min"][0], 1.0);
        assert_eq!(j["max"][0], 4.0);
        assert_eq!(j["mean"][0], 2.5);
        assert_eq!(j["q50"][0], 2.5);
        assert_eq!(j["count"][0], 4);
    }
}
