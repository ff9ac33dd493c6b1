//! `taco teleop`: the state machine of [`crate::service`] on the bus. Controller samples and
//! robot states are fed in as they arrive (stamped with their receive time); a 30 Hz timer
//! sends `robot/cmd` while engaged; `teleop/status` goes out at 10 Hz and on every change,
//! `teleop/event` on every event, and at the timer's rate the controller in the base frame as
//! `tf/controller` (`foxglove.FrameTransform`, for viewers) once a clutch has placed it. A new
//! calibration is saved to `--calibration-dir` and
//! reloaded on restart.

use std::collections::HashMap;
use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;

use taco_bus::{Bus, BusError, Delivery};
use taco_proto::{
    EeCommand, FrameTransform, RobotState, TeleopEvent, TeleopEventKind, TeleopStatus,
    VrControllerState, frames, now_ns,
};

use crate::calibration::{Calibration, CalibrationError};
use crate::safety::{SafetyConfig, SafetyConfigError, Workspace};
use crate::service::{Teleop, TeleopConfig};

/// Flags of `taco teleop` (the bus flags come separately).
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct TeleopArgs {
    /// Command rate while engaged, Hz.
    #[arg(long, default_value_t = 30.0)]
    pub rate_hz: f64,
    /// Where calibrations are saved, one `<robot>.json` per robot.
    #[arg(long, default_value = "calibration")]
    pub calibration_dir: PathBuf,
    /// Start uncalibrated even when a calibration is saved (after moving the VR base station
    /// or the robot); a new calibration replaces the saved one.
    #[arg(long)]
    pub recalibrate: bool,
    /// Workspace shape: `box` (x 0.2–0.8, y ±0.45, z 0–0.6 m) or `cylinder` (robot_io's
    /// hollow cylinder: radius 0.3–0.8 m, z 0–0.6 m).
    #[arg(long, default_value = "box")]
    pub workspace: String,
    /// Largest position step per tick, metres.
    #[arg(long, default_value_t = 0.03)]
    pub max_step_m: f64,
    /// Largest orientation step per tick, radians.
    #[arg(long, default_value_t = 0.2)]
    pub max_step_rad: f64,
    /// A controller jump beyond this between samples freezes the target, metres.
    #[arg(long, default_value_t = 0.05)]
    pub jump_m: f64,
    /// Controller input older than this disengages, ms.
    #[arg(long, default_value_t = 100.0)]
    pub stale_ms: f64,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    pub duration_s: Option<f64>,
}

