//! The LeRobot side of an import: `meta/info.json`'s features and what they map to, the
//! episode table and the data files' frames, read with `parquet_rows`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::Value;
use taco_proto::na::ActionFrame;

use super::messages::scene_of;
use super::{ActionRead, ImportArgs, ImportError, format_err};
use crate::lerobot::ActionField;
use crate::lerobot::meta::ROBOT_OBS_NAMES;
use crate::parquet_rows::{self, Row, RowsError};

/// One LeRobot frame's values.
#[derive(Debug, Clone)]
pub(super) struct Frame {
    pub(super) frame_index: i64,
    pub(super) timestamp_s: f64,
    pub(super) state: Vec<f64>,
    pub(super) action: Vec<f64>,
    pub(super) env: Option<Vec<f64>>,
}

/// One row of the episode table.
#[derive(Debug, Clone)]
pub(super) struct EpisodeMeta {
    pub(super) index: i64,
    pub(super) tasks: Vec<String>,
    pub(super) length: u64,
    pub(super) data_file: (i64, i64),
    /// Camera key → (chunk, file, from_timestamp).
    pub(super) videos: BTreeMap<String, (i64, i64, f64)>,
}

/// A video feature: key, camera name, frame size.
#[derive(Debug, Clone)]
pub(super) struct Camera {
    pub(super) key: String,
    pub(super) name: String,
    pub(super) size: (u32, u32),
}

pub(super) const KNOWN: [&str; 8] = [
    "observation.state",
    "observation.environment_state",
    "action",
    "timestamp",
    "frame_index",
    "episode_index",
    "index",
    "task_index",
];

/// The state must be taco's `robot_obs`, by its names.
pub(super) fn check_state(features: &serde_json::Map<String, Value>) -> Result<(), ImportError> {
    let f = features.get("observation.state").unwrap_or(&Value::Null);
    let names = feature_names(f);
    if names.as_deref() == Some(&ROBOT_OBS_NAMES.map(String::from)[..]) {
        return Ok(());
    }
    Err(ImportError::StateLayout {
        names: names.map_or_else(|| "none".to_owned(), |n| format!("{n:?}")),
        shape: f["shape"].to_string(),
    })
}

/// A feature's `names`: a list, or LeRobot's older `{"motors": [...]}` form.
pub(super) fn feature_names(f: &Value) -> Option<Vec<String>> {
    let names = match &f["names"] {
        Value::Object(m) if m.len() == 1 => m.values().next()?.clone(),
        v => v.clone(),
    };
    names
        .as_array()?
        .iter()
        .map(|n| n.as_str().map(str::to_owned))
        .collect()
}

pub(super) fn env_names(features: &serde_json::Map<String, Value>) -> Option<Vec<String>> {
    let names = feature_names(features.get("observation.environment_state")?)?;
    scene_of(&names, &vec![0.0; names.len()], 0).map(|_| names)
}

pub(super) fn action_read(args: &ImportArgs, info: &Value) -> Result<ActionRead, ImportError> {
    let taco = &info["taco"];
    let names = feature_names(&info["features"]["action"]);
    let field = match args.action {
        Some(a) => a,
        None => match taco["action"].as_str() {
            Some("actions") => ActionField::Absolute,
            Some("rel_actions_world") => ActionField::RelWorld,
            Some("rel_actions_gripper") => ActionField::RelGripper,
            _ if names.as_deref() == Some(&ActionField::Absolute.names().map(String::from)[..]) => {
                ActionField::Absolute
            }
            _ => {
                return Err(ImportError::Action(format!(
                    "action has names {names:?}: say what it is with --action absolute|rel-world|rel-gripper (and the relative scale with --pos-scale-m / --rot-scale-rad)"
                )));
            }
        },
    };
    if info["features"]["action"]["shape"] != serde_json::json!([7]) {
        return Err(ImportError::Action(format!(
            "action has shape {}; taco's targets are 7 values (x, y, z, roll, pitch, yaw, gripper)",
            info["features"]["action"]["shape"]
        )));
    }
    let frame = match field {
        ActionField::Absolute => return Ok(ActionRead::Absolute),
        ActionField::RelWorld => ActionFrame::World,
        ActionField::RelGripper => ActionFrame::Tcp,
    };
    let params = &taco["derive_params"];
    let scale = args.pos_scale_m.zip(args.rot_scale_rad).or_else(|| {
        params["rel_pos_scale_m"]
            .as_f64()
            .zip(params["rel_rot_scale_rad"].as_f64())
    });
    let Some((pos_scale_m, rot_scale_rad)) = scale else {
        return Err(ImportError::Action(
            "a relative action needs its scale: --pos-scale-m M --rot-scale-rad R (info.json has no taco.derive_params)".into(),
        ));
    };
    Ok(ActionRead::Relative {
        frame,
        pos_scale_m,
        rot_scale_rad,
    })
}

