//! The demo's optional stage, when `make setup` installed franka-sim: the scripted operator
//! drives a simulated Franka FR3 through `taco teleop` and the Franka driver
//! (`taco robot franka`, in process), over the real libfranka network protocol.

use std::time::Duration;

use anyhow::Context as _;
use taco_bus::{Bus, Delivery};
use taco_proto::{RobotMode, RobotStatus};
use taco_robot::franka::{FrankaArgs, Realtime};
use taco_sim::operator::OperatorConfig;

/// What the stage measured.
#[derive(Debug)]
pub struct FrankaStage {
    pub operator: taco_sim::operator_node::OperateReport,
    pub teleop_commands: u64,
    pub accepted: u64,
    pub faults: u64,
    pub last_mode: Option<RobotMode>,
    pub command_success_rate: Option<f64>,
    pub loop_rate_hz: Option<f64>,
}

/// Runs the stage for `seconds`, or `None` when franka-sim is not installed.
pub async fn run(out: &std::path::Path, seconds: f64) -> anyhow::Result<Option<FrankaStage>> {
    let Some(root) = crate::franka_sim::installed() else {
        return Ok(None);
    };
    let sim = crate::franka_sim::FrankaSim::start(&root, false)?;
    let (robot_bus, bus) = Bus::loopback_pair()
        .await
        .context("opening two loopback sessions")?;
    let franka = FrankaArgs {
        ip: "127.0.0.1".into(),
        hand: true,
        realtime: Realtime::Ignore,
        rate_hz: 30.0,
        stale_ms: 200.0,
        duration_s: Some(seconds + 1.0),
    };
    let driver = tokio::spawn(async move {
        let r = taco_robot::franka::run(&robot_bus, &franka, std::future::pending()).await;
        let _ = robot_bus.close().await;
        r
    });
    let teleop_args = taco_teleop::node::TeleopArgs {
        calibration_dir: out.join("franka-calibration"),
        recalibrate: true,
        duration_s: Some(seconds),
        ..taco_teleop::node::TeleopArgs::default()
    };
    let teleop_bus = bus.clone();
    let teleop = tokio::spawn(async move {
        taco_teleop::node::run(&teleop_bus, &teleop_args, std::future::pending()).await
    });
    let mut status = bus
        .subscriber::<RobotStatus>(&bus.keys().robot_status(), Delivery::Latest)
        .await?;
    let config = OperatorConfig {
        seed: 2,
        episode_s: (5.0, 8.0),
        ..OperatorConfig::default()
    };
    let operator =
        taco_sim::operator_node::operate(&bus, config, Duration::from_secs_f64(seconds), None)
            .await?;
    let last = std::iter::from_fn(|| status.try_recv())
        .last()
        .map(|s| s.msg);
    let teleop = teleop.await.context("teleop node task")??;
    let report = driver.await.context("franka node task")??;
    drop(sim);
    bus.close().await?;
    Ok(Some(FrankaStage {
        operator,
        teleop_commands: teleop.commands,
        accepted: report.counters.accepted,
        faults: report.faults,
        last_mode: last.as_ref().map(|s| s.mode),
        command_success_rate: last
            .as_ref()
            .and_then(|s| s.control_loop.as_ref())
            .and_then(|l| l.command_success_rate),
        loop_rate_hz: last
            .as_ref()
            .and_then(|s| s.control_loop.as_ref())
            .map(|l| l.rate_hz),
    }))
}
