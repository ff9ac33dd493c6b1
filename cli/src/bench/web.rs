//! `taco bench web`: the dashboard on a one-hour episode (`--scale 1`; shorter below), through
//! its real HTTP server on loopback, the way the browser asks:
//! - time to the first frame of a freshly started dashboard (index, chunk, JPEG), against the
//!   2 s the issue allows;
//! - time to the whole episode's plot data (2000 points), against reading every robot state
//!   of the file (what a viewer without the index must do);
//! - frames per second served during playback (four streams, one connection, one request in
//!   flight), against encoding the same frames to JPEG in process (no HTTP, no lookup).
//!
//! Past its chunk budget the first plot answer is a sample; `config.plot_complete_ms` is when
//! the background scan made the whole-resolution answer available.
//!
//! The episode is written by the dataset's own `EpisodeWriter` (zstd chunks, message
//! indexes) the way the simulator's recordings are: 30 Hz state and command, the static camera
//! 200×150 and the gripper camera 200×200, each RGB and depth (≈350 KB a tick, a 4 MiB chunk
//! every ~0.4 s), and teleop events every 5 s; not timed. The frames move with time but are
//! synthetic, so zstd shrinks them more than rendered ones.

use std::time::Instant;

use anyhow::ensure;
use serde_json::{Value, json};
use taco_bus::Bus;
use taco_dataset::{DatasetLayout, EpisodeId, EpisodeWriter};
use taco_proto::{
    EeCommand, RawImage, RobotState, TeleopEvent, TeleopEventKind, WireMessage, examples,
};

use super::Case;
use crate::http::Client;

const RATE_HZ: u64 = 30;
/// Camera streams: name, encoding, width, height (the simulator's).
const CAMERAS: [(&str, &str, u32, u32); 4] = [
    ("static", "rgb8", 200, 150),
    ("static", "16UC1", 200, 150),
    ("gripper", "rgb8", 200, 200),
    ("gripper", "16UC1", 200, 200),
];

fn frame(encoding: &str, w: u32, h: u32, tick: u64) -> RawImage {
    // A pattern that moves with time, so consecutive frames differ as a camera's do.
    let mut img = if encoding == "16UC1" {
        examples::raw_depth(w, h)
    } else {
        examples::raw_rgb(w, h)
    };
    let shift = (tick % 64) as usize;
    let bpp = if encoding == "16UC1" { 2 } else { 3 };
    let mut data = vec![0u8; (w * h) as usize * bpp];
    for (i, px) in data.chunks_exact_mut(bpp).enumerate() {
        let (x, y) = (i % w as usize, i / w as usize);
        if bpp == 2 {
            let mm = 400 + ((x + shift) % 128) as u16 * 8 + (y as u16 % 16);
            px.copy_from_slice(&mm.to_le_bytes());
        } else {
            px[0] = ((x + shift) * 2) as u8;
            px[1] = (y * 2) as u8;
            px[2] = ((x ^ y) + shift) as u8;
        }
    }
    img.data = data.into();
    img
}

fn topic(cam: &str, encoding: &str) -> String {
    let kind = if encoding == "16UC1" { "depth" } else { "rgb" };
    format!("taco/r1/camera/{cam}/{kind}")
}

