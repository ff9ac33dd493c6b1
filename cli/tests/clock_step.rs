//! A stepped wall clock, injected through the clock seam (`TACO_CLOCK_STEP_S`; CI cannot
//! `date -s`): three processes on one host each started on another clock, as after an NTP step
//! between their starts — teleop an hour behind the simulator, the collector 2.5 s ahead of
//! it. The operator still calibrates and records through teleop (every service judges
//! freshness by its own receive times); the collector measures each producer on its own clock
//! (no episode flagged for the step, the offsets it found in the cadence report); derivation
//! finds the command in effect in one time (targets follow the arm), keeps the producers'
//! stamps as the names of the messages it used, and nothing in it goes backwards.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

mod common;

use std::process::{Child, Stdio};
use std::time::Duration;

use taco_collector::derive::{self, DeriveConfig, Outcome};
use taco_dataset::{DatasetLayout, Sidecar};

const HOUR_S: f64 = 3600.0;

fn spawn(args: &[&str], endpoint: &str, step_s: f64) -> Child {
    common::taco()
        .args(args)
        .args(["--zenoh-auto-endpoint", endpoint])
        .env("TACO_CLOCK_STEP_S", step_s.to_string())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap()
}

#[test]
fn processes_started_on_stepped_clocks_record_and_derive_honestly() {
    let dir = tempfile::tempdir().unwrap();
    let endpoint = format!("tcp/127.0.0.1:{}", common::free_port());
    let d = |p: &str| dir.path().join(p).display().to_string();
    let (cal, data) = (d("calibration"), d("data"));
    let mut collector = spawn(
        &["collect", "--root", &data, "--duration-s", "34"],
        &endpoint,
        2.5,
    );
    let mut teleop = spawn(
        &[
            "teleop",
            "--calibration-dir",
            &cal,
            "--recalibrate",
            "--duration-s",
            "36",
        ],
        &endpoint,
        -HOUR_S,
    );
    let mut sim = spawn(
        &[
            "sim",
            "--operator",
            "--seed",
            "4",
            "--episode-s",
            "8",
            "10",
            "--duration-s",
            "36",
        ],
        &endpoint,
        0.0,
    );
    common::wait_ok(&mut collector, Duration::from_secs(60), "the collector");
    common::wait_ok(&mut teleop, Duration::from_secs(20), "teleop");
    common::wait_ok(&mut sim, Duration::from_secs(20), "the simulator");

    let layout = DatasetLayout::new(dir.path().join("data").as_path(), "play").unwrap();
    let mut sidecars: Vec<Sidecar> = std::fs::read_dir(layout.meta_dir())
        .unwrap()
        .map(|f| f.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .map(|p| Sidecar::read(&p).unwrap().unwrap())
        .collect();
    sidecars.sort_by(|a, b| a.episode_id.cmp(&b.episode_id));
    assert!(!sidecars.is_empty(), "no episode recorded");
    for sc in &sidecars {
        let cadence = sc.cadence.as_ref().unwrap();
        // Before the mapping every stream was flagged: the hour (or 2.5 s) showed as a gap
        // between the window's end and the last stamp. (A loaded machine may still delay a
        // frame past two periods; no gap may come near a second.)
        for (topic, ch) in &cadence.channels {
            if ch.target_hz.is_some() {
                assert!(
                    ch.worst_gap_ms < 1000.0,
                    "{}: {topic}: {ch:?}",
                    sc.episode_id
                );
            }
        }
        if !sc.flags.is_empty() {
            eprintln!(
                "{}: flags not from the clocks: {:?}",
                sc.episode_id, sc.flags
            );
        }
        let offset_ms = |topic: &str| cadence.channels[topic].clock_offsets_ms.clone();
        for topic in [
            "taco/r1/teleop/status",
            "taco/r1/robot/state",
            "taco/r1/camera/static/rgb",
        ] {
            let offsets = offset_ms(topic);
            assert_eq!(offsets.len(), 1, "{topic}: {offsets:?}");
            let want = if topic.ends_with("teleop/status") {
                3_602_500.0
            } else {
                2_500.0
            };
            assert!((offsets[0] - want).abs() < 100.0, "{topic}: {offsets:?}");
        }
        let states = &cadence.channels["taco/r1/robot/state"];
        assert!(
            states.messages > 100 && states.worst_gap_ms < 100.0,
            "{states:?}"
        );
    }

    // Derivation: the command in effect found in one time.
    let report = derive::derive_dataset(&layout, &DeriveConfig::default(), |_, _, _| {}).unwrap();
    let mut moving_steps = 0;
    for (id, outcome) in &report.outcomes {
        assert!(matches!(outcome, Outcome::Derived(_)), "{id}: {outcome:?}");
        let path = layout.derived(15, &id.parse().unwrap());
        let steps = taco_dataset::derived::read_steps(&path).unwrap();
        let records = taco_dataset::reader::metadata_records(&path).unwrap();
        let meta = &records[taco_dataset::derived::DERIVED_RECORD];
        assert!(meta.contains_key("clock_offsets_ms"), "{id}: {meta:?}");
        assert!(
            steps.windows(2).all(|w| w[1].stamp_ns > w[0].stamp_ns),
            "{id}"
        );
        let mut errors_m = Vec::new();
        let mut commands_used = std::collections::BTreeSet::new();
        for s in &steps {
            let Some(cmd_ns) = s.command_stamp_ns else {
                continue;
            };
            // The producers' stamps are kept: teleop's an hour behind the robot's.
            let behind_s = (s.robot_state_stamp_ns as f64 - cmd_ns as f64) / 1e9;
            assert!((behind_s - HOUR_S).abs() < 5.0, "{id}: {behind_s} s");
            commands_used.insert(cmd_ns);
            let e: f64 = (0..3)
                .map(|i| (s.actions[i] - s.robot_obs[i]).powi(2))
                .sum::<f64>()
                .sqrt();
            errors_m.push(e);
        }
        if commands_used.len() > 15 {
            moving_steps += commands_used.len();
            errors_m.sort_by(f64::total_cmp);
            let median = errors_m[errors_m.len() / 2];
            // Mapped into one time, the target in effect leads the measured arm by a step or
            // two; taken an hour apart it was the episode's last command for every step.
            assert!(median < 0.02, "{id}: median target-to-arm {median:.3} m");
        }
    }
    assert!(
        moving_steps > 15,
        "the operator moved the arm through teleop in no episode"
    );
}
