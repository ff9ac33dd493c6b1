//! What the dashboard's tests share: a recorded and derived dataset, and a client that drives
//! the router in process.
#![allow(clippy::unwrap_used, dead_code)]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use axum::Router;
use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use http_body_util::BodyExt as _;
use serde_json::Value;
use taco_dataset::DatasetLayout;
use taco_web::WebArgs;
use tower::ServiceExt as _;

/// A recorded and derived dataset `play` with two episodes, made once per test binary (tests
/// that edit copy it first).
pub fn recorded() -> &'static Path {
    static ROOT: OnceLock<PathBuf> = OnceLock::new();
    ROOT.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap().keep();
        let args = taco_sim::generate::GenerateArgs {
            minutes: 0.45,
            seed: 5,
            out: dir.clone(),
            dataset: "play".into(),
            robot: "r1".into(),
            start_unix_s: Some(1_797_206_400),
            episode_s: vec![8.0, 9.0],
        };
        let report = taco_sim::generate::generate(&args, |_, _| {}).unwrap();
        assert!(
            report.episodes.len() >= 2,
            "{} episodes",
            report.episodes.len()
        );
        let layout = DatasetLayout::new(&dir, "play").unwrap();
        taco_collector::derive::derive_dataset(
            &layout,
            &taco_collector::derive::DeriveConfig::default(),
            |_, _, _| {},
        )
        .unwrap();
        dir
    })
}

pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dst = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &dst);
        } else {
            std::fs::copy(e.path(), dst).unwrap();
        }
    }
}

/// A copy of the recorded dataset that a test may change.
pub fn scratch() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    copy_dir(recorded(), dir.path());
    dir
}

pub struct Api {
    pub app: Router,
    pub token: String,
}

pub async fn api_with(args: WebArgs) -> Api {
    let (state, _feeds) = taco_web::node::build(None, &args).await.unwrap();
    let token = state.auth.token.clone();
    Api {
        app: taco_web::app::router(state),
        token,
    }
}

pub async fn api(root: &Path, runs: Vec<PathBuf>, evals: Vec<PathBuf>) -> Api {
    api_with(WebArgs::local(root.to_owned(), runs, evals, 0)).await
}

pub struct Reply {
    pub status: StatusCode,
    pub headers: axum::http::HeaderMap,
    pub body: Vec<u8>,
}

impl Reply {
    pub fn json(&self) -> Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&self.body)))
    }
}

impl Api {
    pub async fn call(&self, req: Request<Body>) -> Reply {
        let resp = self.app.clone().oneshot(req).await.unwrap();
        let status = resp.status();
        let headers = resp.headers().clone();
        let body = resp
            .into_body()
            .collect()
            .await
            .unwrap()
            .to_bytes()
            .to_vec();
        Reply {
            status,
            headers,
            body,
        }
    }

    pub async fn get(&self, uri: &str) -> Reply {
        self.call(
            Request::get(uri)
                .header(header::HOST, "127.0.0.1:8080")
                .body(Body::empty())
                .unwrap(),
        )
        .await
    }

    pub async fn send(&self, method: &str, uri: &str, body: &Value, token: Option<&str>) -> Reply {
        let mut req = Request::builder()
            .method(method)
            .uri(uri)
            .header(header::HOST, "127.0.0.1:8080")
            .header(header::CONTENT_TYPE, "application/json");
        if let Some(t) = token {
            req = req.header(header::AUTHORIZATION, format!("Bearer {t}"));
        }
        self.call(req.body(Body::from(body.to_string())).unwrap())
            .await
    }

    pub async fn episodes(&self) -> Vec<Value> {
        let r = self.get("/api/episodes").await;
        assert_eq!(r.status, StatusCode::OK);
        r.json()["episodes"].as_array().unwrap().clone()
    }
}

pub fn episode_ids(root: &Path) -> Vec<String> {
    let mut ids: Vec<String> = std::fs::read_dir(root.join("play/raw"))
        .unwrap()
        .filter_map(|e| {
            let n = e.unwrap().file_name().into_string().unwrap();
            n.strip_suffix(".mcap").map(str::to_owned)
        })
        .collect();
    ids.sort();
    ids
}

/// What a browser test needs from `make setup`: Debian's chromium (its path: `$CHROMIUM` or
/// /usr/bin/chromium) and `needs` under the scripts' node_modules. Returns the chromium path
/// and the crate folder.
pub fn browser_setup(needs: &str) -> (String, PathBuf) {
    let chromium = std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    assert!(
        Path::new(&chromium).exists(),
        "{chromium} is missing: `make setup` installs Debian's chromium"
    );
    let here = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    assert!(
        here.join("tests/browser/node_modules").join(needs).exists(),
        "{needs} is missing: `make setup` installs it"
    );
    (chromium, here)
}
