//! `taco foxglove`: a live source for Foxglove, bridged from the bus. Every topic of the robot
//! (`taco/<robot>/**`: cameras, the arm's `tf/*` transforms, states, commands, statuses) is
//! advertised as a Foxglove channel the first time a sample of it arrives, with the schema
//! `proto` holds for its encoding, and passed verbatim to the clients that subscribed to it,
//! over the Foxglove WebSocket protocol ([`protocol`]). Open it in Foxglove with "Open
//! connection → Foxglove WebSocket", `ws://127.0.0.1:8765`.
//!
//! Not the `foxglove` crate's server: enabling its `websocket` feature would build the crate
//! `proto` uses for the Foxglove schemas with tokio inside (cargo unifies features), and
//! `proto` stays free of any runtime (ARCHITECTURE.md). The protocol's read-only part is small.
//!
//! Safety, as the dashboard's: loopback by default, answering only loopback host names (a page
//! of another site that rebinds its name to 127.0.0.1 is refused); any other address needs
//! `--token`, which a client presents as `?token=` in the URL (what Foxglove's connection
//! dialog can carry) or `Authorization: Bearer`. Nothing a client sends reaches the bus.
//!
//! Slow clients never slow the bridge: samples go to the sessions through a bounded broadcast
//! queue; a session that falls behind loses the oldest samples, counted, and is told so in a
//! status message.

pub mod protocol;
mod session;

use std::future::Future;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};

use axum::Router;
use axum::extract::ws::WebSocketUpgrade;
use axum::extract::{Query, State};
use axum::http::HeaderMap;
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use serde::Deserialize;
use taco_bus::{Bus, BusError, Delivery};
use tokio::sync::broadcast;

use crate::error::ApiError;
use protocol::{Channel, Channels};

/// Flags of `taco foxglove` (the bus flags come separately).
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct FoxgloveArgs {
    /// Address to serve the WebSocket on. Anything but loopback needs --token.
    #[arg(
        id = "foxglove_listen",
        long = "listen",
        value_name = "ADDR",
        default_value = "127.0.0.1:8765"
    )]
    pub listen: SocketAddr,
    /// Token a client must present (`?token=` in the URL, or `Authorization: Bearer`).
    #[arg(long, env = "TACO_FOXGLOVE_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Samples a session may fall behind by before it loses the oldest.
    #[arg(long, default_value_t = 512)]
    pub queue: usize,
    /// Stop after this many seconds (tests); default: until Ctrl-C.
    #[arg(long)]
    pub duration_s: Option<f64>,
}

impl Default for FoxgloveArgs {
    fn default() -> Self {
        Self {
            listen: SocketAddr::from(([127, 0, 0, 1], 8765)),
            token: None,
            queue: 512,
            duration_s: None,
        }
    }
}

/// Why the bridge could not run.
#[derive(Debug, thiserror::Error)]
pub enum FoxgloveError {
    #[error("{0}")]
    Usage(String),
    #[error(transparent)]
    Flag(#[from] taco_bus::node::FlagError),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("serving: {0}")]
    Serve(std::io::Error),
}

/// What the bridge did, for its exit log and tests.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FoxgloveReport {
    pub samples: u64,
    pub channels: usize,
    /// Samples of encodings that are no taco or foxglove message (not advertised).
    pub unknown_encoding: u64,
    pub sessions: u64,
}

/// What the bridge and the sessions share.
#[derive(Debug)]
pub(crate) struct Hub {
    channels: Mutex<Channels>,
    events: broadcast::Sender<Arc<Event>>,
    token: Option<String>,
    loopback: bool,
    robot: String,
    sessions: AtomicU64,
}

/// What the bridge hands the sessions.
#[derive(Debug)]
pub(crate) enum Event {
    Advertise(Channel),
    Message {
        channel: u32,
        log_time_ns: u64,
        payload: Vec<u8>,
    },
}

impl Hub {
    /// The channels advertised so far.
    fn snapshot(&self) -> Vec<Channel> {
        let channels = self.channels.lock().unwrap_or_else(PoisonError::into_inner);
        channels.all().to_vec()
    }

    fn has_channel(&self, id: u32) -> bool {
        let channels = self.channels.lock().unwrap_or_else(PoisonError::into_inner);
        channels.contains(id)
    }
}

/// Checks the flags: another address than loopback needs a token, and a token is usable.
pub fn check(args: &FoxgloveArgs) -> Result<(), FoxgloveError> {
    taco_bus::node::check_duration_s(args.duration_s)?;
    crate::node::check_listen_token(args.listen, args.token.as_deref())
        .map_err(FoxgloveError::Usage)?;
    if args.queue == 0 {
        return Err(FoxgloveError::Usage("--queue must be at least 1".into()));
    }
    Ok(())
}