/// Writes a `duration_s` episode; returns its id and size.
fn write_episode(layout: &DatasetLayout, duration_s: f64) -> anyhow::Result<(EpisodeId, u64)> {
    let start_ns = 1_797_206_400_000_000_000u64;
    let id = EpisodeId::new(start_ns, "r1", 1)?;
    let mut w = EpisodeWriter::create(layout, &id)?;
    let ticks = (duration_s * RATE_HZ as f64) as u64;
    let frames: Vec<Vec<Vec<u8>>> = (0..16)
        .map(|v| {
            CAMERAS
                .iter()
                .map(|(_, enc, width, height)| frame(enc, *width, *height, v * 4).encode())
                .collect::<Result<Vec<_>, _>>()
        })
        .collect::<Result<_, _>>()?;
    let pb = crate::progress_bar("episode", "{percent}% of a {len}-tick episode written");
    pb.set_length(ticks);
    let mut state = examples::robot_state();
    let mut cmd = examples::ee_command();
    for t in 0..ticks {
        let at = start_ns + t * 1_000_000_000 / RATE_HZ;
        let s = t as f64 / RATE_HZ as f64;
        state.stamp_ns = at;
        state.seq = t;
        state.base_from_tcp.pos_m = [0.4 + 0.1 * (s * 0.5).sin(), 0.1 * (s * 0.3).cos(), 0.3];
        cmd.stamp_ns = at;
        cmd.seq = t;
        cmd.base_from_tcp.pos_m = state.base_from_tcp.pos_m;
        w.write(
            "taco/r1/robot/state",
            RobotState::ENCODING,
            at,
            at,
            t,
            &state.encode()?,
        )?;
        w.write(
            "taco/r1/robot/cmd",
            EeCommand::ENCODING,
            at,
            at,
            t,
            &cmd.encode()?,
        )?;
        for (c, (cam, enc, _, _)) in CAMERAS.iter().enumerate() {
            let f = &frames[(t % 16) as usize][c];
            w.write(&topic(cam, enc), RawImage::ENCODING, at, at, t, f)?;
        }
        if t % (5 * RATE_HZ) == 0 {
            let e = TeleopEvent {
                stamp_ns: at,
                seq: t,
                kind: if t % (10 * RATE_HZ) == 0 {
                    TeleopEventKind::Engaged
                } else {
                    TeleopEventKind::Released
                },
                origin: "teleop".into(),
                detail: Default::default(),
            };
            w.write(
                "taco/r1/teleop/event",
                TeleopEvent::ENCODING,
                at,
                at,
                t,
                &e.encode()?,
            )?;
        }
        if t % 3000 == 0 {
            pb.set_position(t);
        }
    }
    pb.finish_and_clear();
    let done = w.finish(Default::default())?;
    Ok((id, std::fs::metadata(&done.path)?.len()))
}

/// Every robot state of the file, through the MCAP reader (chunks decompressed in order).
fn read_every_state(path: &std::path::Path) -> anyhow::Result<u64> {
    let file = std::io::BufReader::with_capacity(1 << 20, std::fs::File::open(path)?);
    let mut n = 0;
    for m in mcap::io::MessageReader::new(file) {
        let m = m?;
        if m.channel.topic.ends_with("/robot/state") {
            std::hint::black_box(RobotState::decode(&m.data).ok());
            n += 1;
        }
    }
    Ok(n)
}

async fn dashboard(root: &std::path::Path) -> anyhow::Result<taco_web::Dashboard> {
    let (bus, _peer) = Bus::loopback_pair().await?;
    let args = taco_web::WebArgs::local(root.to_owned(), vec![], vec![], 0);
    Ok(taco_web::node::start(bus, &args).await?)
}

fn ok(r: crate::http::Reply, what: &str) -> anyhow::Result<crate::http::Reply> {
    ensure!(
        r.status == 200,
        "{what}: HTTP {} {}",
        r.status,
        String::from_utf8_lossy(&r.body)
    );
    Ok(r)
}

