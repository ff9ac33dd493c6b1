//! Robot side of the wire: commands to the arm (`robot/cmd`) and its measured state
//! (`robot/state`). Frames follow DESIGN.md §5: robot base frame, metres, z up, x forward.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::error::Invalid;
use crate::validate::{Validate, finite, gripper_action, in_range};
use crate::wire::serde_message;

/// A rigid transform `parent_from_child`: the child's origin and orientation in the parent frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Pose {
    /// Position of the child origin in the parent frame, metres.
    pub pos_m: [f64; 3],
    /// Orientation as a quaternion (x, y, z, w). Unit norm is expected; consumers decide how
    /// strict to be (the safety filter refuses non-unit input).
    pub quat_xyzw: [f64; 4],
}

impl Pose {
    pub const IDENTITY: Pose = Pose {
        pos_m: [0.0; 3],
        quat_xyzw: [0.0, 0.0, 0.0, 1.0],
    };

    /// Euclidean norm of the quaternion.
    pub fn quat_norm(&self) -> f64 {
        self.quat_xyzw.iter().map(|q| q * q).sum::<f64>().sqrt()
    }
}

impl Validate for Pose {
    fn validate(&self) -> Result<(), Invalid> {
        finite("pos_m", &self.pos_m)?;
        finite("quat_xyzw", &self.quat_xyzw)?;
        if self.quat_norm() < 1e-6 {
            return Err(Invalid::new("quat_xyzw", "is the zero quaternion"));
        }
        Ok(())
    }
}

/// Who produced a command: the collector records it and the sim counts it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum CommandSource {
    Teleop,
    Policy,
    Script,
}

/// `taco/<robot>/robot/cmd`: an absolute end-effector target in the robot base frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EeCommand {
    /// Producer clock, ns since the Unix epoch.
    pub stamp_ns: u64,
    /// Per-producer sequence number.
    pub seq: u64,
    /// Target TCP pose in the robot base frame.
    pub base_from_tcp: Pose,
    /// +1 close, −1 open.
    pub gripper_action: i8,
    pub source: CommandSource,
}

impl Validate for EeCommand {
    fn validate(&self) -> Result<(), Invalid> {
        self.base_from_tcp
            .validate()
            .map_err(|e| e.within("base_from_tcp"))?;
        gripper_action("gripper_action", self.gripper_action)
    }
}
serde_message!(EeCommand, "taco.EeCommand", Json, Control, 16 * 1024);

/// Number of arm joints in `robot_obs` (a Panda-like 7-DoF arm).
pub const ARM_JOINTS: usize = 7;

/// `taco/<robot>/robot/state`: what the robot measured, at the robot's rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RobotState {
    pub stamp_ns: u64,
    pub seq: u64,
    /// Measured TCP pose in the robot base frame.
    pub base_from_tcp: Pose,
    /// Opening between the fingers, metres.
    pub gripper_width_m: f64,
    /// Arm joint angles, radians.
    pub joint_positions_rad: [f64; ARM_JOINTS],
    /// The gripper action in force (+1 close, −1 open).
    pub gripper_action: i8,
}

impl Validate for RobotState {
    fn validate(&self) -> Result<(), Invalid> {
        self.base_from_tcp
            .validate()
            .map_err(|e| e.within("base_from_tcp"))?;
        in_range("gripper_width_m", self.gripper_width_m, 0.0, 1.0)?;
        finite("joint_positions_rad", &self.joint_positions_rad)?;
        gripper_action("gripper_action", self.gripper_action)
    }
}
serde_message!(RobotState, "taco.RobotState", Json, State, 16 * 1024);

/// What a robot node is doing, for `RobotStatus`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum RobotMode {
    /// Reaching the robot (a driver before its first state, or reconnecting after a loss).
    Connecting,
    /// Up and holding where it is: no command has arrived yet.
    Idle,
    /// Tracking fresh commands.
    Following,
    /// Commands stopped for longer than the stale limit: holding the last target.
    Holding,
    /// The robot refused or lost control (a reflex, a communication error, gone): the
    /// reason is in `last_error`; no state is published as fresh while in this mode.
    Fault,
}

/// How the commands of `robot/cmd` fared at the robot node since it started.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct RobotCommandCounters {
    /// Commands taken as the new target (clamped ones included).
    pub accepted: u64,
    /// Refused: a non-finite value in the pose.
    pub rejected_non_finite: u64,
    /// Refused: a quaternion whose norm is not 1 within the node's tolerance.
    pub rejected_quaternion: u64,
    /// Refused: a gripper action other than +1 or −1.
    pub rejected_gripper: u64,
    /// Accepted after pulling the position back inside the workspace.
    pub clamped_workspace: u64,
    /// Payloads on `robot/cmd` that did not decode.
    pub malformed: u64,
    /// Times the command stream went stale and the node started holding its last target.
    pub stale_holds: u64,
}

impl RobotCommandCounters {
    /// Every refused command, whatever the reason.
    pub fn rejected(&self) -> u64 {
        self.rejected_non_finite + self.rejected_quaternion + self.rejected_gripper
    }
}

/// The low-level control loop under a driver (the Franka's 1 kHz FCI loop), where it has one.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ControlLoopFigures {
    /// Loop rate achieved over the last status period, Hz.
    pub rate_hz: f64,
    /// Share of the loop's commands the robot received in time (the FCI's
    /// `control_command_success_rate`; 1 = none lost), when the robot reports it.
    pub command_success_rate: Option<f64>,
    /// Cycles of the loop since the driver started.
    pub cycles: u64,
}

/// `taco/<robot>/robot/status`: the robot node's health, 10 Hz and on every mode change.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RobotStatus {
    pub stamp_ns: u64,
    pub seq: u64,
    /// Which driver runs the robot (`sim`, `franka`, …).
    pub driver: String,
    pub mode: RobotMode,
    /// The most recent error the driver or the robot reported, with the robot's own reason.
    pub last_error: Option<String>,
    pub counters: RobotCommandCounters,
    /// The workspace commands are clamped to: an axis-aligned box in the base frame, metres.
    pub workspace_min_m: [f64; 3],
    pub workspace_max_m: [f64; 3],
    /// `robot/state` messages published per second over the last status period.
    pub state_rate_hz: f64,
    /// Ticks of the node's loop that started more than one period late.
    pub late_ticks: u64,
    /// Age of the newest accepted command, ms; `None` before the first.
    pub command_age_ms: Option<f64>,
    /// The driver's control loop, where it has one of its own.
    pub control_loop: Option<ControlLoopFigures>,
}

impl Validate for RobotStatus {
    fn validate(&self) -> Result<(), Invalid> {
        crate::validate::short_text("driver", &self.driver, 256)?;
        if let Some(e) = &self.last_error {
            crate::validate::short_text("last_error", e, 4096)?;
        }
        finite("workspace_min_m", &self.workspace_min_m)?;
        finite("workspace_max_m", &self.workspace_max_m)?;
        in_range("state_rate_hz", self.state_rate_hz, 0.0, 1e6)?;
        if let Some(age) = self.command_age_ms {
            in_range("command_age_ms", age, 0.0, f64::MAX)?;
        }
        if let Some(l) = &self.control_loop {
            in_range("control_loop.rate_hz", l.rate_hz, 0.0, 1e7)?;
            if let Some(r) = l.command_success_rate {
                in_range("control_loop.command_success_rate", r, 0.0, 1.0)?;
            }
        }
        Ok(())
    }
}
serde_message!(RobotStatus, "taco.RobotStatus", Json, Status, 64 * 1024);
