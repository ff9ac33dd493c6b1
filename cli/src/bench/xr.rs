//! `taco bench xr`: the WebXR link (web/XR.md) on loopback, the way a headset's page uses it —
//! one WebSocket to `/api/xr/ws?robot=r1` with the token as `Authorization: Bearer` (no
//! `Origin`, as a tool), `hello`, every `ping` answered at once by a `pong` stamped with this
//! process's own monotonic clock (the page's `performance.now()`), then samples.
//!
//! Two Zenoh peers in this process (`Bus::loopback_pair`, tcp/127.0.0.1): the dashboard
//! (`taco_web::node::start`) on the first, every measuring subscriber on the second, so both
//! paths of a case cross the same link. Every time is host clock ([`now_ns`]) from just before
//! the send (the message already serialized) to the sample's arrival in the subscriber's Zenoh
//! callback (`RawSample::received_ns`).
//!
//! - **Bridge**: a sample sent on the WebSocket until its `VrControllerState` arrives on
//!   `vr/controller` (the server parses, validates, stamps by the measured clock, publishes),
//!   against a bare Zenoh put of the same `VrControllerState`'s encoded bytes on the same key
//!   from the first peer, with the typed publisher's encoding and QoS. One sample in flight at a
//!   time, the two paths alternating sample by sample (which goes first rotates each round),
//!   240 sends a second in all: 120 Hz on the socket, under the link's 150/s. A sample is told
//!   apart by `stick_pressed` (the path) and `trigger` (its index), which the bridge passes on.
//!   "added p99" is the bridge's p99 less the bare put's; the goal is ≤ 1 ms.
//! - **End to end**: `taco sim` and `taco teleop` (its node, with a saved calibration so that
//!   it starts idle) on the second peer; the controller is engaged (grip press edge), streamed
//!   at 120 Hz and, after 4–12 unchanged samples (so the change falls at any phase of teleop's
//!   30 Hz timer), stepped 4 mm in x; timed from the send of the changed sample to the first
//!   `robot/cmd` whose target moved by that step. Trials alternate between the socket and the
//!   same samples put on the bus directly (no bridge), each trial's samples all on one path.
//!   The timer's phase dominates: ≈ 0–33 ms on either path.
//!
//! The first rounds of each part are discarded (connection warm-up, first allocations).

use std::time::{Duration, Instant};

use anyhow::{Context as _, bail, ensure};
use futures_util::{SinkExt as _, StreamExt as _};
use serde_json::{Value, json};
use taco_bus::zenoh::bytes::Encoding;
use taco_bus::zenoh::qos::{CongestionControl, Priority};
use taco_bus::{Bus, Delivery, RawSample, RawSubscriber};
use taco_proto::{
    EeCommand, Pose, TeleopState, TeleopStatus, VrControllerState, WireMessage, now_ns,
};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest as _;
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};

use super::Case;

/// Rounds (bridge) and trials (end to end) discarded before timing.
const WARMUP: usize = 50;
const E2E_WARMUP: usize = 10;
/// A headset's frame rate, the sample rate on the socket.
const SAMPLE_PERIOD: Duration = Duration::from_nanos(8_333_333);
/// The end-to-end step, metres (teleop freezes on jumps over 5 cm, clamps steps over 3 cm).
const STEP_M: f64 = 0.004;
const TOKEN: &str = "taco-bench-xr-token";

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Path {
    Bridge,
    Bare,
}

/// What one controller sample says, whichever path carries it.
#[derive(Debug, Clone, Copy)]
struct Pad {
    x: f64,
    grip: bool,
    trigger: f64,
}

/// The tracked pose at offset `x` (tracking x is the robot's +x by the saved calibration).
fn pose(x: f64) -> Pose {
    Pose {
        pos_m: [x, 1.0, 0.0],
        quat_xyzw: [0.0, 0.0, 0.0, 1.0],
    }
}

/// The headset's side: the socket, its clock, the bare publisher beside it, what it was told.
struct Rig {
    ws: WebSocketStream<MaybeTlsStream<tokio::net::TcpStream>>,
    /// Zero of the page clock, and the host clock at that moment (ns).
    zero: Instant,
    host_zero_ns: u64,
    page_seq: u64,
    last_t_ms: f64,
    bare: taco_bus::zenoh::pubsub::Publisher<'static>,
    bare_seq: u64,
    pongs: u64,
    /// The newest status's `link` figures.
    link: Value,
    refused: Vec<Value>,
    refused_total: u64,
}

