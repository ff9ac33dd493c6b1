//! `taco derive`: raw 30 Hz episodes → datasets at a training rate (default 15 Hz), the
//! seed paper's pipeline (relative actions from consecutive absolute commands, downsampled).
//!
//! Per raw episode, a time grid from its first to its last robot state, `1/rate` apart (at
//! 15 Hz from 30 Hz: every second tick). Per step `k` at time `t_k`:
//! - the nearest robot state → `robot_obs`; the nearest scene state → `scene_obs`; the nearest
//!   frame of every camera stream, with its distance in time (the alignment error);
//! - `actions[k]`: the target the robot tracked from `t_k` to `t_{k+1}` — the last command
//!   stamped before `t_{k+1}` (the paper's `a_t`, sent after observing `o_t`). Before the first
//!   command the robot holds its pose, so the target is the measured TCP at `t_k`;
//! - relative actions from `actions[k−1]` to `actions[k]` (for `k = 0`, from the target in
//!   effect before `t_0`), in the world and the previous target's TCP frame, scaled by
//!   0.02 m / 0.05 rad per 30 Hz step × 30/rate and clipped to [−1, 1], with the clipped values
//!   counted (DESIGN.md §5).
//!
//! Two streaming passes over the raw file (memory stays at a chunk plus the small messages):
//! the first reads stamps, states and commands and hashes the file, the second picks, resizes
//! and writes the frames. Incremental: `stats.json` records each episode's source size,
//! mtime and SHA-256 with the settings; an unchanged episode is not derived again, an excluded
//! one (its sidecar says so) is skipped and its derived file removed.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, PoisonError};
use std::time::{Instant, UNIX_EPOCH};

use crate::checksum::{Hashing, sha256_file};
use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use taco_dataset::derived::{
    self, AlignmentStats, DERIVED_RECORD, DerivedEntry, DerivedStats, FieldStats, STATS_FILE,
    STATS_VERSION, STEP_TOPIC,
};
use taco_dataset::episode::{EpisodeError, EpisodeWriter, ZENOH_ENCODING_KEY};
use taco_dataset::frames;
use taco_dataset::{DatasetLayout, EpisodeId, Sidecar};
use taco_proto::conventions::{euler_xyz_from_quat, robot_obs};
use taco_proto::{DerivedStep, EeCommand, RawImage, RobotState, SceneState, WireMessage};

/// Relative-action scale per 30 Hz step (DESIGN.md §5), metres and radians.
pub const POS_SCALE_30HZ_M: f64 = 0.02;
pub const ROT_SCALE_30HZ_RAD: f64 = 0.05;
/// The recording rate the scales refer to.
pub const BASE_RATE_HZ: f64 = 30.0;

/// Flags of `taco derive`.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct DeriveArgs {
    /// Dataset root (holds `<dataset>/raw/`).
    #[arg(long, default_value = "data")]
    pub root: PathBuf,
    #[arg(long, default_value = "play")]
    pub dataset: String,
    /// Steps per second of the derived dataset (from a 30 Hz recording: 15 = every second tick).
    #[arg(long = "rate", default_value_t = 15)]
    pub rate_hz: u32,
    /// Resize a camera's frames, e.g. `--resize static=128x128 --resize gripper=84x84`.
    #[arg(long, value_name = "CAMERA=WxH", value_parser = parse_resize)]
    pub resize: Vec<(String, (u32, u32))>,
    /// Derive every episode again, changed or not.
    #[arg(long)]
    pub force: bool,
    /// Episodes derived at once (default: one per core).
    #[arg(long, default_value_t = 0)]
    pub jobs: usize,
}

impl DeriveArgs {
    pub fn config(&self) -> DeriveConfig {
        DeriveConfig {
            rate_hz: self.rate_hz,
            resize: self.resize.iter().cloned().collect(),
            force: self.force,
            jobs: self.jobs,
        }
    }

    /// The dataset's layout, after checking every flag.
    pub fn layout(&self) -> Result<DatasetLayout, DeriveError> {
        self.config().validate()?;
        DatasetLayout::new(&self.root, &self.dataset)
            .map_err(|e| DeriveError::Config(e.to_string()))
    }
}

/// Settings of a derivation.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeriveConfig {
    pub rate_hz: u32,
    /// Camera name → (width, height) to resize its rgb and depth frames to.
    pub resize: BTreeMap<String, (u32, u32)>,
    /// Derive every episode again, changed or not.
    pub force: bool,
    /// Episodes derived at once (0 = one per core). Does not change the output.
    pub jobs: usize,
}

