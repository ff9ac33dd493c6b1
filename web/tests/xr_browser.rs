//! The WebXR teleop link end to end in a real browser: Debian's chromium with an emulated Meta
//! Quest 3 (IWER, injected by `web/tests/browser/xr.mjs`, never served) opens `/xr` on a real
//! `taco web`, next to `taco sim` and `taco teleop` on a Zenoh loopback link, all in process.
//!
//! The page logs in with the token, enters immersive-ar and streams the right controller; the
//! script makes the paper's calibration gesture (grip, 20 cm along the robot's +x, menu), then a
//! clutched move of 10 cm along the robot's y and a 30° turn about the vertical, and this side
//! reads `robot/state` before and after: the TCP moved 0.10 m along base y (±2 mm), not along x
//! or z, and yawed 30° (±1°). A socket closed mid-motion leaves Engaged within 300 ms of the
//! last published sample, and the robot stops. Bad frames on a fresh socket (not JSON, wrong
//! types, oversize, a non-unit quaternion, a trigger out of range, 500 samples at once) are
//! counted by `GET /api/xr` and in the page's status, and none reaches `vr/controller`, whose
//! subscriber saw exactly the server's `published` count, with the bridge's seq unbroken.
//! Screenshots land in `target/browser-shots/xr-*.png`.
#![allow(clippy::unwrap_used)]

mod common;

use std::io::{BufRead as _, BufReader, Read as _, Write as _};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use taco_bus::{Bus, Delivery, WireMessage};
use taco_proto::validate::Validate as _;
use taco_proto::{EeCommand, RobotState, TeleopState, TeleopStatus, VrControllerState, now_ns};

const TOKEN: &str = "xr-browser-test-token-0123456789";

type Log<T> = Arc<Mutex<Vec<(u64, T)>>>;

/// Every message on `key`, with its receive time.
async fn record<T: WireMessage>(bus: &Bus, key: &str) -> Log<T> {
    let mut sub = bus
        .subscriber::<T>(key, Delivery::Queue(1 << 16))
        .await
        .unwrap();
    let log: Log<T> = Arc::default();
    let l = Arc::clone(&log);
    tokio::spawn(async move {
        while let Ok(r) = sub.recv().await {
            l.lock().unwrap().push((r.raw.received_ns, r.msg));
        }
    });
    log
}

fn last<T: Clone>(log: &Log<T>) -> Option<(u64, T)> {
    log.lock().unwrap().last().cloned()
}

/// Kills the browser script if the test fails on the way.
struct Script(Child);

impl Drop for Script {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A GET with the token over plain HTTP/1.1 (the answer is JSON with a Content-Length).
fn get_json(addr: std::net::SocketAddr, path: &str) -> Value {
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nAuthorization: Bearer {TOKEN}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    let (head, body) = text.split_once("\r\n\r\n").unwrap();
    assert!(head.starts_with("HTTP/1.1 200"), "GET {path}: {head}");
    serde_json::from_str(body).unwrap_or_else(|e| panic!("GET {path}: {e}: {body}"))
}

/// What the Rust side checks at each of the script's checkpoints.
struct Checks {
    addr: std::net::SocketAddr,
    states: Log<RobotState>,
    teleop: Log<TeleopStatus>,
    vr: Log<VrControllerState>,
    cmds: Log<EeCommand>,
    tcp_calibrated: Option<RobotState>,
    tcp_moved: Option<RobotState>,
    closing_ns: u64,
    report: Vec<String>,
}

fn tcp(s: &RobotState) -> [f64; 3] {
    s.base_from_tcp.pos_m
}

impl Checks {
    fn teleop_state(&self) -> Option<TeleopStatus> {
        last(&self.teleop).map(|(_, s)| s)
    }