impl Rig {
    fn page_ms(&self) -> f64 {
        self.zero.elapsed().as_secs_f64() * 1e3
    }

    /// Sends one sample on `path`; returns the host time just before the send.
    async fn send(&mut self, path: Path, pad: Pad) -> anyhow::Result<u64> {
        let tagged = path == Path::Bare;
        match path {
            Path::Bridge => {
                self.page_seq += 1;
                let t_ms = self.page_ms().max(self.last_t_ms + 1e-3);
                self.last_t_ms = t_ms;
                let p = pose(pad.x);
                let text = json!({
                    "type": "sample", "seq": self.page_seq, "t_ms": t_ms,
                    "p": p.pos_m, "q": p.quat_xyzw, "valid": true, "grip": pad.grip,
                    "trigger": pad.trigger, "menu": false, "stick": [0.0, 0.0],
                    "stick_pressed": tagged,
                })
                .to_string();
                let sent = now_ns();
                self.ws
                    .send(Message::text(text))
                    .await
                    .context("sending a sample on the XR socket")?;
                Ok(sent)
            }
            Path::Bare => {
                self.bare_seq += 1;
                let bytes = VrControllerState {
                    stamp_ns: now_ns(),
                    seq: self.bare_seq,
                    tracking_from_controller: pose(pad.x),
                    tracking_valid: true,
                    grip: pad.grip,
                    menu: false,
                    trigger: pad.trigger,
                    trackpad: [0.0, 0.0],
                    trackpad_pressed: tagged,
                }
                .encode()?;
                let sent = now_ns();
                self.bare
                    .put(bytes)
                    .await
                    .map_err(|e| anyhow::anyhow!("bare put: {e}"))?;
                Ok(sent)
            }
        }
    }

    /// One server message: pings answered at once, statuses and refusals kept.
    async fn on_ws(
        &mut self,
        m: Option<Result<Message, tokio_tungstenite::tungstenite::Error>>,
    ) -> anyhow::Result<()> {
        let m = m
            .context("the dashboard closed the XR socket")?
            .context("reading the XR socket")?;
        match m {
            Message::Text(t) => {
                let v: Value = serde_json::from_str(t.as_str())
                    .with_context(|| format!("the server sent {t:?}, not JSON"))?;
                match v["type"].as_str().unwrap_or_default() {
                    "ping" => {
                        let id = v["id"].as_u64().context("a ping without an id")?;
                        let pong = json!({"type": "pong", "id": id, "t_ms": self.page_ms()});
                        self.ws.send(Message::text(pong.to_string())).await?;
                        self.pongs += 1;
                    }
                    "status" => self.link = v["link"].clone(),
                    "refused" => {
                        self.refused_total += 1;
                        if self.refused.len() < 10 {
                            self.refused.push(v);
                        }
                    }
                    "welcome" => {}
                    _ => bail!("the dashboard sent {v}"),
                }
            }
            Message::Close(f) => bail!("the dashboard closed the XR socket: {f:?}"),
            _ => {}
        }
        Ok(())
    }

    /// Serves the socket until `want` takes a sample from `sub` (returned) or `until`.
    async fn pump(
        &mut self,
        sub: &mut RawSubscriber,
        until: Instant,
        mut want: impl FnMut(&RawSample) -> bool,
    ) -> anyhow::Result<Option<RawSample>> {
        let until = tokio::time::Instant::from_std(until);
        loop {
            tokio::select! {
                biased;
                s = sub.recv() => {
                    let s = s?;
                    if want(&s) {
                        return Ok(Some(s));
                    }
                }
                m = self.ws.next() => self.on_ws(m).await?,
                () = tokio::time::sleep_until(until) => return Ok(None),
            }
        }
    }

    /// Serves the socket until a status says the clock is measured.
    async fn until_clock(&mut self) -> anyhow::Result<()> {
        let deadline = Instant::now() + Duration::from_secs(10);
        while self.link["clock_measured"] != json!(true) {
            let left = deadline.saturating_duration_since(Instant::now());
            let m = tokio::time::timeout(left, self.ws.next())
                .await
                .context("no status with a measured clock within 10 s of hello")?;
            self.on_ws(m).await?;
        }
        Ok(())
    }
}

