//! `taco sim generate`: episodes delimited by the operator's menu presses, written as raw
//! MCAP with every topic of a live recording, deterministic per seed and start time.

use std::collections::BTreeMap;

use taco_proto::{RobotState, SceneState, WireMessage};
use taco_sim::generate::{GenerateArgs, generate};

fn args(out: &std::path::Path, seed: u64, minutes: f64) -> GenerateArgs {
    GenerateArgs {
        minutes,
        seed,
        out: out.to_owned(),
        dataset: "play".into(),
        robot: "r1".into(),
        start_unix_s: Some(1_797_206_400),
        episode_s: vec![10.0, 20.0],
    }
}

#[test]
fn episodes_hold_every_topic_at_its_rate_with_metadata_and_repeat_per_seed() {
    let dir = tempfile::tempdir().unwrap();
    let report = generate(&args(dir.path(), 5, 1.0), |_, _| {}).unwrap();
    assert!(
        report.episodes.len() >= 2,
        "{} episodes",
        report.episodes.len()
    );
    assert!((report.sim_s - 60.0).abs() < 0.1);
    let raw = dir.path().join("play/raw");
    let names: Vec<String> = std::fs::read_dir(&raw)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert!(
        names.iter().all(|n| n.ends_with(".mcap")),
        "left over: {names:?}"
    );

    for ep in &report.episodes {
        let bytes = std::fs::read(&ep.path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let mut counts: BTreeMap<String, u64> = BTreeMap::new();
        let mut first_state: Option<RobotState> = None;
        let mut last_scene_ns = 0;
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            *counts.entry(m.channel.topic.clone()).or_default() += 1;
            assert_eq!(m.log_time, m.publish_time);
            match m.channel.topic.as_str() {
                "taco/r1/robot/state" => {
                    let s = RobotState::decode(&m.data).unwrap();
                    assert_eq!(u64::from(m.sequence), s.seq);
                    assert_eq!(m.publish_time, s.stamp_ns);
                    first_state.get_or_insert(s);
                }
                "taco/r1/sim/scene" => {
                    let s = SceneState::decode(&m.data).unwrap();
                    assert!(s.stamp_ns > last_scene_ns);
                    last_scene_ns = s.stamp_ns;
                }
                _ => {}
            }
        }
        let states = counts["taco/r1/robot/state"];
        for cam in ["static", "gripper"] {
            for kind in ["rgb", "depth"] {
                assert_eq!(counts[&format!("taco/r1/camera/{cam}/{kind}")], states);
            }
            assert!(counts[&format!("taco/r1/camera/{cam}/calibration")] >= states / 30);
            assert!(counts.contains_key(&format!("taco/r1/camera/{cam}/extrinsics")));
        }
        assert_eq!(counts["taco/r1/sim/scene"], states);
        let vr = counts["taco/r1/vr/controller"];
        assert!(
            vr.abs_diff(3 * states) <= 3,
            "{vr} controller samples for {states} states"
        );
        assert!(counts["taco/r1/robot/cmd"] <= states);
        assert_eq!(summary.stats.as_ref().unwrap().message_count, ep.messages);
        // 10-20 s episodes: the operator stops at a task boundary after 85 % of the length
        // it planned (the last may be cut by the end of the run).
        let seconds = states as f64 / 30.0;
        assert!(seconds <= 20.0 + 12.0, "{seconds} s");

        // The records a live recording has: episode_start, cadence, episode.
        let records: Vec<mcap::records::Metadata> = summary
            .metadata_indexes
            .iter()
            .map(|i| mcap::read::metadata(&bytes, i).unwrap())
            .collect();
        let names: Vec<&str> = records.iter().map(|m| m.name.as_str()).collect();
        assert_eq!(names, ["episode_start", "cadence", "episode"]);
        let meta = &records[2].metadata;
        let file_id = ep.path.file_stem().unwrap().to_str().unwrap();
        assert_eq!(meta["episode_id"], file_id);
        assert_eq!(meta["robot"], "r1");
        assert_eq!(meta["source"], "sim-generate");
        // And the sidecar, with an honest (here: perfect) cadence on the simulated clock.
        let sidecar_path = dir.path().join(format!("play/meta/{file_id}.json"));
        let sidecar = taco_dataset::Sidecar::read(&sidecar_path).unwrap().unwrap();
        assert_eq!(sidecar, ep.sidecar);
        assert_eq!(sidecar.source, "sim-generate");
        assert_eq!(sidecar.messages, ep.messages);
        let cadence = sidecar.cadence.unwrap();
        assert!(cadence.flags.is_empty(), "{:?}", cadence.flags);
        let state = &cadence.channels["taco/r1/robot/state"];
        assert_eq!(state.messages, states);
        assert!(
            (state.achieved_hz - 30.0).abs() < 0.5,
            "{}",
            state.achieved_hz
        );
        assert_eq!(state.missing_by_seq, 0);
        assert!(cadence.camera_skew.iter().all(|s| s.max_ms == 0.0));
        let names: Vec<&str> = summary
            .attachment_indexes
            .iter()
            .map(|a| a.name.as_str())
            .collect();
        assert_eq!(names, ["cameras.json", "generator.json"]);
    }

    // Same seed, same start: byte-identical files; another seed: different play.
    let again = tempfile::tempdir().unwrap();
    let report2 = generate(&args(again.path(), 5, 1.0), |_, _| {}).unwrap();
    assert_eq!(report.episodes.len(), report2.episodes.len());
    for (a, b) in report.episodes.iter().zip(&report2.episodes) {
        assert_eq!(a.path.file_name(), b.path.file_name());
        assert!(std::fs::read(&a.path).unwrap() == std::fs::read(&b.path).unwrap());
    }
    let other = tempfile::tempdir().unwrap();
    let report3 = generate(&args(other.path(), 6, 0.4), |_, _| {}).unwrap();
    assert_ne!(
        std::fs::read(&report.episodes[0].path).unwrap(),
        std::fs::read(&report3.episodes[0].path).unwrap()
    );
}

#[test]
fn bad_flags_are_refused_before_anything_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let mut a = args(dir.path(), 0, 0.0);
    assert!(generate(&a, |_, _| {}).is_err());
    a.minutes = 1.0;
    a.episode_s = vec![30.0, 10.0];
    assert!(generate(&a, |_, _| {}).is_err());
    a.episode_s = vec![10.0, 30.0];
    a.dataset = "a/b".into();
    assert!(generate(&a, |_, _| {}).is_err());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}
