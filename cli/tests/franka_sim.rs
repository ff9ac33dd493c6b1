//! The Franka driver against the libfranka network protocol as `franka-sim` (PyPI, MuJoCo)
//! implements it — the robot's own protocol, not a mock of ours. In separate processes as a
//! user runs them: franka-sim on loopback, `taco robot franka --ip 127.0.0.1 --realtime
//! ignore --hand`, then
//! 1. `taco robot check` passes against it;
//! 2. the scripted operator's VR stream (`taco_sim::operator_node`, as `taco sim operator`)
//!    through `taco teleop` drives it while `taco collect`
//!    records the episode, which `taco derive` turns into a 15 Hz dataset;
//! 3. franka-sim killed: `robot/status` reports the fault within a second and no state is
//!    published as fresh; franka-sim restarted: the driver reconnects by itself.
//!
//! franka-sim lives in `.venv-franka` (`make setup`). Without it the test says so and passes
//! on a developer machine; under CI (`CI` set) a missing venv fails it.

#![allow(clippy::unwrap_used, clippy::print_stderr)] // a test fails loudly and reports figures

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use taco_bus::{Bus, BusArgs, Delivery};
use taco_proto::{RobotMode, RobotState, RobotStatus};
use taco_sim::operator::OperatorConfig;
use taco_sim::operator_node::operate;

mod common;
use common::free_port;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn taco() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_taco"));
    c.env("RUST_LOG", "info,zenoh=warn");
    c
}

fn log_file(dir: &Path, name: &str) -> Stdio {
    Stdio::from(std::fs::File::create(dir.join(name)).unwrap())
}

/// `.venv-franka/bin`, or `None` (with a note) when this machine has no franka-sim.
fn franka_bin() -> Option<PathBuf> {
    let bin = root().join(".venv-franka/bin");
    if bin.join("run-franka-sim-server").exists() {
        return Some(bin);
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "franka-sim is not installed in {}: `make setup` installs it",
        bin.display()
    );
    eprintln!("skipped: franka-sim is not installed (run `make setup`)");
    None
}

/// franka-sim's server, headless, on its fixed ports (TCP 1337, gripper 1338).
struct FrankaSim {
    child: Child,
}

