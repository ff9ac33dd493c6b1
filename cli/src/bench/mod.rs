//! `taco bench <name> [--json]`: each benchmark measures taco's path against a baseline in the
//! same run and reports the ratio, since these machines are noisy. One JSON object on stdout
//! with `--json`; a readable table otherwise (on stderr when `--json` is given).

use std::hint::black_box;
use std::time::{Duration, Instant};

use anyhow::{Context as _, ensure};
use serde_json::{Value, json};
use taco_bus::{Bus, Delivery};
use taco_proto::{RawImage, RobotState, WireMessage, examples};

mod derive;
#[cfg(feature = "torch")]
mod policy;
mod record;
mod robot;
mod teleop;
#[cfg(feature = "torch")]
mod train;
mod web;
mod xr;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Name {
    /// Encode/decode through proto (with validation) against bare serde_json / prost.
    Proto,
    /// Typed publish/subscribe through bus against raw Zenoh puts, over loopback.
    Bus,
    /// One 30 Hz simulator tick: physics and each RGB-D camera, against a ray-casting
    /// reference renderer and the real-time budget.
    Sim,
    /// Controller sample → EeCommand latency through the teleop mapping, in process and across
    /// two processes on loopback, against decode+encode alone and a bare Zenoh ping-pong.
    Teleop,
    /// Recording: the file path against a plain sequential write, and N 640×480 cameras at
    /// 30 Hz (raw and JPEG) over loopback Zenoh into the collector, up to the largest N held.
    Record,
    /// Derivation raw → 15 Hz against just reading the raw file.
    Derive,
    /// The Franka driver on franka-sim: command → moved state against a bare Zenoh round
    /// trip, and the driver's CPU per second.
    Robot,
    /// LMP and TACO-RL updates (cpu and paper presets) against the same model in PyTorch, and
    /// fed by the prefetching loader against a batch in memory.
    #[cfg(feature = "torch")]
    Train,
    /// Act latency through the policy server (1 and 8 clients, loopback Zenoh) against the
    /// bare model forward and a bare Zenoh round trip of the same payload.
    #[cfg(feature = "torch")]
    Policy,
    /// The dashboard on a one-hour episode over HTTP: first frame and plot data against the
    /// 2 s target and an index-less read, playback frames/s against JPEG encoding alone.
    Web,
    /// The WebXR link (web/XR.md) on loopback: a WebSocket sample → `vr/controller` against a
    /// bare Zenoh put of the same bytes, and sample → `robot/cmd` through `taco sim` and
    /// `taco teleop` against the same sample put on the bus directly.
    Xr,
}

#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    #[arg(value_enum)]
    name: Name,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// Scale the iteration counts (1.0 = default).
    #[arg(long, default_value_t = 1.0)]
    scale: f64,
    /// Internal: run as the far end of `bench teleop`, connecting to this loopback port.
    #[arg(long, hide = true)]
    responder: Option<u16>,
}

struct Case {
    name: &'static str,
    unit: &'static str,
    taco: f64,
    baseline_name: &'static str,
    baseline: f64,
    /// True when smaller is better (time per op), false for rates.
    lower_is_better: bool,
}

impl Case {
    fn ratio(&self) -> f64 {
        if self.lower_is_better {
            self.taco / self.baseline
        } else {
            self.baseline / self.taco
        }
    }

    fn to_json(&self) -> Value {
        json!({
            "case": self.name, "unit": self.unit, "taco": self.taco,
            "baseline": self.baseline_name, "baseline_value": self.baseline,
            "cost_ratio": self.ratio(),
        })
    }
}

fn ns_per_op(iters: u64, mut f: impl FnMut()) -> f64 {
    // Warm up, then time.
    for _ in 0..iters / 10 {
        f();
    }
    let t = Instant::now();
    for _ in 0..iters {
        f();
    }
    t.elapsed().as_nanos() as f64 / iters as f64
}

