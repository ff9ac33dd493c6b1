//! The teleop math and state machine, driven directly: calibration, clutch, gripper, menu and
//! every safety rule.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use taco_proto::{Pose, RobotState, TeleopEvent, TeleopEventKind, TeleopState, VrControllerState};
use taco_teleop::{Calibration, CalibrationError, Teleop, TeleopConfig};

const MS: u64 = 1_000_000;

/// Tracking from base: base x → tracking −z rotated by `yaw` about y (up), base z → tracking y.
fn tracking_from_base(yaw: f64) -> UnitQuaternion<f64> {
    let axes = Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, -1.0, 0.0, //
        0.0, 0.0, 1.0, //
        -1.0, 0.0, 0.0,
    ));
    UnitQuaternion::from_axis_angle(&Vector3::y_axis(), yaw)
        * UnitQuaternion::from_rotation_matrix(&axes)
}

fn sample(
    seq: u64,
    hand: &Isometry3<f64>,
    grip: bool,
    menu: bool,
    trigger: f64,
) -> VrControllerState {
    VrControllerState {
        stamp_ns: seq * 11 * MS,
        seq,
        tracking_from_controller: taco_proto::na::pose(hand),
        tracking_valid: true,
        grip,
        menu,
        trigger,
        trackpad: [0.0, 0.0],
        trackpad_pressed: false,
    }
}

fn robot_state(p: [f64; 3]) -> RobotState {
    RobotState {
        stamp_ns: 0,
        seq: 1,
        base_from_tcp: Pose {
            pos_m: p,
            quat_xyzw: [1.0, 0.0, 0.0, 0.0],
        },
        gripper_width_m: 0.08,
        joint_positions_rad: [0.0; 7],
        gripper_action: -1,
    }
}

#[test]
fn calibration_recovers_the_robot_frame_for_any_yaw_and_offset() {
    let mut x: u64 = 12345;
    let mut next = || {
        x = x
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (x >> 11) as f64 / (1u64 << 53) as f64
    };
    for _ in 0..200 {
        let yaw = (next() - 0.5) * 2.0 * std::f64::consts::PI;
        let t_b = tracking_from_base(yaw);
        let start = [next() * 4.0 - 2.0, 0.8 + next() * 0.5, next() * 4.0 - 2.0];
        let len = 0.06 + next() * 0.3;
        // Along the robot's +x, with some vertical motion, which calibration ignores.
        let d = t_b * Vector3::new(len, 0.0, 0.0) + Vector3::new(0.0, next() * 0.05, 0.0);
        let end = [start[0] + d.x, start[1] + d.y, start[2] + d.z];
        let cal = Calibration::from_gesture("r1", start, end, 1).unwrap();
        let err = cal.base_from_tracking().angle_to(&t_b.inverse());
        assert!(err < 1e-9, "yaw {yaw}: {err} rad off");
        assert!((cal.displacement_m - len).abs() < 1e-9);
    }
    let short = Calibration::from_gesture("r1", [0.0; 3], [0.03, 0.2, 0.03], 1);
    assert!(
        matches!(short, Err(CalibrationError::TooShort { .. })),
        "{short:?}"
    );
    assert!(short.unwrap_err().to_string().contains("at least 0.05 m"));
    assert!(Calibration::from_gesture("r1", [f64::NAN; 3], [0.0; 3], 1).is_err());
}

#[test]
fn a_calibration_is_saved_per_robot_and_reloaded() {
    let dir = tempfile::tempdir().unwrap();
    let cal = Calibration::from_gesture("r7", [0.0; 3], [0.2, 0.0, -0.1], 42).unwrap();
    let path = cal.save(dir.path()).unwrap();
    assert!(path.ends_with("r7.json"));
    assert_eq!(
        Calibration::load(dir.path(), "r7").unwrap(),
        Some(cal.clone())
    );
    assert_eq!(Calibration::load(dir.path(), "r8").unwrap(), None);
    std::fs::write(dir.path().join("r9.json"), b"{not json").unwrap();
    assert!(Calibration::load(dir.path(), "r9").is_err());

    // What the node starts with: the saved one, none with --recalibrate, none when unusable.
    let mut args = taco_teleop::node::TeleopArgs {
        calibration_dir: dir.path().to_owned(),
        ..Default::default()
    };
    assert_eq!(args.starting_calibration("r7"), Some(cal));
    assert_eq!(args.starting_calibration("r9"), None);
    args.recalibrate = true;
    assert_eq!(args.starting_calibration("r7"), None);
}

