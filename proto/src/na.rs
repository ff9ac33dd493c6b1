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
