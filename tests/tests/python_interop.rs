//! A non-Rust client speaks the protocol: a Python bridge (eclipse-zenoh, plain json) publishes
//! controller samples that our decoder accepts, and decodes the RobotState we publish.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::process::{Command, Stdio};
use std::time::Duration;

use taco_bus::{Bus, BusArgs, Delivery};
use taco_proto::{RobotState, VrControllerState, examples};

#[tokio::test(flavor = "multi_thread")]
async fn python_bridge_round_trip() {
    let python = taco_tests::require_python();
    let port = taco_tests::free_port();
    let bus = Bus::open(&BusArgs::loopback(Some(port), &[]))
        .await
        .unwrap();
    let mut controller = bus
        .subscriber::<VrControllerState>(&bus.keys().vr_controller(), Delivery::Queue(256))
        .await
        .unwrap();
    let state_pub = bus
        .publisher::<RobotState>(&bus.keys().robot_state())
        .await
        .unwrap();

    let script = taco_tests::workspace_root().join("tests/python/bridge_interop.py");
    let child = Command::new(&python)
        .arg(&script)
        .arg(format!("tcp/127.0.0.1:{port}"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();

    // The first well-formed sample from Python decodes through the same path as Rust's own.
    let first = tokio::time::timeout(Duration::from_secs(30), controller.recv())
        .await
        .expect("no controller sample from Python")
        .unwrap();
    assert!(first.msg.seq >= 1);
    assert_eq!(first.msg.trigger, 0.5);
    assert_eq!(
        first.msg.tracking_from_controller.quat_xyzw,
        [0.0, 0.0, 0.0, 1.0]
    );

    // Answer until Python has heard us (it exits as soon as it has).
    let mut state = examples::robot_state();
    let wait = tokio::task::spawn_blocking(move || child.wait_with_output());
    tokio::pin!(wait);
    let output = loop {
        state.seq += 1;
        state_pub.put(&state).await.unwrap();
        tokio::select! {
            out = &mut wait => break out.unwrap().unwrap(),
            () = tokio::time::sleep(Duration::from_millis(20)) => {}
        }
        assert!(state.seq < 2000, "Python never received a RobotState");
    };
    assert!(
        output.status.success(),
        "python failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let echoed: RobotState = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(echoed.base_from_tcp, examples::robot_state().base_from_tcp);
    assert_eq!(
        echoed.joint_positions_rad,
        examples::robot_state().joint_positions_rad
    );

    // The NaN sample Python sent first was counted and skipped.
    while controller.try_recv().is_some() {}
    assert!(
        controller.stats().malformed >= 1,
        "the NaN sample was not counted: {:?}",
        controller.stats()
    );
    bus.close().await.unwrap();
}