/// Bridges `bus`'s robot to Foxglove clients on `args.listen` until `shutdown` resolves or
/// `--duration-s` passes; `listening` is told the bound address (port 0 picks one).
pub async fn run(
    bus: &Bus,
    args: &FoxgloveArgs,
    shutdown: impl Future<Output = ()>,
    listening: impl FnOnce(SocketAddr),
) -> Result<FoxgloveReport, FoxgloveError> {
    check(args)?;
    let keys = bus.keys().clone();
    let mut samples = bus
        .raw_subscriber(&keys.robot_all(), Delivery::Queue(4096))
        .await?;
    let (events, _) = broadcast::channel(args.queue);
    let hub = Arc::new(Hub {
        channels: Mutex::new(Channels::default()),
        events,
        token: args.token.clone().filter(|t| !t.is_empty()),
        loopback: args.listen.ip().is_loopback(),
        robot: keys.robot().to_owned(),
        sessions: AtomicU64::new(0),
    });
    let listener = tokio::net::TcpListener::bind(args.listen)
        .await
        .map_err(|source| FoxgloveError::Bind {
            addr: args.listen,
            source,
        })?;
    let addr = listener
        .local_addr()
        .map_err(|source| FoxgloveError::Bind {
            addr: args.listen,
            source,
        })?;
    let app = Router::new()
        .route("/", get(socket))
        .with_state(Arc::clone(&hub));
    let (stop_tx, mut stop_rx) = tokio::sync::watch::channel(false);
    let server = tokio::spawn(async move {
        axum::serve(listener, app)
            .with_graceful_shutdown(async move {
                let _ = stop_rx.wait_for(|s| *s).await;
            })
            .await
    });
    tracing::info!(%addr, robot = keys.robot(), "foxglove bridge serving");
    listening(addr);

    let mut report = FoxgloveReport::default();
    let stop = taco_bus::node::until(shutdown, args.duration_s);
    tokio::pin!(stop);
    loop {
        let raw = tokio::select! {
            () = &mut stop => break,
            raw = samples.recv() => raw?,
        };
        report.samples += 1;
        let found = {
            let mut channels = hub.channels.lock().unwrap_or_else(PoisonError::into_inner);
            channels.channel_for(&raw.key, &raw.encoding)
        };
        let (channel, new) = match found {
            Ok(c) => c,
            Err(e) => {
                if report.unknown_encoding == 0 {
                    tracing::warn!(key = %raw.key, error = %e, "not bridged");
                }
                report.unknown_encoding += 1;
                continue;
            }
        };
        // A send fails only when no session is connected: nothing to do then.
        if let Some(c) = new {
            tracing::debug!(topic = %c.topic, schema = c.schema_name, "channel advertised");
            let _ = hub.events.send(Arc::new(Event::Advertise(c)));
        }
        if hub.events.receiver_count() > 0 {
            let _ = hub.events.send(Arc::new(Event::Message {
                channel,
                log_time_ns: raw.received_ns,
                payload: raw.payload.to_bytes().into_owned(),
            }));
        }
    }
    let _ = stop_tx.send(true);
    match server.await {
        Ok(Ok(())) => {}
        Ok(Err(e)) => return Err(FoxgloveError::Serve(e)),
        Err(e) => return Err(FoxgloveError::Serve(std::io::Error::other(e))),
    }
    report.channels = hub.snapshot().len();
    report.sessions = hub.sessions.load(Ordering::Relaxed);
    tracing::info!(
        samples = report.samples,
        channels = report.channels,
        sessions = report.sessions,
        unknown_encoding = report.unknown_encoding,
        "foxglove bridge stopped"
    );
    Ok(report)
}

#[derive(Debug, Deserialize)]
struct SocketQuery {
    token: Option<String>,
}

/// `GET /`: the WebSocket, after the host and token rules.
async fn socket(
    State(hub): State<Arc<Hub>>,
    headers: HeaderMap,
    query: Result<Query<SocketQuery>, axum::extract::rejection::QueryRejection>,
    upgrade: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
) -> Response {
    if hub.loopback && !crate::app::loopback_host(&headers) {
        return ApiError::Forbidden(
            "this bridge answers only to 127.0.0.1 / localhost (bind another address with \
             --listen and --token)"
                .into(),
        )
        .into_response();
    }
    if let Some(token) = &hub.token {
        let in_query = query
            .as_ref()
            .ok()
            .and_then(|Query(q)| q.token.as_deref())
            .is_some_and(|t| crate::app::equal_time(t.as_bytes(), token.as_bytes()));
        let in_header = crate::app::bearer(&headers)
            .is_some_and(|t| crate::app::equal_time(t.as_bytes(), token.as_bytes()));
        if !(in_query || in_header) {
            return ApiError::Unauthorized.into_response();
        }
    }
    let upgrade = match upgrade {
        Ok(u) => u,
        Err(e) => return e.into_response(),
    };
    session::upgrade(upgrade, hub)
}
