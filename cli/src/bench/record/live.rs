//! The live part of `taco bench record`: N cameras at 30 Hz published over loopback Zenoh and
//! recorded by the `taco collect` node in this process, what the file kept, and what it cost.

use std::time::{Duration, Instant};

use anyhow::Context as _;
use serde_json::{Value, json};
use taco_bus::Bus;
use taco_dataset::{DatasetLayout, Sidecar};
use taco_proto::{
    CompressedImage, RawImage, RobotState, TeleopEvent, TeleopEventKind, WireMessage, examples,
    now_ns,
};

use super::content::{frames, hd_feeds, stamp};
use super::{HD_CAMERAS, PERIOD_NS, VARIANTS};

fn process_cpu_s() -> f64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::ProcessCPUTime);
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

/// CPU seconds (user + system) of this process's threads named `name` (Linux `/proc`, whose
/// times are in USER_HZ = 100 ticks a second, and which keeps the first 15 bytes of a thread's
/// name); 0 when there is none.
fn thread_cpu_s(name: &str) -> f64 {
    let name = name.get(..15).unwrap_or(name);
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return 0.0;
    };
    let mut ticks = 0u64;
    for task in tasks.flatten() {
        let comm = std::fs::read_to_string(task.path().join("comm")).unwrap_or_default();
        if comm.trim_end() != name {
            continue;
        }
        let stat = std::fs::read_to_string(task.path().join("stat")).unwrap_or_default();
        // Fields after "pid (comm) ": state is the first, utime the 12th, stime the 13th.
        let Some((_, rest)) = stat.rsplit_once(") ") else {
            continue;
        };
        let fields: Vec<&str> = rest.split_whitespace().collect();
        for i in [11, 12] {
            ticks += fields
                .get(i)
                .and_then(|f| f.parse::<u64>().ok())
                .unwrap_or(0);
        }
    }
    ticks as f64 / 100.0
}

fn teleop_event(kind: TeleopEventKind, seq: u64) -> TeleopEvent {
    TeleopEvent {
        kind,
        seq,
        stamp_ns: now_ns(),
        ..examples::teleop_event()
    }
}

/// What one live run achieved.
pub(super) struct LiveRun {
    cameras: usize,
    worst_hz: f64,
    pub(super) dropped: u64,
    missing: u64,
    /// Frames published between a stream's first and last recorded frame that are not in the
    /// file (lost anywhere on the way: Zenoh, the collector's queues, the writer).
    pub(super) lost: u64,
    /// Ticks the publisher itself sent late, by 1.5 periods or more after the one before (on
    /// a busy machine; the cadence counts each such gap as missing frames of every stream).
    late_ticks: u64,
    cpu_percent: f64,
    writer_cpu_percent: f64,
    mb_per_s: f64,
    compression: String,
}

impl LiveRun {
    pub(super) fn held(&self) -> bool {
        self.dropped == 0 && self.missing == 0 && self.worst_hz >= 29.0
    }

    pub(super) fn to_json(&self) -> Value {
        json!({
            "cameras": self.cameras, "worst_stream_hz": self.worst_hz,
            "dropped": self.dropped, "missing": self.missing, "lost": self.lost,
            "publisher_late_ticks": self.late_ticks,
            "cpu_percent_of_one_core": self.cpu_percent,
            "writer_thread_cpu_percent_of_one_core": self.writer_cpu_percent,
            "written_mb_per_s": self.mb_per_s,
            "compression": self.compression, "held_30hz": self.held(),
        })
    }
}

/// Live runs per sweep point. On a shared machine one run can lose a handful of frames to a
/// neighbour's burst (JPEG stopped at 4 cameras on 4 missing frames in one run, at 12 in
/// another), so a point holds when most of its runs do, and the spread is reported.
pub(super) const REPEATS: usize = 3;

/// One camera count of a sweep, run [`REPEATS`] times.
pub(super) struct SweepPoint {
    pub(super) cameras: usize,
    pub(super) runs: Vec<LiveRun>,
}

