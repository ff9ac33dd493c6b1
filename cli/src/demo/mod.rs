//! `taco demo`: runs what exists of the pipeline on this machine, end to end, with progress,
//! and reports what it measured. It grows with every service: today it exercises the wire
//! protocol over real Zenoh sessions on loopback, the scripted operator driving the simulator
//! through the teleop service (with camera snapshots) while the collector records its
//! episodes, their derivation to 15 Hz, brief LMP and TACO-RL training on them, serving both
//! checkpoints over Zenoh and a short evaluation of them in the simulator, and the schemas.
//! Every figure printed is measured in this run; a failed check makes the demo fail.

mod bus;
mod eval;
mod sim;
mod train;
mod web;

use bus::bus_stage;
use eval::eval_stage;
use sim::{derive_stage, sim_stage};
use train::train_stage;
use web::web_stage;

use std::path::PathBuf;

use anyhow::{Context as _, ensure};
use indicatif::{ProgressBar, ProgressStyle};

/// Where the demo's recordings go: `<out>/data/demo/`.
const DEMO_DATASET: &str = "demo";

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