/// Opens the socket to the dashboard at `addr`, says hello and waits for the clock.
async fn connect(
    addr: std::net::SocketAddr,
    robot: &str,
    bare: taco_bus::zenoh::pubsub::Publisher<'static>,
) -> anyhow::Result<Rig> {
    let url = format!("ws://{addr}/api/xr/ws?robot={robot}");
    let mut req = url.as_str().into_client_request()?;
    req.headers_mut().insert(
        tokio_tungstenite::tungstenite::http::header::AUTHORIZATION,
        format!("Bearer {TOKEN}").parse()?,
    );
    // A browser's socket has Nagle off; so has this one.
    let (ws, _) = tokio_tungstenite::connect_async_with_config(req, None, true)
        .await
        .with_context(|| format!("opening {url}"))?;
    let mut rig = Rig {
        ws,
        zero: Instant::now(),
        host_zero_ns: now_ns(),
        page_seq: 0,
        last_t_ms: 0.0,
        bare,
        bare_seq: 0,
        pongs: 0,
        link: Value::Null,
        refused: Vec::new(),
        refused_total: 0,
    };
    let hello = json!({"type": "hello", "takeover": false, "hand": "right",
        "mode": "immersive-vr", "agent": "taco bench xr"});
    rig.ws.send(Message::text(hello.to_string())).await?;
    let first = tokio::time::timeout(Duration::from_secs(5), rig.ws.next())
        .await
        .context("no answer to hello within 5 s")?
        .context("the socket closed after hello")??;
    let first: Value = serde_json::from_str(first.to_text()?)?;
    ensure!(first["type"] == "welcome", "hello was answered by {first}");
    rig.until_clock().await?;
    Ok(rig)
}

fn p50_p99(mut ns: Vec<u64>) -> (f64, f64) {
    ns.sort_unstable();
    (
        crate::demo::percentile(&ns, 0.5) as f64,
        crate::demo::percentile(&ns, 0.99) as f64,
    )
}

/// Which path and index a `vr/controller` arrival carries.
fn tag_of(s: &RawSample) -> Option<(Path, usize)> {
    let m = VrControllerState::decode(&s.payload.to_bytes()).ok()?;
    let path = if m.trackpad_pressed {
        Path::Bare
    } else {
        Path::Bridge
    };
    Some((path, (m.trigger * 1000.0).round() as usize))
}

/// Part 1: (bridge ns, bare ns, lost per path, stray arrivals).
async fn bridge(
    rig: &mut Rig,
    peer: &Bus,
    n: usize,
) -> anyhow::Result<(Vec<u64>, Vec<u64>, [u64; 2], u64)> {
    let mut sub = peer
        .raw_subscriber(&peer.keys().vr_controller(), Delivery::Queue(1024))
        .await?;
    let pad = |tag: usize| Pad {
        x: 0.0,
        grip: false,
        trigger: (tag % 1000) as f64 / 1000.0,
    };
    // Until one sample of each path arrived: routes settle after the subscription.
    for path in [Path::Bridge, Path::Bare] {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            rig.send(path, pad(999)).await?;
            let until = Instant::now() + Duration::from_millis(200);
            if rig
                .pump(&mut sub, until, |s| tag_of(s) == Some((path, 999)))
                .await?
                .is_some()
            {
                break;
            }
            ensure!(
                Instant::now() < deadline,
                "no {path:?} sample arrived on vr/controller within 10 s (link: {})",
                rig.link
            );
        }
    }
    let (mut times, mut lost, mut strays) = ([Vec::new(), Vec::new()], [0u64; 2], 0u64);
    let slot = SAMPLE_PERIOD / 2;
    let mut next = Instant::now();
    for i in 0..n + WARMUP {
        let order = if i % 2 == 0 {
            [Path::Bridge, Path::Bare]
        } else {
            [Path::Bare, Path::Bridge]
        };
        for path in order {
            next += slot;
            rig.pump(&mut sub, next, |_| {
                strays += 1;
                false
            })
            .await?;
            let sent = rig.send(path, pad(i)).await?;
            let until = Instant::now() + Duration::from_millis(500);
            let want = Some((path, i % 1000));
            let got = rig
                .pump(&mut sub, until, |s| {
                    let hit = tag_of(s) == want;
                    strays += u64::from(!hit);
                    hit
                })
                .await?;
            let k = usize::from(path == Path::Bare);
            match got {
                Some(s) if i >= WARMUP => times[k].push(s.received_ns.saturating_sub(sent)),
                Some(_) => {}
                None => lost[k] += 1,
            }
            next = next.max(Instant::now());
        }
    }
    let [bridge, bare] = times;
    Ok((bridge, bare, lost, strays))
}

