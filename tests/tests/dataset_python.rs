//! A Python client with no taco code (eclipse-zenoh, json, hashlib) uses the dataset service:
//! manifest, every file in ranges by selector parameters with its SHA-256 checked, catalog,
//! a sidecar, and a refused path outside the dataset.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::process::Command;
use std::sync::Arc;

use taco_bus::{Bus, BusArgs};
use taco_collector::dataset_node;
use taco_collector::dataset_service::{DatasetFiles, dataset_files, dataset_path};
use taco_dataset::DatasetLayout;
use taco_sim::generate::{GenerateArgs, generate};

#[tokio::test(flavor = "multi_thread")]
async fn a_python_client_downloads_a_served_dataset() {
    let python = taco_tests::require_python();
    let src = tempfile::tempdir().unwrap();
    let args = GenerateArgs {
        minutes: 0.4,
        seed: 8,
        out: src.path().to_owned(),
        dataset: "py".into(),
        robot: "r1".into(),
        start_unix_s: Some(1_797_206_400),
        episode_s: vec![8.0, 10.0],
    };
    generate(&args, |_, _| {}).unwrap();
    let layout = DatasetLayout::new(src.path(), "py").unwrap();
    let port = taco_tests::free_port();
    let bus = Bus::open(&BusArgs::loopback(Some(port), &[]))
        .await
        .unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let files = Arc::new(DatasetFiles::new(layout.clone()));
    let server_bus = bus.clone();
    let service = tokio::spawn(async move {
        dataset_node::serve(&server_bus, files, async {
            let _ = stopped.await;
        })
        .await
    });

    let out = tempfile::tempdir().unwrap();
    let script = taco_tests::workspace_root().join("tests/python/dataset_client.py");
    let output = tokio::task::spawn_blocking({
        let python = python.clone();
        let out = out.path().to_owned();
        move || {
            Command::new(python)
                .arg(script)
                .arg(format!("tcp/127.0.0.1:{port}"))
                .arg("py")
                .arg(out)
                .output()
        }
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
    let expect = dataset_files(&layout);
    assert_eq!(v["files"], expect.len());
    assert_eq!(v["checksums_ok"], expect.len());
    assert_eq!(v["traversal_refused"], true);
    assert_eq!(v["sidecar_episode"], v["episodes"][0]);
    let mirror = DatasetLayout::new(out.path(), "py").unwrap();
    for f in &expect {
        let a = std::fs::read(dataset_path(&layout, f).unwrap()).unwrap();
        let b = std::fs::read(out.path().join(f)).unwrap();
        assert!(a == b, "{f} differs");
        assert!(dataset_path(&mirror, f).is_ok());
    }
    stop.send(()).unwrap();
    service.await.unwrap().unwrap();
    bus.close().await.unwrap();
}
