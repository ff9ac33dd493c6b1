//! `taco collect` as its own process over real Zenoh: one episode recorded and finalized, a
//! second one cut by kill -9 mid-recording, then the next start salvages it into a valid
//! episode marked incomplete — read back by the Python `mcap` package — while the first
//! episode's file is left byte-for-byte untouched.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use taco_bus::{Bus, BusArgs, Delivery};
use taco_proto::{
    EpisodeEvent, EpisodeEventKind, RawImage, RobotState, TeleopEvent, TeleopEventKind, Timestamp,
    examples, now_ns,
};

mod common;
use common::free_port;

fn collector(root: &Path, port: u16, extra: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_taco"))
        .args([
            "collect",
            "--dataset",
            "play",
            "--flush-ms",
            "200",
            "--root",
        ])
        .arg(root)
        .args(["--zenoh-listen", &format!("tcp/127.0.0.1:{port}")])
        .args(extra)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Kills the child when the test ends, passing or not, so no collector outlives it.
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

async fn connect(port: u16) -> Bus {
    let deadline = Instant::now() + Duration::from_secs(20);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(Instant::now() < deadline, "taco collect never listened");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    Bus::open(&BusArgs::loopback(None, &[port])).await.unwrap()
}

fn teleop_event(kind: TeleopEventKind, seq: u64) -> TeleopEvent {
    TeleopEvent {
        kind,
        seq,
        stamp_ns: now_ns(),
        ..examples::teleop_event()
    }
}

/// The VR menu's side of a test: teleop events out, the collector's episode events back.
struct Menu {
    events: taco_bus::Publisher<TeleopEvent>,
    episodes: taco_bus::Subscriber<EpisodeEvent>,
}

impl Menu {
    /// Ready once the collector has subscribed.
    async fn new(bus: &Bus) -> Self {
        let keys = bus.keys();
        let episodes = bus
            .subscriber::<EpisodeEvent>(&keys.collector_episode(), Delivery::Queue(16))
            .await
            .unwrap();
        let events = bus
            .publisher::<TeleopEvent>(&keys.teleop_event())
            .await
            .unwrap();
        assert!(
            events
                .wait_for_subscribers(Duration::from_secs(20))
                .await
                .unwrap(),
            "the collector never subscribed"
        );
        Self { events, episodes }
    }

    /// Sends a teleop event as the VR menu would.
    async fn send(&self, kind: TeleopEventKind, seq: u64) {
        self.events.put(&teleop_event(kind, seq)).await.unwrap();
    }

    /// Sends a teleop event and returns the collector's answer.
    async fn press(&mut self, kind: TeleopEventKind, seq: u64) -> EpisodeEvent {
        self.send(kind, seq).await;
        tokio::time::timeout(Duration::from_secs(10), self.episodes.recv())
            .await
            .expect("no episode event")
            .unwrap()
            .msg
    }
}

/// Streams robot state and a static camera at 30 Hz for `seconds`.
async fn stream(bus: &Bus, seconds: f64, seq0: u64) {
    let keys = bus.keys().clone();
    let state_pub = bus
        .publisher::<RobotState>(&keys.robot_state())
        .await
        .unwrap();
    let rgb_pub = bus
        .publisher::<RawImage>(&keys.camera_rgb("static").unwrap())
        .await
        .unwrap();
    let mut tick = tokio::time::interval(Duration::from_nanos(1_000_000_000 / 30));
    for i in 0..(seconds * 30.0) as u64 {
        tick.tick().await;
        let stamp = now_ns();
        let mut s = examples::robot_state();
        s.seq = seq0 + i;
        s.stamp_ns = stamp;
        state_pub.put(&s).await.unwrap();
        let mut img = examples::raw_rgb(64, 48);
        img.timestamp = Some(Timestamp::new(
            (stamp / 1_000_000_000) as u32,
            (stamp % 1_000_000_000) as u32,
        ));
        rgb_pub.put(&img).await.unwrap();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_collector_loses_only_its_last_second_and_nothing_else() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let mut child = collector(dir.path(), port, &[]);
    let bus = connect(port).await;
    let mut menu = Menu::new(&bus).await;

    // Episode 1: recorded and finalized.
    let started = menu.press(TeleopEventKind::RecordStart, 1).await;
    assert_eq!(started.kind, EpisodeEventKind::Started);
    stream(&bus, 1.0, 0).await;
    let finalized = menu.press(TeleopEventKind::RecordStop, 2).await;
    assert_eq!(finalized.kind, EpisodeEventKind::Finalized);
    assert_eq!(finalized.episode_id, started.episode_id);
    let first = dir
        .path()
        .join(format!("play/raw/{}.mcap", finalized.episode_id));
    let first_bytes = std::fs::read(&first).unwrap();

    // Episode 2: killed mid-recording.
    let second = menu.press(TeleopEventKind::RecordStart, 3).await;
    assert_eq!(second.kind, EpisodeEventKind::Started);
    stream(&bus, 1.5, 100).await;
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let partial = dir
        .path()
        .join(format!("play/raw/{}.mcap.partial", second.episode_id));
    assert!(partial.exists(), "the killed recording left no .partial");
    bus.close().await.unwrap();

    // The next start salvages it and exits after its --duration-s.
    let restarted = collector(dir.path(), free_port(), &["--duration-s", "1"]);
    let out = restarted.wait_with_output().unwrap();
    assert!(out.status.success());
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains(&format!("salvaged {}", second.episode_id)),
        "{stdout}"
    );
    let salvaged = dir
        .path()
        .join(format!("play/raw/{}.mcap", second.episode_id));
    assert!(salvaged.exists() && !partial.exists());
    assert!(
        dir.path()
            .join(format!("play/trash/{}.mcap.partial", second.episode_id))
            .exists(),
        "the original .partial is kept in trash"
    );
    let sidecar: serde_json::Value = serde_json::from_slice(
        &std::fs::read(
            dir.path()
                .join(format!("play/meta/{}.json", second.episode_id)),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(sidecar["incomplete"], true);
    let recovered = sidecar["salvage"]["recovered_messages"].as_u64().unwrap();
    // 1.5 s at 2 × 30 Hz was sent; flushed every 200 ms, so all but the last ~0.2 s is there.
    assert!(recovered >= 60, "recovered only {recovered} messages");
    assert_eq!(
        std::fs::read(&first).unwrap(),
        first_bytes,
        "the finished episode was touched"
    );

    // Python's mcap package reads the salvaged file without any taco code.
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/python/read_episode.py"
    );
    let py = Command::new(common::python())
        .arg(script)
        .arg(&salvaged)
        .output()
        .unwrap();
    assert!(
        py.status.success(),
        "python failed: {}",
        String::from_utf8_lossy(&py.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&py.stdout).unwrap();
    assert_eq!(v["metadata"]["episode"]["incomplete"], "true");
    let total: u64 = v["topics"]
        .as_object()
        .unwrap()
        .values()
        .map(|t| t["count"].as_u64().unwrap())
        .sum();
    assert_eq!(total, recovered);
}

/// `taco collect` under a file-size limit (`ulimit -f`, with SIGXFSZ ignored so a write past
/// it fails with EFBIG as a full disk fails with ENOSPC): the episode that hits it stops with
/// the error in `collector/status`, the collector keeps running, the finished episode before
/// it is untouched, the next episode records, and the cut one is salvaged at the next start.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_disk_stops_only_the_episode_it_hits() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let limit_kib = 2048;
    let child = Command::new("bash")
        .arg("-c")
        .arg(format!(
            "trap '' XFSZ; ulimit -f {limit_kib}; exec \"$0\" \"$@\""
        ))
        .arg(env!("CARGO_BIN_EXE_taco"))
        .args([
            "collect",
            "--dataset",
            "play",
            "--flush-ms",
            "200",
            "--root",
        ])
        .arg(dir.path())
        .args(["--zenoh-listen", &format!("tcp/127.0.0.1:{port}")])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let child = Reaped(child);
    let bus = connect(port).await;
    let keys = bus.keys().clone();
    let mut status = bus
        .subscriber::<taco_proto::CollectorStatus>(&keys.collector_status(), Delivery::Queue(64))
        .await
        .unwrap();
    let mut menu = Menu::new(&bus).await;
    let first = menu.press(TeleopEventKind::RecordStart, 1).await;
    stream(&bus, 1.0, 0).await;
    // While recording, the status carries the episode's cadence so far.
    let live = tokio::time::timeout(Duration::from_secs(10), async {
        loop {
            let s = status.recv().await.unwrap().msg;
            if s.recording
                && let Some(c) = s.cadence.get(&keys.robot_state())
            {
                break c.clone();
            }
        }
    })
    .await
    .expect("no status with the running episode's cadence");
    assert!(live.messages > 0 && live.achieved_hz > 0.0, "{live:?}");
    assert_eq!(live.target_hz, Some(30.0));
    let done = menu.press(TeleopEventKind::RecordStop, 2).await;
    assert_eq!(done.kind, EpisodeEventKind::Finalized);
    let first_path = dir
        .path()
        .join(format!("play/raw/{}.mcap", first.episode_id));
    let first_bytes = std::fs::read(&first_path).unwrap();

    // Episode 2: incompressible 640×480 frames, ~0.9 MB each, until the limit is hit.
    let second = menu.press(TeleopEventKind::RecordStart, 3).await;
    let rgb = bus
        .publisher::<RawImage>(&keys.camera_rgb("static").unwrap())
        .await
        .unwrap();
    let noise = examples::incompressible_bytes(640 * 480 * 3, 0x9E37_79B9_7F4A_7C15);
    let deadline = Instant::now() + Duration::from_secs(30);
    let error = loop {
        assert!(
            Instant::now() < deadline,
            "the full disk was never reported"
        );
        let stamp = now_ns();
        let img = RawImage {
            timestamp: Some(Timestamp::new(
                (stamp / 1_000_000_000) as u32,
                (stamp % 1_000_000_000) as u32,
            )),
            frame_id: "static_camera".into(),
            width: 640,
            height: 480,
            encoding: "rgb8".into(),
            step: 640 * 3,
            data: noise.clone().into(),
        };
        rgb.put(&img).await.unwrap();
        tokio::time::sleep(Duration::from_millis(33)).await;
        let mut reported = None;
        while let Some(s) = status.try_recv() {
            reported = reported.or(s.msg.last_error);
        }
        if let Some(e) = reported {
            break e;
        }
    };
    assert!(
        error.contains(&second.episode_id) && error.to_lowercase().contains("large"),
        "{error}"
    );
    // The stop reports the failure; the collector is still running and records again.
    menu.send(TeleopEventKind::RecordStop, 4).await;
    let third = menu.press(TeleopEventKind::RecordStart, 5).await;
    assert_eq!(third.kind, EpisodeEventKind::Started);
    stream(&bus, 0.5, 500).await;
    let third_done = menu.press(TeleopEventKind::RecordStop, 6).await;
    assert_eq!(third_done.kind, EpisodeEventKind::Finalized);
    assert_eq!(third_done.episode_id, third.episode_id);
    assert_eq!(std::fs::read(&first_path).unwrap(), first_bytes);
    let partial = dir
        .path()
        .join(format!("play/raw/{}.mcap.partial", second.episode_id));
    assert!(
        partial.exists(),
        "the cut episode's .partial is kept for salvage"
    );
    drop(child);
    bus.close().await.unwrap();

    // The next start (no limit) salvages what the cut episode had flushed.
    let out = collector(dir.path(), free_port(), &["--duration-s", "1"])
        .wait_with_output()
        .unwrap();
    assert!(out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stdout).contains(&format!("salvaged {}", second.episode_id))
    );
}
