//! Experiment reports (`taco experiment`): a `report.md` with its `report.json` and `plots/`,
//! found in the evaluation folders given on the command line or one level below them. A plot
//! is served only when it is one of the PNG files the report's folder lists — a name in a URL
//! never becomes a path by itself.

use std::path::{Path, PathBuf};

use serde::Serialize;
use serde_json::Value;

use crate::error::ApiError;
use crate::runs::Runs;

/// The report's files.
pub const REPORT_MD: &str = "report.md";
pub const REPORT_JSON: &str = "report.json";
pub const PLOTS_DIR: &str = "plots";

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub name: String,
    pub path: String,
    pub markdown: String,
    /// The goal's verdict per preset, from `report.json`.
    pub verdicts: Vec<String>,
    /// PNG file names under `plots/`, served at `/api/reports/<name>/plots/<file>`.
    pub plots: Vec<String>,
}

fn folders(runs: &Runs) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for d in &runs.eval_dirs {
        if d.join(REPORT_MD).is_file() {
            out.push(d.clone());
        }
        let mut subs: Vec<PathBuf> = std::fs::read_dir(d)
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.join(REPORT_MD).is_file())
            .collect();
        subs.sort();
        out.extend(subs);
    }
    out
}

fn name_of(dir: &Path) -> String {
    dir.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "report".into())
}

fn plots(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir.join(PLOTS_DIR))
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.file_name().into_string().ok())
        .filter(|n| n.ends_with(".png") && !n.starts_with('.'))
        .collect();
    v.sort();
    v
}

/// Every report found.
pub fn list(runs: &Runs) -> Vec<Report> {
    folders(runs)
        .into_iter()
        .filter_map(|dir| {
            let markdown = std::fs::read_to_string(dir.join(REPORT_MD)).ok()?;
            let verdicts = std::fs::read(dir.join(REPORT_JSON))
                .ok()
                .and_then(|b| serde_json::from_slice::<Value>(&b).ok())
                .and_then(|j| {
                    j["presets"].as_object().map(|p| {
                        p.values()
                            .filter_map(|v| v["verdict"].as_str().map(str::to_owned))
                            .collect()
                    })
                })
                .unwrap_or_default();
            Some(Report {
                name: name_of(&dir),
                path: dir.join(REPORT_MD).display().to_string(),
                markdown,
                verdicts,
                plots: plots(&dir),
            })
        })
        .collect()
}

/// The bytes of plot `file` of report `name`.
pub fn plot(runs: &Runs, name: &str, file: &str) -> Result<Vec<u8>, ApiError> {
    let dir = folders(runs)
        .into_iter()
        .find(|d| name_of(d) == name)
        .ok_or_else(|| ApiError::NotFound(format!("report {name:?}")))?;
    if !plots(&dir).iter().any(|p| p == file) {
        return Err(ApiError::NotFound(format!(
            "plot {file:?} of report {name:?}"
        )));
    }
    let path = dir.join(PLOTS_DIR).join(file);
    std::fs::read(&path).map_err(|e| ApiError::io("reading", &path, &e))
}
