//! `taco sim`: the simulator as a Zenoh node on the wall clock, a driver behind the robot
//! seam's runner ([`taco_robot::run`]), which does the command guard, staleness, `robot/state`,
//! `robot/status` and liveliness exactly as for a real arm.
//!
//! Every tick (30 Hz by default) the driver takes the newest guarded target, steps the scene
//! by one tick of simulated time, renders both cameras and publishes `camera/<name>/{rgb,depth}`,
//! `sim/scene`, and once a second each camera's `calibration` and `extrinsics`. With
//! `--operator` the scripted operator publishes `vr/controller` at 90 Hz; it waits for a teleop
//! service (its `teleop/status`) before the calibration gesture and does the gesture again
//! while teleop reports uncalibrated. With `--operator-commands` it also sends its targets on
//! `robot/cmd` (for runs without the teleop service). Commands go through the bus even then,
//! so a collector sees them.
//!
//! Bad input never stops the node: undecodable payloads are counted by the subscription,
//! commands with non-finite values, non-unit quaternions or bad gripper actions are rejected
//! and counted, targets outside the workspace are clamped and counted.

use std::future::Future;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use taco_bus::{Bus, BusError};
use taco_proto::{AnyMessage, Keys, RobotState, SceneState, TeleopState, now_ns};
use taco_robot::{DriverFault, DriverHealth, GuardedCommand, Output, RobotDriver, RunnerConfig};

use crate::arm::ArmLimits;
use crate::cameras::{self, Cameras, ImageError};
use crate::operator::{Operator, OperatorConfig, OperatorEvent};
use crate::outputs::{Outgoing, tick_outputs};
use crate::scene::{RestoreError, Scene};

/// Flags of `taco sim` (the bus flags come separately).
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct SimArgs {
    /// Physics and camera rate, Hz (the paper's robot runs at 30).
    #[arg(long, default_value_t = 30.0)]
    pub rate_hz: f64,
    /// Also run the scripted play operator, publishing vr/controller at 90 Hz.
    #[arg(long)]
    pub operator: bool,
    /// With --operator: also send the operator's targets on robot/cmd, for runs without
    /// the teleop service.
    #[arg(long, requires = "operator")]
    pub operator_commands: bool,
    /// Seed of the operator.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Stop after this many seconds of wall time (default: until Ctrl-C). With --operator,
    /// the operator stops its episode (menu press) 1.5 s before the end.
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Start from this SceneState (a JSON file, as published on sim/scene).
    #[arg(long)]
    pub restore: Option<PathBuf>,
    /// On exit, write PNG snapshots of both cameras (RGB and 16-bit depth) into this folder.
    #[arg(long)]
    pub snapshot_dir: Option<PathBuf>,
    /// With --operator: shortest and longest episode it records, seconds.
    #[arg(long, num_args = 2, value_names = ["MIN", "MAX"], default_values_t = [60.0, 180.0])]
    pub episode_s: Vec<f64>,
}

impl Default for SimArgs {
    fn default() -> Self {
        Self {
            rate_hz: 30.0,
            operator: false,
            operator_commands: false,
            seed: 0,
            duration_s: None,
            restore: None,
            snapshot_dir: None,
            episode_s: vec![60.0, 180.0],
        }
    }
}

impl SimArgs {
    /// Checks the flags before anything is opened.
    pub fn validate(&self) -> Result<(), NodeError> {
        taco_bus::node::check_rate_hz(self.rate_hz)?;
        taco_bus::node::check_duration_s(self.duration_s)?;
        if !matches!(self.episode_s.as_slice(), [lo, hi] if lo.is_finite() && *lo > 0.0 && lo <= hi && hi.is_finite())
        {
            return Err(NodeError::Flags(format!(
                "--episode-s {:?} must be two positive numbers, MIN ≤ MAX",
                self.episode_s
            )));
        }
        if self.operator && self.rate_hz != 30.0 {
            return Err(NodeError::Flags(
                "--operator samples the controller at 90 Hz, three per tick: it needs --rate-hz 30"
                    .into(),
            ));
        }
        Ok(())
    }
}

