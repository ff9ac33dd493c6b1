//! `taco bench <name> [--json]`: each benchmark measures taco's path against a baseline in the
//! same run and reports the ratio, since these machines are noisy. One JSON object on stdout
//! with `--json`; a readable table otherwise (on stderr when `--json` is given).

use std::hint::black_box;
use std::time::{Duration, Instant};

use anyhow::{Context as _, ensure};
use serde_json::{Value, json};
use taco_bus::{Bus, Delivery};
use taco_proto::{RawImage, RobotState, WireMessage, examples};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Name {
    /// Encode/decode through proto (with validation) against bare serde_json / prost.
    Proto,
    /// Typed publish/subscribe through bus against raw Zenoh puts, over loopback.
    Bus,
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

pub async fn run(args: BenchArgs) -> anyhow::Result<()> {
    let (name, (config, cases)) = match args.name {
        Name::Proto => ("proto", proto_cases(args.scale)?),
        Name::Bus => ("bus", bus_cases(args.scale).await.context("bus benchmark")?),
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
            "{:<42} {:>10.1} {:<3} {:>10.1} {:<3} {:>8.2}  {}\n",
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
