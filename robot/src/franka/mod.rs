//! The Franka FR3 / Panda driver on `franka-rs`'s target control.
//!
//! taco is never on the 1 kHz path: `franka-rs` runs the FCI loop on its own thread and
//! tracks the latest target (a seqlock slot) with its Cartesian impedance law, bounded by its
//! velocity, acceleration and jerk limits. This driver writes each guarded `robot/cmd` target
//! into that slot, reads the loop's latest robot state at the node's 30 Hz, drives the Franka
//! Hand on gripper-action edges from threads of its own (`hand`), and counts the loop's
//! cycles with an observer (an atomic add on the real-time thread, nothing else).
//!
//! Faults and recovery — the rule:
//! - The loop ends (a reflex such as `cartesian_reflex`, `communication_constraints_violation`,
//!   the deviation guard): the robot's own reason goes into `robot/status`, no state is
//!   published, and the driver waits. It recovers (`automatic_error_recovery`, a new target
//!   control anchored where the arm is) on the next *engage* — the first command after the
//!   command stream went idle or stale — never silently in the middle of a motion.
//! - The robot disappears (network error, no new state for 250 ms): reported within a
//!   second; the driver reconnects in the background every second until the robot is back,
//!   then holds where the arm is until the next engage.
//! - After any (re)connection the driver is *unarmed*: it publishes state but takes targets
//!   only from the next engage, so a stream that was running before the loss cannot yank the
//!   arm toward a stale target.

mod hand;

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use franka::{
    CartesianTargetControl, Frame, FrankaError, Model, OtgLimits, RealtimeConfig, Robot,
    TargetControlOptions,
};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion};
use taco_proto::{ControlLoopFigures, Pose, RobotState};

use crate::driver::{DriverFault, DriverHealth, Output, RobotDriver};
use crate::guard::GuardedCommand;
use hand::Hand;

/// No new robot state for this long while the loop runs: the robot is gone.
const STATE_STALE_AFTER: Duration = Duration::from_millis(250);
/// The crate's guard on the distance from the pose the target control started at, m: beyond
/// the diagonal of any table-top workspace.
const MAX_DEVIATION_M: f64 = 1.5;
/// Between reconnection attempts.
const RECONNECT_EVERY: Duration = Duration::from_secs(1);

/// `--realtime`: whether the 1 kHz thread must run with real-time priority.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Realtime {
    /// Require a real-time kernel and SCHED_FIFO (a real robot).
    Enforce,
    /// Run without (franka-sim, exploratory work): the loop may miss cycles.
    Ignore,
}

/// Flags of `taco robot franka` (the bus flags come separately).
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct FrankaArgs {
    /// The robot's FCI address (the control box's IP, or 127.0.0.1 for franka-sim).
    #[arg(long)]
    pub ip: String,
    /// Drive the Franka Hand too (gripper server on the same address).
    #[arg(long)]
    pub hand: bool,
    #[arg(long, value_enum, default_value_t = Realtime::Enforce)]
    pub realtime: Realtime,
    /// Robot state rate published on the bus, Hz.
    #[arg(long, default_value_t = 30.0)]
    pub rate_hz: f64,
    /// No command for this long → hold the last target, ms.
    #[arg(long, default_value_t = 200.0)]
    pub stale_ms: f64,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    pub duration_s: Option<f64>,
}

/// What a connection attempt brings back.
struct Connected {
    robot: Arc<Robot>,
    /// The kinematics the target control tracks with: the published TCP pose is this model's
    /// end effector at the measured joints, the frame targets are taken in.
    model: Model,
    control: CartesianTargetControl,
    cycles: Arc<AtomicU64>,
    hand: Option<Hand>,
}

enum Link {
    /// An attempt runs on its own thread (connecting can block for seconds).
    Connecting(JoinHandle<Result<Connected, String>>),
    /// The last attempt failed; the next starts at this instant.
    Waiting(Instant),
    Up(Box<Connected>),
    /// The loop ended with the robot still there (a reflex): recovery waits for an engage.
    Stopped(Arc<Robot>, Option<Hand>),
}

/// The driver.
pub struct FrankaDriver {
    ip: String,
    realtime: RealtimeConfig,
    with_hand: bool,
    link: Link,
    armed: bool,
    gripper_action: i8,
    fault: Option<String>,
    last_error: Option<String>,
    /// The robot's clock at the newest state, and when it was seen.
    last_robot_time: Option<(f64, Instant)>,
    loop_window: Option<(u64, Instant)>,
    loop_figures: Option<ControlLoopFigures>,
}

impl std::fmt::Debug for FrankaDriver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrankaDriver")
            .field("ip", &self.ip)
            .field("armed", &self.armed)
            .field("fault", &self.fault)
            .finish_non_exhaustive()
    }
}