impl Default for DeriveConfig {
    fn default() -> Self {
        Self {
            rate_hz: 15,
            resize: BTreeMap::new(),
            force: false,
            jobs: 0,
        }
    }
}

/// Why a derivation failed.
#[derive(Debug, thiserror::Error)]
pub enum DeriveError {
    #[error("invalid settings: {0}")]
    Config(String),
    #[error("{op} {path}: {source}")]
    Io {
        op: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {reason}")]
    Read { path: PathBuf, reason: String },
    #[error("{0} has no robot state: nothing to put on a time grid")]
    NoStates(PathBuf),
    #[error("resizing {stream}: {reason}")]
    Image { stream: String, reason: String },
    #[error(transparent)]
    Write(#[from] EpisodeError),
    #[error("a derived step: {0}")]
    Encode(#[from] taco_proto::EncodeError),
    #[error(transparent)]
    Stats(#[from] derived::DerivedError),
}

fn io_err(op: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> DeriveError {
    let path = path.to_owned();
    move |source| DeriveError::Io { op, path, source }
}

/// Parses `static=128x128` (a camera and the size to resize its frames to).
pub fn parse_resize(s: &str) -> Result<(String, (u32, u32)), String> {
    let (camera, size) = s
        .split_once('=')
        .ok_or_else(|| format!("{s:?}: expected CAMERA=WIDTHxHEIGHT, e.g. static=128x128"))?;
    let (w, h) = size
        .split_once('x')
        .ok_or_else(|| format!("{s:?}: expected WIDTHxHEIGHT after '='"))?;
    let parse = |v: &str| -> Result<u32, String> {
        match v.parse::<u32>() {
            Ok(n) if (1..=taco_proto::camera::MAX_IMAGE_SIDE).contains(&n) => Ok(n),
            _ => Err(format!(
                "{s:?}: {v:?} is not a size in 1..={}",
                taco_proto::camera::MAX_IMAGE_SIDE
            )),
        }
    };
    taco_proto::validate_id("camera", camera).map_err(|e| e.to_string())?;
    Ok((camera.to_owned(), (parse(w)?, parse(h)?)))
}

impl DeriveConfig {
    pub fn validate(&self) -> Result<(), DeriveError> {
        if !(1..=BASE_RATE_HZ as u32).contains(&self.rate_hz) {
            return Err(DeriveError::Config(format!(
                "--rate {} must be in 1..={BASE_RATE_HZ} Hz (derivation downsamples a 30 Hz recording)",
                self.rate_hz
            )));
        }
        Ok(())
    }

    /// Worker threads: `jobs`, or one per core.
    pub fn jobs(&self) -> usize {
        if self.jobs > 0 {
            self.jobs
        } else {
            std::thread::available_parallelism().map_or(1, usize::from)
        }
    }

    /// Relative-action scale at this rate: (metres, radians) per step.
    pub fn scale(&self) -> (f64, f64) {
        action_scale(self.rate_hz)
    }

    /// What the derived files depend on; a change derives everything again.
    pub fn params(&self) -> serde_json::Value {
        let (pos, rot) = self.scale();
        serde_json::json!({
            "rate_hz": self.rate_hz,
            "resize": self.resize.iter().map(|(k, (w, h))| (k.clone(), [*w, *h])).collect::<BTreeMap<_, _>>(),
            "rel_pos_scale_m": pos,
            "rel_rot_scale_rad": rot,
            "format": 1,
        })
    }
}

/// Relative-action scale at `rate_hz`: (metres, radians) per step.
pub fn action_scale(rate_hz: u32) -> (f64, f64) {
    let k = BASE_RATE_HZ / f64::from(rate_hz.max(1));
    (POS_SCALE_30HZ_M * k, ROT_SCALE_30HZ_RAD * k)
}

/// An absolute target: TCP pose in the base frame and gripper action.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    pub pos_m: [f64; 3],
    pub quat_xyzw: [f64; 4],
    pub gripper: f64,
}

impl Target {
    /// `[x, y, z, roll, pitch, yaw, gripper]`.
    pub fn to_action(&self) -> [f64; 7] {
        let e = euler_xyz_from_quat(self.quat_xyzw);
        let p = self.pos_m;
        [p[0], p[1], p[2], e[0], e[1], e[2], self.gripper]
    }

    fn rotation(&self) -> Rotation3<f64> {
        let [x, y, z, w] = self.quat_xyzw;
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z)).to_rotation_matrix()
    }
}

/// Relative actions from one target to the next, scaled and clipped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelActions {
    pub world: [f64; 7],
    pub gripper_frame: [f64; 7],
    /// Which of the 6 pose values were clipped.
    pub clipped_world: [bool; 6],
    pub clipped_gripper_frame: [bool; 6],
}

/// DESIGN.md §5: world frame Δp = p_t − p_{t−1}, ΔR = R_t·R_{t−1}ᵀ; TCP frame R_{t−1}ᵀ·Δp and
/// R_{t−1}ᵀ·ΔR·R_{t−1} (= R_{t−1}ᵀ·R_t); both as euler xyz, divided by the scale, clipped.
pub fn relative_actions(prev: &Target, cur: &Target, scale: (f64, f64)) -> RelActions {
    let (pos_scale, rot_scale) = scale;
    let r_prev = prev.rotation();
    let r_cur = cur.rotation();
    let dp = Vector3::from(cur.pos_m) - Vector3::from(prev.pos_m);
    let dr_world = r_cur * r_prev.transpose();
    let dp_tcp = r_prev.transpose() * dp;
    let dr_tcp = r_prev.transpose() * r_cur;
    let euler = |r: &Rotation3<f64>| {
        let (roll, pitch, yaw) = r.euler_angles();
        [roll, pitch, yaw]
    };
    let pack = |dp: Vector3<f64>, de: [f64; 3]| {
        let raw = [
            dp.x / pos_scale,
            dp.y / pos_scale,
            dp.z / pos_scale,
            de[0] / rot_scale,
            de[1] / rot_scale,
            de[2] / rot_scale,
        ];
        let mut out = [0.0; 7];
        let mut clipped = [false; 6];
        for i in 0..6 {
            out[i] = raw[i].clamp(-1.0, 1.0);
            clipped[i] = raw[i].abs() > 1.0;
        }
        out[6] = cur.gripper;
        (out, clipped)
    };
    let (world, clipped_world) = pack(dp, euler(&dr_world));
    let (gripper_frame, clipped_gripper_frame) = pack(dp_tcp, euler(&dr_tcp));
    RelActions {
        world,
        gripper_frame,
        clipped_world,
        clipped_gripper_frame,
    }
}

/// `scene_obs` of a scene state: defined once in proto, shared with serving.
pub use taco_proto::conventions::scene_obs;

/// The camera stream of a raw topic: `taco/r1/camera/static/rgb` → `static/rgb`.
pub fn camera_stream(topic: &str) -> Option<&str> {
    let (_, rest) = topic.split_once("/camera/")?;
    (rest.ends_with("/rgb") || rest.ends_with("/depth")).then_some(rest)
}

/// How far past the last robot state the grid may end (rounding of producer periods).
const GRID_SLACK_NS: u64 = 1_000_000;

/// The grid time of step `k`.
fn grid_ns(t0: u64, rate_hz: u32, k: u64) -> u64 {
    t0 + (u128::from(k) * 1_000_000_000 / u128::from(rate_hz)) as u64
}

/// Index of the stamp nearest to `t` in sorted `stamps` (ties go to the earlier).
fn nearest(stamps: &[u64], t: u64) -> Option<usize> {
    if stamps.is_empty() {
        return None;
    }
    let i = stamps.partition_point(|&s| s < t);
    if i == 0 {
        return Some(0);
    }
    if i == stamps.len() {
        return Some(i - 1);
    }
    Some(if t - stamps[i - 1] <= stamps[i] - t {
        i - 1
    } else {
        i
    })
}

/// Index of the last stamp strictly before `t`.
fn last_before(stamps: &[u64], t: u64) -> Option<usize> {
    stamps.partition_point(|&s| s < t).checked_sub(1)
}

fn open_messages(path: &Path) -> Result<mcap::io::MessageReader<BufReader<File>>, DeriveError> {
    let file = File::open(path).map_err(io_err("opening", path))?;
    Ok(mcap::io::MessageReader::new(BufReader::with_capacity(
        1 << 20,
        file,
    )))
}

fn encoding_of<'c>(channel: &'c mcap::Channel<'_>) -> &'c str {
    channel
        .metadata
        .get(ZENOH_ENCODING_KEY)
        .map_or("", String::as_str)
}

/// What the first pass learns about a raw episode.
#[derive(Debug, Default)]
struct Scan {
    states: Vec<(u64, RobotState)>,
    commands: Vec<(u64, EeCommand)>,
    scenes: Vec<(u64, Vec<f64>)>,
    scene_fields: Vec<String>,
    /// Stream → (stamp, ordinal in the file) sorted by stamp.
    frames: BTreeMap<String, Vec<(u64, u64)>>,
    unreadable: u64,
    sha256: String,
    bytes: u64,
}

fn scan(path: &Path) -> Result<Scan, DeriveError> {
    let file = File::open(path).map_err(io_err("opening", path))?;
    let mut hashing = Hashing::new(BufReader::with_capacity(1 << 20, file));
    let mut out = Scan::default();
    let reader = mcap::io::MessageReader::new(&mut hashing);
    for m in reader {
        let m = m.map_err(|e| DeriveError::Read {
            path: path.to_owned(),
            reason: e.to_string(),
        })?;
        let topic = m.channel.topic.as_str();
        let encoding = encoding_of(&m.channel);
        if let Some(stream) = camera_stream(topic) {
            let v = out.frames.entry(stream.to_owned()).or_default();
            let ordinal = v.len() as u64;
            v.push((m.publish_time, ordinal));
        } else if topic.ends_with("/robot/state") {
            match taco_proto::decode::<RobotState>(encoding, &m.data) {
                Ok(s) => out.states.push((s.stamp_ns, s)),
                Err(_) => out.unreadable += 1,
            }
        } else if topic.ends_with("/robot/cmd") {
            match taco_proto::decode::<EeCommand>(encoding, &m.data) {
                Ok(c) => out.commands.push((c.stamp_ns, c)),
                Err(_) => out.unreadable += 1,
            }
        } else if topic.ends_with("/sim/scene") {
            match taco_proto::decode::<SceneState>(encoding, &m.data) {
                Ok(s) => {
                    let (names, values) = scene_obs(&s);
                    if out.scene_fields.is_empty() {
                        out.scene_fields = names;
                    }
                    // A state with another layout cannot share a column layout: skipped.
                    if values.len() == out.scene_fields.len() {
                        out.scenes.push((s.stamp_ns, values));
                    } else {
                        out.unreadable += 1;
                    }
                }
                Err(_) => out.unreadable += 1,
            }
        }
    }
    // The reader stops at the end of the data section; hash the summary too.
    std::io::copy(&mut hashing, &mut std::io::sink()).map_err(io_err("reading", path))?;
    out.states.sort_by_key(|(t, _)| *t);
    out.commands.sort_by_key(|(t, _)| *t);
    out.scenes.sort_by_key(|(t, _)| *t);
    for v in out.frames.values_mut() {
        v.sort_unstable();
    }
    out.bytes = hashing.bytes_read();
    out.sha256 = hashing.finish();
    Ok(out)
}

fn target_of_command(c: &EeCommand) -> Target {
    Target {
        pos_m: c.base_from_tcp.pos_m,
        quat_xyzw: c.base_from_tcp.quat_xyzw,
        gripper: f64::from(c.gripper_action),
    }
}

fn target_of_state(s: &RobotState) -> Target {
    Target {
        pos_m: s.base_from_tcp.pos_m,
        quat_xyzw: s.base_from_tcp.quat_xyzw,
        gripper: f64::from(s.gripper_action),
    }
}

/// The steps of an episode, without images (pure: the first pass's facts in, steps out).
#[derive(Debug, Default)]
struct Plan {
    steps: Vec<DerivedStep>,
    /// Stream → frame ordinal per step.
    frame_of_step: BTreeMap<String, Vec<u64>>,
    clipped_world: [u64; 6],
    clipped_gripper: [u64; 6],
}

fn plan(scan: &Scan, rate_hz: u32, path: &Path) -> Result<Plan, DeriveError> {
    let state_stamps: Vec<u64> = scan.states.iter().map(|(t, _)| *t).collect();
    let cmd_stamps: Vec<u64> = scan.commands.iter().map(|(t, _)| *t).collect();
    let scene_stamps: Vec<u64> = scan.scenes.iter().map(|(t, _)| *t).collect();
    let (Some(&t0), Some(&t_end)) = (state_stamps.first(), state_stamps.last()) else {
        return Err(DeriveError::NoStates(path.to_owned()));
    };
    let scale = action_scale(rate_hz);
    let frame_stamps: BTreeMap<&str, Vec<u64>> = scan
        .frames
        .iter()
        .map(|(k, v)| (k.as_str(), v.iter().map(|(t, _)| *t).collect()))
        .collect();
    let mut out = Plan::default();
    let mut prev: Option<Target> = None;
    let mut k = 0u64;
    loop {
        let t = grid_ns(t0, rate_hz, k);
        // A millisecond of slack: producers' periods are rounded to whole nanoseconds, so
        // "every second tick" may sit a few ns past the exact grid.
        if t > t_end + GRID_SLACK_NS {
            break;
        }
        let t_next = grid_ns(t0, rate_hz, k + 1);
        let si = nearest(&state_stamps, t).unwrap_or(0);
        let (state_ns, state) = &scan.states[si];
        let (target, command_ns) = match last_before(&cmd_stamps, t_next) {
            Some(ci) => (
                target_of_command(&scan.commands[ci].1),
                Some(cmd_stamps[ci]),
            ),
            None => (target_of_state(state), None),
        };
        // k = 0: the target in effect before the grid starts, or the measured pose.
        let before = *prev.get_or_insert_with(|| match last_before(&cmd_stamps, t) {
            Some(ci) => target_of_command(&scan.commands[ci].1),
            None => target_of_state(state),
        });
        let rel = relative_actions(&before, &target, scale);
        for i in 0..6 {
            out.clipped_world[i] += u64::from(rel.clipped_world[i]);
            out.clipped_gripper[i] += u64::from(rel.clipped_gripper_frame[i]);
        }
        prev = Some(target);
        let (scene_obs, scene_ns) = match nearest(&scene_stamps, t) {
            Some(i) => (scan.scenes[i].1.clone(), Some(scene_stamps[i])),
            None => (Vec::new(), None),
        };
        let mut alignment = BTreeMap::new();
        for (stream, stamps) in &frame_stamps {
            if let Some(i) = nearest(stamps, t) {
                alignment.insert((*stream).to_owned(), stamps[i].abs_diff(t) as f64 / 1e6);
                out.frame_of_step
                    .entry((*stream).to_owned())
                    .or_default()
                    .push(scan.frames[*stream][i].1);
            }
        }
        out.steps.push(DerivedStep {
            stamp_ns: t,
            seq: k,
            robot_obs: robot_obs(state).to_vec(),
            scene_obs,
            actions: target.to_action().to_vec(),
            rel_actions_world: rel.world.to_vec(),
            rel_actions_gripper: rel.gripper_frame.to_vec(),
            robot_state_stamp_ns: *state_ns,
            command_stamp_ns: command_ns,
            scene_stamp_ns: scene_ns,
            camera_alignment_ms: alignment,
        });
        k += 1;
    }
    Ok(out)
}

/// A frame ready for the derived file.
#[derive(Debug, Clone)]
struct Frame {
    encoding: String,
    publish_ns: u64,
    payload: Vec<u8>,
}

/// Resizes an image message to `(w, h)`; returns a `foxglove.RawImage` (rgb8, or 16UC1 for
/// depth) by the one frame pipeline (`taco_dataset::frames`): colour filtered, depth the
/// nearest pixel, so no depth is invented between an edge and the background.
pub fn resize_image(encoding: &str, payload: &[u8], (w, h): (u32, u32)) -> Result<Vec<u8>, String> {
    // A compressed frame of a depth stream would be a 16-bit PNG; colour otherwise.
    let (pixels, timestamp, frame_id) =
        frames::decode_wire(encoding, payload, false).map_err(|e| e.to_string())?;
    let (pixel_encoding, data) = frames::resize(pixels, w, h)
        .map_err(|e| e.to_string())?
        .into_raw();
    let bpp = if pixel_encoding == "16UC1" { 2 } else { 3 };
    RawImage {
        timestamp,
        frame_id,
        width: w,
        height: h,
        encoding: pixel_encoding.to_owned(),
        step: w * bpp,
        data: data.into(),
    }
    .encode()
    .map_err(|e| e.to_string())
}

/// What deriving one episode produced.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeDerived {
    pub entry: DerivedEntry,
    pub path: PathBuf,
    /// Raw messages that could not be decoded (skipped).
    pub unreadable: u64,
}

