//! The RealSense bridge (bridges/realsense/taco_realsense.py, pyrealsense2 + eclipse-zenoh)
//! without a camera: pyrealsense2's software device synthesises depth and colour frames of
//! known intrinsics, depth unit and pixel values at 30 Hz and records them
//! (make_test_bag.py); the bridge plays the recording through the same pipeline as a live
//! camera (align to colour, depth units → mm, intrinsics → calibration, extrinsics file →
//! FrameTransform), the collector records it, and the episode's MCAP holds both streams at the
//! recorded rate with the injected values.
//!
//! Needs `.venv-realsense` (scripts/setup-realsense.sh, run by `make setup`). Without it the
//! test is skipped with a message, except under CI, where it fails.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;

use taco_bus::{Bus, BusArgs, Delivery};
use taco_dataset::{DatasetLayout, EpisodeId};
use taco_proto::{
    CameraCalibration, EpisodeEvent, EpisodeEventKind, FrameTransform, RawImage, TeleopEvent,
    TeleopEventKind, WireMessage,
};

const FRAMES: u64 = 45;
const FPS: f64 = 30.0;
const WIDTH: u32 = 640;
const HEIGHT: u32 = 480;
const DEPTH_UNIT_M: f64 = 0.0001;
const CAMERA: &str = "gripper";
const POS_M: [f64; 3] = [0.085, 0.0, -0.095];
const QUAT_XYZW: [f64; 4] = [
    0.0,
    0.0,
    std::f64::consts::FRAC_1_SQRT_2,
    std::f64::consts::FRAC_1_SQRT_2,
];

/// The Python of `.venv-realsense`, or why the test is skipped (it is missing, outside CI).
fn realsense_python() -> Result<PathBuf, String> {
    let p = std::env::var_os("TACO_REALSENSE_PYTHON").map_or_else(
        || taco_tests::workspace_root().join(".venv-realsense/bin/python"),
        PathBuf::from,
    );
    if p.exists() {
        return Ok(p);
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "{} is missing: `make setup` (scripts/setup-realsense.sh) must have made it",
        p.display()
    );
    Err(format!(
        "skipping the RealSense bridge test: {} is missing; run scripts/setup-realsense.sh",
        p.display()
    ))
}