impl Default for TeleopArgs {
    fn default() -> Self {
        Self {
            rate_hz: 30.0,
            calibration_dir: PathBuf::from("calibration"),
            recalibrate: false,
            workspace: "box".into(),
            max_step_m: 0.03,
            max_step_rad: 0.2,
            jump_m: 0.05,
            stale_ms: 100.0,
            duration_s: None,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Calibration(#[from] CalibrationError),
    #[error("invalid flags: {0}")]
    Flags(String),
    #[error("invalid flags: {0}")]
    Flag(#[from] taco_bus::node::FlagError),
    #[error("invalid flags: {0}")]
    Safety(#[from] SafetyConfigError),
    #[error(transparent)]
    Key(#[from] taco_proto::KeyError),
}

/// What the node did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TeleopReport {
    pub samples: u64,
    pub malformed_samples: u64,
    pub commands: u64,
    /// How many events of each kind were sent (a count: the node may run for days).
    pub events: HashMap<TeleopEventKind, u64>,
    pub calibration_id: Option<String>,
}

impl TeleopReport {
    /// Whether at least one event of `kind` was sent.
    pub fn sent(&self, kind: TeleopEventKind) -> bool {
        self.events.get(&kind).is_some_and(|n| *n > 0)
    }
}

impl TeleopArgs {
    /// The service settings these flags describe, or why they are invalid.
    pub fn config(&self, robot: &str) -> Result<TeleopConfig, NodeError> {
        taco_bus::node::check_rate_hz(self.rate_hz)?;
        taco_bus::node::check_duration_s(self.duration_s)?;
        let workspace = match self.workspace.as_str() {
            "box" => SafetyConfig::default().workspace,
            "cylinder" => Workspace::default_cylinder(),
            other => {
                return Err(NodeError::Flags(format!(
                    "--workspace {other:?} must be `box` or `cylinder`"
                )));
            }
        };
        let config = TeleopConfig {
            robot: robot.to_owned(),
            safety: SafetyConfig {
                enabled: true,
                workspace,
                max_step_m: self.max_step_m,
                max_step_rad: self.max_step_rad,
                jump_m: self.jump_m,
                stale_after_ms: self.stale_ms,
                quat_norm_tolerance: 1e-3,
            },
            ..TeleopConfig::default()
        };
        // Flags are checked before the bus is touched, with the same rules as the filter's.
        config.safety.validate()?;
        Ok(config)
    }

    /// The calibration the node starts with: the one saved for `robot`, unless
    /// `--recalibrate` is given or the file is unusable (logged; the service then starts
    /// uncalibrated and a new calibration replaces the file).
    pub fn starting_calibration(&self, robot: &str) -> Option<Calibration> {
        match Calibration::load(&self.calibration_dir, robot) {
            Ok(Some(c)) if self.recalibrate => {
                tracing::info!(calibration_id = %c.id, "--recalibrate: not using the saved calibration");
                None
            }
            Ok(Some(c)) => {
                tracing::info!(calibration_id = %c.id, "loaded calibration");
                Some(c)
            }
            Ok(None) => None,
            Err(e) => {
                tracing::warn!(error = %e, "ignoring the saved calibration");
                None
            }
        }
    }
}

/// Runs the node until `shutdown` resolves or `--duration-s` passes.
pub async fn run(
    bus: &Bus,
    args: &TeleopArgs,
    shutdown: impl Future<Output = ()>,
) -> Result<TeleopReport, NodeError> {
    let keys = bus.keys().clone();
    let config = args.config(keys.robot())?;
    let saved = args.starting_calibration(keys.robot());
    let mut teleop = Teleop::new(config, saved)?;
    let mut vr = bus
        .subscriber::<VrControllerState>(&keys.vr_controller(), Delivery::Queue(1024))
        .await?;
    let mut states = bus
        .subscriber::<RobotState>(&keys.robot_state(), Delivery::Latest)
        .await?;
    let cmd_pub = bus.publisher::<EeCommand>(&keys.robot_cmd()).await?;
    let status_pub = bus.publisher::<TeleopStatus>(&keys.teleop_status()).await?;
    let event_pub = bus.publisher::<TeleopEvent>(&keys.teleop_event()).await?;
    let controller_pub = bus
        .publisher::<FrameTransform>(&keys.transform(frames::CONTROLLER_FRAME)?)
        .await?;
    // Record events from others (the dashboard's buttons) keep `recording` in step.
    let mut others = bus
        .subscriber::<TeleopEvent>(&keys.teleop_event(), Delivery::Queue(64))
        .await?;
    let _alive = bus.alive("teleop", keys.robot()).await?;

    let period = Duration::from_secs_f64(1.0 / args.rate_hz);
    let mut ticker = tokio::time::interval(period);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let status_every = (args.rate_hz / 10.0).round().max(1.0) as u64;
    let stop = taco_bus::node::until(shutdown, args.duration_s);
    tokio::pin!(stop);
    let mut report = TeleopReport::default();
    let mut ticks: u64 = 0;
    tracing::info!(
        robot = keys.robot(),
        rate_hz = args.rate_hz,
        "teleop running"
    );
    loop {
        tokio::select! {
            () = &mut stop => break,
            sample = vr.recv() => {
                let sample = sample?;
                report.samples += 1;
                // Timed by arrival, not by when the loop got to it: a backlog is not fresh.
                teleop.on_controller(&sample.msg, sample.raw.received_ns);
            }
            state = states.recv() => {
                let state = state?;
                teleop.on_robot_state(&state.msg, state.raw.received_ns);
            }
            event = others.recv() => {
                teleop.on_record_event(&event?.msg);
            }
            _ = ticker.tick() => {
                ticks += 1;
                let now = now_ns();
                if let Some(cmd) = teleop.tick(now) {
                    cmd_pub.put(&cmd).await?;
                    report.commands += 1;
                }
                if let Some(controller) = teleop.base_from_controller() {
                    let pose = taco_proto::na::pose(&controller);
                    let transform = frames::frame_transform(
                        frames::BASE_FRAME,
                        frames::CONTROLLER_FRAME,
                        now,
                        &pose,
                    );
                    match controller_pub.put(&transform).await {
                        Err(BusError::Encode(e)) => {
                            tracing::debug!(error = %e, "controller transform not published");
                        }
                        other => other?,
                    }
                }
                if teleop.status_changed() || ticks.is_multiple_of(status_every) {
                    status_pub.put(&teleop.status(now)).await?;
                }
            }
        }
        for event in teleop.take_events() {
            if event.kind == TeleopEventKind::Calibrated
                && let Some(cal) = teleop.calibration()
            {
                match cal.save(&args.calibration_dir) {
                    Ok(path) => {
                        tracing::info!(path = %path.display(), calibration_id = %cal.id, "calibration saved");
                    }
                    Err(e) => tracing::error!(error = %e, "could not save the calibration"),
                }
            }
            tracing::info!(kind = ?event.kind, detail = ?event.detail, "teleop event");
            *report.events.entry(event.kind).or_default() += 1;
            event_pub.put(&event).await?;
        }
    }
    report.malformed_samples = vr.stats().malformed;
    report.calibration_id = teleop.calibration().map(|c| c.id.clone());
    tracing::info!(
        samples = report.samples,
        commands = report.commands,
        malformed = report.malformed_samples,
        "teleop stopped"
    );
    Ok(report)
}
