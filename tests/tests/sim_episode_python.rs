//! A raw episode from `taco sim generate` read by the real Python `mcap` package (with
//! mcap-protobuf-support for the Foxglove images): no taco code on the reading side.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::process::Command;

use taco_sim::generate::{GenerateArgs, generate};

#[test]
fn python_mcap_reads_a_generated_episode() {
    let python = taco_tests::require_python();
    let dir = tempfile::tempdir().unwrap();
    let args = GenerateArgs {
        minutes: 0.5,
        seed: 2,
        out: dir.path().to_owned(),
        dataset: "py".into(),
        robot: "r1".into(),
        start_unix_s: Some(1_797_206_400),
        episode_s: vec![10.0, 15.0],
    };
    let report = generate(&args, |_, _| {}).unwrap();
    let episode = &report.episodes[0];
    let script = taco_tests::workspace_root().join("tests/python/read_episode.py");
    let out = Command::new(&python)
        .arg(&script)
        .arg(&episode.path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "python failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();

    let topics = v["topics"].as_object().unwrap();
    assert_eq!(topics["taco/r1/robot/state"]["schema"], "taco.RobotState");
    assert_eq!(topics["taco/r1/robot/state"]["encoding"], "json");
    assert_eq!(
        topics["taco/r1/camera/gripper/rgb"]["schema"],
        "foxglove.RawImage"
    );
    assert_eq!(topics["taco/r1/camera/gripper/rgb"]["encoding"], "protobuf");
    let total: u64 = topics.values().map(|t| t["count"].as_u64().unwrap()).sum();
    assert_eq!(total, episode.messages);

    let meta = &v["metadata"]["episode"];
    assert_eq!(
        meta["episode_id"],
        episode.path.file_stem().unwrap().to_str().unwrap()
    );
    assert_eq!(meta["dataset"], "py");
    let cameras = &v["attachments"][0]["json"];
    assert_eq!(cameras[0]["name"], "static");
    assert_eq!(cameras[1]["extrinsics"]["parent_frame_id"], "tcp");

    let image = &v["image"];
    assert_eq!(
        (image["width"].as_u64(), image["height"].as_u64()),
        (Some(200), Some(150))
    );
    assert_eq!(image["encoding"], "16UC1");
    assert_eq!(image["bytes"], 200 * 150 * 2);
    assert_eq!(image["stamp_ns"], image["publish_time"]);
    let state = &v["state"];
    assert_eq!(state["seq"], state["sequence"]);
    assert_eq!(state["stamp_ns"], state["publish_time"]);
    assert_eq!(state["joints"], 7);
}
