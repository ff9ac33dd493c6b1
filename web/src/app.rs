//! The HTTP side: the routes of the API (docs/dashboard.md), the embedded front end, and the guard
//! that keeps the dashboard safe by default.
//!
//! Safety: the server always has a token (`--token`, or a random one made at start). On
//! loopback without `--token`, reads are open, the page served to this machine carries the
//! token for its edits, and requests must name a loopback host (a page of another site that
//! rebinds its DNS name to 127.0.0.1 is refused). With `--token` — required for any other
//! address — every API call needs it: `Authorization: Bearer`, or the HttpOnly, SameSite=Strict
//! cookie that `POST /api/login` sets. Every edit also needs a JSON body, which no other site's
//! form can send here without a CORS grant (none is given).

use std::sync::Arc;

use axum::Json;
use axum::Router;
use axum::body::Body;
use axum::extract::rejection::JsonRejection;
use axum::extract::{Path, Query, Request, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::routing::{get, patch, post};
use serde::Deserialize;
use taco_bus::Bus;

use crate::episodes::{BulkRequest, CurationPatch, Episodes, FrameQuery, SeriesQuery};
use crate::error::ApiError;
use crate::live::Live;
use crate::runs::Runs;

const INDEX_HTML: &str = include_str!("../assets/index.html");
/// The front end's entry module: it imports those of `JS_MODULES`.
const APP_JS: &str = include_str!("../assets/app.js");
const APP_CSS: &str = include_str!("../assets/app.css");
/// `(path, text)` of each named file under web/assets/.
macro_rules! js_modules {
    ($($path:literal),* $(,)?) => {
        &[$(($path, include_str!(concat!("../assets/", $path)))),*]
    };
}
/// The front end's ES modules (web/assets/js/), each embedded and served at `/assets/{path}`.
const JS_MODULES: &[(&str, &str)] = js_modules![
    "js/api.js",
    "js/dom.js",
    "js/episode-fields.js",
    "js/episode/cameras.js",
    "js/episode/context.js",
    "js/episode/curation.js",
    "js/episode/events.js",
    "js/episode/header.js",
    "js/episode/player.js",
    "js/episode/series.js",
    "js/format.js",
    "js/login.js",
    "js/markdown.js",
    "js/pages/episode.js",
    "js/pages/episodes.js",
    "js/pages/live.js",
    "js/pages/reports.js",
    "js/pages/training.js",
    "js/plot.js",
    "js/policies.js",
    "js/router.js",
    "js/scope.js",
];

/// The name of the token cookie.
pub const TOKEN_COOKIE: &str = "taco_token";
/// How long the token cookie is kept: 30 days.
pub const COOKIE_MAX_AGE_S: u64 = 30 * 24 * 3600;

/// Who may do what.
#[derive(Debug, Clone)]
pub struct Auth {
    pub token: String,
    /// `--token` was given: reads need it too, and the page never carries it.
    pub required_for_reads: bool,
    /// Bound to loopback: only loopback host names are answered.
    pub loopback: bool,
    /// Served over HTTPS (--tls): the login cookie is `Secure`.
    pub secure: bool,
}

/// Everything the handlers share.
#[derive(Debug, Clone)]
pub struct AppState {
    pub episodes: Arc<Episodes>,
    pub live: Arc<Live>,
    pub runs: Arc<Runs>,
    pub auth: Arc<Auth>,
    /// The bus, for the record buttons and the XR link (none in tests of the data routes).
    pub bus: Option<Bus>,
    /// The headsets' sessions (web/XR.md).
    pub xr: Arc<crate::xr::XrHub>,
}

/// The dashboard's router.
pub fn router(state: AppState) -> Router {
    let api = Router::new()
        .route("/api/info", get(info))
        .route("/api/login", post(login))
        .route("/api/episodes", get(list))
        .route("/api/episodes/{dataset}/{id}", get(detail))
        .route("/api/episodes/{dataset}/{id}/series", get(series))
        .route("/api/episodes/{dataset}/{id}/events", get(events))
        .route("/api/episodes/{dataset}/{id}/frame", get(frame))
        .route("/api/episodes/{dataset}/{id}/raw.mcap", get(raw_file))
        .route("/api/episodes/{dataset}/{id}/curation", patch(curate))
        .route("/api/curation/bulk", post(bulk))
        .route("/api/live", get(live))
        .route("/api/live/{robot}/camera", get(live_camera))
        .route("/api/live/{robot}/record", post(record))
        .route("/api/runs", get(runs))
        .route("/api/runs/{name}/metrics", get(metrics))
        .route("/api/evals", get(evals))
        .route("/api/reports", get(reports))
        .route("/api/reports/{name}/plots/{file}", get(report_plot))
        .route("/api/xr", get(crate::xr::status))
        .route("/api/xr/auth", get(crate::xr::auth))
        .route("/api/xr/ws", get(crate::xr::ws))
        .route("/api/{*rest}", get(no_route).post(no_route).patch(no_route));
    let mut app = Router::new()
        .merge(api)
        .route(
            "/assets/app.js",
            get(|| async { asset("text/javascript", APP_JS) }),
        )
        .route(
            "/assets/app.css",
            get(|| async { asset("text/css", APP_CSS) }),
        )
        .route(
            "/assets/xr.js",
            get(|| async { asset("text/javascript", crate::xr::XR_JS) }),
        );
    for &(path, body) in JS_MODULES {
        app = app.route(
            &format!("/assets/{path}"),
            get(move || async move { asset("text/javascript", body) }),
        );
    }
    app.route("/xr", get(crate::xr::page))
        .fallback(page)
        .layer(axum::middleware::from_fn_with_state(state.clone(), guard))
        .with_state(state)
}

fn asset(content_type: &'static str, body: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, content_type),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
        .into_response()
}

pub(crate) fn equal_time(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The token of an `Authorization: Bearer` header.
pub(crate) fn bearer(headers: &HeaderMap) -> Option<String> {
    let v = headers.get(header::AUTHORIZATION)?.to_str().ok()?;
    v.strip_prefix("Bearer ").map(|t| t.trim().to_owned())
}

/// The token a request carries, from its Authorization header or its cookie.
fn presented(headers: &HeaderMap) -> Option<String> {
    if let Some(t) = bearer(headers) {
        return Some(t);
    }
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .find_map(|kv| {
            let (k, v) = kv.trim().split_once('=')?;
            (k == TOKEN_COOKIE).then(|| v.to_owned())
        })
}

/// Whether a request carries the dashboard's token.
pub(crate) fn token_presented(auth: &Auth, headers: &HeaderMap) -> bool {
    presented(headers).is_some_and(|t| equal_time(t.as_bytes(), auth.token.as_bytes()))
}

pub(crate) fn loopback_host(headers: &HeaderMap) -> bool {
    let Some(host) = headers.get(header::HOST).and_then(|h| h.to_str().ok()) else {
        // HTTP/1.0 without Host: only a local tool does that.
        return true;
    };
    let name = if let Some(rest) = host.strip_prefix('[') {
        rest.split(']').next().unwrap_or("")
    } else {
        host.split(':').next().unwrap_or("")
    };
    matches!(name, "127.0.0.1" | "localhost" | "::1")
}

async fn guard(State(st): State<AppState>, req: Request, next: Next) -> Response {
    let auth = &st.auth;
    if auth.loopback && !loopback_host(req.headers()) {
        return ApiError::Forbidden(
            "this dashboard answers only to 127.0.0.1 / localhost (bind another address with \
             --listen and --token)"
                .into(),
        )
        .into_response();
    }
    let path = req.uri().path();
    // Login, and the headset page's question whether it holds the token yet, need none.
    if path.starts_with("/api/") && path != "/api/login" && path != "/api/xr/auth" {
        let mutation = !matches!(*req.method(), Method::GET | Method::HEAD);
        if (mutation || auth.required_for_reads) && !token_presented(auth, req.headers()) {
            return ApiError::Unauthorized.into_response();
        }
        if mutation {
            let json = req
                .headers()
                .get(header::CONTENT_TYPE)
                .and_then(|v| v.to_str().ok())
                .is_some_and(|v| v.starts_with("application/json"));
            if !json {
                return ApiError::BadRequest("send the body as application/json".into())
                    .into_response();
            }
        }
    }
    next.run(req).await
}

/// Runs `f` on the episodes off the async runtime and answers its value as JSON.
async fn episodes_json<T: serde::Serialize + Send + 'static>(
    st: &AppState,
    f: impl FnOnce(&Arc<Episodes>) -> Result<T, ApiError> + Send + 'static,
) -> Result<Response, ApiError> {
    let e = Arc::clone(&st.episodes);
    Ok(Json(blocking(move || f(&e)).await?).into_response())
}

/// Runs blocking dataset work off the async runtime.
async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| ApiError::Internal(format!("the request's worker failed: {e}")))?
}

