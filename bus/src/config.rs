//! The session builder: mode, endpoints, an optional Zenoh config file, flags and env vars.
//!
//! Precedence: a config file is the base; flags (or their env vars) override it. Multicast
//! scouting is off unless asked for: it is slow, flaky on VPNs, and makes parallel tests find
//! each other (DESIGN.md §7).
//!
//! With no endpoint given anywhere, a node joins the one-host topology by itself: it tries to
//! listen on [`DEFAULT_ENDPOINT`] (or `--zenoh-auto-endpoint`) as a peer, and if another taco
//! node already holds that port it joins it as a peer with a listener of its own on a free
//! port of the same host. Zenoh's gossip over the first link introduces the peers to each
//! other, so every node ends up linked to every other: when the node holding the endpoint
//! stops, the others keep talking, and they reconnect to the next node that takes it.

use std::path::PathBuf;

use taco_proto::Keys;

use crate::{BusError, Result};

/// The endpoint of the one-host topology.
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// Zenoh session mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Mode {
    #[default]
    Peer,
    Client,
    Router,
}

impl Mode {
    fn as_str(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        }
    }
}

/// How a service joins the bus. Shared by every subcommand of the `taco` CLI.
#[derive(Debug, Clone, clap::Args)]
pub struct BusArgs {
    /// Zenoh mode [default: the config file's, else peer].
    #[arg(long = "zenoh-mode", env = "TACO_ZENOH_MODE", value_enum)]
    pub mode: Option<Mode>,
    /// Endpoints to listen on, e.g. tcp/127.0.0.1:7447 (comma-separated or repeated).
    #[arg(
        long = "zenoh-listen",
        env = "TACO_ZENOH_LISTEN",
        value_delimiter = ','
    )]
    pub listen: Vec<String>,
    /// Endpoints to connect to, e.g. tcp/192.168.1.10:7447 (comma-separated or repeated).
    #[arg(
        long = "zenoh-connect",
        env = "TACO_ZENOH_CONNECT",
        value_delimiter = ','
    )]
    pub connect: Vec<String>,
    /// A Zenoh JSON5 config file (TLS, credentials, access control…); flags override it.
    #[arg(long = "zenoh-config", env = "TACO_ZENOH_CONFIG")]
    pub config_file: Option<PathBuf>,
    /// Turn multicast scouting on. Off unless this flag is given, whatever a config file says.
    #[arg(long = "zenoh-multicast", env = "TACO_ZENOH_MULTICAST")]
    pub multicast: bool,
    /// Key namespace (first key level).
    #[arg(long, env = "TACO_NAMESPACE", default_value = "taco")]
    pub namespace: String,
    /// Robot id (second key level of robot topics).
    #[arg(long, env = "TACO_ROBOT", default_value = "r1")]
    pub robot: String,
    /// Where a node with no endpoints listens, or connects when that is taken.
    #[arg(long = "zenoh-auto-endpoint", env = "TACO_ZENOH_AUTO_ENDPOINT", default_value = DEFAULT_ENDPOINT)]
    pub auto_endpoint: String,
}

impl Default for BusArgs {
    fn default() -> Self {
        Self {
            mode: None,
            listen: Vec::new(),
            connect: Vec::new(),
            config_file: None,
            multicast: false,
            namespace: "taco".into(),
            robot: "r1".into(),
            auto_endpoint: DEFAULT_ENDPOINT.into(),
        }
    }
}

impl BusArgs {
    /// A peer on loopback that listens on `port` and connects to `connect_ports`: what tests use.
    pub fn loopback(listen_port: Option<u16>, connect_ports: &[u16]) -> Self {
        Self {
            listen: listen_port
                .map(|p| format!("tcp/127.0.0.1:{p}"))
                .into_iter()
                .collect(),
            connect: connect_ports
                .iter()
                .map(|p| format!("tcp/127.0.0.1:{p}"))
                .collect(),
            ..Self::default()
        }
    }

    pub fn keys(&self) -> Result<Keys> {
        Ok(Keys::new(&self.namespace, &self.robot)?)
    }

    /// True when neither flags nor a config file say where to listen or connect.
    fn is_auto(&self) -> bool {
        self.listen.is_empty() && self.connect.is_empty() && self.config_file.is_none()
    }

