//! `taco web --tls` through the real server and a real rustls client that trusts only the
//! generated `cert.pem`: HTTPS GET of the API, the reported fingerprint, the names certified,
//! the Secure 30-day login cookie, a plain-HTTP client refused without harm, the certificate
//! persisted across restarts and regenerated when its key is gone; and the listener on its own:
//! WebSocket upgrades through it, and a stalled or broken handshake never holding up others.
#![allow(clippy::unwrap_used)]

use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use rustls::pki_types::pem::PemObject as _;
use rustls::pki_types::{CertificateDer, ServerName};
use sha2::Digest as _;
use taco_bus::Bus;
use taco_web::tls::{self, TlsListener};
use taco_web::{Dashboard, WebArgs};
use tokio::io::{AsyncRead, AsyncReadExt as _, AsyncWrite, AsyncWriteExt as _};
use tokio::net::TcpStream;
use tokio_rustls::client::TlsStream;

const TOKEN: &str = "tls-test-token-1234";
const IO_TIMEOUT: Duration = Duration::from_secs(10);

async fn start(tls_dir: &Path) -> (Dashboard, Bus) {
    let (bus, peer) = Bus::loopback_pair().await.unwrap();
    let mut args = WebArgs::local(tls_dir.join("no-datasets"), vec![], vec![], 0);
    args.tls = true;
    args.tls_dir = tls_dir.to_owned();
    args.token = Some(TOKEN.into());
    (taco_web::node::start(bus, &args).await.unwrap(), peer)
}

fn cert_der(tls_dir: &Path) -> CertificateDer<'static> {
    CertificateDer::from_pem_file(tls_dir.join(tls::CERT_FILE)).unwrap()
}

/// A client that trusts exactly the certificate in `tls_dir`.
fn client(tls_dir: &Path) -> tokio_rustls::TlsConnector {
    let mut roots = rustls::RootCertStore::empty();
    roots.add(cert_der(tls_dir)).unwrap();
    #[expect(deprecated, reason = "the server's provider: ring, no aws-lc-rs build")]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let mut config = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_root_certificates(roots)
        .with_no_client_auth();
    config.alpn_protocols = vec![b"http/1.1".to_vec()];
    tokio_rustls::TlsConnector::from(Arc::new(config))
}

async fn connect(
    tls_dir: &Path,
    addr: SocketAddr,
    name: &str,
) -> std::io::Result<TlsStream<TcpStream>> {
    let tcp = TcpStream::connect(addr).await?;
    let name = ServerName::try_from(name.to_owned()).unwrap();
    tokio::time::timeout(IO_TIMEOUT, client(tls_dir).connect(name, tcp))
        .await
        .map_err(|_| std::io::Error::other("TLS handshake timed out"))?
}

/// Sends `req` (with Connection: close) and reads everything the server answers.
async fn exchange<S: AsyncRead + AsyncWrite + Unpin>(stream: &mut S, req: &str) -> String {
    stream.write_all(req.as_bytes()).await.unwrap();
    stream.flush().await.unwrap();
    let mut buf = Vec::new();
    // A peer that closes without close_notify still gave a whole answer.
    let _ = tokio::time::timeout(IO_TIMEOUT, stream.read_to_end(&mut buf)).await;
    String::from_utf8_lossy(&buf).into_owned()
}

fn get(path: &str, host: &str) -> String {
    format!(
        "GET {path} HTTP/1.1\r\nHost: {host}\r\nAuthorization: Bearer {TOKEN}\r\n\
         Connection: close\r\n\r\n"
    )
}

/// Waits up to IO_TIMEOUT for `ok`.
async fn eventually(ok: impl Fn() -> bool) -> bool {
    let deadline = tokio::time::Instant::now() + IO_TIMEOUT;
    while !ok() && tokio::time::Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    ok()
}

async fn get_info(tls_dir: &Path, d: &Dashboard, name: &str) -> serde_json::Value {
    let mut s = connect(tls_dir, d.addr, name).await.unwrap();
    assert_eq!(s.get_ref().1.alpn_protocol(), Some(&b"http/1.1"[..]));
    let host = format!("localhost:{}", d.addr.port());
    let answer = exchange(&mut s, &get("/api/info", &host)).await;
    let (head, body) = answer.split_once("\r\n\r\n").unwrap();
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    serde_json::from_str(body).unwrap()
}

