//! Operator → teleop → sim over real Zenoh sessions on loopback: `taco sim --operator`
//! publishes the controller, `taco teleop` calibrates from the gesture and sends targets, the
//! sim follows them. Nothing bypasses teleop.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::time::Duration;

use taco_bus::{Bus, Delivery};
use taco_proto::{RobotState, TeleopEventKind, TeleopStatus};
use taco_sim::node::SimArgs;
use taco_teleop::node::TeleopArgs;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_operator_drives_the_sim_through_teleop() {
    let (sim_bus, teleop_bus) = Bus::loopback_pair().await.unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut states = teleop_bus
        .subscriber::<RobotState>(&teleop_bus.keys().robot_state(), Delivery::Queue(4096))
        .await
        .unwrap();
    let mut status = teleop_bus
        .subscriber::<TeleopStatus>(&teleop_bus.keys().teleop_status(), Delivery::Latest)
        .await
        .unwrap();
    let seconds = 12.0;
    let teleop_args = TeleopArgs {
        calibration_dir: dir.path().to_owned(),
        duration_s: Some(seconds),
        ..TeleopArgs::default()
    };
    let tb = teleop_bus.clone();
    let teleop = tokio::spawn(async move {
        taco_teleop::node::run(&tb, &teleop_args, std::future::pending()).await
    });
    let sim_args = SimArgs {
        operator: true,
        seed: 0,
        duration_s: Some(seconds),
        ..SimArgs::default()
    };
    let sim = taco_sim::node::run(&sim_bus, &sim_args, std::future::pending())
        .await
        .unwrap();
    let teleop = tokio::time::timeout(Duration::from_secs(30), teleop)
        .await
        .unwrap()
        .unwrap()
        .unwrap();

    assert!(
        teleop.sent(TeleopEventKind::Calibrated),
        "{:?}",
        teleop.events
    );
    assert!(
        teleop.sent(TeleopEventKind::RecordStart),
        "{:?}",
        teleop.events
    );
    assert!(teleop.sent(TeleopEventKind::Engaged), "{:?}", teleop.events);
    assert!(teleop.commands > 30, "{} commands", teleop.commands);
    assert!(sim.commands_accepted >= teleop.commands / 2, "{sim:?}");
    assert_eq!(sim.commands_rejected, 0);
    assert!(
        dir.path().join("r1.json").exists(),
        "the calibration was not saved"
    );
    let mut first: Option<[f64; 3]> = None;
    let mut travel = 0.0f64;
    while let Some(s) = states.try_recv() {
        let p = s.msg.base_from_tcp.pos_m;
        let f = *first.get_or_insert(p);
        travel = travel.max((0..3).map(|i| (p[i] - f[i]).powi(2)).sum::<f64>().sqrt());
    }
    assert!(travel > 0.05, "the robot moved only {travel} m");
    let st = status.try_recv().unwrap().msg;
    assert_eq!(st.calibration_id, teleop.calibration_id);
}
