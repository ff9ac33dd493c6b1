//! `taco demo`: runs what exists of the pipeline on this machine, end to end, with progress,
//! and reports what it measured. It grows with every service: today it exercises the wire
//! protocol over real Zenoh sessions on loopback, the scripted operator driving the simulator
//! through the teleop service (with camera snapshots) while the collector records its
//! episodes, their derivation to 15 Hz, brief LMP and TACO-RL training on them, serving both
//! checkpoints over Zenoh and a short evaluation of them in the simulator, and the schemas.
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
    /// Wall-clock seconds to run the simulator with the scripted operator.
    #[arg(long, default_value_t = 14.0)]
    sim_seconds: f64,
    /// Exit when the pipeline has run (after checking the dashboard on a free port) instead of
    /// serving the dashboard until Ctrl-C.
    #[arg(long)]
    exit: bool,
    /// Skip the Franka stage even when franka-sim is installed.
    #[arg(long)]
    no_franka: bool,
    /// Wall-clock seconds of the Franka stage (franka-sim driven through teleop).
    #[arg(long, default_value_t = 16.0)]
    franka_seconds: f64,
    /// Where the dashboard serves at the end of the demo.
    #[arg(long, default_value = "127.0.0.1:8080")]
    web_listen: std::net::SocketAddr,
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

