//! The taco messages an imported frame becomes: a `RobotState` from `robot_obs`, a
//! `SceneState` from `scene_obs` and its names (the inverses of `taco_proto::conventions`).

use taco_proto::conventions::{ROBOT_OBS_DIM, quat_from_euler_xyz};
use taco_proto::{JointState, LightState, ObjectState, Pose, RobotState, SceneState};

const IDENTITY: Pose = Pose {
    pos_m: [0.0; 3],
    quat_xyzw: [0.0, 0.0, 0.0, 1.0],
};

/// A `RobotState` from taco's `robot_obs` layout.
pub(super) fn robot_state(obs: &[f64], stamp_ns: u64, seq: u64) -> Result<RobotState, String> {
    let obs = <[f64; ROBOT_OBS_DIM]>::try_from(obs).map_err(|_| {
        format!(
            "observation.state has {} values, not {ROBOT_OBS_DIM}",
            obs.len()
        )
    })?;
    if obs.iter().any(|v| !v.is_finite()) {
        return Err(format!("observation.state {obs:?} is not finite"));
    }
    let mut joints = [0.0; taco_proto::ARM_JOINTS];
    joints.copy_from_slice(&obs[7..14]);
    Ok(RobotState {
        stamp_ns,
        seq,
        base_from_tcp: Pose {
            pos_m: [obs[0], obs[1], obs[2]],
            quat_xyzw: quat_from_euler_xyz([obs[3], obs[4], obs[5]]),
        },
        gripper_width_m: obs[6],
        joint_positions_rad: joints,
        gripper_action: if obs[14] > 0.0 { 1 } else { -1 },
    })
}

/// A taco `SceneState` from `scene_obs` values and their names (the inverse of
/// `taco_proto::conventions::scene_obs`); `None` when the names are not that layout.
pub(super) fn scene_of(names: &[String], values: &[f64], stamp_ns: u64) -> Option<SceneState> {
    let mut s = SceneState {
        stamp_ns,
        seq: 0,
        sim_time_ns: 0,
        base_from_tcp: IDENTITY,
        gripper_width_m: 0.0,
        gripper_action: -1,
        arm_joints_rad: Vec::new(),
        objects: Vec::new(),
        joints: Vec::new(),
        lights: Vec::new(),
        grasped: None,
    };
    let mut i = 0;
    while i < names.len() {
        let name = &names[i];
        if let Some(j) = name.strip_prefix("joint/") {
            s.joints.push(JointState {
                name: j.to_owned(),
                position: values[i],
            });
            i += 1;
        } else if let Some(l) = name.strip_prefix("light/") {
            s.lights.push(LightState {
                name: l.to_owned(),
                on: values[i] > 0.5,
            });
            i += 1;
        } else {
            let object = name.strip_suffix("/x")?;
            let axes = ["x", "y", "z", "roll", "pitch", "yaw"];
            for (k, axis) in axes.iter().enumerate() {
                if names.get(i + k)? != &format!("{object}/{axis}") {
                    return None;
                }
            }
            let v = &values[i..i + 6];
            s.objects.push(ObjectState {
                name: object.to_owned(),
                base_from_object: Pose {
                    pos_m: [v[0], v[1], v[2]],
                    quat_xyzw: quat_from_euler_xyz([v[3], v[4], v[5]]),
                },
            });
            i += 6;
        }
    }
    Some(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scene_names_invert_taco_s_scene_obs() {
        // The empty layout is an empty scene; fill it as a simulator would.
        let mut s = scene_of(&[], &[], 5).unwrap();
        s.objects = vec![ObjectState {
            name: "block_red".into(),
            base_from_object: Pose {
                pos_m: [0.1, 0.2, 0.3],
                quat_xyzw: quat_from_euler_xyz([0.1, -0.2, 0.3]),
            },
        }];
        s.joints = vec![JointState {
            name: "drawer".into(),
            position: 0.12,
        }];
        s.lights = vec![LightState {
            name: "led".into(),
            on: true,
        }];
        let (names, values) = taco_proto::conventions::scene_obs(&s);
        let back = scene_of(&names, &values, 5).unwrap();
        let (names2, values2) = taco_proto::conventions::scene_obs(&back);
        assert_eq!(names, names2);
        for (a, b) in values.iter().zip(&values2) {
            assert!((a - b).abs() < 1e-12, "{values:?} {values2:?}");
        }
        // Names of another layout are not a scene.
        assert!(scene_of(&["cube_x".into()], &[0.0], 0).is_none());
        assert!(scene_of(&["a/x".into(), "a/y".into()], &[0.0, 0.0], 0).is_none());
    }

    #[test]
    fn robot_obs_round_trips_through_a_robot_state() {
        let obs = [
            0.4, -0.1, 0.5, 3.1, -0.2, 0.7, 0.06, 0.1, 0.2, 0.3, -1.9, 0.5, 2.0, 0.7, 1.0,
        ];
        let s = robot_state(&obs, 1, 0).unwrap();
        let back = taco_proto::conventions::robot_obs(&s);
        for (a, b) in obs.iter().zip(&back) {
            assert!((a - b).abs() < 1e-12, "{obs:?} {back:?}");
        }
        assert!(
            robot_state(&[f64::NAN; 15], 1, 0)
                .unwrap_err()
                .contains("not finite")
        );
        assert!(
            robot_state(&[0.0; 6], 1, 0)
                .unwrap_err()
                .contains("6 values")
        );
    }
}
