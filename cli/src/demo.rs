//! `taco demo`: runs what exists of the pipeline on this machine, end to end, with progress,
//! and reports what it measured. It grows with every service: today it exercises the wire
//! protocol over real Zenoh sessions on loopback, the libtorch setup, and the schemas.
//! Every figure printed is measured in this run; a failed check makes the demo fail.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context as _, bail, ensure};
use indicatif::{ProgressBar, ProgressStyle};
use taco_bus::{Bus, Delivery};
use taco_proto::{
    ActReply, ActRequest, ErrorCode, RobotState, ServerTiming, WireMessage, examples, now_ns,
};

#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Where the demo writes its outputs (checkpoint, schemas).
    #[arg(long, default_value = "demo-out")]
    out: PathBuf,
    /// Robot states to stream over the bus.
    #[arg(long, default_value_t = 300)]
    messages: u64,
    /// Exit when the pipeline has run instead of keeping services up. (Nothing is kept up yet:
    /// the dashboard arrives with issue 8; the flag is accepted so scripts can rely on it.)
    #[arg(long)]
    exit: bool,
}

fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template("{prefix:>10} [{bar:40}] {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    pb.set_prefix(what.to_owned());
    pb
}

fn percentile(sorted: &[u64], p: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

struct BusReport {
    sent: u64,
    received: u64,
    malformed: u64,
    latency_p50_us: f64,
    latency_p99_us: f64,
    query_ok: bool,
    alive: Vec<String>,
}

/// Two real sessions on loopback: a robot-like publisher and an observer.
async fn bus_stage(messages: u64) -> anyhow::Result<BusReport> {
    let (robot, observer) = Bus::loopback_pair()
        .await
        .context("opening two loopback sessions")?;
    let _token = robot.alive("demo-robot", "r1").await?;

    let key = robot.keys().robot_state();
    let mut sub = observer
        .subscriber::<RobotState>(&key, Delivery::Queue(4096))
        .await?;
    let publ = robot.publisher::<RobotState>(&key).await?;
    ensure!(
        publ.wait_for_subscribers(Duration::from_secs(10)).await?,
        "the observer never subscribed"
    );

    // Three payloads a broken bridge might send; the observer must skip them, not crash.
    println!("  bus: sending 3 malformed payloads on purpose (expect 3 warnings)");
    let enc = taco_bus::zenoh::bytes::Encoding::from(RobotState::ENCODING);
    let nan = String::from_utf8(examples::robot_state().encode()?)?.replacen("0.45", "NaN", 1);
    for payload in [
        b"{\"truncated\":".to_vec(),
        vec![0xff, 0x00, 0x13],
        nan.into_bytes(),
    ] {
        robot
            .session()
            .put(&key, payload)
            .encoding(enc.clone())
            .priority(taco_bus::zenoh::qos::Priority::InteractiveHigh)
            .express(true)
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    }

    let pb = bar(messages, "bus");
    pb.set_message("robot/state over tcp/127.0.0.1");
    let mut latencies_ns = Vec::with_capacity(messages as usize);
    let period = Duration::from_micros(3333); // 300 Hz: ten times the robot rate
    let start = Instant::now();
    for seq in 0..messages {
        let mut msg = examples::robot_state();
        msg.seq = seq;
        // A small circle, as if the arm moved.
        let phase = seq as f64 * 0.05;
        msg.base_from_tcp.pos_m = [0.45 + 0.05 * phase.cos(), 0.05 * phase.sin(), 0.25];
        msg.stamp_ns = now_ns();
        publ.put(&msg).await?;
        // Read whatever has arrived; the last ones are collected below.
        while let Some(r) = sub.try_recv() {
            latencies_ns.push(r.raw.received_ns.saturating_sub(r.msg.stamp_ns));
            pb.inc(1);
        }
        tokio::time::sleep_until((start + period * (seq as u32 + 1)).into()).await;
    }
    let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
    while (latencies_ns.len() as u64) < messages {
        match tokio::time::timeout_at(deadline, sub.recv()).await {
            Ok(Ok(r)) => {
                latencies_ns.push(r.raw.received_ns.saturating_sub(r.msg.stamp_ns));
                pb.inc(1);
            }
            _ => break,
        }
    }
    pb.finish_with_message(format!("{} received", latencies_ns.len()));

    // Request/reply with a typed error path.
    let act_key = robot.keys().policy_act("demo-echo")?;
    let queryable = robot.queryable::<ActRequest>(&act_key).await?;
    let server = tokio::spawn(async move {
        while let Ok(req) = queryable.recv().await {
            let Some(r) = req.payload.clone() else {
                let _ = req
                    .reply_err(ErrorCode::BadRequest, "payload required")
                    .await;
                continue;
            };
            let reply = ActReply {
                session_id: r.session_id,
                request_stamp_ns: r.stamp_ns,
                request_seq: r.seq,
                action: [0.0; 7],
                plan_id: 0,
                checkpoint_id: "demo-echo".into(),
                timing: ServerTiming::default(),
            };
            let _ = req.reply(&reply).await;
        }
    });
    let req = examples::act_request();
    let mut query_ok = false;
    let deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < deadline {
        match observer
            .get_one::<ActRequest, ActReply>(&act_key, Some(&req), Duration::from_millis(500))
            .await
        {
            Ok(Ok(reply)) => {
                query_ok = reply.request_stamp_ns == req.stamp_ns;
                break;
            }
            Ok(Err(e)) => bail!("the echo queryable answered with an error: {e}"),
            Err(taco_bus::BusError::NoReply { .. }) => continue,
            Err(e) => return Err(e.into()),
        }
    }
    let alive = observer.alive_tokens(Duration::from_secs(1)).await?;

    let stats = sub.stats();
    server.abort();
    robot.close().await?;
    observer.close().await?;
    latencies_ns.sort_unstable();
    Ok(BusReport {
        sent: messages,
        received: latencies_ns.len() as u64,
        malformed: stats.malformed,
        latency_p50_us: percentile(&latencies_ns, 0.5) as f64 / 1e3,
        latency_p99_us: percentile(&latencies_ns, 0.99) as f64 / 1e3,
        query_ok,
        alive,
    })
}

#[cfg(feature = "torch")]
fn torch_stage(out: &std::path::Path) -> anyhow::Result<String> {
    let steps = 300;
    let pb = bar(steps, "libtorch");
    pb.set_message("tiny network, Adam");
    let report = taco_trainer::smoke::run(steps, &out.join("checkpoints"), |_, loss| {
        pb.inc(1);
        pb.set_message(format!("loss {loss:.4}"));
    })?;
    pb.finish_with_message(format!("loss {:.4}", report.last_loss));
    ensure!(
        report.last_loss < report.first_loss,
        "the smoke network did not learn"
    );
    ensure!(
        report.reload_identical,
        "the reloaded checkpoint differs from the trained network"
    );
    Ok(format!(
        "trained {} steps, loss {:.4} -> {:.4}; {} reloaded bit-identically",
        report.steps,
        report.first_loss,
        report.last_loss,
        report.checkpoint.weights.display()
    ))
}

#[cfg(not(feature = "torch"))]
fn torch_stage(_: &std::path::Path) -> anyhow::Result<String> {
    Ok("skipped: built without the `torch` feature".into())
}

pub async fn run(args: DemoArgs) -> anyhow::Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    println!(
        "taco demo — what exists of the pipeline, on this machine (outputs in {})",
        args.out.display()
    );

    let bus = bus_stage(args.messages).await.context("bus stage")?;
    ensure!(bus.received > 0, "no robot state crossed the bus");
    ensure!(
        bus.malformed == 3,
        "expected the 3 malformed samples to be skipped, saw {}",
        bus.malformed
    );
    ensure!(
        bus.query_ok,
        "the request/reply round trip did not complete"
    );

    let out = args.out.clone();
    let torch = tokio::task::spawn_blocking(move || torch_stage(&out)).await??;

    let schemas = crate::write_schemas_to(&args.out.join("schemas"))?;

    println!();
    println!(
        "  bus       {} of {} robot states delivered over tcp/127.0.0.1, latency p50 {:.0} µs, p99 {:.0} µs",
        bus.received, bus.sent, bus.latency_p50_us, bus.latency_p99_us
    );
    println!(
        "            {} malformed samples skipped and counted; request/reply ok; alive: {}",
        bus.malformed,
        bus.alive.join(", ")
    );
    println!("  libtorch  {torch}");
    println!(
        "  schemas   {schemas} message schemas in {}",
        args.out.join("schemas").display()
    );
    println!(
        "  not yet   sim (issue 3), teleop (4), collector (5), trainer models (6), serving (7), dashboard (8)"
    );
    if !args.exit {
        tracing::debug!("no long-running services yet; exiting");
    }
    Ok(())
}
