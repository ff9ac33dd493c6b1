//! Absolute targets and the relative actions between them: the seed paper's scaling
//! (0.02 m / 0.05 rad per 30 Hz step, × 30/rate) and clipping, in the world and the previous
//! target's TCP frame.

use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use taco_proto::conventions::euler_xyz_from_quat;
use taco_proto::{EeCommand, RobotState};

use super::{BASE_RATE_HZ, POS_SCALE_30HZ_M, ROT_SCALE_30HZ_RAD};

/// Relative-action scale at `rate_hz`: (metres, radians) per step.
pub fn action_scale(rate_hz: u32) -> (f64, f64) {
    let k = BASE_RATE_HZ / f64::from(rate_hz.max(1));
    (POS_SCALE_30HZ_M * k, ROT_SCALE_30HZ_RAD * k)
}

/// An absolute target: TCP pose in the base frame and gripper action.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    pub pos_m: [f64; 3],
    pub quat_xyzw: [f64; 4],
    pub gripper: f64,
}

impl Target {
    /// `[x, y, z, roll, pitch, yaw, gripper]`.
    pub fn to_action(&self) -> [f64; 7] {
        let e = euler_xyz_from_quat(self.quat_xyzw);
        let p = self.pos_m;
        [p[0], p[1], p[2], e[0], e[1], e[2], self.gripper]
    }

    fn rotation(&self) -> Rotation3<f64> {
        let [x, y, z, w] = self.quat_xyzw;
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z)).to_rotation_matrix()
    }
}

/// Relative actions from one target to the next, scaled and clipped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelActions {
    pub world: [f64; 7],
    pub gripper_frame: [f64; 7],
    /// Which of the 6 pose values were clipped.
    pub clipped_world: [bool; 6],
    pub clipped_gripper_frame: [bool; 6],
}

/// DESIGN.md §5: world frame Δp = p_t − p_{t−1}, ΔR = R_t·R_{t−1}ᵀ; TCP frame R_{t−1}ᵀ·Δp and
/// R_{t−1}ᵀ·ΔR·R_{t−1} (= R_{t−1}ᵀ·R_t); both as euler xyz, divided by the scale, clipped.
pub fn relative_actions(prev: &Target, cur: &Target, scale: (f64, f64)) -> RelActions {
    let (pos_scale, rot_scale) = scale;
    let r_prev = prev.rotation();
    let r_cur = cur.rotation();
    let dp = Vector3::from(cur.pos_m) - Vector3::from(prev.pos_m);
    let dr_world = r_cur * r_prev.transpose();
    let dp_tcp = r_prev.transpose() * dp;
    let dr_tcp = r_prev.transpose() * r_cur;
    let euler = |r: &Rotation3<f64>| {
        let (roll, pitch, yaw) = r.euler_angles();
        [roll, pitch, yaw]
    };
    let pack = |dp: Vector3<f64>, de: [f64; 3]| {
        let raw = [
            dp.x / pos_scale,
            dp.y / pos_scale,
            dp.z / pos_scale,
            de[0] / rot_scale,
            de[1] / rot_scale,
            de[2] / rot_scale,
        ];
        let mut out = [0.0; 7];
        let mut clipped = [false; 6];
        for i in 0..6 {
            out[i] = raw[i].clamp(-1.0, 1.0);
            clipped[i] = raw[i].abs() > 1.0;
        }
        out[6] = cur.gripper;
        (out, clipped)
    };
    let (world, clipped_world) = pack(dp, euler(&dr_world));
    let (gripper_frame, clipped_gripper_frame) = pack(dp_tcp, euler(&dr_tcp));
    RelActions {
        world,
        gripper_frame,
        clipped_world,
        clipped_gripper_frame,
    }
}

pub(super) fn target_of_command(c: &EeCommand) -> Target {
    Target {
        pos_m: c.base_from_tcp.pos_m,
        quat_xyzw: c.base_from_tcp.quat_xyzw,
        gripper: f64::from(c.gripper_action),
    }
}

pub(super) fn target_of_state(s: &RobotState) -> Target {
    Target {
        pos_m: s.base_from_tcp.pos_m,
        quat_xyzw: s.base_from_tcp.quat_xyzw,
        gripper: f64::from(s.gripper_action),
    }
}