    /// The Zenoh config these arguments describe.
    pub fn zenoh_config(&self) -> Result<zenoh::Config> {
        let mut config = match &self.config_file {
            Some(path) => zenoh::Config::from_file(path).map_err(|source| BusError::Config {
                what: format!("reading {}", path.display()),
                source,
            })?,
            None => zenoh::Config::default(),
        };
        let mode = match (self.mode, &self.config_file) {
            (Some(m), _) => Some(m),
            (None, None) => Some(Mode::Peer),
            (None, Some(_)) => None,
        };
        if let Some(mode) = mode {
            set(&mut config, "mode", &json_string(mode.as_str()))?;
        }
        set(
            &mut config,
            "scouting/multicast/enabled",
            &self.multicast.to_string(),
        )?;
        if !self.listen.is_empty() {
            set(&mut config, "listen/endpoints", &json_list(&self.listen))?;
        }
        if !self.connect.is_empty() {
            set(&mut config, "connect/endpoints", &json_list(&self.connect))?;
        }
        if self.config_file.is_none() {
            // Camera frames go at DataHigh with CongestionControl::Drop. Zenoh's default
            // queue there is 2 batches (128 KiB) and a frame that finds no batch free within
            // 1 ms is dropped: one simulator tick of four camera frames is ~350 KB, so a send
            // thread held up a few ms by a loaded CPU dropped frames (`taco soak`: a missing
            // frame in most episodes on 2 cores). 16 batches (1 MiB per link, Zenoh's most)
            // hold three ticks. A config file of one's own says what it wants.
            set(
                &mut config,
                "transport/link/tx/queue/size/data_high",
                &TX_QUEUE_DATA_HIGH_BATCHES.to_string(),
            )?;
        }
        Ok(config)
    }
}

/// Batches of the DataHigh send queue of every link (see [`BusArgs::zenoh_config`]).
pub const TX_QUEUE_DATA_HIGH_BATCHES: usize = 16;

fn set(config: &mut zenoh::Config, key: &str, value: &str) -> Result<()> {
    config
        .insert_json5(key, value)
        .map_err(|source| BusError::Config {
            what: format!("{key} = {value}"),
            source,
        })
}

/// `endpoint` with its port replaced by 0 (any free port of the same address).
fn any_port(endpoint: &str) -> String {
    match endpoint.rsplit_once(':') {
        Some((head, _port)) => format!("{head}:0"),
        None => endpoint.to_owned(),
    }
}

fn json_string(s: &str) -> String {
    format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| json_string(s)).collect();
    format!("[{}]", quoted.join(","))
}

pub(crate) async fn open_session(args: &BusArgs) -> Result<zenoh::Session> {
    if !args.is_auto() {
        return zenoh::open(args.zenoh_config()?)
            .await
            .map_err(BusError::Open);
    }
    let endpoint = &args.auto_endpoint;
    let listener = BusArgs {
        listen: vec![endpoint.clone()],
        ..args.clone()
    }
    .zenoh_config()?;
    // A node that finds the port held joins at once: trying to listen first would only make
    // zenoh log a warning in every later node on the host.
    let mut listen_err = None;
    if !tcp_endpoint_taken(endpoint) {
        match zenoh::open(listener.clone()).await {
            Ok(session) => {
                tracing::info!(%endpoint, "bus: listening (first node on this host)");
                return Ok(session);
            }
            Err(e) => listen_err = Some(e),
        }
    }
    // A peer with a listener of its own beside the link to the hub: gossip through the hub
    // introduces the peers to each other, so they stay connected when the hub's holder stops,
    // and reconnect to whichever node holds the endpoint next.
    let joiner = BusArgs {
        mode: args.mode.or(Some(Mode::Peer)),
        listen: if args.mode == Some(Mode::Client) {
            Vec::new()
        } else {
            vec![any_port(endpoint)]
        },
        connect: vec![endpoint.clone()],
        ..args.clone()
    };
    match zenoh::open(joiner.zenoh_config()?).await {
        Ok(session) => {
            tracing::info!(%endpoint, "bus: joined the node listening there");
            Ok(session)
        }
        Err(connect) => {
            // The holder may have stopped since the probe: then the endpoint is ours.
            let listen = match listen_err {
                Some(e) => e,
                None => match zenoh::open(listener).await {
                    Ok(session) => {
                        tracing::info!(%endpoint, "bus: listening (the node holding it had stopped)");
                        return Ok(session);
                    }
                    Err(e) => e,
                },
            };
            Err(BusError::AutoOpen {
                endpoint: endpoint.clone(),
                listen,
                connect,
            })
        }
    }
}

/// True when a `tcp/HOST:PORT` endpoint's port is held by a listener on this host already.
fn tcp_endpoint_taken(endpoint: &str) -> bool {
    let Some(addr) = endpoint.strip_prefix("tcp/") else {
        return false;
    };
    // Zenoh endpoints may carry metadata or configuration after `?` or `#`.
    let addr = addr.split(['?', '#']).next().unwrap_or(addr);
    match std::net::TcpListener::bind(addr) {
        Ok(_) => false,
        Err(e) => e.kind() == std::io::ErrorKind::AddrInUse,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_held_tcp_port_is_seen_as_taken_and_a_free_one_is_not() {
        let held = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let port = held.local_addr().unwrap().port();
        assert!(tcp_endpoint_taken(&format!("tcp/127.0.0.1:{port}")));
        drop(held);
        assert!(!tcp_endpoint_taken(&format!("tcp/127.0.0.1:{port}")));
        // Other transports are always tried.
        assert!(!tcp_endpoint_taken("unixsock-stream//tmp/x.sock"));
    }
}