fn describe(e: &FrankaError) -> String {
    match e {
        FrankaError::Control(c) => format!("control: {c}"),
        FrankaError::Network(m) => format!("network: {m}"),
        other => other.to_string(),
    }
}

/// Connects (or, given `robot`, recovers it first) and starts the target control.
fn attempt(
    ip: &str,
    realtime: RealtimeConfig,
    with_hand: bool,
    robot: Option<Arc<Robot>>,
    hand: Option<Hand>,
) -> Result<Connected, String> {
    // The hand first: `Robot::new` raises the calling thread to SCHED_FIFO (as root, even
    // with `RealtimeConfig::Ignore`), and threads spawned after it would inherit that.
    let hand = match (hand, with_hand) {
        (Some(h), _) => Some(h),
        (None, true) => Some(Hand::connect(ip).map_err(|e| format!("hand: {}", describe(&e)))?),
        (None, false) => None,
    };
    let robot = match robot {
        Some(r) => r,
        None => Arc::new(Robot::new(ip, realtime).map_err(|e| describe(&e))?),
    };
    robot
        .automatic_error_recovery()
        .map_err(|e| format!("error recovery: {}", describe(&e)))?;
    let model = robot
        .load_model()
        .map_err(|e| format!("robot model: {}", describe(&e)))?;
    let cycles = Arc::new(AtomicU64::new(0));
    let counter = Arc::clone(&cycles);
    let control = robot
        .start_cartesian_target_control(target_options(move || {
            counter.fetch_add(1, Ordering::Relaxed);
        }))
        .map_err(|e| format!("target control: {}", describe(&e)))?;
    report_frame_disagreement(&model, &control.state());
    Ok(Connected {
        robot,
        model,
        control,
        cycles,
        hand,
    })
}

/// The target control's settings: teleop-speed limits (the crate's defaults, 0.3 m/s and
/// 0.5 rad/s, lag a person's hand) and deviation guards wide enough for a whole teleop
/// session. `on_cycle` runs on the 1 kHz thread.
fn target_options(on_cycle: impl Fn() + Send + 'static) -> TargetControlOptions {
    let mut options = TargetControlOptions::default()
        .with_limits(OtgLimits {
            max_velocity: 0.5,
            max_acceleration: 1.5,
            max_jerk: 20.0,
        })
        .with_rotation_limits(OtgLimits {
            max_velocity: 1.0,
            max_acceleration: 2.0,
            max_jerk: 20.0,
        })
        // The crate's deviation guard bounds how far the arm may get from where the target
        // control started (0.3 m, 0.5 rad by default): a teleop session roams the whole
        // workspace, which the command guard already bounds, so the guard here only catches
        // an arm far outside any workspace.
        .with_max_deviation(MAX_DEVIATION_M)
        .with_max_angular_deviation(std::f64::consts::PI);
    options.observer = Some(Box::new(move |_, _| on_cycle()));
    options
}

