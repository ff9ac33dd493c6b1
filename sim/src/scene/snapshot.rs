//! The scene as `sim/scene`: [`Scene::snapshot`] writes the complete state and
//! [`Scene::restore`] reads it back exactly (a restored robot starts at rest), refusing a
//! state that is malformed, incomplete or outside the joints' travel.

use nalgebra::{UnitQuaternion, Vector3};
use taco_proto::{JointState, LightState, ObjectState, Pose, SceneState};

use super::{Block, Grasp, RestoreError, Scene};
use crate::arm::{ArmLimits, isometry, to_pose};
use crate::ik;
use crate::layout as l;
use crate::robot::SimRobot;

impl Scene {
    /// The complete state, for `sim/scene`.
    pub fn snapshot(&mut self, stamp_ns: u64) -> SceneState {
        self.seq += 1;
        let arm = self.robot.arm();
        let mut objects: Vec<ObjectState> = self
            .blocks
            .iter()
            .zip(l::BLOCKS)
            .map(|(b, name)| ObjectState {
                name: name.into(),
                base_from_object: to_pose(&b.pose()),
            })
            .collect();
        let c = l::CONTAINER_RECT.center();
        objects.push(ObjectState {
            name: l::CONTAINER.into(),
            base_from_object: Pose {
                pos_m: [c[0], c[1], 0.0],
                quat_xyzw: [0.0, 0.0, 0.0, 1.0],
            },
        });
        let mut joints = vec![
            JointState {
                name: l::DRAWER_JOINT.into(),
                position: self.drawer_m,
            },
            JointState {
                name: l::SLIDER_JOINT.into(),
                position: self.slider_m,
            },
        ];
        joints.extend(
            l::BUTTONS
                .iter()
                .zip(self.button_depth_m)
                .map(|(n, d)| JointState {
                    name: (*n).into(),
                    position: d,
                }),
        );
        SceneState {
            stamp_ns,
            seq: self.seq,
            sim_time_ns: self.robot.sim_time_ns(),
            base_from_tcp: to_pose(arm.base_from_tcp()),
            gripper_width_m: arm.gripper_width_m(),
            gripper_action: arm.gripper_action(),
            arm_joints_rad: self.robot.joints_rad().to_vec(),
            objects,
            joints,
            lights: l::LIGHTS
                .iter()
                .zip(self.lights_on)
                .map(|(n, on)| LightState {
                    name: (*n).into(),
                    on,
                })
                .collect(),
            grasped: self.grasp.map(|g| g.name().to_owned()),
        }
    }

    /// A scene in exactly the snapshot's state, the robot at rest there.
    pub fn restore(state: &SceneState, limits: ArmLimits) -> Result<Self, RestoreError> {
        use taco_proto::validate::Validate;
        state.validate().map_err(|e| RestoreError::Invalid {
            field: e.field.clone(),
            reason: e.reason.clone(),
        })?;
        let joints_rad: [f64; ik::JOINTS] = state
            .arm_joints_rad
            .as_slice()
            .try_into()
            .map_err(|_| RestoreError::ArmJoints(state.arm_joints_rad.len()))?;
        let object = |name: &'static str| {
            state
                .objects
                .iter()
                .find(|o| o.name == name)
                .ok_or(RestoreError::Missing {
                    kind: "object",
                    name,
                })
        };
        let joint = |name: &'static str| {
            state
                .joints
                .iter()
                .find(|j| j.name == name)
                .map(|j| j.position)
                .ok_or(RestoreError::Missing {
                    kind: "joint",
                    name,
                })
        };
        let mut blocks = [Block {
            pos_m: Vector3::zeros(),
            rotation: UnitQuaternion::identity(),
        }; 3];
        for (b, name) in blocks.iter_mut().zip(l::BLOCKS) {
            let pose = isometry(&object(name)?.base_from_object);
            b.pos_m = pose.translation.vector;
            b.rotation = pose.rotation;
        }
        let mut button_depth_m = [0.0; 3];
        for (d, name) in button_depth_m.iter_mut().zip(l::BUTTONS) {
            *d = joint(name)?;
        }
        let mut lights_on = [false; 3];
        for (on, name) in lights_on.iter_mut().zip(l::LIGHTS) {
            *on = state
                .lights
                .iter()
                .find(|x| x.name == name)
                .ok_or(RestoreError::Missing {
                    kind: "light",
                    name,
                })?
                .on;
        }
        let grasp = match &state.grasped {
            None => None,
            Some(name) => Some(Grasp::from_name(name).ok_or_else(|| RestoreError::Invalid {
                field: "grasped".into(),
                reason: format!("{name:?} is not a graspable object"),
            })?),
        };
        let drawer_m = joint(l::DRAWER_JOINT)?;
        let slider_m = joint(l::SLIDER_JOINT)?;
        if !(0.0..=l::DRAWER_TRAVEL_M).contains(&drawer_m) {
            return Err(RestoreError::Invalid {
                field: "joints.drawer".into(),
                reason: format!("{drawer_m} is outside 0..={}", l::DRAWER_TRAVEL_M),
            });
        }
        if !(0.0..=l::SLIDER_TRAVEL_M).contains(&slider_m) {
            return Err(RestoreError::Invalid {
                field: "joints.slider".into(),
                reason: format!("{slider_m} is outside 0..={}", l::SLIDER_TRAVEL_M),
            });
        }
        Ok(Self {
            robot: SimRobot::at_rest(
                limits,
                &state.base_from_tcp,
                state.gripper_width_m,
                state.gripper_action,
                joints_rad,
                state.sim_time_ns,
            ),
            blocks,
            drawer_m,
            slider_m,
            button_depth_m,
            lights_on,
            grasp,
            seq: state.seq,
        })
    }
}
