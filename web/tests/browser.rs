//! The dashboard in a real browser: Debian's chromium driven by playwright-core
//! (`web/tests/browser/dashboard.mjs`) against the real server on a recorded dataset — the
//! list, a filter, an episode played and scrubbed with the plot cursor following, a tag edited
//! and still there after a reload, an error card for a missing episode, the live and training
//! pages. Screenshots land in `target/browser-shots/`.
#![allow(clippy::unwrap_used)]

mod common;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use taco_bus::Bus;
use taco_web::WebArgs;

fn write_run(dir: &Path) {
    let run = dir.join("runs/demo-lmp");
    std::fs::create_dir_all(run.join("checkpoints")).unwrap();
    let mut lines = String::new();
    for step in (20..=300).step_by(20) {
        let loss = 12.0 * (-(step as f64) / 80.0).exp() + 0.7;
        lines += &format!(
            "{{\"algorithm\":\"lmp\",\"split\":\"train\",\"step\":{step},\"loss\":{loss},\"kl\":{}}}\n",
            loss / 2.0
        );
    }
    std::fs::write(run.join("metrics.jsonl"), lines).unwrap();
    std::fs::write(
        run.join("checkpoints/lmp-00000300.json"),
        r#"{"id":"lmp-00000300","step":300}"#,
    )
    .unwrap();
    std::fs::write(run.join("checkpoints/latest"), "lmp-00000300").unwrap();
    let eval = dir.join("eval");
    std::fs::create_dir_all(&eval).unwrap();
    std::fs::write(eval.join("eval.json"), r#"{"methods": {"demo-lmp": {}}}"#).unwrap();
    std::fs::write(
        eval.join("eval.md"),
        "### Single task, one goal image\n\n| Task \\ Method | oracle | demo-lmp |\n|---|---|---|\n| open_drawer | 100.0% (2) | 50.0% (2) |\n| **Average over tasks** | **100.0%** | **50.0%** |\n",
    )
    .unwrap();
    // A `taco experiment` report with one plot.
    let exp = eval.join("experiment");
    std::fs::create_dir_all(exp.join("plots")).unwrap();
    std::fs::write(
        exp.join("report.md"),
        "# TACO-RL vs LMP vs CQL+HER\n\n| Method | Avg. Len. |\n|---|---|\n| tacorl | 0.50 ± 0.10 |\n\n![loss](plots/state-loss-lmp.png)\n",
    )
    .unwrap();
    std::fs::write(
        exp.join("report.json"),
        r#"{"presets": {"state": {"verdict": "state: goal NOT met"}}}"#,
    )
    .unwrap();
    image::RgbImage::from_pixel(32, 16, image::Rgb([31, 119, 180]))
        .save(exp.join("plots/state-loss-lmp.png"))
        .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_works_in_chromium() {
    let (chromium, here) = common::browser_setup("playwright-core");
    let script = here.join("tests/browser/dashboard.mjs");
    let data = common::scratch();
    let extra = tempfile::tempdir().unwrap();
    write_run(extra.path());
    let episodes = common::episode_ids(data.path()).len();
    let (bus, peer) = Bus::loopback_pair().await.unwrap();
    let args = WebArgs::local(
        data.path().to_owned(),
        vec![extra.path().join("runs")],
        vec![extra.path().join("eval")],
        0,
    );
    let dashboard = taco_web::node::start(bus, &args).await.unwrap();
    // A robot on the bus, so that the live page has something to show.
    let live = tokio::spawn(async move {
        let keys = peer.keys().clone();
        let status = taco_proto::examples::teleop_status();
        let frame = taco_proto::examples::raw_rgb(64, 48);
        let cam = keys.camera_rgb("static").unwrap();
        loop {
            let _ = peer.put(&keys.teleop_status(), &status).await;
            let _ = peer.put(&cam, &frame).await;
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    });
    let shots = here.join("../target/browser-shots");
    // Only this run's screenshots count.
    let _ = std::fs::remove_dir_all(&shots);
    std::fs::create_dir_all(&shots).unwrap();
    let url = format!("http://{}", dashboard.addr);
    let out = tokio::task::spawn_blocking(move || {
        Command::new("node")
            .arg(&script)
            .env("BASE_URL", url)
            .env("SHOTS_DIR", &shots)
            .env("EXPECT_EPISODES", episodes.to_string())
            .env("EXPECT_DATASET", "play")
            .env("EXPECT_RUNS", "1")
            .env("EXPECT_EVAL", "1")
            .env("CHROMIUM", chromium)
            .output()
            .expect("node runs (Node.js is on the machine; `make setup` checks)")
    })
    .await
    .unwrap();
    live.abort();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "browser test failed:\n{stdout}\n{stderr}"
    );
    let shots: Vec<_> = std::fs::read_dir(here.join("../target/browser-shots"))
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().extension().is_some_and(|x| x == "png"))
        .collect();
    assert!(shots.len() >= 4, "screenshots: {}", shots.len());
    dashboard.stop().await.unwrap();
}
