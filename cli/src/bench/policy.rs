//! `taco bench policy`: act latency through the policy server over loopback Zenoh, at batch 1
//! (one client) and with 8 concurrent clients, side by side with (a) the bare model forward of
//! the same requests in process (the serving overhead as a ratio) and (b) a bare Zenoh round
//! trip of the same payload bytes to a queryable that only answers (the transport's share).
//! The same server's openpi WebSocket endpoint (`--websocket`) is timed in the same run, one
//! client and 8, against the Zenoh path: the same requests as msgpack-NumPy dicts.
//! The model is the cpu preset's TACO-RL (64² static camera) with initial weights: the
//! latency does not depend on what the weights learned.

use std::time::{Duration, Instant};

use anyhow::Context as _;
use serde_json::{Value, json};
use taco_bus::Bus;
use taco_policy_server::engine::{Engine, Pending};
use taco_policy_server::model::{LoadedPolicy, fresh_checkpoint};
use taco_policy_server::node::{ServeArgs, serve_policy};
use taco_proto::{
    ActReply, ActRequest, Blob, ImageFrame, Observation, PolicyInfo, ServerTiming, WireMessage,
    now_ns,
};
use taco_trainer::config::{Algorithm, TrainConfig};

use super::Case;

const CLIENTS: usize = 8;

fn observation(info: &PolicyInfo, shade: u8) -> Observation {
    Observation {
        robot_obs: vec![
            0.5, 0.0, 0.3, 3.1, 0.0, 0.0, 0.04, 0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8, -1.0,
        ],
        scene_obs: Vec::new(),
        images: info
            .cameras
            .iter()
            .map(|c| ImageFrame {
                camera: c.camera.clone(),
                encoding: c.encoding.clone(),
                width: c.width,
                height: c.height,
                data: Blob(
                    (0..c.width * c.height * 3)
                        .map(|i| shade.wrapping_add((i % 241) as u8))
                        .collect(),
                ),
            })
            .collect(),
    }
}

fn request(info: &PolicyInfo, session: &str, seq: u64) -> ActRequest {
    ActRequest {
        session_id: session.into(),
        stamp_ns: now_ns(),
        seq,
        observation: observation(info, seq as u8),
        goal: (seq == 0).then(|| observation(info, 99)),
    }
}

fn p50_p99_ms(mut ns: Vec<u64>) -> (f64, f64) {
    ns.sort_unstable();
    (
        crate::demo::percentile(&ns, 0.5) as f64 / 1e6,
        crate::demo::percentile(&ns, 0.99) as f64 / 1e6,
    )
}

/// Bare forward: the engine called in process, `rows` sessions per pass.
fn bare(policy: LoadedPolicy, info: &PolicyInfo, rows: usize, n: u64) -> anyhow::Result<Vec<u64>> {
    let mut engine = Engine::new(policy, 0);
    let mut out = Vec::new();
    for step in 0..n {
        let batch: Vec<Pending> = (0..rows)
            .map(|r| Pending {
                request: request(info, &format!("bare-{r}"), step),
                received_ns: now_ns(),
            })
            .collect();
        let t = Instant::now();
        for r in engine.act(batch, now_ns) {
            r.map_err(|e| anyhow::anyhow!("{}", e.message))?;
        }
        if step > 2 {
            out.push(t.elapsed().as_nanos() as u64);
        }
    }
    Ok(out)
}

/// `clients` concurrent clients, each timing `n` sequential calls of `call(client, step)`
/// (the first three are warm-up), from the first poll of the future it returns; every
/// client's latencies, ns.
async fn concurrent<F, Fut>(clients: usize, n: u64, call: F) -> anyhow::Result<Vec<u64>>
where
    F: Fn(usize, u64) -> Fut + Send + Sync + 'static,
    Fut: Future<Output = anyhow::Result<()>> + Send,
{
    let call = std::sync::Arc::new(call);
    let mut set = tokio::task::JoinSet::new();
    for c in 0..clients {
        let call = call.clone();
        set.spawn(async move {
            let mut lat = Vec::new();
            for step in 0..n {
                // The call's synchronous part builds the request (as the bare forward's
                // requests are built before its timer); the future sends it.
                let pending = call(c, step);
                let t = Instant::now();
                pending.await?;
                if step > 2 {
                    lat.push(t.elapsed().as_nanos() as u64);
                }
            }
            anyhow::Ok(lat)
        });
    }
    let mut all = Vec::new();
    while let Some(r) = set.join_next().await {
        all.extend(r??);
    }
    Ok(all)
}

