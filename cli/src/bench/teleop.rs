//! `taco bench teleop`: controller sample → EeCommand latency.
//!
//! - **In process**: wire bytes in, decode, calibration/clutch mapping, safety filter, encode,
//!   against decode + encode alone.
//! - **Two processes on loopback**: this process and a child (`taco bench teleop --responder
//!   PORT`) joined by Zenoh over tcp/127.0.0.1. Every round of the loop times three round
//!   trips of the same payload, in rotating order so that the machine's noise falls on all of
//!   them alike: a bare echo (the baseline), the teleop mapping run in the child's receive
//!   callback (what the 50 µs target is about), and the path `taco teleop` itself takes (the
//!   typed bus subscriber's queue, a tokio task, the typed publisher). Every publisher on both
//!   sides has the QoS of the message it carries, so only the work in the child differs.
//!
//! The service itself sends at 30 Hz from a timer; here each sample is answered at once so
//! that the path can be timed.

use std::io::Read as _;
use std::sync::{Mutex, PoisonError};
use std::time::{Duration, Instant};

use anyhow::{Context as _, ensure};
use serde_json::{Value, json};
use taco_bus::{Bus, BusArgs, Delivery, Publisher, RawSubscriber};
use taco_proto::{EeCommand, VrControllerState, WireMessage, examples, now_ns};

use super::Case;

/// Round trips discarded before timing (connection warm-up, first allocations).
const WARMUP: usize = 20;

/// A teleop calibrated for an identity-heading VR frame and engaged at a fixed TCP.
fn engaged_teleop() -> anyhow::Result<(taco_teleop::Teleop, VrControllerState)> {
    use taco_teleop::{Calibration, Teleop, TeleopConfig};
    let cal = Calibration::from_gesture("r1", [0.0, 1.0, 0.0], [0.0, 1.0, -0.2], 1)?;
    let mut t = Teleop::new(TeleopConfig::default(), Some(cal))?;
    let mut sample = examples::vr_controller();
    sample.grip = false;
    let now = now_ns();
    t.on_robot_state(&examples::robot_state(), now);
    t.on_controller(&sample, now);
    sample.grip = true;
    t.on_controller(&sample, now);
    ensure!(
        t.state() == taco_proto::TeleopState::Engaged,
        "teleop did not engage"
    );
    Ok((t, sample))
}

/// One controller sample through the service, as the node does it (robot state, sample, tick).
fn map(teleop: &mut taco_teleop::Teleop, sample: &VrControllerState) -> Option<EeCommand> {
    let now = now_ns();
    teleop.on_robot_state(&examples::robot_state(), now);
    teleop.on_controller(sample, now);
    teleop.tick(now)
}

/// The next sample of a small back-and-forth motion (inside one step clamp, no jumps).
fn next_sample(sample: &mut VrControllerState, i: usize) {
    sample.seq += 1;
    sample.stamp_ns = now_ns();
    sample.tracking_from_controller.pos_m[0] = 0.1 + 0.0005 * (i % 20) as f64;
}

fn p50_p99_us(mut ns: Vec<u64>) -> (f64, f64) {
    ns.sort_unstable();
    (
        crate::demo::percentile(&ns, 0.5) as f64 / 1e3,
        crate::demo::percentile(&ns, 0.99) as f64 / 1e3,
    )
}

/// The keys of the three paths: (request, reply).
struct PathKeys {
    echo: (String, String),
    callback: (String, String),
    node: (String, String),
}

impl PathKeys {
    fn new(bus: &Bus) -> Self {
        let keys = bus.keys();
        let bench = |name: &str| format!("{}/bench/teleop/{name}", keys.namespace());
        Self {
            echo: (bench("ping"), bench("pong")),
            callback: (bench("vr"), bench("cmd")),
            node: (keys.vr_controller(), keys.robot_cmd()),
        }
    }
}