fn body<T>(b: Result<Json<T>, JsonRejection>) -> Result<T, ApiError> {
    b.map(|Json(v)| v)
        .map_err(|e| ApiError::BadRequest(e.body_text()))
}

async fn page(State(st): State<AppState>, method: Method) -> Response {
    if method != Method::GET && method != Method::HEAD {
        return StatusCode::METHOD_NOT_ALLOWED.into_response();
    }
    let token = if st.auth.required_for_reads {
        String::new()
    } else {
        st.auth.token.clone()
    };
    (
        [
            (header::CONTENT_TYPE, "text/html; charset=utf-8"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        INDEX_HTML.replace("{{TOKEN}}", &token),
    )
        .into_response()
}

async fn no_route() -> ApiError {
    ApiError::NotFound("no such API route".into())
}

async fn info(State(st): State<AppState>) -> Result<Json<serde_json::Value>, ApiError> {
    let episodes = Arc::clone(&st.episodes);
    let datasets = blocking(move || Ok(episodes.store().datasets())).await?;
    Ok(Json(serde_json::json!({
        "version": env!("CARGO_PKG_VERSION"),
        "remote": st.episodes.store().is_remote(),
        // Edits go to the sidecar where the dataset lives, here or through its service.
        "read_only": false,
        "datasets": datasets,
        "token_required": st.auth.required_for_reads,
    })))
}

#[derive(Debug, Deserialize)]
struct Login {
    token: String,
}

async fn login(
    State(st): State<AppState>,
    b: Result<Json<Login>, JsonRejection>,
) -> Result<Response, ApiError> {
    let login = body(b)?;
    if !equal_time(login.token.as_bytes(), st.auth.token.as_bytes()) {
        return Err(ApiError::Unauthorized);
    }
    // Kept 30 days, so a headset asks for the token once.
    let secure = if st.auth.secure { "; Secure" } else { "" };
    let cookie = format!(
        "{TOKEN_COOKIE}={}; HttpOnly; SameSite=Strict; Path=/; Max-Age={COOKIE_MAX_AGE_S}{secure}",
        st.auth.token
    );
    let mut resp = StatusCode::NO_CONTENT.into_response();
    resp.headers_mut().insert(
        header::SET_COOKIE,
        HeaderValue::from_str(&cookie).map_err(|e| ApiError::Internal(e.to_string()))?,
    );
    Ok(resp)
}

async fn list(State(st): State<AppState>) -> Result<Response, ApiError> {
    episodes_json(&st, move |e| e.list()).await
}

async fn detail(
    State(st): State<AppState>,
    Path((dataset, id)): Path<(String, String)>,
) -> Result<Response, ApiError> {
    episodes_json(&st, move |e| e.detail(&dataset, &id)).await
}

async fn events(
    State(st): State<AppState>,
    Path((dataset, id)): Path<(String, String)>,
) -> Result<Response, ApiError> {
    episodes_json(&st, move |e| e.events(&dataset, &id)).await
}

async fn series(
    State(st): State<AppState>,
    Path((dataset, id)): Path<(String, String)>,
    q: Result<Query<SeriesQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Response, ApiError> {
    let Query(q) = q.map_err(|e| ApiError::BadRequest(e.body_text()))?;
    episodes_json(&st, move |e| e.series(&dataset, &id, &q)).await
}

async fn frame(
    State(st): State<AppState>,
    Path((dataset, id)): Path<(String, String)>,
    q: Result<Query<FrameQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Response, ApiError> {
    let Query(q) = q.map_err(|e| ApiError::BadRequest(e.body_text()))?;
    let e = Arc::clone(&st.episodes);
    let f = blocking(move || e.frame(&dataset, &id, &q)).await?;
    let mut resp = (
        [
            (header::CONTENT_TYPE, "image/jpeg"),
            (header::CACHE_CONTROL, "private, max-age=60"),
        ],
        Body::from(f.jpeg),
    )
        .into_response();
    if let Ok(v) = HeaderValue::from_str(&format!("{:.6}", f.t_s)) {
        resp.headers_mut().insert("x-frame-t-s", v);
    }
    Ok(resp)
}

async fn raw_file(
    State(st): State<AppState>,
    Path((dataset, id)): Path<(String, String)>,
) -> Result<Response, ApiError> {
    let e = Arc::clone(&st.episodes);
    let raw = blocking(move || e.raw_file(&dataset, &id)).await?;
    let disposition = format!("attachment; filename=\"{}\"", raw.name);
    let bytes = raw.bytes;
    let mut resp = Body::from_stream(raw.pieces()).into_response();
    let headers = resp.headers_mut();
    headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/octet-stream"),
    );
    headers.insert(header::CONTENT_LENGTH, HeaderValue::from(bytes));
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    if let Ok(v) = HeaderValue::from_str(&disposition) {
        headers.insert(header::CONTENT_DISPOSITION, v);
    }
    Ok(resp)
}

async fn curate(
    State(st): State<AppState>,
    Path((dataset, id)): Path<(String, String)>,
    b: Result<Json<CurationPatch>, JsonRejection>,
) -> Result<Response, ApiError> {
    let patch = body(b)?;
    episodes_json(&st, move |e| e.curate(&dataset, &id, &patch)).await
}

async fn bulk(
    State(st): State<AppState>,
    b: Result<Json<serde_json::Value>, JsonRejection>,
) -> Result<Response, ApiError> {
    let req = BulkRequest::from_json(body(b)?)?;
    episodes_json(&st, move |e| e.bulk(&req)).await
}

async fn live(State(st): State<AppState>) -> Response {
    Json(st.live.snapshot(taco_proto::now_ns())).into_response()
}

#[derive(Debug, Deserialize)]
struct CameraQuery {
    stream: String,
}

async fn live_camera(
    State(st): State<AppState>,
    Path(robot): Path<String>,
    q: Result<Query<CameraQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Response, ApiError> {
    let Query(q) = q.map_err(|e| ApiError::BadRequest(e.body_text()))?;
    let f = st
        .live
        .frame(&robot, &q.stream)
        .ok_or_else(|| ApiError::NotFound(format!("no frame of {robot}'s {} yet", q.stream)))?;
    let jpeg = blocking(move || {
        let range = crate::frames::depth_range_of(&f.encoding, &f.data).unwrap_or_default();
        crate::frames::to_jpeg(&f.encoding, &f.data, range)
    })
    .await?;
    Ok((
        [
            (header::CONTENT_TYPE, "image/jpeg"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        Body::from(jpeg),
    )
        .into_response())
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Record {
    action: String,
}

async fn record(
    State(st): State<AppState>,
    Path(robot): Path<String>,
    b: Result<Json<Record>, JsonRejection>,
) -> Result<Response, ApiError> {
    let r = body(b)?;
    let start = match r.action.as_str() {
        "start" => true,
        "stop" => false,
        other => {
            return Err(ApiError::BadRequest(format!(
                "action {other:?} is not start or stop"
            )));
        }
    };
    let bus = st
        .bus
        .as_ref()
        .ok_or_else(|| ApiError::Internal("this dashboard has no bus".into()))?;
    let keys = bus
        .keys()
        .for_robot(&robot)
        .map_err(|e| ApiError::BadRequest(e.to_string()))?;
    let event = st.live.record_event(&robot, start, taco_proto::now_ns())?;
    bus.put(&keys.teleop_event(), &event)
        .await
        .map_err(|e| ApiError::Internal(format!("sending the record event: {e}")))?;
    tracing::info!(robot, kind = ?event.kind, "record event sent");
    Ok(Json(serde_json::json!({ "sent": true, "seq": event.seq })).into_response())
}

async fn runs(State(st): State<AppState>) -> Result<Response, ApiError> {
    let r = Arc::clone(&st.runs);
    Ok(Json(blocking(move || Ok(serde_json::json!({ "runs": r.list() }))).await?).into_response())
}

#[derive(Debug, Deserialize)]
struct MetricsQuery {
    max_points: Option<usize>,
}

async fn metrics(
    State(st): State<AppState>,
    Path(name): Path<String>,
    q: Result<Query<MetricsQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Response, ApiError> {
    let Query(q) = q.map_err(|e| ApiError::BadRequest(e.body_text()))?;
    let r = Arc::clone(&st.runs);
    let m = blocking(move || r.metrics(&name, q.max_points.unwrap_or(2000))).await?;
    Ok(Json(m).into_response())
}

async fn evals(State(st): State<AppState>) -> Result<Response, ApiError> {
    let r = Arc::clone(&st.runs);
    Ok(
        Json(blocking(move || Ok(serde_json::json!({ "evals": r.evals() }))).await?)
            .into_response(),
    )
}

async fn reports(State(st): State<AppState>) -> Result<Response, ApiError> {
    let r = Arc::clone(&st.runs);
    let list = blocking(move || Ok(crate::reports::list(&r))).await?;
    Ok(Json(serde_json::json!({ "reports": list })).into_response())
}

async fn report_plot(
    State(st): State<AppState>,
    Path((name, file)): Path<(String, String)>,
) -> Result<Response, ApiError> {
    let r = Arc::clone(&st.runs);
    let png = blocking(move || crate::reports::plot(&r, &name, &file)).await?;
    Ok((
        [
            (header::CONTENT_TYPE, "image/png"),
            (header::CACHE_CONTROL, "private, max-age=60"),
        ],
        Body::from(png),
    )
        .into_response())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_come_from_the_header_or_the_cookie() {
        let mut h = HeaderMap::new();
        assert_eq!(presented(&h), None);
        h.insert(
            header::COOKIE,
            HeaderValue::from_static("a=b; taco_token=xyz"),
        );
        assert_eq!(presented(&h).as_deref(), Some("xyz"));
        h.insert(
            header::AUTHORIZATION,
            HeaderValue::from_static("Bearer abc"),
        );
        assert_eq!(presented(&h).as_deref(), Some("abc"));
        assert!(
            equal_time(b"abc", b"abc") && !equal_time(b"abc", b"abd") && !equal_time(b"a", b"ab")
        );
    }

    #[test]
    fn only_loopback_names_pass_the_host_check() {
        let host = |v: &'static str| {
            let mut h = HeaderMap::new();
            h.insert(header::HOST, HeaderValue::from_static(v));
            loopback_host(&h)
        };
        assert!(host("127.0.0.1:8080") && host("localhost:8080") && host("[::1]:8080"));
        assert!(!host("evil.example:8080") && !host("127.0.0.1.evil.example"));
    }
}