pub(crate) fn percentile(sorted: &[u64], p: f64) -> u64 {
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

struct SimReport {
    ticks: u64,
    vr_samples: u64,
    states_seen: u64,
    tcp_travel_m: f64,
    tasks_started: u64,
    late_ticks: u64,
    snapshots: Vec<PathBuf>,
    teleop_commands: u64,
    teleop_events: u64,
    calibration_id: Option<String>,
    recorded: taco_collector::CollectReport,
}

/// Where the demo's recordings go: `<out>/data/demo/`.
const DEMO_DATASET: &str = "demo";

/// The simulator node with the scripted operator driving it, observed over the bus.
async fn sim_stage(out: &std::path::Path, seconds: f64) -> anyhow::Result<SimReport> {
    use taco_sim::node::{SimArgs, run};
    let (sim_bus, observer) = Bus::loopback_pair()
        .await
        .context("opening two loopback sessions")?;
    let mut states = observer
        .subscriber::<RobotState>(&observer.keys().robot_state(), Delivery::Queue(8192))
        .await?;
    // Operator → teleop → sim: the operator's controller samples reach the robot only
    // through teleop's calibration, clutch and safety filter.
    // The operator always calibrates first: a calibration saved by an earlier demo is ignored.
    let teleop_args = taco_teleop::node::TeleopArgs {
        calibration_dir: out.join("calibration"),
        recalibrate: true,
        duration_s: Some(seconds),
        ..taco_teleop::node::TeleopArgs::default()
    };
    let teleop_bus = observer.clone();
    let teleop = tokio::spawn(async move {
        taco_teleop::node::run(&teleop_bus, &teleop_args, std::future::pending()).await
    });
    // The collector records the episodes the operator starts and stops with the menu button;
    // one still running at the end is finalized when the collector stops.
    let collect_args = taco_collector::CollectArgs {
        root: out.join("data"),
        dataset: DEMO_DATASET.into(),
        operator: Some("scripted (demo)".into()),
        duration_s: Some(seconds + 0.5),
        ..taco_collector::CollectArgs::default()
    };
    let collector_bus = observer.clone();
    let collector = tokio::spawn(async move {
        taco_collector::node::run(&collector_bus, &collect_args, std::future::pending()).await
    });
    let args = SimArgs {
        operator: true,
        seed: 0,
        duration_s: Some(seconds),
        snapshot_dir: Some(out.join("sim")),
        episode_s: vec![5.0, 8.0],
        ..SimArgs::default()
    };
    let node = tokio::spawn(async move {
        let report = run(&sim_bus, &args, std::future::pending()).await;
        let _ = sim_bus.close().await;
        report
    });
    let pb = bar((seconds * 10.0) as u64, "sim");
    pb.set_message("operator: calibrating, then playing");
    let mut states_seen = 0u64;
    let mut first: Option<[f64; 3]> = None;
    let mut travel = 0.0f64;
    let started = Instant::now();
    while !node.is_finished() {
        tokio::time::sleep(Duration::from_millis(100)).await;
        while let Some(s) = states.try_recv() {
            states_seen += 1;
            let p = s.msg.base_from_tcp.pos_m;
            let f = *first.get_or_insert(p);
            travel = travel.max((0..3).map(|i| (p[i] - f[i]).powi(2)).sum::<f64>().sqrt());
        }
        pb.set_position(
            ((started.elapsed().as_secs_f64() * 10.0) as u64).min(pb.length().unwrap_or(0)),
        );
        pb.set_message(format!(
            "{states_seen} states, TCP moved up to {:.2} m",
            travel
        ));
    }
    let report = node.await.context("sim node task")??;
    let teleop = teleop.await.context("teleop node task")??;
    let recorded = collector.await.context("collector node task")??;
    pb.finish_with_message(format!(
        "{} ticks, {} controller samples",
        report.ticks, report.vr_samples
    ));
    observer.close().await?;
    Ok(SimReport {
        ticks: report.ticks,
        vr_samples: report.vr_samples,
        states_seen,
        tcp_travel_m: travel,
        tasks_started: report.operator_tasks_started,
        late_ticks: report.late_ticks,
        snapshots: report.snapshots,
        teleop_commands: teleop.commands,
        teleop_events: teleop.events.values().sum(),
        calibration_id: teleop.calibration_id,
        recorded,
    })
}

/// `taco derive` on the demo's recordings (incremental: earlier demos' episodes are kept).
fn derive_stage(out: &std::path::Path) -> anyhow::Result<taco_collector::derive::DeriveReport> {
    let layout = taco_dataset::DatasetLayout::new(&out.join("data"), DEMO_DATASET)?;
    let config = taco_collector::derive::DeriveConfig {
        resize: [
            ("static".to_owned(), (128, 128)),
            ("gripper".to_owned(), (84, 84)),
        ]
        .into(),
        ..taco_collector::derive::DeriveConfig::default()
    };
    let pb = bar(0, "derive");
    let report = taco_collector::derive::derive_dataset(&layout, &config, |done, total, id| {
        pb.set_length(total as u64);
        pb.set_position(done as u64);
        pb.set_message(id.to_owned());
    })?;
    pb.finish_and_clear();
    Ok(report)
}

/// Progress of one training run in the demo.
#[cfg(feature = "torch")]
struct TrainBar(ProgressBar);

#[cfg(feature = "torch")]
impl taco_trainer::train::Observer for TrainBar {
    fn step(&mut self, step: u64, total: u64, m: &taco_trainer::learner::Metrics) {
        self.0.set_length(total);
        self.0.set_position(step);
        if let Some((k, v)) = m
            .get_key_value("loss")
            .or_else(|| m.get_key_value("q1_bellman"))
        {
            self.0.set_message(format!("{k} {v:.3}"));
        }
    }
}

/// `taco train lmp`, then `taco train tacorl` from it, briefly (the `state` preset) on the
/// demo's recordings.
#[cfg(feature = "torch")]
fn train_stage(out: &std::path::Path) -> anyhow::Result<Vec<String>> {
    use taco_trainer::config::{Algorithm, TrainConfig};
    use taco_trainer::train::{self, RunOptions};
    let runs = out.join("runs");
    let device = taco_trainer::select_device(taco_trainer::DevicePreference::Cpu)
        .map_err(anyhow::Error::msg)?;
    let sets = [
        "run.log_every=20",
        "run.val_every=100",
        "run.checkpoint_every=100",
    ]
    .map(str::to_owned);
    let mut lines = Vec::new();
    for (algorithm, name, steps) in [
        (Algorithm::Lmp, "demo-lmp", 300),
        (Algorithm::Tacorl, "demo-tacorl", 200),
    ] {
        // Each demo trains afresh on what the dataset now holds.
        let run_dir = runs.join(name);
        let _ = std::fs::remove_dir_all(&run_dir);
        let opts = RunOptions {
            algorithm,
            config: TrainConfig::resolve("state", None, &sets)?,
            data: out.join("data").join(DEMO_DATASET),
            cache_root: Some(out.join("cache")),
            run_dir: run_dir.clone(),
            device,
            lmp: (algorithm == Algorithm::Tacorl).then(|| runs.join("demo-lmp")),
            steps: Some(steps),
            rate_hz: 15,
        };
        let mut pb = TrainBar(bar(steps, algorithm.name()));
        let report = train::train(&opts, &mut pb)
            .with_context(|| format!("training {}", algorithm.name()))?;
        pb.0.finish_and_clear();
        let (first, last) = (
            report.first_loss.unwrap_or(f64::NAN),
            report.last_loss.unwrap_or(f64::NAN),
        );
        if algorithm == Algorithm::Lmp {
            ensure!(
                last < first,
                "LMP did not learn on the demo data: loss {first:.3} -> {last:.3}"
            );
        }
        lines.push(format!(
            "{:<7} {} steps, {} {first:.3} -> {last:.3}, {:.0} samples/s, {:.1}% waiting for data; {}",
            algorithm.name(),
            report.steps,
            taco_trainer::learner::main_loss(algorithm),
            report.samples_per_s,
            100.0 * report.data_wait_fraction,
            report.checkpoint.meta_path.display()
        ));
    }
    Ok(lines)
}

#[cfg(not(feature = "torch"))]
fn train_stage(_: &std::path::Path) -> anyhow::Result<Vec<String>> {
    Ok(vec!["skipped: built without the `torch` feature".into()])
}

/// What the serve-and-evaluate stage measured.
struct EvalStage {
    lines: Vec<String>,
    markdown: String,
}

/// Serves the demo's LMP and TACO-RL checkpoints over Zenoh (loopback) with the policy
/// server, and runs a short evaluation in the simulator against both — the same code as
/// `taco serve` and `taco eval --compare demo-lmp,demo-tacorl --oracle`, small goal sets.
#[cfg(feature = "torch")]
async fn eval_stage(out: &std::path::Path) -> anyhow::Result<EvalStage> {
    use taco_policy_server::{LoadedPolicy, ServeArgs};
    let (server_bus, client) = Bus::loopback_pair().await?;
    let cpu = taco_trainer::select_device(taco_trainer::DevicePreference::Cpu)
        .map_err(anyhow::Error::msg)?;
    let mut servers = Vec::new();
    let mut lines = Vec::new();
    for name in ["demo-lmp", "demo-tacorl"] {
        let ck = taco_trainer::train::resolve_checkpoint(&out.join("runs").join(name))?;
        let policy = LoadedPolicy::load(&ck, cpu)
            .with_context(|| format!("loading {}", ck.meta_path.display()))?;
        lines.push(format!(
            "serving {} ({}) as taco/policies/{name}",
            policy.id,
            policy.algorithm.name()
        ));
        let args = ServeArgs::in_process(out.join("checkpoint-cache"));
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let sb = server_bus.clone();
        let task = tokio::spawn(async move {
            taco_policy_server::node::serve_policy(&sb, policy, name, &args, async {
                let _ = stopped.await;
            })
            .await
        });
        servers.push((stop, task));
    }
    let eval_args = taco_eval::node::EvalArgs {
        policy: Vec::new(),
        compare: vec!["demo-lmp".into(), "demo-tacorl".into()],
        oracle: true,
        protocols: vec!["single".into(), "two".into(), "chain".into()],
        seed: 1_000_003,
        minutes: 4.0,
        max_minutes: Some(8.0),
        per_task: 2,
        two_tasks: 8,
        chains: 2,
        keep_idle_solvable: false,
        parallel: 8,
        rate_hz: 15,
        out: Some(out.join("eval")),
        timeout_s: 10.0,
        bus: taco_bus::BusArgs::loopback(None, &[]),
    };
    let pb = bar(0, "eval");
    let report = taco_eval::node::run_on(Some(&client), &eval_args, |what, done, total| {
        pb.set_length(total);
        pb.set_position(done);
        pb.set_message(what.to_owned());
    })
    .await?;
    pb.finish_and_clear();
    let mut served = 0;
    for (stop, task) in servers {
        let _ = stop.send(());
        served += task.await??.requests;
    }
    ensure!(served > 0, "the policy server answered no request");
    let oracle = report
        .scores
        .iter()
        .find(|(m, _)| m == "oracle")
        .and_then(|(_, s)| s.get(&taco_eval::Protocol::Single))
        .map_or(0.0, |s| s.in_a_row[0]);
    ensure!(
        oracle >= 0.8,
        "the harness's oracle solved only {:.0}% of its single-task goals",
        oracle * 100.0
    );
    lines.push(format!(
        "{served} act requests answered over Zenoh; goal sets {}; tables in {}",
        report.json["goal_sets"],
        out.join("eval/eval.md").display()
    ));
    client.close().await?;
    Ok(EvalStage {
        lines,
        markdown: report.markdown,
    })
}

#[cfg(not(feature = "torch"))]
async fn eval_stage(_: &std::path::Path) -> anyhow::Result<EvalStage> {
    Ok(EvalStage {
        lines: vec!["skipped: built without the `torch` feature".into()],
        markdown: String::new(),
    })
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

    let sim = sim_stage(&args.out, args.sim_seconds)
        .await
        .context("sim stage")?;
    ensure!(
        sim.states_seen > 0,
        "no robot state arrived from the simulator"
    );
    ensure!(
        sim.vr_samples > 0,
        "the operator sent no controller samples"
    );
    ensure!(sim.snapshots.len() == 4, "expected 4 camera snapshots");
    // The operator calibrates for about 7 s before it first moves the robot.
    ensure!(
        args.sim_seconds < 12.0 || (sim.calibration_id.is_some() && sim.teleop_commands > 0),
        "teleop never calibrated or never sent a command"
    );
    ensure!(
        args.sim_seconds < 12.0 || sim.tcp_travel_m > 0.02,
        "the operator never moved the robot through teleop ({:.3} m)",
        sim.tcp_travel_m
    );

    ensure!(
        sim.recorded.failed.is_empty(),
        "recording failed: {:?}",
        sim.recorded.failed
    );
    ensure!(
        args.sim_seconds < 12.0 || !sim.recorded.finalized.is_empty(),
        "the collector recorded no episode"
    );
    let out = args.out.clone();
    let derived = tokio::task::spawn_blocking(move || derive_stage(&out)).await??;
    let derive_failed = derived.count(|o| matches!(o, taco_collector::derive::Outcome::Failed(_)));
    ensure!(
        derive_failed == 0,
        "{derive_failed} episodes failed to derive"
    );

    let out = args.out.clone();
    let trained = tokio::task::spawn_blocking(move || train_stage(&out)).await??;

    let evaluated = eval_stage(&args.out)
        .await
        .context("serve and eval stage")?;

    let franka = match args.no_franka {
        true => None,
        false => crate::demo_franka::run(&args.out, args.franka_seconds)
            .await
            .context("franka stage")?,
    };
    if let Some(f) = &franka {
        ensure!(
            f.faults == 0,
            "the Franka driver reported {} faults",
            f.faults
        );
        ensure!(
            args.franka_seconds < 12.0 || f.operator.tcp_travel_m > 0.02,
            "teleop never moved the simulated Franka ({:.3} m)",
            f.operator.tcp_travel_m
        );
    }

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
    println!(
        "  sim       {} ticks at 30 Hz ({} late), {} robot states observed, {} controller samples at 90 Hz",
        sim.ticks, sim.late_ticks, sim.states_seen, sim.vr_samples
    );
    println!(
        "  teleop    calibrated from the operator's gesture ({}); {} commands at 30 Hz, {} events",
        sim.calibration_id.as_deref().unwrap_or("not calibrated"),
        sim.teleop_commands,
        sim.teleop_events
    );
    println!(
        "            operator started {} tasks; the TCP travelled up to {:.2} m; snapshots:",
        sim.tasks_started, sim.tcp_travel_m
    );
    for p in &sim.snapshots {
        println!("              {}", p.display());
    }
    println!(
        "  collect   {} episodes recorded this run ({}), {} salvaged, worst finalize {:.0} ms",
        sim.recorded.finalized.len(),
        sim.recorded.finalized.join(", "),
        sim.recorded.salvaged.len(),
        sim.recorded.worst_finalize_ms
    );
    println!(
        "  derive    {} derived, {} unchanged at 15 Hz: {} steps in {} episodes, in {}",
        derived.count(|o| matches!(o, taco_collector::derive::Outcome::Derived(_))),
        derived.count(|o| matches!(o, taco_collector::derive::Outcome::Unchanged)),
        derived.stats.steps,
        derived.stats.episodes.len(),
        args.out
            .join("data")
            .join(DEMO_DATASET)
            .join("derived/15hz")
            .display()
    );
    for (i, line) in trained.iter().enumerate() {
        println!(
            "{} {line}",
            if i == 0 { "  train    " } else { "           " }
        );
    }
    for (i, line) in evaluated.lines.iter().enumerate() {
        println!(
            "{} {line}",
            if i == 0 { "  serve    " } else { "           " }
        );
    }
    match &franka {
        Some(f) => {
            println!(
                "  franka    franka-sim (libfranka protocol) through teleop: {} commands, {} accepted by the driver, TCP moved up to {:.2} m",
                f.teleop_commands, f.accepted, f.operator.tcp_travel_m
            );
            println!(
                "            1 kHz loop {}, FCI command success rate {}, mode at the end {:?}, {} faults",
                f.loop_rate_hz.map_or("-".into(), |r| format!("{r:.0} Hz")),
                f.command_success_rate
                    .map_or("-".into(), |r| format!("{r:.3}")),
                f.last_mode,
                f.faults
            );
        }
        None if args.no_franka => println!("  franka    skipped (--no-franka)"),
        None => {
            println!("  franka    skipped: franka-sim is not installed (`make setup` installs it)");
        }
    }
    println!(
        "  schemas   {schemas} message schemas in {}",
        args.out.join("schemas").display()
    );
    if !evaluated.markdown.is_empty() {
        println!("\n  eval (short goal sets; `taco eval` runs the paper's counts)\n");
        for line in evaluated.markdown.lines() {
            println!("    {line}");
        }
    }
    web_stage(&args, sim.recorded.finalized.len()).await
}

/// Serves the dashboard over the demo's outputs (episodes, runs, evaluation), checks it the
/// way the browser asks (list, an episode, its plot data and a frame of each camera), and
/// keeps it up until Ctrl-C — or, with `--exit`, stops after the check (on a free port, so
/// that tests never collide with a dashboard already on 8080).
async fn web_stage(args: &DemoArgs, recorded: usize) -> anyhow::Result<()> {
    let listen = if args.exit {
        std::net::SocketAddr::from(([127, 0, 0, 1], 0))
    } else {
        args.web_listen
    };
    let mut web_args = taco_web::WebArgs::local(
        args.out.join("data"),
        vec![args.out.join("runs")],
        vec![args.out.join("eval")],
        0,
    );
    web_args.listen = listen;
    let (bus, _peer) = Bus::loopback_pair().await?;
    let dashboard = taco_web::node::start(bus, &web_args)
        .await
        .with_context(|| {
            format!(
                "starting the dashboard (another one on {listen}? pass --web-listen 127.0.0.1:PORT)"
            )
        })?;
    let addr = dashboard.addr;
    let checked = tokio::task::spawn_blocking(move || check_dashboard(addr)).await??;
    ensure!(
        checked.episodes >= recorded,
        "the dashboard lists {} episodes; the demo recorded {recorded}",
        checked.episodes
    );
    println!(
        "  web       {} episodes ({:.1} s), {} runs, {} evaluation tables; one episode opened: {} plot groups, {} camera frames",
        checked.episodes,
        checked.total_s,
        checked.runs,
        checked.evals,
        checked.groups,
        checked.frames
    );
    if args.exit {
        dashboard.stop().await?;
        return Ok(());
    }
    println!("\n  dashboard  {}   (Ctrl-C stops)", dashboard.url());
    crate::ctrl_c().await;
    dashboard.stop().await?;
    Ok(())
}

struct DashboardCheck {
    episodes: usize,
    total_s: f64,
    runs: usize,
    evals: usize,
    groups: usize,
    frames: usize,
}

fn check_dashboard(addr: std::net::SocketAddr) -> anyhow::Result<DashboardCheck> {
    let mut c = crate::http::Client::connect(addr)?;
    let ok = |r: crate::http::Reply, what: &str| -> anyhow::Result<crate::http::Reply> {
        ensure!(
            r.status == 200,
            "dashboard {what}: HTTP {} {}",
            r.status,
            String::from_utf8_lossy(&r.body)
        );
        Ok(r)
    };
    let list = ok(c.get("/api/episodes")?, "episode list")?.json()?;
    let episodes = list["episodes"].as_array().cloned().unwrap_or_default();
    let first = episodes.first().context("the dashboard lists no episode")?;
    let (dataset, id) = (
        first["dataset"].as_str().unwrap_or_default(),
        first["id"].as_str().unwrap_or_default(),
    );
    let detail = ok(c.get(&format!("/api/episodes/{dataset}/{id}"))?, "episode")?.json()?;
    let series = ok(
        c.get(&format!("/api/episodes/{dataset}/{id}/series?view=15hz"))?,
        "plot data",
    )?
    .json()?;
    let mut frames = 0;
    for cam in detail["cameras"]["raw"]
        .as_array()
        .cloned()
        .unwrap_or_default()
    {
        let cam = cam.as_str().unwrap_or_default();
        let r = ok(
            c.get(&format!(
                "/api/episodes/{dataset}/{id}/frame?stream={cam}&t_s=1.0"
            ))?,
            "frame",
        )?;
        ensure!(
            r.header("content-type") == Some("image/jpeg"),
            "frame of {cam} is not a JPEG"
        );
        frames += 1;
    }
    let runs = ok(c.get("/api/runs")?, "runs")?.json()?;
    let evals = ok(c.get("/api/evals")?, "evaluations")?.json()?;
    Ok(DashboardCheck {
        episodes: episodes.len(),
        total_s: list["stats"]["total_hours"].as_f64().unwrap_or(0.0) * 3600.0,
        runs: runs["runs"].as_array().map_or(0, Vec::len),
        evals: evals["evals"].as_array().map_or(0, Vec::len),
        groups: series["groups"].as_array().map_or(0, Vec::len),
        frames,
    })
}
