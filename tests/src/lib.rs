//! Cross-crate end-to-end tests of taco: architecture rules, Zenoh interop with Python, whole
//! pipelines. The tests live in `tests/tests/`; this library holds what they share.

use std::path::PathBuf;

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The Python of `.venv` (made by `make setup`), which has eclipse-zenoh, mcap and numpy.
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("TACO_PYTHON") {
        return p.into();
    }
    if let Some(p) = option_env!("TACO_PYTHON") {
        return p.into();
    }
    workspace_root().join(".venv/bin/python")
}

/// [`python`], failing the test with the fix when `make setup` has not run.
pub fn require_python() -> PathBuf {
    let p = python();
    assert!(p.exists(), "{} is missing: run `make setup`", p.display());
    p
}

/// A TCP port on 127.0.0.1 that was free a moment ago.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or(0)
}

/// What [`record_teleoperated_session`] recorded.
#[derive(Debug)]
pub struct Session {
    pub sim: taco_sim::node::NodeReport,
    pub collected: taco_collector::node::CollectReport,
}

/// A teleoperated session over real Zenoh on loopback, as a lab records one: the scripted
/// operator's VR stream (seed 4; calibration gesture, then episodes of `episode_s` seconds
/// started and stopped by its menu button) → teleop (calibration, clutch, safety) → the
/// simulator → the collector, writing dataset `play` under `root`, for `session_s` seconds.
///
/// # Panics
/// When a node fails: the tests that call it fail loudly by design.
#[allow(clippy::unwrap_used)]
pub async fn record_teleoperated_session(
    root: &std::path::Path,
    session_s: f64,
    episode_s: [f64; 2],
) -> Session {
    let (sim_bus, services) = taco_bus::Bus::loopback_pair().await.unwrap();
    let collect_args = taco_collector::CollectArgs {
        root: root.to_owned(),
        dataset: "play".into(),
        operator: Some("scripted".into()),
        flush_ms: 200,
        duration_s: Some(session_s + 2.0),
        ..taco_collector::CollectArgs::default()
    };
    let collector_bus = services.clone();
    let collector = tokio::spawn(async move {
        taco_collector::node::run(&collector_bus, &collect_args, std::future::pending()).await
    });
    let teleop_args = taco_teleop::node::TeleopArgs {
        calibration_dir: root.join("calibration"),
        recalibrate: true,
        duration_s: Some(session_s + 1.0),
        ..taco_teleop::node::TeleopArgs::default()
    };
    let teleop_bus = services.clone();
    let teleop = tokio::spawn(async move {
        taco_teleop::node::run(&teleop_bus, &teleop_args, std::future::pending()).await
    });
    let sim_args = taco_sim::node::SimArgs {
        operator: true,
        seed: 4,
        duration_s: Some(session_s),
        episode_s: episode_s.to_vec(),
        ..taco_sim::node::SimArgs::default()
    };
    let sim = taco_sim::node::run(&sim_bus, &sim_args, std::future::pending())
        .await
        .unwrap();
    teleop.await.unwrap().unwrap();
    let collected = collector.await.unwrap().unwrap();
    sim_bus.close().await.unwrap();
    services.close().await.unwrap();
    Session { sim, collected }
}