fn script(name: &str) -> PathBuf {
    taco_tests::workspace_root()
        .join("bridges/realsense")
        .join(name)
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The injected depth of make_test_bag.py, device units.
fn depth_raw(x: u32, y: u32, i: u64) -> u16 {
    if x == 0 {
        0
    } else {
        u16::try_from(1000 + 37 * u64::from(x) + 11 * u64::from(y) + 3 * i).unwrap()
    }
}

/// What the bridge must publish for it: device units × unit in mm, rounded half up.
fn depth_mm(raw: u16) -> u16 {
    let mm = (f64::from(raw) * (DEPTH_UNIT_M * 1000.0) + 0.5).floor();
    mm as u16
}

fn stamp_ns(t: Option<&taco_proto::Timestamp>) -> u64 {
    t.map(taco_proto::Timestamp::total_nanos).unwrap()
}

/// Every message of the finished episode at `path`, per topic: (log_time, payload).
fn messages(path: &Path) -> BTreeMap<String, Vec<(u64, Vec<u8>)>> {
    let summary = taco_dataset::reader::summary(path).unwrap().unwrap();
    let bytes = std::fs::read(path).unwrap();
    let mut out: BTreeMap<String, Vec<(u64, Vec<u8>)>> = BTreeMap::new();
    for index in &summary.chunk_indexes {
        for m in summary.stream_chunk(&bytes, index).unwrap() {
            let m = m.unwrap();
            out.entry(m.channel.topic.clone())
                .or_default()
                .push((m.log_time, m.data.into_owned()));
        }
    }
    for v in out.values_mut() {
        v.sort_by_key(|(t, _)| *t);
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recorded_realsense_plays_through_the_bridge_into_the_collector() {
    let python = match realsense_python() {
        Ok(p) => p,
        Err(skip) => {
            eprintln!("{skip}");
            return;
        }
    };
    let dir = tempfile::tempdir().unwrap();

    // The recording: a software device at 30 Hz (pyrealsense2 2.59 records rosbag2 .db3).
    let bag = dir.path().join("synthetic.db3");
    let made = Command::new(&python)
        .arg(script("make_test_bag.py"))
        .arg(&bag)
        .args(["--frames", &FRAMES.to_string(), "--fps", "30"])
        .args([
            "--width",
            &WIDTH.to_string(),
            "--height",
            &HEIGHT.to_string(),
        ])
        .args(["--depth-unit", &DEPTH_UNIT_M.to_string()])
        .output()
        .unwrap();
    assert!(
        made.status.success(),
        "make_test_bag failed: {}",
        stderr(&made)
    );
    let device: serde_json::Value = serde_json::from_slice(&made.stdout).unwrap();
    assert_eq!(device["frames"], FRAMES);
    // One file for the rig; --camera picks the gripper's table.
    let extrinsics = dir.path().join("rig.toml");
    std::fs::write(
        &extrinsics,
        format!(
            "[static]\nparent = \"base\"\npos_m = [0.05, -0.75, 0.85]\nquat_xyzw = [0, 0, 0, 1]\n\n\
             [{CAMERA}]\nparent = \"tcp\"\npos_m = {POS_M:?}\nquat_xyzw = {QUAT_XYZW:?}\n"
        ),
    )
    .unwrap();

    let port = taco_tests::free_port();
    let bus = Bus::open(&BusArgs::loopback(Some(port), &[]))
        .await
        .unwrap();
    let keys = bus.keys().clone();
    let collect_args = taco_collector::CollectArgs {
        root: dir.path().join("data"),
        dataset: "play".into(),
        flush_ms: 200,
        ..taco_collector::CollectArgs::default()
    };
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let collector_bus = bus.clone();
    let collector = tokio::spawn(async move {
        taco_collector::node::run(&collector_bus, &collect_args, async {
            let _ = stop_rx.await;
        })
        .await
    });
    let mut episodes = bus
        .subscriber::<EpisodeEvent>(&keys.collector_episode(), Delivery::Queue(16))
        .await
        .unwrap();
    let events = bus
        .publisher::<TeleopEvent>(&keys.teleop_event())
        .await
        .unwrap();
    let event = |seq, kind| TeleopEvent {
        stamp_ns: taco_proto::now_ns(),
        seq,
        kind,
        origin: "test".into(),
        detail: BTreeMap::new(),
    };
    // Start an episode (again until the collector, still subscribing, has heard it).
    let mut seq = 0;
    loop {
        seq += 1;
        assert!(seq < 50, "the collector never started an episode");
        events
            .put(&event(seq, TeleopEventKind::RecordStart))
            .await
            .unwrap();
        match tokio::time::timeout(Duration::from_millis(200), episodes.recv()).await {
            Ok(Ok(e)) if e.msg.kind == EpisodeEventKind::Started => break,
            _ => {}
        }
    }

    let mut bridge = Command::new(&python);
    bridge
        .arg(script("taco_realsense.py"))
        .args(["--camera", CAMERA, "--playback"])
        .arg(&bag)
        .arg("--extrinsics")
        .arg(&extrinsics)
        .args(["--zenoh-connect", &format!("tcp/127.0.0.1:{port}")]);
    let played = tokio::task::spawn_blocking(move || bridge.output())
        .await
        .unwrap()
        .unwrap();
    assert!(
        played.status.success(),
        "the bridge failed: {}",
        stderr(&played)
    );
    let stats: serde_json::Value = serde_json::from_slice(&played.stdout).unwrap();
    assert_eq!(stats["bad_frames"], 0, "{}", stderr(&played));

    seq += 1;
    events
        .put(&event(seq, TeleopEventKind::RecordStop))
        .await
        .unwrap();
    let finalized = loop {
        let e = tokio::time::timeout(Duration::from_secs(10), episodes.recv())
            .await
            .expect("no finalized episode")
            .unwrap();
        if e.msg.kind == EpisodeEventKind::Finalized {
            break e.msg.episode_id;
        }
    };
    stop_tx.send(()).unwrap();
    let report = collector.await.unwrap().unwrap();
    bus.close().await.unwrap();
    assert_eq!(report.finalized, vec![finalized.clone()], "{report:?}");

    let layout = DatasetLayout::new(&dir.path().join("data"), "play").unwrap();
    let id: EpisodeId = finalized.parse().unwrap();
    let all = messages(&layout.raw(&id));
    let topic = |t: &str| format!("taco/r1/camera/{CAMERA}/{t}");
    let rgb: Vec<(u64, RawImage)> = all[&topic("rgb")]
        .iter()
        .map(|(t, b)| (*t, RawImage::decode(b).unwrap()))
        .collect();
    let depth: Vec<(u64, RawImage)> = all[&topic("depth")]
        .iter()
        .map(|(t, b)| (*t, RawImage::decode(b).unwrap()))
        .collect();

    // Both streams at the recorded rate. On this shared 2-core machine a real-time playback
    // may drop a frame when the bridge falls behind, and Zenoh drops camera samples under
    // congestion by design (Qos::Stream), so a few frames may be missing from either stream;
    // the cadence report must count exactly those as missing.
    let published = stats["frames"].as_u64().unwrap();
    println!(
        "bridge published {published} of {FRAMES} frames; recorded {} rgb, {} depth",
        rgb.len(),
        depth.len()
    );
    assert!(
        published * 10 >= FRAMES * 8,
        "{published} of {FRAMES} frames played"
    );
    for n in [rgb.len(), depth.len()] {
        assert!(
            n as u64 <= published && n as u64 * 10 >= published * 9,
            "{n} of {published} recorded"
        );
    }
    // The stamps are the device's: exactly 1/30 s apart (shifted to today as one block), so
    // each frame's index follows from its stamp, and for colour it is the injected blue value.
    let period_ns = 1e9 / FPS;
    let (_, first) = &rgb[0];
    let (stamp0, i0) = (stamp_ns(first.timestamp.as_ref()), u64::from(first.data[2]));
    let index_of = |m: &RawImage| {
        let off = stamp_ns(m.timestamp.as_ref()) as f64 - stamp0 as f64;
        let k = (off / period_ns).round();
        assert!(
            (off - k * period_ns).abs() < 2_000.0,
            "a frame stamped {} ns off the 30 Hz grid",
            off - k * period_ns
        );
        u64::try_from(i0 as i64 + k as i64).unwrap()
    };
    let sidecar = taco_dataset::Sidecar::read(&layout.sidecar(&id))
        .unwrap()
        .unwrap();
    let cadence = sidecar.cadence.unwrap();
    let mut depth_by_index = BTreeMap::new();
    for (name, stream) in [("rgb", &rgb), ("depth", &depth)] {
        let indexes: Vec<u64> = stream.iter().map(|(_, m)| index_of(m)).collect();
        assert!(
            indexes.windows(2).all(|w| w[0] < w[1]),
            "{name}: {indexes:?}"
        );
        let (lo, hi) = (indexes[0], indexes[indexes.len() - 1]);
        assert!(
            lo <= 3 && hi + 3 >= FRAMES - 1,
            "{name}: frames {lo}..={hi}"
        );
        if name == "rgb" {
            for ((_, m), i) in rgb.iter().zip(&indexes) {
                assert_eq!(
                    u64::from(m.data[2]),
                    *i,
                    "the colour frame stamped as frame {i}"
                );
            }
        } else {
            depth_by_index = indexes
                .iter()
                .copied()
                .zip(stream.iter().map(|(_, m)| m))
                .collect();
        }
        // ... and they arrived at the pace they were recorded at.
        let arrival_s = (stream[stream.len() - 1].0 - stream[0].0) as f64 / 1e9;
        let recorded_s =
            device["injected_s"].as_f64().unwrap() * (hi - lo) as f64 / (FRAMES - 1) as f64;
        println!(
            "{name}: frames {lo}..={hi}, {} recorded, arrived over {arrival_s:.3} s (injected over {recorded_s:.3} s)",
            stream.len()
        );
        assert!(
            (arrival_s / recorded_s - 1.0).abs() < 0.2,
            "{name}: arrived over {arrival_s:.3} s"
        );
        // The collector's cadence report agrees. (Its achieved rate is over the whole episode
        // window, which includes the bridge's start and its wait for the end of the recording,
        // so the rate is taken over the stamps here.)
        let ch = &cadence.channels[&topic(name)];
        assert_eq!(ch.messages, stream.len() as u64, "{ch:?}");
        assert!((ch.target_hz.unwrap() - FPS).abs() < 1e-9, "{ch:?}");
        assert_eq!(
            ch.missing_by_stamp,
            hi - lo + 1 - stream.len() as u64,
            "{ch:?}"
        );
        assert_eq!(ch.non_increasing_stamps, 0, "{ch:?}");
        let span_s = (ch.last_stamp_ns.unwrap() - ch.first_stamp_ns.unwrap()) as f64 / 1e9;
        let hz = (hi - lo) as f64 / span_s;
        println!(
            "{name}: {hz:.4} Hz by stamps, {} missing",
            ch.missing_by_stamp
        );
        assert!((hz - FPS).abs() < 0.01, "{ch:?}");
    }

    // Sizes, encodings and the injected pixels: colour as injected; depth in millimetres after
    // rs.align, which maps each depth pixel's corners into the colour image in float32 and
    // rounds, so even with identical intrinsics and identity extrinsics a few percent of the
    // pixels take a neighbour's value or stay empty. Every depth value must be raw × unit in mm
    // (rounded half up) of its own pixel or of one next to it, and most of its own.
    let frame_id = format!("{CAMERA}_optical");
    let (mut exact, mut neighbour, mut holes, mut valid) = (0u64, 0u64, 0u64, 0u64);
    let mut pairs = 0;
    for (_, c) in &rgb {
        let i = u64::from(c.data[2]);
        let Some(d) = depth_by_index.get(&i) else {
            continue; // its depth was dropped
        };
        pairs += 1;
        assert_eq!((c.width, c.height, c.step), (WIDTH, HEIGHT, WIDTH * 3));
        assert_eq!((d.width, d.height, d.step), (WIDTH, HEIGHT, WIDTH * 2));
        assert_eq!(
            (c.encoding.as_str(), d.encoding.as_str()),
            ("rgb8", "16UC1")
        );
        assert_eq!((&c.frame_id, &d.frame_id), (&frame_id, &frame_id));
        for y in 0..HEIGHT {
            for x in 0..WIDTH {
                let p = ((y * WIDTH + x) * 3) as usize;
                assert_eq!(
                    &c.data[p..p + 3],
                    &[(x % 256) as u8, (y % 256) as u8, i as u8],
                    "colour at ({x}, {y}) of frame {i}"
                );
                let q = ((y * WIDTH + x) * 2) as usize;
                let mm = u16::from_le_bytes([d.data[q], d.data[q + 1]]);
                let own = depth_mm(depth_raw(x, y, i));
                if own != 0 {
                    valid += 1;
                }
                if mm == own {
                    exact += u64::from(own != 0);
                    continue;
                }
                if mm == 0 {
                    holes += 1;
                    continue;
                }
                let near = (x.saturating_sub(1)..=(x + 1).min(WIDTH - 1)).any(|nx| {
                    (y.saturating_sub(1)..=(y + 1).min(HEIGHT - 1))
                        .any(|ny| depth_mm(depth_raw(nx, ny, i)) == mm)
                });
                assert!(
                    near,
                    "depth {mm} mm at ({x}, {y}) of frame {i} is no injected value of that pixel \
                     (raw {} -> {own} mm) or of its neighbours",
                    depth_raw(x, y, i)
                );
                neighbour += 1;
            }
        }
    }
    assert!(
        pairs * 10 >= published * 8,
        "{pairs} frames with colour and depth"
    );
    let pct = |n: u64| 100.0 * n as f64 / valid as f64;
    println!(
        "depth after align: {:.2} % of pixels exact, {:.2} % a neighbour's value, {:.2} % empty",
        pct(exact),
        pct(neighbour),
        pct(holes)
    );
    assert!(pct(exact) > 90.0 && pct(holes) < 8.0);

    // The calibration is the software device's colour intrinsics.
    let calibrations: Vec<CameraCalibration> = all[&topic("calibration")]
        .iter()
        .map(|(_, b)| CameraCalibration::decode(b).unwrap())
        .collect();
    assert!(!calibrations.is_empty());
    let f = |k: &str| device[k].as_f64().unwrap();
    let (fx, fy, cx, cy) = (f("fx"), f("fy"), f("ppx"), f("ppy"));
    for cal in &calibrations {
        assert_eq!((cal.width, cal.height), (WIDTH, HEIGHT));
        assert_eq!(cal.frame_id, frame_id);
        assert_eq!(cal.distortion_model, "plumb_bob");
        assert_eq!(cal.k, vec![fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]);
        assert_eq!(
            cal.p,
            vec![fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
        );
        let coeffs: Vec<f64> = device["coeffs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert_eq!(cal.d, coeffs);
    }
    assert!(
        (fx - 0.95 * f64::from(WIDTH)).abs() < 1e-3
            && (cy - 0.497 * f64::from(HEIGHT)).abs() < 1e-3
    );

    // The extrinsics from the file: tcp from the gripper camera's optical frame.
    let transforms: Vec<FrameTransform> = all[&topic("extrinsics")]
        .iter()
        .map(|(_, b)| FrameTransform::decode(b).unwrap())
        .collect();
    assert!(!transforms.is_empty());
    for t in &transforms {
        assert_eq!(
            (t.parent_frame_id.as_str(), t.child_frame_id.as_str()),
            ("tcp", frame_id.as_str())
        );
        let v = t.translation.as_ref().unwrap();
        assert_eq!([v.x, v.y, v.z], POS_M);
        let q = t.rotation.as_ref().unwrap();
        for (got, want) in [q.x, q.y, q.z, q.w].iter().zip(QUAT_XYZW) {
            assert!((got - want).abs() < 1e-12, "{q:?}");
        }
    }
    println!(
        "{} rgb + {} depth frames, {} calibrations, {} extrinsics; bridge: {}",
        rgb.len(),
        depth.len(),
        calibrations.len(),
        transforms.len(),
        stderr(&played).trim()
    );
}

/// No camera, no recording, a bad extrinsics file: a clear message and exit status 2.
#[test]
fn bad_input_is_refused_with_a_clear_error() {
    let python = match realsense_python() {
        Ok(p) => p,
        Err(skip) => {
            eprintln!("{skip}");
            return;
        }
    };
    let dir = tempfile::tempdir().unwrap();
    let bad_parent = dir.path().join("bad.json");
    std::fs::write(
        &bad_parent,
        r#"{"parent": "world", "pos_m": [0, 0, 0], "quat_xyzw": [0, 0, 0, 1]}"#,
    )
    .unwrap();
    let not_unit = dir.path().join("not_unit.json");
    std::fs::write(
        &not_unit,
        r#"{"parent": "base", "pos_m": [0, 0, 0], "quat_xyzw": [0, 0, 0, 2]}"#,
    )
    .unwrap();
    let missing = dir.path().join("missing.db3");
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            vec!["--playback".into(), missing.display().to_string()],
            "no such file",
        ),
        (
            vec!["--extrinsics".into(), bad_parent.display().to_string()],
            "must be \"base\" or \"tcp\"",
        ),
        (
            vec!["--extrinsics".into(), not_unit.display().to_string()],
            "unit quaternion",
        ),
        (
            vec!["--camera".into(), "a/b".into()],
            "would add key levels",
        ),
        // No --playback and no camera on this machine (nor in CI).
        (vec![], "no RealSense camera"),
    ];
    let cameras = Command::new(&python)
        .args([
            "-c",
            "import pyrealsense2 as rs; print(len(rs.context().query_devices()))",
        ])
        .output()
        .unwrap();
    let no_camera = String::from_utf8_lossy(&cameras.stdout).trim() == "0";
    for (args, want) in cases {
        if args.is_empty() && !no_camera {
            eprintln!("a RealSense camera is connected: the no-camera case is not checked");
            continue;
        }
        let out = Command::new(&python)
            .arg(script("taco_realsense.py"))
            .args(["--camera", "static"])
            .args(&args)
            .args(["--zenoh-connect", "tcp/127.0.0.1:9"])
            .output()
            .unwrap();
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
}
