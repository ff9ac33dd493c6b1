//! `taco sim`: the simulator as a Zenoh node on the wall clock.
//!
//! Every tick (30 Hz by default) it applies the `robot/cmd` samples that arrived, steps the
//! scene by one tick of simulated time, renders both cameras and publishes `robot/state`,
//! `camera/<name>/{rgb,depth}`, `sim/scene`, and once a second each camera's `calibration` and
//! `extrinsics`. With `--operator` the scripted operator publishes `vr/controller` at 90 Hz;
//! with `--operator-commands` it also sends its targets on `robot/cmd` (for runs without the
//! teleop service). Commands go through the bus even then, so a collector sees them.
//!
//! Bad input never stops the node: undecodable payloads are counted by the subscription,
//! commands with non-finite values, non-unit quaternions or bad gripper actions are rejected
//! and counted, targets outside the workspace are clamped and counted.

use std::future::Future;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use taco_bus::{Bus, BusError, Delivery, Publisher};
use taco_proto::{
    CameraCalibration, EeCommand, FrameTransform, RawImage, RobotState, SceneState,
    VrControllerState, now_ns,
};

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
    /// Stop after this many seconds of wall time (default: until Ctrl-C).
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
        taco_bus::node::check_rate_hz(self.rate_hz).map_err(NodeError::Flags)?;
        taco_bus::node::check_duration_s(self.duration_s).map_err(NodeError::Flags)?;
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
    Key(#[from] taco_proto::KeyError),
    #[error("cannot restore {path}: {reason}")]
    Restore { path: PathBuf, reason: String },
    #[error(transparent)]
    Image(#[from] ImageError),
    #[error("cannot create {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("invalid flags: {0}")]
    Flags(String),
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

struct CameraPubs {
    rgb: Publisher<RawImage>,
    depth: Publisher<RawImage>,
    calibration: Publisher<CameraCalibration>,
    extrinsics: Publisher<FrameTransform>,
}

/// Runs the node until `shutdown` resolves or `--duration-s` passes.
pub async fn run(
    bus: &Bus,
    args: &SimArgs,
    shutdown: impl Future<Output = ()>,
) -> Result<NodeReport, NodeError> {
    args.validate()?;
    let mut scene = match &args.restore {
        Some(path) => restore(path)?,
        None => Scene::default(),
    };
    let keys = bus.keys().clone();
    let mut commands = bus
        .subscriber::<EeCommand>(&keys.robot_cmd(), Delivery::Queue(256))
        .await?;
    let state_pub = bus.publisher::<RobotState>(&keys.robot_state()).await?;
    let scene_pub = bus.publisher::<SceneState>(&keys.sim_scene()).await?;
    let mut cams = Cameras::new();
    let mut camera_pubs = Vec::new();
    for rig in cams.rigs() {
        camera_pubs.push(CameraPubs {
            rgb: bus.publisher(&keys.camera_rgb(rig.name)?).await?,
            depth: bus.publisher(&keys.camera_depth(rig.name)?).await?,
            calibration: bus.publisher(&keys.camera_calibration(rig.name)?).await?,
            extrinsics: bus.publisher(&keys.camera_extrinsics(rig.name)?).await?,
        });
    }
    let mut operator = args.operator.then(|| {
        Operator::new(
            OperatorConfig {
                seed: args.seed,
                episode_s: (args.episode_s[0], args.episode_s[1]),
                ..OperatorConfig::default()
            },
            &scene,
        )
    });
    let vr_pub = match operator {
        Some(_) => Some(
            bus.publisher::<VrControllerState>(&keys.vr_controller())
                .await?,
        ),
        None => None,
    };
    let cmd_pub = match args.operator_commands {
        true => Some(bus.publisher::<EeCommand>(&keys.robot_cmd()).await?),
        false => None,
    };
    let _alive = bus.alive("sim", keys.robot()).await?;

    let tick_ns = (1e9 / args.rate_hz).round() as u64;
    let substeps: u64 = if operator.is_some() { 3 } else { 1 };
    let period = Duration::from_nanos(tick_ns / substeps);
    let mut interval = tokio::time::interval(period);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    tracing::info!(
        robot = keys.robot(),
        rate_hz = args.rate_hz,
        operator = args.operator,
        operator_commands = args.operator_commands,
        seed = args.seed,
        "sim running"
    );

    let mut report = NodeReport::default();
    let mut outgoing = Vec::new();
    let mut substep: u64 = 0;
    let mut last_calibration: Option<Instant> = None;
    let mut last_log = Instant::now();
    let mut expected = Instant::now();
    let mut late = false;
    let stop = taco_bus::node::until(shutdown, args.duration_s);
    tokio::pin!(stop);
    loop {
        tokio::select! {
            () = &mut stop => break,
            at = interval.tick() => {
                // Skipped grid points mean the loop fell behind; counted once per physics tick.
                late |= at.into_std() > expected + period;
                expected = at.into_std() + period;
            }
        }
        if let Some(op) = operator.as_mut() {
            let sample = op.step(now_ns(), &scene);
            if let Some(p) = &vr_pub {
                p.put(&sample.vr).await?;
                report.vr_samples += 1;
            }
            // Commands at the robot's rate, like teleop: the last sample before each tick.
            let last_before_tick = (substep + 1).is_multiple_of(substeps);
            if let (Some(p), Some(cmd), true) = (&cmd_pub, &sample.command, last_before_tick) {
                p.put(cmd).await?;
            }
            for e in sample.events {
                tracing::info!(event = ?e, "operator");
                if matches!(e, OperatorEvent::TaskStarted { .. }) {
                    report.operator_tasks_started += 1;
                }
            }
        }
        substep += 1;
        if !substep.is_multiple_of(substeps) {
            continue;
        }
        if std::mem::take(&mut late) {
            report.late_ticks += 1;
        }

        while let Some(received) = commands.try_recv() {
            if let Err(e) = scene.command(&received.msg) {
                tracing::warn!(seq = received.msg.seq, error = %e, "rejected robot/cmd");
            }
        }
        scene.step(tick_ns);
        let send_calibration =
            last_calibration.is_none_or(|t: Instant| t.elapsed() >= Duration::from_secs(1));
        if send_calibration {
            last_calibration = Some(Instant::now());
        }
        tick_outputs(
            &mut scene,
            &mut cams,
            now_ns(),
            send_calibration,
            &mut outgoing,
        );
        for msg in &outgoing {
            match msg {
                Outgoing::State(m) => state_pub.put(m).await?,
                Outgoing::Scene(m) => scene_pub.put(m).await?,
                Outgoing::Rgb { camera, image } => camera_pubs[*camera].rgb.put(image).await?,
                Outgoing::Depth { camera, image } => camera_pubs[*camera].depth.put(image).await?,
                Outgoing::Calibration {
                    camera,
                    calibration,
                } => camera_pubs[*camera].calibration.put(calibration).await?,
                Outgoing::Extrinsics { camera, transform } => {
                    camera_pubs[*camera].extrinsics.put(transform).await?;
                }
            }
        }
        report.ticks += 1;
        if last_log.elapsed() >= Duration::from_secs(10) {
            last_log = Instant::now();
            let c = scene.robot().arm().counters();
            tracing::info!(
                ticks = report.ticks,
                accepted = c.accepted,
                rejected = c.rejected,
                clamped = c.clamped,
                malformed = commands.stats().malformed,
                late_ticks = report.late_ticks,
                "sim status"
            );
        }
    }

    let c = scene.robot().arm().counters();
    report.commands_accepted = c.accepted;
    report.commands_rejected = c.rejected;
    report.commands_clamped = c.clamped;
    report.commands_malformed = commands.stats().malformed;
    if let Some(dir) = &args.snapshot_dir {
        report.snapshots = write_snapshots(&mut cams, &scene, dir)?;
    }
    tracing::info!(
        ticks = report.ticks,
        accepted = report.commands_accepted,
        rejected = report.commands_rejected,
        clamped = report.commands_clamped,
        malformed = report.commands_malformed,
        late_ticks = report.late_ticks,
        "sim stopped"
    );
    Ok(report)
}

fn restore(path: &PathBuf) -> Result<Scene, NodeError> {
    use taco_proto::WireMessage as _;
    let err = |reason: String| NodeError::Restore {
        path: path.clone(),
        reason,
    };
    let bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
    let state = SceneState::decode(&bytes).map_err(|e| err(e.to_string()))?;
    Scene::restore(&state, ArmLimits::default()).map_err(|e: RestoreError| err(e.to_string()))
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
