//! The node runner on loopback with a driver that records what it is handed: commands pass
//! the guard (refused, clamped, counted in `robot/status`), a silent stream turns into a hold,
//! the next command resumes, and a driver fault is reported with no state published as fresh.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::sync::{Arc, Mutex};
use std::time::Duration;

use taco_bus::{Bus, Delivery};
use taco_proto::{
    CommandSource, EeCommand, Pose, RobotMode, RobotState, RobotStatus, WireMessage as _,
};
use taco_robot::{
    DriverFault, DriverHealth, GuardedCommand, Output, RobotDriver, RunnerConfig, run,
};

#[derive(Debug, Default)]
struct Log {
    commands: Vec<(GuardedCommand, bool)>,
    holds: u32,
    fault: Option<String>,
}

struct Recorder(Arc<Mutex<Log>>);

impl RobotDriver for Recorder {
    fn name(&self) -> &str {
        "recorder"
    }
    fn command(&mut self, command: &GuardedCommand, resumed: bool) {
        self.0.lock().unwrap().commands.push((*command, resumed));
    }
    fn hold(&mut self) {
        self.0.lock().unwrap().holds += 1;
    }
    fn step(
        &mut self,
        stamp_ns: u64,
        _dt_ns: u64,
        _out: &mut Vec<Output>,
    ) -> Result<Option<RobotState>, DriverFault> {
        if let Some(f) = &self.0.lock().unwrap().fault {
            return Err(DriverFault(f.clone()));
        }
        Ok(Some(RobotState {
            stamp_ns,
            seq: 0,
            base_from_tcp: Pose {
                pos_m: [0.5, 0.0, 0.3],
                quat_xyzw: [1.0, 0.0, 0.0, 0.0],
            },
            gripper_width_m: 0.08,
            joint_positions_rad: [0.0; 7],
            gripper_action: -1,
        }))
    }
    fn health(&self) -> DriverHealth {
        DriverHealth::default()
    }
}

fn cmd(pos_m: [f64; 3], quat_xyzw: [f64; 4]) -> EeCommand {
    EeCommand {
        stamp_ns: taco_proto::now_ns(),
        seq: 1,
        base_from_tcp: Pose { pos_m, quat_xyzw },
        gripper_action: 1,
        source: CommandSource::Script,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn guard_staleness_and_faults_through_the_runner() {
    let (node_bus, client) = Bus::loopback_pair().await.unwrap();
    let keys = client.keys().clone();
    let log = Arc::new(Mutex::new(Log::default()));
    let mut driver = Recorder(Arc::clone(&log));
    let mut status = client
        .subscriber::<RobotStatus>(&keys.robot_status(), Delivery::Queue(1024))
        .await
        .unwrap();
    let mut states = client
        .subscriber::<RobotState>(&keys.robot_state(), Delivery::Queue(1024))
        .await
        .unwrap();
    let config = RunnerConfig {
        duration_s: Some(4.0),
        ..RunnerConfig::default()
    };
    let node =
        tokio::spawn(
            async move { run(&node_bus, &mut driver, &config, std::future::pending()).await },
        );
    let cmd_pub = client
        .publisher::<EeCommand>(&keys.robot_cmd())
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;

    let down = [1.0, 0.0, 0.0, 0.0];
    for _ in 0..5 {
        cmd_pub.put(&cmd([0.5, 0.0, 0.3], down)).await.unwrap();
        tokio::time::sleep(Duration::from_millis(33)).await;
    }
    cmd_pub
        .put(&cmd([0.5, 0.0, 0.3], [1.0, 1.0, 0.0, 0.0]))
        .await
        .unwrap();
    cmd_pub.put(&cmd([3.0, 0.0, 0.3], down)).await.unwrap();
    cmd_pub
        .put_encoded(b"{\"not\": \"a command\"}".to_vec())
        .await
        .unwrap();
    // Silence: past the 200 ms stale limit.
    tokio::time::sleep(Duration::from_millis(600)).await;
    cmd_pub.put(&cmd([0.5, 0.1, 0.3], down)).await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    log.lock().unwrap().fault = Some("reflex: cartesian_reflex".into());
    tokio::time::sleep(Duration::from_millis(500)).await;
    let mut states_before_clear = 0;
    while states.try_recv().is_some() {
        states_before_clear += 1;
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    let states_in_fault = std::iter::from_fn(|| states.try_recv()).count();
    log.lock().unwrap().fault = None;
    let report = node.await.unwrap().unwrap();

    let seen: Vec<RobotStatus> = std::iter::from_fn(|| status.try_recv().map(|r| r.msg)).collect();
    assert!(seen.iter().all(|s| s.driver == "recorder"));
    let modes: Vec<RobotMode> = seen.iter().map(|s| s.mode).collect();
    for m in [
        RobotMode::Idle,
        RobotMode::Following,
        RobotMode::Holding,
        RobotMode::Fault,
    ] {
        assert!(modes.contains(&m), "{m:?} never reported: {modes:?}");
    }
    let fault = seen.iter().find(|s| s.mode == RobotMode::Fault).unwrap();
    assert_eq!(
        fault.last_error.as_deref(),
        Some("reflex: cartesian_reflex")
    );
    assert!(states_before_clear > 20);
    assert_eq!(states_in_fault, 0, "states published while in fault");

    let c = &report.counters;
    assert_eq!(c.rejected_quaternion, 1, "{c:?}");
    assert_eq!(c.clamped_workspace, 1, "{c:?}");
    assert_eq!(c.malformed, 1, "{c:?}");
    // Once after the first burst, once after the last command (the fault came later).
    assert_eq!(c.stale_holds, 2, "{c:?}");
    let log = log.lock().unwrap();
    assert_eq!(log.holds, 2);
    // Only commands that passed the guard reach the driver; the clamped one inside the box.
    assert!(
        log.commands
            .iter()
            .all(|(g, _)| g.base_from_tcp.pos_m[0] <= 0.8)
    );
    // First command of the session and first after the hold are marked as resumed.
    let resumed: Vec<bool> = log.commands.iter().map(|(_, r)| *r).collect();
    assert!(resumed[0], "{resumed:?}");
    assert_eq!(resumed.iter().filter(|r| **r).count(), 2, "{resumed:?}");
    assert!(log.commands.last().unwrap().1);
    // A status that is valid on the wire.
    assert!(RobotStatus::decode(&fault.encode().unwrap()).is_ok());
}