fn sha256_hex(der: &[u8]) -> String {
    let d = sha2::Sha256::digest(der);
    d.iter()
        .map(|b| format!("{b:02X}"))
        .collect::<Vec<_>>()
        .join(":")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_serves_https_with_its_persisted_certificate() {
    let dir = tempfile::tempdir().unwrap();
    let tls_dir = dir.path().join("tls");
    let (d, peer) = start(&tls_dir).await;
    let info = d.tls.clone().unwrap();
    assert!(info.generated);
    assert_eq!(info.cert_path, tls_dir.join(tls::CERT_FILE));
    assert!(d.url().starts_with("https://127.0.0.1:"), "{}", d.url());
    // The fingerprint is the SHA-256 of cert.pem's DER, as browsers print it.
    let der = cert_der(&tls_dir);
    assert_eq!(info.fingerprint_sha256, sha256_hex(&der));
    assert_eq!(info.fingerprint_sha256.len(), 32 * 3 - 1);
    for name in ["localhost", "127.0.0.1", "::1"] {
        assert!(
            info.names.iter().any(|n| n == name),
            "{name}: {:?}",
            info.names
        );
    }

    // The certificate verifies for localhost and 127.0.0.1 with nothing else trusted.
    let json = get_info(&tls_dir, &d, "localhost").await;
    assert_eq!(json["token_required"], true);
    assert!(json["version"].is_string());
    get_info(&tls_dir, &d, "127.0.0.1").await;
    // ...and not for a name it does not carry.
    assert!(
        connect(&tls_dir, d.addr, "elsewhere.example")
            .await
            .is_err()
    );

    // The login cookie is Secure and kept 30 days.
    let mut s = connect(&tls_dir, d.addr, "localhost").await.unwrap();
    let body = format!(r#"{{"token":"{TOKEN}"}}"#);
    let req = format!(
        "POST /api/login HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\
         Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    let head = exchange(&mut s, &req).await.to_ascii_lowercase();
    assert!(head.starts_with("http/1.1 204"), "{head}");
    let cookie = head
        .lines()
        .find(|l| l.starts_with("set-cookie:"))
        .unwrap()
        .to_owned();
    assert!(cookie.contains("; secure"), "{cookie}");
    assert!(cookie.contains("max-age=2592000"), "{cookie}");

    // Plain HTTP to the TLS port: no HTTP answer, the connection ends, the server goes on.
    let mut plain = TcpStream::connect(d.addr).await.unwrap();
    let answer = exchange(&mut plain, &get("/api/info", "localhost")).await;
    assert!(
        !answer.starts_with("HTTP/"),
        "plain HTTP got an answer: {answer}"
    );
    get_info(&tls_dir, &d, "localhost").await;

    // Restarted on the same folder: the same certificate.
    d.stop().await.unwrap();
    let (d, peer2) = start(&tls_dir).await;
    let again = d.tls.clone().unwrap();
    assert!(!again.generated);
    assert_eq!(again.fingerprint_sha256, info.fingerprint_sha256);
    get_info(&tls_dir, &d, "localhost").await;
    d.stop().await.unwrap();

    // The key deleted: a new pair is made (and logged), and served.
    std::fs::remove_file(tls_dir.join(tls::KEY_FILE)).unwrap();
    let (d, peer3) = start(&tls_dir).await;
    let new = d.tls.clone().unwrap();
    assert!(new.generated);
    assert_ne!(new.fingerprint_sha256, info.fingerprint_sha256);
    assert_eq!(new.fingerprint_sha256, sha256_hex(&cert_der(&tls_dir)));
    get_info(&tls_dir, &d, "127.0.0.1").await;
    d.stop().await.unwrap();
    for p in [peer, peer2, peer3] {
        p.close().await.unwrap();
    }
}

/// A bare TLS listener on loopback serving `app`, with a short handshake timeout.
async fn serve(
    tls_dir: &Path,
    app: axum::Router,
    handshake_timeout: Duration,
) -> (SocketAddr, Arc<tls::HandshakeStats>) {
    let names = tls::MachineNames::from_parts(None, []);
    let id = tls::load_or_generate_for(tls_dir, &names).unwrap();
    let tcp = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let listener = TlsListener::new(tcp, id.server_config(), handshake_timeout).unwrap();
    let addr = axum::serve::Listener::local_addr(&listener).unwrap();
    let stats = listener.stats();
    tokio::spawn(async move { axum::serve(listener, app).await });
    (addr, stats)
}

async fn echo(ws: axum::extract::WebSocketUpgrade) -> axum::response::Response {
    ws.on_upgrade(|mut socket| async move {
        while let Some(Ok(msg)) = socket.recv().await {
            if socket.send(msg).await.is_err() {
                break;
            }
        }
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn websockets_and_slow_clients_through_the_tls_listener() {
    use futures_util::{SinkExt as _, StreamExt as _};
    use tokio_tungstenite::tungstenite::Message;

    let dir = tempfile::tempdir().unwrap();
    let app = axum::Router::new().route("/ws", axum::routing::get(echo));
    let (addr, stats) = serve(dir.path(), app, Duration::from_millis(500)).await;

    // A client that connects and says nothing holds no one up, and is dropped at the timeout.
    let mut stalled = TcpStream::connect(addr).await.unwrap();
    // A broken one (plain HTTP) is refused and counted.
    let mut plain = TcpStream::connect(addr).await.unwrap();
    plain
        .write_all(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")
        .await
        .unwrap();

    let tls = connect(dir.path(), addr, "localhost").await.unwrap();
    let url = format!("ws://localhost:{}/ws", addr.port());
    let (mut ws, resp) =
        tokio::time::timeout(IO_TIMEOUT, tokio_tungstenite::client_async(url, tls))
            .await
            .unwrap()
            .unwrap();
    assert_eq!(resp.status(), 101);
    ws.send(Message::text("over tls")).await.unwrap();
    let back = tokio::time::timeout(IO_TIMEOUT, ws.next()).await.unwrap();
    assert_eq!(back.unwrap().unwrap(), Message::text("over tls"));
    ws.close(None).await.unwrap();

    let mut buf = Vec::new();
    let _ = tokio::time::timeout(IO_TIMEOUT, plain.read_to_end(&mut buf)).await;
    assert!(!buf.starts_with(b"HTTP/"));
    // The stalled client's connection is closed by the server once its time is up.
    let n = tokio::time::timeout(IO_TIMEOUT, stalled.read(&mut [0u8; 16]))
        .await
        .unwrap();
    assert!(matches!(n, Ok(0) | Err(_)), "{n:?}");
    assert!(eventually(|| stats.unsuccessful() == 2).await);
    assert_eq!(stats.completed.load(Ordering::Relaxed), 1);
    assert_eq!(stats.failed.load(Ordering::Relaxed), 1);
    assert_eq!(stats.timed_out.load(Ordering::Relaxed), 1);
}
