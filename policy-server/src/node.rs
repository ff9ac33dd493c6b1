//! `taco serve`: the policy server on the bus.
//!
//! - `taco/policies/<name>/info` answers the handshake ([`taco_proto::PolicyInfo`]);
//! - `taco/policies/<name>/act` answers [`taco_proto::ActRequest`]s (CBOR) from the inference
//!   thread, batched; bad requests get typed error replies;
//! - `taco/policies/<name>/status` carries a [`taco_proto::PolicyStatus`] once a second, and a
//!   liveliness token `taco/alive/policy/<name>` lives as long as the server;
//! - `taco/models/<model>/checkpoint` announcements are followed: the new checkpoint is
//!   fetched and verified, loaded off the runtime, and swapped in behind the queued requests;
//! - `taco/*/policy/control` starts and stops closed loops: the server subscribes to that
//!   robot's state, cameras (and scene, for state models), acts at the model's rate and sends
//!   absolute `robot/cmd` targets through the safety filter, stopping on stop, on inputs older
//!   than 200 ms, or on the timeout.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use taco_bus::{Bus, BusArgs, BusError, Delivery};
use taco_proto::{
    ActRequest, CheckpointAnnouncement, ErrorCode, PolicyCommand, PolicyControl, PolicyInfo,
    PolicyStatus, now_ns,
};
use taco_trainer::DevicePreference;
use tokio::sync::watch;

use crate::engine::{Engine, Pending};
use crate::handle::EngineHandle;
use crate::model::{LoadError, LoadedPolicy};

mod closed_loops;
mod swap;

use closed_loops::{LoopContext, closed_loop};
use swap::{SwapWorker, swap_worker};

/// Act requests being answered at once, at most; more are refused with `not_ready`.
pub const MAX_IN_FLIGHT: usize = 256;

/// Flags of `taco serve`.
#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {
    /// A checkpoint to serve: a run directory, its `checkpoints/`, or one checkpoint's JSON.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// The trainer run on the bus (`taco/models/<model>/checkpoint`): its latest checkpoint is
    /// fetched when no --checkpoint is given, and its announcements are followed.
    #[arg(long)]
    pub model: Option<String>,
    /// Serve under this name (`taco/policies/<name>/…`) [default: --model, else the
    /// checkpoint's algorithm].
    #[arg(long)]
    pub name: Option<String>,
    /// Do not swap to newly announced checkpoints.
    #[arg(long)]
    pub no_follow: bool,
    /// Where fetched checkpoints are kept.
    #[arg(long, default_value = "checkpoint-cache")]
    pub cache: PathBuf,
    /// auto, cpu, cuda or cuda:N.
    #[arg(long, default_value = "auto")]
    pub device: DevicePreference,
    /// libtorch intra-op threads of the inference thread [default: libtorch's].
    #[arg(long)]
    pub threads: Option<i32>,
    /// How long a request waits for other sessions' requests to share its forward pass,
    /// while more than one session is active (a lone client never waits).
    #[arg(long, default_value_t = 2.0)]
    pub batch_window_ms: f64,
    /// Seed of the sessions' sampling noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Dataset root, for closed-loop goals given as a recorded episode frame.
    #[arg(long)]
    pub datasets: Option<PathBuf>,
    /// Seconds to wait for a checkpoint over the bus.
    #[arg(long, default_value_t = 30.0)]
    pub fetch_timeout_s: f64,
    /// Also serve the openpi WebSocket protocol here (e.g. 127.0.0.1:8000), for robot
    /// runtimes written against openpi's `WebsocketClientPolicy`.
    #[arg(long, value_name = "ADDR")]
    pub websocket: Option<std::net::SocketAddr>,
    /// Key the WebSocket clients must send (`Authorization: Api-Key KEY`); needed for any
    /// address but loopback.
    #[arg(long, env = "TACO_WEBSOCKET_API_KEY", hide_env_values = true)]
    pub websocket_api_key: Option<String>,
    /// Stop after this many seconds (tests, demos) [default: until Ctrl-C].
    #[arg(long)]
    pub duration_s: Option<f64>,
    #[command(flatten)]
    pub bus: BusArgs,
}

