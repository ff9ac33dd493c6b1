//! `taco bench <name> [--json]`: each benchmark measures taco's path against a baseline in the
//! same run and reports the ratio, since these machines are noisy. One JSON object on stdout
//! with `--json`; a readable table otherwise (on stderr when `--json` is given).

use std::hint::black_box;
use std::time::{Duration, Instant};

use anyhow::{Context as _, ensure};
use serde_json::{Value, json};
use taco_bus::{Bus, BusArgs, Delivery};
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

async fn bus_cases(scale: f64) -> anyhow::Result<(Value, Vec<Case>)> {
    let n = ((5_000.0 * scale) as u64).max(100);
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let a = Bus::open(&BusArgs::loopback(Some(port), &[])).await?;
    let b = Bus::open(&BusArgs::loopback(None, &[port])).await?;
    let key = a.keys().robot_state();
    let msg = examples::robot_state();

    // taco: typed publisher -> typed subscriber, decode included.
    let mut sub = b
        .subscriber::<RobotState>(&key, Delivery::Queue(n as usize + 16))
        .await?;
    let publ = a.publisher::<RobotState>(&key).await?;
    ensure!(
        publ.wait_for_subscribers(Duration::from_secs(10)).await?,
        "no subscriber matched"
    );
    let t = Instant::now();
    for _ in 0..n {
        publ.put(&msg).await?;
    }
    let mut got = 0u64;
    while got < n {
        match tokio::time::timeout(Duration::from_secs(2), sub.recv()).await {
            Ok(r) => {
                r?;
                got += 1;
            }
            Err(_) => break,
        }
    }
    let taco_rate = got as f64 / t.elapsed().as_secs_f64();
    drop(sub);

    // Baseline: raw zenoh put of the same bytes, counted in a bare callback.
    let raw_key = format!("{key}-raw");
    let counter = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let (done_tx, mut done_rx) = tokio::sync::mpsc::channel::<()>(1);
    let c = counter.clone();
    let _raw_sub = b
        .session()
        .declare_subscriber(raw_key.clone())
        .callback(move |_s| {
            if c.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1 == n {
                let _ = done_tx.try_send(());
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
    let bytes = msg.encode()?;
    // Wait for the baseline subscriber to be visible.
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
    let t = Instant::now();
    for _ in 0..n {
        raw_pub
            .put(bytes.clone())
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    let _ = tokio::time::timeout(Duration::from_secs(2), done_rx.recv()).await;
    let raw_got = counter.load(std::sync::atomic::Ordering::Relaxed);
    let raw_rate = raw_got as f64 / t.elapsed().as_secs_f64();
    a.close().await?;
    b.close().await?;
    Ok((
        json!({ "messages": n, "taco_received": got, "baseline_received": raw_got, "transport": "tcp/127.0.0.1, two sessions in one process" }),
        vec![Case {
            name: "RobotState pub/sub throughput",
            unit: "msg/s",
            taco: taco_rate,
            baseline_name: "raw zenoh put + bare callback, same bytes",
            baseline: raw_rate,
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
