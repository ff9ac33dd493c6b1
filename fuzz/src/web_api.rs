//! The dashboard's API through its router, as the oneshot tests drive it: the first byte picks
//! the method (low 3 bits), whether the token is sent (bit 3) and whether the host is loopback
//! (bit 4); then the URI up to a `0` byte, then the body (sent as JSON). Runs against a scratch
//! copy of a recorded dataset, so curation edits land on real sidecars. No request may panic
//! the handlers or be answered 500: bad input is the client's error (4xx).

use std::sync::OnceLock;

use axum::Router;
use axum::body::Body;
use axum::http::{Method, Request, StatusCode, header};
use http_body_util::BodyExt as _;
use tower::ServiceExt as _;

use crate::fixture::scratch;

struct Api {
    runtime: tokio::runtime::Runtime,
    app: Router,
    token: String,
}

fn api() -> &'static Api {
    static API: OnceLock<Api> = OnceLock::new();
    API.get_or_init(|| {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap_or_else(|e| panic!("fuzz fixture: a runtime: {e}"));
        let args = taco_web::WebArgs::local(scratch(), Vec::new(), Vec::new(), 0);
        let (state, _feeds) = runtime
            .block_on(taco_web::node::build(None, &args))
            .unwrap_or_else(|e| panic!("fuzz fixture: the dashboard: {e}"));
        let token = state.auth.token.clone();
        Api {
            runtime,
            app: taco_web::app::router(state),
            token,
        }
    })
}

const METHODS: [Method; 6] = [
    Method::GET,
    Method::POST,
    Method::PATCH,
    Method::PUT,
    Method::DELETE,
    Method::HEAD,
];

/// The input of one request (seeds, tests).
pub fn input(method: &Method, token: bool, uri: &str, body: &[u8]) -> Vec<u8> {
    let m = METHODS.iter().position(|x| x == method).unwrap_or(0) as u8;
    let mut out = vec![m | if token { 8 } else { 0 } | 16];
    out.extend_from_slice(uri.as_bytes());
    out.push(0);
    out.extend_from_slice(body);
    out
}

pub fn run(data: &[u8]) {
    let Some((&flags, rest)) = data.split_first() else {
        return;
    };
    let (uri, body) = crate::split_text(rest);
    let api = api();
    let method = METHODS[usize::from(flags & 7) % METHODS.len()].clone();
    let host = if flags & 16 != 0 {
        "127.0.0.1:8080"
    } else {
        "dashboard.example:8080"
    };
    let mut req = Request::builder()
        .method(method.clone())
        .uri(uri)
        .header(header::HOST, host)
        .header(header::CONTENT_TYPE, "application/json");
    if flags & 8 != 0 {
        req = req.header(header::AUTHORIZATION, format!("Bearer {}", api.token));
    }
    let Ok(req) = req.body(Body::from(body.to_vec())) else {
        return; // not a request http could carry (a bad URI)
    };
    let (status, reply) = api.runtime.block_on(async {
        let resp = match api.app.clone().oneshot(req).await {
            Ok(r) => r,
            Err(never) => match never {},
        };
        let status = resp.status();
        let bytes = resp
            .into_body()
            .collect()
            .await
            .map(|b| b.to_bytes().to_vec())
            .unwrap_or_default();
        (status, bytes)
    });
    assert_ne!(
        status,
        StatusCode::INTERNAL_SERVER_ERROR,
        "{method} {uri}: 500: {}",
        String::from_utf8_lossy(&reply)
    );
}