/// A teleop calibrated by the gesture with the given VR heading; returns it and the next seq.
fn calibrated(yaw: f64) -> (Teleop, u64, UnitQuaternion<f64>) {
    let t_b = tracking_from_base(yaw);
    let mut t = Teleop::new(TeleopConfig::default(), None).expect("default safety config");
    assert_eq!(t.state(), TeleopState::Uncalibrated);
    let rest = Isometry3::from_parts(
        Translation3::new(0.3, 1.1, -0.2),
        UnitQuaternion::identity(),
    );
    // The first sample only sets the button state: a press is an edge after it.
    t.on_controller(&sample(0, &rest, false, false, 0.0), 0);
    let mut seq = 1;
    t.on_controller(&sample(seq, &rest, true, false, 0.0), seq * 11 * MS);
    seq += 1;
    assert_eq!(t.state(), TeleopState::Calibrating);
    t.on_controller(&sample(seq, &rest, false, false, 0.0), seq * 11 * MS);
    seq += 1;
    let moved = Isometry3::from_parts(
        Translation3::from(rest.translation.vector + t_b * Vector3::new(0.2, 0.0, 0.0)),
        rest.rotation,
    );
    t.on_controller(&sample(seq, &moved, false, true, 0.0), seq * 11 * MS);
    seq += 1;
    assert_eq!(t.state(), TeleopState::Idle);
    // Releasing the calibration's menu press does not start a recording.
    t.on_controller(&sample(seq, &moved, false, false, 0.0), seq * 11 * MS);
    seq += 1;
    assert!(!t.recording());
    let kinds: Vec<_> = t.take_events().iter().map(|e| e.kind).collect();
    assert_eq!(kinds, [TeleopEventKind::Calibrated]);
    (t, seq, t_b)
}

#[test]
fn a_short_calibration_move_is_refused_with_a_clear_status() {
    let mut t = Teleop::new(TeleopConfig::default(), None).expect("default safety config");
    let hand = Isometry3::translation(0.0, 1.0, 0.0);
    t.on_controller(&sample(0, &hand, false, false, 0.0), 0);
    t.on_controller(&sample(1, &hand, true, false, 0.0), 11 * MS);
    t.on_controller(&sample(2, &hand, false, false, 0.0), 22 * MS);
    let near = Isometry3::translation(0.03, 1.0, 0.02);
    t.on_controller(&sample(3, &near, false, true, 0.0), 33 * MS);
    assert_eq!(t.state(), TeleopState::Uncalibrated);
    let status = t.status(40 * MS);
    assert!(status.message.unwrap().contains("0.05 m"));
    assert!(status.calibration_id.is_none());
}

#[test]
fn the_clutch_maps_motion_and_reengaging_never_jumps() {
    let yaw = 2.1;
    let (mut t, mut seq, t_b) = calibrated(yaw);
    let mut now = seq * 11 * MS;
    let tcp0 = [0.45, 0.0, 0.3];
    t.on_robot_state(&robot_state(tcp0), now);
    let hand0 = Isometry3::from_parts(
        Translation3::new(-0.4, 1.0, 0.5),
        UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
    );
    t.on_controller(&sample(seq, &hand0, true, false, 0.0), now);
    seq += 1;
    assert_eq!(t.state(), TeleopState::Engaged);
    let first = t.tick(now).unwrap();
    assert_eq!(
        first.base_from_tcp.pos_m, tcp0,
        "engaging starts at the measured TCP"
    );
    // Move the hand 2 cm along the robot's +y and turn it 0.1 rad about the robot's z.
    let hand1 = Isometry3::from_parts(
        Translation3::from(hand0.translation.vector + t_b * Vector3::new(0.0, 0.02, 0.0)),
        UnitQuaternion::from_axis_angle(&(t_b * Vector3::z_axis()), 0.1) * hand0.rotation,
    );
    now += 11 * MS;
    t.on_controller(&sample(seq, &hand1, true, false, 0.0), now);
    seq += 1;
    let cmd = t.tick(now).unwrap();
    let p = cmd.base_from_tcp.pos_m;
    assert!(
        (p[0] - tcp0[0]).abs() < 1e-9
            && (p[1] - 0.02).abs() < 1e-9
            && (p[2] - tcp0[2]).abs() < 1e-9,
        "{p:?}"
    );
    let q = cmd.base_from_tcp.quat_xyzw;
    let rot = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]));
    let expected = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.1)
        * UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(0.0, 1.0, 0.0, 0.0));
    assert!(rot.angle_to(&expected) < 1e-9);

    // Release: nothing is sent; move the hand far away; re-engage: no jump.
    now += 11 * MS;
    t.on_controller(&sample(seq, &hand1, false, false, 0.0), now);
    seq += 1;
    assert_eq!(t.state(), TeleopState::Idle);
    assert!(t.tick(now).is_none());
    let far = Isometry3::translation(1.0, 1.3, -1.0);
    now += 11 * MS;
    t.on_robot_state(&robot_state([0.45, 0.02, 0.3]), now);
    t.on_controller(&sample(seq, &far, false, false, 0.0), now);
    seq += 1;
    now += 11 * MS;
    t.on_controller(&sample(seq, &far, true, false, 0.0), now);
    let again = t.tick(now).unwrap();
    assert_eq!(again.base_from_tcp.pos_m, [0.45, 0.02, 0.3]);
    let kinds: Vec<_> = t.take_events().iter().map(|e| e.kind).collect();
    assert_eq!(
        kinds,
        [
            TeleopEventKind::Engaged,
            TeleopEventKind::Released,
            TeleopEventKind::Engaged
        ]
    );
}

