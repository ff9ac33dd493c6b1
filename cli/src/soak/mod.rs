//! `taco soak --minutes 60`: the whole pipeline left running on this machine, as a lab leaves
//! it on the robot PC, measured per service (a benchmark, not a test). Every service is a
//! process of its own over the flag-less one-host Zenoh topology, on an endpoint of the
//! soak's own: the simulator `r1` with the scripted operator starting and stopping episodes
//! through teleop, the collector recording them, `taco derive` run over them every few
//! minutes, a second simulator `r2` driven in closed loop by the policy server (a new loop
//! every 20 s), and the dashboard asked what a browser asks every 5 s. The soak samples each
//! process's RSS, open files and CPU from `/proc`, listens to every status stream, and at the
//! end reads every episode with the Python `mcap` package; it writes `report.json` and
//! `report.md` with the goals checked (RSS growth < 5 % after warm-up, nothing dropped, no
//! cadence flag, every episode readable).

mod dashboard;
mod episodes;
mod procs;
mod report;
mod watch;

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context as _, ensure};
use serde_json::{Value, json};
use taco_bus::{Bus, BusArgs};

use dashboard::{WebTimes, poll_dashboard};
use episodes::{read_independently, scan_episodes};
use procs::Service;
use report::{DeriveRun, Ending, SoakReport, WebFigures, describe_exit, service_figures};
use watch::{Heard, Watch};

/// The name the policy server serves under.
const POLICY: &str = "soak";
const DATASET: &str = "play";
/// The order services are stopped in at the end.
const STOP_ORDER: [&str; 6] = ["collector", "web", "policy", "sim-r2", "teleop", "sim-r1"];
/// How long a service gets after SIGINT before it is killed.
const STOP_GRACE: Duration = Duration::from_secs(30);

