//! One Foxglove client's connection: `serverInfo` and the channels known so far on connect,
//! new channels as they appear, and the messages of the channels it subscribed to; whatever
//! it sends that this server does not take is answered with a status message, and the
//! connection goes on.

use std::collections::{HashMap, HashSet};
use std::sync::Arc;
use std::sync::atomic::Ordering;

use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::response::{IntoResponse as _, Response};
use tokio::sync::broadcast::error::RecvError;

use super::protocol::{self, ClientOp, Level};
use super::{Event, Hub};

/// Status messages about lost samples, at most one a second.
const LAG_REPORT_EVERY_NS: u64 = 1_000_000_000;

/// Upgrades a client that asked for the protocol's subprotocol; refuses any other.
pub(super) fn upgrade(ws: WebSocketUpgrade, hub: Arc<Hub>) -> Response {
    let ws = ws.protocols([protocol::SUBPROTOCOL]);
    if ws.selected_protocol().is_none() {
        return crate::error::ApiError::BadRequest(format!(
            "ask for the WebSocket subprotocol {}",
            protocol::SUBPROTOCOL
        ))
        .into_response();
    }
    ws.max_message_size(protocol::MAX_CLIENT_MESSAGE_BYTES)
        .on_upgrade(move |socket| async move {
            let session = hub.sessions.fetch_add(1, Ordering::Relaxed) + 1;
            tracing::info!(session, "foxglove client connected");
            match run(socket, &hub, session).await {
                Ok(lost) => tracing::info!(session, lost, "foxglove client left"),
                Err(e) => tracing::debug!(session, error = %e, "foxglove client gone"),
            }
        })
}

/// Serves one client until it leaves; returns the samples it lost to falling behind.
async fn run(mut socket: WebSocket, hub: &Hub, session: u64) -> Result<u64, axum::Error> {
    // Subscribed before the snapshot: a channel made in between arrives twice, never not.
    let mut events = hub.events.subscribe();
    let session_id = format!("{}-{session}", taco_proto::now_ns());
    let info = protocol::server_info("taco foxglove bridge", &hub.robot, &session_id);
    socket.send(Message::Text(info.into())).await?;
    let known = hub.snapshot();
    let mut advertised: HashSet<u32> = known.iter().map(|c| c.id).collect();
    if !known.is_empty() {
        socket
            .send(Message::Text(protocol::advertise(&known).into()))
            .await?;
    }
    // Subscription id → channel id.
    let mut subscriptions: HashMap<u32, u32> = HashMap::new();
    let mut lost: u64 = 0;
    let mut last_lag_report: Option<u64> = None;
    loop {
        tokio::select! {
            incoming = socket.recv() => {
                let text = match incoming {
                    None | Some(Ok(Message::Close(_))) => return Ok(lost),
                    Some(Err(e)) => return Err(e),
                    Some(Ok(Message::Ping(_) | Message::Pong(_))) => continue,
                    Some(Ok(Message::Binary(_))) => {
                        let m = protocol::status(
                            Level::Error,
                            "binary client messages (client publishing, service calls) are not supported",
                        );
                        socket.send(Message::Text(m.into())).await?;
                        continue;
                    }
                    Some(Ok(Message::Text(t))) => t,
                };
                let reply = match protocol::parse_client(text.as_str()) {
                    Ok(ClientOp::Subscribe(pairs)) => {
                        let mut unknown = Vec::new();
                        for (sub, ch) in pairs {
                            if hub.has_channel(ch) {
                                subscriptions.insert(sub, ch);
                            } else {
                                unknown.push(ch);
                            }
                        }
                        (!unknown.is_empty()).then(|| {
                            protocol::status(
                                Level::Error,
                                &format!("no channel {unknown:?}: not subscribed"),
                            )
                        })
                    }
                    Ok(ClientOp::Unsubscribe(ids)) => {
                        for id in ids {
                            subscriptions.remove(&id);
                        }
                        None
                    }
                    Err(e) => Some(protocol::status(Level::Error, &e.to_string())),
                };
                if let Some(m) = reply {
                    socket.send(Message::Text(m.into())).await?;
                }
            }
            event = events.recv() => match event {
                Ok(event) => match event.as_ref() {
                    Event::Advertise(c) => {
                        if advertised.insert(c.id) {
                            let m = protocol::advertise(std::slice::from_ref(c));
                            socket.send(Message::Text(m.into())).await?;
                        }
                    }
                    Event::Message { channel, log_time_ns, payload } => {
                        for (sub, _) in subscriptions.iter().filter(|(_, ch)| *ch == channel) {
                            let frame = protocol::message_data(*sub, *log_time_ns, payload);
                            socket.send(Message::Binary(frame.into())).await?;
                        }
                    }
                },
                Err(RecvError::Lagged(n)) => {
                    lost += n;
                    // What was lost may have been an advertisement.
                    let missed: Vec<_> = hub
                        .snapshot()
                        .into_iter()
                        .filter(|c| advertised.insert(c.id))
                        .collect();
                    if !missed.is_empty() {
                        socket
                            .send(Message::Text(protocol::advertise(&missed).into()))
                            .await?;
                    }
                    let now = taco_proto::now_ns();
                    if last_lag_report.is_none_or(|t| now.saturating_sub(t) >= LAG_REPORT_EVERY_NS) {
                        last_lag_report = Some(now);
                        let m = protocol::status(
                            Level::Warning,
                            &format!("this connection fell behind: {lost} samples lost so far"),
                        );
                        socket.send(Message::Text(m.into())).await?;
                    }
                }
                Err(RecvError::Closed) => return Ok(lost),
            },
        }
    }
}
