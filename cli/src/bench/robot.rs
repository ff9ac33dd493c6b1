//! `taco bench robot`: the Franka driver on franka-sim (the libfranka protocol's simulator).
//! Command → state round trip — a target step published on `robot/cmd` until the first
//! `robot/state` that has moved toward it — against a bare Zenoh round trip of the same
//! payload through the same loopback session in the same run; and the driver process's CPU
//! per second of wall time while it tracks targets, against the simulated robot's own.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context as _, bail};
use serde_json::{Value, json};
use taco_bus::{Bus, BusArgs, Delivery};
use taco_proto::{CommandSource, EeCommand, Pose, RobotState, WireMessage as _, now_ns};

use super::Case;

/// Kills a child process when dropped.
struct Owned(Child);

impl Drop for Owned {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// CPU seconds (user + system) of process `pid` so far.
fn cpu_s(pid: u32) -> anyhow::Result<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .with_context(|| format!("reading /proc/{pid}/stat"))?;
    // Fields after the command name (which may hold spaces) start after the last ')'.
    let rest = stat.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    // utime and stime are fields 14 and 15 of the line, 12 and 13 after the name.
    Ok((ticks(11) + ticks(12)) / clock_ticks_per_s())
}

fn clock_ticks_per_s() -> f64 {
    Command::new("getconf")
        .arg("CLK_TCK")
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or(100.0)
}

fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

fn command(seq: u64, pose: &Pose) -> EeCommand {
    EeCommand {
        stamp_ns: now_ns(),
        seq,
        base_from_tcp: *pose,
        gripper_action: -1,
        source: CommandSource::Script,
    }
}

fn p50(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

pub async fn cases(scale: f64) -> anyhow::Result<(Value, Vec<Case>)> {
    let root = crate::franka_sim::checkout()
        .context("not in a taco checkout (no robot/franka-sim here or above)")?;
    let sim = crate::franka_sim::FrankaSim::start(&root, true)?;
    let port = free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let driver = Owned(
        Command::new(std::env::current_exe()?)
            .args([
                "robot",
                "franka",
                "--ip",
                "127.0.0.1",
                "--realtime",
                "ignore",
            ])
            .args(["--zenoh-listen", &endpoint])
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .spawn()
            .context("starting taco robot franka")?,
    );
    let bus = Bus::open(&BusArgs {
        connect: vec![endpoint.clone()],
        ..BusArgs::default()
    })
    .await?;
    let keys = bus.keys().clone();
    let mut states = bus
        .subscriber::<RobotState>(&keys.robot_state(), Delivery::Queue(4096))
        .await?;
    let cmd = bus.publisher::<EeCommand>(&keys.robot_cmd()).await?;
    let first = tokio::time::timeout(Duration::from_secs(30), states.recv())
        .await
        .context("no robot/state from the driver within 30 s")??
        .msg;
    let home = first.base_from_tcp;
    let trials = ((20.0 * scale) as usize).max(4);
    let mut seq = 0;

    // Command → state: alternate ±1 cm steps in x from home; each step is streamed at 30 Hz
    // until a state has moved 0.5 mm toward it (the first one after the command).
    let cpu0 = (cpu_s(driver.0.id())?, cpu_s(sim.pid())?, Instant::now());
    let mut round_trips_ms = Vec::new();
    let mut last_x = home.pos_m[0];
    for i in 0..trials {
        let mut target = home;
        target.pos_m[0] += if i % 2 == 0 { 0.01 } else { 0.0 };
        let dir = (target.pos_m[0] - last_x).signum();
        while states.try_recv().is_some() {}
        let sent = now_ns();
        let deadline = Instant::now() + Duration::from_secs(3);
        let mut answered = None;
        while answered.is_none() && Instant::now() < deadline {
            seq += 1;
            cmd.put(&command(seq, &target)).await?;
            let tick = tokio::time::sleep(Duration::from_millis(33));
            tokio::pin!(tick);
            loop {
                tokio::select! {
                    () = &mut tick => break,
                    s = states.recv() => {
                        let s = s?;
                        if (s.msg.base_from_tcp.pos_m[0] - last_x) * dir >= 0.0005 {
                            answered = Some(s.raw.received_ns);
                            break;
                        }
                    }
                }
            }
        }
        let Some(at) = answered else {
            bail!("the Franka did not move toward a 1 cm step within 3 s");
        };
        round_trips_ms.push(at.saturating_sub(sent) as f64 * 1e-6);
        // Settle on the step before the next.
        for _ in 0..30 {
            seq += 1;
            cmd.put(&command(seq, &target)).await?;
            tokio::time::sleep(Duration::from_millis(33)).await;
        }
        while let Some(s) = states.try_recv() {
            last_x = s.msg.base_from_tcp.pos_m[0];
        }
    }
    let wall_s = cpu0.2.elapsed().as_secs_f64();
    let driver_cpu = (cpu_s(driver.0.id())? - cpu0.0) / wall_s;
    let sim_cpu = (cpu_s(sim.pid())? - cpu0.1) / wall_s;

    // Baseline: the same command bytes straight back through a second session on the same
    // loopback endpoint.
    let echo_bus = Bus::open(&BusArgs {
        connect: vec![endpoint],
        ..BusArgs::default()
    })
    .await?;
    let ping_key = format!("{}/bench/robot/ping", keys.namespace());
    let pong_key = format!("{}/bench/robot/pong", keys.namespace());
    let pong = echo_bus.publisher::<EeCommand>(&pong_key).await?;
    let _echo = echo_bus
        .session()
        .declare_subscriber(ping_key.clone())
        .callback(move |sample| {
            let _ = pong.put_encoded_now(sample.payload().to_bytes().to_vec());
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let ping = bus.publisher::<EeCommand>(&ping_key).await?;
    let mut pongs = bus
        .subscriber::<EeCommand>(&pong_key, Delivery::Queue(64))
        .await?;
    ping.wait_for_subscribers(Duration::from_secs(5)).await?;
    let payload = command(0, &home).encode()?;
    let mut zenoh_ms = Vec::new();
    for _ in 0..(trials * 10) {
        let t = Instant::now();
        ping.put_encoded(payload.clone()).await?;
        tokio::time::timeout(Duration::from_secs(2), pongs.recv())
            .await
            .context("the echo did not answer")??;
        zenoh_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    drop(driver);
    drop(sim);
    let _ = echo_bus.close().await;
    let _ = bus.close().await;

    let config = json!({
        "robot": "franka-sim 1.1.7 (MuJoCo, no gripper), taco robot franka --realtime ignore",
        "trials": trials,
        "step_m": 0.01,
        "state_rate_hz": 30,
        "moved_threshold_m": 0.0005,
    });
    Ok((
        config,
        vec![
            Case {
                name: "command → state that moved (p50)",
                unit: "ms/op",
                taco: p50(round_trips_ms),
                baseline_name: "bare Zenoh round trip, same payload (p50)",
                baseline: p50(zenoh_ms),
                lower_is_better: true,
            },
            Case {
                name: "driver CPU while tracking",
                unit: "core/s",
                taco: driver_cpu,
                baseline_name: "franka-sim's own CPU (the simulated robot)",
                baseline: sim_cpu,
                lower_is_better: true,
            },
        ],
    ))
}