/// Derives one raw episode into `out`.
pub fn derive_episode(
    raw: &Path,
    id: &EpisodeId,
    out: &Path,
    config: &DeriveConfig,
) -> Result<EpisodeDerived, DeriveError> {
    config.validate()?;
    let scan = scan(raw)?;
    let plan = plan(&scan, config.rate_hz, raw)?;
    // Stream → frame ordinal → steps that use it.
    let mut wanted: BTreeMap<String, BTreeMap<u64, Vec<u64>>> = BTreeMap::new();
    for (stream, ordinals) in &plan.frame_of_step {
        let by_frame = wanted.entry(stream.clone()).or_default();
        for (k, o) in ordinals.iter().enumerate() {
            by_frame.entry(*o).or_default().push(k as u64);
        }
    }
    let streams: BTreeSet<String> = wanted.keys().cloned().collect();
    let mut writer = EpisodeWriter::create_replacing(out)?;
    let mut pending: BTreeMap<u64, BTreeMap<String, Frame>> = BTreeMap::new();
    let mut next_step = 0u64;
    let mut ordinals: BTreeMap<String, u64> = BTreeMap::new();
    let read_err = |e: mcap::McapError| DeriveError::Read {
        path: raw.to_owned(),
        reason: e.to_string(),
    };
    let emit = |writer: &mut EpisodeWriter,
                pending: &mut BTreeMap<u64, BTreeMap<String, Frame>>,
                next_step: &mut u64,
                all: bool|
     -> Result<(), DeriveError> {
        while let Some(step) = plan.steps.get(*next_step as usize) {
            let ready = pending
                .get(next_step)
                .is_some_and(|f| f.len() == streams.len());
            if !ready && !all {
                break;
            }
            let frames = pending.remove(next_step).unwrap_or_default();
            let bytes = step.encode()?;
            let t = step.stamp_ns;
            writer.write(STEP_TOPIC, DerivedStep::ENCODING, t, t, step.seq, &bytes)?;
            for (stream, f) in frames {
                let topic = derived::camera_topic(&stream);
                writer.write(&topic, &f.encoding, t, f.publish_ns, step.seq, &f.payload)?;
            }
            *next_step += 1;
        }
        Ok(())
    };
    for m in open_messages(raw)? {
        let m = m.map_err(read_err)?;
        let Some(stream) = camera_stream(&m.channel.topic) else {
            continue;
        };
        let ordinal = ordinals.entry(stream.to_owned()).or_default();
        let o = *ordinal;
        *ordinal += 1;
        let Some(steps) = wanted.get(stream).and_then(|w| w.get(&o)) else {
            continue;
        };
        let encoding = encoding_of(&m.channel);
        let camera = stream.split('/').next().unwrap_or_default();
        let frame = match config.resize.get(camera) {
            Some(size) => Frame {
                encoding: RawImage::ENCODING.to_owned(),
                publish_ns: m.publish_time,
                payload: resize_image(encoding, &m.data, *size).map_err(|reason| {
                    DeriveError::Image {
                        stream: stream.to_owned(),
                        reason,
                    }
                })?,
            },
            None => Frame {
                encoding: encoding.to_owned(),
                publish_ns: m.publish_time,
                payload: m.data.into_owned(),
            },
        };
        for k in steps {
            pending
                .entry(*k)
                .or_default()
                .insert(stream.to_owned(), frame.clone());
        }
        emit(&mut writer, &mut pending, &mut next_step, false)?;
    }
    emit(&mut writer, &mut pending, &mut next_step, true)?;
    let (pos, rot) = config.scale();
    let json = |v: serde_json::Value| v.to_string();
    let metadata = BTreeMap::from([
        ("episode_id".to_owned(), id.to_string()),
        ("source_sha256".to_owned(), scan.sha256.clone()),
        ("source_bytes".to_owned(), scan.bytes.to_string()),
        ("rate_hz".to_owned(), config.rate_hz.to_string()),
        ("steps".to_owned(), plan.steps.len().to_string()),
        ("params".to_owned(), json(config.params())),
        ("scene_obs_fields".to_owned(), json(serde_json::json!(scan.scene_fields))),
        (
            "robot_obs_fields".to_owned(),
            "tcp_pos(3) tcp_euler_xyz(3) gripper_width_m(1) joint_positions_rad(7) gripper_action(1)"
                .to_owned(),
        ),
        (
            "actions".to_owned(),
            format!("absolute target [x y z roll pitch yaw gripper]; relative: /{pos} m, /{rot} rad, clipped to [-1, 1]"),
        ),
        ("clipped_world".to_owned(), json(serde_json::json!(plan.clipped_world))),
        ("clipped_gripper".to_owned(), json(serde_json::json!(plan.clipped_gripper))),
        ("unreadable_raw_messages".to_owned(), scan.unreadable.to_string()),
        (
            "software".to_owned(),
            concat!("taco ", env!("CARGO_PKG_VERSION")).to_owned(),
        ),
    ]);
    let finished = writer.finish_with_record(DERIVED_RECORD, metadata)?;
    Ok(EpisodeDerived {
        entry: DerivedEntry {
            episode_id: id.to_string(),
            source_bytes: scan.bytes,
            source_mtime_ns: mtime_ns(raw)?,
            source_sha256: scan.sha256,
            derived_bytes: finished.bytes,
            steps: plan.steps.len() as u64,
            clipped_world: plan.clipped_world.to_vec(),
            clipped_gripper: plan.clipped_gripper.to_vec(),
        },
        path: finished.path,
        unreadable: scan.unreadable,
    })
}

