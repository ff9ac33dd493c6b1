//! The dashboard on a real Zenoh link (loopback): the live view fed by status and camera
//! messages, the record buttons sending teleop events, and `--remote` reading a dataset
//! through the collector's dataset service.
#![allow(clippy::unwrap_used)]

mod common;

use std::sync::Arc;
use std::time::Duration;

use axum::http::StatusCode;
use common::{Api, episode_ids, recorded};
use serde_json::json;
use taco_bus::{Bus, Delivery};
use taco_proto::{TeleopEvent, TeleopEventKind, WireMessage as _};
use taco_web::WebArgs;

async fn dashboard(bus: Bus, args: &WebArgs) -> Api {
    let (state, _feeds) = taco_web::node::build(Some(bus), args).await.unwrap();
    let token = state.auth.token.clone();
    // The feeds run on their own tasks for the life of the test.
    std::mem::forget(_feeds);
    Api {
        app: taco_web::app::router(state),
        token,
    }
}

async fn eventually<F: Future<Output = bool>>(what: &str, mut f: impl FnMut() -> F) {
    for _ in 0..100 {
        if f().await {
            return;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!("timed out waiting for {what}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_live_view_shows_the_newest_status_and_frames_and_sends_record_events() {
    let (a, b) = Bus::loopback_pair().await.unwrap();
    let args = WebArgs::local(recorded().to_owned(), vec![], vec![], 0);
    let web = dashboard(a, &args).await;
    let snap = web.get("/api/live").await.json();
    assert_eq!(snap, json!({"robots": [], "policies": []}));
    let r = web.get("/api/live/r1/camera?stream=static/rgb").await;
    assert_eq!(r.status, StatusCode::NOT_FOUND);

    // No teleop on the bus yet: a start is refused, as the menu refuses without calibration.
    let r = web
        .send(
            "POST",
            "/api/live/r1/record",
            &json!({"action": "start"}),
            Some(&web.token),
        )
        .await;
    assert_eq!(r.status, StatusCode::CONFLICT);
    assert!(r.json()["error"].as_str().unwrap().contains("teleop"));
    let keys = b.keys().clone();
    let teleop = taco_proto::examples::teleop_status();
    let collector = taco_proto::examples::collector_status();
    let policy = taco_proto::examples::policy_status();
    let frame = taco_proto::examples::raw_rgb(32, 24);
    let policy_key = keys.policy_status(&policy.name).unwrap();
    let camera_key = keys.camera_rgb("static").unwrap();
    eventually("the live view", || {
        let (b, web) = (&b, &web);
        let (teleop, collector, policy, frame) = (&teleop, &collector, &policy, &frame);
        let (policy_key, camera_key, keys) = (&policy_key, &camera_key, &keys);
        async move {
            b.put(&keys.teleop_status(), teleop).await.unwrap();
            b.put(&keys.collector_status(), collector).await.unwrap();
            b.put(policy_key, policy).await.unwrap();
            b.put(camera_key, frame).await.unwrap();
            let snap = web.get("/api/live").await.json();
            snap["robots"].as_array().unwrap().len() == 1
                && !snap["robots"][0]["teleop"].is_null()
                && !snap["robots"][0]["collector"].is_null()
                && snap["robots"][0]["cameras"].as_array().unwrap().len() == 1
                && snap["policies"].as_array().unwrap().len() == 1
        }
    })
    .await;
    let snap = web.get("/api/live").await.json();
    let r1 = &snap["robots"][0];
    assert_eq!(r1["robot"], json!("r1"));
    assert_eq!(r1["teleop"], serde_json::to_value(&teleop).unwrap());
    assert_eq!(r1["collector"]["dataset"], json!(collector.dataset));
    assert!(r1["teleop_age_s"].as_f64().unwrap() < 5.0);
    assert_eq!(r1["cameras"][0]["stream"], json!("static/rgb"));
    assert_eq!(
        snap["policies"][0]["status"]["checkpoint_id"],
        json!(policy.checkpoint_id)
    );
    let jpeg = web.get("/api/live/r1/camera?stream=static/rgb").await;
    assert_eq!(jpeg.status, StatusCode::OK);
    let img = image::load_from_memory(&jpeg.body).unwrap();
    assert_eq!((img.width(), img.height()), (32, 24));
    // Malformed status on the bus is ignored; the last good one stays.
    b.session()
        .put(keys.teleop_status(), "{not json")
        .encoding(TeleopEvent::ENCODING)
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert_eq!(
        web.get("/api/live").await.json()["robots"][0]["teleop"],
        r1["teleop"]
    );

    // The record buttons send what the VR menu button sends.
    let mut events = b
        .subscriber::<TeleopEvent>(&keys.teleop_event(), Delivery::Queue(8))
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let token = web.token.clone();
    let r = web
        .send(
            "POST",
            "/api/live/r1/record",
            &json!({"action": "start"}),
            None,
        )
        .await;
    assert_eq!(r.status, StatusCode::UNAUTHORIZED);
    let r = web
        .send(
            "POST",
            "/api/live/r1/record",
            &json!({"action": "dance"}),
            Some(&token),
        )
        .await;
    assert_eq!(r.status, StatusCode::BAD_REQUEST);
    let r = web
        .send(
            "POST",
            "/api/live/r%2F1/record",
            &json!({"action": "start"}),
            Some(&token),
        )
        .await;
    assert_eq!(r.status, StatusCode::BAD_REQUEST);
    for (action, kind) in [
        ("start", TeleopEventKind::RecordStart),
        ("stop", TeleopEventKind::RecordStop),
    ] {
        let r = web
            .send(
                "POST",
                "/api/live/r1/record",
                &json!({"action": action}),
                Some(&token),
            )
            .await;
        assert_eq!(
            r.status,
            StatusCode::OK,
            "{}",
            String::from_utf8_lossy(&r.body)
        );
        let e = tokio::time::timeout(Duration::from_secs(5), events.recv())
            .await
            .unwrap()
            .unwrap();
        assert_eq!((e.msg.kind, e.msg.origin.as_str()), (kind, "web"));
        if kind == TeleopEventKind::RecordStart {
            // The episode records the calibration in force, as with the menu button.
            assert_eq!(
                e.msg.detail.get("calibration_id"),
                teleop.calibration_id.as_ref()
            );
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn remote_datasets_are_read_and_curated_through_the_dataset_service() {
    let data = common::scratch();
    let root = data.path();
    let (a, b) = Bus::loopback_pair().await.unwrap();
    let layout = taco_dataset::DatasetLayout::new(root, "play").unwrap();
    let files = Arc::new(taco_collector::dataset_service::DatasetFiles::new(layout));
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let service = tokio::spawn(async move {
        taco_collector::dataset_node::serve(&a, files, async {
            let _ = stopped.await;
        })
        .await
    });
    let mut args = WebArgs::local(std::env::temp_dir().join("no-such-root"), vec![], vec![], 0);
    args.remote = true;
    args.datasets = vec!["play".into()];
    let remote = dashboard(b, &args).await;
    let local = common::api(root, vec![], vec![]).await;
    eventually("the dataset service", || {
        let remote = &remote;
        async move { remote.get("/api/episodes").await.status == StatusCode::OK }
    })
    .await;
    let info = remote.get("/api/info").await.json();
    assert_eq!(
        (info["remote"].clone(), info["read_only"].clone()),
        (json!(true), json!(false))
    );
    let mut r = remote.get("/api/episodes").await.json();
    let mut l = local.get("/api/episodes").await.json();
    assert_eq!(r["episodes"], l["episodes"], "the same rows over the bus");
    r["stats"]["histogram"].take();
    l["stats"]["histogram"].take();
    assert_eq!(r["stats"], l["stats"]);
    let id = &episode_ids(root)[0];
    for uri in [
        format!("/api/episodes/play/{id}"),
        format!("/api/episodes/play/{id}/series?view=15hz"),
    ] {
        assert_eq!(
            remote.get(&uri).await.json(),
            local.get(&uri).await.json(),
            "{uri}"
        );
    }
    let uri = format!("/api/episodes/play/{id}/frame?stream=gripper/depth&t_s=2.5");
    assert_eq!(remote.get(&uri).await.body, local.get(&uri).await.body);
    // Curation over the bus: the dataset service writes the sidecar where the dataset lives.
    let edit = json!({"add_tags": ["remote"], "success": true, "notes": "from the laptop"});
    let uri = format!("/api/episodes/play/{id}/curation");
    let r = remote.send("PATCH", &uri, &edit, Some(&remote.token)).await;
    assert_eq!(
        r.status,
        StatusCode::OK,
        "{}",
        String::from_utf8_lossy(&r.body)
    );
    assert_eq!(r.json()["tags"], json!(["remote"]));
    let layout = taco_dataset::DatasetLayout::new(root, "play").unwrap();
    let on_disk = taco_dataset::Sidecar::read(&layout.sidecar(&id.parse().unwrap()))
        .unwrap()
        .unwrap();
    assert_eq!(on_disk.tags, ["remote"]);
    assert_eq!(
        (on_disk.success, on_disk.notes.as_str()),
        (Some(true), "from the laptop")
    );
    assert!(on_disk.cadence.is_some(), "the recorder's fields are kept");
    let row = |v: serde_json::Value| {
        v["episodes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["id"] == json!(id))
            .cloned()
            .unwrap()
    };
    assert_eq!(
        row(remote.get("/api/episodes").await.json())["tags"],
        json!(["remote"])
    );
    assert_eq!(
        row(local.get("/api/episodes").await.json())["tags"],
        json!(["remote"])
    );
    let bad = remote
        .send(
            "PATCH",
            &uri,
            &json!({"add_tags": [""]}),
            Some(&remote.token),
        )
        .await;
    assert_eq!(bad.status, StatusCode::BAD_REQUEST);
    let clear = remote
        .send(
            "PATCH",
            &uri,
            &json!({"success": null, "remove_tags": ["remote"]}),
            Some(&remote.token),
        )
        .await;
    assert_eq!(clear.status, StatusCode::OK);
    let on_disk = taco_dataset::Sidecar::read(&layout.sidecar(&id.parse().unwrap()))
        .unwrap()
        .unwrap();
    assert!(on_disk.tags.is_empty() && on_disk.success.is_none());
    let missing = remote
        .get("/api/episodes/play/20261216T100000Z-r1-0999")
        .await;
    assert_eq!(missing.status, StatusCode::NOT_FOUND);
    let _ = stop.send(());
    service.await.unwrap().unwrap();
}
