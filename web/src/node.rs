//! `taco web`: the dashboard on an address, its live subscriptions on the bus, and its flags.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use axum::serve::ListenerExt as _;
use taco_bus::{Bus, BusArgs, BusError, Delivery};
use tokio::task::JoinHandle;

use crate::app::{AppState, Auth, router};
use crate::episodes::Episodes;
use crate::live::Live;
use crate::runs::Runs;
use crate::store::Store;
use crate::tls::{HANDSHAKE_TIMEOUT, TlsInfo, TlsListener};

/// Flags of `taco web`.
#[derive(Debug, Clone, clap::Args)]
pub struct WebArgs {
    /// Dataset root: every `<root>/<dataset>/` with a `raw/` folder is shown.
    #[arg(long, default_value = "data")]
    pub root: PathBuf,
    /// Read the datasets through their dataset services on the bus (`taco dataset serve`)
    /// instead of --root; name them with --dataset. Curation edits go to the dataset service,
    /// which applies them where the dataset lives.
    #[arg(long)]
    pub remote: bool,
    /// A dataset to show with --remote (repeat for several).
    #[arg(long = "dataset")]
    pub datasets: Vec<String>,
    /// Training runs: a run folder (with metrics.jsonl) or a folder of them (repeatable).
    #[arg(long = "runs", default_value = "runs")]
    pub runs: Vec<PathBuf>,
    /// Evaluation results: a folder with eval.json, or a folder of them (repeatable).
    #[arg(long = "evals", default_value = "eval")]
    pub evals: Vec<PathBuf>,
    /// Address to serve on. Anything but loopback needs --token.
    // Its own id: the bus flags already have a `listen` (--zenoh-listen).
    #[arg(
        id = "http_listen",
        long = "listen",
        value_name = "ADDR",
        default_value = "127.0.0.1:8080"
    )]
    pub listen: SocketAddr,
    /// Token every API call must carry (`Authorization: Bearer`, or the login cookie).
    #[arg(long, env = "TACO_WEB_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Stop after this many seconds (tests); default: until Ctrl-C.
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Serve HTTPS with a self-signed certificate for this machine's names and addresses, made
    /// once in --tls-dir and reused (WebXR needs a secure context anywhere but localhost).
    #[arg(long)]
    pub tls: bool,
    /// Where --tls keeps its certificate and key (cert.pem, key.pem).
    #[arg(long, value_name = "DIR", default_value = "tls")]
    pub tls_dir: PathBuf,
    #[command(flatten)]
    pub bus: BusArgs,
}