fn mtime_ns(path: &Path) -> Result<u64, DeriveError> {
    let meta = std::fs::metadata(path).map_err(io_err("reading the metadata of", path))?;
    Ok(meta
        .modified()
        .ok()
        .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_nanos() as u64))
}

/// What happened to one episode in a dataset run.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    Derived(EpisodeDerived),
    Unchanged,
    Excluded,
    Failed(String),
}

/// A dataset run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DeriveReport {
    pub outcomes: BTreeMap<String, Outcome>,
    /// Derived files removed (their episode was excluded or is gone).
    pub removed: Vec<String>,
    pub stats: DerivedStats,
    pub raw_bytes_read: u64,
    pub wall_s: f64,
}

impl DeriveReport {
    pub fn count(&self, f: impl Fn(&Outcome) -> bool) -> usize {
        self.outcomes.values().filter(|o| f(o)).count()
    }
}

/// Finished raw episodes of a dataset, by id.
fn raw_episodes(layout: &DatasetLayout) -> Vec<EpisodeId> {
    let mut ids: Vec<EpisodeId> = std::fs::read_dir(layout.raw_dir())
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            name.strip_suffix(".mcap")?.parse().ok()
        })
        .collect();
    ids.sort();
    ids
}

/// Derives every new or changed episode of `layout` at `config.rate_hz`, skips excluded ones,
/// and rewrites `stats.json`. Episodes are derived in parallel on [`DeriveConfig::jobs`]
/// threads; `progress(done, total, episode)` as each finishes. One bad episode is reported in
/// its outcome and does not stop the others.
pub fn derive_dataset(
    layout: &DatasetLayout,
    config: &DeriveConfig,
    mut progress: impl FnMut(usize, usize, &str),
) -> Result<DeriveReport, DeriveError> {
    config.validate()?;
    let wall = Instant::now();
    let dir = layout.derived_dir(config.rate_hz);
    let stats_path = dir.join(STATS_FILE);
    let params = config.params();
    let previous = match DerivedStats::read(&stats_path) {
        Ok(Some(s)) if s.params == params && !config.force => s.episodes,
        Ok(_) => BTreeMap::new(),
        // An unreadable record only costs a full derivation.
        Err(e) => {
            tracing::warn!(error = %e, "stats.json unreadable: deriving everything");
            BTreeMap::new()
        }
    };
    let ids = raw_episodes(layout);
    let mut report = DeriveReport::default();
    let mut entries: BTreeMap<String, DerivedEntry> = BTreeMap::new();
    // What each episode needs, decided here; the derivations themselves run on workers.
    let mut todo: Vec<&EpisodeId> = Vec::new();
    for id in &ids {
        let key = id.to_string();
        let raw = layout.raw(id);
        let out = layout.derived(config.rate_hz, id);
        let excluded = match Sidecar::read(&layout.sidecar(id)) {
            Ok(s) => s.is_some_and(|s| s.excluded),
            Err(e) => {
                report.outcomes.insert(key, Outcome::Failed(e.to_string()));
                continue;
            }
        };
        if excluded {
            if out.exists() {
                std::fs::remove_file(&out).map_err(io_err("removing", &out))?;
                report.removed.push(key.clone());
            }
            report.outcomes.insert(key, Outcome::Excluded);
            continue;
        }
        if let Some(prev) = previous.get(&key)
            && out.exists()
            && unchanged(&raw, prev)
        {
            entries.insert(key.clone(), prev.clone());
            report.outcomes.insert(key, Outcome::Unchanged);
            continue;
        }
        todo.push(id);
    }
    let total = todo.len();
    progress(0, total, "");
    let jobs = config.jobs().min(total.max(1));
    let queue = Mutex::new(todo.into_iter());
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            let tx = tx.clone();
            let queue = &queue;
            scope.spawn(move || {
                loop {
                    let next = queue.lock().unwrap_or_else(PoisonError::into_inner).next();
                    let Some(id) = next else { break };
                    let out = layout.derived(config.rate_hz, id);
                    let result = derive_episode(&layout.raw(id), id, &out, config);
                    if tx.send((id.to_string(), result)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        for (done, (key, result)) in rx.iter().enumerate() {
            progress(done + 1, total, &key);
            match result {
                Ok(d) => {
                    report.raw_bytes_read += 2 * d.entry.source_bytes;
                    tracing::info!(episode = %key, steps = d.entry.steps, "derived");
                    entries.insert(key.clone(), d.entry.clone());
                    report.outcomes.insert(key, Outcome::Derived(d));
                }
                Err(e) => {
                    tracing::error!(episode = %key, error = %e, "derivation failed");
                    report.outcomes.insert(key, Outcome::Failed(e.to_string()));
                }
            }
        }
    });
    // Derived files whose raw episode is gone (discarded to trash) go too.
    for name in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
        let Ok(name) = name.file_name().into_string() else {
            continue;
        };
        if let Some(stem) = name.strip_suffix(".mcap")
            && !report.outcomes.contains_key(stem)
        {
            let path = dir.join(&name);
            std::fs::remove_file(&path).map_err(io_err("removing", &path))?;
            report.removed.push(stem.to_owned());
        }
    }
    report.stats = dataset_stats(layout, config, params, entries)?;
    if !report.stats.episodes.is_empty() || stats_path.exists() {
        report.stats.write(&stats_path)?;
    }
    report.wall_s = wall.elapsed().as_secs_f64();
    Ok(report)
}

/// Whether the raw file is still the one `prev` was derived from: same size and mtime, or
/// (when only the mtime changed, e.g. after a copy) the same SHA-256.
fn unchanged(raw: &Path, prev: &DerivedEntry) -> bool {
    let Ok(meta) = std::fs::metadata(raw) else {
        return false;
    };
    if meta.len() != prev.source_bytes {
        return false;
    }
    if mtime_ns(raw).is_ok_and(|m| m == prev.source_mtime_ns) {
        return true;
    }
    sha256_file(raw).is_ok_and(|h| h == prev.source_sha256)
}

/// Statistics over every derived episode, read back from the files (so they describe what is
/// on disk, whichever run derived it).
fn dataset_stats(
    layout: &DatasetLayout,
    config: &DeriveConfig,
    params: serde_json::Value,
    entries: BTreeMap<String, DerivedEntry>,
) -> Result<DerivedStats, DeriveError> {
    const FIELDS: [&str; 5] = [
        "robot_obs",
        "scene_obs",
        "actions",
        "rel_actions_world",
        "rel_actions_gripper",
    ];
    let mut columns: BTreeMap<&str, Vec<Vec<f64>>> = BTreeMap::new();
    let mut alignment: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut scene_obs_fields = Vec::new();
    let mut steps_total = 0;
    for id in entries.keys() {
        let Ok(id) = id.parse::<EpisodeId>() else {
            continue;
        };
        let path = layout.derived(config.rate_hz, &id);
        for step in derived::read_steps(&path)? {
            steps_total += 1;
            let values: [&[f64]; 5] = [
                &step.robot_obs,
                &step.scene_obs,
                &step.actions,
                &step.rel_actions_world,
                &step.rel_actions_gripper,
            ];
            for (field, v) in FIELDS.iter().zip(values) {
                let cols = columns.entry(field).or_default();
                if cols.is_empty() {
                    cols.resize(v.len(), Vec::new());
                }
                if cols.len() == v.len() {
                    for (c, x) in cols.iter_mut().zip(v) {
                        c.push(*x);
                    }
                }
            }
            for (stream, ms) in step.camera_alignment_ms {
                alignment.entry(stream).or_default().push(ms);
            }
        }
        if scene_obs_fields.is_empty() {
            scene_obs_fields = scene_fields_of(&path);
        }
    }
    let mut clip_counts: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for e in entries.values() {
        for (field, v) in [
            ("rel_actions_world", &e.clipped_world),
            ("rel_actions_gripper", &e.clipped_gripper),
        ] {
            let total = clip_counts.entry(field.to_owned()).or_insert(vec![0; 6]);
            for (t, c) in total.iter_mut().zip(v) {
                *t += c;
            }
        }
    }
    Ok(DerivedStats {
        version: STATS_VERSION,
        dataset: layout.name().to_owned(),
        rate_hz: config.rate_hz,
        params,
        episodes: entries,
        steps: steps_total,
        fields: columns
            .into_iter()
            .filter(|(_, c)| !c.is_empty())
            .map(|(k, mut c)| (k.to_owned(), FieldStats::from_columns(&mut c)))
            .collect(),
        clip_counts,
        scene_obs_fields,
        camera_alignment: alignment
            .into_iter()
            .map(|(k, mut v)| {
                v.sort_by(f64::total_cmp);
                let s = AlignmentStats {
                    p50_ms: derived::quantile_sorted(&v, 0.5),
                    p95_ms: derived::quantile_sorted(&v, 0.95),
                    max_ms: v.last().copied().unwrap_or(0.0),
                };
                (k, s)
            })
            .collect(),
    })
}

/// The `scene_obs_fields` of a derived file's `derived` record.
fn scene_fields_of(path: &Path) -> Vec<String> {
    taco_dataset::reader::metadata_records(path)
        .ok()
        .and_then(|r| serde_json::from_str(r.get(DERIVED_RECORD)?.get("scene_obs_fields")?).ok())
        .unwrap_or_default()
}
