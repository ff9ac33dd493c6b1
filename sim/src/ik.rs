//! Joint angles for `robot_obs`: forward kinematics of a Franka-Panda-like 7-DoF arm and a
//! damped-least-squares inverse kinematics that follows the simulated TCP.
//!
//! The simulator moves the TCP directly ([`crate::arm`]); this module only answers "which joint
//! angles put the flange there", so that `robot_obs` has the CALVIN layout with plausible,
//! continuous joint values. It is warm-started from the previous solution every tick, pulled
//! gently toward a neutral posture in the null space, and always kept inside the joint limits.
//! When a target is out of reach it returns the closest configuration it found, with its error.

use nalgebra::{Isometry3, SMatrix, SVector, Translation3, UnitQuaternion, Vector3};

/// Number of arm joints.
pub const JOINTS: usize = 7;

/// Modified (Craig) Denavit–Hartenberg parameters of the Panda: `(a_{i-1}, d_i, alpha_{i-1})`
/// for joints 1–7, then the flange.
const DH: [(f64, f64, f64); 8] = {
    use std::f64::consts::FRAC_PI_2 as H;
    [
        (0.0, 0.333, 0.0),
        (0.0, 0.0, -H),
        (0.0, 0.316, H),
        (0.0825, 0.0, H),
        (-0.0825, 0.384, -H),
        (0.0, 0.0, H),
        (0.088, 0.0, H),
        (0.0, 0.107, 0.0),
    ]
};

/// Flange to TCP: the hand's fingertip centre is 10.34 cm further along z, rotated −45°.
const TCP_OFFSET_M: f64 = 0.1034;

/// Joint limits, radians (the Panda's datasheet).
pub const LOWER_RAD: [f64; JOINTS] = [
    -2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973,
];
pub const UPPER_RAD: [f64; JOINTS] = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973];

/// A neutral posture with the hand pointing down above the table.
pub const NEUTRAL_RAD: [f64; JOINTS] =
    [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, std::f64::consts::FRAC_PI_4];

type Jac = SMatrix<f64, 6, JOINTS>;
type Joints = SVector<f64, JOINTS>;

fn link(a: f64, d: f64, alpha: f64, theta: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(a, 0.0, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha),
    ) * Isometry3::from_parts(
        Translation3::new(0.0, 0.0, d),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta),
    )
}

/// The TCP pose in the robot base frame for joint angles `q`.
pub fn forward(q: &[f64; JOINTS]) -> Isometry3<f64> {
    let mut t = Isometry3::identity();
    for (i, &(a, d, alpha)) in DH.iter().enumerate() {
        let theta = if i < JOINTS { q[i] } else { 0.0 };
        t *= link(a, d, alpha, theta);
    }
    t * Isometry3::from_parts(
        Translation3::new(0.0, 0.0, TCP_OFFSET_M),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -std::f64::consts::FRAC_PI_4),
    )
}

/// The frames of joints 1–7 and the flange in the robot base frame, base first excluded:
/// what the renderer draws the arm's links between.
pub fn link_frames(q: &[f64; JOINTS]) -> [Isometry3<f64>; 8] {
    let mut frames = [Isometry3::identity(); 8];
    let mut t = Isometry3::identity();
    for (i, &(a, d, alpha)) in DH.iter().enumerate() {
        let theta = if i < JOINTS { q[i] } else { 0.0 };
        t *= link(a, d, alpha, theta);
        frames[i] = t;
    }
    frames
}

/// Pose error `target ⊖ current` as (position, rotation vector), base frame.
fn error(target: &Isometry3<f64>, current: &Isometry3<f64>) -> SVector<f64, 6> {
    let dp = target.translation.vector - current.translation.vector;
    let dr = (target.rotation * current.rotation.inverse()).scaled_axis();
    SVector::<f64, 6>::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

fn jacobian(q: &[f64; JOINTS]) -> Jac {
    const EPS: f64 = 1e-6;
    let base = forward(q);
    let mut j = Jac::zeros();
    for i in 0..JOINTS {
        let mut qi = *q;
        qi[i] += EPS;
        j.set_column(i, &(error(&forward(&qi), &base) / EPS));
    }
    j
}

fn clamp_to_limits(q: &mut [f64; JOINTS]) {
    for i in 0..JOINTS {
        q[i] = q[i].clamp(LOWER_RAD[i], UPPER_RAD[i]);
    }
}

/// The outcome of [`solve`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    pub joints_rad: [f64; JOINTS],
    pub position_error_m: f64,
    pub rotation_error_rad: f64,
    pub iterations: usize,
}

