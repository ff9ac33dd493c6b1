//! Closed loop: the scripted operator's VR stream, through the teleop state machine, drives the
//! simulator; the oracle checks that the operator's tasks get done. No targets bypass teleop.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::collections::BTreeSet;

use taco_proto::{TeleopEventKind, TeleopState};
use taco_sim::operator::{Operator, OperatorConfig, OperatorEvent, VR_PERIOD_NS};
use taco_sim::oracle::{Facts, completed};
use taco_sim::scene::Scene;
use taco_teleop::{Teleop, TeleopConfig};

#[test]
fn the_operator_through_teleop_completes_its_tasks() {
    let mut scene = Scene::default();
    let mut op = Operator::new(
        OperatorConfig {
            seed: 21,
            ..OperatorConfig::default()
        },
        &scene,
    );
    let mut teleop = Teleop::new(TeleopConfig::default(), None).expect("default safety config");
    let ticks = 10 * 60 * 30;
    let mut tasks = BTreeSet::new();
    let mut intents = 0;
    let mut task_start: Option<Facts> = None;
    let mut op_records = Vec::new();
    let mut teleop_records = Vec::new();
    let mut commands = 0u64;
    for tick in 0..ticks {
        for k in 0..3 {
            let now = (tick * 3 + k) * VR_PERIOD_NS;
            let sample = op.step(now, &scene);
            teleop.on_controller(&sample.vr, now);
            for e in sample.events {
                match e {
                    OperatorEvent::TaskStarted { .. } => {
                        intents += 1;
                        task_start = Some(Facts::of(&scene));
                    }
                    OperatorEvent::TaskEnded => task_start = None,
                    OperatorEvent::RecordStart
                    | OperatorEvent::RecordStop
                    | OperatorEvent::DiscardLast => {
                        op_records.push(e);
                    }
                    OperatorEvent::CalibrationGesture | OperatorEvent::CalibrationRetried => {}
                }
            }
        }
        let now = (tick * 3 + 3) * VR_PERIOD_NS;
        if let Some(cmd) = teleop.tick(now) {
            scene.command(&cmd).unwrap();
            commands += 1;
        }
        scene.step(3 * VR_PERIOD_NS);
        teleop.on_robot_state(&scene.robot_state(now), now);
        for e in teleop.take_events() {
            match e.kind {
                TeleopEventKind::RecordStart => teleop_records.push(OperatorEvent::RecordStart),
                TeleopEventKind::RecordStop => teleop_records.push(OperatorEvent::RecordStop),
                TeleopEventKind::DiscardLast => teleop_records.push(OperatorEvent::DiscardLast),
                _ => {}
            }
        }
        if let Some(start) = &task_start {
            for t in completed(start, &Facts::of(&scene)) {
                tasks.insert(t.name());
            }
        }
    }
    let cal = teleop
        .calibration()
        .expect("the calibration gesture did not calibrate");
    let truth = op.tracking_from_base().rotation.inverse();
    let err_deg = cal.base_from_tracking().angle_to(&truth).to_degrees();
    eprintln!("calibration error {err_deg:.2}°");
    assert!(
        err_deg < 6.0,
        "calibration {err_deg}° off the operator's true frame"
    );
    assert_ne!(teleop.state(), TeleopState::Uncalibrated);
    assert_eq!(
        teleop_records, op_records,
        "teleop saw the operator's menu presses"
    );
    assert!(commands > 10_000, "{commands} commands");
    eprintln!(
        "{} distinct tasks via teleop from {intents} attempts: {tasks:?}",
        tasks.len()
    );
    assert!(
        tasks.len() >= 15,
        "only {} distinct tasks: {tasks:?}",
        tasks.len()
    );
    let c = teleop.filter().counters();
    assert_eq!(
        (c.rejected_inputs, c.stale_inputs, c.tracking_jumps),
        (0, 0, 0),
        "{c:?}"
    );
}
