//! The openpi-compatible endpoint (`taco serve --websocket ADDR`): robot runtimes written for
//! openpi's policy servers (`openpi_client.WebsocketClientPolicy`) call a taco policy
//! unchanged. The protocol, as openpi's client speaks it: a WebSocket; on connect the server
//! sends its metadata; then each binary message is an observation dict (msgpack with NumPy
//! arrays, [`codec`]) answered by an action dict; an error is answered with a text message,
//! which the client raises. Here the connection then goes on: a robot loop that catches the
//! error can send its next observation.
//!
//! Requests go to the same inference thread as the Zenoh path ([`EngineHandle::act`]): the
//! same sessions (one per connection unless the client names one), batching with every other
//! client, timing and typed errors (the text reply starts with the error code). Each
//! connection is served in order: the client waits for each reply, as openpi's does.
//!
//! Loopback by default; another address needs `--websocket-api-key`, which the client sends as
//! openpi's does (`Authorization: Api-Key KEY`).

pub mod codec;
pub mod mapping;

use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use futures_util::{SinkExt as _, StreamExt as _};
use taco_proto::{ActRequest, ErrorCode, PolicyInfo, now_ns};
use tokio::net::{TcpListener, TcpStream};
use tokio_tungstenite::tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tokio_tungstenite::tungstenite::http::StatusCode;
use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;
use tokio_tungstenite::tungstenite::{Bytes, Message};

use crate::engine::Pending;
use crate::handle::EngineHandle;

/// Connections served at once; past it a new one is refused at the handshake.
pub const MAX_CONNECTIONS: usize = 256;

/// What the endpoint needs.
#[derive(Debug, Clone)]
pub struct Endpoint {
    pub handle: EngineHandle,
    pub info: Arc<Mutex<PolicyInfo>>,
    /// `Authorization: Api-Key <key>` required when set.
    pub api_key: Option<String>,
}

impl Endpoint {
    fn current_info(&self) -> PolicyInfo {
        match self.info.lock() {
            Ok(i) => i.clone(),
            Err(poisoned) => poisoned.into_inner().clone(),
        }
    }
}

/// Checks `--websocket` and its key: an address other than loopback needs a key.
pub fn check(addr: SocketAddr, api_key: Option<&str>) -> Result<(), String> {
    if !addr.ip().is_loopback() && api_key.is_none_or(str::is_empty) {
        return Err(format!(
            "--websocket {addr} is reachable from other machines: give --websocket-api-key \
             (clients send it as `Authorization: Api-Key KEY`, as openpi's client does)"
        ));
    }
    if api_key.is_some_and(|k| k.len() < 8 || k.chars().any(char::is_whitespace)) {
        return Err("--websocket-api-key must be at least 8 characters, without spaces".into());
    }
    Ok(())
}

/// Accepts connections on `listener` until the task is dropped or aborted.
pub async fn serve(listener: TcpListener, endpoint: Endpoint) {
    let connections = Arc::new(tokio::sync::Semaphore::new(MAX_CONNECTIONS));
    let counter = Arc::new(AtomicU64::new(0));
    loop {
        let (stream, peer) = match listener.accept().await {
            Ok(s) => s,
            Err(e) => {
                tracing::warn!(error = %e, "websocket accept failed");
                tokio::time::sleep(std::time::Duration::from_millis(50)).await;
                continue;
            }
        };
        let _ = stream.set_nodelay(true);
        let Ok(permit) = connections.clone().try_acquire_owned() else {
            tracing::warn!(%peer, "websocket refused: {MAX_CONNECTIONS} connections already");
            continue;
        };
        let n = counter.fetch_add(1, Ordering::Relaxed) + 1;
        let endpoint = endpoint.clone();
        tokio::spawn(async move {
            let _permit = permit;
            match connection(stream, &endpoint, n).await {
                Ok(served) => tracing::info!(%peer, connection = n, served, "openpi client left"),
                Err(e) => {
                    tracing::debug!(%peer, connection = n, error = %e, "openpi connection ended");
                }
            }
        });
    }
}

