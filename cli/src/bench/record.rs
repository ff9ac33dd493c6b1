//! `taco bench record`: recording throughput, two ways.
//!
//! - **Capacity**: the recorder's file path (wire bytes → MCAP chunks, compression as the
//!   probe chooses from the streams at 30 Hz, durable flushes every 500 ms) fed as fast as it
//!   takes them, against a plain sequential `write` of the same bytes to a file in the same
//!   run — the cost of the format.
//! - **Live**: N cameras at 640×480 and 30 Hz (raw rgb8, or JPEG) plus robot state published
//!   on one Zenoh session, recorded by the real `taco collect` node on another over loopback,
//!   started and stopped by record events like the VR menu button: achieved rate and drops
//!   per camera (from the episode's own cadence report), process CPU, MB/s written, and the
//!   largest N held at 30 Hz with zero drops.
//! - **Two 1280×720 RGB-D cameras** (rgb8 + 16UC1 depth, camera-like content: a textured
//!   scene under sensor noise, depth planes with range noise and holes) plus robot state at
//!   30 Hz, ~280 MB/s: both of the above, with the writer thread's CPU in the live run.

use std::collections::BTreeMap;
use std::io::Write as _;
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use taco_dataset::compression::{CompressionChoice, CompressionProbe};
use taco_dataset::recording::{EpisodeRecording, start_metadata};
use taco_dataset::{DatasetLayout, EpisodeId};
use taco_proto::{RawImage, RobotState, WireMessage, examples};

use super::Case;

mod content;
mod live;

use content::{frames, hd_feeds};
use live::{Live, REPEATS, SweepPoint, live};

const WIDTH: u32 = 640;
const HEIGHT: u32 = 480;
/// The RGB-D case's cameras.
const HD_WIDTH: u32 = 1280;
const HD_HEIGHT: u32 = 720;
const HD_CAMERAS: usize = 2;
/// Distinct frames per camera, cycled (so a compressor cannot just repeat the last one).
const VARIANTS: usize = 8;
const PERIOD_NS: u64 = 33_333_333;
/// Seconds of the streams the compression probe sees before a capacity run's episode starts.
const PROBE_SECONDS: u64 = 6;

/// One stream written by a capacity run: topic, encoding and payloads (cycled).
struct Stream {
    topic: String,
    encoding: String,
    payloads: Vec<Vec<u8>>,
}

/// A stream's payload at `tick`.
fn payload(s: &Stream, tick: usize) -> &[u8] {
    &s.payloads[tick % s.payloads.len()]
}

/// What a capacity run measured.
struct Capacity {
    input_mb: f64,
    file_mb: f64,
    taco_mb_per_s: f64,
    plain_mb_per_s: f64,
    choice: CompressionChoice,
}

impl Capacity {
    fn to_json(&self, ticks: usize) -> Value {
        json!({
            "ticks": ticks, "input_mb": self.input_mb, "file_mb": self.file_mb,
            "recorder_mb_per_s": self.taco_mb_per_s, "plain_mb_per_s": self.plain_mb_per_s,
            "capacity_cost": self.plain_mb_per_s / self.taco_mb_per_s,
            "compression": self.choice.compression,
            "estimated_saving": self.choice.estimated_saving,
            "probe": {
                "bytes_per_s": self.choice.bytes_per_s,
                "estimates": self.choice.estimates,
            },
        })
    }
}

/// Rounds of a capacity run, alternating which side goes first; the best of each side counts
/// (this VM's disk and CPU drift from one second to the next, and whichever side runs first
/// on fresh page-cache memory pays for it).
const CAPACITY_ROUNDS: usize = 3;

