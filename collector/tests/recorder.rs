//! The recorder driven directly: an episode with drops and a malformed sample, its file, its
//! cadence and sidecar; discard to trash; salvage of a file whose writer died mid-episode;
//! an unusable dataset root reported, not panicked on.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::collections::BTreeMap;
use std::time::Duration;

use taco_collector::{Recorder, RecorderConfig, RecorderError, Sample};
use taco_dataset::sidecar::Sidecar;
use taco_dataset::{DatasetLayout, salvage};
use taco_proto::{RawImage, RobotState, TeleopStatus, Timestamp, WireMessage, examples};

const PERIOD_NS: u64 = 1_000_000_000 / 30;
const T0: u64 = 1_765_000_000_000_000_000;
const STATE: &str = "taco/r1/robot/state";
const STATIC: &str = "taco/r1/camera/static/rgb";
const GRIPPER: &str = "taco/r1/camera/gripper/rgb";

fn config(root: &std::path::Path) -> RecorderConfig {
    RecorderConfig {
        layout: DatasetLayout::new(root, "play").unwrap(),
        robot: "r1".into(),
        operator: Some("tester".into()),
        source: "collector".into(),
        queue_capacity: 1024,
        flush_interval: Duration::from_millis(100),
    }
}

fn state(i: u64) -> Sample {
    let mut s: RobotState = examples::robot_state();
    s.seq = i;
    s.stamp_ns = T0 + i * PERIOD_NS;
    Sample {
        topic: STATE.into(),
        encoding: RobotState::ENCODING.into(),
        payload: s.encode().unwrap(),
        received_ns: s.stamp_ns + 1_000_000,
    }
}

fn image(topic: &str, i: u64, lag_ns: u64) -> Sample {
    let mut m: RawImage = examples::raw_rgb(20, 10);
    let stamp = T0 + i * PERIOD_NS + lag_ns;
    m.timestamp = Some(Timestamp::new(
        (stamp / 1_000_000_000) as u32,
        (stamp % 1_000_000_000) as u32,
    ));
    Sample {
        topic: topic.into(),
        encoding: RawImage::ENCODING.into(),
        payload: m.encode().unwrap(),
        received_ns: stamp + 2_000_000,
    }
}

/// Messages per topic of a finished file, read back with the mcap crate.
fn topics(path: &std::path::Path) -> BTreeMap<String, u64> {
    let bytes = std::fs::read(path).unwrap();
    let mut n = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        *n.entry(m.unwrap().channel.topic.clone()).or_default() += 1;
    }
    n
}

