//! The dashboard stage: `taco web` over the demo's outputs, checked the way a browser asks.

use anyhow::{Context as _, ensure};
use taco_bus::Bus;

use super::DemoArgs;

/// Serves the dashboard over the demo's outputs (episodes, runs, evaluation), checks it the
/// way the browser asks (list, an episode, its plot data and a frame of each camera), and
/// keeps it up until Ctrl-C — or, with `--exit`, stops after the check (on a free port, so
/// that tests never collide with a dashboard already on 8080).
pub(super) async fn web_stage(args: &DemoArgs, recorded: usize) -> anyhow::Result<()> {
    let listen = if args.exit {
        std::net::SocketAddr::from(([127, 0, 0, 1], 0))
    } else {
        args.web_listen
    };
    let mut web_args = taco_web::WebArgs::local(
        args.out.join("data"),
        vec![args.out.join("runs")],
        vec![args.out.join("eval")],
        0,
    );
    web_args.listen = listen;
    let (bus, _peer) = Bus::loopback_pair().await?;
    let dashboard = taco_web::node::start(bus, &web_args)
        .await
        .with_context(|| {
            format!(
                "starting the dashboard (another one on {listen}? pass --web-listen 127.0.0.1:PORT)"
            )
        })?;
    let addr = dashboard.addr;
    let checked = tokio::task::spawn_blocking(move || check_dashboard(addr)).await??;
    ensure!(
        checked.episodes >= recorded,
        "the dashboard lists {} episodes; the demo recorded {recorded}",
        checked.episodes
    );
    println!(
        "  web       {} episodes ({:.1} s), {} runs, {} evaluation tables; one episode opened: {} plot groups, {} camera frames",
        checked.episodes,
        checked.total_s,
        checked.runs,
        checked.evals,
        checked.groups,
        checked.frames
    );
    if args.exit {
        dashboard.stop().await?;
        return Ok(());
    }
    println!("\n  dashboard  {}   (Ctrl-C stops)", dashboard.url());
    crate::ctrl_c().await;
    dashboard.stop().await?;
    Ok(())
}

pub(super) struct DashboardCheck {
    pub(super) episodes: usize,
    pub(super) total_s: f64,
    pub(super) runs: usize,
    pub(super) evals: usize,
    pub(super) groups: usize,
    pub(super) frames: usize,
}

pub(super) fn check_dashboard(addr: std::net::SocketAddr) -> anyhow::Result<DashboardCheck> {
    let mut c = crate::http::Client::connect(addr)?;
    let ok = |r: crate::http::Reply, what: &str| -> anyhow::Result<crate::http::Reply> {
        ensure!(
            r.status == 200,
            "dashboard {what}: HTTP {} {}",
            r.status,
            String::from_utf8_lossy(&r.body)
        );
        Ok(r)
    };
    let list = ok(c.get("/api/episodes")?, "episode list")?.json()?;
    let episodes = list["episodes"].as_array().cloned().unwrap_or_default();
    let first = episodes.first().context("the dashboard lists no episode")?;
    let (dataset, id) = (
        first["dataset"].as_str().unwrap_or_default(),
        first["id"].as_str().unwrap_or_default(),
    );
    let detail = ok(c.get(&format!("/api/episodes/{dataset}/{id}"))?, "episode")?.json()?;
    let series = ok(
        c.get(&format!("/api/episodes/{dataset}/{id}/series?view=15hz"))?,
        "plot data",
    )?
    .json()?;
    let mut frames = 0;
    for cam in detail["cameras"]["raw"]
        .as_array()
        .cloned()
        .unwrap_or_default()
    {
        let cam = cam.as_str().unwrap_or_default();
        let r = ok(
            c.get(&format!(
                "/api/episodes/{dataset}/{id}/frame?stream={cam}&t_s=1.0"
            ))?,
            "frame",
        )?;
        ensure!(
            r.header("content-type") == Some("image/jpeg"),
            "frame of {cam} is not a JPEG"
        );
        frames += 1;
    }
    let runs = ok(c.get("/api/runs")?, "runs")?.json()?;
    let evals = ok(c.get("/api/evals")?, "evaluations")?.json()?;
    Ok(DashboardCheck {
        episodes: episodes.len(),
        total_s: list["stats"]["total_hours"].as_f64().unwrap_or(0.0) * 3600.0,
        runs: runs["runs"].as_array().map_or(0, Vec::len),
        evals: evals["evals"].as_array().map_or(0, Vec::len),
        groups: series["groups"].as_array().map_or(0, Vec::len),
        frames,
    })
}
