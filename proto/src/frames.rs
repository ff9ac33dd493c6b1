//! Coordinate frames by name, and poses as `foxglove.FrameTransform` so that viewers can place
//! them.
//!
//! taco's own messages carry poses as JSON ([`Pose`] inside `RobotState`, `EeCommand`), which
//! Foxglove and Rerun show as raw blobs. Beside them, on `tf/<child>` ([`Keys::transform`]), the
//! same poses travel as Foxglove's FrameTransform: `base → tcp` (measured, by the robot node),
//! `base → target` (the commanded pose the robot accepted), `base → controller` (the VR
//! controller after calibration, by teleop). The cameras' extrinsics hang off `base` and `tcp`,
//! so a 3D panel shows the arm, its target and its cameras moving together.
//!
//! [`Keys::transform`]: crate::Keys::transform

use crate::camera::{FrameTransform, Quaternion, Timestamp, Vector3};
use crate::robot::{EeCommand, Pose, RobotState};

/// The robot base: the root of every transform taco publishes.
pub const BASE_FRAME: &str = "base";
/// The measured tool centre point.
pub const TCP_FRAME: &str = "tcp";
/// The commanded TCP pose.
pub const TARGET_FRAME: &str = "target";
/// The VR controller, placed in the base frame by the calibration and the clutch.
pub const CONTROLLER_FRAME: &str = "controller";

/// A stamp in ns since the Unix epoch as a protobuf timestamp (saturating past 2106).
pub fn timestamp(stamp_ns: u64) -> Timestamp {
    let secs = u32::try_from(stamp_ns / 1_000_000_000).unwrap_or(u32::MAX);
    Timestamp::new(secs, (stamp_ns % 1_000_000_000) as u32)
}

/// `parent_from_child` as a FrameTransform stamped `stamp_ns`. The quaternion is normalised
/// (poses are "unit norm expected", the FrameTransform's check is strict); a zero quaternion is
/// passed through, and the message then fails validation when encoded rather than pointing
/// somewhere arbitrary.
pub fn frame_transform(
    parent: &str,
    child: &str,
    stamp_ns: u64,
    parent_from_child: &Pose,
) -> FrameTransform {
    let [x, y, z] = parent_from_child.pos_m;
    let norm = parent_from_child.quat_norm();
    let [qx, qy, qz, qw] = if norm > 0.0 && norm.is_finite() {
        parent_from_child.quat_xyzw.map(|q| q / norm)
    } else {
        parent_from_child.quat_xyzw
    };
    FrameTransform {
        timestamp: Some(timestamp(stamp_ns)),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: Some(Vector3 { x, y, z }),
        rotation: Some(Quaternion {
            x: qx,
            y: qy,
            z: qz,
            w: qw,
        }),
    }
}

impl RobotState {
    /// `base → tcp` as measured, stamped like the state.
    pub fn tcp_transform(&self) -> FrameTransform {
        frame_transform(BASE_FRAME, TCP_FRAME, self.stamp_ns, &self.base_from_tcp)
    }
}

impl EeCommand {
    /// `base → target`, stamped like the command.
    pub fn target_transform(&self) -> FrameTransform {
        frame_transform(BASE_FRAME, TARGET_FRAME, self.stamp_ns, &self.base_from_tcp)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::validate::Validate;

    #[test]
    fn a_state_becomes_a_valid_normalised_transform() {
        let mut state = crate::examples::robot_state();
        state.base_from_tcp.quat_xyzw = [0.0, 0.0, 0.0, 2.0];
        state.stamp_ns = 1_797_206_399_000_000_005;
        let t = state.tcp_transform();
        assert_eq!(t.parent_frame_id, "base");
        assert_eq!(t.child_frame_id, "tcp");
        assert_eq!(t.rotation.as_ref().map(|q| q.w), Some(1.0));
        let v = t.translation.as_ref().map(|v| [v.x, v.y, v.z]);
        assert_eq!(v, Some(state.base_from_tcp.pos_m));
        assert_eq!(t.timestamp, Some(Timestamp::new(1_797_206_399, 5)));
        t.validate().unwrap();
    }

    #[test]
    fn a_zero_quaternion_is_not_made_up() {
        let mut cmd = crate::examples::ee_command();
        cmd.base_from_tcp.quat_xyzw = [0.0; 4];
        assert!(cmd.target_transform().validate().is_err());
    }
}