/// The far end: answers on all three paths until its stdin closes.
pub async fn respond(port: u16) -> anyhow::Result<()> {
    let bus = Bus::open(&BusArgs::loopback(None, &[port]))
        .await
        .context("connecting to the measuring process")?;
    let keys = PathKeys::new(&bus);
    let z = |e: taco_bus::zenoh::Error| anyhow::anyhow!("{e}");

    // Baseline: the same bytes straight back.
    let pong = bus.publisher::<EeCommand>(&keys.echo.1).await?;
    let _echo = bus
        .session()
        .declare_subscriber(keys.echo.0.clone())
        .callback(move |sample| {
            let _ = pong.put_encoded_now(sample.payload().to_bytes().to_vec());
        })
        .await
        .map_err(z)?;

    // The mapping, in the receive callback.
    let cmd = bus.publisher::<EeCommand>(&keys.callback.1).await?;
    let teleop = Mutex::new(engaged_teleop()?.0);
    let _mapped = bus
        .session()
        .declare_subscriber(keys.callback.0.clone())
        .callback(move |sample| {
            let Ok(vr) = VrControllerState::decode(&sample.payload().to_bytes()) else {
                return;
            };
            let mut t = teleop.lock().unwrap_or_else(PoisonError::into_inner);
            if let Some(c) = map(&mut t, &vr) {
                let _ = cmd.put_now(&c);
            }
        })
        .await
        .map_err(z)?;

    // The node's path: typed subscriber queue → task → typed publisher.
    let mut vr_in = bus
        .subscriber::<VrControllerState>(&keys.node.0, Delivery::Queue(64))
        .await?;
    let cmd_out = bus.publisher::<EeCommand>(&keys.node.1).await?;
    let (mut teleop, _) = engaged_teleop()?;
    let node = tokio::spawn(async move {
        while let Ok(r) = vr_in.recv().await {
            if let Some(c) = map(&mut teleop, &r.msg)
                && cmd_out.put(&c).await.is_err()
            {
                return;
            }
        }
    });

    tokio::task::spawn_blocking(|| {
        let mut rest = Vec::new();
        let _ = std::io::stdin().read_to_end(&mut rest);
    })
    .await?;
    node.abort();
    bus.close().await?;
    Ok(())
}

/// One path seen from the measuring side.
struct Path {
    name: &'static str,
    out: Publisher<VrControllerState>,
    back: RawSubscriber,
    ns: Vec<u64>,
}

impl Path {
    async fn new(bus: &Bus, name: &'static str, keys: &(String, String)) -> anyhow::Result<Self> {
        Ok(Self {
            name,
            out: bus.publisher(&keys.0).await?,
            back: bus.raw_subscriber(&keys.1, Delivery::Queue(64)).await?,
            ns: Vec::new(),
        })
    }

    /// One timed round trip; checks the reply after the clock stops.
    async fn round_trip(&mut self, bytes: &[u8], timeout: Duration) -> anyhow::Result<u64> {
        let t = Instant::now();
        self.out.put_encoded(bytes.to_vec()).await?;
        let reply = tokio::time::timeout(timeout, self.back.recv())
            .await
            .with_context(|| format!("{}: no reply within {timeout:?}", self.name))??;
        let ns = t.elapsed().as_nanos() as u64;
        if self.name == "echo" {
            ensure!(
                *reply.payload.to_bytes() == *bytes,
                "echo: the reply differs"
            );
        } else {
            EeCommand::decode(&reply.payload.to_bytes())
                .with_context(|| format!("{}: the reply is not an EeCommand", self.name))?;
        }
        Ok(ns)
    }

    /// Until the first reply comes back: routes between the processes settle after connect.
    async fn settle(&mut self, bytes: &[u8]) -> anyhow::Result<()> {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            match self.round_trip(bytes, Duration::from_millis(200)).await {
                Ok(_) => break,
                Err(e) if Instant::now() > deadline => {
                    return Err(e.context("the responder never answered"));
                }
                Err(_) => {}
            }
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
        while self.back.try_recv().is_some() {}
        Ok(())
    }
}

