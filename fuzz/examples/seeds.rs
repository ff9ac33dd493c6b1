//! Writes the seed corpora of the fuzz targets into `fuzz/corpus/<target>/` (seed-*.bin; files
//! named otherwise — found inputs, regressions — are left alone):
//! `cargo run -p taco-fuzz --example seeds`. The seeds are made by taco's own encoders,
//! recorder and dataset, so they track the formats as these change.

use std::path::Path;

use axum::http::Method;
use taco_fuzz::fixture::{self, DATASET};
use taco_proto::{WireMessage, examples};

#[allow(clippy::print_stdout)] // a developer tool: it says what it wrote
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let corpus = Path::new(env!("CARGO_MANIFEST_DIR")).join("corpus");
    let mut seeds: Vec<(&str, Vec<Vec<u8>>)> = Vec::new();

    let wire = examples::all()
        .into_iter()
        .filter_map(|m| taco_fuzz::wire::input(m.encoding(), &m.encode().ok()?))
        .filter(|s| s.len() <= 4096)
        .collect();
    seeds.push(("wire", wire));

    let root = fixture::recorded();
    let ids = fixture::episode_ids(root);
    let id = ids
        .first()
        .ok_or("the fixture recorded no episode")?
        .to_string();
    let range = |offset: u64, len: u64| {
        let mut v = vec![0u8];
        v.extend(
            taco_proto::FileRange { offset, len }
                .encode()
                .unwrap_or_default(),
        );
        v
    };
    let with = |item: &str, tail: &[u8]| {
        let mut v = item.as_bytes().to_vec();
        v.push(0);
        v.extend_from_slice(tail);
        v
    };
    let mut params = vec![1u8];
    params.extend(100u64.to_le_bytes());
    params.extend(64u64.to_le_bytes());
    seeds.push((
        "dataset_service",
        vec![
            with("catalog", &[]),
            with("manifest", &[]),
            with(&format!("sidecar/{id}"), &[]),
            with(&format!("file/raw/{id}.mcap"), &range(0, 512)),
            with(&format!("file/meta/{id}.json"), &params),
            with("file/derived/15hz/stats.json", &range(10, 100)),
            with(&format!("file/derived/15hz/{id}.mcap"), &range(1 << 40, 8)),
            with("file/raw/../../etc/passwd", &range(0, 8)),
        ],
    ));

    let mut edit = examples::curation_edit();
    edit.episode_id = id.clone();
    let mut clear = edit.clone();
    clear.clear_success = true;
    clear.tags = Some(vec!["a".into(), "b".into()]);
    seeds.push((
        "curation",
        [edit, clear]
            .iter()
            .filter_map(|e| e.encode().ok())
            .collect(),
    ));

    let (finished, partials) = fixture::small_episode();
    let mut cut = partials.clone();
    cut.push(finished[..finished.len() * 2 / 3].to_vec());
    seeds.push(("mcap_index", vec![finished.clone()]));
    seeds.push(("salvage", cut));

    let json = |v: serde_json::Value| v.to_string().into_bytes();
    let d = DATASET;
    seeds.push((
        "web_api",
        vec![
            taco_fuzz::web_api::input(&Method::GET, false, "/api/info", b""),
            taco_fuzz::web_api::input(&Method::GET, false, "/api/episodes?tag=a&success=yes", b""),
            taco_fuzz::web_api::input(&Method::GET, false, &format!("/api/episodes/{d}/{id}"), b""),
            taco_fuzz::web_api::input(
                &Method::GET,
                false,
                &format!("/api/episodes/{d}/{id}/series?topics=robot/state&from_s=0&to_s=2"),
                b"",
            ),
            taco_fuzz::web_api::input(
                &Method::GET,
                false,
                &format!("/api/episodes/{d}/{id}/events"),
                b"",
            ),
            taco_fuzz::web_api::input(
                &Method::GET,
                false,
                &format!("/api/episodes/{d}/{id}/frame?stream=camera/static/rgb&t_s=1.5"),
                b"",
            ),
            taco_fuzz::web_api::input(
                &Method::PATCH,
                true,
                &format!("/api/episodes/{d}/{id}/curation"),
                &json(serde_json::json!({"add_tags": ["good"], "success": true, "notes": "n"})),
            ),
            taco_fuzz::web_api::input(
                &Method::POST,
                true,
                "/api/curation/bulk",
                &json(
                    serde_json::json!({"episodes": [{"dataset": d, "id": id}], "add_tags": ["x"]}),
                ),
            ),
            taco_fuzz::web_api::input(
                &Method::POST,
                false,
                "/api/login",
                &json(serde_json::json!({"token": "no"})),
            ),
            taco_fuzz::web_api::input(&Method::GET, false, "/api/runs", b""),
            taco_fuzz::web_api::input(&Method::GET, false, "/api/xr", b""),
        ],
    ));

    let sample = |seq: u64, t_ms: f64, x: f64| {
        serde_json::json!({"type": "sample", "seq": seq, "t_ms": t_ms, "p": [x, 1.2, -0.3],
            "q": [0.0, 0.0, 0.0, 1.0], "valid": true, "grip": seq > 1, "trigger": 0.25,
            "menu": false, "stick": [0.0, 0.5], "stick_pressed": false})
        .to_string()
    };
    let hello = serde_json::json!({"type": "hello", "takeover": false, "hand": "right",
        "mode": "immersive-vr", "agent": "seed"})
    .to_string();
    let pong = serde_json::json!({"type": "pong", "id": 1, "t_ms": 1000.0}).to_string();
    let lines: Vec<String> = std::iter::once(hello)
        .chain((0..6).map(|k| sample(k, 1000.0 + 11.0 * k as f64, 0.1 * k as f64)))
        .chain([pong, r#"{"type":"bye"}"#.to_owned()])
        .collect();
    seeds.push(("xr", vec![lines.join("\n").into_bytes()]));

    for (target, inputs) in seeds {
        let dir = corpus.join(target);
        std::fs::create_dir_all(&dir)?;
        for old in std::fs::read_dir(&dir)?.flatten() {
            if old.file_name().to_string_lossy().starts_with("seed-") {
                std::fs::remove_file(old.path())?;
            }
        }
        for (i, input) in inputs.iter().enumerate() {
            std::fs::write(dir.join(format!("seed-{i:02}.bin")), input)?;
        }
        println!("{target}: {} seeds", inputs.len());
    }
    Ok(())
}
