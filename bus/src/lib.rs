//! The Zenoh side of taco: one session builder used by every service, typed
//! publish/subscribe/query over `proto` messages, and liveliness tokens.
//!
//! Only this crate names Zenoh. Services hold a [`Bus`] and speak in proto types: a publisher
//! encodes through [`WireMessage::encode`], a subscriber decodes through
//! [`WireMessage::decode`], and a malformed sample is counted and skipped — it never reaches
//! the service and never crashes it.
//!
//! [`DatasetClient`] is the one client of the dataset service (catalog, manifest, sidecars,
//! file ranges, curation edits), shared by `taco dataset pull` and the dashboard's `--remote`.

mod config;
mod dataset;
pub mod node;
mod pubsub;
mod query;

use std::time::Duration;

pub use config::{BusArgs, DEFAULT_ENDPOINT, Mode, TX_QUEUE_DATA_HIGH_BATCHES};
pub use dataset::{DatasetClient, DatasetError, EMPTY_RETRIES};
pub use pubsub::{
    Delivery, Publisher, RawPublisher, RawSample, RawSubscriber, Received, Subscriber,
    SubscriberStats,
};
pub use query::{QueryError, Queryable, Request};
pub use taco_proto::{Keys, WireMessage};
pub use zenoh;

use taco_proto::{DecodeError, EncodeError, KeyError};

/// Errors of the bus.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BusError {
    /// A Zenoh config file did not read, or a setting did not apply; `what` says which.
    #[error("invalid Zenoh configuration: {what}: {source}")]
    Config {
        what: String,
        #[source]
        source: zenoh::Error,
    },
    #[error("could not open the Zenoh session: {0}")]
    Open(#[source] zenoh::Error),
    #[error("could not open the Zenoh session: finding a free loopback port: {0}")]
    LoopbackPort(#[source] std::io::Error),
    /// With no listen/connect flags, neither listening on `endpoint` nor connecting to it worked.
    #[error(
        "could not open the Zenoh session: could neither listen on {endpoint} \
         (could not open the Zenoh session: {listen}) nor connect to it \
         (could not open the Zenoh session: {connect}); pass --zenoh-listen or --zenoh-connect"
    )]
    AutoOpen {
        endpoint: String,
        listen: zenoh::Error,
        #[source]
        connect: zenoh::Error,
    },
    #[error(transparent)]
    Key(#[from] KeyError),
    #[error("Zenoh {op} on `{key}` failed: {source}")]
    Zenoh {
        op: &'static str,
        key: String,
        #[source]
        source: zenoh::Error,
    },
    #[error(transparent)]
    Encode(#[from] EncodeError),
    #[error(transparent)]
    Decode(#[from] DecodeError),
    /// No reply came: the query ended `after` (at `timeout` when nobody answered in time;
    /// sooner when every queryable it reached finished without one).
    #[error("no reply from `{key}`: the query ended after {after:.1?} (timeout {timeout:?})")]
    NoReply {
        key: String,
        timeout: Duration,
        after: Duration,
    },
    #[error("the subscription to `{0}` is closed")]
    Closed(String),
}

pub type Result<T, E = BusError> = std::result::Result<T, E>;

fn zenoh_err(op: &'static str, key: &str, source: zenoh::Error) -> BusError {
    BusError::Zenoh {
        op,
        key: key.to_owned(),
        source,
    }
}

/// An open Zenoh session plus the key builders of its namespace and robot.
///
/// Cheap to clone: the session is reference-counted.
#[derive(Clone)]
pub struct Bus {
    session: zenoh::Session,
    keys: Keys,
}

impl std::fmt::Debug for Bus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bus")
            .field("zid", &self.session.zid())
            .field("keys", &self.keys)
            .finish()
    }
}

/// A TCP port on 127.0.0.1 that was free a moment ago, for a session that listens there.
pub fn free_loopback_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map_err(BusError::LoopbackPort)?
        .port())
}

impl Bus {
    /// Opens a session as `args` say (see [`BusArgs`] for the defaults).
    pub async fn open(args: &BusArgs) -> Result<Self> {
        let keys = args.keys()?;
        let session = config::open_session(args).await?;
        Ok(Self { session, keys })
    }

    /// Two sessions on 127.0.0.1: the first listens on a free port, the second connects to it.
    /// For demos, benchmarks and tests that need a real link inside one process.
    pub async fn loopback_pair() -> Result<(Self, Self)> {
        let port = free_loopback_port()?;
        let first = Self::open(&BusArgs::loopback(Some(port), &[])).await?;
        let second = Self::open(&BusArgs::loopback(None, &[port])).await?;
        Ok((first, second))
    }

    /// Wraps a session opened elsewhere (e.g. one shared by all services of `taco demo`).
    pub fn from_session(session: zenoh::Session, keys: Keys) -> Self {
        Self { session, keys }
    }

    pub fn keys(&self) -> &Keys {
        &self.keys
    }

    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// The same session, with the keys of another robot.
    pub fn for_robot(&self, robot: &str) -> Result<Self> {
        Ok(Self {
            session: self.session.clone(),
            keys: self.keys.for_robot(robot)?,
        })
    }

    /// Declares a liveliness token `taco/alive/<service>/<id>`; it lives as long as the
    /// returned value.
    pub async fn alive(
        &self,
        service: &str,
        id: &str,
    ) -> Result<zenoh::liveliness::LivelinessToken> {
        let key = self.keys.alive(service, id)?;
        self.session
            .liveliness()
            .declare_token(key.clone())
            .await
            .map_err(|e| zenoh_err("liveliness token", &key, e))
    }

    /// Lists the live service tokens of the namespace (`taco/alive/**`).
    pub async fn alive_tokens(&self, timeout: Duration) -> Result<Vec<String>> {
        let key = self.keys.alive_all();
        let replies = self
            .session
            .liveliness()
            .get(key.clone())
            .timeout(timeout)
            .await
            .map_err(|e| zenoh_err("liveliness get", &key, e))?;
        let mut tokens = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                tokens.push(sample.key_expr().to_string());
            }
        }
        tokens.sort();
        Ok(tokens)
    }

    /// Closes the session cleanly (entities undeclared, links closed).
    pub async fn close(self) -> Result<()> {
        self.session
            .close()
            .await
            .map_err(|e| zenoh_err("close", "", e))
    }
}
