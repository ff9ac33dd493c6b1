//! Serving turns a model's relative actions back into absolute targets with
//! `taco_proto::na::apply_relative_action`; it must invert the derivation exactly, in both
//! frames, or a policy would drive the robot in a different frame than it was trained in.

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use taco_collector::derive::{Target, relative_actions};
use taco_proto::Pose;
use taco_proto::na::{ActionFrame, apply_relative_action, isometry, pose};

fn target(iso: &Isometry3<f64>) -> Target {
    let p: Pose = pose(iso);
    Target {
        pos_m: p.pos_m,
        quat_xyzw: p.quat_xyzw,
        gripper: 1.0,
    }
}

#[test]
fn applying_a_derived_relative_action_gives_back_the_next_target() {
    let scale = (0.04, 0.1);
    let prev = Isometry3::from_parts(
        Translation3::new(0.45, -0.1, 0.3),
        UnitQuaternion::from_euler_angles(3.0, 0.2, -1.1),
    );
    // Steps inside the clip range, in several directions.
    for (i, (dp, de)) in [
        ([0.01, -0.02, 0.005], [0.03, -0.02, 0.05]),
        ([-0.03, 0.0, 0.02], [0.0, 0.08, -0.04]),
        ([0.0, 0.035, -0.01], [-0.09, 0.0, 0.01]),
    ]
    .into_iter()
    .enumerate()
    {
        let next = Isometry3::from_parts(
            Translation3::new(
                prev.translation.x + dp[0],
                prev.translation.y + dp[1],
                prev.translation.z + dp[2],
            ),
            UnitQuaternion::from_euler_angles(de[0], de[1], de[2]) * prev.rotation,
        );
        let rel = relative_actions(&target(&prev), &target(&next), scale);
        for (frame, a) in [
            (ActionFrame::World, rel.world),
            (ActionFrame::Tcp, rel.gripper_frame),
        ] {
            let six = [a[0], a[1], a[2], a[3], a[4], a[5]];
            let got = apply_relative_action(&prev, &six, frame, scale.0, scale.1);
            let want = isometry(&pose(&next));
            let dp = (got.translation.vector - want.translation.vector).norm();
            let dr = (got.rotation * want.rotation.inverse()).angle();
            assert!(dp < 1e-12, "case {i} {frame:?}: position off by {dp} m");
            assert!(dr < 1e-9, "case {i} {frame:?}: rotation off by {dr} rad");
        }
    }
}