pub async fn cases(scale: f64) -> anyhow::Result<(Value, Vec<Case>)> {
    let n = ((2000.0 * scale) as usize).max(50);

    // In process.
    let (mut teleop, mut sample) = engaged_teleop()?;
    let cmd_template = examples::ee_command();
    let (mut mapped, mut bare) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for i in 0..n {
        next_sample(&mut sample, i);
        let bytes = sample.encode()?;
        let t = Instant::now();
        let s = VrControllerState::decode(&bytes)?;
        let cmd = map(&mut teleop, &s).context("teleop sent no command")?;
        std::hint::black_box(cmd.encode()?);
        mapped.push(t.elapsed().as_nanos() as u64);
        let t = Instant::now();
        std::hint::black_box(VrControllerState::decode(&bytes)?);
        std::hint::black_box(cmd_template.encode()?);
        bare.push(t.elapsed().as_nanos() as u64);
    }
    let (map_p50, map_p99) = p50_p99_us(mapped);
    let (bare_p50, bare_p99) = p50_p99_us(bare);

    // Two processes.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .context("finding a free loopback port")?
        .port();
    let bus = Bus::open(&BusArgs::loopback(Some(port), &[])).await?;
    let keys = PathKeys::new(&bus);
    let mut paths = [
        Path::new(&bus, "echo", &keys.echo).await?,
        Path::new(&bus, "callback", &keys.callback).await?,
        Path::new(&bus, "node", &keys.node).await?,
    ];
    let exe = std::env::current_exe().context("finding the taco executable")?;
    let mut child = tokio::process::Command::new(&exe)
        .args(["bench", "teleop", "--responder", &port.to_string()])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::null())
        .kill_on_drop(true)
        .spawn()
        .with_context(|| format!("starting {} as the responder", exe.display()))?;
    for p in &mut paths {
        ensure!(
            p.out.wait_for_subscribers(Duration::from_secs(20)).await?,
            "the responder never subscribed to {}",
            p.out.key()
        );
    }
    let mut payload_bytes = 0;
    for i in 0..n + WARMUP {
        next_sample(&mut sample, i);
        let bytes = sample.encode()?;
        payload_bytes = bytes.len();
        if i == 0 {
            for p in &mut paths {
                p.settle(&bytes).await?;
            }
        }
        for k in 0..paths.len() {
            let p = &mut paths[(i + k) % 3];
            let ns = p.round_trip(&bytes, Duration::from_secs(2)).await?;
            if i >= WARMUP {
                p.ns.push(ns);
            }
        }
    }
    drop(child.stdin.take());
    if tokio::time::timeout(Duration::from_secs(5), child.wait())
        .await
        .is_err()
    {
        child.kill().await.ok();
    }
    bus.close().await?;
    let [echo, callback, node] = paths.map(|p| p50_p99_us(p.ns));

    let added_p99_us = callback.1 - echo.1;
    Ok((
        json!({
            "samples": n, "payload_bytes": payload_bytes,
            "in_process_us": {"p50": map_p50, "p99": map_p99, "baseline_p50": bare_p50, "baseline_p99": bare_p99},
            "two_process_us": {
                "bare_echo": {"p50": echo.0, "p99": echo.1},
                "mapping_in_callback": {"p50": callback.0, "p99": callback.1},
                "node_path": {"p50": node.0, "p99": node.1},
            },
            "added_p50_us": callback.0 - echo.0,
            "added_p99_us": added_p99_us,
            "target_added_p99_us": 50.0,
            "meets_target": added_p99_us < 50.0,
            "node_path_added_p99_us": node.1 - echo.1,
            "transport": "two processes (this one and `taco bench teleop --responder`), Zenoh peers over tcp/127.0.0.1, round trips interleaved",
            "note": "the service sends at 30 Hz from a timer; here each sample is answered at once to time the path",
        }),
        vec![
            Case {
                name: "in process p50: decode, map, filter, encode",
                unit: "us",
                taco: map_p50,
                baseline_name: "decode + encode alone",
                baseline: bare_p50,
                lower_is_better: true,
            },
            Case {
                name: "in process p99",
                unit: "us",
                taco: map_p99,
                baseline_name: "decode + encode alone",
                baseline: bare_p99,
                lower_is_better: true,
            },
            Case {
                name: "2 processes p50: mapping in callback",
                unit: "us",
                taco: callback.0,
                baseline_name: "bare Zenoh echo, same payload",
                baseline: echo.0,
                lower_is_better: true,
            },
            Case {
                name: "2 processes p99: mapping in callback",
                unit: "us",
                taco: callback.1,
                baseline_name: "bare Zenoh echo, same payload",
                baseline: echo.1,
                lower_is_better: true,
            },
            Case {
                name: "2 processes p50: node path (queue+task)",
                unit: "us",
                taco: node.0,
                baseline_name: "bare Zenoh echo, same payload",
                baseline: echo.0,
                lower_is_better: true,
            },
            Case {
                name: "2 processes p99: node path (queue+task)",
                unit: "us",
                taco: node.1,
                baseline_name: "bare Zenoh echo, same payload",
                baseline: echo.1,
                lower_is_better: true,
            },
        ],
    ))
}