#[test]
fn an_episode_is_recorded_with_its_cadence_and_sidecar() {
    let dir = tempfile::tempdir().unwrap();
    let mut rec = Recorder::new(config(dir.path()));
    // A status before the episode is latched into it.
    let status: TeleopStatus = examples::teleop_status();
    rec.offer(Sample {
        topic: "taco/r1/teleop/status".into(),
        encoding: TeleopStatus::ENCODING.into(),
        payload: status.encode().unwrap(),
        received_ns: T0 - 5,
    });
    let id = rec
        .start(
            T0,
            BTreeMap::from([("calibration_id".into(), "cal-1".into())]),
        )
        .unwrap();
    assert!(matches!(
        rec.start(T0 + 1, BTreeMap::new()),
        Err(RecorderError::AlreadyRecording(_))
    ));
    for i in 0..90 {
        // State seq 40..=49 lost on the way; the gripper camera lags 3 ms.
        if !(40..50).contains(&i) {
            rec.offer(state(i));
        }
        rec.offer(image(STATIC, i, 0));
        rec.offer(image(GRIPPER, i, 3_000_000));
    }
    rec.offer(Sample {
        topic: STATE.into(),
        encoding: RobotState::ENCODING.into(),
        payload: b"{\"stamp_ns\": \"not a number\"".to_vec(),
        received_ns: T0,
    });
    let finished = rec
        .stop(T0 + 90 * PERIOD_NS)
        .unwrap()
        .blocking_recv()
        .unwrap()
        .unwrap();
    assert_eq!(finished.id, id);
    assert!(finished.finalize_ms < 1000.0, "{}", finished.finalize_ms);
    assert_eq!(rec.status().malformed[STATE], 1);

    // The file: every sample verbatim plus the latched status.
    let n = topics(&finished.path);
    assert_eq!(n[STATE], 80);
    assert_eq!(n[STATIC], 90);
    assert_eq!(n[GRIPPER], 90);
    assert_eq!(n["taco/r1/teleop/status"], 1);
    assert!(
        !dir.path()
            .join(format!("play/raw/{id}.mcap.partial"))
            .exists()
    );

    // Cadence: the 10 lost states, their gap flagged; the skew.
    let c = &finished.cadence;
    assert_eq!(c.channels[STATE].missing_by_seq, 10);
    assert!(
        c.flags.iter().any(|f| f.starts_with(STATE)),
        "{:?}",
        c.flags
    );
    assert!(
        !c.flags.iter().any(|f| f.starts_with(STATIC)),
        "{:?}",
        c.flags
    );
    assert_eq!(c.camera_skew.len(), 1);
    assert!((c.camera_skew[0].p50_ms - 3.0).abs() < 1e-6);

    // The sidecar and the MCAP metadata agree.
    let sidecar = Sidecar::read(&dir.path().join(format!("play/meta/{id}.json")))
        .unwrap()
        .unwrap();
    assert_eq!(sidecar.episode_id, id.to_string());
    assert_eq!(sidecar.calibration_id.as_deref(), Some("cal-1"));
    assert_eq!(sidecar.operator.as_deref(), Some("tester"));
    assert!(!sidecar.incomplete);
    assert_eq!(sidecar.cadence.as_ref(), Some(c));
    let bytes = std::fs::read(&finished.path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let names: Vec<String> = summary
        .metadata_indexes
        .iter()
        .map(|m| m.name.clone())
        .collect();
    for name in ["episode_start", "cadence", "episode"] {
        assert!(names.iter().any(|n| n == name), "{names:?}");
    }

    // Discard: to trash with its sidecar, recoverable; the next id does not reuse the counter.
    let (discarded, rx) = rec.discard_last(T0 + 100 * PERIOD_NS).unwrap();
    assert_eq!(discarded, id);
    let to = rx.blocking_recv().unwrap().unwrap();
    assert!(to.exists() && !finished.path.exists());
    assert!(dir.path().join(format!("play/trash/{id}.json")).exists());
    assert_eq!(
        rec.discard_last(T0).unwrap_err(),
        RecorderError::NothingToDiscard
    );
    drop(rec);
    let mut again = Recorder::new(config(dir.path()));
    let next = again.start(T0, BTreeMap::new()).unwrap();
    assert_eq!(next.counter(), id.counter() + 1);
}

#[test]
fn a_file_whose_writer_died_is_salvaged_up_to_its_last_flush() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path());
    let layout = cfg.layout.clone();
    let mut rec = Recorder::new(cfg);
    let id = rec.start(T0, BTreeMap::new()).unwrap();
    for i in 0..60 {
        rec.offer(state(i));
        rec.offer(image(STATIC, i, 0));
    }
    // Past the flush interval, the writer has closed a chunk and synced.
    std::thread::sleep(Duration::from_millis(400));
    // A crash: the process never finalizes (the thread and its file are abandoned).
    std::mem::forget(rec);

    let partials = salvage::partials(&layout);
    assert_eq!(partials.len(), 1);
    let s = salvage::salvage(&layout, &partials[0], T0 + 1).unwrap();
    assert_eq!(s.id, id);
    assert_eq!(s.sidecar.salvage.as_ref().unwrap().recovered_messages, 120);
    assert!(s.sidecar.incomplete);
    assert!(s.path.exists());
    assert!(
        layout
            .trash_dir()
            .join(format!("{id}.mcap.partial"))
            .exists()
    );
    assert!(!partials[0].exists());
    // A complete, valid file: the summary is there and every message reads.
    let n = topics(&s.path);
    assert_eq!((n[STATE], n[STATIC]), (60, 60));
    let bytes = std::fs::read(&s.path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let episode = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == "episode")
        .unwrap();
    let meta = mcap::read::metadata(&bytes, episode).unwrap();
    assert_eq!(meta.metadata["incomplete"], "true");
    assert_eq!(meta.metadata["episode_id"], id.to_string());
}

#[test]
fn an_unusable_root_stops_the_episode_with_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    // The dataset root is a file: nothing can be created under it.
    let root = dir.path().join("not-a-dir");
    std::fs::write(&root, b"x").unwrap();
    let mut rec = Recorder::new(config(&root));
    rec.start(T0, BTreeMap::new()).unwrap();
    rec.offer(state(0));
    let err = rec
        .stop(T0 + PERIOD_NS)
        .unwrap()
        .blocking_recv()
        .unwrap()
        .unwrap_err();
    assert!(matches!(err, RecorderError::Failed { .. }), "{err}");
    let status = rec.status();
    let msg = status.last_error.unwrap();
    assert!(msg.contains("not-a-dir"), "{msg}");
    assert!(status.recording.is_none());
}