#[test]
fn the_controller_is_placed_in_the_base_frame_by_the_clutch() {
    let (mut t, mut seq, t_b) = calibrated(0.7);
    let mut now = seq * 11 * MS;
    assert!(
        t.base_from_controller().is_none(),
        "no clutch yet: no origin"
    );
    let tcp0 = [0.4, -0.1, 0.25];
    t.on_robot_state(&robot_state(tcp0), now);
    let hand0 = Isometry3::from_parts(
        Translation3::new(0.2, 1.0, 0.1),
        UnitQuaternion::from_euler_angles(0.3, -0.2, 0.1),
    );
    t.on_controller(&sample(seq, &hand0, true, false, 0.0), now);
    seq += 1;
    let at_clutch = t.base_from_controller().unwrap();
    assert!((at_clutch.translation.vector - Vector3::from(tcp0)).norm() < 1e-12);
    // Its axes are the controller's, turned into base axes by the calibration.
    let expected = t_b.inverse() * hand0.rotation;
    assert!(at_clutch.rotation.angle_to(&expected) < 1e-12);

    // Released, the hand moves 10 cm along the robot's +z: the controller follows, the
    // placement stays the clutch's.
    now += 11 * MS;
    t.on_controller(&sample(seq, &hand0, false, false, 0.0), now);
    seq += 1;
    let up = Isometry3::from_parts(
        Translation3::from(hand0.translation.vector + t_b * Vector3::new(0.0, 0.0, 0.1)),
        hand0.rotation,
    );
    now += 11 * MS;
    t.on_controller(&sample(seq, &up, false, false, 0.0), now);
    seq += 1;
    let moved = t.base_from_controller().unwrap();
    let d = moved.translation.vector - at_clutch.translation.vector;
    assert!((d - Vector3::new(0.0, 0.0, 0.1)).norm() < 1e-12, "{d:?}");

    // Lost tracking: nothing to show.
    let mut lost = sample(seq, &up, false, false, 0.0);
    lost.tracking_valid = false;
    t.on_controller(&lost, now + 11 * MS);
    assert!(t.base_from_controller().is_none());
}

#[test]
fn a_grip_already_held_at_start_is_not_a_press() {
    let cal = Calibration::from_gesture("r1", [0.0; 3], [0.2, 0.0, 0.0], 1).unwrap();
    let mut t = Teleop::new(TeleopConfig::default(), Some(cal)).expect("default safety config");
    t.on_robot_state(&robot_state([0.45, 0.0, 0.3]), 0);
    let hand = Isometry3::translation(0.0, 1.0, 0.0);
    t.on_controller(&sample(1, &hand, true, true, 0.0), MS);
    assert_eq!(t.state(), TeleopState::Idle);
    assert!(t.take_events().is_empty());
}

#[test]
fn lost_tracking_under_a_held_grip_disengages() {
    let (mut t, seq, _) = calibrated(0.0);
    let now = seq * 11 * MS;
    let hand = Isometry3::translation(0.0, 1.0, 0.0);
    t.on_robot_state(&robot_state([0.45, 0.0, 0.3]), now);
    t.on_controller(&sample(seq, &hand, true, false, 0.0), now);
    assert_eq!(t.state(), TeleopState::Engaged);
    let mut lost = sample(seq + 1, &hand, true, false, 0.0);
    lost.tracking_valid = false;
    for i in 1..=15 {
        t.on_controller(&lost, now + i * 11 * MS);
    }
    assert!(t.tick(now + 15 * 11 * MS).is_none());
    assert_eq!(t.state(), TeleopState::Idle);
}