/// The recorder's file path at full speed vs a plain sequential write of the same bytes:
/// `ticks` ticks of one payload per stream, the compression chosen by the probe from the
/// first [`PROBE_SECONDS`] of the streams at 30 Hz (what the collector sees before an episode).
fn capacity(streams: &[Stream], ticks: usize) -> anyhow::Result<Capacity> {
    let dir = tempfile::tempdir()?;
    let layout = DatasetLayout::new(dir.path(), "bench")?;
    let mut probe = CompressionProbe::new();
    for tick in 0..(PROBE_SECONDS * 30) as usize {
        for s in streams {
            probe.observe(&s.topic, payload(s, tick), tick as u64 * PERIOD_NS);
        }
    }
    let choice = probe.choose();
    let total_bytes: u64 = (0..ticks)
        .flat_map(|t| streams.iter().map(move |s| payload(s, t).len() as u64))
        .sum();
    let (mut taco_s, mut plain_s, mut file_bytes) = (f64::INFINITY, f64::INFINITY, 0);
    for round in 0..CAPACITY_ROUNDS {
        let id = EpisodeId::new(1_797_206_400_000_000_000, "r1", round as u32 + 1)?;
        for side in [round % 2, 1 - round % 2] {
            if side == 0 {
                let t = Instant::now();
                file_bytes = record_ticks(&layout, id.clone(), streams, ticks, &choice)?;
                taco_s = taco_s.min(t.elapsed().as_secs_f64());
                drop(std::fs::remove_file(layout.raw(&id)));
            } else {
                let plain = dir.path().join("plain.bin");
                let t = Instant::now();
                let mut f =
                    std::io::BufWriter::with_capacity(1 << 20, std::fs::File::create(&plain)?);
                for tick in 0..ticks {
                    for s in streams {
                        f.write_all(payload(s, tick))?;
                    }
                }
                let f = f.into_inner().map_err(|e| e.into_error())?;
                f.sync_all()?;
                plain_s = plain_s.min(t.elapsed().as_secs_f64());
                drop(std::fs::remove_file(&plain));
            }
        }
    }
    let mb = total_bytes as f64 / 1e6;
    Ok(Capacity {
        input_mb: mb,
        file_mb: file_bytes as f64 / 1e6,
        taco_mb_per_s: mb / taco_s,
        plain_mb_per_s: mb / plain_s,
        choice,
    })
}

/// One episode of `ticks` ticks through the recorder's file path, flushed (synced) every
/// 500 ms as the collector does; the file's size.
fn record_ticks(
    layout: &DatasetLayout,
    id: EpisodeId,
    streams: &[Stream],
    ticks: usize,
    choice: &CompressionChoice,
) -> anyhow::Result<u64> {
    let meta = start_metadata(layout, &id, "bench", 0, None, BTreeMap::new());
    let mut rec = EpisodeRecording::start(layout, id, 0, meta, choice)?;
    let mut last_flush = Instant::now();
    for tick in 0..ticks {
        let ns = tick as u64 * PERIOD_NS;
        for s in streams {
            rec.write(&s.topic, &s.encoding, ns, ns, None, payload(s, tick))?;
        }
        if last_flush.elapsed() >= Duration::from_millis(500) {
            rec.flush()?;
            last_flush = Instant::now();
        }
    }
    let done = rec
        .finish(ticks as u64 * PERIOD_NS, BTreeMap::new(), BTreeMap::new())
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(done.bytes)
}

/// The 640×480 single-camera capacity case (raw or JPEG).
fn capacity_640(jpeg: bool, frames_n: usize) -> anyhow::Result<(Value, Case)> {
    let variants = frames(jpeg)?;
    let stream = Stream {
        topic: "taco/r1/camera/c0/rgb".into(),
        encoding: variants[0].0.clone(),
        payloads: variants.into_iter().map(|(_, p)| p).collect(),
    };
    let run = capacity(&[stream], frames_n)?;
    let mut cfg = run.to_json(frames_n);
    cfg["format"] = json!(if jpeg { "jpeg" } else { "raw" });
    Ok((
        cfg,
        Case {
            name: if jpeg {
                "record capacity, 640x480 JPEG"
            } else {
                "record capacity, 640x480 raw rgb8"
            },
            unit: "MB/s",
            taco: run.taco_mb_per_s,
            baseline_name: "plain sequential write + fsync",
            baseline: run.plain_mb_per_s,
            lower_is_better: false,
        },
    ))
}

