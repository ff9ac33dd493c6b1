//! `taco import lerobot`: a LeRobotDataset v3 directory on disk as taco raw episodes (one
//! MCAP file and sidecar per LeRobot episode), ready for `taco derive --rate <fps>`.
//!
//! What maps: episode boundaries; each frame's `observation.state` as a `robot/state` when it
//! has taco's `robot_obs` layout (its `names`: TCP pose, gripper width, 7 joints, gripper
//! action — a LeRobot dataset of joint angles alone has no TCP pose, and is refused with the
//! names it has); `action` as the `robot/cmd` target tracked until the next frame (absolute
//! as it is, relative integrated from the measured pose with the dataset's scale);
//! `observation.environment_state` with a taco scene's names as `sim/scene`; each video
//! feature as a camera's `rgb` stream (decoded by ffmpeg); fps; the episode's tasks as its
//! notes (one per line, so an export takes the first back as its task). Anything else is
//! reported in `left_out`. Frame `i` of an episode is stamped at its LeRobot `timestamp`; the
//! episodes follow each other from `--start-unix-s`, a second apart.
//!
//! An episode that fails leaves no file: its `.partial` is removed, the episodes imported
//! before it stay complete, and the error says which episode and frame.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde_json::Value;
use taco_dataset::compression::CompressionChoice;
use taco_dataset::recording::{self, EpisodeRecording};
use taco_dataset::{DatasetLayout, EpisodeId};
use taco_proto::conventions::quat_from_euler_xyz;
use taco_proto::keys::Keys;
use taco_proto::na::{ActionFrame, apply_relative_action, isometry, pose};
use taco_proto::{CommandSource, EeCommand, Pose, RawImage, RobotState, SceneState, WireMessage};

use crate::lerobot::ActionField;
use crate::lerobot::meta::{self, ROBOT_OBS_NAMES};
use crate::lerobot::video::{Decoder, VideoError};
use crate::parquet_rows::RowsError;
use messages::{robot_state, scene_of};
use source::{
    Camera, EpisodeMeta, Frame, KNOWN, action_read, check_state, env_names, fill, read_episodes,
    read_frames,
};

mod messages;
mod source;

/// Flags of `taco import lerobot`.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct ImportArgs {
    /// The LeRobot v3 dataset directory (holds `meta/info.json`).
    #[arg(long = "from")]
    pub from: PathBuf,
    /// Dataset root to import into.
    #[arg(long, default_value = "data")]
    pub root: PathBuf,
    #[arg(long, default_value = "imported")]
    pub dataset: String,
    /// Robot name of the imported episodes (their ids and topics).
    #[arg(long, default_value = "r1")]
    pub robot: String,
    /// What `action` holds; by default `info.json` says (taco's exports record it, and an
    /// absolute action's names are taco's).
    #[arg(long, value_enum)]
    pub action: Option<ActionField>,
    /// Metres per unit of a relative action, where `info.json` does not carry taco's.
    #[arg(long, requires = "rot_scale_rad")]
    pub pos_scale_m: Option<f64>,
    /// Radians per unit of a relative action, where `info.json` does not carry taco's.
    #[arg(long, requires = "pos_scale_m")]
    pub rot_scale_rad: Option<f64>,
    /// Unix time, s, of the first episode's start (default: now).
    #[arg(long)]
    pub start_unix_s: Option<u64>,
    /// The ffmpeg to decode videos with.
    #[arg(long, default_value = "ffmpeg")]
    pub ffmpeg: PathBuf,
}

