//! `taco bench record`: recording throughput, two ways.
//!
//! - **Capacity**: the recorder's file path (wire bytes → MCAP chunks, compression as the
//!   probe chooses, durable flushes) fed as fast as it takes them, against a plain sequential
//!   `write` of the same bytes to a file in the same run — the cost of the format.
//! - **Live**: N cameras at 640×480 and 30 Hz (raw rgb8, or JPEG) plus robot state published
//!   on one Zenoh session, recorded by the real `taco collect` node on another over loopback,
//!   started and stopped by record events like the VR menu button: achieved rate and drops
//!   per camera (from the episode's own cadence report), process CPU, MB/s written, and the
//!   largest N held at 30 Hz with zero drops.

use std::collections::BTreeMap;
use std::io::Write as _;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use serde_json::{Value, json};
use taco_bus::Bus;
use taco_dataset::compression::CompressionProbe;
use taco_dataset::recording::{EpisodeRecording, start_metadata};
use taco_dataset::{DatasetLayout, EpisodeId, Sidecar};
use taco_proto::{
    CompressedImage, RawImage, RobotState, TeleopEvent, TeleopEventKind, Timestamp, WireMessage,
    examples, now_ns,
};

use super::Case;

const WIDTH: u32 = 640;
const HEIGHT: u32 = 480;
/// Distinct frames per camera, cycled (so a compressor cannot just repeat the last one).
const VARIANTS: usize = 8;

fn process_cpu_s() -> f64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::ProcessCPUTime);
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

fn stamp(ns: u64) -> Option<Timestamp> {
    Some(Timestamp::new(
        (ns / 1_000_000_000) as u32,
        (ns % 1_000_000_000) as u32,
    ))
}

/// A textured 640×480 scene with sensor noise, different per variant: raw rgb8 pixels.
fn scene_pixels(variant: usize) -> Vec<u8> {
    let mut x = 0x9E37_79B9_7F4A_7C15u64 ^ (variant as u64 + 1).wrapping_mul(0xD1B5_4A32_D192_ED03);
    let mut px = Vec::with_capacity((WIDTH * HEIGHT * 3) as usize);
    for r in 0..HEIGHT {
        for c in 0..WIDTH {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let noise = (x % 9) as i32 - 4;
            let checker = ((r / 40 + c / 40 + variant as u32) % 2) as i32 * 60;
            let base = [
                90 + checker + (c / 8) as i32 % 40,
                110 + checker / 2 + (r / 8) as i32 % 30,
                70 + (variant as i32 * 13) % 50,
            ];
            px.extend(base.map(|v| (v + noise).clamp(0, 255) as u8));
        }
    }
    px
}

/// Frame payloads of one camera: raw `foxglove.RawImage` or JPEG `CompressedImage` (q 85).
fn frames(jpeg: bool) -> anyhow::Result<Vec<(String, Vec<u8>)>> {
    (0..VARIANTS)
        .map(|v| {
            let px = scene_pixels(v);
            if jpeg {
                let mut buf = Vec::new();
                image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, 85)
                    .encode(&px, WIDTH, HEIGHT, image::ExtendedColorType::Rgb8)
                    .context("encoding a JPEG frame")?;
                let m = CompressedImage {
                    timestamp: stamp(0),
                    frame_id: "cam".into(),
                    data: buf.into(),
                    format: "jpeg".into(),
                };
                Ok((CompressedImage::ENCODING.to_owned(), m.encode()?))
            } else {
                let m = RawImage {
                    timestamp: stamp(0),
                    frame_id: "cam".into(),
                    width: WIDTH,
                    height: HEIGHT,
                    encoding: "rgb8".into(),
                    step: WIDTH * 3,
                    data: px.into(),
                };
                Ok((RawImage::ENCODING.to_owned(), m.encode()?))
            }
        })
        .collect()
}