#[test]
fn jpeg_streams_are_recorded_without_compression_and_rendered_ones_with() {
    use taco_proto::CompressedImage;
    let jpeg_like = |i: u64| {
        // Pseudo-random bytes: as incompressible as a JPEG.
        let data = examples::incompressible_bytes(60_000, 0x2545_F491_4F6C_DD1D ^ i);
        let stamp = T0 + i * PERIOD_NS;
        let m = CompressedImage {
            timestamp: Some(Timestamp::new(
                (stamp / 1_000_000_000) as u32,
                (stamp % 1_000_000_000) as u32,
            )),
            frame_id: "static_camera".into(),
            data: data.into(),
            format: "jpeg".into(),
        };
        Sample {
            topic: STATIC.into(),
            encoding: CompressedImage::ENCODING.into(),
            payload: m.encode().unwrap(),
            received_ns: stamp,
        }
    };
    for (name, rendered) in [("jpeg", false), ("raw", true)] {
        let dir = tempfile::tempdir().unwrap();
        let mut rec = Recorder::new(config(dir.path()));
        // What streams before the episode decides its file's compression.
        for i in 0..10 {
            rec.offer(if rendered {
                image(STATIC, i, 0)
            } else {
                jpeg_like(i)
            });
            rec.offer(state(i));
        }
        rec.start(T0 + 10 * PERIOD_NS, BTreeMap::new()).unwrap();
        for i in 10..40 {
            rec.offer(if rendered {
                image(STATIC, i, 0)
            } else {
                jpeg_like(i)
            });
            rec.offer(state(i));
        }
        let finished = rec
            .stop(T0 + 40 * PERIOD_NS)
            .unwrap()
            .blocking_recv()
            .unwrap()
            .unwrap();
        let bytes = std::fs::read(&finished.path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let expect = if rendered { "zstd" } else { "" };
        assert!(
            summary
                .chunk_indexes
                .iter()
                .all(|c| c.compression == expect),
            "{name}: {:?}",
            summary
                .chunk_indexes
                .iter()
                .map(|c| &c.compression)
                .collect::<Vec<_>>()
        );
        let start = summary
            .metadata_indexes
            .iter()
            .map(|i| mcap::read::metadata(&bytes, i).unwrap())
            .find(|m| m.name == "episode_start")
            .unwrap();
        assert_eq!(
            start.metadata["compression"],
            if rendered { "zstd" } else { "none" }
        );
        assert!(start.metadata["compression_probe"].contains("zstd_ratio"));
    }
}

#[test]
fn malformed_payloads_on_every_topic_are_counted_and_never_recorded() {
    use taco_proto::{
        CameraCalibration, CompressedImage, EeCommand, FrameTransform, Keys, SceneState,
        TeleopEvent, VrControllerState,
    };
    let keys = Keys::new("taco", "r1").unwrap();
    let streams: Vec<(String, &str)> = vec![
        (keys.vr_controller(), VrControllerState::ENCODING),
        (keys.teleop_status(), TeleopStatus::ENCODING),
        (keys.teleop_event(), TeleopEvent::ENCODING),
        (keys.robot_cmd(), EeCommand::ENCODING),
        (keys.robot_state(), RobotState::ENCODING),
        (keys.camera_rgb("static").unwrap(), RawImage::ENCODING),
        (
            keys.camera_rgb("gripper").unwrap(),
            CompressedImage::ENCODING,
        ),
        (keys.camera_depth("static").unwrap(), RawImage::ENCODING),
        (
            keys.camera_calibration("static").unwrap(),
            CameraCalibration::ENCODING,
        ),
        (
            keys.camera_extrinsics("static").unwrap(),
            FrameTransform::ENCODING,
        ),
        (keys.sim_scene(), SceneState::ENCODING),
    ];
    let dir = tempfile::tempdir().unwrap();
    let mut rec = Recorder::new(config(dir.path()));
    rec.start(T0, BTreeMap::new()).unwrap();
    // For each topic: garbage, a truncated JSON / protobuf, a NaN pose, an unknown encoding.
    let nan_state =
        br#"{"stamp_ns":1,"seq":1,"base_from_tcp":{"pos_m":[NaN,0,0],"quat_xyzw":[0,0,0,1]}}"#;
    for (topic, encoding) in &streams {
        for (payload, enc) in [
            (b"\xff\x00garbage".to_vec(), *encoding),
            (b"{\"stamp_ns\": 12".to_vec(), *encoding),
            (nan_state.to_vec(), *encoding),
            (Vec::new(), *encoding),
            (b"{}".to_vec(), "application/x-unknown"),
        ] {
            rec.offer(Sample {
                topic: topic.clone(),
                encoding: enc.into(),
                payload,
                received_ns: T0 + 1,
            });
        }
    }
    // Good data still goes through.
    for i in 0..5 {
        rec.offer(state(i));
    }
    let finished = rec
        .stop(T0 + 5 * PERIOD_NS)
        .unwrap()
        .blocking_recv()
        .unwrap()
        .unwrap();
    let status = rec.status();
    for (topic, _) in &streams {
        assert_eq!(status.malformed.get(topic), Some(&5), "{topic}");
    }
    assert_eq!(
        topics(&finished.path),
        BTreeMap::from([(STATE.to_owned(), 5)])
    );
}