/// Act requests through the policy server, one session per client: every latency, and the
/// server's own timing of each reply (where the time went).
async fn served_clients(
    bus: &Bus,
    info: &PolicyInfo,
    clients: usize,
    n: u64,
) -> anyhow::Result<(Vec<u64>, Vec<ServerTiming>)> {
    let key = bus.keys().policy_act(&info.name)?;
    let (bus, info, run) = (bus.clone(), info.clone(), now_ns());
    let timings = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let seen = timings.clone();
    let latencies = concurrent(clients, n, move |c, step| {
        let (bus, key, seen) = (bus.clone(), key.clone(), seen.clone());
        let req = request(&info, &format!("client-{c}-{run}"), step);
        async move {
            let reply = bus
                .get_one::<ActRequest, ActReply>(&key, Some(&req), Duration::from_secs(10))
                .await?
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            if step > 2 {
                seen.lock()
                    .map_err(|_| anyhow::anyhow!("timing lock"))?
                    .push(reply.timing);
            }
            Ok(())
        }
    })
    .await?;
    let timings = std::mem::take(&mut *timings.lock().map_err(|_| anyhow::anyhow!("timing lock"))?);
    Ok((latencies, timings))
}

/// p50s of the server's timing, ms: where an act's time went inside the server.
fn breakdown(latencies: &[u64], timings: &[ServerTiming]) -> Value {
    let p50 = |mut v: Vec<u64>| {
        v.sort_unstable();
        crate::demo::percentile(&v, 0.5) as f64 / 1e6
    };
    let server: Vec<u64> = timings
        .iter()
        .map(|t| t.queue_ns + t.preprocess_ns + t.inference_ns)
        .collect();
    json!({
        "round_trip_p50_ms": p50(latencies.to_vec()),
        "server_p50_ms": p50(server),
        "queue_p50_ms": p50(timings.iter().map(|t| t.queue_ns).collect()),
        "preprocess_p50_ms": p50(timings.iter().map(|t| t.preprocess_ns).collect()),
        "inference_p50_ms": p50(timings.iter().map(|t| t.inference_ns).collect()),
    })
}

/// Act requests through the openpi WebSocket endpoint at `addr`, one connection (and session)
/// per client.
async fn websocket_clients(
    addr: std::net::SocketAddr,
    info: &PolicyInfo,
    clients: usize,
    n: u64,
) -> anyhow::Result<Vec<u64>> {
    use futures_util::{SinkExt as _, StreamExt as _};
    use taco_policy_server::openpi::{codec, mapping};
    use tokio_tungstenite::tungstenite::Message;
    type Socket = tokio_tungstenite::WebSocketStream<
        tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>,
    >;
    let mut sockets: Vec<tokio::sync::Mutex<Socket>> = Vec::new();
    for _ in 0..clients {
        let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}")).await?;
        ws.next().await.context("no metadata on connect")??;
        sockets.push(tokio::sync::Mutex::new(ws));
    }
    let sockets = std::sync::Arc::new(sockets);
    let (info, run) = (info.clone(), now_ns());
    concurrent(clients, n, move |c, step| {
        let sockets = sockets.clone();
        let req = request(&info, &format!("ws-{c}-{run}"), step);
        let dict =
            mapping::observation_dict(&req.observation, req.goal.as_ref(), Some(&req.session_id));
        async move {
            // Encoding is timed, as the Zenoh client's is.
            let bytes = codec::encode(&dict);
            let mut ws = sockets[c].lock().await;
            ws.send(Message::Binary(bytes.into())).await?;
            match ws.next().await.context("the server closed")?? {
                Message::Binary(_) => Ok(()),
                other => anyhow::bail!("the server answered {other:?}"),
            }
        }
    })
    .await
}

/// The same payload bytes to a raw Zenoh queryable that answers with reply-sized bytes.
async fn echo_clients(
    client: &Bus,
    payload: &[u8],
    reply_len: usize,
    clients: usize,
    n: u64,
) -> anyhow::Result<Vec<u64>> {
    let (bus, payload) = (client.clone(), payload.to_vec());
    concurrent(clients, n, move |_, _| {
        let (bus, payload) = (bus.clone(), payload.clone());
        async move {
            let replies = bus
                .session()
                .get("bench/policy/echo")
                .payload(payload)
                .timeout(Duration::from_secs(10))
                .await
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            let reply = replies
                .recv_async()
                .await
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            anyhow::ensure!(
                reply.result().map(|s| s.payload().len()).unwrap_or(0) == reply_len,
                "echo reply has the wrong size"
            );
            Ok(())
        }
    })
    .await
}

