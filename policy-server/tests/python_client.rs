//! A Python client with no taco code (eclipse-zenoh, cbor2, json) uses a served policy over
//! TCP: the handshake, a goal and 20 steps of one session, a malformed payload and a
//! wrong-size image (both typed error replies). The wire format documented in docs/serving.md is
//! all it knows.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

mod common;

use std::path::PathBuf;
use std::process::Command;

use taco_bus::{Bus, BusArgs};
use taco_policy_server::model::{LoadedPolicy, fresh_checkpoint};
use taco_policy_server::node::{ServeArgs, serve_policy};
use taco_trainer::config::{Algorithm, TrainConfig};

fn python() -> PathBuf {
    let p: PathBuf = std::env::var_os("TACO_PYTHON")
        .map(PathBuf::from)
        .or_else(|| option_env!("TACO_PYTHON").map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python"));
    assert!(p.exists(), "{} is missing: run `make setup`", p.display());
    p
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_python_client_acts_through_the_documented_wire_format() {
    let python = python();
    let dir = tempfile::tempdir().unwrap();
    let cfg = TrainConfig::resolve("cpu", None, &[]).unwrap();
    let ck = fresh_checkpoint(dir.path(), "lmp-00000042", Algorithm::Lmp, &cfg, 0).unwrap();
    let policy = LoadedPolicy::load(&ck, tch::Device::Cpu).unwrap();
    let port = common::free_port();
    let bus = Bus::open(&BusArgs::loopback(Some(port), &[]))
        .await
        .unwrap();
    let mut args = ServeArgs::in_process(dir.path().join("cache"));
    args.threads = Some(1);
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server_bus = bus.clone();
    let server = tokio::spawn(async move {
        serve_policy(&server_bus, policy, "py", &args, async {
            let _ = stopped.await;
        })
        .await
        .unwrap()
    });
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/python/policy_client.py");
    let output = tokio::task::spawn_blocking(move || {
        Command::new(python)
            .arg(script)
            .arg(format!("tcp/127.0.0.1:{port}"))
            .arg("py")
            .output()
    })
    .await
    .unwrap()
    .unwrap();
    assert!(
        output.status.success(),
        "python failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(v["steps"], 20);
    assert_eq!(v["checkpoint_id"], "lmp-00000042");
    assert_eq!(v["info"]["model"], "lmp");
    assert_eq!(v["info"]["cameras"][0]["width"], 64);
    // Re-planned at step 15 (plan 1 for steps 0–14, plan 2 after).
    let plans: Vec<u64> = v["plan_ids"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_u64().unwrap())
        .collect();
    assert_eq!(plans[0], 1);
    assert_eq!(plans[14], 1);
    assert_eq!(plans[15], 2);
    assert_eq!(v["malformed"]["code"], "bad_request");
    assert_eq!(v["wrong_shape"]["code"], "wrong_shape");
    stop.send(()).unwrap();
    let report = server.await.unwrap();
    assert_eq!(report.requests, 21);
    assert_eq!(report.errors, 1);
    bus.close().await.unwrap();
}