/// Damped-least-squares IK from `seed` toward `target`, at most `max_iterations` steps. A
/// non-finite target leaves the (clamped) seed unchanged with an infinite error; a non-finite
/// seed starts from the neutral posture.
pub fn solve(target: &Isometry3<f64>, seed: &[f64; JOINTS], max_iterations: usize) -> IkSolution {
    const DAMPING: f64 = 0.05;
    const NULL_GAIN: f64 = 0.02;
    const POS_TOL_M: f64 = 1e-4;
    const ROT_TOL_RAD: f64 = 1e-3;
    let mut q = *seed;
    if q.iter().any(|v| !v.is_finite()) {
        q = NEUTRAL_RAD;
    }
    clamp_to_limits(&mut q);
    let finite_target = target
        .translation
        .vector
        .iter()
        .chain(target.rotation.coords.iter())
        .all(|v| v.is_finite());
    if !finite_target {
        return IkSolution {
            joints_rad: q,
            position_error_m: f64::INFINITY,
            rotation_error_rad: f64::INFINITY,
            iterations: 0,
        };
    }
    let neutral = Joints::from_column_slice(&NEUTRAL_RAD);
    let mut iterations = 0;
    let mut e = error(target, &forward(&q));
    while iterations < max_iterations
        && (e.fixed_rows::<3>(0).norm() > POS_TOL_M || e.fixed_rows::<3>(3).norm() > ROT_TOL_RAD)
    {
        iterations += 1;
        let j = jacobian(&q);
        let jjt = j * j.transpose() + SMatrix::<f64, 6, 6>::identity() * (DAMPING * DAMPING);
        let Some(inv) = jjt.try_inverse() else { break };
        let pinv = j.transpose() * inv;
        let qv = Joints::from_column_slice(&q);
        // Primary task: reduce the pose error; secondary, in the null space: drift to neutral.
        let null =
            (SMatrix::<f64, JOINTS, JOINTS>::identity() - pinv * j) * (neutral - qv) * NULL_GAIN;
        let dq = pinv * e + null;
        if dq.iter().any(|v| !v.is_finite()) {
            break;
        }
        for i in 0..JOINTS {
            q[i] += dq[i].clamp(-0.2, 0.2);
        }
        clamp_to_limits(&mut q);
        e = error(target, &forward(&q));
    }
    IkSolution {
        joints_rad: q,
        position_error_m: e.fixed_rows::<3>(0).norm(),
        rotation_error_rad: e.fixed_rows::<3>(3).norm(),
        iterations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn neutral_posture_points_the_hand_down_above_the_table() {
        let t = forward(&NEUTRAL_RAD);
        let p = t.translation.vector;
        assert!(p.x > 0.3 && p.x < 0.7, "x {}", p.x);
        assert!(p.y.abs() < 0.05, "y {}", p.y);
        assert!(p.z > 0.1 && p.z < 0.6, "z {}", p.z);
        let tool_z = t.rotation * Vector3::z();
        assert!(
            tool_z.z < -0.95,
            "tool z axis {tool_z:?} is not pointing down"
        );
    }

    #[test]
    fn solves_reachable_targets_from_neutral() {
        // Targets made by FK of configurations near neutral are reachable by construction.
        let mut state = 12345u64;
        let mut rand = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        for _ in 0..20 {
            let mut q = NEUTRAL_RAD;
            for qi in &mut q {
                *qi += 0.4 * rand();
            }
            clamp_to_limits(&mut q);
            let target = forward(&q);
            let s = solve(&target, &NEUTRAL_RAD, 200);
            assert!(s.position_error_m < 1e-3, "{s:?}");
            assert!(s.rotation_error_rad < 1e-2, "{s:?}");
            for i in 0..JOINTS {
                assert!((LOWER_RAD[i]..=UPPER_RAD[i]).contains(&s.joints_rad[i]));
            }
        }
    }

    #[test]
    fn tracks_a_trajectory_with_warm_starts() {
        let mut q = NEUTRAL_RAD;
        let start = forward(&NEUTRAL_RAD);
        for step in 0..90 {
            let phase = f64::from(step) / 90.0 * std::f64::consts::TAU;
            let mut target = start;
            target.translation.vector += Vector3::new(
                0.1 * phase.sin(),
                0.15 * phase.sin(),
                -0.1 * (1.0 - phase.cos()) / 2.0,
            );
            let s = solve(&target, &q, 10);
            assert!(s.position_error_m < 1e-3, "step {step}: {s:?}");
            // Continuity: no joint jumps between ticks.
            for (i, (new, old)) in s.joints_rad.iter().zip(&q).enumerate() {
                assert!((new - old).abs() < 0.2, "joint {i} jumped at step {step}");
            }
            q = s.joints_rad;
        }
    }

    #[test]
    fn unreachable_targets_return_the_closest_found() {
        let target = Isometry3::translation(2.0, 0.0, 0.5);
        let s = solve(&target, &NEUTRAL_RAD, 50);
        assert!(s.position_error_m > 0.5);
        assert!(s.joints_rad.iter().all(|v| v.is_finite()));
        let nan = Isometry3::translation(f64::NAN, 0.0, 0.5);
        let s = solve(&nan, &NEUTRAL_RAD, 5);
        assert_eq!(s.joints_rad, NEUTRAL_RAD);
        assert!(s.position_error_m.is_infinite());
        let s = solve(&forward(&NEUTRAL_RAD), &[f64::NAN; JOINTS], 50);
        assert!(s.position_error_m < 1e-3, "{s:?}");
    }
}
