//! `taco robot …`: the conformance check and the real-robot drivers' nodes.

use std::process::ExitCode;

use anyhow::Context as _;
use clap::Subcommand;

#[derive(Debug, clap::Args)]
pub struct RobotCommand {
    #[command(subcommand)]
    action: RobotAction,
}

#[derive(Debug, Subcommand)]
enum RobotAction {
    /// Check that a robot node conforms (state rate, step responses, gripper, bad commands,
    /// staleness) over the bus only; exits non-zero when a rule fails.
    Check(Box<CheckCommand>),
    /// Drive a Franka FR3 / Panda (FCI) with absolute TCP targets from robot/cmd.
    Franka(Box<FrankaCommand>),
}

#[derive(Debug, clap::Args)]
struct FrankaCommand {
    #[command(flatten)]
    bus: taco_bus::BusArgs,
    #[command(flatten)]
    franka: taco_robot::franka::FrankaArgs,
}

#[derive(Debug, clap::Args)]
struct CheckCommand {
    #[command(flatten)]
    bus: taco_bus::BusArgs,
    #[command(flatten)]
    check: taco_robot::check::CheckArgs,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

/// Runs a `taco robot` subcommand; the exit code says whether the check passed.
pub fn run(cmd: RobotCommand) -> anyhow::Result<ExitCode> {
    match cmd.action {
        RobotAction::Check(c) => crate::run_async_value(|| check(*c)),
        RobotAction::Franka(c) => crate::run_async_value(|| franka(*c)),
    }
}

async fn franka(cmd: FrankaCommand) -> anyhow::Result<ExitCode> {
    let bus = crate::open_bus(&cmd.bus).await?;
    let report = taco_robot::franka::run(&bus, &cmd.franka, crate::ctrl_c())
        .await
        .context("franka robot node")?;
    bus.close().await?;
    println!(
        "franka: {} ticks, {} states, {} commands accepted, {} refused, {} clamped, {} faults{}",
        report.ticks,
        report.states_published,
        report.counters.accepted,
        report.counters.rejected(),
        report.counters.clamped_workspace,
        report.faults,
        report
            .last_error
            .map(|e| format!(", last error: {e}"))
            .unwrap_or_default()
    );
    Ok(ExitCode::SUCCESS)
}

async fn check(cmd: CheckCommand) -> anyhow::Result<ExitCode> {
    cmd.check.validate()?;
    let bus = crate::open_bus(&cmd.bus).await?;
    let report = taco_robot::check::run_check(&bus, &cmd.check)
        .await
        .context("robot check")?;
    bus.close().await?;
    if cmd.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_report(&report);
    }
    Ok(if report.passed {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

fn print_report(r: &taco_robot::check::CheckReport) {
    println!(
        "robot {} (driver {}), checked in {:.1} s",
        r.robot,
        r.driver.as_deref().unwrap_or("unknown: no robot/status"),
        r.duration_s
    );
    println!(
        "state: {:.2} Hz, interval p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms",
        r.state.rate_hz, r.state.interval_p50_ms, r.state.interval_p99_ms, r.state.interval_max_ms
    );
    for s in r.steps.iter().chain(&r.after_pause) {
        let f = &s.figures;
        println!(
            "step {:<22} rise {:>6} s  overshoot {:>5.1} %  final error {:.2} {}",
            s.name,
            f.rise_time_s.map_or("-".into(), |t| format!("{t:.3}")),
            f.overshoot * 100.0,
            f.final_error,
            s.unit
        );
    }
    let g = &r.gripper;
    println!(
        "gripper: open {:.1} mm, closed {:.1} mm, reopened {:.1} mm",
        g.open_width_m * 1e3,
        g.closed_width_m * 1e3,
        g.reopened_width_m * 1e3
    );
    for b in &r.bad_commands {
        println!(
            "bad command {:<30} sent {:>3}, counted {:>3}, moved {:.2} mm",
            b.name, b.sent, b.counted, b.moved_mm
        );
    }
    println!(
        "silence: drift {:.3} mm, holding reported: {}",
        r.silence_drift_mm, r.silence_mode_holding
    );
    let failed: Vec<_> = r.failures().collect();
    if failed.is_empty() {
        println!("PASSED: all {} rules", r.rules.len());
    } else {
        for f in &failed {
            println!(
                "FAILED {}: {} (must be {}){}",
                f.name,
                f.value,
                f.limit,
                f.detail
                    .as_deref()
                    .map(|d| format!(" — {d}"))
                    .unwrap_or_default()
            );
        }
        println!("FAILED: {} of {} rules", failed.len(), r.rules.len());
    }
}
