//! Every API route of the dashboard through `tower::ServiceExt::oneshot`, on a dataset the
//! simulator recorded and `taco derive` derived: answers, bad ids, missing and broken files,
//! curation written to the sidecar (and honoured by derive), the token rules.
#![allow(clippy::unwrap_used)]

mod common;

use std::path::Path;

use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use common::{api, api_with, episode_ids, recorded, scratch};
use serde_json::{Value, json};
use taco_dataset::{DatasetLayout, Sidecar};
use taco_proto::{TeleopEvent, TeleopEventKind, WireMessage as _};
use taco_web::WebArgs;

#[tokio::test]
async fn the_list_has_every_episode_with_its_figures_and_stats() {
    let root = recorded();
    let a = api(root, vec![], vec![]).await;
    let info = a.get("/api/info").await.json();
    assert_eq!(info["datasets"], json!(["play"]));
    assert_eq!(info["read_only"], json!(false));
    let r = a.get("/api/episodes").await;
    let v = r.json();
    let eps = v["episodes"].as_array().unwrap();
    let ids = episode_ids(root);
    assert_eq!(eps.len(), ids.len());
    for (e, id) in eps.iter().zip(&ids) {
        assert_eq!(e["id"], json!(id));
        assert_eq!(e["dataset"], json!("play"));
        assert!(e["error"].is_null(), "{e}");
        let d = e["duration_s"].as_f64().unwrap();
        assert!((7.0..10.5).contains(&d), "{d}");
        // 30 Hz cameras over the episode.
        let frames = e["frames"].as_f64().unwrap();
        assert!(
            (frames - d * 30.0).abs() < 0.1 * d * 30.0,
            "{frames} frames in {d} s"
        );
        assert!(e["achieved_hz"].as_f64().unwrap() > 25.0);
        assert_eq!(e["derived_rates_hz"], json!([15]));
        assert!(e["date"].as_str().unwrap().starts_with("2026-"));
        let m = &e["motion"];
        assert!(
            m["tcp_range_m"].as_f64().unwrap() > 0.02,
            "the operator moves: {m}"
        );
        let flags = e["flags"].as_array().unwrap();
        assert!(
            !flags.contains(&json!("still")) && !flags.contains(&json!("jerky")),
            "{flags:?}"
        );
    }
    let stats = &v["stats"];
    assert_eq!(stats["count"], json!(ids.len()));
    let total: f64 = eps.iter().map(|e| e["duration_s"].as_f64().unwrap()).sum();
    assert!((stats["total_hours"].as_f64().unwrap() - total / 3600.0).abs() < 1e-9);
    let counts: u64 = stats["histogram"]["counts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_u64().unwrap())
        .sum();
    assert_eq!(counts, ids.len() as u64);
}

#[tokio::test]
async fn an_episode_has_its_views_cameras_channels_and_events() {
    let root = recorded();
    let a = api(root, vec![], vec![]).await;
    let id = &episode_ids(root)[0];
    let r = a.get(&format!("/api/episodes/play/{id}")).await;
    assert_eq!(r.status, StatusCode::OK);
    let d = r.json();
    assert_eq!(d["views"], json!(["raw", "15hz"]));
    let cams = json!(["gripper/depth", "gripper/rgb", "static/depth", "static/rgb"]);
    assert_eq!(d["cameras"]["raw"], cams);
    assert_eq!(d["cameras"]["15hz"], cams);
    assert_eq!(d["rates_hz"]["15hz"], json!(15.0));
    let topics: Vec<&str> = d["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["topic"].as_str().unwrap())
        .collect();
    assert!(topics.contains(&"taco/r1/robot/state") && topics.contains(&"taco/r1/robot/cmd"));
    assert_eq!(d["events_complete"], json!(true));
}

/// Rewrites the first episode as a new one with teleop events and a stretch of missing
/// static-camera frames (2.0–2.5 s), the way a collector recording has them.
fn with_events_and_a_gap(root: &Path) -> String {
    let layout = DatasetLayout::new(root, "play").unwrap();
    let src = root.join(format!("play/raw/{}.mcap", episode_ids(root)[0]));
    let id: taco_dataset::EpisodeId = "20261216T110000Z-r1-0050".parse().unwrap();
    let bytes = std::fs::read(&src).unwrap();
    let mut w = taco_dataset::EpisodeWriter::create(&layout, &id).unwrap();
    let mut start = None;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let t0 = *start.get_or_insert(m.log_time);
        let t = (m.log_time - t0) as f64 / 1e9;
        if m.channel.topic.ends_with("static/rgb") && (2.0..2.5).contains(&t) {
            continue;
        }
        let enc = &m.channel.metadata[taco_dataset::episode::ZENOH_ENCODING_KEY];
        w.write(
            &m.channel.topic,
            enc,
            m.log_time,
            m.publish_time,
            u64::from(m.sequence),
            &m.data,
        )
        .unwrap();
    }
    let t0 = start.unwrap();
    for (i, (t, kind)) in [
        (1.0, TeleopEventKind::Engaged),
        (3.0, TeleopEventKind::Clamped),
        (4.0, TeleopEventKind::Released),
    ]
    .into_iter()
    .enumerate()
    {
        let e = TeleopEvent {
            stamp_ns: t0 + (t * 1e9) as u64,
            seq: i as u64,
            kind,
            origin: "teleop".into(),
            detail: [("limit".to_owned(), "workspace".to_owned())].into(),
        };
        let at = t0 + (t * 1e9) as u64;
        w.write(
            "taco/r1/teleop/event",
            TeleopEvent::ENCODING,
            at,
            at,
            i as u64,
            &e.encode().unwrap(),
        )
        .unwrap();
    }
    w.finish(Default::default()).unwrap();
    id.to_string()
}

#[tokio::test]
async fn the_events_lane_has_teleop_events_and_camera_drops() {
    let dir = scratch();
    let id = with_events_and_a_gap(dir.path());
    let a = api(dir.path(), vec![], vec![]).await;
    let d = a.get(&format!("/api/episodes/play/{id}")).await.json();
    let events = d["events"].as_array().unwrap();
    let kinds: Vec<&str> = events.iter().map(|e| e["kind"].as_str().unwrap()).collect();
    assert_eq!(
        kinds,
        ["engaged", "drop", "clamped", "released"],
        "{events:?}"
    );
    let drop = &events[1];
    let t = drop["t_s"].as_f64().unwrap();
    assert!(
        (1.9..2.05).contains(&t),
        "the gap starts at the last frame before 2 s: {t}"
    );
    assert_eq!(drop["detail"]["stream"], json!("static/rgb"));
    let gap: f64 = drop["detail"]["gap_ms"].as_str().unwrap().parse().unwrap();
    assert!((500.0..600.0).contains(&gap), "{gap} ms");
    assert!(
        events[2]["label"]
            .as_str()
            .unwrap()
            .contains("limit=workspace")
    );
    let lane = a
        .get(&format!("/api/episodes/play/{id}/events"))
        .await
        .json();
    assert_eq!(lane["events"], d["events"]);
    assert_eq!(lane["complete"], json!(true));
    // The row of an episode without a sidecar still has its figures from the file.
    let row = a
        .episodes()
        .await
        .into_iter()
        .find(|e| e["id"] == json!(id))
        .unwrap();
    assert!(row["duration_s"].as_f64().unwrap() > 7.0 && row["frames"].as_u64().unwrap() > 200);
}

#[tokio::test]
async fn series_come_whole_or_sampled_by_chunks_for_both_views() {
    let root = recorded();
    let a = api(root, vec![], vec![]).await;
    let id = &episode_ids(root)[0];
    let raw = a
        .get(&format!("/api/episodes/play/{id}/series?view=raw"))
        .await
        .json();
    assert_eq!(raw["complete"], json!(true));
    let names: Vec<&str> = raw["groups"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| g["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["robot_obs", "actions", "gripper"]);
    let obs = &raw["groups"][0];
    assert_eq!(obs["values"].as_array().unwrap().len(), 15);
    let n = obs["t_s"].as_array().unwrap().len();
    assert!(n > 200, "{n} robot states");
    let t: Vec<f64> = obs["t_s"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!(t.windows(2).all(|w| w[0] <= w[1]) && t[0] >= -0.5);
    let derived = a
        .get(&format!("/api/episodes/play/{id}/series?view=15hz"))
        .await
        .json();
    let names: Vec<&str> = derived["groups"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| g["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "robot_obs",
            "actions",
            "rel_actions_world",
            "rel_actions_gripper",
            "gripper"
        ]
    );
    let steps = derived["groups"][2]["t_s"].as_array().unwrap().len();
    assert!(
        (steps as f64 - n as f64 / 2.0).abs() < n as f64 * 0.1,
        "{steps} steps, {n} states"
    );
    // Relative actions are scaled to [-1, 1].
    for col in derived["groups"][2]["values"].as_array().unwrap() {
        for v in col.as_array().unwrap() {
            assert!(v.as_f64().unwrap().abs() <= 1.0 + 1e-9);
        }
    }
    // A window gives only its samples; a tiny budget samples whole chunks.
    let w = a
        .get(&format!(
            "/api/episodes/play/{id}/series?view=raw&from_s=2&to_s=3"
        ))
        .await
        .json();
    let wt: Vec<f64> = w["groups"][0]["t_s"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!(
        wt.iter().all(|t| (2.0..=3.0).contains(t)) && wt.len() > 20,
        "{wt:?}"
    );
    let s = a
        .get(&format!(
            "/api/episodes/play/{id}/series?view=raw&max_points=10"
        ))
        .await
        .json();
    assert_eq!(s["complete"], json!(false));
    assert!(s["groups"][0]["t_s"].as_array().unwrap().len() < n / 3);
    // Meanwhile the whole file is read once in the background: the same request is then
    // answered from every sample, thinned to the budget, over the whole episode.
    let mut full = s;
    for _ in 0..100 {
        if full["complete"] == json!(true) {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
        full = a
            .get(&format!(
                "/api/episodes/play/{id}/series?view=raw&max_points=10"
            ))
            .await
            .json();
    }
    assert_eq!(full["complete"], json!(true));
    let ft: Vec<f64> = full["groups"][0]["t_s"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!((10..=11).contains(&ft.len()), "{} points", ft.len());
    assert_eq!(ft.first(), t.first(), "from the first state");
    assert_eq!(ft.last(), t.last(), "to the last");
    let bad = a
        .get(&format!("/api/episodes/play/{id}/series?view=7hz"))
        .await;
    assert_eq!(bad.status, StatusCode::NOT_FOUND, "no 7 Hz derivation");
    let bad = a
        .get(&format!("/api/episodes/play/{id}/series?view=.."))
        .await;
    assert_eq!(bad.status, StatusCode::BAD_REQUEST);
    let bad = a
        .get(&format!("/api/episodes/play/{id}/series?from_s=3&to_s=1"))
        .await;
    assert_eq!(bad.status, StatusCode::BAD_REQUEST);
}

#[tokio::test]
async fn frames_are_jpegs_at_or_before_the_time_asked() {
    let root = recorded();
    let a = api(root, vec![], vec![]).await;
    let id = &episode_ids(root)[0];
    for (view, stream) in [
        ("raw", "static/rgb"),
        ("raw", "gripper/depth"),
        ("15hz", "static/rgb"),
    ] {
        let r = a
            .get(&format!(
                "/api/episodes/play/{id}/frame?view={view}&stream={stream}&t_s=3.0"
            ))
            .await;
        assert_eq!(
            r.status,
            StatusCode::OK,
            "{view} {stream}: {}",
            String::from_utf8_lossy(&r.body)
        );
        assert_eq!(r.headers[header::CONTENT_TYPE], "image/jpeg");
        let img = image::load_from_memory(&r.body).unwrap();
        assert!(img.width() >= 32 && img.height() >= 32);
        let t: f64 = r.headers["x-frame-t-s"].to_str().unwrap().parse().unwrap();
        let period = if view == "raw" {
            1.0 / 30.0
        } else {
            1.0 / 15.0
        };
        assert!(
            t <= 3.0 && t > 3.0 - 3.0 * period,
            "{view} {stream}: frame at {t}"
        );
    }
    // Stepping one period forward gives the next frame.
    let at = |t: f64| {
        let a = &a;
        let id = id.clone();
        async move {
            let r = a
                .get(&format!(
                    "/api/episodes/play/{id}/frame?stream=static/rgb&t_s={t}"
                ))
                .await;
            r.headers["x-frame-t-s"]
                .to_str()
                .unwrap()
                .parse::<f64>()
                .unwrap()
        }
    };
    let t0 = at(4.0).await;
    let t1 = at(t0 + 1.0 / 30.0 + 1e-3).await;
    assert!(t1 > t0 && t1 - t0 < 0.1, "{t0} → {t1}");
    // Before the first frame: the first frame.
    assert!(at(-5.0).await >= -0.5);
    let r = a
        .get(&format!(
            "/api/episodes/play/{id}/frame?stream=side/rgb&t_s=1"
        ))
        .await;
    assert_eq!(r.status, StatusCode::NOT_FOUND);
    assert_eq!(r.json()["kind"], json!("not_found"));
    let r = a
        .get(&format!("/api/episodes/play/{id}/frame?stream=static/rgb"))
        .await;
    assert_eq!(r.status, StatusCode::BAD_REQUEST, "t_s is required");
    let r = a
        .get(&format!(
            "/api/episodes/play/{id}/frame?stream=static/rgb&t_s=NaN"
        ))
        .await;
    assert_eq!(r.status, StatusCode::BAD_REQUEST);
}

#[tokio::test]
async fn the_raw_file_downloads_whole_with_the_viewers_transforms() {
    let root = recorded();
    let a = api(root, vec![], vec![]).await;
    let id = &episode_ids(root)[0];
    let r = a.get(&format!("/api/episodes/play/{id}/raw.mcap")).await;
    assert_eq!(r.status, StatusCode::OK);
    let on_disk = std::fs::read(root.join(format!("play/raw/{id}.mcap"))).unwrap();
    assert!(
        on_disk.len() as u64 > taco_web::episodes::download::PIECE_BYTES,
        "more than one piece"
    );
    assert!(r.body == on_disk, "the download is the file, byte for byte");
    assert_eq!(r.headers[header::CONTENT_LENGTH], on_disk.len().to_string());
    assert_eq!(
        r.headers[header::CONTENT_DISPOSITION],
        format!("attachment; filename=\"{id}.mcap\"")
    );
    // What the 3D viewers place: the TCP and the target beside the cameras' extrinsics.
    let d = a.get(&format!("/api/episodes/play/{id}")).await.json();
    let schema_of = |topic: &str| {
        d["channels"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["topic"] == json!(topic))
            .map(|c| c["schema"].clone())
    };
    for topic in ["taco/r1/tf/tcp", "taco/r1/tf/target"] {
        assert_eq!(
            schema_of(topic),
            Some(json!("foxglove.FrameTransform")),
            "{topic}"
        );
    }
}

#[tokio::test]
async fn bad_ids_missing_and_broken_files_get_clear_errors() {
    let dir = scratch();
    let root = dir.path();
    let ids = episode_ids(root);
    // A file cut short (no summary) under a new id, and a .partial still being written.
    let raw = std::fs::read(root.join(format!("play/raw/{}.mcap", ids[0]))).unwrap();
    let cut = "20261216T100000Z-r1-0091";
    std::fs::write(
        root.join(format!("play/raw/{cut}.mcap")),
        &raw[..raw.len() / 2],
    )
    .unwrap();
    let partial = "20261216T100000Z-r1-0092";
    std::fs::write(
        root.join(format!("play/raw/{partial}.mcap.partial")),
        &raw[..4096],
    )
    .unwrap();
    // A sidecar that is not JSON.
    std::fs::write(
        root.join(format!("play/meta/{}.json", ids[1])),
        b"{not json",
    )
    .unwrap();
    let a = api(root, vec![], vec![]).await;
    let eps = a.episodes().await;
    assert_eq!(
        eps.len(),
        ids.len() + 2,
        "broken episodes are listed, not hidden"
    );
    let row = |id: &str| eps.iter().find(|e| e["id"] == json!(id)).unwrap().clone();
    assert!(
        row(cut)["error"].as_str().unwrap().contains("MCAP"),
        "{}",
        row(cut)
    );
    assert!(row(partial)["error"].as_str().unwrap().contains("partial"));
    assert!(
        row(partial)["flags"]
            .as_array()
            .unwrap()
            .contains(&json!("incomplete"))
    );
    assert!(
        row(&ids[1])["error"]
            .as_str()
            .unwrap()
            .contains("not a sidecar")
    );
    assert!(row(&ids[0])["error"].is_null());

    for (uri, status, kind) in [
        (format!("/api/episodes/play/{cut}"), 422, "broken"),
        (format!("/api/episodes/play/{partial}"), 422, "broken"),
        (format!("/api/episodes/play/{cut}/series"), 422, "broken"),
        (
            format!("/api/episodes/play/{cut}/frame?stream=static/rgb&t_s=1"),
            422,
            "broken",
        ),
        (
            "/api/episodes/play/not-an-id".to_owned(),
            400,
            "bad_request",
        ),
        (
            "/api/episodes/play/..%2F..%2Fetc%2Fpasswd".to_owned(),
            400,
            "bad_request",
        ),
        (
            "/api/episodes/..%2Fplay/x/series".to_owned(),
            400,
            "bad_request",
        ),
        (
            format!("/api/episodes/.hidden/{}", ids[0]),
            400,
            "bad_request",
        ),
        (format!("/api/episodes/other/{}", ids[0]), 404, "not_found"),
        (
            "/api/episodes/play/20261216T100000Z-r1-0999".to_owned(),
            404,
            "not_found",
        ),
        ("/api/nothing/here".to_owned(), 404, "not_found"),
        (
            format!("/api/episodes/play/{partial}/raw.mcap"),
            422,
            "broken",
        ),
        (
            "/api/episodes/play/20261216T100000Z-r1-0999/raw.mcap".to_owned(),
            404,
            "not_found",
        ),
    ] {
        let r = a.get(&uri).await;
        assert_eq!(
            r.status.as_u16(),
            status,
            "{uri}: {}",
            String::from_utf8_lossy(&r.body)
        );
        let v = r.json();
        assert_eq!(v["kind"], json!(kind), "{uri}: {v}");
        assert!(!v["error"].as_str().unwrap().is_empty());
    }
    // An episode still being recorded cannot be curated: the recorder writes its sidecar.
    let r = a
        .send(
            "PATCH",
            &format!("/api/episodes/play/{partial}/curation"),
            &json!({"tags": ["x"]}),
            Some(&a.token),
        )
        .await;
    assert_eq!(r.status, StatusCode::CONFLICT);
    assert_eq!(r.json()["kind"], json!("conflict"));
    assert!(!root.join(format!("play/meta/{partial}.json")).exists());
    // A raw file removed under the dashboard's feet.
    std::fs::remove_file(root.join(format!("play/raw/{}.mcap", ids[0]))).unwrap();
    let r = a
        .get(&format!("/api/episodes/play/{}/series", ids[0]))
        .await;
    assert_eq!(r.status, StatusCode::NOT_FOUND);
}

#[tokio::test]
async fn curation_is_written_to_the_sidecar_and_derive_skips_excluded_episodes() {
    let dir = scratch();
    let root = dir.path();
    let ids = episode_ids(root);
    let a = api(root, vec![], vec![]).await;
    let uri = format!("/api/episodes/play/{}/curation", ids[0]);
    let edit = json!({"tags": ["pick", "blue"], "success": true, "notes": "clean grasp"});
    assert_eq!(
        a.send("PATCH", &uri, &edit, None).await.status,
        StatusCode::UNAUTHORIZED
    );
    assert_eq!(
        a.send("PATCH", &uri, &edit, Some("wrong-token"))
            .await
            .status,
        StatusCode::UNAUTHORIZED
    );
    // A form post (not JSON) is refused even with the token.
    let form = a
        .call(
            Request::patch(&uri)
                .header(header::HOST, "127.0.0.1")
                .header(header::AUTHORIZATION, format!("Bearer {}", a.token))
                .header(header::CONTENT_TYPE, "application/x-www-form-urlencoded")
                .body(Body::from("tags=x"))
                .unwrap(),
        )
        .await;
    assert_eq!(form.status, StatusCode::BAD_REQUEST);
    let r = a.send("PATCH", &uri, &edit, Some(&a.token)).await;
    assert_eq!(
        r.status,
        StatusCode::OK,
        "{}",
        String::from_utf8_lossy(&r.body)
    );
    assert_eq!(r.json()["tags"], json!(["pick", "blue"]));
    let layout = DatasetLayout::new(root, "play").unwrap();
    let id0 = ids[0].parse().unwrap();
    let s = Sidecar::read(&layout.sidecar(&id0)).unwrap().unwrap();
    assert_eq!(s.tags, ["pick", "blue"]);
    assert_eq!((s.success, s.notes.as_str()), (Some(true), "clean grasp"));
    assert!(s.cadence.is_some(), "the recorder's fields are kept");
    // Bad edits change nothing.
    for bad in [
        json!({"tags": [""]}),
        json!({"colour": "red"}),
        json!({"success": "yes"}),
    ] {
        let r = a.send("PATCH", &uri, &bad, Some(&a.token)).await;
        assert_eq!(r.status, StatusCode::BAD_REQUEST, "{bad}");
    }
    assert_eq!(Sidecar::read(&layout.sidecar(&id0)).unwrap().unwrap(), s);
    let r = a
        .send(
            "PATCH",
            "/api/episodes/play/../curation",
            &edit,
            Some(&a.token),
        )
        .await;
    assert!(r.status.is_client_error());
    // Bulk: exclude every episode and tag them; unknown ids are reported, the rest done.
    let mut refs: Vec<Value> = ids
        .iter()
        .map(|id| json!({"dataset": "play", "id": id}))
        .collect();
    refs.push(json!({"dataset": "play", "id": "20261216T100000Z-r1-0999"}));
    let bulk = json!({"episodes": refs, "add_tags": ["review"], "excluded": true});
    let r = a
        .send("POST", "/api/curation/bulk", &bulk, Some(&a.token))
        .await;
    assert_eq!(
        r.status,
        StatusCode::OK,
        "{}",
        String::from_utf8_lossy(&r.body)
    );
    let v = r.json();
    assert_eq!(v["updated"], json!(ids.len()));
    assert_eq!(v["errors"].as_array().unwrap().len(), 1);
    for e in a.episodes().await {
        assert_eq!(e["excluded"], json!(true));
        assert!(e["tags"].as_array().unwrap().contains(&json!("review")));
        assert!(e["flags"].as_array().unwrap().contains(&json!("excluded")));
    }
    assert_eq!(
        Sidecar::read(&layout.sidecar(&id0)).unwrap().unwrap().tags,
        ["pick", "blue", "review"]
    );
    let typo = json!({"episodes": [{"dataset": "play", "id": ids[0]}], "exclude": false});
    let r = a
        .send("POST", "/api/curation/bulk", &typo, Some(&a.token))
        .await;
    assert_eq!(
        r.status,
        StatusCode::BAD_REQUEST,
        "a misspelt field is not ignored"
    );
    assert!(r.json()["error"].as_str().unwrap().contains("exclude"));
    let invalid = json!({"episodes": [{"dataset": "play", "id": ids[0]}], "add_tags": [""]});
    let r = a
        .send("POST", "/api/curation/bulk", &invalid, Some(&a.token))
        .await;
    assert_eq!(r.status, StatusCode::BAD_REQUEST);
    let report = taco_collector::derive::derive_dataset(
        &layout,
        &taco_collector::derive::DeriveConfig::default(),
        |_, _, _| {},
    )
    .unwrap();
    assert!(
        report
            .outcomes
            .iter()
            .all(|(_, o)| matches!(o, taco_collector::derive::Outcome::Excluded)),
        "derive skips what the dashboard excluded"
    );
}

#[tokio::test]
async fn runs_metrics_and_evaluations_are_read_from_their_folders() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("runs/lmp-a");
    std::fs::create_dir_all(run.join("checkpoints")).unwrap();
    let mut lines = String::new();
    for step in (10..=1000).step_by(10) {
        lines += &format!(
            "{{\"algorithm\":\"lmp\",\"split\":\"train\",\"step\":{step},\"loss\":{},\"kl\":1.5}}\n",
            1000.0 / step as f64
        );
        if step % 100 == 0 {
            lines += &format!("{{\"split\":\"val\",\"step\":{step},\"loss\":2.0}}\n");
        }
    }
    lines += "{\"split\":\"train\",\"step\":10"; // a run killed mid-line
    std::fs::write(run.join("metrics.jsonl"), lines).unwrap();
    std::fs::write(
        run.join("checkpoints/lmp-00001000.json"),
        r#"{"id":"lmp-00001000","step":1000}"#,
    )
    .unwrap();
    std::fs::write(run.join("checkpoints/lmp-00001000.safetensors"), [0u8; 64]).unwrap();
    std::fs::write(run.join("checkpoints/latest"), "lmp-00001000\n").unwrap();
    let eval = dir.path().join("eval");
    std::fs::create_dir_all(&eval).unwrap();
    std::fs::write(eval.join("eval.json"), r#"{"methods": {"lmp-a": {}}}"#).unwrap();
    std::fs::write(
        eval.join("eval.md"),
        "### Single task\n\n| a | b |\n|---|---|\n| 1 | 2 |\n",
    )
    .unwrap();
    let a = api(
        recorded(),
        vec![dir.path().join("runs")],
        vec![eval.clone()],
    )
    .await;
    let runs = a.get("/api/runs").await.json();
    let r = &runs["runs"][0];
    assert_eq!(r["name"], json!("lmp-a"));
    assert_eq!(r["algorithm"], json!("lmp"));
    assert_eq!(r["last_step"], json!(1000));
    assert_eq!(r["last"]["loss"], json!(1.0));
    assert_eq!(r["bad_lines"], json!(1));
    assert_eq!(r["checkpoints"][0]["latest"], json!(true));
    assert_eq!(r["checkpoints"][0]["bytes"], json!(64));
    let m = a.get("/api/runs/lmp-a/metrics?max_points=20").await.json();
    assert_eq!(m["keys"], json!(["kl", "loss"]));
    assert_eq!(m["splits"], json!(["train", "val"]));
    let rows = m["rows"].as_array().unwrap();
    let train = rows.iter().filter(|r| r["split"] == json!("train")).count();
    assert!((20..=21).contains(&train), "{train} train rows");
    assert_eq!(
        rows.iter().filter(|r| r["split"] == json!("val")).count(),
        10
    );
    assert!(
        rows.iter().any(|r| r["step"] == json!(1000)),
        "the last row is kept"
    );
    assert_eq!(
        a.get("/api/runs/nope/metrics").await.status,
        StatusCode::NOT_FOUND
    );
    assert_eq!(
        a.get("/api/runs/..%2Fruns/metrics").await.status,
        StatusCode::NOT_FOUND
    );
    let e = a.get("/api/evals").await.json();
    assert_eq!(e["evals"][0]["json"]["methods"]["lmp-a"], json!({}));
    assert!(
        e["evals"][0]["markdown"]
            .as_str()
            .unwrap()
            .contains("| 1 | 2 |")
    );
}

/// `taco experiment` reports in an evaluation folder: listed with their verdicts and plots;
/// a listed plot is served as PNG, anything else is not found.
#[tokio::test]
async fn experiment_reports_and_their_plots_are_served() {
    let dir = tempfile::tempdir().unwrap();
    let exp = dir.path().join("evals/exp-a");
    std::fs::create_dir_all(exp.join("plots")).unwrap();
    std::fs::write(
        exp.join("report.md"),
        "# Report\n\n![loss](plots/state-loss-lmp.png)\n",
    )
    .unwrap();
    std::fs::write(
        exp.join("report.json"),
        r#"{"presets": {"state": {"verdict": "state: goal NOT met"}}}"#,
    )
    .unwrap();
    let png = b"\x89PNG\r\n\x1a\nfake";
    std::fs::write(exp.join("plots/state-loss-lmp.png"), png).unwrap();
    std::fs::write(exp.join("secret.txt"), "no").unwrap();
    let a = api(recorded(), vec![], vec![dir.path().join("evals")]).await;
    let r = a.get("/api/reports").await.json();
    assert_eq!(r["reports"][0]["name"], json!("exp-a"));
    assert_eq!(r["reports"][0]["verdicts"], json!(["state: goal NOT met"]));
    assert_eq!(r["reports"][0]["plots"], json!(["state-loss-lmp.png"]));
    let got = a.get("/api/reports/exp-a/plots/state-loss-lmp.png").await;
    assert_eq!(got.status, StatusCode::OK);
    assert_eq!(got.body, png.to_vec());
    for bad in [
        "/api/reports/exp-a/plots/..%2Fsecret.txt",
        "/api/reports/exp-a/plots/secret.txt",
        "/api/reports/nope/plots/state-loss-lmp.png",
    ] {
        assert_eq!(a.get(bad).await.status, StatusCode::NOT_FOUND, "{bad}");
    }
}

#[tokio::test]
async fn the_token_guards_reads_edits_and_hosts() {
    let root = recorded();
    // Loopback without --token: reads open, the page carries the token, other hosts refused.
    let a = api(root, vec![], vec![]).await;
    let page = a.get("/episodes/play/x?t=1").await;
    assert_eq!(page.status, StatusCode::OK);
    let html = String::from_utf8(page.body).unwrap();
    assert!(html.contains(&a.token) && !html.contains("{{TOKEN}}"));
    let js = a.get("/assets/app.js").await;
    assert_eq!(js.headers[header::CONTENT_TYPE], "text/javascript");
    assert!(a.get("/assets/app.css").await.status.is_success());
    let rebound = a
        .call(
            Request::get("/api/episodes")
                .header(header::HOST, "evil.example:8080")
                .body(Body::empty())
                .unwrap(),
        )
        .await;
    assert_eq!(rebound.status, StatusCode::FORBIDDEN);
    // With --token: every API call needs it; the page never carries it.
    let mut args = WebArgs::local(root.to_owned(), vec![], vec![], 0);
    args.token = Some("s3cret-token".into());
    let t = api_with(args.clone()).await;
    assert_eq!(
        t.get("/api/episodes").await.status,
        StatusCode::UNAUTHORIZED
    );
    assert!(
        !String::from_utf8(t.get("/").await.body)
            .unwrap()
            .contains("s3cret-token")
    );
    let with = |uri: &str, auth: (&'static str, String)| {
        Request::get(uri)
            .header(header::HOST, "127.0.0.1")
            .header(auth.0, auth.1)
            .body(Body::empty())
            .unwrap()
    };
    let ok = t
        .call(with(
            "/api/episodes",
            ("authorization", "Bearer s3cret-token".into()),
        ))
        .await;
    assert_eq!(ok.status, StatusCode::OK);
    let bad = t
        .send("POST", "/api/login", &json!({"token": "guess"}), None)
        .await;
    assert_eq!(bad.status, StatusCode::UNAUTHORIZED);
    let login = t
        .send(
            "POST",
            "/api/login",
            &json!({"token": "s3cret-token"}),
            None,
        )
        .await;
    assert_eq!(login.status, StatusCode::NO_CONTENT);
    let cookie = login.headers[header::SET_COOKIE]
        .to_str()
        .unwrap()
        .to_owned();
    assert!(cookie.contains("HttpOnly") && cookie.contains("SameSite=Strict"));
    let pair = cookie.split(';').next().unwrap().to_owned();
    let ok = t.call(with("/api/episodes", ("cookie", pair))).await;
    assert_eq!(ok.status, StatusCode::OK);
    // Another address needs a token; a short one is refused.
    let mut open = WebArgs::local(root.to_owned(), vec![], vec![], 0);
    open.listen = "0.0.0.0:0".parse().unwrap();
    assert!(
        taco_web::node::check(&open)
            .unwrap_err()
            .to_string()
            .contains("--token")
    );
    open.token = Some("short".into());
    assert!(taco_web::node::check(&open).is_err());
    open.token = Some("long-enough-token".into());
    taco_web::node::check(&open).unwrap();
    let mut remote = WebArgs::local(root.to_owned(), vec![], vec![], 0);
    remote.remote = true;
    assert!(
        taco_web::node::check(&remote)
            .unwrap_err()
            .to_string()
            .contains("--dataset")
    );
}
