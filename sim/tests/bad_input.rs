//! No command can make the simulator panic or leave its state non-finite: thousands of random
//! commands, most of them garbage (NaN, inf, huge, zero and non-unit quaternions, bad gripper
//! values), interleaved with valid ones, stepped with odd time steps.

use taco_proto::{CommandSource, EeCommand, Pose};
use taco_sim::cameras::Cameras;
use taco_sim::ik;
use taco_sim::rng::Rng;
use taco_sim::scene::Scene;

fn wild(r: &mut Rng) -> f64 {
    match r.index(8) {
        0 => f64::NAN,
        1 => f64::INFINITY,
        2 => f64::NEG_INFINITY,
        3 => r.range(-1e300, 1e300),
        4 => 0.0,
        _ => r.range(-1.0, 1.0),
    }
}

#[test]
fn random_and_garbage_commands_never_break_the_scene() {
    let mut r = Rng::new(99);
    let mut scene = Scene::default();
    let mut cams = Cameras::new();
    let (mut accepted, mut rejected) = (0, 0);
    for i in 0..4000 {
        let cmd = EeCommand {
            stamp_ns: r.next_u64(),
            seq: i,
            base_from_tcp: Pose {
                pos_m: [wild(&mut r), wild(&mut r), wild(&mut r)],
                quat_xyzw: [wild(&mut r), wild(&mut r), wild(&mut r), wild(&mut r)],
            },
            gripper_action: [1, -1, 0, 7, i8::MIN][r.index(5)],
            source: CommandSource::Teleop,
        };
        match scene.command(&cmd) {
            Ok(()) => accepted += 1,
            Err(_) => rejected += 1,
        }
        // Sometimes a valid target, so the robot really moves around.
        if r.chance(0.3) {
            let q = taco_sim::scene::down_with_yaw(r.range(-3.0, 3.0));
            let ok = EeCommand {
                base_from_tcp: Pose {
                    pos_m: [r.range(0.1, 0.9), r.range(-0.5, 0.5), r.range(-0.1, 0.7)],
                    quat_xyzw: [q.i, q.j, q.k, q.w],
                },
                gripper_action: if r.chance(0.5) { 1 } else { -1 },
                ..cmd
            };
            scene.command(&ok).unwrap();
        }
        let dt_ns = [0, 1, 33_333_333, 500_000_000, u64::MAX / 4][r.index(5)];
        scene.step(dt_ns);
        let snap = scene.snapshot(0);
        let p = snap.base_from_tcp.pos_m;
        assert!(p.iter().all(|v| v.is_finite()), "tick {i}: TCP {p:?}");
        assert!(
            snap.objects
                .iter()
                .all(|o| o.base_from_object.pos_m.iter().all(|v| v.is_finite()))
        );
        for (j, q) in snap.arm_joints_rad.iter().enumerate() {
            assert!(
                q.is_finite() && *q >= ik::LOWER_RAD[j] - 1e-9 && *q <= ik::UPPER_RAD[j] + 1e-9
            );
        }
        if i % 500 == 0 {
            cams.render(&scene);
        }
    }
    let counters = scene.robot().arm().counters();
    assert!(
        rejected > 3000,
        "only {rejected} of the garbage commands rejected"
    );
    assert_eq!(counters.rejected, rejected);
    assert!(counters.accepted > 1000 + accepted, "{counters:?}");
    assert!(counters.clamped > 100, "{counters:?}");
}