pub async fn cases(scale: f64) -> anyhow::Result<(Value, Vec<Case>)> {
    let dir = tempfile::tempdir()?;
    let duration_s = (3600.0 * scale).max(20.0);
    let layout = DatasetLayout::new(dir.path(), "bench")?;
    let l2 = layout.clone();
    let (id, bytes) = tokio::task::spawn_blocking(move || write_episode(&l2, duration_s)).await??;
    let base = format!("/api/episodes/bench/{id}");

    // Cold: a dashboard that has never seen the file.
    let cold = dashboard(dir.path()).await?;
    let addr = cold.addr;
    let b = base.clone();
    let (first_frame_ms, plot_ms, points, detail, sampled, complete_ms) =
        tokio::task::spawn_blocking(move || {
            let mut c = Client::connect(addr)?;
            let t = Instant::now();
            let detail = ok(c.get(&b)?, "episode")?.json()?;
            ok(
                c.get(&format!("{b}/frame?stream=static/rgb&t_s=0"))?,
                "first frame",
            )?;
            let first_frame_ms = t.elapsed().as_secs_f64() * 1e3;
            let t = Instant::now();
            let series = ok(c.get(&format!("{b}/series?max_points=2000"))?, "plot data")?.json()?;
            let plot_ms = t.elapsed().as_secs_f64() * 1e3;
            let points = series["groups"][0]["t_s"].as_array().map_or(0, Vec::len);
            let sampled = series["complete"] == json!(false);
            // The background scan: poll as the page does until the answer is complete.
            let mut complete_ms = plot_ms;
            if sampled {
                loop {
                    std::thread::sleep(std::time::Duration::from_millis(100));
                    let s =
                        ok(c.get(&format!("{b}/series?max_points=2000"))?, "plot data")?.json()?;
                    if s["complete"] == json!(true) {
                        complete_ms = t.elapsed().as_secs_f64() * 1e3;
                        break;
                    }
                    ensure!(
                        t.elapsed().as_secs() < 600,
                        "the series scan did not finish"
                    );
                }
            }
            anyhow::Ok((
                first_frame_ms,
                plot_ms,
                points,
                detail,
                sampled,
                complete_ms,
            ))
        })
        .await??;
    cold.stop().await?;
    let raw = layout.raw(&id);
    let t = Instant::now();
    let states = tokio::task::spawn_blocking(move || read_every_state(&raw)).await??;
    let full_read_ms = t.elapsed().as_secs_f64() * 1e3;

    // Playback from the middle: every camera at each 30 Hz step, one request at a time.
    let warm = dashboard(dir.path()).await?;
    let addr = warm.addr;
    let steps = ((300.0 * scale.sqrt()) as u64).clamp(60, 600);
    let mid_s = duration_s / 2.0;
    let b = base.clone();
    let (served_fps, jpeg_fps, frames_bytes) = tokio::task::spawn_blocking(move || {
        let mut c = Client::connect(addr)?;
        let streams = ["static/rgb", "static/depth", "gripper/rgb", "gripper/depth"];
        let mut total = 0usize;
        let t = Instant::now();
        for k in 0..steps {
            let at = mid_s + k as f64 / RATE_HZ as f64;
            for s in streams {
                let r = ok(
                    c.get(&format!("{b}/frame?stream={s}&t_s={at:.4}"))?,
                    "frame",
                )?;
                total += r.body.len();
            }
        }
        let served_fps = (steps * CAMERAS.len() as u64) as f64 / t.elapsed().as_secs_f64();
        let frames: Vec<Vec<u8>> = CAMERAS
            .iter()
            .map(|(_, enc, w, h)| frame(enc, *w, *h, 7).encode())
            .collect::<Result<_, _>>()?;
        let t = Instant::now();
        for k in 0..steps {
            for f in &frames {
                let range =
                    taco_web::frames::depth_range_of(RawImage::ENCODING, f).unwrap_or_default();
                std::hint::black_box(
                    taco_web::frames::to_jpeg(RawImage::ENCODING, f, range)?.len() + k as usize,
                );
            }
        }
        let jpeg_fps = (steps * CAMERAS.len() as u64) as f64 / t.elapsed().as_secs_f64();
        anyhow::Ok((served_fps, jpeg_fps, total))
    })
    .await??;
    warm.stop().await?;
    let chunks = detail["channels"].as_array().map_or(0, Vec::len);
    let config = json!({
        "episode_s": duration_s,
        "file_bytes": bytes,
        "channels": chunks,
        "cameras": CAMERAS.iter().map(|(c, e, w, h)| format!("{c} {e} {w}x{h}")).collect::<Vec<_>>(),
        "states_in_file": states,
        "plot_points": points,
        "plot_sampled": sampled,
        "plot_complete_ms": complete_ms,
        "events": detail["events"].as_array().map_or(0, Vec::len),
        "playback_steps": steps,
        "mean_jpeg_bytes": frames_bytes as f64 / (steps * CAMERAS.len() as u64) as f64,
        "note": "the file was just written: the OS page cache holds it (a cold disk adds its read time)",
    });
    let cases = vec![
        Case {
            name: "first frame, fresh dashboard",
            unit: "ms",
            taco: first_frame_ms,
            baseline_name: "2 s target (issue 8)",
            baseline: 2000.0,
            lower_is_better: true,
        },
        Case {
            name: "plot data, whole episode (first answer)",
            unit: "ms",
            taco: plot_ms,
            baseline_name: "every robot state read, no index",
            baseline: full_read_ms,
            lower_is_better: true,
        },
        Case {
            name: "frames served in playback",
            unit: "frames/s",
            taco: served_fps,
            baseline_name: "JPEG encoding alone, in process",
            baseline: jpeg_fps,
            lower_is_better: false,
        },
    ];
    ensure!(points > 0, "the plot data is empty");
    Ok((config, cases))
}
