//! `taco/<robot>/sim/scene`: the simulator's complete state. Restoring a `SceneState` and
//! rendering gives the same pixels, which evaluation needs to reset to recorded states and to
//! render goal images.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::error::Invalid;
use crate::robot::Pose;
use crate::validate::{Validate, finite, gripper_action, in_range, short_text};
use crate::wire::serde_message;

/// A movable object (block, container) in the robot base frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ObjectState {
    pub name: String,
    pub base_from_object: Pose,
}

/// A one-degree-of-freedom articulation (drawer, sliding door, button), metres or radians.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct JointState {
    pub name: String,
    pub position: f64,
}

/// A light (LED) and whether it is on.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct LightState {
    pub name: String,
    pub on: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SceneState {
    pub stamp_ns: u64,
    pub seq: u64,
    /// Simulated clock, ns since the start of the simulation.
    pub sim_time_ns: u64,
    /// End-effector pose in the robot base frame.
    pub base_from_tcp: Pose,
    pub gripper_width_m: f64,
    /// The gripper action in force (+1 close, −1 open): restoring needs it to keep a grasp.
    pub gripper_action: i8,
    /// Joint angles of the arm, radians.
    pub arm_joints_rad: Vec<f64>,
    pub objects: Vec<ObjectState>,
    pub joints: Vec<JointState>,
    pub lights: Vec<LightState>,
    /// Name of the object or handle in the gripper, if any.
    pub grasped: Option<String>,
}

impl Validate for SceneState {
    fn validate(&self) -> Result<(), Invalid> {
        self.base_from_tcp
            .validate()
            .map_err(|e| e.within("base_from_tcp"))?;
        in_range("gripper_width_m", self.gripper_width_m, 0.0, 1.0)?;
        gripper_action("gripper_action", self.gripper_action)?;
        finite("arm_joints_rad", &self.arm_joints_rad)?;
        for (i, o) in self.objects.iter().enumerate() {
            short_text("objects.name", &o.name, 128)?;
            o.base_from_object
                .validate()
                .map_err(|e| e.within(&format!("objects[{i}]")))?;
        }
        for (i, j) in self.joints.iter().enumerate() {
            short_text("joints.name", &j.name, 128)?;
            finite(&format!("joints[{i}].position"), &[j.position])?;
        }
        for l in &self.lights {
            short_text("lights.name", &l.name, 128)?;
        }
        Ok(())
    }
}
serde_message!(SceneState, "taco.SceneState", Json, State, 1 << 20);
