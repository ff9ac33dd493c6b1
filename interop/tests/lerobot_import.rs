//! `taco import lerobot` on a dataset LeRobot itself wrote: `tests/python/lerobot_write.py`
//! makes one with the released `lerobot` package's writer (pyarrow parquet with snappy, its
//! AV1 encoding, two episodes concatenated in one video file) and records what LeRobot reads
//! back; the import, derived at the dataset's rate, must hold the same values, episode
//! boundaries, tasks and frames (pixel for pixel: both decode with the system's FFmpeg).
//! Also: a dataset whose state has no TCP pose is refused with its names, and nothing is
//! written; a NaN in the second episode stops the import there, the first episode complete
//! and no partial file left.
#![allow(clippy::unwrap_used)]

mod support;

use std::collections::BTreeSet;
use std::path::Path;

use serde_json::Value;
use taco_dataset::derived::{DerivedStats, STATS_FILE};
use taco_dataset::{DatasetLayout, EpisodeId, Sidecar};
use taco_interop::lerobot::import::{ImportArgs, ImportError, import};

use support::{DerivedEpisode, read_derived, run_lerobot_script};

fn import_args(from: &Path, root: &Path) -> ImportArgs {
    ImportArgs {
        from: from.to_owned(),
        root: root.to_owned(),
        dataset: "imported".into(),
        robot: "panda".into(),
        action: None,
        pos_scale_m: None,
        rot_scale_rad: None,
        start_unix_s: Some(1_767_000_000),
        ffmpeg: "ffmpeg".into(),
    }
}