/// Why the node stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Robot(#[from] taco_robot::RunnerError),
    #[error(transparent)]
    Key(#[from] taco_proto::KeyError),
    #[error("cannot restore {path}: {source}")]
    RestoreRead {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot restore {path}: {source}")]
    RestoreDecode {
        path: PathBuf,
        #[source]
        source: taco_proto::DecodeError,
    },
    #[error("cannot restore {path}: {source}")]
    Restore {
        path: PathBuf,
        #[source]
        source: RestoreError,
    },
    #[error(transparent)]
    Image(#[from] ImageError),
    #[error("cannot create {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("invalid flags: {0}")]
    Flags(String),
    #[error("invalid flags: {0}")]
    Flag(#[from] taco_bus::node::FlagError),
}

/// What the node did, for its exit log and for tests.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NodeReport {
    pub ticks: u64,
    pub commands_accepted: u64,
    pub commands_rejected: u64,
    pub commands_clamped: u64,
    /// `robot/cmd` payloads that did not decode.
    pub commands_malformed: u64,
    pub vr_samples: u64,
    /// Ticks that started more than one period late (the machine could not keep up).
    pub late_ticks: u64,
    pub snapshots: Vec<PathBuf>,
    /// Tasks the operator set out to do (with `--operator`). A count, not a log: the node
    /// may run for days; the events themselves go to the log as they happen.
    pub operator_tasks_started: u64,
}

/// With `--operator` and `--duration-s`: the operator stops its episode this long before the end.
const WIND_DOWN_S: f64 = 1.5;

/// The play table behind the robot seam: the scene, its cameras and, with `--operator`, the
/// person at the headset.
struct SimDriver {
    scene: Scene,
    cams: Cameras,
    keys: Keys,
    outgoing: Vec<Outgoing>,
    operator: Option<Operator>,
    operator_commands: bool,
    /// The newest teleop status the operator saw, and when.
    teleop: Option<(TeleopState, Instant)>,
    last_calibration: Option<Instant>,
    vr_samples: u64,
    tasks_started: u64,
    /// With `--duration-s`: when the operator stops its episode, ahead of the robot.
    wind_down_at: Option<Instant>,
}

impl SimDriver {
    fn operate(&mut self, stamp_ns: u64, tick: bool, out: &mut Vec<Output>) {
        let Some(op) = self.operator.as_mut() else {
            return;
        };
        if self.wind_down_at.is_some_and(|t| Instant::now() >= t) {
            self.wind_down_at = None;
            tracing::info!(
                recording = op.is_recording(),
                "operator winding down before the sim stops"
            );
            op.wind_down();
        }
        let view = crate::operator_node::teleop_view(self.teleop);
        op.see_teleop(view);
        let sample = op.step(stamp_ns, &self.scene);
        out.push(Output {
            key: self.keys.vr_controller(),
            message: AnyMessage::VrControllerState(sample.vr),
        });
        self.vr_samples += 1;
        // Commands at the robot's rate, like teleop: the last sample before each tick. They
        // go through the bus even so, so that a collector sees them.
        if let (true, true, Some(cmd)) = (self.operator_commands, tick, sample.command) {
            out.push(Output {
                key: self.keys.robot_cmd(),
                message: AnyMessage::EeCommand(cmd),
            });
        }
        for e in sample.events {
            tracing::info!(event = ?e, "operator");
            if matches!(e, OperatorEvent::TaskStarted { .. }) {
                self.tasks_started += 1;
            }
        }
    }
}

impl RobotDriver for SimDriver {
    fn name(&self) -> &str {
        "sim"
    }

    fn substeps(&self) -> u32 {
        if self.operator.is_some() { 3 } else { 1 }
    }

    fn inputs(&self, keys: &Keys) -> Vec<String> {
        match (&self.operator, self.operator_commands) {
            (Some(_), false) => vec![keys.teleop_status()],
            _ => Vec::new(),
        }
    }

    fn input(&mut self, _key: &str, message: AnyMessage) {
        if let AnyMessage::TeleopStatus(s) = message {
            self.teleop = Some((s.state, Instant::now()));
        }
    }

    fn command(&mut self, command: &GuardedCommand, _resumed: bool) {
        self.scene.command_guarded(command);
    }

    fn substep(&mut self, stamp_ns: u64, out: &mut Vec<Output>) {
        self.operate(stamp_ns, false, out);
    }

    fn step(
        &mut self,
        stamp_ns: u64,
        dt_ns: u64,
        out: &mut Vec<Output>,
    ) -> Result<Option<RobotState>, DriverFault> {
        self.operate(stamp_ns, true, out);
        self.scene.step(dt_ns);
        let send_calibration = self
            .last_calibration
            .is_none_or(|t: Instant| t.elapsed() >= Duration::from_secs(1));
        if send_calibration {
            self.last_calibration = Some(Instant::now());
        }
        tick_outputs(
            &mut self.scene,
            &mut self.cams,
            now_ns(),
            send_calibration,
            &mut self.outgoing,
        );
        let mut state = None;
        for msg in self.outgoing.drain(..) {
            let key = match msg.key(&self.keys, &self.cams) {
                Ok(k) => k,
                Err(e) => {
                    tracing::warn!(error = %e, "sim output without a key");
                    continue;
                }
            };
            let message = match msg {
                Outgoing::State(m) => {
                    state = Some(m);
                    continue;
                }
                Outgoing::Scene(m) => AnyMessage::SceneState(m),
                Outgoing::Rgb { image, .. } | Outgoing::Depth { image, .. } => {
                    AnyMessage::RawImage(image)
                }
                Outgoing::Calibration { calibration, .. } => {
                    AnyMessage::CameraCalibration(calibration)
                }
                Outgoing::Extrinsics { transform, .. } => AnyMessage::FrameTransform(transform),
            };
            out.push(Output { key, message });
        }
        Ok(state)
    }

    fn health(&self) -> DriverHealth {
        DriverHealth::default()
    }
}

/// Runs the node until `shutdown` resolves or `--duration-s` passes.
pub async fn run(
    bus: &Bus,
    args: &SimArgs,
    shutdown: impl Future<Output = ()>,
) -> Result<NodeReport, NodeError> {
    args.validate()?;
    let scene = match &args.restore {
        Some(path) => restore(path)?,
        None => Scene::default(),
    };
    let keys = bus.keys().clone();
    let operator = args.operator.then(|| {
        let mut op = Operator::new(
            OperatorConfig {
                seed: args.seed,
                episode_s: (args.episode_s[0], args.episode_s[1]),
                ..OperatorConfig::default()
            },
            &scene,
        );
        // A person waits for the teleop service and calibrates again while it says
        // uncalibrated; with --operator-commands there is no teleop to wait for.
        if !args.operator_commands {
            op.watch_teleop();
        }
        op
    });
    let mut driver = SimDriver {
        scene,
        cams: Cameras::new(),
        keys: keys.clone(),
        outgoing: Vec::new(),
        operator,
        operator_commands: args.operator_commands,
        teleop: None,
        last_calibration: None,
        vr_samples: 0,
        tasks_started: 0,
        // The recording stops before the robot does, so that its last second has states.
        wind_down_at: args
            .duration_s
            .filter(|_| args.operator)
            .map(|d| Instant::now() + Duration::from_secs_f64((d - WIND_DOWN_S).max(0.0))),
    };
    tracing::info!(
        robot = keys.robot(),
        operator = args.operator,
        operator_commands = args.operator_commands,
        seed = args.seed,
        "sim starting"
    );
    let config = RunnerConfig {
        rate_hz: args.rate_hz,
        guard: driver.scene.robot().arm().limits().guard.clone(),
        duration_s: args.duration_s,
        ..RunnerConfig::default()
    };
    let run = taco_robot::run(bus, &mut driver, &config, shutdown).await?;
    let mut report = NodeReport {
        ticks: run.ticks,
        commands_accepted: run.counters.accepted,
        commands_rejected: run.counters.rejected(),
        commands_clamped: run.counters.clamped_workspace,
        commands_malformed: run.counters.malformed,
        vr_samples: driver.vr_samples,
        late_ticks: run.late_ticks,
        snapshots: Vec::new(),
        operator_tasks_started: driver.tasks_started,
    };
    if let Some(dir) = &args.snapshot_dir {
        report.snapshots = write_snapshots(&mut driver.cams, &driver.scene, dir)?;
    }
    Ok(report)
}

fn restore(path: &PathBuf) -> Result<Scene, NodeError> {
    use taco_proto::WireMessage as _;
    let bytes = std::fs::read(path).map_err(|source| NodeError::RestoreRead {
        path: path.clone(),
        source,
    })?;
    let state = SceneState::decode(&bytes).map_err(|source| NodeError::RestoreDecode {
        path: path.clone(),
        source,
    })?;
    Scene::restore(&state, ArmLimits::default()).map_err(|source| NodeError::Restore {
        path: path.clone(),
        source,
    })
}

/// Renders both cameras of `scene` and writes `<camera>_rgb.png` and `<camera>_depth.png`.
pub fn write_snapshots(
    cams: &mut Cameras,
    scene: &Scene,
    dir: &std::path::Path,
) -> Result<Vec<PathBuf>, NodeError> {
    std::fs::create_dir_all(dir).map_err(|source| NodeError::Io {
        path: dir.to_owned(),
        source,
    })?;
    cams.render(scene);
    let mut written = Vec::new();
    for (rig, frame) in cams.rigs().iter().zip(cams.frames()) {
        let rgb = dir.join(format!("{}_rgb.png", rig.name));
        let depth = dir.join(format!("{}_depth.png", rig.name));
        cameras::write_rgb_png(&rgb, frame)?;
        cameras::write_depth_png(&depth, frame)?;
        written.push(rgb);
        written.push(depth);
    }
    Ok(written)
}