    /// A robot state received after now.
    fn fresh_state(&self) -> RobotState {
        let since = now_ns();
        let deadline = Instant::now() + Duration::from_secs(2);
        loop {
            if let Some((t, s)) = last(&self.states)
                && t > since
            {
                return s;
            }
            assert!(Instant::now() < deadline, "no robot/state for 2 s");
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn on_sync(&mut self, name: &str, data: &Value) -> Result<(), String> {
        match name {
            "entered" => {
                let st = self.teleop_state().ok_or("no teleop/status")?;
                if st.state != TeleopState::Uncalibrated {
                    return Err(format!("teleop starts {:?}, not uncalibrated", st.state));
                }
                self.report.push(format!(
                    "page {:.1} fps, server {} Hz",
                    data["fps"].as_f64().unwrap_or(f64::NAN),
                    data["sample_hz"]
                ));
            }
            "calibrated" => {
                let st = self.teleop_state().ok_or("no teleop/status")?;
                if st.state != TeleopState::Idle || st.calibration_id.is_none() {
                    return Err(format!("after the gesture teleop is {st:?}"));
                }
                self.tcp_calibrated = Some(self.fresh_state());
            }
            "moved" => {
                std::thread::sleep(Duration::from_millis(400));
                let before = self.tcp_calibrated.clone().ok_or("no TCP before")?;
                let after = self.fresh_state();
                let (p0, p1) = (tcp(&before), tcp(&after));
                let d = [p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]];
                let r0 = taco_proto::na::isometry(&before.base_from_tcp).rotation;
                let r1 = taco_proto::na::isometry(&after.base_from_tcp).rotation;
                // The turn, in the base frame: R1·R0ᵀ.
                let (roll, pitch, yaw) = (r1 * r0.inverse()).euler_angles();
                let (roll, pitch, yaw) = (roll.to_degrees(), pitch.to_degrees(), yaw.to_degrees());
                let moved = format!(
                    "TCP moved ({:+.4}, {:+.4}, {:+.4}) m, turned roll {roll:+.2}° pitch {pitch:+.2}° yaw {yaw:+.2}°",
                    d[0], d[1], d[2]
                );
                self.report.push(moved.clone());
                let ok = (d[1] - 0.10).abs() <= 0.002
                    && d[0].abs() <= 0.002
                    && d[2].abs() <= 0.002
                    && (yaw - 30.0).abs() <= 1.0
                    && roll.abs() <= 1.0
                    && pitch.abs() <= 1.0;
                if !ok {
                    return Err(format!(
                        "{moved}; expected (0, +0.100, 0) ± 2 mm and yaw +30° ± 1°"
                    ));
                }
                self.tcp_moved = Some(after);
            }
            "closing" => {
                self.closing_ns = now_ns();
                let st = self.teleop_state().ok_or("no teleop/status")?;
                if st.state != TeleopState::Engaged {
                    return Err(format!("not engaged before the close: {:?}", st.state));
                }
            }
            "closed" => {
                // The first status after the close that is not Engaged.
                let deadline = Instant::now() + Duration::from_secs(2);
                let (left_ns, left) = loop {
                    let found = self
                        .teleop
                        .lock()
                        .unwrap()
                        .iter()
                        .find(|(t, s)| *t > self.closing_ns && s.state != TeleopState::Engaged)
                        .cloned();
                    if let Some(f) = found {
                        break f;
                    }
                    if Instant::now() > deadline {
                        return Err("teleop still engaged 2 s after the socket closed".into());
                    }
                    std::thread::sleep(Duration::from_millis(10));
                };
                let last_sample_ns = self
                    .vr
                    .lock()
                    .unwrap()
                    .iter()
                    .map(|(t, _)| *t)
                    .filter(|t| *t <= left_ns)
                    .max()
                    .ok_or("no vr/controller sample")?;
                let after_ms = (left_ns - last_sample_ns) as f64 / 1e6;
                self.report.push(format!(
                    "socket closed: teleop {:?} ({:?}) {after_ms:.0} ms after the last sample",
                    left.state, left.message
                ));
                if after_ms > 300.0 {
                    return Err(format!("disengaged {after_ms:.0} ms after the last sample"));
                }
                let moved = self.tcp_moved.clone().ok_or("no TCP after the move")?;
                let a = self.fresh_state();
                let travel = (tcp(&a)[1] - tcp(&moved)[1]).abs();
                if travel < 0.005 {
                    return Err(format!(
                        "the robot barely moved before the close ({travel:.4} m)"
                    ));
                }
                std::thread::sleep(Duration::from_millis(600));
                let b = self.fresh_state();
                let drift = (0..3)
                    .map(|k| (tcp(&b)[k] - tcp(&a)[k]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                let late = self
                    .cmds
                    .lock()
                    .unwrap()
                    .iter()
                    .filter(|(t, _)| *t > left_ns + 50_000_000)
                    .count();
                self.report.push(format!(
                    "after the close: moved {:.1} mm before, {:.2} mm drift in 0.6 s, {late} commands",
                    travel * 1e3,
                    drift * 1e3
                ));
                if drift > 0.001 || late > 0 {
                    return Err(format!(
                        "the robot did not stop: {drift:.4} m drift, {late} commands after the release"
                    ));
                }
            }
            "bad-frames" => {
                std::thread::sleep(Duration::from_millis(500));
                let xr = get_json(self.addr, "/api/xr");
                let robot = xr["robots"]
                    .as_array()
                    .and_then(|rs| rs.iter().find(|r| r["robot"] == "r1"))
                    .ok_or_else(|| format!("GET /api/xr has no r1: {xr}"))?;
                let totals = &robot["totals"];
                let refused = |k: &str| totals["refused"][k].as_u64().unwrap_or(0);
                let page_refused = |k: &str| data["link"]["refused"][k].as_u64().unwrap_or(0);
                self.report.push(format!("GET /api/xr r1: {robot}"));
                for (k, min) in [
                    ("malformed", 2),
                    ("oversize", 1),
                    ("invalid", 2),
                    ("flood", 400),
                ] {
                    if refused(k) < min || page_refused(k) < min {
                        return Err(format!(
                            "{k}: server {} and page {} (at least {min}); {robot}",
                            refused(k),
                            page_refused(k)
                        ));
                    }
                }
                let vr = self.vr.lock().unwrap().clone();
                let published = totals["published"].as_u64().unwrap_or(0);
                if vr.len() as u64 != published {
                    let seqs: Vec<u64> = vr.iter().map(|(_, s)| s.seq).collect();
                    let missing: Vec<u64> = (1..=published).filter(|q| !seqs.contains(q)).collect();
                    return Err(format!(
                        "vr/controller saw {} samples, the server published {published}; missing seqs {missing:?}, first {:?} last {:?}",
                        vr.len(),
                        seqs.first(),
                        seqs.last()
                    ));
                }
                let near = |s: &VrControllerState, v: f64| {
                    s.tracking_from_controller
                        .pos_m
                        .iter()
                        .all(|x| (x - v).abs() < 1e-9)
                };
                for marker in [0.111, 0.222, 0.333, 0.777, 0.666] {
                    if let Some((_, s)) = vr.iter().find(|(_, s)| near(s, marker)) {
                        return Err(format!("a refused frame was published: {s:?}"));
                    }
                }
                let flood_seen = vr.iter().filter(|(_, s)| near(s, 0.555)).count() as u64;
                // The budget passes its burst (8) plus 150/s while the server reads the 500: a
                // loaded make test read them in ~90 ms (21 passed, 471 refused as flood and 8 as
                // stale), so the bound allows half a second of refill.
                if flood_seen > 8 + 75 || flood_seen + page_refused("flood") > 500 {
                    return Err(format!(
                        "of 500 samples at once, {flood_seen} were published and {} refused as flood",
                        page_refused("flood")
                    ));
                }
                if vr.iter().any(|(_, s)| s.validate().is_err()) {
                    return Err("an invalid sample was published".into());
                }
                let gaps = vr
                    .windows(2)
                    .filter(|w| w[1].1.seq != w[0].1.seq + 1)
                    .count();
                if gaps > 0 {
                    return Err(format!(
                        "the bridge's seq has {gaps} gaps over the sessions"
                    ));
                }
                self.report.push(format!(
                    "vr/controller: {} samples = published; flood: {flood_seen} published, {} refused",
                    vr.len(),
                    page_refused("flood")
                ));
            }
            other => return Err(format!("unknown checkpoint {other}")),
        }
        Ok(())
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_headset_drives_the_sim_through_the_xr_page() {
    let started = Instant::now();
    let (chromium, here) = common::browser_setup("iwer/build/iwer.min.js");
    let script = here.join("tests/browser/xr.mjs");

    // Sim and the observer on one session; web and teleop on the other, so that commands,
    // robot states and teleop's status cross a real Zenoh link.
    let (sim_bus, web_bus) = Bus::loopback_pair().await.unwrap();
    let keys = sim_bus.keys().clone();
    let states = record::<RobotState>(&sim_bus, &keys.robot_state()).await;
    let teleop = record::<TeleopStatus>(&sim_bus, &keys.teleop_status()).await;
    // On the server's own session: `vr/controller` is control traffic (congestion control
    // Drop), so across a loaded link a sample may be dropped by design; locally the count is
    // exact, which is what the published == seen check needs.
    let vr = record::<VrControllerState>(&web_bus, &keys.vr_controller()).await;
    let cmds = record::<EeCommand>(&sim_bus, &keys.robot_cmd()).await;

    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let until_stop = |mut rx: tokio::sync::watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|s| *s).await;
    };
    let sim = {
        let bus = sim_bus.clone();
        let stop = until_stop(stop_rx.clone());
        tokio::spawn(async move {
            taco_sim::node::run(&bus, &taco_sim::node::SimArgs::default(), stop).await
        })
    };
    let calibration = tempfile::tempdir().unwrap();
    let teleop_node = {
        let bus = web_bus.clone();
        let args = taco_teleop::node::TeleopArgs {
            calibration_dir: calibration.path().to_owned(),
            ..taco_teleop::node::TeleopArgs::default()
        };
        let stop = until_stop(stop_rx.clone());
        tokio::spawn(async move { taco_teleop::node::run(&bus, &args, stop).await })
    };
    let root = tempfile::tempdir().unwrap();
    let mut args = taco_web::WebArgs::local(root.path().to_owned(), vec![], vec![], 0);
    args.token = Some(TOKEN.into());
    let dashboard = taco_web::node::start(web_bus.clone(), &args).await.unwrap();
    let addr = dashboard.addr;

    // Everyone is up: the sim's state and a camera frame, teleop's status.
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let live = tokio::task::spawn_blocking(move || get_json(addr, "/api/live"))
            .await
            .unwrap();
        let cams = live["robots"][0]["cameras"].as_array().map_or(0, Vec::len);
        if last(&states).is_some() && last(&teleop).is_some() && cams > 0 {
            break;
        }
        assert!(Instant::now() < deadline, "nodes not up in 20 s: {live}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    let shots = here.join("../target/browser-shots");
    std::fs::create_dir_all(&shots).unwrap();
    for e in std::fs::read_dir(&shots).unwrap().flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with("xr-") && name.ends_with(".png") {
            let _ = std::fs::remove_file(e.path());
        }
    }
    let mut checks = Checks {
        addr,
        states,
        teleop,
        vr,
        cmds,
        tcp_calibrated: None,
        tcp_moved: None,
        closing_ns: 0,
        report: Vec::new(),
    };
    let shots_dir = shots.clone();
    let (status, out, err, checks) = tokio::task::spawn_blocking(move || {
        let mut child = Script(
            Command::new("node")
                .arg(&script)
                .env("BASE_URL", format!("http://{addr}"))
                .env("TOKEN", TOKEN)
                .env("SHOTS_DIR", &shots_dir)
                .env("CHROMIUM", chromium)
                .stdin(Stdio::piped())
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .expect("node runs (Node.js is on the machine; `make setup` checks)"),
        );
        let mut stdin = child.0.stdin.take().unwrap();
        let stdout = BufReader::new(child.0.stdout.take().unwrap());
        let mut stderr = child.0.stderr.take().unwrap();
        let err = std::thread::spawn(move || {
            let mut s = String::new();
            let _ = stderr.read_to_string(&mut s);
            s
        });
        let mut out = String::new();
        for line in stdout.lines() {
            let Ok(line) = line else { break };
            if let Some(rest) = line.strip_prefix("@@sync ") {
                let (name, data) = rest.split_once(' ').unwrap_or((rest, "{}"));
                let data: Value = serde_json::from_str(data).unwrap_or(Value::Null);
                let reply = match checks.on_sync(name, &data) {
                    Ok(()) => json!({ "ok": true }),
                    Err(e) => {
                        checks.report.push(format!("FAILED at {name}: {e}"));
                        json!({ "error": e })
                    }
                };
                out += &format!("{line}\n  -> {reply}\n");
                let _ = writeln!(stdin, "{reply}");
                let _ = stdin.flush();
            } else {
                out += &line;
                out.push('\n');
            }
        }
        let status = child.0.wait().unwrap();
        (status, out, err.join().unwrap_or_default(), checks)
    })
    .await
    .unwrap();
    let _ = stop_tx.send(true);
    let report = checks.report.join("\n");
    println!(
        "{out}\n{report}\ntook {:.1} s",
        started.elapsed().as_secs_f64()
    );
    assert!(
        status.success(),
        "xr browser test failed:\n{out}\n{err}\nchecks:\n{report}"
    );
    assert!(
        !report.contains("FAILED"),
        "checks failed:\n{report}\n{out}"
    );
    let shots: Vec<_> = std::fs::read_dir(&shots)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("xr-"))
        .collect();
    assert!(shots.len() >= 5, "screenshots: {}", shots.len());
    dashboard.stop().await.unwrap();
    let teleop_report = teleop_node.await.unwrap().unwrap();
    assert!(teleop_report.calibration_id.is_some(), "{teleop_report:?}");
    sim.await.unwrap().unwrap();
}