/// libfranka's `O_T_EE` is the flange pose times `F_T_EE`, which is what the model gives for
/// the measured joints; a robot (or simulator) whose `O_T_EE` disagrees is logged once, since
/// commands are taken in the model's frame. (franka-sim 1.1.7 reports `O_T_EE` at link 7,
/// 0.107 m short of the flange.)
fn report_frame_disagreement(model: &Model, state: &franka::RobotState) {
    let reported = pose_from_column_major(&state.O_T_EE).pos_m;
    let modelled = pose_from_column_major(&model.pose(Frame::EndEffector, state)).pos_m;
    let gap_m = (0..3)
        .map(|i| (reported[i] - modelled[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    if gap_m > 1e-3 {
        tracing::warn!(
            gap_mm = gap_m * 1e3,
            ?reported,
            ?modelled,
            "the robot's O_T_EE disagrees with its model's end effector; taco publishes and \
             commands the model's frame, as the target control tracks it"
        );
    }
}

/// `O_T_EE` (column-major 4×4) as a pose.
pub fn pose_from_column_major(m: &[f64; 16]) -> Pose {
    let r = Matrix3::new(m[0], m[4], m[8], m[1], m[5], m[9], m[2], m[6], m[10]);
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r));
    Pose {
        pos_m: [m[12], m[13], m[14]],
        quat_xyzw: [q.i, q.j, q.k, q.w],
    }
}

impl FrankaDriver {
    /// A driver that starts connecting to `args.ip` at once (in the background).
    pub fn new(args: &FrankaArgs) -> Self {
        let realtime = match args.realtime {
            Realtime::Enforce => RealtimeConfig::Enforce,
            Realtime::Ignore => RealtimeConfig::Ignore,
        };
        let mut d = Self {
            ip: args.ip.clone(),
            realtime,
            with_hand: args.hand,
            link: Link::Waiting(Instant::now()),
            armed: false,
            gripper_action: -1,
            fault: None,
            last_error: None,
            last_robot_time: None,
            loop_window: None,
            loop_figures: None,
        };
        d.start_attempt(None, None);
        d
    }

    fn start_attempt(&mut self, robot: Option<Arc<Robot>>, hand: Option<Hand>) {
        let (ip, realtime, with_hand) = (self.ip.clone(), self.realtime, self.with_hand);
        let spawned = std::thread::Builder::new()
            .name("franka-connect".into())
            .spawn(move || attempt(&ip, realtime, with_hand, robot, hand));
        self.link = match spawned {
            Ok(h) => Link::Connecting(h),
            Err(e) => {
                self.last_error = Some(format!("cannot start a connection thread: {e}"));
                Link::Waiting(Instant::now() + RECONNECT_EVERY)
            }
        };
    }

    /// Moves the link along: finished attempts, due retries.
    fn poll_link(&mut self) {
        let link = std::mem::replace(&mut self.link, Link::Waiting(Instant::now()));
        self.link = match link {
            Link::Connecting(h) if h.is_finished() => match h.join() {
                Ok(Ok(c)) => {
                    tracing::info!(ip = %self.ip, "franka connected; target control running");
                    self.fault = None;
                    self.armed = false;
                    self.last_robot_time = None;
                    self.loop_window = None;
                    Link::Up(Box::new(c))
                }
                Ok(Err(e)) => {
                    tracing::warn!(ip = %self.ip, error = %e, "franka connection failed; retrying");
                    self.fault = Some(e.clone());
                    self.last_error = Some(e);
                    Link::Waiting(Instant::now() + RECONNECT_EVERY)
                }
                Err(_) => {
                    self.last_error = Some("the connection thread panicked".into());
                    Link::Waiting(Instant::now() + RECONNECT_EVERY)
                }
            },
            Link::Waiting(at) if Instant::now() >= at => {
                self.start_attempt(None, None);
                return;
            }
            other => other,
        };
    }

    /// The loop ended or the robot went silent: record why and decide how to come back.
    fn lose(&mut self, reason: String, gone: bool) {
        tracing::error!(ip = %self.ip, reason = %reason, gone, "franka fault");
        self.fault = Some(reason.clone());
        self.last_error = Some(reason);
        self.armed = false;
        self.loop_figures = None;
        let link = std::mem::replace(&mut self.link, Link::Waiting(Instant::now()));
        if let Link::Up(c) = link {
            let Connected {
                robot,
                control,
                hand,
                ..
            } = *c;
            if control.is_running() {
                // Still waiting on a robot that is gone: stopping joins the loop thread, which
                // ends only at the crate's UDP timeout (~1 s). Not on the node's tick.
                drop_elsewhere(StopOnDrop(Some(control)));
            } else if let Err(e) = control.stop() {
                // The loop's own result carries the robot's reason.
                let why = describe(&e);
                self.fault = Some(why.clone());
                self.last_error = Some(why);
            }
            self.link = if gone {
                // The hand's reader blocks on the gripper's UDP until its timeout: joining
                // it (its Drop) must not hold up the tick either.
                if let Some(h) = hand {
                    drop_elsewhere(h);
                }
                Link::Waiting(Instant::now() + RECONNECT_EVERY)
            } else {
                Link::Stopped(robot, hand)
            };
        }
    }
}

/// Ends a control loop when dropped, logging the loop's result.
struct StopOnDrop(Option<CartesianTargetControl>);

impl Drop for StopOnDrop {
    fn drop(&mut self) {
        if let Some(Err(e)) = self.0.take().map(CartesianTargetControl::stop) {
            tracing::warn!(reason = %describe(&e), "franka control loop ended");
        }
    }
}

/// Drops `value` on a thread of its own: for handles whose drop joins a thread blocked on a
/// robot that is gone.
fn drop_elsewhere<T: Send + 'static>(value: T) {
    if let Err(e) = std::thread::Builder::new()
        .name("franka-drop".into())
        .spawn(move || drop(value))
    {
        tracing::warn!(error = %e, "cannot start a thread to release a robot handle");
    }
}

impl RobotDriver for FrankaDriver {
    fn name(&self) -> &str {
        "franka"
    }

    fn command(&mut self, command: &GuardedCommand, resumed: bool) {
        if resumed {
            if let Link::Stopped(..) = self.link
                && let Link::Stopped(robot, hand) =
                    std::mem::replace(&mut self.link, Link::Waiting(Instant::now()))
            {
                tracing::info!(ip = %self.ip, "engage after a fault: recovering");
                self.start_attempt(Some(robot), hand);
                return;
            }
            if matches!(self.link, Link::Up(_)) && !self.armed {
                tracing::info!(ip = %self.ip, "engaged: following targets");
                self.armed = true;
            }
        }
        let Link::Up(c) = &self.link else {
            return;
        };
        if !self.armed {
            return;
        }
        let p = &command.base_from_tcp;
        if let Err(e) = c.control.set_target(p.pos_m, p.quat_xyzw) {
            self.last_error = Some(format!("set target: {}", describe(&e)));
        }
        if command.gripper_action != self.gripper_action {
            self.gripper_action = command.gripper_action;
            if let Some(h) = &c.hand {
                h.request(command.gripper_action);
            }
        }
    }