#[test]
fn trigger_hysteresis_and_menu_press_and_hold() {
    let (mut t, mut seq, _) = calibrated(0.0);
    let mut now = seq * 11 * MS;
    let hand = Isometry3::translation(0.0, 1.0, 0.0);
    t.on_robot_state(&robot_state([0.45, 0.0, 0.3]), now);
    t.on_controller(&sample(seq, &hand, true, false, 0.0), now);
    let mut grip = |t: &mut Teleop, trigger: f64, menu: bool, dt_ms: u64| {
        seq += 1;
        now += dt_ms * MS;
        t.on_robot_state(&robot_state([0.45, 0.0, 0.3]), now);
        t.on_controller(&sample(seq, &hand, true, menu, trigger), now);
        t.tick(now).map(|c| c.gripper_action)
    };
    assert_eq!(grip(&mut t, 0.5, false, 10), Some(-1));
    assert_eq!(grip(&mut t, 0.7, false, 10), Some(1));
    assert_eq!(grip(&mut t, 0.5, false, 10), Some(1), "hysteresis holds");
    assert_eq!(grip(&mut t, 0.3, false, 10), Some(-1));
    t.take_events();
    // A short press toggles recording on release.
    grip(&mut t, 0.0, true, 10);
    grip(&mut t, 0.0, false, 200);
    assert!(t.recording());
    // A 2 s hold discards the last episode and does not toggle.
    grip(&mut t, 0.0, true, 10);
    for _ in 0..25 {
        grip(&mut t, 0.0, true, 90);
    }
    grip(&mut t, 0.0, false, 10);
    assert!(t.recording());
    let events = t.take_events();
    let kinds: Vec<_> = events.iter().map(|e| e.kind).collect();
    assert_eq!(
        kinds,
        [TeleopEventKind::RecordStart, TeleopEventKind::DiscardLast]
    );
    // The dashboard's stop button: recording follows it, and the next press starts again.
    let web_stop = TeleopEvent {
        stamp_ns: 1,
        seq: 1,
        kind: TeleopEventKind::RecordStop,
        origin: "web".into(),
        detail: Default::default(),
    };
    t.on_record_event(&TeleopEvent {
        origin: "teleop".into(),
        ..web_stop.clone()
    });
    assert!(t.recording(), "teleop's own events are not applied twice");
    t.on_record_event(&web_stop);
    assert!(!t.recording() && t.status_changed());
    assert!(!t.status(1).recording);
    grip(&mut t, 0.0, true, 10);
    grip(&mut t, 0.0, false, 200);
    assert!(t.recording());
    assert_eq!(t.take_events()[0].kind, TeleopEventKind::RecordStart);
    // record_start carries the whole calibration, so each episode records its frame.
    let cal = t.calibration().unwrap();
    let start = &events[0].detail;
    assert_eq!(start["calibration_id"], cal.id);
    assert_eq!(start["yaw_rad"].parse::<f64>().unwrap(), cal.yaw_rad);
    assert_eq!(
        start["base_from_tracking_xyzw"],
        format!("{:?}", cal.base_from_tracking_xyzw)
    );
}

