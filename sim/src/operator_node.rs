//! The scripted operator alone on the bus (`taco sim operator`): the person with the headset,
//! in front of whatever robot the bus has — `taco sim`, or a real arm behind `taco robot`.
//! It publishes `vr/controller` at 90 Hz and watches `teleop/status` as a person watches the
//! headset: it waits for a teleop service before calibrating and calibrates again while
//! teleop says uncalibrated. It plans on the simulator's default table (it cannot see a real
//! one); teleop maps its hand onto the real robot's measured TCP at every clutch, so the arm
//! makes the same motions relative to where it is.

use std::time::{Duration, Instant};

use taco_bus::{Bus, BusError, Delivery};
use taco_proto::{RobotState, TeleopState, TeleopStatus, VrControllerState, now_ns};

use crate::operator::{Operator, OperatorConfig, OperatorEvent, TeleopView, VR_PERIOD_NS};
use crate::scene::Scene;

/// Flags of `taco sim operator` (the bus flags come separately).
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct OperatorArgs {
    /// Seed of the operator.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Seconds to operate; the episode in progress is stopped 1.5 s before the end.
    #[arg(long, default_value_t = 60.0)]
    pub duration_s: f64,
    /// Shortest and longest episode, seconds.
    #[arg(long, num_args = 2, value_names = ["MIN", "MAX"], default_values_t = [60.0, 180.0])]
    pub episode_s: Vec<f64>,
    /// Stop after this many episodes.
    #[arg(long)]
    pub episodes: Option<u64>,
}

/// Why the operator's flags cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OperatorArgsError {
    #[error(transparent)]
    Flag(#[from] taco_bus::node::FlagError),
    #[error("--episode-s {0:?} must be two positive numbers, MIN ≤ MAX")]
    EpisodeS(Vec<f64>),
}

impl OperatorArgs {
    /// The operator's settings, or why the flags cannot be used.
    pub fn config(&self) -> Result<(OperatorConfig, Duration), OperatorArgsError> {
        taco_bus::node::check_duration_s(Some(self.duration_s))?;
        let (lo, hi) = match self.episode_s.as_slice() {
            [lo, hi] if lo.is_finite() && *lo > 0.0 && lo <= hi && hi.is_finite() => (*lo, *hi),
            _ => return Err(OperatorArgsError::EpisodeS(self.episode_s.clone())),
        };
        Ok((
            OperatorConfig {
                seed: self.seed,
                episode_s: (lo, hi),
                ..OperatorConfig::default()
            },
            Duration::from_secs_f64(self.duration_s),
        ))
    }
}

/// A teleop status older than this means teleop is gone.
const TELEOP_SEEN_FOR: Duration = Duration::from_millis(1500);

/// What the operator saw happen.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct OperateReport {
    pub samples: u64,
    pub episodes_started: u64,
    pub episodes_stopped: u64,
    pub calibrations_retried: u64,
    /// Farthest the robot's measured TCP got from where it started, m.
    pub tcp_travel_m: f64,
    pub robot_states: u64,
}

/// What the headset shows of teleop, from its newest status and when it arrived.
pub fn teleop_view(last: Option<(TeleopState, Instant)>) -> TeleopView {
    match last {
        Some((state, at)) if at.elapsed() < TELEOP_SEEN_FOR => match state {
            TeleopState::Idle | TeleopState::Engaged => TeleopView::Calibrated,
            TeleopState::Uncalibrated | TeleopState::Calibrating => TeleopView::Uncalibrated,
        },
        _ => TeleopView::Absent,
    }
}

/// Runs the operator for `duration` (then it stops its episode with a menu press and stands
/// still for the last 1.5 s), or until it has stopped `episodes` episodes.
pub async fn operate(
    bus: &Bus,
    config: OperatorConfig,
    duration: Duration,
    episodes: Option<u64>,
) -> Result<OperateReport, BusError> {
    let keys = bus.keys().clone();
    let vr = bus
        .publisher::<VrControllerState>(&keys.vr_controller())
        .await?;
    let mut teleop = bus
        .subscriber::<TeleopStatus>(&keys.teleop_status(), Delivery::Latest)
        .await?;
    let mut states = bus
        .subscriber::<RobotState>(&keys.robot_state(), Delivery::Queue(4096))
        .await?;
    let scene = Scene::default();
    let mut op = Operator::new(config, &scene);
    op.watch_teleop();
    let mut interval = tokio::time::interval(Duration::from_nanos(VR_PERIOD_NS));
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let started = Instant::now();
    let wind_down_at = started + duration.saturating_sub(Duration::from_millis(1500));
    let mut wound_down = false;
    let mut report = OperateReport::default();
    let mut last_teleop = None;
    let mut first: Option<[f64; 3]> = None;
    while started.elapsed() < duration {
        interval.tick().await;
        if let Some(s) = teleop.try_recv() {
            last_teleop = Some((s.msg.state, Instant::now()));
        }
        let enough = episodes.is_some_and(|n| report.episodes_stopped >= n);
        if !wound_down && (Instant::now() >= wind_down_at || enough) {
            wound_down = true;
            op.wind_down();
        }
        if enough && !op.is_recording() {
            break;
        }
        op.see_teleop(teleop_view(last_teleop));
        let sample = op.step(now_ns(), &scene);
        vr.put(&sample.vr).await?;
        report.samples += 1;
        for e in sample.events {
            tracing::info!(event = ?e, "operator");
            match e {
                OperatorEvent::RecordStart => report.episodes_started += 1,
                OperatorEvent::RecordStop => report.episodes_stopped += 1,
                OperatorEvent::CalibrationRetried => report.calibrations_retried += 1,
                _ => {}
            }
        }
        while let Some(s) = states.try_recv() {
            report.robot_states += 1;
            let p = s.msg.base_from_tcp.pos_m;
            let f = *first.get_or_insert(p);
            let d = (0..3).map(|i| (p[i] - f[i]).powi(2)).sum::<f64>().sqrt();
            report.tcp_travel_m = report.tcp_travel_m.max(d);
        }
    }
    Ok(report)
}