#[test]
fn a_dataset_lerobot_wrote_imports_with_its_values_frames_and_tasks() {
    let dir = tempfile::tempdir().unwrap();
    let written = dir.path().join("written");
    let expected_dir = dir.path().join("expected");
    std::fs::create_dir_all(&expected_dir).unwrap();
    run_lerobot_script(
        "lerobot_write.py",
        &[&written, &expected_dir],
        &expected_dir,
    );
    let expected: Value =
        serde_json::from_slice(&std::fs::read(expected_dir.join("expected.json")).unwrap())
            .unwrap();
    // LeRobot put both episodes in one video file: the second starts mid-file.
    assert_eq!(
        expected["video_files"].as_array().unwrap().len(),
        1,
        "{expected}"
    );

    let root = dir.path().join("taco");
    let report = import(&import_args(&written, &root), |_, _| {}).unwrap();
    assert_eq!(report.episodes.len(), 2);
    assert_eq!(report.frames, 54);
    assert_eq!(report.fps, 10);
    assert_eq!(report.cameras, ["front"]);

    let layout = DatasetLayout::new(&root, "imported").unwrap();
    let config = taco_collector::derive::DeriveConfig {
        rate_hz: 10,
        ..Default::default()
    };
    taco_collector::derive::derive_dataset(&layout, &config, |_, _, _| {}).unwrap();
    let stats = DerivedStats::read(&layout.derived_dir(10).join(STATS_FILE))
        .unwrap()
        .unwrap();
    assert_eq!(stats.episodes.len(), 2);

    let (w, h) = (64usize, 48usize);
    let lerobot_pixels = std::fs::read(expected_dir.join("observation.images.front.rgb")).unwrap();
    let frames = expected["frames"].as_array().unwrap();
    let mut at = 0;
    let (mut abs_sum, mut abs_max, mut px) = (0u64, 0u8, 0u64);
    for (e, id) in report.episodes.iter().enumerate() {
        let id: EpisodeId = id.parse().unwrap();
        let sidecar = Sidecar::read(&layout.sidecar(&id)).unwrap().unwrap();
        assert_eq!(sidecar.notes, expected["tasks"][e], "episode {e}");
        let DerivedEpisode {
            steps,
            streams,
            mut rgb,
        } = read_derived(&layout.derived(10, &id));
        assert_eq!(streams, BTreeSet::from(["front/rgb".to_owned()]));
        let images = rgb.remove("front").unwrap().frames;
        assert_eq!(steps.len() as u64, expected["lengths"][e].as_u64().unwrap());
        assert_eq!(images.len(), steps.len());
        for (i, s) in steps.iter().enumerate() {
            let want = &frames[at];
            assert_eq!(want["episode_index"], e);
            assert_eq!(want["frame_index"], i);
            // Angles (values 3..6) modulo 2π: a float32 roll of π lies just past it, and the
            // quaternion taco keeps gives it back as −π.
            let close = |got: &[f64], key: &str, tol: f64| {
                let want: Vec<f64> = serde_json::from_value(want[key].clone()).unwrap();
                assert_eq!(got.len(), want.len(), "{key}");
                for (k, (g, w)) in got.iter().zip(&want).enumerate() {
                    let mut d = (g - w).abs();
                    if (3..6).contains(&k) {
                        d = (d + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                            - std::f64::consts::PI;
                        d = d.abs();
                    }
                    assert!(d <= tol, "episode {e} frame {i} {key}: {got:?} vs {want:?}");
                }
            };
            // robot_obs from the imported robot state (euler → quaternion → euler).
            close(&s.robot_obs, "observation.state", 1e-6);
            // The absolute target tracked from this step: the action, as it was.
            close(&s.actions, "action", 1e-6);
            let theirs = &lerobot_pixels[at * w * h * 3..(at + 1) * w * h * 3];
            for (a, b) in images[i].iter().zip(theirs) {
                let d = a.abs_diff(*b);
                abs_sum += u64::from(d);
                abs_max = abs_max.max(d);
                px += 1;
            }
            at += 1;
        }
    }
    assert_eq!(at, frames.len());
    // LeRobot's torchcodec decodes through the system's FFmpeg libraries, the ones Debian's
    // ffmpeg uses for the import: the same AV1 frames, the same yuv420p → rgb conversion.
    let mean = abs_sum as f64 / px as f64;
    eprintln!("pixels vs LeRobot's decoding: mean abs diff {mean:.3}, max {abs_max}");
    assert_eq!(abs_max, 0, "mean abs diff {mean}");
}

#[test]
fn a_state_without_a_tcp_pose_is_refused_and_nothing_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let from = dir.path().join("so100");
    std::fs::create_dir_all(from.join("meta")).unwrap();
    let info = serde_json::json!({
        "codebase_version": "v3.0",
        "fps": 30,
        "features": {
            "observation.state": {"dtype": "float32", "shape": [6],
                "names": ["shoulder_pan.pos", "shoulder_lift.pos", "elbow_flex.pos",
                          "wrist_flex.pos", "wrist_roll.pos", "gripper.pos"]},
            "action": {"dtype": "float32", "shape": [6], "names": null},
        }
    });
    std::fs::write(from.join("meta/info.json"), info.to_string()).unwrap();
    let root = dir.path().join("taco");
    let err = import(&import_args(&from, &root), |_, _| {}).unwrap_err();
    assert!(matches!(err, ImportError::StateLayout { .. }), "{err}");
    assert!(err.to_string().contains("shoulder_pan.pos"), "{err}");
    assert!(!root.exists());

    // Not a LeRobot directory at all, and an older format: each says so.
    let err = import(&import_args(dir.path(), &root), |_, _| {}).unwrap_err();
    assert!(err.to_string().contains("not a LeRobot dataset"), "{err}");
    let mut old = info.clone();
    old["codebase_version"] = "v2.1".into();
    std::fs::write(from.join("meta/info.json"), old.to_string()).unwrap();
    let err = import(&import_args(&from, &root), |_, _| {}).unwrap_err();
    assert!(err.to_string().contains("v2.1"), "{err}");
}

#[test]
fn a_nan_mid_dataset_stops_at_its_episode_and_leaves_no_partial_file() {
    let dir = tempfile::tempdir().unwrap();
    let written = dir.path().join("written");
    let scratch = dir.path().join("scratch");
    std::fs::create_dir_all(&scratch).unwrap();
    run_lerobot_script("lerobot_write.py", &[&written, &scratch], &scratch);
    let r = run_lerobot_script(
        "lerobot_corrupt.py",
        &[&written, Path::new("1"), Path::new("5")],
        &scratch,
    );
    assert_eq!(r["corrupted"], 1, "{r}");

    let root = dir.path().join("taco");
    let err = import(&import_args(&written, &root), |_, _| {}).unwrap_err();
    let text = err.to_string();
    assert!(
        matches!(
            err,
            ImportError::Episode {
                index: 1,
                frame: 5,
                ..
            }
        ),
        "{text}"
    );
    assert!(text.contains("not finite"), "{text}");
    // The episode before it is complete and stays; nothing half-written is left.
    let raw = DatasetLayout::new(&root, "imported").unwrap().raw_dir();
    let names: Vec<String> = std::fs::read_dir(&raw)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names.iter().filter(|n| n.ends_with(".mcap")).count(),
        1,
        "{names:?}"
    );
    assert!(!names.iter().any(|n| n.ends_with(".partial")), "{names:?}");
}
