//! Conversions between wire poses and nalgebra isometries, behind the `nalgebra` feature:
//! `proto` itself stays free of linear algebra, the crates that do the math share one
//! conversion.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use crate::robot::Pose;

/// The isometry of a wire pose. A quaternion that is already unit to rounding keeps its bits
/// (so a restored snapshot renders exactly as the original); any other is normalised.
pub fn isometry(pose: &Pose) -> Isometry3<f64> {
    let [x, y, z] = pose.pos_m;
    let [qx, qy, qz, qw] = pose.quat_xyzw;
    let q = Quaternion::new(qw, qx, qy, qz);
    let q = if (q.norm() - 1.0).abs() < 1e-12 {
        UnitQuaternion::new_unchecked(q)
    } else {
        UnitQuaternion::from_quaternion(q)
    };
    Isometry3::from_parts(Translation3::new(x, y, z), q)
}

/// The wire form of an isometry.
pub fn pose(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion();
    Pose {
        pos_m: [t.x, t.y, t.z],
        quat_xyzw: [q.i, q.j, q.k, q.w],
    }
}

/// The frame a relative action is expressed in (DESIGN.md §5): the datasets' `world`
/// (`rel_actions_world`) or `tcp` (`rel_actions_gripper`, the previous target's frame).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActionFrame {
    World,
    Tcp,
}

impl ActionFrame {
    /// `world`, or `tcp` / `gripper` (the dataset's and the checkpoint's spellings).
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "world" => Some(Self::World),
            "tcp" | "gripper" => Some(Self::Tcp),
            _ => None,
        }
    }
}

/// The next absolute target from the previous one and a relative action, the inverse of the
/// derivation's relative actions: each value clamped to [−1, 1] and scaled; world frame
/// `p = p₀ + Δp`, `R = ΔR·R₀`; TCP frame `p = p₀ + R₀·Δp`, `R = R₀·ΔR`; ΔR from euler xyz.
pub fn apply_relative_action(
    previous: &Isometry3<f64>,
    action: &[f64; 6],
    frame: ActionFrame,
    pos_scale_m: f64,
    rot_scale_rad: f64,
) -> Isometry3<f64> {
    let a = action.map(|v| {
        if v.is_finite() {
            v.clamp(-1.0, 1.0)
        } else {
            0.0
        }
    });
    let dp = nalgebra::Vector3::new(a[0], a[1], a[2]) * pos_scale_m;
    let dr = UnitQuaternion::from_euler_angles(
        a[3] * rot_scale_rad,
        a[4] * rot_scale_rad,
        a[5] * rot_scale_rad,
    );
    let (p, r) = match frame {
        ActionFrame::World => (previous.translation.vector + dp, dr * previous.rotation),
        ActionFrame::Tcp => (
            previous.translation.vector + previous.rotation * dp,
            previous.rotation * dr,
        ),
    };
    Isometry3::from_parts(Translation3::from(p), r)
}

/// `target` held within `max_m` per axis and `max_rad` of rotation of the measured `tcp`, like
/// the reference's environment clips its targets (so a blocked arm is not wound up). The
/// reference bounds each Euler component by `max_rad`; this bounds the rotation angle, which
/// is the stricter of the two and does not depend on the Euler convention.
pub fn clip_around(
    target: &Isometry3<f64>,
    tcp: &Isometry3<f64>,
    max_m: f64,
    max_rad: f64,
) -> Isometry3<f64> {
    let t = target.translation.vector;
    let c = tcp.translation.vector;
    let p = nalgebra::Vector3::from_fn(|i, _| t[i].clamp(c[i] - max_m, c[i] + max_m));
    let angle = (target.rotation * tcp.rotation.inverse()).angle();
    let r = if angle > max_rad {
        tcp.rotation
            .try_slerp(&target.rotation, max_rad / angle, 1e-9)
            .unwrap_or(tcp.rotation)
    } else {
        target.rotation
    };
    Isometry3::from_parts(Translation3::from(p), r)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clipping_holds_the_target_near_the_tcp() {
        let tcp = Isometry3::identity();
        let far = Isometry3::from_parts(
            Translation3::new(0.1, -0.005, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5),
        );
        let c = clip_around(&far, &tcp, 0.02, 0.05);
        assert!((c.translation.vector.x - 0.02).abs() < 1e-12);
        assert!((c.translation.vector.y + 0.005).abs() < 1e-12);
        assert!((c.rotation.angle() - 0.05).abs() < 1e-9);
    }

    #[test]
    fn actions_are_clamped_and_nan_is_no_motion() {
        let p = apply_relative_action(
            &Isometry3::identity(),
            &[3.0, f64::NAN, -1.0, 0.0, 0.0, 0.0],
            ActionFrame::World,
            0.04,
            0.1,
        );
        let v = p.translation.vector;
        assert_eq!([v.x, v.y, v.z], [0.04, 0.0, -0.04]);
    }
}