/// The recorder's file path at full speed vs a plain sequential write of the same bytes.
fn capacity(jpeg: bool, frames_n: usize) -> anyhow::Result<(Value, Case)> {
    let dir = tempfile::tempdir()?;
    let layout = DatasetLayout::new(dir.path(), "bench")?;
    let variants = frames(jpeg)?;
    let mut probe = CompressionProbe::new();
    for (i, (_, p)) in variants.iter().enumerate() {
        probe.observe("taco/r1/camera/c0/rgb", p, i as u64 * 5_000_000_000);
    }
    let choice = probe.choose();
    let id = EpisodeId::new(1_797_206_400_000_000_000, "r1", 1)?;
    let meta = start_metadata(&layout, &id, "bench", 0, None, BTreeMap::new());
    let total_bytes: u64 = (0..frames_n)
        .map(|i| variants[i % VARIANTS].1.len() as u64)
        .sum();
    let t = Instant::now();
    let mut rec = EpisodeRecording::start(&layout, id, 0, meta, &choice)?;
    let mut last_flush = Instant::now();
    for i in 0..frames_n {
        let (enc, p) = &variants[i % VARIANTS];
        let ns = i as u64 * 33_333_333;
        rec.write("taco/r1/camera/c0/rgb", enc, ns, ns, None, p)?;
        if last_flush.elapsed() >= Duration::from_millis(500) {
            rec.flush()?;
            last_flush = Instant::now();
        }
    }
    let done = rec
        .finish(
            frames_n as u64 * 33_333_333,
            BTreeMap::new(),
            BTreeMap::new(),
        )
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let taco_s = t.elapsed().as_secs_f64();

    let plain = dir.path().join("plain.bin");
    let t = Instant::now();
    let mut f = std::io::BufWriter::with_capacity(1 << 20, std::fs::File::create(&plain)?);
    for i in 0..frames_n {
        f.write_all(&variants[i % VARIANTS].1)?;
    }
    let f = f.into_inner().map_err(|e| e.into_error())?;
    f.sync_all()?;
    let plain_s = t.elapsed().as_secs_f64();
    let mb = total_bytes as f64 / 1e6;
    let kind = if jpeg { "jpeg" } else { "raw" };
    Ok((
        json!({
            "format": kind, "frames": frames_n, "input_mb": mb,
            "file_mb": done.bytes as f64 / 1e6, "compression": choice.compression,
            "estimated_saving": choice.estimated_saving,
        }),
        Case {
            name: if jpeg {
                "record capacity, 640x480 JPEG"
            } else {
                "record capacity, 640x480 raw rgb8"
            },
            unit: "MB/s",
            taco: mb / taco_s,
            baseline_name: "plain sequential write + fsync",
            baseline: mb / plain_s,
            lower_is_better: false,
        },
    ))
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
struct LiveRun {
    cameras: usize,
    worst_hz: f64,
    dropped: u64,
    missing: u64,
    cpu_percent: f64,
    mb_per_s: f64,
    compression: String,
}

impl LiveRun {
    fn held(&self) -> bool {
        self.dropped == 0 && self.missing == 0 && self.worst_hz >= 29.0
    }

    fn to_json(&self) -> Value {
        json!({
            "cameras": self.cameras, "worst_camera_hz": self.worst_hz,
            "dropped": self.dropped, "missing": self.missing,
            "cpu_percent_of_one_core": self.cpu_percent, "written_mb_per_s": self.mb_per_s,
            "compression": self.compression, "held_30hz": self.held(),
        })
    }
}

/// A camera's publisher and its frames.
enum Camera {
    Raw(taco_bus::Publisher<RawImage>, Vec<RawImage>),
    Jpeg(taco_bus::Publisher<CompressedImage>, Vec<CompressedImage>),
}

/// N cameras at 30 Hz for `seconds`, recorded by the collector node over loopback Zenoh.
async fn live(cameras: usize, jpeg: bool, seconds: f64) -> anyhow::Result<LiveRun> {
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
    let variants = frames(jpeg)?;
    // Decoded once, restamped per frame (what a camera driver does).
    let mut cams = Vec::new();
    for c in 0..cameras {
        let key = keys.camera_rgb(&format!("c{c}"))?;
        cams.push(if jpeg {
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
        });
    }
    let states = robot.publisher::<RobotState>(&keys.robot_state()).await?;
    let events = robot.publisher::<TeleopEvent>(&keys.teleop_event()).await?;
    events.wait_for_subscribers(Duration::from_secs(10)).await?;
    // Let the collector see the streams before the episode (the compression probe).
    let ticks = (seconds * 30.0) as u64;
    let warmup = 15u64;
    let cpu0 = process_cpu_s();
    let wall = Instant::now();
    let mut interval = tokio::time::interval(Duration::from_nanos(1_000_000_000 / 30));
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
    let mut seq = 0;
    for tick in 0..warmup + ticks {
        interval.tick().await;
        if tick == warmup {
            seq += 1;
            events
                .put(&teleop_event(TeleopEventKind::RecordStart, seq))
                .await?;
        }
        let t = now_ns();
        for (c, cam) in cams.iter().enumerate() {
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
    for c in 0..cameras {
        let ch = cadence
            .channels
            .get(&keys.camera_rgb(&format!("c{c}"))?)
            .context("a camera recorded nothing")?;
        worst_hz = worst_hz.min(ch.achieved_hz);
        missing += ch.missing_by_stamp;
    }
    let raw_path = layout.raw(&id.parse()?);
    let start = taco_dataset::reader::metadata_records(&raw_path)?;
    Ok(LiveRun {
        cameras,
        worst_hz,
        dropped: sidecar.dropped.values().sum(),
        missing,
        // Publisher and collector share this process: the CPU of both.
        cpu_percent: 100.0 * cpu_s / (elapsed + 1.5),
        mb_per_s: sidecar.bytes as f64 / 1e6 / sidecar.duration_s.max(1e-9),
        compression: start
            .get("episode_start")
            .and_then(|m| m.get("compression").cloned())
            .unwrap_or_default(),
    })
}

pub async fn cases(scale: f64) -> anyhow::Result<(Value, Vec<Case>)> {
    let frames_n = ((600.0 * scale) as usize).max(60);
    let (raw_cfg, raw_case) = capacity(false, frames_n)?;
    let (jpeg_cfg, jpeg_case) = capacity(true, frames_n * 4)?;
    let seconds = (4.0 * scale).max(1.0);
    let mut sweeps = serde_json::Map::new();
    let mut best = BTreeMap::new();
    for (jpeg, counts) in [(false, [1usize, 2, 4, 6, 8]), (true, [1, 2, 4, 8, 12])] {
        let mut runs = Vec::new();
        let mut largest = 0;
        for n in counts {
            let run = live(n, jpeg, seconds).await?;
            let held = run.held();
            runs.push(run.to_json());
            if held {
                largest = n;
            } else {
                break; // more cameras would not hold either
            }
        }
        let kind = if jpeg { "jpeg" } else { "raw" };
        best.insert(kind, largest);
        sweeps.insert(kind.into(), Value::Array(runs));
    }
    Ok((
        json!({
            "capacity": { "raw": raw_cfg, "jpeg": jpeg_cfg },
            "live_seconds_per_run": seconds,
            "live": sweeps,
            "largest_cameras_held_at_30hz": best,
            "width": WIDTH, "height": HEIGHT,
        }),
        vec![raw_case, jpeg_case],
    ))
}
