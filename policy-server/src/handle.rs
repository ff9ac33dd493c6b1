//! The inference thread: one thread owns the [`Engine`] (and so every tensor of the served
//! model), off the async runtime. Requests queue on a channel; the thread takes every request
//! waiting — up to [`MAX_BATCH`] — into one forward pass. While more than one session has
//! sent a request in the last half second it also waits, up to a short window
//! (`--batch-window-ms`, 2 ms) after the first request, for the other active sessions'
//! requests (and no longer once they are all in): concurrent clients' requests arrive a
//! fraction of a millisecond apart and would otherwise each get a pass of their own. A lone
//! client does not wait. A panic inside libtorch (tch reports some errors so) answers the
//! requests of that pass with `internal` and the thread goes on. A checkpoint swap is a message on the same channel:
//! requests queued before it are answered by the old checkpoint, those after by the new one.

use std::sync::mpsc;
use std::time::{Duration, Instant};

use taco_proto::{ActReply, ErrorCode, PolicyInfo, now_ns};
use tokio::sync::oneshot;

use crate::engine::{ActError, Engine, MAX_BATCH, Pending};
use crate::model::LoadedPolicy;

/// What the status message reports, read on the inference thread.
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    pub info: PolicyInfo,
    pub device: String,
    pub sessions: usize,
    pub requests: u64,
    pub errors: u64,
    pub swaps: u64,
    pub passes: u64,
    pub latency_p50_ms: f64,
    pub latency_p99_ms: f64,
    pub mean_batch: f64,
}

/// A session counts as active for batching when it sent a request this recently.
const ACTIVE_WINDOW: Duration = Duration::from_millis(500);

/// How long the first request of a pass waits for concurrent sessions' requests.
pub const DEFAULT_BATCH_WINDOW: Duration = Duration::from_millis(2);

enum Job {
    Act(Pending, oneshot::Sender<Result<ActReply, ActError>>),
    Swap(Box<LoadedPolicy>, oneshot::Sender<PolicyInfo>),
    Snapshot(oneshot::Sender<Snapshot>),
}

/// A cheap handle to the inference thread; the thread ends when every handle is dropped.
#[derive(Debug, Clone)]
pub struct EngineHandle {
    tx: mpsc::Sender<Job>,
    name: String,
    device: tch::Device,
}

fn closed() -> ActError {
    ActError {
        code: ErrorCode::NotReady,
        message: "the inference thread has stopped".into(),
    }
}

impl EngineHandle {
    /// Starts the inference thread for `engine`, served as `name`. `threads` sets libtorch's
    /// intra-op threads on that thread before its first operation.
    pub fn spawn(
        engine: Engine,
        name: &str,
        threads: Option<i32>,
    ) -> std::io::Result<(Self, std::thread::JoinHandle<()>)> {
        Self::spawn_with_window(engine, name, threads, DEFAULT_BATCH_WINDOW)
    }

    /// [`EngineHandle::spawn`] with a batching window of `window`.
    pub fn spawn_with_window(
        engine: Engine,
        name: &str,
        threads: Option<i32>,
        window: Duration,
    ) -> std::io::Result<(Self, std::thread::JoinHandle<()>)> {
        let (tx, rx) = mpsc::channel::<Job>();
        let served = name.to_owned();
        let device = engine.policy().device;
        let join = std::thread::Builder::new()
            .name("taco-inference".into())
            .spawn(move || {
                if let Some(n) = threads {
                    tch::set_num_threads(n);
                }
                run(engine, &served, &rx, window);
            })?;
        Ok((
            Self {
                tx,
                name: name.to_owned(),
                device,
            },
            join,
        ))
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// The device the served model runs on (a swapped-in checkpoint is loaded there too).
    pub fn device(&self) -> tch::Device {
        self.device
    }

    /// Queues a request and waits for its reply.
    pub async fn act(&self, pending: Pending) -> Result<ActReply, ActError> {
        let (tx, rx) = oneshot::channel();
        self.tx.send(Job::Act(pending, tx)).map_err(|_| closed())?;
        rx.await.map_err(|_| closed())?
    }

    /// Swaps `policy` in after the requests already queued; returns its handshake.
    pub async fn swap(&self, policy: LoadedPolicy) -> Option<PolicyInfo> {
        let (tx, rx) = oneshot::channel();
        self.tx.send(Job::Swap(Box::new(policy), tx)).ok()?;
        rx.await.ok()
    }

    pub async fn snapshot(&self) -> Option<Snapshot> {
        let (tx, rx) = oneshot::channel();
        self.tx.send(Job::Snapshot(tx)).ok()?;
        rx.await.ok()
    }
}

fn run(mut engine: Engine, name: &str, rx: &mpsc::Receiver<Job>, window: Duration) {
    let mut next: Option<Job> = None;
    loop {
        let first = match next.take() {
            Some(j) => j,
            None => match rx.recv() {
                Ok(j) => j,
                Err(_) => return,
            },
        };
        match first {
            Job::Act(p, reply) => {
                let mut batch = vec![(p, reply)];
                // Everything already waiting joins this pass, up to the first non-act job;
                // with several sessions active, so does what arrives within the window.
                // The window closes early once every recently active session has a request in.
                let expected = engine.active_sessions(ACTIVE_WINDOW).min(MAX_BATCH);
                let deadline = Instant::now() + window;
                while batch.len() < MAX_BATCH {
                    let job = match rx.try_recv() {
                        Ok(j) => Some(j),
                        Err(_) if batch.len() < expected => {
                            let left = deadline.saturating_duration_since(Instant::now());
                            if left.is_zero() {
                                None
                            } else {
                                rx.recv_timeout(left).ok()
                            }
                        }
                        Err(_) => None,
                    };
                    match job {
                        Some(Job::Act(p, reply)) => batch.push((p, reply)),
                        Some(other) => {
                            next = Some(other);
                            break;
                        }
                        None => break,
                    }
                }
                let (pending, replies): (Vec<_>, Vec<_>) = batch.into_iter().unzip();
                let n = pending.len();
                let results = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    engine.act(pending, now_ns)
                }))
                .unwrap_or_else(|panic| {
                    let what = panic_message(&panic);
                    tracing::error!(error = %what, "inference failed");
                    (0..n)
                        .map(|_| {
                            Err(ActError {
                                code: ErrorCode::Internal,
                                message: format!("inference failed: {what}"),
                            })
                        })
                        .collect()
                });
                for (reply, result) in replies.into_iter().zip(results) {
                    // A client that gave up is not an error of the server.
                    let _ = reply.send(result);
                }
            }
            Job::Swap(policy, reply) => {
                engine.swap(*policy);
                let _ = reply.send(engine.policy().info(name));
            }
            Job::Snapshot(reply) => {
                let s = &engine.stats;
                let _ = reply.send(Snapshot {
                    info: engine.policy().info(name),
                    device: format!("{:?}", engine.policy().device).to_lowercase(),
                    sessions: engine.active_sessions(Duration::from_secs(60)),
                    requests: s.requests,
                    errors: s.errors,
                    swaps: s.swaps,
                    passes: s.passes,
                    latency_p50_ms: s.latency_quantile_ms(0.5),
                    latency_p99_ms: s.latency_quantile_ms(0.99),
                    mean_batch: s.mean_batch(),
                });
            }
        }
    }
}

fn panic_message(panic: &Box<dyn std::any::Any + Send>) -> String {
    panic
        .downcast_ref::<String>()
        .cloned()
        .or_else(|| panic.downcast_ref::<&str>().map(|s| (*s).to_owned()))
        .unwrap_or_else(|| "a panic without a message".into())
}
