//! The WebXR teleop link (web/XR.md): a headset's browser opens `/xr`, streams its controller
//! over a WebSocket, and `taco web` publishes each validated sample as `VrControllerState` on
//! `taco/<robot>/vr/controller` — to `taco teleop`, one more VR bridge.
//!
//! - [`wire`]: the messages, parsed strictly.
//! - [`link`]: one session's rules without a socket (clock offset, rate, order, validation).
//! - [`hub`]: one session per robot, takeovers, the bridge's seq, the figures.
//! - [`socket`]: the WebSocket session itself.

pub mod hub;
pub mod link;
pub mod socket;
pub mod wire;

use std::sync::Arc;

use axum::Json;
use axum::extract::rejection::QueryRejection;
use axum::extract::ws::WebSocketUpgrade;
use axum::extract::{Query, State};
use axum::http::{HeaderMap, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;

pub use hub::XrHub;

use crate::ApiError;
use crate::app::{AppState, token_presented};

pub const XR_HTML: &str = include_str!("../../assets/xr.html");
pub const XR_JS: &str = include_str!("../../assets/xr.js");

/// `GET /xr`: the headset's page. It never carries the token: it asks for it once.
pub async fn page() -> Response {
    (
        [
            (header::CONTENT_TYPE, "text/html; charset=utf-8"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        XR_HTML,
    )
        .into_response()
}

/// `GET /api/xr/auth`: whether this browser holds the token (its cookie) yet.
pub async fn auth(State(st): State<AppState>, headers: HeaderMap) -> Json<serde_json::Value> {
    Json(serde_json::json!({ "authorized": token_presented(&st.auth, &headers) }))
}

/// `GET /api/xr`: every robot ever driven from a headset, with its session and figures.
pub async fn status(State(st): State<AppState>) -> Json<serde_json::Value> {
    Json(serde_json::json!({ "robots": st.xr.snapshot(taco_proto::now_ns()) }))
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WsQuery {
    robot: String,
}

/// `GET /api/xr/ws?robot=R`: the headset's socket. Always needs the token (the page drives
/// a robot), from this server's own origin.
pub async fn ws(
    State(st): State<AppState>,
    headers: HeaderMap,
    q: Result<Query<WsQuery>, QueryRejection>,
    upgrade: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
) -> Response {
    if !token_presented(&st.auth, &headers) {
        return ApiError::Unauthorized.into_response();
    }
    if !socket::same_origin(&headers) {
        return ApiError::Forbidden("the socket is only for this dashboard's own page".into())
            .into_response();
    }
    let Query(q) = match q {
        Ok(q) => q,
        Err(e) => return ApiError::BadRequest(e.body_text()).into_response(),
    };
    if let Err(e) = taco_proto::keys::validate_id("robot", &q.robot) {
        return ApiError::BadRequest(e.to_string()).into_response();
    }
    let upgrade = match upgrade {
        Ok(u) => u,
        Err(e) => return e.into_response(),
    };
    let Some(bus) = st.bus.clone() else {
        return ApiError::Internal("this dashboard has no bus".into()).into_response();
    };
    let deps = socket::SessionDeps {
        bus,
        hub: Arc::clone(&st.xr),
        live: Arc::clone(&st.live),
    };
    socket::upgrade(upgrade, q.robot, deps)
}
