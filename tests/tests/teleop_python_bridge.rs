//! The reference Python bridge (bridges/python/replay_controller.py, eclipse-zenoh only)
//! replays a recorded controller session into `taco teleop`; teleop calibrates from it and
//! sends targets, which the Python side reads back.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::io::Write as _;
use std::process::Command;
use std::time::Duration;

use taco_bus::{Bus, BusArgs, Delivery};
use taco_proto::{CommandSource, EeCommand, RobotState, WireMessage};
use taco_sim::operator::{Operator, OperatorConfig, VR_PERIOD_NS};
use taco_sim::scene::Scene;
use taco_teleop::node::TeleopArgs;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn python_replays_a_session_and_reads_teleop_targets_back() {
    let python = taco_tests::require_python();
    // A recording: the operator's first 10 s (calibration gesture, record start, engage, move).
    let dir = tempfile::tempdir().unwrap();
    let recording = dir.path().join("session.jsonl");
    {
        let scene = Scene::default();
        let mut op = Operator::new(OperatorConfig::default(), &scene);
        let mut f = std::io::BufWriter::new(std::fs::File::create(&recording).unwrap());
        for i in 0..900u64 {
            let s = op.step(i * VR_PERIOD_NS, &scene);
            f.write_all(&s.vr.encode().unwrap()).unwrap();
            f.write_all(b"\n").unwrap();
        }
    }
    let port = taco_tests::free_port();
    let bus = Bus::open(&BusArgs::loopback(Some(port), &[]))
        .await
        .unwrap();
    // A robot that reports where it is, so teleop may engage.
    let state_pub = bus
        .publisher::<RobotState>(&bus.keys().robot_state())
        .await
        .unwrap();
    let mut cmds = bus
        .subscriber::<EeCommand>(&bus.keys().robot_cmd(), Delivery::Queue(4096))
        .await
        .unwrap();
    let teleop_args = TeleopArgs {
        calibration_dir: dir.path().join("calibration"),
        duration_s: Some(60.0),
        ..TeleopArgs::default()
    };
    let tb = bus.clone();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let teleop = tokio::spawn(async move {
        taco_teleop::node::run(&tb, &teleop_args, async {
            let _ = stop_rx.await;
        })
        .await
    });
    let script = taco_tests::workspace_root().join("bridges/python/replay_controller.py");
    let mut command = Command::new(&python);
    command
        .arg(&script)
        .arg(&recording)
        .arg("--connect")
        .arg(format!("tcp/127.0.0.1:{port}"))
        .arg("--print-commands");
    let child = tokio::task::spawn_blocking(move || command.output());
    tokio::pin!(child);
    let home = Scene::default().robot_state(0).base_from_tcp;
    let output = loop {
        let state = RobotState {
            stamp_ns: taco_proto::now_ns(),
            base_from_tcp: home,
            ..Scene::default().robot_state(0)
        };
        state_pub.put(&state).await.unwrap();
        tokio::select! {
            out = &mut child => break out.unwrap().unwrap(),
            () = tokio::time::sleep(Duration::from_millis(33)) => {}
        }
    };
    stop_tx.send(()).unwrap();
    let report = tokio::time::timeout(Duration::from_secs(10), teleop)
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    assert!(
        output.status.success(),
        "python failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(
        report.calibration_id.is_some(),
        "teleop did not calibrate: {:?}",
        report.events
    );
    assert!(report.commands > 10, "{report:?}");
    // What Python printed are teleop's EeCommands, decodable by our own decoder.
    let stdout = String::from_utf8(output.stdout).unwrap();
    let from_python: Vec<EeCommand> = stdout
        .lines()
        .map(|l| EeCommand::decode(l.as_bytes()).unwrap())
        .collect();
    assert!(
        from_python.len() as u64 > report.commands / 2,
        "{} of {}",
        from_python.len(),
        report.commands
    );
    assert!(
        from_python
            .iter()
            .all(|c| c.source == CommandSource::Teleop)
    );
    let mut rust_side = 0;
    while cmds.try_recv().is_some() {
        rust_side += 1;
    }
    assert!(rust_side > 0);
}
