//! The TLS listener for `axum::serve`: a background task accepts TCP and runs each handshake
//! in its own task under a timeout, so a slow or broken client never holds up the others.

use std::fmt;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use rustls::ServerConfig;
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;
use tokio::task::{JoinHandle, JoinSet};
use tokio_rustls::server::TlsStream;

/// How long a client has to finish its handshake.
pub const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);
/// Handshakes in flight at once; past this, accepting waits for one to end.
const MAX_HANDSHAKES: usize = 256;
/// Finished handshakes waiting for the server to take them.
const ACCEPTED_QUEUE: usize = 64;

/// Handshakes so far.
#[derive(Debug, Default)]
pub struct HandshakeStats {
    pub completed: AtomicU64,
    /// Handshakes the client broke (plain HTTP, a certificate it refused, a reset).
    pub failed: AtomicU64,
    /// Handshakes not finished within the timeout.
    pub timed_out: AtomicU64,
}

impl HandshakeStats {
    /// Failed and timed-out handshakes.
    pub fn unsuccessful(&self) -> u64 {
        self.failed.load(Ordering::Relaxed) + self.timed_out.load(Ordering::Relaxed)
    }
}

/// A TLS listener for `axum::serve`: TCP accepted and handshakes run in the background.
pub struct TlsListener {
    accepted: mpsc::Receiver<(TlsStream<TcpStream>, SocketAddr)>,
    local_addr: SocketAddr,
    stats: Arc<HandshakeStats>,
    acceptor: JoinHandle<()>,
}

impl fmt::Debug for TlsListener {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("TlsListener")
            .field("local_addr", &self.local_addr)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl TlsListener {
    /// Serves TLS with `config` on `tcp`; each handshake gets `handshake_timeout`. Must be
    /// called within a tokio runtime.
    pub fn new(
        tcp: TcpListener,
        config: Arc<ServerConfig>,
        handshake_timeout: Duration,
    ) -> std::io::Result<Self> {
        let local_addr = tcp.local_addr()?;
        let (tx, accepted) = mpsc::channel(ACCEPTED_QUEUE);
        let stats = Arc::new(HandshakeStats::default());
        let acceptor = tokio::spawn(accept_loop(
            tcp,
            tokio_rustls::TlsAcceptor::from(config),
            handshake_timeout,
            tx,
            Arc::clone(&stats),
        ));
        Ok(Self {
            accepted,
            local_addr,
            stats,
            acceptor,
        })
    }

    /// The handshake counters.
    pub fn stats(&self) -> Arc<HandshakeStats> {
        Arc::clone(&self.stats)
    }
}

impl Drop for TlsListener {
    fn drop(&mut self) {
        // Ends accepting and every handshake still in flight (they live in its JoinSet).
        self.acceptor.abort();
    }
}

impl axum::serve::Listener for TlsListener {
    type Io = TlsStream<TcpStream>;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        match self.accepted.recv().await {
            Some(conn) => conn,
            // The accepting task is gone (it never ends on its own): nothing more comes.
            None => std::future::pending().await,
        }
    }

    fn local_addr(&self) -> std::io::Result<Self::Addr> {
        Ok(self.local_addr)
    }
}

async fn accept_loop(
    tcp: TcpListener,
    acceptor: tokio_rustls::TlsAcceptor,
    handshake_timeout: Duration,
    tx: mpsc::Sender<(TlsStream<TcpStream>, SocketAddr)>,
    stats: Arc<HandshakeStats>,
) {
    let mut handshakes = JoinSet::new();
    loop {
        while handshakes.try_join_next().is_some() {}
        if handshakes.len() >= MAX_HANDSHAKES {
            handshakes.join_next().await;
            continue;
        }
        let (stream, peer) = match tcp.accept().await {
            Ok(conn) => conn,
            Err(e) => {
                accept_error(&e).await;
                continue;
            }
        };
        // Small messages (samples, pings) go out at once, not after a delayed ACK.
        let _ = stream.set_nodelay(true);
        let _ = stream.set_nodelay(true);
        let (acceptor, tx, stats) = (acceptor.clone(), tx.clone(), Arc::clone(&stats));
        handshakes.spawn(async move {
            match tokio::time::timeout(handshake_timeout, acceptor.accept(stream)).await {
                Ok(Ok(tls)) => {
                    stats.completed.fetch_add(1, Ordering::Relaxed);
                    let _ = tx.send((tls, peer)).await;
                }
                Ok(Err(e)) => {
                    stats.failed.fetch_add(1, Ordering::Relaxed);
                    tracing::debug!(%peer, error = %e, "TLS handshake failed");
                }
                Err(_) => {
                    stats.timed_out.fetch_add(1, Ordering::Relaxed);
                    tracing::debug!(
                        %peer,
                        timeout_s = handshake_timeout.as_secs_f64(),
                        "TLS handshake timed out"
                    );
                }
            }
        });
    }
}

/// As axum's own listener: a connection's error is skipped; another (out of file descriptors)
/// is logged and accepting pauses a second.
async fn accept_error(e: &std::io::Error) {
    use std::io::ErrorKind::{ConnectionAborted, ConnectionRefused, ConnectionReset};
    if matches!(
        e.kind(),
        ConnectionRefused | ConnectionAborted | ConnectionReset
    ) {
        return;
    }
    tracing::error!(error = %e, "accepting a TCP connection");
    tokio::time::sleep(Duration::from_secs(1)).await;
}