fn refuse(status: StatusCode, why: &str) -> ErrorResponse {
    let mut r = ErrorResponse::new(Some(why.to_owned()));
    *r.status_mut() = status;
    r
}

/// One client: metadata, then observation → action until it leaves. Returns the requests
/// answered.
async fn connection(
    stream: TcpStream,
    endpoint: &Endpoint,
    n: u64,
) -> Result<u64, tokio_tungstenite::tungstenite::Error> {
    let key = endpoint.api_key.clone();
    let check_key = move |req: &Request, resp: Response| -> Result<Response, ErrorResponse> {
        let Some(key) = &key else { return Ok(resp) };
        let presented = req
            .headers()
            .get("authorization")
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Api-Key "));
        if presented.is_some_and(|p| p.trim().as_bytes() == key.as_bytes()) {
            Ok(resp)
        } else {
            Err(refuse(
                StatusCode::UNAUTHORIZED,
                "send `Authorization: Api-Key KEY` (the server's --websocket-api-key)",
            ))
        }
    };
    let config = WebSocketConfig::default()
        .max_message_size(Some(codec::MAX_MESSAGE_BYTES))
        .max_frame_size(Some(codec::MAX_MESSAGE_BYTES));
    let mut ws =
        tokio_tungstenite::accept_hdr_async_with_config(stream, check_key, Some(config)).await?;
    let metadata = codec::encode(&mapping::metadata(&endpoint.current_info()));
    ws.send(Message::Binary(Bytes::from(metadata))).await?;
    let default_session = format!("openpi-{}-{n}", now_ns());
    let mut seq: u64 = 0;
    let mut served: u64 = 0;
    while let Some(msg) = ws.next().await {
        let bytes = match msg? {
            Message::Binary(b) => b,
            Message::Close(_) => break,
            Message::Ping(_) | Message::Pong(_) | Message::Frame(_) => continue,
            Message::Text(_) => {
                let e = format!(
                    "{}: send observations as binary msgpack messages",
                    ErrorCode::BadRequest.name()
                );
                ws.send(Message::text(e)).await?;
                continue;
            }
        };
        let received_ns = now_ns();
        seq += 1;
        // The handshake in force now: a checkpoint swap may have changed it.
        let info = endpoint.current_info();
        let answer = match request(&bytes, &info, &default_session, seq, received_ns) {
            Ok(request) => endpoint
                .handle
                .act(Pending {
                    request,
                    received_ns,
                })
                .await
                .map(|reply| codec::encode(&mapping::reply(&reply)))
                .map_err(|e| (e.code, e.message)),
            Err(e) => Err(e),
        };
        match answer {
            Ok(reply) => {
                served += 1;
                ws.send(Message::Binary(Bytes::from(reply))).await?;
            }
            Err((code, message)) => {
                let text = format!("{}: {message}", code.name());
                ws.send(Message::text(text)).await?;
            }
        }
    }
    Ok(served)
}

/// The taco request of one openpi message.
fn request(
    bytes: &[u8],
    info: &PolicyInfo,
    default_session: &str,
    seq: u64,
    stamp_ns: u64,
) -> Result<ActRequest, (ErrorCode, String)> {
    let dict = codec::decode(bytes).map_err(|e| (ErrorCode::BadRequest, e.to_string()))?;
    let asked = mapping::asked(&dict, info).map_err(|e| {
        let code = match e {
            mapping::MappingError::Missing(_) => ErrorCode::BadRequest,
            mapping::MappingError::Wrong { .. } => ErrorCode::WrongShape,
        };
        (code, e.to_string())
    })?;
    Ok(ActRequest {
        session_id: asked
            .session_id
            .unwrap_or_else(|| default_session.to_owned()),
        stamp_ns,
        seq,
        observation: asked.observation,
        goal: asked.goal,
    })
}
