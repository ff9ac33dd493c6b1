//! The whole recording pipeline over real Zenoh on loopback: the scripted operator's VR stream
//! → teleop (calibration, clutch, safety) → the simulator → the collector, for a session of
//! several episodes started and stopped by the operator's menu button; then `taco derive` at
//! 15 Hz with resizing. The Python `mcap` package (and mcap-protobuf-support) reads every raw
//! and derived episode with no taco code, and numpy recomputes the relative actions from the
//! raw commands and finds the derived ones.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::process::Command;

use taco_collector::derive::{self, DeriveConfig, Outcome};
use taco_dataset::{DatasetLayout, Sidecar};

/// Several episodes: the scripted operator started exactly 3 tasks in it on a quiet machine and
/// 2 under a loaded `make test` (calibration and moves run in closed loop with teleop, so they
/// stretch with the machine). The session's end may cut the last episode short.
const SESSION_S: f64 = 45.0;

#[tokio::test(flavor = "multi_thread")]
async fn a_teleoperated_session_is_recorded_derived_and_read_by_python() {
    let python = taco_tests::require_python();
    let dir = tempfile::tempdir().unwrap();
    let taco_tests::Session {
        sim,
        collected: recorded,
    } = taco_tests::record_teleoperated_session(dir.path(), SESSION_S, [6.0, 9.0]).await;
    assert!(sim.operator_tasks_started >= 2, "{sim:?}");
    assert!(
        recorded.finalized.len() >= 2,
        "several episodes expected: {recorded:?}"
    );
    assert!(recorded.failed.is_empty(), "{recorded:?}");

    let layout = DatasetLayout::new(dir.path(), "play").unwrap();
    // Live sidecars: an honest cadence with the calibration recorded. The session's end may
    // stop the last episode (ids sort by start time) within a second of its start.
    let last = recorded.finalized.iter().max().cloned();
    for id in &recorded.finalized {
        let sidecar = Sidecar::read(&layout.sidecar(&id.parse().unwrap()))
            .unwrap()
            .unwrap();
        assert_eq!(sidecar.source, "collector");
        assert!(sidecar.calibration_id.is_some(), "{sidecar:?}");
        let cadence = sidecar.cadence.unwrap();
        let states = cadence.channels["taco/r1/robot/state"].messages;
        let least = if Some(id) == last.as_ref() { 0 } else { 30 };
        assert!(states > least, "{id}: {states} robot states");
    }

    let config = DeriveConfig {
        resize: [
            ("static".to_owned(), (64, 48)),
            ("gripper".to_owned(), (32, 32)),
        ]
        .into(),
        ..DeriveConfig::default()
    };
    let report = derive::derive_dataset(&layout, &config, |_, _, _| {}).unwrap();
    let derived: Vec<&String> = report
        .outcomes
        .iter()
        .filter(|(_, o)| matches!(o, Outcome::Derived(_)))
        .map(|(id, _)| id)
        .collect();
    assert!(
        derived.len()
            >= recorded
                .finalized
                .len()
                .saturating_sub(recorded.discarded.len()),
        "{:?}",
        report.outcomes
    );

    let script = taco_tests::workspace_root().join("tests/python/check_derived.py");
    let out = Command::new(&python)
        .arg(&script)
        .arg(layout.dir())
        .arg("15")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "python failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let episodes = v["episodes"].as_object().unwrap();
    assert_eq!(episodes.len(), derived.len());
    let mut moving = 0;
    for (id, ep) in episodes {
        let counts = ep["counts"].as_object().unwrap();
        for topic in [
            "taco/r1/robot/state",
            "taco/r1/vr/controller",
            "taco/r1/sim/scene",
            "taco/r1/camera/static/rgb",
            "taco/r1/camera/gripper/depth",
            "taco/r1/teleop/status",
        ] {
            assert!(counts[topic].as_u64().unwrap() > 0, "{id}: no {topic}");
        }
        assert_eq!(
            ep["metadata"],
            serde_json::json!(["cadence", "episode", "episode_start"])
        );
        // Every recorded image decoded, at the simulator's sizes.
        let images = ep["images"].as_object().unwrap();
        assert_eq!(images.len(), 4, "{id}");
        for (topic, info) in images {
            assert_eq!(info["decoded"], counts[topic], "{id} {topic}");
            assert_eq!(info["sizes"].as_array().unwrap().len(), 1, "{id} {topic}");
        }
        // One resized frame per step per stream.
        let steps = ep["steps"].as_u64().unwrap();
        assert!(steps > 15, "{id}: {steps} steps");
        for (topic, size) in [
            ("camera/static/rgb", [64, 48]),
            ("camera/static/depth", [64, 48]),
            ("camera/gripper/rgb", [32, 32]),
        ] {
            let f = &ep["frames"][topic];
            assert_eq!(f["count"], steps, "{id} {topic}");
            let s = &f["sizes"][0];
            assert_eq!([s[0].as_u64().unwrap(), s[1].as_u64().unwrap()], size);
        }
        // numpy's relative actions from the raw commands are the derived ones.
        let err = ep["max_rel_action_error"].as_f64().unwrap();
        assert!(err < 1e-9, "{id}: relative actions differ by {err}");
        assert!(ep["max_action_position_error_m"].as_f64().unwrap() < 1e-12);
        moving += ep["steps_moving"].as_u64().unwrap();
    }
    // The operator really moved the robot through teleop during the episodes.
    assert!(moving > 10, "only {moving} steps with motion");
    assert_eq!(
        v["stats_fields"],
        serde_json::json!([
            "actions",
            "rel_actions_gripper",
            "rel_actions_world",
            "robot_obs",
            "scene_obs"
        ])
    );
}