#[test]
fn every_safety_rule_triggers_and_counts() {
    let (mut t, mut seq, t_b) = calibrated(0.7);
    let mut now = seq * 11 * MS;
    let hand = Isometry3::translation(0.0, 1.0, 0.0);

    // No robot state yet: engaging is refused.
    t.on_controller(&sample(seq, &hand, true, false, 0.0), now);
    seq += 1;
    assert_eq!(t.state(), TeleopState::Idle);
    assert_eq!(t.filter().counters().refused_engages, 1);
    t.on_controller(&sample(seq, &hand, false, false, 0.0), now);
    seq += 1;

    t.on_robot_state(&robot_state([0.45, 0.0, 0.3]), now);
    t.on_controller(&sample(seq, &hand, true, false, 0.0), now);
    seq += 1;
    assert_eq!(t.state(), TeleopState::Engaged);

    // A NaN sample is rejected; a non-unit quaternion too.
    let mut bad = sample(seq, &hand, true, false, 0.0);
    bad.tracking_from_controller.pos_m[0] = f64::NAN;
    t.on_controller(&bad, now);
    bad.tracking_from_controller.pos_m[0] = 0.0;
    bad.tracking_from_controller.quat_xyzw = [0.0, 0.0, 0.0, 1.5];
    t.on_controller(&bad, now);
    assert_eq!(t.filter().counters().rejected_inputs, 2);

    // A 10 cm move in one sample: step-clamped to 3 cm per tick.
    let step = |v: Vector3<f64>| {
        Isometry3::from_parts(
            Translation3::from(hand.translation.vector + t_b * v),
            hand.rotation,
        )
    };
    now += 11 * MS;
    t.on_controller(
        &sample(seq, &step(Vector3::new(0.04, 0.0, 0.0)), true, false, 0.0),
        now,
    );
    seq += 1;
    let c = t.tick(now).unwrap();
    assert!(
        (c.base_from_tcp.pos_m[0] - 0.48).abs() < 1e-9,
        "{:?}",
        c.base_from_tcp.pos_m
    );
    assert_eq!(t.filter().counters().step_clamps, 1);
    // Beyond the workspace (x ≤ 0.8): clamped.
    for i in 1..=10 {
        now += 11 * MS;
        t.on_controller(
            &sample(
                seq,
                &step(Vector3::new(0.04 + 0.04 * f64::from(i), 0.0, 0.0)),
                true,
                false,
                0.0,
            ),
            now,
        );
        seq += 1;
    }
    for _ in 0..20 {
        t.tick(now);
    }
    let c = t.tick(now).unwrap();
    assert!(
        (c.base_from_tcp.pos_m[0] - 0.8).abs() < 1e-9,
        "{:?}",
        c.base_from_tcp.pos_m
    );
    assert!(t.filter().counters().workspace_clamps > 0);
    // A 10 cm tracking jump freezes the target.
    now += 11 * MS;
    t.on_controller(
        &sample(seq, &step(Vector3::new(0.0, 0.5, 0.0)), true, false, 0.0),
        now,
    );
    seq += 1;
    let frozen = t.tick(now).unwrap();
    assert_eq!(frozen.base_from_tcp.pos_m, c.base_from_tcp.pos_m);
    assert_eq!(t.filter().counters().tracking_jumps, 1);
    // No sample for 150 ms: disengaged.
    now += 150 * MS;
    assert!(t.tick(now).is_none());
    assert_eq!(t.state(), TeleopState::Idle);
    assert_eq!(t.filter().counters().stale_inputs, 1);
    let kinds: Vec<_> = t.take_events().iter().map(|e| e.kind).collect();
    assert!(kinds.contains(&TeleopEventKind::Frozen));
    assert!(kinds.contains(&TeleopEventKind::Clamped));
    assert_eq!(kinds.last(), Some(&TeleopEventKind::Released));
    let status = t.status(now);
    assert_eq!(status.counters.stale_inputs, 1);
    let _ = seq;
}

#[test]
fn unusable_safety_settings_are_refused_before_anything_runs() {
    use taco_teleop::{SafetyConfig, SafetyConfigError, SafetyFilter, Workspace};
    assert!(SafetyFilter::new(SafetyConfig::default()).is_ok());
    let with = |f: &dyn Fn(&mut SafetyConfig)| {
        let mut c = SafetyConfig::default();
        f(&mut c);
        SafetyFilter::new(c).unwrap_err()
    };
    assert_eq!(
        with(&|c| c.max_step_m = 0.0),
        SafetyConfigError::NotPositive {
            field: "max_step_m",
            value: 0.0
        }
    );
    assert!(matches!(
        with(&|c| c.stale_after_ms = f64::NAN),
        SafetyConfigError::NotPositive {
            field: "stale_after_ms",
            ..
        }
    ));
    // A box whose min exceeds its max would make `clamp` panic mid-session.
    let inverted = with(&|c| {
        c.workspace = Workspace::Box {
            min_m: [0.8, -0.45, 0.0],
            max_m: [0.2, 0.45, 0.6],
        }
    });
    assert!(inverted.to_string().contains("box"), "{inverted}");
    assert!(matches!(
        with(&|c| {
            c.workspace = Workspace::Cylinder {
                r_min_m: 0.5,
                r_max_m: 0.3,
                z_min_m: 0.0,
                z_max_m: 0.6,
            }
        }),
        SafetyConfigError::EmptyWorkspace {
            what: "cylinder",
            ..
        }
    ));
    // The service refuses them too: nothing is built on an unusable filter.
    let mut config = TeleopConfig::default();
    config.safety.jump_m = -1.0;
    assert!(Teleop::new(config, None).is_err());
}
