//! The Euler convention against nalgebra's, which DESIGN.md §5 names as the reference.

use nalgebra::UnitQuaternion;
use taco_proto::conventions::{ROBOT_OBS_DIM, euler_xyz_from_quat, quat_from_euler_xyz, robot_obs};
use taco_proto::examples;

fn angles() -> Vec<[f64; 3]> {
    let mut v = Vec::new();
    for &r in &[-3.0, -1.2, 0.0, 0.4, 2.9] {
        for &p in &[-1.4, -0.3, 0.0, 0.7, 1.5] {
            for &y in &[-3.1, -0.5, 0.0, 1.0, 3.1] {
                v.push([r, p, y]);
            }
        }
    }
    v
}

#[test]
fn matches_nalgebra_both_ways() {
    for rpy in angles() {
        let q = quat_from_euler_xyz(rpy);
        let n = UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]);
        let c = n.coords; // (i, j, k, w)
        let same = (0..4).all(|i| (q[i] - [c.x, c.y, c.z, c.w][i]).abs() < 1e-12);
        let opposite = (0..4).all(|i| (q[i] + [c.x, c.y, c.z, c.w][i]).abs() < 1e-12);
        assert!(same || opposite, "{rpy:?}: {q:?} vs {c:?}");

        let ours = euler_xyz_from_quat(q);
        let (r, p, y) = n.euler_angles();
        // Compare as rotations: Euler triples are not unique.
        let back = UnitQuaternion::from_euler_angles(ours[0], ours[1], ours[2]);
        assert!(
            back.angle_to(&n) < 1e-9,
            "{rpy:?} -> {ours:?} (nalgebra {r}, {p}, {y})"
        );
        if rpy[1].abs() < 1.4 {
            for (a, b) in ours.iter().zip([r, p, y]) {
                assert!(
                    (a - b).abs() < 1e-9,
                    "{rpy:?}: ours {ours:?}, nalgebra {:?}",
                    (r, p, y)
                );
            }
        }
    }
}

#[test]
fn gimbal_lock_is_handled() {
    let q = quat_from_euler_xyz([0.3, std::f64::consts::FRAC_PI_2, 0.5]);
    let e = euler_xyz_from_quat(q);
    assert!(e.iter().all(|v| v.is_finite()));
    let back = UnitQuaternion::from_euler_angles(e[0], e[1], e[2]);
    let n = UnitQuaternion::from_euler_angles(0.3, std::f64::consts::FRAC_PI_2, 0.5);
    assert!(back.angle_to(&n) < 1e-6);
}

#[test]
fn robot_obs_has_the_calvin_layout() {
    let s = examples::robot_state();
    let obs = robot_obs(&s);
    assert_eq!(obs.len(), ROBOT_OBS_DIM);
    assert_eq!(&obs[..3], &s.base_from_tcp.pos_m);
    // Pointing down: 180° about x.
    assert!(
        (obs[3].abs() - std::f64::consts::PI).abs() < 1e-12
            && obs[4].abs() < 1e-12
            && obs[5].abs() < 1e-12,
        "{obs:?}"
    );
    assert_eq!(obs[6], s.gripper_width_m);
    assert_eq!(&obs[7..14], &s.joint_positions_rad);
    assert_eq!(obs[14], -1.0);
}