pub async fn cases(scale: f64) -> anyhow::Result<(Value, Vec<Case>)> {
    let n = ((300.0 * scale) as u64).max(20);
    let dir = tempfile::tempdir()?;
    let cfg = TrainConfig::resolve("cpu", None, &[]).map_err(|e| anyhow::anyhow!("{e}"))?;
    let ck = fresh_checkpoint(dir.path(), "tacorl-00000000", Algorithm::Tacorl, &cfg, 0)
        .context("writing the benchmark checkpoint")?;
    let cpu = taco_trainer::select_device(taco_trainer::DevicePreference::Cpu)?;
    let load = || LoadedPolicy::load(&ck, cpu).context("loading the checkpoint");
    let info = load()?.info("bench");
    let threads = taco_trainer::device::threads();

    // Bare forward, in process.
    let (p1, p8) = {
        let (a, b, info) = (load()?, load()?, info.clone());
        tokio::task::spawn_blocking(move || -> anyhow::Result<_> {
            Ok((bare(a, &info, 1, n)?, bare(b, &info, CLIENTS, n)?))
        })
        .await??
    };
    let bare1 = p50_p99_ms(p1);
    let bare8 = p50_p99_ms(p8);

    // Served, over loopback Zenoh.
    let (server_bus, client) = Bus::loopback_pair().await?;
    let mut args = ServeArgs::in_process(dir.path().join("cache"));
    let ws_addr = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?;
    args.websocket = Some(ws_addr);
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let (sb, policy) = (server_bus.clone(), load()?);
    let server = tokio::spawn(async move {
        serve_policy(&sb, policy, "bench", &args, async {
            let _ = stopped.await;
        })
        .await
    });
    taco_eval::node::handshake(&client, "bench", Duration::from_secs(10))
        .await
        .context("the policy server did not answer its handshake")?;
    let (lat1, timing1) = served_clients(&client, &info, 1, n).await?;
    let (lat8, timing8) = served_clients(&client, &info, CLIENTS, n).await?;
    let where1 = breakdown(&lat1, &timing1);
    let where8 = breakdown(&lat8, &timing8);
    let act1 = p50_p99_ms(lat1);
    let act8 = p50_p99_ms(lat8);
    let ws1 = p50_p99_ms(websocket_clients(ws_addr, &info, 1, n).await?);
    let ws8 = p50_p99_ms(websocket_clients(ws_addr, &info, CLIENTS, n).await?);
    stop.send(()).ok();
    server.await??;

    // Bare Zenoh round trip of the same bytes.
    let payload = request(&info, "echo", 1).encode()?;
    let reply_len = ActReply {
        session_id: "echo".into(),
        request_stamp_ns: 1,
        request_seq: 1,
        action: [0.0; 7],
        plan_id: 1,
        checkpoint_id: "tacorl-00000000".into(),
        timing: Default::default(),
    }
    .encode()?
    .len();
    let q = server_bus
        .session()
        .declare_queryable("bench/policy/echo")
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let echo = tokio::spawn(async move {
        let reply = vec![7u8; reply_len];
        while let Ok(query) = q.recv_async().await {
            let _ = query.reply(query.key_expr().clone(), reply.clone()).await;
        }
    });
    tokio::time::sleep(Duration::from_millis(200)).await;
    let echo1 = p50_p99_ms(echo_clients(&client, &payload, reply_len, 1, n).await?);
    let echo8 = p50_p99_ms(echo_clients(&client, &payload, reply_len, CLIENTS, n).await?);
    echo.abort();
    client.close().await?;

    let config = json!({
        "model": "tacorl, cpu preset (64x64 static rgb), initial weights",
        "device": "cpu",
        "torch_threads": threads,
        "requests_per_client": n,
        "clients": CLIENTS,
        "request_bytes": payload.len(),
        "reply_bytes": reply_len,
        "batch_window_ms": 2.0,
        // The server's own timing of the served requests (queue: received to the start of
        // its pass; preprocess; inference: the pass), p50 ms, beside the client's round trip.
        "served_1_client": where1,
        "served_8_clients": where8,
    });
    let case = |name, taco, baseline_name, baseline| Case {
        name,
        unit: "ms",
        taco,
        baseline_name,
        baseline,
        lower_is_better: true,
    };
    Ok((
        config,
        vec![
            case(
                "act p50, 1 client",
                act1.0,
                "bare model forward p50, batch 1",
                bare1.0,
            ),
            case(
                "act p99, 1 client",
                act1.1,
                "bare model forward p99, batch 1",
                bare1.1,
            ),
            case(
                "act p50, 1 client ",
                act1.0,
                "bare Zenoh round trip p50, same bytes",
                echo1.0,
            ),
            case(
                "act p99, 1 client ",
                act1.1,
                "bare Zenoh round trip p99, same bytes",
                echo1.1,
            ),
            case(
                "act p50, 8 clients",
                act8.0,
                "bare model forward p50, batch 8",
                bare8.0,
            ),
            case(
                "act p99, 8 clients",
                act8.1,
                "bare model forward p99, batch 8",
                bare8.1,
            ),
            case(
                "act p50, 8 clients ",
                act8.0,
                "bare Zenoh round trip p50, 8 clients",
                echo8.0,
            ),
            case(
                "act p99, 8 clients ",
                act8.1,
                "bare Zenoh round trip p99, 8 clients",
                echo8.1,
            ),
            case(
                "websocket act p50, 1 client",
                ws1.0,
                "Zenoh act p50, 1 client",
                act1.0,
            ),
            case(
                "websocket act p99, 1 client",
                ws1.1,
                "Zenoh act p99, 1 client",
                act1.1,
            ),
            case(
                "websocket act p50, 8 clients",
                ws8.0,
                "Zenoh act p50, 8 clients",
                act8.0,
            ),
            case(
                "websocket act p99, 8 clients",
                ws8.1,
                "Zenoh act p99, 8 clients",
                act8.1,
            ),
        ],
    ))
}