/// A tiny xorshift, so that the trials' phases do not depend on anything else.
fn next_rand(state: &mut u64) -> u64 {
    *state ^= *state << 13;
    *state ^= *state >> 7;
    *state ^= *state << 17;
    *state
}

/// x of a `robot/cmd` arrival.
fn cmd_x(s: &RawSample) -> Option<f64> {
    EeCommand::decode(&s.payload.to_bytes())
        .ok()
        .map(|c| c.base_from_tcp.pos_m[0])
}

/// The controller as teleop sees it in part 2, and the `robot/cmd`s that come back.
struct Drive<'a> {
    rig: &'a mut Rig,
    cmds: RawSubscriber,
    /// When the next sample is due.
    next: Instant,
    pad: Pad,
    /// x of the newest `robot/cmd`.
    last_x: f64,
}

impl Drive<'_> {
    /// Streams the pad on `path` at the sample rate (the first at `next`) until `until` or a
    /// `robot/cmd` whose x `want`s; returns the host time of the first send and that command.
    async fn stream(
        &mut self,
        path: Path,
        until: Instant,
        want: impl Fn(f64) -> bool,
    ) -> anyhow::Result<(Option<u64>, Option<RawSample>)> {
        let mut first = None;
        loop {
            let last_x = &mut self.last_x;
            let hit = self
                .rig
                .pump(&mut self.cmds, self.next.min(until), |s| {
                    cmd_x(s).is_some_and(|x| {
                        *last_x = x;
                        want(x)
                    })
                })
                .await?;
            if hit.is_some() || Instant::now() >= until {
                return Ok((first, hit));
            }
            let sent = self.rig.send(path, self.pad).await?;
            first.get_or_insert(sent);
            // After a stall, no catch-up burst (the link allows 8).
            self.next = (self.next + SAMPLE_PERIOD).max(Instant::now() - SAMPLE_PERIOD);
        }
    }
}