/// The episode table (every `meta/episodes/chunk-*/file-*.parquet`), by episode index.
pub(super) fn read_episodes(
    root: &Path,
    cameras: &[Camera],
) -> Result<Vec<EpisodeMeta>, ImportError> {
    let dir = root.join("meta/episodes");
    let files = parquet_files(&dir)?;
    if files.is_empty() {
        return Err(format_err(
            &dir,
            "no episode table (meta/episodes/chunk-*/file-*.parquet)",
        ));
    }
    let mut out = Vec::new();
    for path in files {
        for row in parquet_rows::read(&path)? {
            let mut videos = BTreeMap::new();
            for cam in cameras {
                let k = |c: &str| format!("videos/{}/{c}", cam.key);
                videos.insert(
                    cam.key.clone(),
                    (
                        row.int(&k("chunk_index"))?,
                        row.int(&k("file_index"))?,
                        row.float(&k("from_timestamp"))?,
                    ),
                );
            }
            out.push(EpisodeMeta {
                index: row.int("episode_index")?,
                tasks: if row.has("tasks") {
                    row.texts("tasks")?
                } else {
                    Vec::new()
                },
                length: u64::try_from(row.int("length")?).unwrap_or(0),
                data_file: (row.int("data/chunk_index")?, row.int("data/file_index")?),
                videos,
            });
        }
    }
    out.sort_by_key(|e| e.index);
    Ok(out)
}

/// `chunk-*/file-*.parquet` under `dir`, in order.
pub(super) fn parquet_files(dir: &Path) -> Result<Vec<PathBuf>, ImportError> {
    let mut files = Vec::new();
    let list = |d: &Path| -> Result<Vec<PathBuf>, ImportError> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(d)
            .map_err(|e| format_err(d, e.to_string()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        v.sort();
        Ok(v)
    };
    if !dir.is_dir() {
        return Ok(files);
    }
    for chunk in list(dir)?.into_iter().filter(|p| p.is_dir()) {
        files.extend(
            list(&chunk)?
                .into_iter()
                .filter(|p| p.extension().is_some_and(|e| e == "parquet")),
        );
    }
    Ok(files)
}

/// `{chunk_index:03d}` / `{file_index:03d}` (and `{video_key}`) of LeRobot's path templates.
pub(super) fn fill(template: &str, chunk: i64, file: i64, video_key: &str) -> String {
    template
        .replace("{chunk_index:03d}", &format!("{chunk:03}"))
        .replace("{file_index:03d}", &format!("{file:03}"))
        .replace("{video_key}", video_key)
}

/// Every frame of the data files the episodes name, by episode index.
pub(super) fn read_frames(
    root: &Path,
    data_path: &str,
    episodes: &[EpisodeMeta],
    with_env: bool,
) -> Result<BTreeMap<i64, Vec<Frame>>, ImportError> {
    let mut files: Vec<(i64, i64)> = episodes.iter().map(|e| e.data_file).collect();
    files.sort_unstable();
    files.dedup();
    let mut out: BTreeMap<i64, Vec<Frame>> = BTreeMap::new();
    for (chunk, file) in files {
        let path = root.join(fill(data_path, chunk, file, ""));
        for row in parquet_rows::read(&path)? {
            out.entry(row.int("episode_index")?)
                .or_default()
                .push(frame_of(&row, with_env)?);
        }
    }
    Ok(out)
}

pub(super) fn frame_of(row: &Row, with_env: bool) -> Result<Frame, RowsError> {
    Ok(Frame {
        frame_index: row.int("frame_index")?,
        timestamp_s: row.float("timestamp")?,
        state: row.floats("observation.state")?,
        action: row.floats("action")?,
        env: if with_env {
            Some(row.floats("observation.environment_state")?)
        } else {
            None
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_state_without_a_tcp_pose_is_refused_with_its_names() {
        let features = serde_json::json!({
            "observation.state": {"dtype": "float32", "shape": [6],
                "names": ["shoulder_pan", "shoulder_lift", "elbow", "wrist_flex", "wrist_roll", "gripper"]}
        });
        let e = check_state(features.as_object().unwrap())
            .unwrap_err()
            .to_string();
        assert!(e.contains("shoulder_pan") && e.contains("TCP pose"), "{e}");
    }
}