#[derive(Debug, clap::Args)]
pub struct SoakArgs {
    /// Minutes the services run.
    #[arg(long, default_value_t = 60.0)]
    minutes: f64,
    /// Where the soak writes its dataset, logs and report (must not hold an earlier soak).
    #[arg(long, default_value = "soak-out")]
    out: PathBuf,
    /// Seconds from the start whose memory growth does not count (allocators, caches and
    /// Zenoh's buffers filling: the dashboard's 256 MiB chunk cache took 10–15 min of polls
    /// to fill) [default: a quarter of the run, at most 900].
    #[arg(long)]
    warmup_s: Option<f64>,
    /// Seconds between samples of each process.
    #[arg(long, default_value_t = 5.0)]
    sample_s: f64,
    /// Shortest and longest episode of the scripted operator, seconds.
    #[arg(long, num_args = 2, value_names = ["MIN", "MAX"], default_values_t = [20.0, 40.0])]
    episode_s: Vec<f64>,
    /// Seconds between `taco derive` runs over what is recorded so far (and one at the end).
    #[arg(long, default_value_t = 300.0)]
    derive_every_s: f64,
    /// A state-model checkpoint for the closed loop [default: a fresh, untrained TACO-RL of
    /// the `state` preset: the soak measures the services, not the policy].
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Python with the `mcap` package, for the independent read of every episode [default:
    /// $TACO_PYTHON, else .venv/bin/python].
    #[arg(long)]
    python: Option<PathBuf>,
    /// The scripted operator's seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print the report as JSON on stdout (the table goes to stderr).
    #[arg(long)]
    json: bool,
}

pub async fn run(args: SoakArgs) -> anyhow::Result<()> {
    ensure!(
        args.minutes > 0.0 && args.minutes.is_finite(),
        "--minutes must be positive"
    );
    ensure!(args.sample_s > 0.0, "--sample-s must be positive");
    ensure!(
        args.episode_s.len() == 2
            && args.episode_s[0] > 0.0
            && args.episode_s[0] <= args.episode_s[1],
        "--episode-s MIN MAX with 0 < MIN <= MAX"
    );
    let duration_s = args.minutes * 60.0;
    let warmup_s = args.warmup_s.unwrap_or((duration_s / 4.0).min(900.0));
    let out = &args.out;
    let data = out.join("data");
    let logs = out.join("logs");
    let raw = data.join(DATASET).join("raw");
    ensure!(
        std::fs::read_dir(&raw).map_or(true, |mut d| d.next().is_none()),
        "{} already holds episodes of an earlier soak: give another --out",
        raw.display()
    );
    for d in [&data, &logs] {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    let exe = std::env::current_exe().context("finding this taco binary")?;
    let started_unix_s = taco_proto::now_ns() / 1_000_000_000;
    let checkpoint = match &args.checkpoint {
        Some(p) => p.clone(),
        None => fresh_checkpoint(&out.join("checkpoint"))?,
    };

    // The soak's own session holds the one-host endpoint; every service joins it.
    let endpoint = format!("tcp/127.0.0.1:{}", taco_bus::free_loopback_port()?);
    let bus = Bus::open(&BusArgs {
        auto_endpoint: endpoint.clone(),
        ..BusArgs::default()
    })
    .await
    .context("opening the soak's Zenoh session")?;
    let watch = Watch::start(&bus, "r1", &["r2"], POLICY).await?;
    let web_addr: std::net::SocketAddr =
        format!("127.0.0.1:{}", taco_bus::free_loopback_port()?).parse()?;
    let mut services = start_services(&exe, &args, &endpoint, &checkpoint, web_addr, out)?;
    let t0 = Instant::now();
    let loops = watch::drive_closed_loops(
        &bus,
        "r2",
        POLICY,
        Duration::from_secs(20),
        15.0,
        Arc::clone(&watch.heard),
    )
    .await?;

    let web = Arc::new(Mutex::new(WebTimes::default()));
    let mut derive_runs = Vec::new();
    let mut deriving: Option<tokio::task::JoinHandle<DeriveRun>> = None;
    let (mut next_sample, mut next_web, mut next_derive) = (0.0, 5.0, args.derive_every_s);
    let bar = crate::progress_bar("soak", "{pos}/{len} s {msg}");
    bar.set_length(duration_s as u64);
    let mut stop_asked = std::pin::pin!(stop_signal());
    loop {
        let t = t0.elapsed().as_secs_f64();
        if t >= duration_s {
            break;
        }
        if t >= next_sample {
            next_sample += args.sample_s;
            for s in &mut services {
                if !s.sample(t)
                    && s.samples
                        .last()
                        .is_some_and(|l| t - l.t_s < args.sample_s * 1.5)
                {
                    tracing::error!(service = s.name, status = %describe_exit(s.exit), "soak: a service ended early");
                }
            }
        }
        if t >= next_web {
            next_web += 5.0;
            let web = Arc::clone(&web);
            tokio::task::spawn_blocking(move || poll_dashboard(web_addr, &web));
        }
        if t >= next_derive && deriving.as_ref().is_none_or(|d| d.is_finished()) {
            next_derive += args.derive_every_s;
            if let Some(d) = deriving.take() {
                derive_runs.push(d.await?);
            }
            deriving = Some(tokio::spawn(derive(
                exe.clone(),
                data.clone(),
                logs.clone(),
                t,
            )));
        }
        let h = watch.snapshot();
        bar.set_position(t as u64);
        bar.set_message(format!(
            "{} episodes, {} closed loops",
            h.episode_events.get("finalized").copied().unwrap_or(0),
            h.closed_loops_started
        ));
        tokio::select! {
            () = tokio::time::sleep(Duration::from_millis(250)) => {}
            () = &mut stop_asked => {
                tracing::warn!(after_s = t, "soak: stopped early; reporting what was measured");
                break;
            }
        }
    }
    bar.finish_and_clear();
    loops.abort();
    let wall_s = t0.elapsed().as_secs_f64();
    for s in &mut services {
        s.sample(wall_s);
    }
    let endings = tokio::task::spawn_blocking(move || {
        // The collector first, so that it finalizes the episode it records while every
        // stream still flows (stopping the robot first would end the episode on a gap).
        let mut endings: Vec<Option<Ending>> = services.iter().map(|_| None).collect();
        for name in STOP_ORDER {
            if let Some(i) = services.iter().position(|s| s.name == name) {
                endings[i] = Some(stop(&mut services[i]));
            }
        }
        let endings: Vec<Ending> = endings
            .into_iter()
            .zip(&mut services)
            .map(|(e, s)| e.unwrap_or_else(|| stop(s)))
            .collect();
        (services, endings)
    });
    let (services, endings) = endings.await?;
    if let Some(d) = deriving.take() {
        derive_runs.push(d.await?);
    }
    derive_runs.push(
        derive(
            exe.clone(),
            data.clone(),
            logs.clone(),
            t0.elapsed().as_secs_f64(),
        )
        .await,
    );
    let heard = watch.snapshot();
    drop(watch);
    bus.close().await.ok();

    let mut episodes = scan_episodes(&data)?;
    episodes.independent_read = Some(read_independently(&args, out, &data, &episodes));
    let web = web.lock().map(|w| w.figures()).unwrap_or_default();
    let figures: Vec<_> = services
        .iter()
        .zip(endings)
        .map(|(s, ending)| {
            service_figures(
                s.name,
                format!("taco {}", s.args.join(" ")),
                &s.samples,
                warmup_s,
                ending,
                procs::log_counts(&s.log),
                bus_facts(s.name, &heard, &web),
            )
        })
        .collect();
    let lost_on_bus: u64 = heard
        .streams
        .values()
        .map(|s| s.lost.saturating_sub(s.overflowed))
        .sum();
    let goals = report::goals(&figures, &episodes, lost_on_bus);
    let report = SoakReport {
        minutes: wall_s / 60.0,
        warmup_s,
        sample_s: args.sample_s,
        started_unix_s,
        wall_s,
        version: env!("CARGO_PKG_VERSION").to_owned(),
        machine: crate::machine::describe(),
        checkpoint: checkpoint.display().to_string(),
        all_goals_met: goals.iter().all(|g| g.met),
        services: figures,
        episodes,
        derive_runs,
        web,
        closed_loops_started: heard.closed_loops_started,
        policy_statuses_in_loop: heard.policy_statuses_in_loop,
        goals,
    };
    let md = report::markdown(&report);
    let json = serde_json::to_string_pretty(&json!({"report": report, "heard": heard}))?;
    std::fs::write(out.join("report.json"), &json)?;
    std::fs::write(out.join("report.md"), &md)?;
    if args.json {
        eprintln!("{md}");
        println!("{json}");
    } else {
        println!("{md}");
        println!("report: {}", out.join("report.md").display());
    }
    Ok(())
}

/// The services, started in the order a lab might type them (any order works).
fn start_services(
    exe: &Path,
    args: &SoakArgs,
    endpoint: &str,
    checkpoint: &Path,
    web_addr: std::net::SocketAddr,
    out: &Path,
) -> anyhow::Result<Vec<Service>> {
    let p = |p: PathBuf| p.display().to_string();
    let s = |v: &[&str]| v.iter().map(|s| (*s).to_owned()).collect::<Vec<_>>();
    let data = p(out.join("data"));
    let specs: Vec<(&'static str, Vec<String>)> = vec![
        (
            "teleop",
            vec![
                "teleop".into(),
                "--calibration-dir".into(),
                p(out.join("calibration")),
                "--recalibrate".into(),
            ],
        ),
        (
            "sim-r1",
            vec![
                "sim".into(),
                "--operator".into(),
                "--seed".into(),
                args.seed.to_string(),
                "--episode-s".into(),
                args.episode_s[0].to_string(),
                args.episode_s[1].to_string(),
            ],
        ),
        (
            "collector",
            [
                s(&["collect", "--root"]),
                vec![data.clone()],
                s(&["--dataset", DATASET]),
            ]
            .concat(),
        ),
        ("sim-r2", s(&["sim", "--robot", "r2"])),
        (
            "policy",
            [
                s(&["serve", "--checkpoint"]),
                vec![p(checkpoint.to_owned())],
                s(&["--name", POLICY, "--no-follow", "--device", "cpu"]),
            ]
            .concat(),
        ),
        (
            "web",
            [
                s(&["web", "--root"]),
                vec![data, "--listen".into(), web_addr.to_string()],
            ]
            .concat(),
        ),
    ];
    let env = [("RUST_LOG", "info,zenoh=warn"), ("NO_COLOR", "1")];
    let mut services = Vec::new();
    for (name, mut argv) in specs {
        argv.extend(["--zenoh-auto-endpoint".to_owned(), endpoint.to_owned()]);
        services.push(Service::start(exe, name, argv, &out.join("logs"), &env)?);
        // A moment between starts, as a person typing them would leave.
        std::thread::sleep(Duration::from_millis(300));
    }
    Ok(services)
}

/// Ctrl-C or SIGTERM: the soak ends early, stops its services in order and reports. (They
/// run in a process group of their own, so a terminal's Ctrl-C reaches only the soak.)
async fn stop_signal() {
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        () = term => {}
    }
}

fn stop(s: &mut Service) -> Ending {
    let early = s.exit.is_some();
    let (status, killed) = s.stop(STOP_GRACE);
    Ending {
        how: describe_exit(status),
        early,
        killed,
    }
}

/// An untrained TACO-RL of the state preset, written under `dir`; its JSON.
fn fresh_checkpoint(dir: &Path) -> anyhow::Result<PathBuf> {
    let cfg = taco_trainer::TrainConfig::resolve("state", None, &[])?;
    let scene = taco_sim::scene::Scene::default().snapshot(0);
    let scene_obs_dim = taco_proto::conventions::scene_obs(&scene).1.len() as i64;
    let ck = taco_policy_server::model::fresh_checkpoint(
        dir,
        "soak-untrained",
        taco_trainer::Algorithm::Tacorl,
        &cfg,
        scene_obs_dim,
    )
    .context("writing the soak's checkpoint")?;
    Ok(ck.meta_path)
}

/// `taco derive` over what is recorded so far, as a process of its own.
async fn derive(exe: PathBuf, data: PathBuf, logs: PathBuf, at_s: f64) -> DeriveRun {
    let t = Instant::now();
    let result = tokio::process::Command::new(&exe)
        .args(["derive", "--root"])
        .arg(&data)
        .args(["--dataset", DATASET])
        .env("NO_COLOR", "1")
        .output()
        .await;
    let duration_s = t.elapsed().as_secs_f64();
    let (ok, outcome) = match result {
        Ok(o) => {
            let text = format!(
                "{}{}",
                String::from_utf8_lossy(&o.stdout),
                String::from_utf8_lossy(&o.stderr)
            );
            let _ = std::fs::write(logs.join(format!("derive-{at_s:.0}s.log")), &text);
            let last = text
                .lines()
                .rev()
                .find(|l| !l.trim().is_empty())
                .unwrap_or("");
            (o.status.success(), last.chars().take(300).collect())
        }
        Err(e) => (false, format!("could not start: {e}")),
    };
    DeriveRun {
        at_s,
        duration_s,
        ok,
        outcome,
    }
}

/// What the bus said of one service.
fn bus_facts(name: &str, heard: &Heard, web: &WebFigures) -> Value {
    let stream = |suffix: &str| {
        heard
            .streams
            .iter()
            .find(|(k, _)| k.ends_with(suffix))
            .map(|(k, s)| json!({"topic": k, "stream": s}))
    };
    match name {
        "teleop" => json!({
            "status": stream("r1/teleop/status"),
            "last": heard.teleop.as_ref().map(|t| json!({"state": t.state, "counters": t.counters})),
        }),
        "sim-r1" | "sim-r2" => {
            let r = &name[4..];
            json!({
                "state": stream(&format!("{r}/robot/state")),
                "status": stream(&format!("{r}/robot/status")),
                "last": heard.robots.get(r).map(|s| json!({
                    "late_ticks": s.late_ticks,
                    "state_rate_hz": s.state_rate_hz,
                    "commands": s.counters,
                    "last_error": s.last_error,
                })),
            })
        }
        "collector" => json!({
            "status": stream("r1/collector/status"),
            "episode_events": heard.episode_events,
            "errors": heard.collector_errors,
            "worst_live_dropped": heard.collector_worst_live_dropped,
        }),
        "policy" => json!({
            "status": stream(&format!("policies/{POLICY}/status")),
            "last": heard.policy.as_ref().map(|p| json!({
                "requests": p.requests,
                "errors": p.errors,
                "latency_p50_ms": p.latency_p50_ms,
                "latency_p99_ms": p.latency_p99_ms,
            })),
            "worst_p99_ms": heard.policy_worst_p99_ms,
            "closed_loops_started": heard.closed_loops_started,
            "statuses_in_loop": heard.policy_statuses_in_loop,
        }),
        "web" => json!({ "http": web }),
        _ => Value::Null,
    }
}