impl FrankaSim {
    /// Starts the server and, with `handshake`, waits for a real handshake (`franka-sim-check`)
    /// — only while no other client may connect: the server takes one client at a time, and a
    /// driver already retrying would win the race. Without it, waits for the port.
    fn start(bin: &Path, log: &Path, handshake: bool) -> Self {
        let models = root().join("robot/franka-sim");
        let child = Command::new(bin.join("run-franka-sim-server"))
            .env("FR3_MJCF", models.join("fr3v2_nomesh.xml"))
            .env("FRANKA_HAND_MJCF", models.join("hand_nomesh.xml"))
            .stdout(Stdio::null())
            .stderr(Stdio::from(std::fs::File::create(log).unwrap()))
            .spawn()
            .unwrap();
        // Owned before anything can fail, so a failed start leaves no server behind.
        let sim = Self { child };
        if !handshake {
            wait_listening(1337, "franka-sim");
            return sim;
        }
        let ready = Command::new(bin.join("franka-sim-check"))
            .args(["--host", "127.0.0.1", "--timeout", "60"])
            .output()
            .unwrap();
        assert!(
            ready.status.success(),
            "franka-sim never became ready: {}\n{}",
            String::from_utf8_lossy(&ready.stderr),
            std::fs::read_to_string(log).unwrap_or_default()
        );
        sim
    }

    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for FrankaSim {
    fn drop(&mut self) {
        self.kill();
    }
}

struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn interrupt(child: &mut Child) -> std::process::ExitStatus {
    let _ = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status();
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        assert!(Instant::now() < deadline, "process ignored SIGINT");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn wait_listening(port: u16, what: &str) {
    let deadline = Instant::now() + Duration::from_secs(30);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(Instant::now() < deadline, "{what} never listened");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The driver's 1 kHz loop rate as `robot/status` reports it, the median over two seconds.
async fn loop_rate_hz(bus: &Bus) -> f64 {
    let mut status = bus
        .subscriber::<RobotStatus>(&bus.keys().robot_status(), Delivery::Queue(256))
        .await
        .unwrap();
    let mut rates = Vec::new();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
    while let Ok(Ok(s)) = tokio::time::timeout_at(deadline, status.recv()).await {
        if let Some(l) = s.msg.control_loop.filter(|l| l.rate_hz > 0.0) {
            rates.push(l.rate_hz);
        }
    }
    assert!(!rates.is_empty(), "no robot/status with a loop rate in 2 s");
    rates.sort_by(f64::total_cmp);
    rates[rates.len() / 2]
}

#[test]
fn the_franka_driver_on_franka_sim() {
    let Some(bin) = franka_bin() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path();
    let mut sim = FrankaSim::start(&bin, &logs.join("franka-sim.log"), true);
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let _driver = Killed(
        taco()
            .args([
                "robot",
                "franka",
                "--ip",
                "127.0.0.1",
                "--realtime",
                "ignore",
                "--hand",
            ])
            .args(["--zenoh-listen", &endpoint])
            .stdout(Stdio::null())
            .stderr(log_file(logs, "driver.log"))
            .spawn()
            .unwrap(),
    );
    wait_listening(port, "taco robot franka");

    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    let bus = rt
        .block_on(Bus::open(&BusArgs {
            connect: vec![endpoint.clone()],
            ..BusArgs::default()
        }))
        .unwrap();

    // 1. The conformance check, over the bus only.
    // The check's clock is the wall's, franka-sim's is its own: MuJoCo in Python steps the
    // arm once per command cycle and on a shared 2-core machine runs below real time (it logs
    // "simulation running at 0.6x real time"), which stretches every motion by the inverse,
    // and by how much changes within a check (996 Hz at the start and a 30° turn twice as slow
    // later, in CI). So the check judges each step in the robot's time (`--loop-nominal-hz`,
    // from the loop rate the driver reports during that step). At 1 kHz franka-sim's 30°
    // turns rise in 0.8–1.2 s (the rotation budget, per axis, of the target control and the
    // impedance lag): limits of 2 s and a 3 s hold. A real arm is judged at the defaults.
    let loop_hz = rt.block_on(loop_rate_hz(&bus));
    eprintln!("franka-sim's loop at {loop_hz:.0} Hz before the check");
    let out = taco()
        .args(["robot", "check", "--json", "--loop-nominal-hz", "1000"])
        .args(["--max-rise-s", "2", "--settle-s", "3"])
        .args(["--zenoh-connect", &endpoint])
        .output()
        .unwrap();
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "{e}: {}\n{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr),
            std::fs::read_to_string(logs.join("driver.log")).unwrap_or_default()
        )
    });
    eprintln!("taco robot check against franka-sim:\n{report:#}");
    let failed: Vec<_> = report["rules"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["passed"] != true)
        .collect();
    assert!(
        out.status.success() && failed.is_empty(),
        "failed rules: {failed:#?}"
    );
    assert_eq!(report["driver"], "franka");
    for step in report["steps"].as_array().unwrap() {
        let stretch = step["time_stretch"].as_f64().unwrap();
        assert!((1.0..=4.0).contains(&stretch), "{step}");
    }

