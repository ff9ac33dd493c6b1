//! The first pass and the time grid: stamps, states and commands read and hashed from a raw
//! episode, then the steps planned on a grid `1/rate` apart (nearest states and frames, the
//! command in effect, relative actions), the planning pure (facts in, steps out, no images).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use crate::checksum::Hashing;
use taco_dataset::episode::ZENOH_ENCODING_KEY;
use taco_proto::conventions::robot_obs;
use taco_proto::{DerivedStep, EeCommand, RobotState, SceneState};

use super::actions::{Target, relative_actions, target_of_command, target_of_state};
use super::{DeriveError, io_err};

/// `scene_obs` of a scene state: defined once in proto, shared with serving.
pub use taco_proto::conventions::scene_obs;

/// The camera stream of a raw topic: `taco/r1/camera/static/rgb` → `static/rgb`.
pub fn camera_stream(topic: &str) -> Option<&str> {
    let (_, rest) = topic.split_once("/camera/")?;
    (rest.ends_with("/rgb") || rest.ends_with("/depth")).then_some(rest)
}

/// How far past the last robot state the grid may end (rounding of producer periods).
pub(super) const GRID_SLACK_NS: u64 = 1_000_000;

/// The grid time of step `k`.
pub(super) fn grid_ns(t0: u64, rate_hz: u32, k: u64) -> u64 {
    t0 + (u128::from(k) * 1_000_000_000 / u128::from(rate_hz)) as u64
}

