//! `taco robot check` against `taco sim`: the simulator, rebuilt on the robot seam, passes the
//! conformance check every robot node must pass, over the bus only; and the check fails a
//! robot node that misbehaves (one that does not publish its status).

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use taco_bus::Bus;
use taco_robot::check::{CheckArgs, run_check};
use taco_sim::node::{SimArgs, run};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn taco_sim_passes_the_conformance_check() {
    let (sim_bus, client) = Bus::loopback_pair().await.unwrap();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let sim = tokio::spawn(async move {
        let args = SimArgs::default();
        run(&sim_bus, &args, async {
            let _ = stop_rx.await;
        })
        .await
    });
    let report = run_check(&client, &CheckArgs::default()).await.unwrap();
    let _ = stop_tx.send(());
    let sim = sim.await.unwrap().unwrap();
    let failures: Vec<_> = report.failures().collect();
    assert!(report.passed, "{failures:#?}\n{report:#?}");
    assert_eq!(report.driver.as_deref(), Some("sim"));
    assert_eq!(report.steps.len(), 6);
    assert!(
        (report.state.rate_hz - 30.0).abs() < 3.0,
        "{:?}",
        report.state
    );
    // What the check sent, the sim counted: 10 NaN + 10 gripper-0 payloads do not decode,
    // 10 non-unit quaternions are refused by the guard, the outside target is clamped.
    assert!(sim.commands_malformed >= 20, "{sim:?}");
    assert!(sim.commands_rejected >= 10, "{sim:?}");
    assert!(sim.commands_clamped >= 1, "{sim:?}");
    assert!(report.silence_mode_holding);
    assert!(report.silence_drift_mm < 1.0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_check_refuses_when_no_robot_answers() {
    let (_robotless, client) = Bus::loopback_pair().await.unwrap();
    let args = CheckArgs {
        timeout_s: 1.0,
        ..CheckArgs::default()
    };
    let err = run_check(&client, &args).await.unwrap_err();
    assert!(err.to_string().contains("no robot/state"), "{err}");
}