impl SweepPoint {
    fn held_runs(&self) -> usize {
        self.runs.iter().filter(|r| r.held()).count()
    }

    pub(super) fn held(&self) -> bool {
        2 * self.held_runs() > self.runs.len()
    }

    pub(super) fn to_json(&self) -> Value {
        let spread = |f: &dyn Fn(&LiveRun) -> f64| {
            let mut xs: Vec<f64> = self.runs.iter().map(f).collect();
            xs.sort_by(f64::total_cmp);
            json!({
                "min": xs.first(), "median": xs.get(xs.len() / 2), "max": xs.last(),
            })
        };
        json!({
            "cameras": self.cameras,
            "held_30hz": self.held(), "held_runs": self.held_runs(), "of_runs": self.runs.len(),
            "worst_stream_hz": spread(&|r| r.worst_hz),
            "missing": spread(&|r| r.missing as f64),
            "lost": spread(&|r| r.lost as f64),
            "cpu_percent_of_one_core": spread(&|r| r.cpu_percent),
            "runs": self.runs.iter().map(LiveRun::to_json).collect::<Vec<_>>(),
        })
    }
}

/// What a live run's cameras send.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Live {
    /// 640×480 raw rgb8.
    Raw,
    /// 640×480 JPEG.
    Jpeg,
    /// 1280×720 rgb8 + 16UC1 depth.
    Rgbd720,
}

/// A camera stream's publisher and its frames.
enum Camera {
    Raw(taco_bus::Publisher<RawImage>, Vec<RawImage>),
    Jpeg(taco_bus::Publisher<CompressedImage>, Vec<CompressedImage>),
}

