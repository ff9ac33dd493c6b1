//! The arm's poses as a 3D viewer sees them. A teleoperated session is recorded over real
//! Zenoh on loopback (scripted operator → teleop → simulator → collector); the released
//! rerun-sdk's own `rerun mcap convert` turns a raw episode into an .rrd, and its chunk reader
//! (tests/python/rerun_transforms.py) says which transforms Rerun understood. Rerun must find
//! `base → tcp` on every robot state with the state's stamp and position, `base → target` and
//! `base → controller` while the operator moves the arm, and the gripper camera hanging off
//! `tcp`, so that its 3D view shows the arm moving with its cameras.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use taco_dataset::DatasetLayout;
use taco_proto::{RobotState, WireMessage};

/// Long enough for the operator's calibration gesture and one recorded episode with moves.
const SESSION_S: f64 = 22.0;

fn rerun_venv() -> PathBuf {
    let venv = taco_tests::workspace_root().join(".venv-rerun");
    assert!(
        venv.join("bin/rerun").exists(),
        "{} is missing: run `make setup`",
        venv.display()
    );
    venv
}

/// Converts `mcap` with Rerun's CLI (analytics off, in a config dir of the test's own) and
/// returns what Rerun's reader found per transform entity.
fn rerun_transforms(venv: &Path, mcap: &Path, scratch: &Path) -> serde_json::Value {
    let rrd = scratch.join("episode.rrd");
    let rerun = |args: &[&std::ffi::OsStr]| {
        let out = Command::new(venv.join("bin/rerun"))
            .args(args)
            .env("XDG_CONFIG_HOME", scratch.join("config"))
            .env("XDG_DATA_HOME", scratch.join("data"))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "rerun {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    rerun(&["analytics".as_ref(), "disable".as_ref()]);
    rerun(&[
        "mcap".as_ref(),
        "convert".as_ref(),
        mcap.as_os_str(),
        "-o".as_ref(),
        rrd.as_os_str(),
    ]);
    let script = taco_tests::workspace_root().join("tests/python/rerun_transforms.py");
    let out = Command::new(venv.join("bin/python"))
        .arg(&script)
        .arg(&rrd)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "rerun_transforms.py: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// The robot states of a raw episode (stamp → position), read with the `mcap` crate.
fn robot_states(mcap: &Path) -> BTreeMap<u64, [f64; 3]> {
    let bytes = std::fs::read(mcap).unwrap();
    let mut states = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == "taco/r1/robot/state" {
            let s = RobotState::decode(&m.data).unwrap();
            states.insert(s.stamp_ns, s.base_from_tcp.pos_m);
        }
    }
    states
}

fn rows(entity: &serde_json::Value) -> Vec<(u64, [f64; 3])> {
    entity["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            let t = r[1].as_array().unwrap();
            let t: Vec<f64> = t.iter().map(|v| v.as_f64().unwrap()).collect();
            (r[0].as_u64().unwrap(), [t[0], t[1], t[2]])
        })
        .collect()
}

fn frames(entity: &serde_json::Value) -> (serde_json::Value, serde_json::Value) {
    (entity["parent"].clone(), entity["child"].clone())
}

/// Largest distance between any position and the first one, metres.
fn spread(positions: impl Iterator<Item = [f64; 3]>) -> f64 {
    let mut first = None;
    let mut most: f64 = 0.0;
    for p in positions {
        let f = *first.get_or_insert(p);
        let d = ((p[0] - f[0]).powi(2) + (p[1] - f[1]).powi(2) + (p[2] - f[2]).powi(2)).sqrt();
        most = most.max(d);
    }
    most
}

#[tokio::test(flavor = "multi_thread")]
async fn rerun_places_the_tcp_target_controller_and_cameras_of_a_recorded_episode() {
    let venv = rerun_venv();
    let dir = tempfile::tempdir().unwrap();
    let recorded = taco_tests::record_teleoperated_session(dir.path(), SESSION_S, [6.0, 9.0])
        .await
        .collected;
    assert!(!recorded.finalized.is_empty(), "{recorded:?}");

    // The episode in which the arm moved most.
    let layout = DatasetLayout::new(dir.path(), "play").unwrap();
    let (raw, states) = recorded
        .finalized
        .iter()
        .map(|id| {
            let raw = layout.raw(&id.parse().unwrap());
            let states = robot_states(&raw);
            (raw, states)
        })
        .max_by(|a, b| spread(a.1.values().copied()).total_cmp(&spread(b.1.values().copied())))
        .unwrap();
    let moved_m = spread(states.values().copied());
    assert!(moved_m > 0.02, "the arm moved only {moved_m} m");

    let scratch = tempfile::tempdir().unwrap();
    let rr = rerun_transforms(&venv, &raw, scratch.path());
    let entity = |path: &str| {
        rr.get(path)
            .unwrap_or_else(|| panic!("Rerun has no transform entity {path}: {rr}"))
    };

    // base → tcp: one transform per state, at its stamp, at its position (Rerun keeps f32).
    let tcp = entity("/taco/r1/tf/tcp");
    assert_eq!(
        frames(tcp),
        (serde_json::json!(["base"]), serde_json::json!(["tcp"]))
    );
    let tcp_rows = rows(tcp);
    // Published beside each state, so the episode's start and stop may fall between the two.
    assert!(
        tcp_rows.len().abs_diff(states.len()) <= 2,
        "{} tcp transforms for {} states",
        tcp_rows.len(),
        states.len()
    );
    let (first, last) = (
        *states.keys().next().unwrap(),
        *states.keys().next_back().unwrap(),
    );
    for (stamp_ns, t) in tcp_rows.iter().filter(|r| (first..=last).contains(&r.0)) {
        let p = states
            .get(stamp_ns)
            .unwrap_or_else(|| panic!("a tcp transform at {stamp_ns} without a state"));
        let err = (0..3).map(|i| (t[i] - p[i]).abs()).fold(0.0, f64::max);
        assert!(err < 1e-6, "tcp at {stamp_ns}: {t:?} vs the state's {p:?}");
    }
    let tcp_moved = spread(tcp_rows.iter().map(|r| r.1));
    assert!(
        (tcp_moved - moved_m).abs() < 1e-6,
        "Rerun's tcp moved {tcp_moved} m, the states {moved_m} m"
    );

    // base → target while the operator moves the arm, near where the arm went.
    let target = entity("/taco/r1/tf/target");
    assert_eq!(
        frames(target),
        (serde_json::json!(["base"]), serde_json::json!(["target"]))
    );
    let target_rows = rows(target);
    assert!(target_rows.len() > 10, "{} targets", target_rows.len());
    assert!(spread(target_rows.iter().map(|r| r.1)) > 0.01);

    // base → controller, placed by the clutch: it starts at the TCP when engaging and moves.
    let controller = entity("/taco/r1/tf/controller");
    assert_eq!(
        frames(controller),
        (
            serde_json::json!(["base"]),
            serde_json::json!(["controller"])
        )
    );
    let controller_rows = rows(controller);
    assert!(
        controller_rows.len() > 10,
        "{} controller poses",
        controller_rows.len()
    );
    assert!(spread(controller_rows.iter().map(|r| r.1)) > 0.01);

    // The cameras hang off the frames the transforms move: the gripper camera off `tcp`.
    let gripper = entity("/taco/r1/camera/gripper/extrinsics");
    assert_eq!(gripper["parent"], serde_json::json!(["tcp"]));
    let fixed = entity("/taco/r1/camera/static/extrinsics");
    assert_eq!(fixed["parent"], serde_json::json!(["base"]), "{fixed}");
}