fn proto_cases(scale: f64) -> anyhow::Result<(Value, Vec<Case>)> {
    let n = ((20_000.0 * scale) as u64).max(100);
    let state = examples::robot_state();
    let state_bytes = state.encode()?;
    let image = examples::raw_rgb(200, 150);
    let image_bytes = image.encode()?;
    let n_img = (n / 20).max(50);
    let cases = vec![
        Case {
            name: "decode RobotState (JSON)",
            unit: "ns/op",
            taco: ns_per_op(n, || {
                black_box(RobotState::decode(black_box(&state_bytes)).ok());
            }),
            baseline_name: "serde_json::from_slice, no checks",
            baseline: ns_per_op(n, || {
                black_box(serde_json::from_slice::<RobotState>(black_box(&state_bytes)).ok());
            }),
            lower_is_better: true,
        },
        Case {
            name: "encode RobotState (JSON)",
            unit: "ns/op",
            taco: ns_per_op(n, || {
                black_box(black_box(&state).encode().ok());
            }),
            baseline_name: "serde_json::to_vec, no checks",
            baseline: ns_per_op(n, || {
                black_box(serde_json::to_vec(black_box(&state)).ok());
            }),
            lower_is_better: true,
        },
        Case {
            name: "decode RawImage 200x150 rgb8 (protobuf)",
            unit: "ns/op",
            taco: ns_per_op(n_img, || {
                black_box(RawImage::decode(black_box(&image_bytes)).ok());
            }),
            baseline_name: "prost::Message::decode, no checks",
            baseline: ns_per_op(n_img, || {
                black_box(
                    <RawImage as prost::Message>::decode(black_box(image_bytes.as_slice())).ok(),
                );
            }),
            lower_is_better: true,
        },
    ];
    Ok((
        json!({ "iterations": n, "image_iterations": n_img, "robot_state_bytes": state_bytes.len(), "image_bytes": image_bytes.len() }),
        cases,
    ))
}

/// One timed burst of `n` typed messages; returns (delivered, msg/s up to the last delivery).
async fn typed_burst(
    publ: &taco_bus::Publisher<RobotState>,
    sub: &mut taco_bus::Subscriber<RobotState>,
    n: u64,
) -> anyhow::Result<(u64, f64)> {
    let msg = examples::robot_state();
    let t = Instant::now();
    for _ in 0..n {
        publ.put(&msg).await?;
    }
    let mut got = 0u64;
    let mut last = t.elapsed();
    while got < n {
        match tokio::time::timeout(Duration::from_millis(500), sub.recv()).await {
            Ok(r) => {
                r?;
                got += 1;
                last = t.elapsed();
            }
            Err(_) => break,
        }
    }
    Ok((got, got as f64 / last.as_secs_f64()))
}

/// What the baseline's bare callback records: how many arrived, and when the last did.
#[derive(Default)]
struct Arrivals {
    count: u64,
    last: Option<Instant>,
}

