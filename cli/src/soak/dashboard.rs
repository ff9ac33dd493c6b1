//! The dashboard as a browser on its episode page uses it, every few seconds of the soak:
//! request times and failures.

use std::sync::Mutex;
use std::time::Instant;

use serde_json::Value;

use super::report::WebFigures;

/// Request times and failures of the dashboard polls.
#[derive(Debug, Default)]
pub struct WebTimes {
    ms: Vec<f64>,
    failures: Vec<String>,
    polls: u64,
}

impl WebTimes {
    pub fn figures(&self) -> WebFigures {
        let mut ms = self.ms.clone();
        ms.sort_by(f64::total_cmp);
        let at = |p: f64| {
            ms.get(((ms.len().saturating_sub(1)) as f64 * p).round() as usize)
                .copied()
                .unwrap_or(0.0)
        };
        WebFigures {
            requests: (ms.len() + self.failures.len()) as u64,
            failures: self.failures.len() as u64,
            first_failures: self.failures.iter().take(5).cloned().collect(),
            p50_ms: at(0.5),
            p99_ms: at(0.99),
            max_ms: ms.last().copied().unwrap_or(0.0),
        }
    }
}

/// What a browser on the episode page asks: the list, one episode (a different one each
/// time), a camera frame of it, and the live view.
pub fn poll_dashboard(addr: std::net::SocketAddr, times: &Mutex<WebTimes>) {
    let poll = times.lock().map(|mut t| {
        t.polls += 1;
        t.polls
    });
    let poll = poll.unwrap_or(0);
    let get = |c: &mut crate::http::Client, path: &str| -> Option<Value> {
        let t = Instant::now();
        let r = c.get(path);
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let Ok(mut times) = times.lock() else {
            return None;
        };
        match r {
            Ok(r) if r.status == 200 => {
                times.ms.push(ms);
                Some(r.json().unwrap_or(Value::Null))
            }
            Ok(r) => {
                let body = String::from_utf8_lossy(&r.body)
                    .chars()
                    .take(200)
                    .collect::<String>();
                times
                    .failures
                    .push(format!("GET {path}: HTTP {} {body}", r.status));
                None
            }
            Err(e) => {
                times.failures.push(format!("GET {path}: {e:#}"));
                None
            }
        }
    };
    let mut c = match crate::http::Client::connect(addr) {
        Ok(c) => c,
        Err(e) => {
            if let Ok(mut t) = times.lock() {
                t.failures.push(format!("connecting: {e:#}"));
            }
            return;
        }
    };
    let Some(list) = get(&mut c, "/api/episodes") else {
        return;
    };
    // The one being recorded is listed as incomplete, with no file to open yet.
    let episodes: Vec<Value> = list["episodes"]
        .as_array()
        .into_iter()
        .flatten()
        .filter(|e| e["incomplete"] == false && e["error"].is_null())
        .cloned()
        .collect();
    if !episodes.is_empty() {
        let e = &episodes[(poll as usize) % episodes.len()];
        let (dataset, id) = (
            e["dataset"].as_str().unwrap_or(""),
            e["id"].as_str().unwrap_or(""),
        );
        get(&mut c, &format!("/api/episodes/{dataset}/{id}"));
        get(
            &mut c,
            &format!("/api/episodes/{dataset}/{id}/frame?stream=static/rgb&t_s=1.0"),
        );
    }
    get(&mut c, "/api/live");
}
