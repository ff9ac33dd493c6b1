//! Training runs and evaluation results, read from the folders the trainer and `taco eval`
//! write: `<run>/metrics.jsonl` (one JSON row per logged step), `<run>/checkpoints/<id>.json`
//! and `latest`, and `eval.json` / `eval.md`. Runs and evaluations are found under the folders
//! given on the command line; a name in a URL is only ever matched against what was found.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde_json::Value;

use crate::error::ApiError;

/// The metrics file of a run.
pub const METRICS_FILE: &str = "metrics.jsonl";

#[derive(Debug, Clone, Serialize)]
pub struct Checkpoint {
    pub id: String,
    pub step: Option<u64>,
    pub bytes: u64,
    pub latest: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    pub name: String,
    pub dir: String,
    pub algorithm: Option<String>,
    pub last_step: Option<u64>,
    /// The numeric fields of the last `train` row.
    pub last: BTreeMap<String, f64>,
    pub checkpoints: Vec<Checkpoint>,
    /// Lines of the metrics file that are not JSON objects (a run killed mid-write).
    pub bad_lines: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct Metrics {
    pub name: String,
    pub keys: Vec<String>,
    pub splits: Vec<String>,
    pub rows: Vec<BTreeMap<String, Value>>,
}

#[derive(Debug, Clone, Serialize)]
pub struct EvalResult {
    pub name: String,
    pub path: String,
    pub json: Value,
    pub markdown: Option<String>,
}

/// Fields of a metrics row that are not curves.
const NOT_CURVES: [&str; 4] = ["step", "time_ns", "epoch", "split"];

/// The run and evaluation folders of a dashboard.
#[derive(Debug, Clone, Default)]
pub struct Runs {
    pub run_dirs: Vec<PathBuf>,
    pub eval_dirs: Vec<PathBuf>,
}

fn subdirs(dir: &Path) -> Vec<PathBuf> {
    let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
        .map(|e| e.path())
        .collect();
    out.sort();
    out
}

fn name_of(dir: &Path) -> String {
    dir.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| dir.display().to_string())
}

/// Parsed rows of a metrics file and the count of lines that are not rows.
fn read_rows(path: &Path) -> Result<(Vec<BTreeMap<String, Value>>, usize), ApiError> {
    let text = std::fs::read_to_string(path).map_err(|e| ApiError::io("reading", path, &e))?;
    let mut rows = Vec::new();
    let mut bad = 0;
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        match serde_json::from_str::<BTreeMap<String, Value>>(line) {
            Ok(r) => rows.push(r),
            Err(_) => bad += 1,
        }
    }
    Ok((rows, bad))
}

impl Runs {
    /// Every run: a given folder with a metrics file, or its subfolders that have one.
    fn dirs(&self) -> Vec<PathBuf> {
        let mut out = Vec::new();
        for d in &self.run_dirs {
            if d.join(METRICS_FILE).is_file() {
                out.push(d.clone());
            } else {
                out.extend(
                    subdirs(d)
                        .into_iter()
                        .filter(|s| s.join(METRICS_FILE).is_file()),
                );
            }
        }
        out
    }

    fn find(&self, name: &str) -> Result<PathBuf, ApiError> {
        self.dirs()
            .into_iter()
            .find(|d| name_of(d) == name)
            .ok_or_else(|| ApiError::NotFound(format!("run {name:?}")))
    }

    pub fn list(&self) -> Vec<RunSummary> {
        self.dirs().iter().map(|d| summarize(d)).collect()
    }

    /// A run's rows, at most `max_points` per split (evenly strided, the last row kept).
    pub fn metrics(&self, name: &str, max_points: usize) -> Result<Metrics, ApiError> {
        let dir = self.find(name)?;
        let (rows, _) = read_rows(&dir.join(METRICS_FILE))?;
        let mut keys = BTreeSet::new();
        let mut by_split: BTreeMap<String, Vec<BTreeMap<String, Value>>> = BTreeMap::new();
        for r in rows {
            for (k, v) in &r {
                if v.is_number() && !NOT_CURVES.contains(&k.as_str()) {
                    keys.insert(k.clone());
                }
            }
            let split = r
                .get("split")
                .and_then(Value::as_str)
                .unwrap_or("train")
                .to_owned();
            by_split.entry(split).or_default().push(r);
        }
        let max_points = max_points.clamp(2, 100_000);
        let mut out = Vec::new();
        for rows in by_split.values() {
            let stride = rows.len().div_ceil(max_points).max(1);
            for (i, r) in rows.iter().enumerate() {
                if i % stride == 0 || i + 1 == rows.len() {
                    out.push(r.clone());
                }
            }
        }
        Ok(Metrics {
            name: name.to_owned(),
            keys: keys.into_iter().collect(),
            splits: by_split.into_keys().collect(),
            rows: out,
        })
    }

    /// Every `eval.json` in the evaluation folders (or one level below them).
    pub fn evals(&self) -> Vec<EvalResult> {
        let mut files = Vec::new();
        for d in &self.eval_dirs {
            if d.join("eval.json").is_file() {
                files.push(d.join("eval.json"));
            }
            for s in subdirs(d) {
                if s.join("eval.json").is_file() {
                    files.push(s.join("eval.json"));
                }
            }
        }
        files
            .into_iter()
            .filter_map(|f| {
                let json = std::fs::read(&f)
                    .ok()
                    .and_then(|b| serde_json::from_slice(&b).ok())?;
                let dir = f.parent()?.to_owned();
                Some(EvalResult {
                    name: name_of(&dir),
                    path: f.display().to_string(),
                    json,
                    markdown: std::fs::read_to_string(dir.join("eval.md")).ok(),
                })
            })
            .collect()
    }
}

fn summarize(dir: &Path) -> RunSummary {
    let (rows, bad_lines) = read_rows(&dir.join(METRICS_FILE)).unwrap_or_default();
    let last_train = rows
        .iter()
        .rev()
        .find(|r| r.get("split").and_then(Value::as_str).unwrap_or("train") == "train");
    let last = last_train
        .map(|r| {
            r.iter()
                .filter(|(k, _)| !NOT_CURVES.contains(&k.as_str()))
                .filter_map(|(k, v)| Some((k.clone(), v.as_f64()?)))
                .collect()
        })
        .unwrap_or_default();
    let ckpt_dir = dir.join("checkpoints");
    let latest = std::fs::read_to_string(ckpt_dir.join("latest"))
        .map(|s| s.trim().to_owned())
        .unwrap_or_default();
    let mut checkpoints: Vec<Checkpoint> = std::fs::read_dir(&ckpt_dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let id = name.strip_suffix(".json")?.to_owned();
            let weights = ckpt_dir.join(format!("{id}.safetensors"));
            let step = std::fs::read(e.path())
                .ok()
                .and_then(|b| serde_json::from_slice::<Value>(&b).ok())
                .and_then(|v| v.get("step").and_then(Value::as_u64));
            Some(Checkpoint {
                latest: id == latest,
                bytes: std::fs::metadata(&weights).map_or(0, |m| m.len()),
                id,
                step,
            })
        })
        .collect();
    checkpoints.sort_by_key(|c| (c.step, c.id.clone()));
    RunSummary {
        name: name_of(dir),
        dir: dir.display().to_string(),
        algorithm: rows.iter().find_map(|r| {
            r.get("algorithm")
                .and_then(Value::as_str)
                .map(str::to_owned)
        }),
        last_step: rows.iter().filter_map(|r| r.get("step")?.as_u64()).max(),
        last,
        checkpoints,
        bad_lines,
    }
}