    fn step(
        &mut self,
        stamp_ns: u64,
        _dt_ns: u64,
        _out: &mut Vec<Output>,
    ) -> Result<Option<RobotState>, DriverFault> {
        self.poll_link();
        let (state, tcp, cycles, width) = match &self.link {
            Link::Up(c) => {
                if !c.control.is_running() {
                    self.lose("the control loop ended".into(), false);
                    return Err(DriverFault(self.fault.clone().unwrap_or_default()));
                }
                let width = c.hand.as_ref().and_then(Hand::width_m);
                if let Some(e) = c.hand.as_ref().and_then(Hand::error) {
                    self.last_error = Some(e);
                }
                let state = c.control.state();
                let tcp = pose_from_column_major(&c.model.pose(Frame::EndEffector, &state));
                (state, tcp, c.cycles.load(Ordering::Relaxed), width)
            }
            _ => {
                return match &self.fault {
                    Some(f) => Err(DriverFault(f.clone())),
                    None => Ok(None),
                };
            }
        };
        let robot_time_s = state.time.as_secs_f64();
        let now = Instant::now();
        match self.last_robot_time {
            Some((t, seen)) if t == robot_time_s => {
                if now.duration_since(seen) > STATE_STALE_AFTER {
                    let ms = now.duration_since(seen).as_millis();
                    self.lose(format!("no state from the robot for {ms} ms"), true);
                    return Err(DriverFault(self.fault.clone().unwrap_or_default()));
                }
                // Nothing new since the last tick: publish nothing as fresh.
                return Ok(None);
            }
            _ => self.last_robot_time = Some((robot_time_s, now)),
        }
        match self.loop_window {
            Some((c0, t0)) if now.duration_since(t0) >= Duration::from_millis(500) => {
                let dt = now.duration_since(t0).as_secs_f64();
                self.loop_figures = Some(ControlLoopFigures {
                    rate_hz: cycles.saturating_sub(c0) as f64 / dt,
                    command_success_rate: Some(state.control_command_success_rate.clamp(0.0, 1.0)),
                    cycles,
                });
                self.loop_window = Some((cycles, now));
            }
            None => self.loop_window = Some((cycles, now)),
            _ => {}
        }
        Ok(Some(RobotState {
            stamp_ns,
            seq: cycles,
            base_from_tcp: tcp,
            gripper_width_m: width.unwrap_or(0.0).clamp(0.0, 1.0),
            joint_positions_rad: state.q,
            gripper_action: self.gripper_action,
        }))
    }

    fn health(&self) -> DriverHealth {
        DriverHealth {
            connecting: matches!(self.link, Link::Connecting(_) | Link::Waiting(_))
                && self.fault.is_none(),
            fault: self.fault.clone(),
            last_error: self.last_error.clone(),
            control_loop: self.loop_figures.clone(),
        }
    }
}

/// `taco robot franka`: the driver behind the robot node runner until `shutdown` or
/// `--duration-s`.
pub async fn run(
    bus: &taco_bus::Bus,
    args: &FrankaArgs,
    shutdown: impl Future<Output = ()>,
) -> Result<crate::RunReport, crate::RunnerError> {
    let config = crate::RunnerConfig {
        rate_hz: args.rate_hz,
        stale_after_ms: args.stale_ms,
        duration_s: args.duration_s,
        ..crate::RunnerConfig::default()
    };
    // Flags first: nothing connects to a robot on flags that cannot run.
    taco_bus::node::check_rate_hz(config.rate_hz)?;
    let mut driver = FrankaDriver::new(args);
    crate::run(bus, &mut driver, &config, shutdown).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn o_t_ee_becomes_a_pose() {
        // 180° about x (TCP pointing down), at (0.3, 0.1, 0.5): column-major.
        let m = [
            1.0, 0.0, 0.0, 0.0, //
            0.0, -1.0, 0.0, 0.0, //
            0.0, 0.0, -1.0, 0.0, //
            0.3, 0.1, 0.5, 1.0,
        ];
        let p = pose_from_column_major(&m);
        assert_eq!(p.pos_m, [0.3, 0.1, 0.5]);
        assert!(
            (p.quat_xyzw[0].abs() - 1.0).abs() < 1e-9,
            "{:?}",
            p.quat_xyzw
        );
    }
}