/// Why an import failed.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    #[error("{path}: {what}")]
    Format { path: PathBuf, what: String },
    #[error(
        "observation.state has names {names} (shape {shape}); taco's raw episodes need its robot_obs layout {ROBOT_OBS_NAMES:?} (a TCP pose, not only joint angles), so this dataset cannot become robot/state"
    )]
    StateLayout { names: String, shape: String },
    #[error("{0}")]
    Action(String),
    #[error("invalid name: {0}")]
    Key(#[from] taco_proto::KeyError),
    #[error(transparent)]
    Rows(#[from] RowsError),
    #[error(transparent)]
    Video(#[from] VideoError),
    #[error("episode {index} (frame {frame}): {what}")]
    Episode {
        index: i64,
        frame: usize,
        what: String,
    },
    #[error("episode {index}")]
    Write {
        index: i64,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

/// What an import wrote.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct ImportReport {
    /// taco id of each LeRobot episode, in episode-index order.
    pub episodes: Vec<String>,
    pub frames: u64,
    pub fps: u32,
    pub cameras: Vec<String>,
    /// Features with no place in taco's raw episodes, and why.
    pub left_out: Vec<String>,
    pub wall_s: f64,
}

/// How `action` becomes a target.
#[derive(Debug, Clone, Copy)]
pub(super) enum ActionRead {
    Absolute,
    Relative {
        frame: ActionFrame,
        pos_scale_m: f64,
        rot_scale_rad: f64,
    },
}

pub(super) fn format_err(path: &Path, what: impl Into<String>) -> ImportError {
    ImportError::Format {
        path: path.to_owned(),
        what: what.into(),
    }
}

/// Imports the LeRobot dataset `args.from`; `progress(done, total)` after each episode.
pub fn import(
    args: &ImportArgs,
    mut progress: impl FnMut(usize, usize),
) -> Result<ImportReport, ImportError> {
    let started = Instant::now();
    let info_path = args.from.join("meta/info.json");
    let info: Value = std::fs::read(&info_path)
        .map_err(|e| {
            format_err(
                &info_path,
                format!("cannot read it ({e}): not a LeRobot dataset?"),
            )
        })
        .and_then(|b| {
            serde_json::from_slice(&b).map_err(|e| format_err(&info_path, e.to_string()))
        })?;
    let version = info["codebase_version"].as_str().unwrap_or_default();
    if !version.starts_with("v3") {
        return Err(format_err(
            &info_path,
            format!(
                "codebase_version {version:?}: only LeRobot v3 datasets are read (convert older ones with LeRobot's own v2.1 → v3 script)"
            ),
        ));
    }
    let fps = info["fps"]
        .as_f64()
        .filter(|f| *f >= 1.0 && f.fract() == 0.0)
        .ok_or_else(|| {
            format_err(
                &info_path,
                format!("fps {} is not a whole rate", info["fps"]),
            )
        })? as u32;
    let features = info["features"]
        .as_object()
        .ok_or_else(|| format_err(&info_path, "no features"))?;
    check_state(features)?;
    let action = action_read(args, &info)?;
    let scene_names = env_names(features);
    let mut report = ImportReport {
        fps,
        ..ImportReport::default()
    };
    let mut cameras = Vec::new();
    for (key, f) in features {
        match f["dtype"].as_str() {
            Some("video") => {
                let shape = f["shape"]
                    .as_array()
                    .map(|s| s.iter().filter_map(Value::as_u64).collect::<Vec<_>>());
                let Some([h, w, 3]) = shape.as_deref() else {
                    report.left_out.push(format!(
                        "{key}: a video of shape {} (not height × width × 3)",
                        f["shape"]
                    ));
                    continue;
                };
                let name = key
                    .strip_prefix("observation.images.")
                    .unwrap_or(key)
                    .replace('.', "_");
                taco_proto::validate_id("camera", &name)?;
                cameras.push(Camera {
                    key: key.clone(),
                    name,
                    size: (*w as u32, *h as u32),
                });
            }
            _ if KNOWN.contains(&key.as_str()) => {}
            Some(dtype) => report.left_out.push(format!(
                "{key}: a {dtype} feature taco's raw episodes have no topic for"
            )),
            None => report.left_out.push(format!("{key}: no dtype")),
        }
    }
    if features.contains_key("observation.environment_state") && scene_names.is_none() {
        report.left_out.push(
            "observation.environment_state: its names are not a taco scene's (joint/…, light/…, <object>/x…yaw)".into(),
        );
    }
    let episodes = read_episodes(&args.from, &cameras)?;
    let data_path = info["data_path"]
        .as_str()
        .unwrap_or(meta::DATA_PATH)
        .to_owned();
    let video_path = info["video_path"]
        .as_str()
        .unwrap_or(meta::VIDEO_PATH)
        .to_owned();
    let mut frames = read_frames(&args.from, &data_path, &episodes, scene_names.is_some())?;

    let layout = DatasetLayout::new(&args.root, &args.dataset)?;
    let keys = Keys::new("taco", &args.robot)?;
    let mut start_ns = args
        .start_unix_s
        .map_or_else(taco_proto::now_ns, |s| s.saturating_mul(1_000_000_000));
    let context = Context {
        args,
        layout: &layout,
        keys: &keys,
        fps,
        action,
        scene_names: scene_names.as_deref(),
        cameras: &cameras,
        video_path: &video_path,
        source: info["robot_type"].as_str().unwrap_or("unknown").to_owned(),
    };
    for (n, ep) in episodes.iter().enumerate() {
        let mut rows = frames.remove(&ep.index).unwrap_or_default();
        rows.sort_by_key(|f| f.frame_index);
        let (id, end_ns) = context.episode(ep, &rows, start_ns, n as u32 + 1)?;
        report.frames += rows.len() as u64;
        report.episodes.push(id);
        start_ns = end_ns + 1_000_000_000;
        progress(n + 1, episodes.len());
    }
    report.cameras = cameras.into_iter().map(|c| c.name).collect();
    report.wall_s = started.elapsed().as_secs_f64();
    Ok(report)
}

/// What every episode's import shares.
struct Context<'a> {
    args: &'a ImportArgs,
    layout: &'a DatasetLayout,
    keys: &'a Keys,
    fps: u32,
    action: ActionRead,
    scene_names: Option<&'a [String]>,
    cameras: &'a [Camera],
    video_path: &'a str,
    /// LeRobot's `robot_type`.
    source: String,
}

impl Context<'_> {
    /// Writes one episode; its id and end stamp.
    fn episode(
        &self,
        ep: &EpisodeMeta,
        frames: &[Frame],
        start_ns: u64,
        counter: u32,
    ) -> Result<(String, u64), ImportError> {
        let bad = |frame: usize, what: String| ImportError::Episode {
            index: ep.index,
            frame,
            what,
        };
        if frames.len() as u64 != ep.length || frames.is_empty() {
            return Err(bad(
                0,
                format!(
                    "{} frames in the data files, {} in the episode table",
                    frames.len(),
                    ep.length
                ),
            ));
        }
        if let Some((i, _)) = frames
            .iter()
            .enumerate()
            .find(|(i, f)| f.frame_index != *i as i64)
        {
            return Err(bad(i, "frame indices are not 0, 1, 2, …".into()));
        }
        let write_err = |source: Box<dyn std::error::Error + Send + Sync>| ImportError::Write {
            index: ep.index,
            source,
        };
        let id =
            EpisodeId::new(start_ns, &self.args.robot, counter).map_err(|e| write_err(e.into()))?;
        let extra = BTreeMap::from([
            (
                "lerobot_dataset".to_owned(),
                self.args.from.display().to_string(),
            ),
            ("lerobot_episode_index".to_owned(), ep.index.to_string()),
            ("lerobot_robot_type".to_owned(), self.source.clone()),
        ]);
        let metadata = recording::start_metadata(self.layout, &id, SOURCE, start_ns, None, extra);
        let mut rec = EpisodeRecording::start(
            self.layout,
            id.clone(),
            start_ns,
            metadata,
            &CompressionChoice::default_zstd(),
        )
        .map_err(|e| write_err(e.into()))?;
        let written = self.frames(ep, frames, start_ns, &mut rec);
        let end_ns = match written {
            Ok(end_ns) => end_ns,
            Err(e) => {
                drop(rec);
                let _ = std::fs::remove_file(self.layout.raw_partial(&id));
                return Err(e);
            }
        };
        let extra = BTreeMap::from([("ended_by".to_owned(), "lerobot_import".to_owned())]);
        let done = rec
            .finish(end_ns, BTreeMap::new(), extra)
            .map_err(|e| write_err(e.into()))?;
        let mut sidecar = done.sidecar;
        sidecar.notes = ep.tasks.join("\n");
        sidecar
            .write(&self.layout.sidecar(&id))
            .map_err(|e| write_err(e.into()))?;
        Ok((id.to_string(), end_ns))
    }

    /// Writes the frames' messages; the end stamp.
    fn frames(
        &self,
        ep: &EpisodeMeta,
        frames: &[Frame],
        start_ns: u64,
        rec: &mut EpisodeRecording,
    ) -> Result<u64, ImportError> {
        let bad = |frame: usize, what: String| ImportError::Episode {
            index: ep.index,
            frame,
            what,
        };
        let mut decoders = Vec::new();
        for cam in self.cameras {
            let (chunk, file, from_s) = ep.videos[&cam.key];
            let path = self
                .args
                .from
                .join(fill(self.video_path, chunk, file, &cam.key));
            let d = Decoder::start(
                &self.args.ffmpeg,
                &path,
                from_s,
                frames.len() as u64,
                cam.size,
            )?;
            decoders.push((cam, self.keys.camera_rgb(&cam.name)?, d));
        }
        let period_ns = 1_000_000_000 / u64::from(self.fps);
        let mut target: Option<(Pose, i8)> = None;
        let mut last_ns = start_ns;
        for (i, f) in frames.iter().enumerate() {
            let stamp_ns = start_ns + (f.timestamp_s.max(0.0) * 1e9).round() as u64;
            if i > 0 && stamp_ns <= last_ns {
                return Err(bad(
                    i,
                    format!(
                        "timestamp {} s does not follow the previous frame's",
                        f.timestamp_s
                    ),
                ));
            }
            last_ns = stamp_ns;
            let state = robot_state(&f.state, stamp_ns, i as u64).map_err(|w| bad(i, w))?;
            let previous = target.map_or(state.base_from_tcp, |(p, _)| p);
            let next = self.target(&f.action, &previous).map_err(|w| bad(i, w))?;
            target = Some(next);
            let cmd = EeCommand {
                // Between this frame and the next: the target tracked from here on.
                stamp_ns: stamp_ns + period_ns / 2,
                seq: i as u64,
                base_from_tcp: next.0,
                gripper_action: next.1,
                source: CommandSource::Teleop,
            };
            let write = |rec: &mut EpisodeRecording,
                         topic: &str,
                         enc: &str,
                         t: u64,
                         bytes: Result<Vec<u8>, taco_proto::EncodeError>| {
                let bytes = bytes.map_err(|e| bad(i, e.to_string()))?;
                rec.write(topic, enc, t, t, Some(i as u64), &bytes)
                    .map_err(|e| ImportError::Write {
                        index: ep.index,
                        source: e.into(),
                    })
            };
            write(
                rec,
                &self.keys.robot_state(),
                RobotState::ENCODING,
                stamp_ns,
                state.encode(),
            )?;
            if let (Some(names), Some(env)) = (self.scene_names, &f.env) {
                if env.len() != names.len() {
                    return Err(bad(
                        i,
                        format!(
                            "environment_state has {} values for {} names",
                            env.len(),
                            names.len()
                        ),
                    ));
                }
                let mut scene =
                    scene_of(names, env, stamp_ns).ok_or_else(|| bad(i, "scene".into()))?;
                scene.seq = i as u64;
                scene.sim_time_ns = stamp_ns - start_ns;
                scene.base_from_tcp = state.base_from_tcp;
                scene.gripper_width_m = state.gripper_width_m;
                scene.gripper_action = state.gripper_action;
                scene.arm_joints_rad = state.joint_positions_rad.to_vec();
                write(
                    rec,
                    &self.keys.sim_scene(),
                    SceneState::ENCODING,
                    stamp_ns,
                    scene.encode(),
                )?;
            }
            for (cam, topic, decoder) in &mut decoders {
                let rgb = decoder.next_frame()?;
                let image = RawImage {
                    timestamp: Some(taco_proto::frames::timestamp(stamp_ns)),
                    frame_id: cam.name.clone(),
                    width: cam.size.0,
                    height: cam.size.1,
                    encoding: "rgb8".into(),
                    step: cam.size.0 * 3,
                    data: rgb.into(),
                };
                write(rec, topic, RawImage::ENCODING, stamp_ns, image.encode())?;
            }
            write(
                rec,
                &self.keys.robot_cmd(),
                EeCommand::ENCODING,
                cmd.stamp_ns,
                cmd.encode(),
            )?;
        }
        for (_, _, decoder) in decoders {
            decoder.finish()?;
        }
        Ok(last_ns + period_ns)
    }

    /// The absolute target of an action, from the previous target (or the measured pose).
    fn target(&self, action: &[f64], previous: &Pose) -> Result<(Pose, i8), String> {
        let [x, y, z, r, p, w, g] = <[f64; 7]>::try_from(action)
            .map_err(|_| format!("action has {} values, not 7", action.len()))?;
        if action.iter().any(|v| !v.is_finite()) {
            return Err(format!("action {action:?} is not finite"));
        }
        let gripper = if g > 0.0 { 1 } else { -1 };
        let pose = match self.action {
            ActionRead::Absolute => Pose {
                pos_m: [x, y, z],
                quat_xyzw: quat_from_euler_xyz([r, p, w]),
            },
            ActionRead::Relative {
                frame,
                pos_scale_m,
                rot_scale_rad,
            } => pose(&apply_relative_action(
                &isometry(previous),
                &[x, y, z, r, p, w],
                frame,
                pos_scale_m,
                rot_scale_rad,
            )),
        };
        Ok((pose, gripper))
    }
}

/// The `source` of imported episodes' metadata and sidecars.
pub const SOURCE: &str = "lerobot-import";