/// Index of the stamp nearest to `t` in sorted `stamps` (ties go to the earlier).
pub(super) fn nearest(stamps: &[u64], t: u64) -> Option<usize> {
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
pub(super) fn last_before(stamps: &[u64], t: u64) -> Option<usize> {
    stamps.partition_point(|&s| s < t).checked_sub(1)
}

pub(super) fn open_messages(
    path: &Path,
) -> Result<mcap::io::MessageReader<BufReader<File>>, DeriveError> {
    let file = File::open(path).map_err(io_err("opening", path))?;
    Ok(mcap::io::MessageReader::new(BufReader::with_capacity(
        1 << 20,
        file,
    )))
}

pub(super) fn encoding_of<'c>(channel: &'c mcap::Channel<'_>) -> &'c str {
    channel
        .metadata
        .get(ZENOH_ENCODING_KEY)
        .map_or("", String::as_str)
}

/// What the first pass learns about a raw episode.
#[derive(Debug, Default)]
pub(super) struct Scan {
    pub(super) states: Vec<(u64, RobotState)>,
    pub(super) commands: Vec<(u64, EeCommand)>,
    pub(super) scenes: Vec<(u64, Vec<f64>)>,
    pub(super) scene_fields: Vec<String>,
    /// Stream → (stamp, ordinal in the file) sorted by stamp.
    pub(super) frames: BTreeMap<String, Vec<(u64, u64)>>,
    pub(super) unreadable: u64,
    pub(super) sha256: String,
    pub(super) bytes: u64,
    /// When the producers' clocks disagreed (see [`taco_dataset::clock`]): each stream's
    /// offsets to the recorder's clock, ms, by which its stamps were mapped onto that clock.
    pub(super) clock_offsets_ms: BTreeMap<String, Vec<f64>>,
}

/// Per stream (`robot/state`, `robot/cmd`, `sim/scene`, `camera/<stream>`): (stamp, receive
/// time) of each message kept, in the order kept.
type Clocks = BTreeMap<String, Vec<(u64, u64)>>;

fn clocked(clocks: &mut Clocks, stream: &str, stamp_ns: u64, log_ns: u64) {
    clocks
        .entry(stream.to_owned())
        .or_default()
        .push((stamp_ns, log_ns));
}

/// Where the producers' clocks disagree beyond the tolerance (a teleop started after a
/// wall-clock step, a camera on another machine), every stream's stamps go onto the
/// recorder's clock, so that the command in effect, the nearest frame and the nearest scene
/// are found in one time; else every stamp stays as its producer wrote it.
fn map_clocks(out: &mut Scan, clocks: &Clocks) {
    use taco_dataset::clock::{CLOCK_TOLERANCE_NS, offsets_ms, on_receiver_clock, stream_offsets};
    let offsets: BTreeMap<&str, Vec<i64>> = clocks
        .iter()
        .map(|(k, v)| (k.as_str(), stream_offsets(v)))
        .collect();
    let all = offsets.values().flatten();
    let (lo, hi) = all.fold((i64::MAX, i64::MIN), |(lo, hi), &o| (lo.min(o), hi.max(o)));
    if lo > hi || hi - lo <= CLOCK_TOLERANCE_NS {
        return;
    }
    let remap = |stamps: &mut dyn Iterator<Item = &mut u64>, stream: &str| {
        if let Some(o) = offsets.get(stream) {
            for (t, off) in stamps.zip(o) {
                *t = on_receiver_clock(*t, *off);
            }
        }
    };
    remap(&mut out.states.iter_mut().map(|(t, _)| t), "robot/state");
    remap(&mut out.commands.iter_mut().map(|(t, _)| t), "robot/cmd");
    remap(&mut out.scenes.iter_mut().map(|(t, _)| t), "sim/scene");
    for (stream, frames) in &mut out.frames {
        remap(
            &mut frames.iter_mut().map(|(t, _)| t),
            &format!("camera/{stream}"),
        );
    }
    out.clock_offsets_ms = offsets
        .iter()
        .map(|(k, o)| ((*k).to_owned(), offsets_ms(o)))
        .collect();
}

pub(super) fn scan(path: &Path) -> Result<Scan, DeriveError> {
    let file = File::open(path).map_err(io_err("opening", path))?;
    let mut hashing = Hashing::new(BufReader::with_capacity(1 << 20, file));
    let mut out = Scan::default();
    let mut clocks = Clocks::new();
    let reader = mcap::io::MessageReader::new(&mut hashing);
    for m in reader {
        let m = m.map_err(|source| DeriveError::Read {
            path: path.to_owned(),
            source,
        })?;
        let topic = m.channel.topic.as_str();
        let encoding = encoding_of(&m.channel);
        if let Some(stream) = camera_stream(topic) {
            let v = out.frames.entry(stream.to_owned()).or_default();
            let ordinal = v.len() as u64;
            v.push((m.publish_time, ordinal));
            clocked(
                &mut clocks,
                &format!("camera/{stream}"),
                m.publish_time,
                m.log_time,
            );
        } else if topic.ends_with("/robot/state") {
            match taco_proto::decode::<RobotState>(encoding, &m.data) {
                Ok(s) => {
                    clocked(&mut clocks, "robot/state", s.stamp_ns, m.log_time);
                    out.states.push((s.stamp_ns, s));
                }
                Err(_) => out.unreadable += 1,
            }
        } else if topic.ends_with("/robot/cmd") {
            match taco_proto::decode::<EeCommand>(encoding, &m.data) {
                Ok(c) => {
                    clocked(&mut clocks, "robot/cmd", c.stamp_ns, m.log_time);
                    out.commands.push((c.stamp_ns, c));
                }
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
                        clocked(&mut clocks, "sim/scene", s.stamp_ns, m.log_time);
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
    map_clocks(&mut out, &clocks);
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

/// The steps of an episode, without images (pure: the first pass's facts in, steps out).
#[derive(Debug, Default)]
pub(super) struct Plan {
    pub(super) steps: Vec<DerivedStep>,
    /// Stream → frame ordinal per step.
    pub(super) frame_of_step: BTreeMap<String, Vec<u64>>,
    pub(super) clipped_world: [u64; 6],
    pub(super) clipped_gripper: [u64; 6],
}

pub(super) fn plan(
    scan: &Scan,
    rate_hz: u32,
    scale: (f64, f64),
    path: &Path,
) -> Result<Plan, DeriveError> {
    let state_stamps: Vec<u64> = scan.states.iter().map(|(t, _)| *t).collect();
    let cmd_stamps: Vec<u64> = scan.commands.iter().map(|(t, _)| *t).collect();
    let scene_stamps: Vec<u64> = scan.scenes.iter().map(|(t, _)| *t).collect();
    let (Some(&t0), Some(&t_end)) = (state_stamps.first(), state_stamps.last()) else {
        return Err(DeriveError::NoStates(path.to_owned()));
    };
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
        let state = &scan.states[si].1;
        let (target, command_ns) = match last_before(&cmd_stamps, t_next) {
            Some(ci) => (
                target_of_command(&scan.commands[ci].1),
                Some(scan.commands[ci].1.stamp_ns),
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
            // The producers' own stamps, which name the messages used.
            robot_state_stamp_ns: state.stamp_ns,
            command_stamp_ns: command_ns,
            scene_stamp_ns: scene_ns,
            camera_alignment_ms: alignment,
        });
        k += 1;
    }
    Ok(out)
}
