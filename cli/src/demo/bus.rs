//! The wire-protocol stage: messages over real Zenoh sessions on loopback (put/subscribe,
//! query/reply, liveliness), timed.

use std::time::{Duration, Instant};

use anyhow::{Context as _, bail, ensure};
use taco_bus::{Bus, Delivery};
use taco_proto::{
    ActReply, ActRequest, ErrorCode, RobotState, ServerTiming, WireMessage, examples, now_ns,
};

use super::{bar, percentile};

pub(super) struct BusReport {
    pub(super) sent: u64,
    pub(super) received: u64,
    pub(super) malformed: u64,
    pub(super) latency_p50_us: f64,
    pub(super) latency_p99_us: f64,
    pub(super) query_ok: bool,
    pub(super) alive: Vec<String>,
}

/// Two real sessions on loopback: a robot-like publisher and an observer.
pub(super) async fn bus_stage(messages: u64) -> anyhow::Result<BusReport> {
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
            // Blocking, unlike robot/state's drop-when-congested: the check below counts all
            // three, and a loaded machine's congested queue would otherwise drop one.
            .congestion_control(taco_bus::zenoh::qos::CongestionControl::Block)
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
