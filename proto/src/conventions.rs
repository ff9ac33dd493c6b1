//! Frame and angle conventions shared by every crate (DESIGN.md §5), written without a
//! linear-algebra dependency so that `proto` stays pure data (pose ↔ isometry conversions for
//! the math crates are in [`crate::na`] behind the `nalgebra` feature).
//!
//! "euler xyz" is CALVIN's: `(roll, pitch, yaw)` with `R = Rz(yaw)·Ry(pitch)·Rx(roll)`, which is
//! nalgebra's `from_euler_angles` / `euler_angles`. Euler angles appear only in datasets; the
//! wire carries quaternions `(x, y, z, w)`.

use crate::robot::{ARM_JOINTS, Pose, RobotState};
use crate::scene::SceneState;

/// Length of `robot_obs`: tcp_pos (3), tcp_euler (3), gripper_width (1), joints (7), gripper_action (1).
pub const ROBOT_OBS_DIM: usize = 15;

/// `(roll, pitch, yaw)` of a unit quaternion `(x, y, z, w)`, with `R = Rz(yaw)·Ry(pitch)·Rx(roll)`.
/// The quaternion is normalised first; at pitch = ±π/2 roll is set to 0 (gimbal lock).
pub fn euler_xyz_from_quat(q: [f64; 4]) -> [f64; 3] {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let [x, y, z, w] = if n > 0.0 {
        q.map(|v| v / n)
    } else {
        [0.0, 0.0, 0.0, 1.0]
    };
    // Rotation-matrix entries that determine the angles.
    let r20 = 2.0 * (x * z - w * y);
    let r21 = 2.0 * (y * z + w * x);
    let r22 = 1.0 - 2.0 * (x * x + y * y);
    let r10 = 2.0 * (x * y + w * z);
    let r00 = 1.0 - 2.0 * (y * y + z * z);
    if r20.abs() >= 1.0 - 1e-12 {
        // Gimbal lock: only roll ± yaw is observable; report it all as yaw.
        let pitch = -std::f64::consts::FRAC_PI_2 * r20.signum();
        let r01 = 2.0 * (x * y - w * z);
        let r11 = 1.0 - 2.0 * (x * x + z * z);
        return [0.0, pitch, (-r01).atan2(r11)];
    }
    [r21.atan2(r22), (-r20).asin(), r10.atan2(r00)]
}

/// The unit quaternion `(x, y, z, w)` of `R = Rz(yaw)·Ry(pitch)·Rx(roll)`.
pub fn quat_from_euler_xyz([roll, pitch, yaw]: [f64; 3]) -> [f64; 4] {
    let (sr, cr) = (roll / 2.0).sin_cos();
    let (sp, cp) = (pitch / 2.0).sin_cos();
    let (sy, cy) = (yaw / 2.0).sin_cos();
    [
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ]
}

/// `robot_obs` in the CALVIN layout from a robot state.
pub fn robot_obs(state: &RobotState) -> [f64; ROBOT_OBS_DIM] {
    layout(
        &state.base_from_tcp,
        state.gripper_width_m,
        &state.joint_positions_rad,
        state.gripper_action,
    )
}

fn layout(
    tcp: &Pose,
    gripper_width_m: f64,
    joints_rad: &[f64],
    gripper_action: i8,
) -> [f64; ROBOT_OBS_DIM] {
    let mut obs = [0.0; ROBOT_OBS_DIM];
    obs[..3].copy_from_slice(&tcp.pos_m);
    obs[3..6].copy_from_slice(&euler_xyz_from_quat(tcp.quat_xyzw));
    obs[6] = gripper_width_m;
    for (o, q) in obs[7..7 + ARM_JOINTS].iter_mut().zip(joints_rad) {
        *o = *q;
    }
    obs[14] = f64::from(gripper_action);
    obs
}

/// `scene_obs` of a scene state and the names of its values: every joint position, every
/// light (0/1), then every object's position and euler xyz, in the order the state lists them.
/// One definition for the datasets (`taco derive`) and for serving (the simulator's goals).
pub fn scene_obs(s: &SceneState) -> (Vec<String>, Vec<f64>) {
    let mut names = Vec::new();
    let mut values = Vec::new();
    for j in &s.joints {
        names.push(format!("joint/{}", j.name));
        values.push(j.position);
    }
    for l in &s.lights {
        names.push(format!("light/{}", l.name));
        values.push(if l.on { 1.0 } else { 0.0 });
    }
    for o in &s.objects {
        let p = o.base_from_object.pos_m;
        let e = euler_xyz_from_quat(o.base_from_object.quat_xyzw);
        for (axis, v) in ["x", "y", "z", "roll", "pitch", "yaw"]
            .iter()
            .zip(p.iter().chain(&e))
        {
            names.push(format!("{}/{axis}", o.name));
            values.push(*v);
        }
    }
    (names, values)
}

/// `robot_obs` of a scene state (the robot part of a simulator snapshot).
pub fn robot_obs_of_scene(s: &SceneState) -> [f64; ROBOT_OBS_DIM] {
    layout(
        &s.base_from_tcp,
        s.gripper_width_m,
        &s.arm_joints_rad,
        s.gripper_action,
    )
}