/// N cameras at 30 Hz for `seconds`, recorded by the collector node over loopback Zenoh.
pub(super) async fn live(cameras: usize, kind: Live, seconds: f64) -> anyhow::Result<LiveRun> {
    let dir = tempfile::tempdir()?;
    let (robot, collector_bus) = Bus::loopback_pair().await?;
    let args = taco_collector::CollectArgs {
        root: dir.path().to_owned(),
        dataset: "bench".into(),
        ..taco_collector::CollectArgs::default()
    };
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let node = {
        let bus = collector_bus.clone();
        tokio::spawn(async move {
            taco_collector::node::run(&bus, &args, async {
                let _ = stopped.await;
            })
            .await
        })
    };
    let keys = robot.keys().clone();
    // Decoded once, restamped per frame (what a camera driver does).
    let mut streams: Vec<(String, Camera)> = Vec::new();
    if kind == Live::Rgbd720 {
        for feed in hd_feeds(&keys)? {
            let publisher = robot.publisher(&feed.key).await?;
            streams.push((feed.key, Camera::Raw(publisher, feed.frames)));
        }
    } else {
        let variants = frames(kind == Live::Jpeg)?;
        for c in 0..cameras {
            let key = keys.camera_rgb(&format!("c{c}"))?;
            let camera = if kind == Live::Jpeg {
                let frames = variants
                    .iter()
                    .map(|(_, p)| CompressedImage::decode(p))
                    .collect::<Result<_, _>>()?;
                Camera::Jpeg(robot.publisher(&key).await?, frames)
            } else {
                let frames = variants
                    .iter()
                    .map(|(_, p)| RawImage::decode(p))
                    .collect::<Result<_, _>>()?;
                Camera::Raw(robot.publisher(&key).await?, frames)
            };
            streams.push((key, camera));
        }
    }
    let states = robot.publisher::<RobotState>(&keys.robot_state()).await?;
    let events = robot.publisher::<TeleopEvent>(&keys.teleop_event()).await?;
    events.wait_for_subscribers(Duration::from_secs(10)).await?;
    // Let the collector see the streams before the episode (the compression probe).
    let ticks = (seconds * 30.0) as u64;
    let warmup = 15u64;
    let cpu0 = process_cpu_s();
    let writer0 = thread_cpu_s("collector-writer");
    let wall = Instant::now();
    let mut interval = tokio::time::interval(Duration::from_nanos(1_000_000_000 / 30));
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
    let mut seq = 0;
    let mut late_ticks = 0;
    let mut last_t: Option<u64> = None;
    let mut sent_ns = Vec::new();
    for tick in 0..warmup + ticks {
        interval.tick().await;
        if tick == warmup {
            seq += 1;
            events
                .put(&teleop_event(TeleopEventKind::RecordStart, seq))
                .await?;
        }
        let t = now_ns();
        if tick > warmup && last_t.is_some_and(|l| t.saturating_sub(l) >= PERIOD_NS * 3 / 2) {
            late_ticks += 1;
        }
        last_t = Some(t);
        sent_ns.push(t);
        for (c, (_, cam)) in streams.iter().enumerate() {
            let v = (tick as usize + c) % VARIANTS;
            match cam {
                Camera::Jpeg(publisher, frames) => {
                    let mut m = frames[v].clone();
                    m.timestamp = stamp(t);
                    publisher.put(&m).await?;
                }
                Camera::Raw(publisher, frames) => {
                    let mut m = frames[v].clone();
                    m.timestamp = stamp(t);
                    publisher.put(&m).await?;
                }
            }
        }
        let s = RobotState {
            stamp_ns: t,
            seq: tick,
            ..examples::robot_state()
        };
        states.put(&s).await?;
    }
    seq += 1;
    events
        .put(&teleop_event(TeleopEventKind::RecordStop, seq))
        .await?;
    let elapsed = wall.elapsed().as_secs_f64();
    // The stop finalizes in well under a second; then the node is stopped.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let cpu_s = process_cpu_s() - cpu0;
    let writer_s = thread_cpu_s("collector-writer") - writer0;
    let _ = stop.send(());
    let report = node.await.context("collector task")??;
    robot.close().await?;
    collector_bus.close().await?;
    let id = report
        .finalized
        .first()
        .context("the collector finalized no episode")?;
    let layout = DatasetLayout::new(dir.path(), "bench")?;
    let sidecar = Sidecar::read(&layout.sidecar(&id.parse()?))?.context("no sidecar")?;
    let cadence = sidecar.cadence.clone().unwrap_or_default();
    let mut worst_hz = f64::INFINITY;
    let mut missing = 0;
    let mut lost = 0;
    for (key, _) in &streams {
        let ch = cadence
            .channels
            .get(key)
            .with_context(|| format!("{key} recorded nothing"))?;
        worst_hz = worst_hz.min(ch.achieved_hz);
        missing += ch.missing_by_stamp;
        if let (Some(first), Some(last)) = (ch.first_stamp_ns, ch.last_stamp_ns) {
            // Stamps pass through Timestamp (whole ns), so they compare exactly.
            let sent = sent_ns.iter().filter(|&&t| t >= first && t <= last).count() as u64;
            lost += sent.saturating_sub(ch.messages);
        }
    }
    let raw_path = layout.raw(&id.parse()?);
    let start = taco_dataset::reader::metadata_records(&raw_path)?;
    let wall_s = elapsed + 1.5;
    Ok(LiveRun {
        cameras: if kind == Live::Rgbd720 {
            HD_CAMERAS
        } else {
            cameras
        },
        worst_hz,
        dropped: sidecar.dropped.values().sum(),
        missing,
        lost,
        late_ticks,
        // Publisher and collector share this process: the CPU of both.
        cpu_percent: 100.0 * cpu_s / wall_s,
        writer_cpu_percent: 100.0 * writer_s / wall_s,
        mb_per_s: sidecar.bytes as f64 / 1e6 / sidecar.duration_s.max(1e-9),
        compression: start
            .get("episode_start")
            .and_then(|m| m.get("compression").cloned())
            .unwrap_or_default(),
    })
}