/// Part 2: (bridge ns, bare ns, lost per path, what sim and teleop said).
async fn end_to_end(
    rig: &mut Rig,
    dash: &Bus,
    peer: &Bus,
    trials: usize,
) -> anyhow::Result<(Vec<u64>, Vec<u64>, [u64; 2], Value)> {
    let keys = peer.keys().clone();
    let cal_dir = tempfile::tempdir()?;
    taco_teleop::Calibration::from_gesture(
        keys.robot(),
        [0.0, 1.0, 0.0],
        [0.2, 1.0, 0.0],
        now_ns(),
    )?
    .save(cal_dir.path())?;
    let cmds = dash
        .raw_subscriber(&keys.robot_cmd(), Delivery::Queue(1024))
        .await?;
    let mut status = dash
        .raw_subscriber(&keys.teleop_status(), Delivery::Queue(64))
        .await?;
    let (stop, stopped) = tokio::sync::watch::channel(false);
    let until_stopped = |mut rx: tokio::sync::watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|s| *s).await;
    };
    let (bus, rx) = (peer.clone(), stopped.clone());
    let sim = tokio::spawn(async move {
        taco_sim::node::run(&bus, &taco_sim::node::SimArgs::default(), until_stopped(rx)).await
    });
    let teleop_args = taco_teleop::node::TeleopArgs {
        calibration_dir: cal_dir.path().to_owned(),
        ..Default::default()
    };
    let (bus, rx) = (peer.clone(), stopped);
    let teleop =
        tokio::spawn(
            async move { taco_teleop::node::run(&bus, &teleop_args, until_stopped(rx)).await },
        );

    let deadline = Instant::now() + Duration::from_secs(30);
    rig.pump(&mut status, deadline, |s| {
        TeleopStatus::decode(&s.payload.to_bytes()).is_ok_and(|m| m.state == TeleopState::Idle)
    })
    .await?
    .context("teleop did not report idle (calibrated) within 30 s")?;
    // Engage on the socket: unchanged samples, then the grip's press edge.
    let mut d = Drive {
        rig,
        cmds,
        next: Instant::now(),
        pad: Pad {
            x: 0.0,
            grip: false,
            trigger: 0.0,
        },
        last_x: f64::NAN,
    };
    let soon = |ms| Instant::now() + Duration::from_millis(ms);
    d.stream(Path::Bridge, soon(150), |_| false).await?;
    d.pad.grip = true;
    d.stream(Path::Bridge, soon(3000), |_| true)
        .await?
        .1
        .context("no robot/cmd within 3 s of the grip press (teleop did not engage)")?;
    let first_x = d.last_x;
    // Back and forth between 0 and two steps, away from the nearer x edge of the box.
    let sign = if first_x < 0.5 { 1.0 } else { -1.0 };
    let (mut times, mut lost) = ([Vec::new(), Vec::new()], [0u64; 2]);
    let mut rng = 0x9e37_79b9_7f4a_7c15u64;
    for k in 0..2 * trials + E2E_WARMUP {
        let path = if k % 2 == 0 { Path::Bridge } else { Path::Bare };
        let step = if (k / 2) % 2 == 0 { STEP_M } else { -STEP_M } * sign;
        // 4–12 unchanged samples, so that the step falls at any phase of teleop's timer.
        let hold = 4 + next_rand(&mut rng) % 9;
        let until = d.next + SAMPLE_PERIOD * hold as u32 - SAMPLE_PERIOD / 2;
        d.stream(path, until, |_| false).await?;
        d.pad.x += step;
        let expected = d.last_x + step;
        let (sent, got) = d
            .stream(path, soon(1000), |x| (x - expected).abs() < 2e-4)
            .await?;
        let i = usize::from(path == Path::Bare);
        match (sent, got) {
            (Some(sent), Some(s)) if k >= E2E_WARMUP => {
                times[i].push(s.received_ns.saturating_sub(sent));
            }
            (Some(_), Some(_)) => {}
            (None, Some(_)) => bail!("a robot/cmd reflected a step before it was sent"),
            (_, None) => lost[i] += 1,
        }
    }
    d.pad.grip = false;
    d.stream(Path::Bridge, soon(100), |_| false).await?;
    let _ = stop.send(true);
    let sim = tokio::time::timeout(Duration::from_secs(10), sim)
        .await
        .context("taco sim did not stop")???;
    let teleop = tokio::time::timeout(Duration::from_secs(10), teleop)
        .await
        .context("taco teleop did not stop")???;
    let facts = json!({
        "teleop": {"samples": teleop.samples, "malformed_samples": teleop.malformed_samples,
            "commands": teleop.commands,
            "events": teleop.events.iter().map(|(k, n)| (format!("{k:?}"), *n)).collect::<std::collections::BTreeMap<_, _>>()},
        "sim": {"ticks": sim.ticks, "late_ticks": sim.late_ticks,
            "commands_accepted": sim.commands_accepted, "commands_clamped": sim.commands_clamped,
            "commands_rejected": sim.commands_rejected},
        "engaged_at_x_m": first_x,
    });
    let [bridge, bare] = times;
    Ok((bridge, bare, lost, facts))
}