impl WebArgs {
    /// The flags of a dashboard on loopback over `root` (demo, tests, bench).
    pub fn local(root: PathBuf, runs: Vec<PathBuf>, evals: Vec<PathBuf>, port: u16) -> Self {
        Self {
            root,
            remote: false,
            datasets: Vec::new(),
            runs,
            evals,
            listen: SocketAddr::from(([127, 0, 0, 1], port)),
            token: None,
            duration_s: None,
            tls: false,
            tls_dir: PathBuf::from("tls"),
            bus: BusArgs::loopback(None, &[]),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum WebError {
    #[error("{0}")]
    Usage(String),
    #[error(transparent)]
    Flag(#[from] taco_bus::node::FlagError),
    #[error("listening on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("serving: {0}")]
    Serve(std::io::Error),
    #[error("TLS: {0}")]
    Tls(#[from] crate::tls::TlsError),
}

/// A random token (128 bits from the OS, hex).
fn random_token() -> Result<String, WebError> {
    use std::io::Read as _;
    let mut b = [0u8; 16];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut b))
        .map_err(|e| WebError::Usage(format!("reading /dev/urandom for a token: {e}")))?;
    Ok(b.iter().map(|x| format!("{x:02x}")).collect())
}

/// A running dashboard.
#[derive(Debug)]
pub struct Dashboard {
    pub addr: SocketAddr,
    /// The token (given, or made at start).
    pub token: String,
    /// The certificate, when serving HTTPS (--tls).
    pub tls: Option<TlsInfo>,
    stop: tokio::sync::watch::Sender<bool>,
    server: JoinHandle<std::io::Result<()>>,
    feeds: Vec<JoinHandle<()>>,
}

impl Dashboard {
    /// The dashboard's page.
    pub fn url(&self) -> String {
        let Some(tls) = &self.tls else {
            return format!("http://{}/", self.addr);
        };
        // On 0.0.0.0 or ::, the address (or name) another machine opens.
        match (&tls.lan_host, self.addr.ip().is_unspecified()) {
            (Some(host), true) => format!("https://{host}:{}/", self.addr.port()),
            (None, true) => format!("https://localhost:{}/", self.addr.port()),
            (_, false) => format!("https://{}/", self.addr),
        }
    }

    /// Stops serving (requests in progress finish) and ends the subscriptions.
    pub async fn stop(self) -> Result<(), WebError> {
        let _ = self.stop.send(true);
        for f in self.feeds {
            f.abort();
        }
        match self.server.await {
            Ok(r) => r.map_err(WebError::Serve),
            Err(e) => Err(WebError::Serve(std::io::Error::other(e))),
        }
    }
}

/// The rule of every server here (the dashboard, the Foxglove bridge): an address other than
/// loopback needs a token, and a token is at least 8 characters without spaces, `;` or `,`
/// (it travels in cookies, headers and URLs).
pub(crate) fn check_listen_token(listen: SocketAddr, token: Option<&str>) -> Result<(), String> {
    if !listen.ip().is_loopback() && token.is_none_or(str::is_empty) {
        return Err(format!(
            "--listen {listen} is reachable from other machines: give --token so that only \
             people with it get in"
        ));
    }
    if let Some(t) = token
        && (t.len() < 8 || t.chars().any(|c| c.is_whitespace() || c == ';' || c == ','))
    {
        return Err("--token must be at least 8 characters, without spaces, ';' or ','".into());
    }
    Ok(())
}

/// Checks the flags: another address than loopback needs a token; --remote needs datasets.
pub fn check(args: &WebArgs) -> Result<(), WebError> {
    taco_bus::node::check_duration_s(args.duration_s)?;
    check_listen_token(args.listen, args.token.as_deref()).map_err(WebError::Usage)?;
    if args.remote && args.datasets.is_empty() {
        return Err(WebError::Usage(
            "--remote reads datasets from their dataset services: name them with --dataset".into(),
        ));
    }
    for d in &args.datasets {
        crate::store::check_dataset(d).map_err(|e| WebError::Usage(e.to_string()))?;
    }
    Ok(())
}

/// Subscribes the live view to every robot's status and cameras and every policy's status.
async fn feeds(bus: &Bus, live: &Arc<Live>) -> Result<Vec<JoinHandle<()>>, WebError> {
    let ns = bus.keys().namespace().to_owned();
    let keys = [
        (format!("{ns}/*/teleop/status"), 64),
        (format!("{ns}/*/collector/status"), 64),
        (format!("{ns}/policies/*/status"), 64),
        (format!("{ns}/*/camera/*/rgb"), 16),
        (format!("{ns}/*/camera/*/depth"), 16),
    ];
    let mut out = Vec::new();
    for (key, depth) in keys {
        let mut sub = bus.raw_subscriber(&key, Delivery::Queue(depth)).await?;
        let live = Arc::clone(live);
        let ns = ns.clone();
        out.push(tokio::spawn(async move {
            while let Ok(s) = sub.recv().await {
                live.observe(
                    &ns,
                    &s.key,
                    &s.encoding,
                    &s.payload.to_bytes(),
                    s.received_ns,
                );
            }
        }));
    }
    Ok(out)
}

/// The dashboard's state for `args`, and the live subscriptions feeding it when a bus is given
/// (the HTTP side without a socket: [`start`] serves it, tests drive [`router`] directly).
pub async fn build(
    bus: Option<Bus>,
    args: &WebArgs,
) -> Result<(AppState, Vec<JoinHandle<()>>), WebError> {
    check(args)?;
    let store = match (&bus, args.remote) {
        (Some(bus), true) => Store::remote(
            bus.clone(),
            args.datasets.clone(),
            tokio::runtime::Handle::current(),
        ),
        (None, true) => return Err(WebError::Usage("--remote needs the bus".into())),
        (_, false) => Store::Local {
            root: args.root.clone(),
        },
    };
    let token = match &args.token {
        Some(t) => t.clone(),
        None => random_token()?,
    };
    let auth = Auth {
        token,
        required_for_reads: args.token.is_some(),
        loopback: args.listen.ip().is_loopback(),
        secure: args.tls,
    };
    let live = Arc::new(Live::default());
    let feeds = match &bus {
        Some(bus) => feeds(bus, &live).await?,
        None => Vec::new(),
    };
    let state = AppState {
        episodes: Arc::new(Episodes::new(store)),
        live,
        runs: Arc::new(Runs {
            run_dirs: args.runs.clone(),
            eval_dirs: args.evals.clone(),
        }),
        auth: Arc::new(auth),
        bus,
        xr: Arc::default(),
    };
    Ok((state, feeds))
}

/// Starts the dashboard on `args.listen` with `bus` for the live view, the record buttons and
/// (with --remote) the datasets.
pub async fn start(bus: Bus, args: &WebArgs) -> Result<Dashboard, WebError> {
    let identity = if args.tls {
        let dir = args.tls_dir.clone();
        let made = tokio::task::spawn_blocking(move || crate::tls::load_or_generate(&dir)).await;
        Some(made.map_err(|e| WebError::Serve(std::io::Error::other(e)))??)
    } else {
        None
    };
    let (state, feeds) = build(Some(bus), args).await?;
    let token = state.auth.token.clone();
    let listener = tokio::net::TcpListener::bind(args.listen)
        .await
        .map_err(|source| WebError::Bind {
            addr: args.listen,
            source,
        })?;
    let addr = listener.local_addr().map_err(|source| WebError::Bind {
        addr: args.listen,
        source,
    })?;
    let (stop, mut stopped) = tokio::sync::watch::channel(false);
    let app = router(state);
    let stopped = async move {
        let _ = stopped.wait_for(|s| *s).await;
    };
    let server = match &identity {
        None => tokio::spawn(async move {
            // Small messages (the XR link's pings and statuses) go out at once: without
            // TCP_NODELAY two back to back wait ~40 ms for a delayed ACK.
            let listener = listener.tap_io(|tcp| {
                let _ = tcp.set_nodelay(true);
            });
            axum::serve(listener, app)
                .with_graceful_shutdown(stopped)
                .await
        }),
        Some(id) => {
            let listener = TlsListener::new(listener, id.server_config(), HANDSHAKE_TIMEOUT)
                .map_err(|source| WebError::Bind {
                    addr: args.listen,
                    source,
                })?;
            tokio::spawn(async move {
                axum::serve(listener, app)
                    .with_graceful_shutdown(stopped)
                    .await
            })
        }
    };
    let tls = identity.map(|id| id.info);
    tracing::info!(
        %addr,
        remote = args.remote,
        tls = tls.is_some(),
        fingerprint_sha256 = tls.as_ref().map(|t| t.fingerprint_sha256.as_str()),
        "dashboard serving"
    );
    Ok(Dashboard {
        addr,
        token,
        tls,
        stop,
        server,
        feeds,
    })
}

/// `taco web`: serves until `shutdown` (or --duration-s).
pub async fn run(
    args: WebArgs,
    shutdown: impl Future<Output = ()>,
    on_ready: impl FnOnce(&Dashboard),
) -> Result<(), WebError> {
    check(&args)?;
    let bus = Bus::open(&args.bus).await?;
    let dashboard = start(bus.clone(), &args).await?;
    on_ready(&dashboard);
    taco_bus::node::until(shutdown, args.duration_s).await;
    dashboard.stop().await?;
    bus.close().await?;
    Ok(())
}