/// The same burst as raw zenoh puts counted by a bare callback.
async fn raw_burst(
    publ: &taco_bus::zenoh::pubsub::Publisher<'_>,
    arrivals: &std::sync::Mutex<Arrivals>,
    bytes: &[u8],
    n: u64,
) -> anyhow::Result<(u64, f64)> {
    let lock = || {
        arrivals
            .lock()
            .map_err(|_| anyhow::anyhow!("arrival counter poisoned"))
    };
    *lock()? = Arrivals::default();
    let t = Instant::now();
    for _ in 0..n {
        publ.put(bytes.to_vec())
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    // The callback cannot be awaited: check until all arrived or nothing moved for 500 ms.
    let mut seen = 0;
    let mut idle = Instant::now();
    while idle.elapsed() < Duration::from_millis(500) {
        let now = lock()?.count;
        if now == n {
            break;
        }
        if now != seen {
            seen = now;
            idle = Instant::now();
        }
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    let a = lock()?;
    let elapsed = a.last.map_or(Duration::MAX, |l| l - t);
    Ok((a.count, a.count as f64 / elapsed.as_secs_f64()))
}

async fn bus_cases(scale: f64) -> anyhow::Result<(Value, Vec<Case>)> {
    const ROUNDS: usize = 5;
    let n = ((5_000.0 * scale) as u64).max(100);
    let (a, b) = Bus::loopback_pair().await?;
    let key = a.keys().robot_state();

    // taco: typed publisher -> typed subscriber, encode and decode included.
    let mut sub = b
        .subscriber::<RobotState>(&key, Delivery::Queue(n as usize + 16))
        .await?;
    let publ = a.publisher::<RobotState>(&key).await?;
    ensure!(
        publ.wait_for_subscribers(Duration::from_secs(10)).await?,
        "no subscriber matched"
    );

    // Baseline: raw zenoh put of the same bytes at the same QoS, counted in a bare callback.
    let raw_key = format!("{key}-raw");
    let arrivals = std::sync::Arc::new(std::sync::Mutex::new(Arrivals::default()));
    let c = arrivals.clone();
    let _raw_sub = b
        .session()
        .declare_subscriber(raw_key.clone())
        .callback(move |_s| {
            if let Ok(mut a) = c.lock() {
                a.count += 1;
                a.last = Some(Instant::now());
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let raw_pub = a
        .session()
        .declare_publisher(raw_key)
        .priority(taco_bus::zenoh::qos::Priority::InteractiveHigh)
        .express(true)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let deadline = Instant::now() + Duration::from_secs(10);
    while !raw_pub
        .matching_status()
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?
        .matching()
    {
        ensure!(
            Instant::now() < deadline,
            "baseline subscriber never matched"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let bytes = examples::robot_state().encode()?;

    // Alternate the two, several rounds, and keep each side's best: the first burst of a
    // process pays for warm-up, and these machines are noisy.
    let (mut taco_best, mut raw_best) = (0.0f64, 0.0f64);
    let (mut taco_delivered, mut raw_delivered) = (Vec::new(), Vec::new());
    for _ in 0..ROUNDS {
        let (got, rate) = typed_burst(&publ, &mut sub, n).await?;
        taco_delivered.push(got);
        taco_best = taco_best.max(rate);
        let (got, rate) = raw_burst(&raw_pub, &arrivals, &bytes, n).await?;
        raw_delivered.push(got);
        raw_best = raw_best.max(rate);
    }
    a.close().await?;
    b.close().await?;
    Ok((
        json!({
            "messages_per_round": n, "rounds": ROUNDS, "statistic": "best round",
            "taco_delivered": taco_delivered, "baseline_delivered": raw_delivered,
            "transport": "tcp/127.0.0.1, two sessions in one process, express, drop on congestion",
        }),
        vec![Case {
            name: "RobotState pub/sub throughput",
            unit: "msg/s",
            taco: taco_best,
            baseline_name: "raw zenoh put + bare callback, same bytes",
            baseline: raw_best,
            lower_is_better: false,
        }],
    ))
}

fn ms_per_op(iters: u64, f: impl FnMut()) -> f64 {
    ns_per_op(iters, f) / 1e6
}

fn sim_cases(scale: f64) -> anyhow::Result<(Value, Vec<Case>)> {
    use taco_sim::cameras::{Cameras, scene_cuboids};
    use taco_sim::operator::{Operator, OperatorConfig, VR_PERIOD_NS};
    use taco_sim::render::{RgbdFrame, raycast_reference};
    use taco_sim::scene::Scene;

    const TICK_NS: u64 = 3 * VR_PERIOD_NS;
    const BUDGET_MS: f64 = 1e3 / 30.0;
    let n = ((300.0 * scale) as u64).max(30);
    // A scene in play: let the operator work for 40 simulated seconds first.
    let mut scene = Scene::default();
    let mut op = Operator::new(OperatorConfig::default(), &scene);
    let mut t: u64 = 0;
    let mut advance = |scene: &mut Scene, op: &mut Operator| -> anyhow::Result<()> {
        for _ in 0..3 {
            let s = op.step(t * VR_PERIOD_NS, scene);
            t += 1;
            if let Some(c) = s.command {
                scene.command(&c)?;
            }
        }
        Ok(())
    };
    for _ in 0..1200 {
        advance(&mut scene, &mut op)?;
        scene.step(TICK_NS);
    }
    // Physics: one tick of the scene (arm, IK, interaction rules), commands fed by the operator.
    let mut physics_ns = 0u128;
    let mut operator_ns = 0u128;
    for _ in 0..n {
        let a = Instant::now();
        advance(&mut scene, &mut op)?;
        let b = Instant::now();
        scene.step(TICK_NS);
        physics_ns += b.elapsed().as_nanos();
        operator_ns += (b - a).as_nanos();
    }
    let physics_ms = physics_ns as f64 / n as f64 / 1e6;
    let operator_ms = operator_ns as f64 / n as f64 / 1e6;

    let mut cams = Cameras::new();
    cams.prepare(&scene);
    let static_ms = ms_per_op(n, || {
        black_box(cams.render_one(0, black_box(&scene)));
    });
    let gripper_ms = ms_per_op(n, || {
        black_box(cams.render_one(1, black_box(&scene)));
    });
    let prepare_ms = ms_per_op(n, || cams.prepare(black_box(&scene)));
    let mut boxes = Vec::new();
    scene_cuboids(&scene, &mut boxes);
    let rigs = cams.rigs().clone();
    let n_ref = (n / 10).max(5);
    let mut frame = RgbdFrame::new(1, 1);
    let mut reference = |i: usize| {
        let cam = rigs[i].camera(scene.base_from_tcp());
        ms_per_op(n_ref, || {
            raycast_reference(&cam, &boxes, [0, 0, 0], &mut frame);
        })
    };
    let static_ref_ms = reference(0);
    let gripper_ref_ms = reference(1);
    let tick_ms = physics_ms + prepare_ms + static_ms + gripper_ms;
    ensure!(tick_ms.is_finite() && tick_ms > 0.0, "no time measured");
    Ok((
        json!({
            "ticks": n, "reference_renders": n_ref, "cuboids": boxes.len(),
            "static_px": [150, 200], "gripper_px": [200, 200], "threads": 1,
            "scene": "after 40 s of scripted play (seed 0)",
            "operator_ms_per_tick": operator_ms,
            "tick_ms": tick_ms,
            "tick_target_ms": 3.0,
            "faster_than_real_time": BUDGET_MS / tick_ms,
        }),
        vec![
            Case {
                name: "physics: scene step (arm, IK, rules)",
                unit: "ms/tick",
                taco: physics_ms,
                baseline_name: "30 Hz real-time budget",
                baseline: BUDGET_MS,
                lower_is_better: true,
            },
            Case {
                name: "static camera 150x200 RGB-D",
                unit: "ms/frame",
                taco: static_ms + prepare_ms,
                baseline_name: "ray-casting reference, same boxes",
                baseline: static_ref_ms + prepare_ms,
                lower_is_better: true,
            },
            Case {
                name: "gripper camera 200x200 RGB-D",
                unit: "ms/frame",
                taco: gripper_ms,
                baseline_name: "ray-casting reference, same boxes",
                baseline: gripper_ref_ms,
                lower_is_better: true,
            },
            Case {
                name: "full tick: physics + both cameras",
                unit: "ms/tick",
                taco: tick_ms,
                baseline_name: "30 Hz real-time budget",
                baseline: BUDGET_MS,
                lower_is_better: true,
            },
        ],
    ))
}

pub async fn run(args: BenchArgs) -> anyhow::Result<()> {
    let (name, (config, cases)) = match args.name {
        Name::Proto => ("proto", proto_cases(args.scale)?),
        Name::Bus => ("bus", bus_cases(args.scale).await.context("bus benchmark")?),
        Name::Sim => ("sim", sim_cases(args.scale).context("sim benchmark")?),
        Name::Record => (
            "record",
            record::cases(args.scale)
                .await
                .context("record benchmark")?,
        ),
        #[cfg(feature = "torch")]
        Name::Train => (
            "train",
            train::cases(args.scale).context("train benchmark")?,
        ),
        #[cfg(feature = "torch")]
        Name::Policy => (
            "policy",
            policy::cases(args.scale)
                .await
                .context("policy benchmark")?,
        ),
        Name::Web => (
            "web",
            web::cases(args.scale).await.context("web benchmark")?,
        ),
        Name::Xr => ("xr", xr::cases(args.scale).await.context("xr benchmark")?),
        Name::Robot => (
            "robot",
            robot::cases(args.scale).await.context("robot benchmark")?,
        ),
        Name::Derive => (
            "derive",
            derive::cases(args.scale).context("derive benchmark")?,
        ),
        Name::Teleop => match args.responder {
            // The far end of the two-process measurement, started by the measuring process.
            Some(port) => return teleop::respond(port).await,
            None => (
                "teleop",
                teleop::cases(args.scale)
                    .await
                    .context("teleop benchmark")?,
            ),
        },
    };
    let mut table = format!(
        "bench {name} on {}\n",
        crate::machine::describe()["cpu"].as_str().unwrap_or("?")
    );
    table.push_str(&format!(
        "{:<42} {:>14} {:>14} {:>8}  baseline\n",
        "case", "taco", "baseline", "cost×"
    ));
    for c in &cases {
        table.push_str(&format!(
            "{:<42} {:>10.3} {:<3} {:>10.3} {:<3} {:>8.3}  {}\n",
            c.name,
            c.taco,
            c.unit.split('/').next().unwrap_or(""),
            c.baseline,
            "",
            c.ratio(),
            c.baseline_name
        ));
    }
    if args.json {
        eprint!("{table}");
        let out = json!({
            "bench": name,
            "machine": crate::machine::describe(),
            "config": config,
            "results": cases.iter().map(Case::to_json).collect::<Vec<_>>(),
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        print!("{table}");
    }
    Ok(())
}