impl ServeArgs {
    /// The flags of a server whose engine the caller built and whose bus it opened (tests,
    /// the benchmark, the demo): nothing to load or follow, CPU, 2 ms batching window.
    pub fn in_process(cache: PathBuf) -> Self {
        Self {
            checkpoint: None,
            model: None,
            name: None,
            no_follow: true,
            cache,
            device: DevicePreference::Cpu,
            threads: None,
            batch_window_ms: 2.0,
            seed: 0,
            datasets: None,
            fetch_timeout_s: 10.0,
            websocket: None,
            websocket_api_key: None,
            duration_s: None,
            bus: BusArgs::loopback(None, &[]),
        }
    }
}

/// Why the server stopped or could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Key(#[from] taco_proto::KeyError),
    #[error(transparent)]
    Load(#[from] LoadError),
    #[error(transparent)]
    Fetch(#[from] taco_trainer::node::NodeError),
    #[error("{0}")]
    Usage(String),
    #[error(transparent)]
    Device(#[from] taco_trainer::DeviceError),
    #[error(transparent)]
    Goal(#[from] crate::goals::GoalError),
    #[error(transparent)]
    Safety(#[from] taco_teleop::safety::SafetyConfigError),
    /// A camera sample of a closed loop did not fit the model's camera.
    #[error("{what}: {source}")]
    Frame {
        what: String,
        #[source]
        source: crate::goals::FitError,
    },
    /// The latest sample of a closed loop's input did not decode.
    #[error("{what}: {source}")]
    Decode {
        what: String,
        #[source]
        source: taco_proto::DecodeError,
    },
    #[error(transparent)]
    Flag(#[from] taco_bus::node::FlagError),
    #[error("inference thread: {0}")]
    Thread(String),
    #[error("inference thread: {0}")]
    Spawn(#[source] std::io::Error),
    #[error("inference thread: {0}")]
    Join(#[source] tokio::task::JoinError),
}

/// What a finished server did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ServeReport {
    pub requests: u64,
    pub errors: u64,
    pub swaps: u64,
    pub closed_loops: u64,
}

async fn load_initial(
    bus: &Bus,
    args: &ServeArgs,
    device: tch::Device,
) -> Result<LoadedPolicy, ServeError> {
    let ckpt = match (&args.checkpoint, &args.model) {
        (Some(path), _) => {
            taco_trainer::train::resolve_checkpoint(path).map_err(LoadError::from)?
        }
        (None, Some(model)) => {
            tracing::info!(model = %model, "fetching the latest checkpoint over the bus");
            taco_trainer::node::fetch(
                bus,
                model,
                None,
                &args.cache.join(model),
                Duration::from_secs_f64(args.fetch_timeout_s.max(0.1)),
            )
            .await?
        }
        (None, None) => {
            return Err(ServeError::Usage(
                "give --checkpoint PATH or --model NAME (a trainer run on the bus)".into(),
            ));
        }
    };
    tokio::task::spawn_blocking(move || LoadedPolicy::load(&ckpt, device))
        .await
        .map_err(ServeError::Join)?
        .map_err(ServeError::from)
}

/// Runs the server until `shutdown` (or `--duration-s`).
pub async fn run(
    args: ServeArgs,
    shutdown: impl Future<Output = ()>,
) -> Result<ServeReport, ServeError> {
    taco_bus::node::check_duration_s(args.duration_s)?;
    if let Some(addr) = args.websocket {
        crate::openpi::check(addr, args.websocket_api_key.as_deref()).map_err(ServeError::Usage)?;
    }
    let device = taco_trainer::select_device(args.device)?;
    let bus = Bus::open(&args.bus).await?;
    let policy = load_initial(&bus, &args, device).await?;
    let name = args
        .name
        .clone()
        .or_else(|| args.model.clone())
        .unwrap_or_else(|| policy.algorithm.name().replace('_', "-"));
    let report = serve_policy(&bus, policy, &name, &args, shutdown).await?;
    bus.close().await?;
    Ok(report)
}

/// Serves `policy` as `name` on `bus` until `shutdown` (or `--duration-s`): the inference
/// thread (`args`' threads, seed and batching window) and the bus side. [`run`] calls it after
/// loading; tests, the benchmark and the demo call it with a policy they loaded themselves.
pub async fn serve_policy(
    bus: &Bus,
    policy: LoadedPolicy,
    name: &str,
    args: &ServeArgs,
    shutdown: impl Future<Output = ()>,
) -> Result<ServeReport, ServeError> {
    taco_proto::validate_id("policy", name)?;
    let info = Arc::new(Mutex::new(policy.info(name)));
    tracing::info!(policy = %name, checkpoint = %policy.id, model = policy.algorithm.name(), device = ?policy.device, "serving");
    let window = Duration::from_secs_f64(args.batch_window_ms.clamp(0.0, 1000.0) / 1e3);
    let (handle, join) =
        EngineHandle::spawn_with_window(Engine::new(policy, args.seed), name, args.threads, window)
            .map_err(ServeError::Spawn)?;
    let report = serve(bus, &handle, &info, args, shutdown).await;
    drop(handle);
    let _ = tokio::task::spawn_blocking(move || join.join()).await;
    report
}

/// Starts the openpi WebSocket endpoint on `addr` (checked first).
async fn websocket(
    addr: std::net::SocketAddr,
    handle: &EngineHandle,
    info: &Arc<Mutex<PolicyInfo>>,
    args: &ServeArgs,
) -> Result<tokio::task::JoinHandle<()>, ServeError> {
    let key = args.websocket_api_key.clone().filter(|k| !k.is_empty());
    crate::openpi::check(addr, key.as_deref()).map_err(ServeError::Usage)?;
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .map_err(|e| ServeError::Usage(format!("--websocket {addr}: {e}")))?;
    let bound = listener.local_addr().unwrap_or(addr);
    tracing::info!(addr = %bound, policy = handle.name(), "openpi websocket serving");
    let endpoint = crate::openpi::Endpoint {
        handle: handle.clone(),
        info: info.clone(),
        api_key: key,
    };
    Ok(tokio::spawn(crate::openpi::serve(listener, endpoint)))
}

/// The bus side of a server whose inference thread is `handle`.
async fn serve(
    bus: &Bus,
    handle: &EngineHandle,
    info: &Arc<Mutex<PolicyInfo>>,
    args: &ServeArgs,
    shutdown: impl Future<Output = ()>,
) -> Result<ServeReport, ServeError> {
    let name = handle.name().to_owned();
    let keys = bus.keys().clone();
    let act_q = bus
        .queryable::<ActRequest>(&keys.policy_act(&name)?)
        .await?;
    let info_q = bus
        .queryable::<ActRequest>(&keys.policy_info(&name)?)
        .await?;
    let status_pub = bus
        .publisher::<PolicyStatus>(&keys.policy_status(&name)?)
        .await?;
    let control_key = format!("{}/*/policy/control", keys.namespace());
    let mut control = bus
        .subscriber::<PolicyControl>(&control_key, Delivery::Queue(64))
        .await?;
    let follow = match (&args.model, args.no_follow) {
        (Some(model), false) => Some(
            bus.subscriber::<CheckpointAnnouncement>(
                &keys.model_checkpoint(model)?,
                Delivery::Queue(16),
            )
            .await?,
        ),
        _ => None,
    };
    let mut follow = follow;
    let _alive = bus.alive("policy", &name).await?;
    let websocket = match args.websocket {
        Some(addr) => Some(websocket(addr, handle, info, args).await?),
        None => None,
    };
    let mut loops: HashMap<String, watch::Sender<bool>> = HashMap::new();
    let robots: Arc<Mutex<Vec<String>>> = Arc::default();
    let mut closed_loops = 0u64;
    let in_flight = Arc::new(tokio::sync::Semaphore::new(MAX_IN_FLIGHT));
    // The newest announcement not yet served; one swap task at a time drains it.
    let pending: Arc<Mutex<Option<CheckpointAnnouncement>>> = Arc::default();
    let swapping = Arc::new(std::sync::atomic::AtomicBool::new(false));
    // Status goes out from its own task, so that a busy inference queue never delays
    // control messages (a stop).
    let status_task = {
        let (handle, robots, name) = (handle.clone(), robots.clone(), name.clone());
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_secs(1));
            let mut seq = 0u64;
            loop {
                tick.tick().await;
                let Some(s) = handle.snapshot().await else {
                    return;
                };
                seq += 1;
                let status = PolicyStatus {
                    stamp_ns: now_ns(),
                    seq,
                    name: name.clone(),
                    model: s.info.model.clone(),
                    checkpoint_id: s.info.checkpoint_id.clone(),
                    device: s.device.clone(),
                    sessions: s.sessions as u32,
                    closed_loop_robots: robots.lock().map(|r| r.clone()).unwrap_or_default(),
                    requests: s.requests,
                    errors: s.errors,
                    swaps: s.swaps,
                    latency_p50_ms: s.latency_p50_ms,
                    latency_p99_ms: s.latency_p99_ms,
                    mean_batch: s.mean_batch,
                };
                if let Err(e) = status_pub.put(&status).await {
                    tracing::debug!(error = %e, "status not sent");
                }
            }
        })
    };
    let shutdown = taco_bus::node::until(shutdown, args.duration_s);
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            () = &mut shutdown => break,
            r = act_q.recv() => {
                let request = r?;
                let received_ns = now_ns();
                let handle = handle.clone();
                // Bounded work in flight: past it a client is told to come back, not queued.
                let Ok(permit) = in_flight.clone().try_acquire_owned() else {
                    tokio::spawn(async move {
                        let _ = request
                            .reply_err(ErrorCode::NotReady, "busy: too many requests in flight")
                            .await;
                    });
                    continue;
                };
                tokio::spawn(async move {
                    let _permit = permit;
                    let Some(req) = request.payload.clone() else {
                        let _ = request
                            .reply_err(ErrorCode::BadRequest, "act needs an ActRequest payload (CBOR)")
                            .await;
                        return;
                    };
                    let sent = match handle.act(Pending { request: req, received_ns }).await {
                        Ok(reply) => request.reply(&reply).await,
                        Err(e) => request.reply_err(e.code, &e.message).await,
                    };
                    if let Err(e) = sent {
                        tracing::debug!(error = %e, "act reply not delivered");
                    }
                });
            }
            r = info_q.recv() => {
                let request = r?;
                let current = info.lock().map(|i| i.clone()).map_err(|_| ());
                let sent = match current {
                    Ok(i) => request.reply(&i).await,
                    Err(_) => request.reply_err(ErrorCode::Internal, "info lock poisoned").await,
                };
                if let Err(e) = sent {
                    tracing::debug!(error = %e, "info reply not delivered");
                }
            }
            r = async { match follow.as_mut() { Some(s) => s.recv().await, None => std::future::pending().await } } => {
                let ann = r?.msg;
                if let Ok(mut p) = pending.lock() {
                    *p = Some(ann);
                }
                if swapping.swap(true, std::sync::atomic::Ordering::SeqCst) {
                    // The running swap task picks the newest one up when it is done.
                    continue;
                }
                tokio::spawn(swap_worker(SwapWorker {
                    bus: bus.clone(),
                    handle: handle.clone(),
                    info: info.clone(),
                    swapping: swapping.clone(),
                    pending: pending.clone(),
                    cache: args.cache.clone(),
                    timeout: Duration::from_secs_f64(args.fetch_timeout_s.max(0.1)),
                }));
            }
            r = control.recv() => {
                let received = r?;
                let robot = received.raw.key.split('/').nth(1).unwrap_or_default().to_owned();
                match received.msg.command {
                    PolicyCommand::Start { policy, goal, timeout_s } if policy == name => {
                        if let Some(stop) = loops.remove(&robot) {
                            let _ = stop.send(true);
                        }
                        let robot_bus = match bus.for_robot(&robot) {
                            Ok(b) => b,
                            Err(e) => {
                                tracing::warn!(key = %received.raw.key, error = %e, "policy control for an invalid robot id ignored");
                                continue;
                            }
                        };
                        let (tx, rx) = watch::channel(false);
                        loops.insert(robot.clone(), tx);
                        closed_loops += 1;
                        let ctx = LoopContext {
                            bus: robot_bus,
                            handle: handle.clone(),
                            info: info.clone(),
                            robots: robots.clone(),
                            datasets: args.datasets.clone(),
                        };
                        tokio::spawn(async move {
                            let reason = closed_loop(&ctx, &robot, &goal, timeout_s, rx).await;
                            tracing::info!(robot = %robot, reason = %reason, "closed loop stopped");
                        });
                    }
                    // Another policy takes the robot: ours lets go.
                    PolicyCommand::Start { .. } | PolicyCommand::Stop => {
                        if let Some(stop) = loops.remove(&robot) {
                            let _ = stop.send(true);
                        }
                    }
                }
            }
        }
    }
    status_task.abort();
    if let Some(w) = websocket {
        w.abort();
    }
    for (_, stop) in loops.drain() {
        let _ = stop.send(true);
    }
    let s = handle.snapshot().await;
    Ok(ServeReport {
        requests: s.as_ref().map_or(0, |s| s.requests),
        errors: s.as_ref().map_or(0, |s| s.errors),
        swaps: s.as_ref().map_or(0, |s| s.swaps),
        closed_loops,
    })
}