pub async fn cases(scale: f64) -> anyhow::Result<(Value, Vec<Case>)> {
    let n = ((1200.0 * scale) as usize).max(100);
    let trials = ((300.0 * scale) as usize).max(20);
    let (dash_bus, peer) = Bus::loopback_pair().await?;
    let root = tempfile::tempdir()?;
    let mut args = taco_web::WebArgs::local(root.path().to_owned(), vec![], vec![], 0);
    args.token = Some(TOKEN.into());
    let dashboard = taco_web::node::start(dash_bus.clone(), &args)
        .await
        .context("starting the dashboard")?;
    let key = dash_bus.keys().vr_controller();
    // The typed publisher's encoding and QoS (VrControllerState is Control), nothing else.
    let bare = dash_bus
        .session()
        .declare_publisher(key.clone())
        .encoding(Encoding::from(VrControllerState::ENCODING))
        .priority(Priority::RealTime)
        .congestion_control(CongestionControl::Drop)
        .express(true)
        .await
        .map_err(|e| anyhow::anyhow!("declaring the bare publisher on {key}: {e}"))?;
    let mut rig = connect(dashboard.addr, dash_bus.keys().robot(), bare).await?;
    let clock_at_start = rig.link.clone();

    let (bridge_ns, bare_ns, lost, strays) = bridge(&mut rig, &peer, n).await?;
    ensure!(
        bridge_ns.len() * 2 >= n && bare_ns.len() * 2 >= n,
        "most samples never arrived: bridge {} and bare {} of {n} (lost {lost:?}; refusals: {:?}; link: {})",
        bridge_ns.len(),
        bare_ns.len(),
        rig.refused,
        rig.link
    );
    let (bridge_counts, refused_part1) = ([bridge_ns.len(), bare_ns.len()], rig.refused_total);
    let (b50, b99) = p50_p99(bridge_ns);
    let (z50, z99) = p50_p99(bare_ns);
    let link_part1 = rig.link.clone();

    let (e_bridge, e_bare, e_lost, facts) = end_to_end(&mut rig, &dash_bus, &peer, trials).await?;
    ensure!(
        !e_bridge.is_empty() && !e_bare.is_empty(),
        "no end-to-end trial completed: lost {e_lost:?}; refusals: {:?}; {facts}",
        rig.refused
    );
    let e_counts = [e_bridge.len(), e_bare.len()];
    let (e50, e99) = p50_p99(e_bridge);
    let (f50, f99) = p50_p99(e_bare);
    let _ = rig.ws.close(None).await;
    dashboard.stop().await?;
    dash_bus.close().await?;
    peer.close().await?;

    let offset_ms = link_part1["offset_ms"].as_f64();
    let added_p99_us = (b99 - z99) / 1e3;
    let config = json!({
        "samples_per_path": n, "warmup_rounds": WARMUP,
        "timed": {"bridge": bridge_counts[0], "bare": bridge_counts[1]},
        "lost": {"bridge": lost[0], "bare": lost[1]}, "stray_arrivals": strays,
        "socket_rate_hz": 1.0 / SAMPLE_PERIOD.as_secs_f64(),
        "bridge_us": {"p50": b50 / 1e3, "p99": b99 / 1e3},
        "bare_put_us": {"p50": z50 / 1e3, "p99": z99 / 1e3},
        "added_p50_us": (b50 - z50) / 1e3,
        "added_p99_us": added_p99_us,
        "goal_added_p99_us": 1000.0,
        "meets_goal": added_p99_us <= 1000.0,
        "clock": {
            "rtt_ms": link_part1["rtt_ms"], "offset_ms": offset_ms,
            "offset_error_ms": offset_ms.map(|o| o - rig.host_zero_ns as f64 / 1e6),
            "first_measured": {"rtt_ms": clock_at_start["rtt_ms"], "offset_ms": clock_at_start["offset_ms"]},
            "note": "as the link measured it (the ping with the smallest round trip of the last 16): offset = host clock − this process's page clock, its error against the host time taken at the page clock's zero; first_measured is the first ping's, right after welcome",
        },
        "link_after_bridge": link_part1,
        "link_at_end": rig.link,
        "pongs_sent": rig.pongs,
        "refusals": {"total": rig.refused_total, "during_bridge": refused_part1, "first": rig.refused},
        "end_to_end": {
            "trials_per_path": trials, "warmup_trials": E2E_WARMUP, "step_m": STEP_M,
            "timed": {"bridge": e_counts[0], "bare": e_counts[1]},
            "lost": {"bridge": e_lost[0], "bare": e_lost[1]},
            "bridge_ms": {"p50": e50 / 1e6, "p99": e99 / 1e6},
            "bare_put_ms": {"p50": f50 / 1e6, "p99": f99 / 1e6},
            "teleop_rate_hz": 30.0,
            "nodes": facts,
        },
        "transport": "dashboard and bare puts on one Zenoh peer, subscribers, sim and teleop on another, tcp/127.0.0.1, one process; WebSocket over tcp/127.0.0.1 with Nagle off on the client",
    });
    let cases = pair(
        [
            "bridge p50: WS sample → vr/controller",
            "bridge p99: WS sample → vr/controller",
        ],
        "us",
        (b50 / 1e3, b99 / 1e3),
        "bare Zenoh put, same bytes, same key",
        (z50 / 1e3, z99 / 1e3),
    )
    .into_iter()
    .chain(pair(
        [
            "sample → robot/cmd p50 (sim, teleop)",
            "sample → robot/cmd p99 (sim, teleop)",
        ],
        "ms",
        (e50 / 1e6, e99 / 1e6),
        "same, sample put on the bus directly",
        (f50 / 1e6, f99 / 1e6),
    ))
    .collect();
    Ok((config, cases))
}

/// The p50 and p99 cases of one measurement.
fn pair(
    names: [&'static str; 2],
    unit: &'static str,
    taco: (f64, f64),
    baseline_name: &'static str,
    baseline: (f64, f64),
) -> [Case; 2] {
    let case = |name, taco, baseline| Case {
        name,
        unit,
        taco,
        baseline_name,
        baseline,
        lower_is_better: true,
    };
    [
        case(names[0], taco.0, baseline.0),
        case(names[1], taco.1, baseline.1),
    ]
}
