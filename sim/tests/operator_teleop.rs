//! The operator as a person at a headset: it waits for a teleop service before calibrating,
//! does the gesture again while teleop still says uncalibrated, starts its episode once
//! teleop is calibrated, and on `wind_down` stops the episode it is recording.

use taco_sim::operator::{Operator, OperatorConfig, OperatorEvent, TeleopView, VR_PERIOD_NS};
use taco_sim::scene::Scene;

/// Steps `seconds` of operator time with teleop showing `view`; the events and whether the
/// grip or the menu was ever pressed.
fn run(
    op: &mut Operator,
    scene: &Scene,
    view: TeleopView,
    seconds: f64,
) -> (Vec<OperatorEvent>, bool) {
    let mut events = Vec::new();
    let mut pressed = false;
    let steps = (seconds * 1e9 / VR_PERIOD_NS as f64) as u64;
    for i in 0..steps {
        op.see_teleop(view);
        let s = op.step(i * VR_PERIOD_NS, scene);
        pressed |= s.vr.grip || s.vr.menu;
        events.extend(s.events);
    }
    (events, pressed)
}

#[test]
fn it_waits_for_teleop_redoes_the_gesture_and_stops_its_episode() {
    let scene = Scene::default();
    let mut op = Operator::new(
        OperatorConfig {
            seed: 5,
            episode_s: (5.0, 6.0),
            ..OperatorConfig::default()
        },
        &scene,
    );
    op.watch_teleop();

    // No teleop: the hand rests, no button is touched.
    let (events, pressed) = run(&mut op, &scene, TeleopView::Absent, 10.0);
    assert!(events.is_empty(), "{events:?}");
    assert!(!pressed, "a button was pressed with nobody listening");

    // Teleop up but it never calibrates: the gesture, then again.
    let (events, _) = run(&mut op, &scene, TeleopView::Uncalibrated, 20.0);
    let gestures = events
        .iter()
        .filter(|e| **e == OperatorEvent::CalibrationGesture)
        .count();
    assert!(gestures >= 2, "{events:?}");
    assert!(
        events.contains(&OperatorEvent::CalibrationRetried),
        "{events:?}"
    );
    assert!(!events.contains(&OperatorEvent::RecordStart), "{events:?}");

    // Calibrated: the episode starts.
    let (events, _) = run(&mut op, &scene, TeleopView::Calibrated, 12.0);
    assert!(events.contains(&OperatorEvent::RecordStart), "{events:?}");

    // Without a teleop to watch, the operator starts at once (the fast generator's case).
    let mut blind = Operator::new(OperatorConfig::default(), &scene);
    let (events, pressed) = run(&mut blind, &scene, TeleopView::Absent, 6.0);
    assert!(
        pressed && events.contains(&OperatorEvent::CalibrationGesture),
        "{events:?}"
    );

    // Winding down mid-episode stops the recording with a menu press, then nothing more.
    let mut op = Operator::new(
        OperatorConfig {
            seed: 6,
            episode_s: (60.0, 60.0),
            ..OperatorConfig::default()
        },
        &scene,
    );
    let (events, _) = run(&mut op, &scene, TeleopView::Calibrated, 15.0);
    assert!(events.contains(&OperatorEvent::RecordStart), "{events:?}");
    assert!(op.is_recording());
    op.wind_down();
    let (events, _) = run(&mut op, &scene, TeleopView::Calibrated, 3.0);
    assert_eq!(events, vec![OperatorEvent::RecordStop]);
    assert!(!op.is_recording());
    assert!(!op.is_engaged());
}
