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
use taco_bus::{Bus, RawSample, RawSubscriber};
use taco_proto::{Pose, VrControllerState, WireMessage, now_ns};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest as _;
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};

use super::Case;

mod bridge;
mod end_to_end;

use bridge::bridge;
use end_to_end::end_to_end;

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
