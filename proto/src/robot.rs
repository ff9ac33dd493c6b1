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