/// Robot state payloads (JSON), one per variant.
fn state_payloads() -> anyhow::Result<Vec<Vec<u8>>> {
    (0..VARIANTS as u64)
        .map(|seq| {
            let s = RobotState {
                stamp_ns: seq * PERIOD_NS,
                seq,
                ..examples::robot_state()
            };
            Ok(s.encode()?)
        })
        .collect()
}

/// The RGB-D case: capacity (recorder file path vs a plain write of the same bytes), then a
/// live run through the collector node.
async fn rgbd_720(scale: f64, seconds: f64) -> anyhow::Result<(Value, Case)> {
    let keys = taco_proto::Keys::default();
    let mut streams = Vec::new();
    for feed in hd_feeds(&keys)? {
        let payloads = feed
            .frames
            .iter()
            .map(WireMessage::encode)
            .collect::<Result<_, _>>()?;
        streams.push(Stream {
            topic: feed.key,
            encoding: RawImage::ENCODING.to_owned(),
            payloads,
        });
    }
    streams.push(Stream {
        topic: keys.robot_state(),
        encoding: RobotState::ENCODING.to_owned(),
        payloads: state_payloads()?,
    });
    let ticks = ((150.0 * scale) as usize).max(30);
    let cap = capacity(&streams, ticks)?;
    drop(streams);
    let run = live(HD_CAMERAS, Live::Rgbd720, seconds).await?;
    let cost = cap.plain_mb_per_s / cap.taco_mb_per_s;
    Ok((
        json!({
            "cameras": HD_CAMERAS, "width": HD_WIDTH, "height": HD_HEIGHT,
            "streams": "rgb8 + 16UC1 depth per camera, robot state, 30 Hz",
            "capacity": cap.to_json(ticks),
            "live": run.to_json(),
            "targets": {
                "capacity_cost_at_most": 1.5, "capacity_cost_met": cost <= 1.5,
                "zero_drops": run.dropped == 0 && run.lost == 0, "held_30hz": run.held(),
            },
        }),
        Case {
            name: "record capacity, 2x 1280x720 RGB-D + state",
            unit: "MB/s",
            taco: cap.taco_mb_per_s,
            baseline_name: "plain sequential write + fsync",
            baseline: cap.plain_mb_per_s,
            lower_is_better: false,
        },
    ))
}

pub async fn cases(scale: f64) -> anyhow::Result<(Value, Vec<Case>)> {
    let frames_n = ((600.0 * scale) as usize).max(60);
    let (raw_cfg, raw_case) = capacity_640(false, frames_n)?;
    let (jpeg_cfg, jpeg_case) = capacity_640(true, frames_n * 4)?;
    let seconds = (4.0 * scale).max(1.0);
    let (rgbd_cfg, rgbd_case) = rgbd_720(scale, seconds).await?;
    let mut sweeps = serde_json::Map::new();
    let mut best = BTreeMap::new();
    for (kind, counts) in [
        (Live::Raw, [1usize, 2, 4, 6, 8]),
        (Live::Jpeg, [1, 2, 4, 8, 12]),
    ] {
        let mut points = Vec::new();
        let mut largest = 0;
        for n in counts {
            let mut runs = Vec::with_capacity(REPEATS);
            for _ in 0..REPEATS {
                runs.push(live(n, kind, seconds).await?);
            }
            let point = SweepPoint { cameras: n, runs };
            let held = point.held();
            points.push(point.to_json());
            if held {
                largest = n;
            } else {
                break; // more cameras would not hold either
            }
        }
        let name = if kind == Live::Jpeg { "jpeg" } else { "raw" };
        best.insert(name, largest);
        sweeps.insert(name.into(), Value::Array(points));
    }
    Ok((
        json!({
            "capacity": { "raw": raw_cfg, "jpeg": jpeg_cfg },
            "rgbd_720p": rgbd_cfg,
            "live_seconds_per_run": seconds,
            "live_runs_per_point": REPEATS,
            "live": sweeps,
            "largest_cameras_held_at_30hz": best,
            "width": WIDTH, "height": HEIGHT,
        }),
        vec![raw_case, jpeg_case, rgbd_case],
    ))
}