    // 2. Operator → teleop → the Franka, recorded and derived.
    let data = dir.path().join("data");
    let mut teleop = Killed(
        taco()
            .args(["teleop", "--recalibrate", "--calibration-dir"])
            .arg(dir.path().join("calibration"))
            .args(["--zenoh-connect", &endpoint])
            .stdout(Stdio::null())
            .stderr(log_file(logs, "teleop.log"))
            .spawn()
            .unwrap(),
    );
    let mut collect = Killed(
        taco()
            .args(["collect", "--dataset", "franka", "--root"])
            .arg(&data)
            .args(["--zenoh-connect", &endpoint])
            .stdout(Stdio::null())
            .stderr(log_file(logs, "collect.log"))
            .spawn()
            .unwrap(),
    );
    let config = OperatorConfig {
        seed: 4,
        episode_s: (6.0, 8.0),
        ..OperatorConfig::default()
    };
    let op = rt
        .block_on(operate(&bus, config, Duration::from_secs(60), Some(1)))
        .unwrap();
    eprintln!("operator on the Franka: {op:?}");
    assert_eq!(op.episodes_stopped, 1, "{op:?}");
    let travel_m = op.tcp_travel_m;
    // Let the collector finish the episode before it is stopped.
    std::thread::sleep(Duration::from_secs(2));
    assert!(
        travel_m > 0.02,
        "teleop moved the Franka only {travel_m:.3} m\n{}",
        std::fs::read_to_string(logs.join("teleop.log")).unwrap_or_default()
    );
    assert!(interrupt(&mut collect.0).success(), "taco collect failed");
    let _ = interrupt(&mut teleop.0);
    let derived = taco()
        .args(["derive", "--dataset", "franka", "--root"])
        .arg(&data)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&derived.stdout);
    assert!(
        derived.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&derived.stderr)
    );
    assert!(
        text.contains("1 derived") && text.contains("0 failed"),
        "{text}"
    );
    assert!(text.contains("at 15 Hz"), "{text}");

    // 3. The robot disappears, then comes back.
    rt.block_on(async {
        let mut status = bus
            .subscriber::<RobotStatus>(&bus.keys().robot_status(), Delivery::Queue(4096))
            .await
            .unwrap();
        let mut states = bus
            .subscriber::<RobotState>(&bus.keys().robot_state(), Delivery::Queue(4096))
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_millis(500)).await;
        while states.try_recv().is_some() {}
        let before = std::iter::from_fn(|| status.try_recv()).last().unwrap().msg;
        assert_ne!(
            before.mode,
            RobotMode::Fault,
            "a fault before the kill: {before:?}"
        );
        // The check's 10 NaN and 10 gripper-0 payloads do not decode; 10 quaternions refused.
        let c = &before.counters;
        assert_eq!(c.rejected() + c.malformed, 30, "{before:?}");
        let killed = Instant::now();
        sim.kill();
        let fault = loop {
            let s = tokio::time::timeout(Duration::from_secs(5), status.recv())
                .await
                .expect("no robot/status after the robot was killed")
                .unwrap();
            if s.msg.mode == RobotMode::Fault {
                break s.msg;
            }
        };
        let detected = killed.elapsed();
        eprintln!(
            "franka-sim killed: fault reported after {detected:?}: {:?}",
            fault.last_error
        );
        assert!(
            detected < Duration::from_secs(1),
            "fault after {detected:?}"
        );
        assert!(fault.last_error.is_some());
        // Drop what was published before the fault; nothing may follow while it lasts.
        while states.try_recv().is_some() {}
        tokio::time::sleep(Duration::from_millis(1500)).await;
        let fresh: Vec<_> = std::iter::from_fn(|| states.try_recv()).collect();
        assert!(
            fresh.is_empty(),
            "{} states published with the robot gone",
            fresh.len()
        );

        // The driver is retrying every second: it is the client that proves the server is up.
        sim = FrankaSim::start(&bin, &logs.join("franka-sim-2.log"), false);
        let back = Instant::now();
        loop {
            let s = tokio::time::timeout(Duration::from_secs(15), status.recv())
                .await
                .expect("no robot/status while reconnecting")
                .unwrap();
            if s.msg.mode != RobotMode::Fault && s.msg.mode != RobotMode::Connecting {
                break;
            }
        }
        tokio::time::timeout(Duration::from_secs(5), states.recv())
            .await
            .expect("no robot/state after reconnecting")
            .unwrap();
        eprintln!(
            "franka-sim restarted: the driver reconnected in {:?}",
            back.elapsed()
        );
    });
    drop(sim);
}
