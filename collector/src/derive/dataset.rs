//! A dataset derived incrementally: which raw episodes are new, changed or excluded, jobs in
//! parallel, and `stats.json` rewritten from every derived file.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Mutex, PoisonError};
use std::time::{Instant, UNIX_EPOCH};

use crate::checksum::sha256_file;
use taco_dataset::derived::{
    self, AlignmentStats, DERIVED_RECORD, DerivedEntry, DerivedStats, FieldStats, STATS_FILE,
    STATS_VERSION,
};
use taco_dataset::{DatasetLayout, EpisodeId, Sidecar};

use super::episode::{EpisodeDerived, derive_episode};
use super::{DeriveConfig, DeriveError, io_err};

pub(super) fn mtime_ns(path: &Path) -> Result<u64, DeriveError> {
    let meta = std::fs::metadata(path).map_err(io_err("reading the metadata of", path))?;
    Ok(meta
        .modified()
        .ok()
        .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_nanos() as u64))
}

/// What happened to one episode in a dataset run.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    Derived(EpisodeDerived),
    Unchanged,
    Excluded,
    Failed(String),
}

/// A dataset run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DeriveReport {
    pub outcomes: BTreeMap<String, Outcome>,
    /// Derived files removed (their episode was excluded or is gone).
    pub removed: Vec<String>,
    pub stats: DerivedStats,
    pub raw_bytes_read: u64,
    pub wall_s: f64,
}

impl DeriveReport {
    pub fn count(&self, f: impl Fn(&Outcome) -> bool) -> usize {
        self.outcomes.values().filter(|o| f(o)).count()
    }
}

/// Finished raw episodes of a dataset, by id.
pub(super) fn raw_episodes(layout: &DatasetLayout) -> Vec<EpisodeId> {
    let mut ids: Vec<EpisodeId> = std::fs::read_dir(layout.raw_dir())
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            name.strip_suffix(".mcap")?.parse().ok()
        })
        .collect();
    ids.sort();
    ids
}

/// Derives every new or changed episode of `layout` at `config.rate_hz`, skips excluded ones,
/// and rewrites `stats.json`. Episodes are derived in parallel on [`DeriveConfig::jobs`]
/// threads; `progress(done, total, episode)` as each finishes. One bad episode is reported in
/// its outcome and does not stop the others.
pub fn derive_dataset(
    layout: &DatasetLayout,
    config: &DeriveConfig,
    mut progress: impl FnMut(usize, usize, &str),
) -> Result<DeriveReport, DeriveError> {
    config.validate()?;
    let wall = Instant::now();
    let dir = layout.derived_dir(config.rate_hz);
    let stats_path = dir.join(STATS_FILE);
    let params = config.params();
    let previous = match DerivedStats::read(&stats_path) {
        Ok(Some(s)) if s.params == params && !config.force => s.episodes,
        Ok(_) => BTreeMap::new(),
        // An unreadable record only costs a full derivation.
        Err(e) => {
            tracing::warn!(error = %e, "stats.json unreadable: deriving everything");
            BTreeMap::new()
        }
    };
    let ids = raw_episodes(layout);
    let mut report = DeriveReport::default();
    let mut entries: BTreeMap<String, DerivedEntry> = BTreeMap::new();
    // What each episode needs, decided here; the derivations themselves run on workers.
    let mut todo: Vec<&EpisodeId> = Vec::new();
    for id in &ids {
        let key = id.to_string();
        let raw = layout.raw(id);
        let out = layout.derived(config.rate_hz, id);
        let excluded = match Sidecar::read(&layout.sidecar(id)) {
            Ok(s) => s.is_some_and(|s| s.excluded),
            Err(e) => {
                report.outcomes.insert(key, Outcome::Failed(e.to_string()));
                continue;
            }
        };
        if excluded {
            if out.exists() {
                std::fs::remove_file(&out).map_err(io_err("removing", &out))?;
                report.removed.push(key.clone());
            }
            report.outcomes.insert(key, Outcome::Excluded);
            continue;
        }
        if let Some(prev) = previous.get(&key)
            && out.exists()
            && unchanged(&raw, prev)
        {
            entries.insert(key.clone(), prev.clone());
            report.outcomes.insert(key, Outcome::Unchanged);
            continue;
        }
        todo.push(id);
    }
    let total = todo.len();
    progress(0, total, "");
    let jobs = config.jobs().min(total.max(1));
    let queue = Mutex::new(todo.into_iter());
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            let tx = tx.clone();
            let queue = &queue;
            scope.spawn(move || {
                loop {
                    let next = queue.lock().unwrap_or_else(PoisonError::into_inner).next();
                    let Some(id) = next else { break };
                    let out = layout.derived(config.rate_hz, id);
                    let result = derive_episode(&layout.raw(id), id, &out, config);
                    if tx.send((id.to_string(), result)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        for (done, (key, result)) in rx.iter().enumerate() {
            progress(done + 1, total, &key);
            match result {
                Ok(d) => {
                    report.raw_bytes_read += 2 * d.entry.source_bytes;
                    tracing::info!(episode = %key, steps = d.entry.steps, "derived");
                    entries.insert(key.clone(), d.entry.clone());
                    report.outcomes.insert(key, Outcome::Derived(d));
                }
                Err(e) => {
                    tracing::error!(episode = %key, error = %e, "derivation failed");
                    report.outcomes.insert(key, Outcome::Failed(e.to_string()));
                }
            }
        }
    });
    // Derived files whose raw episode is gone (discarded to trash) go too.
    for name in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
        let Ok(name) = name.file_name().into_string() else {
            continue;
        };
        if let Some(stem) = name.strip_suffix(".mcap")
            && !report.outcomes.contains_key(stem)
        {
            let path = dir.join(&name);
            std::fs::remove_file(&path).map_err(io_err("removing", &path))?;
            report.removed.push(stem.to_owned());
        }
    }
    report.stats = dataset_stats(layout, config, params, entries)?;
    if !report.stats.episodes.is_empty() || stats_path.exists() {
        report.stats.write(&stats_path)?;
    }
    report.wall_s = wall.elapsed().as_secs_f64();
    Ok(report)
}

/// Whether the raw file is still the one `prev` was derived from: same size and mtime, or
/// (when only the mtime changed, e.g. after a copy) the same SHA-256.
pub(super) fn unchanged(raw: &Path, prev: &DerivedEntry) -> bool {
    let Ok(meta) = std::fs::metadata(raw) else {
        return false;
    };
    if meta.len() != prev.source_bytes {
        return false;
    }
    if mtime_ns(raw).is_ok_and(|m| m == prev.source_mtime_ns) {
        return true;
    }
    sha256_file(raw).is_ok_and(|h| h == prev.source_sha256)
}

/// Statistics over every derived episode, read back from the files (so they describe what is
/// on disk, whichever run derived it).
pub(super) fn dataset_stats(
    layout: &DatasetLayout,
    config: &DeriveConfig,
    params: serde_json::Value,
    entries: BTreeMap<String, DerivedEntry>,
) -> Result<DerivedStats, DeriveError> {
    const FIELDS: [&str; 5] = [
        "robot_obs",
        "scene_obs",
        "actions",
        "rel_actions_world",
        "rel_actions_gripper",
    ];
    let mut columns: BTreeMap<&str, Vec<Vec<f64>>> = BTreeMap::new();
    let mut alignment: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut scene_obs_fields = Vec::new();
    let mut steps_total = 0;
    for id in entries.keys() {
        let Ok(id) = id.parse::<EpisodeId>() else {
            continue;
        };
        let path = layout.derived(config.rate_hz, &id);
        for step in derived::read_steps(&path)? {
            steps_total += 1;
            let values: [&[f64]; 5] = [
                &step.robot_obs,
                &step.scene_obs,
                &step.actions,
                &step.rel_actions_world,
                &step.rel_actions_gripper,
            ];
            for (field, v) in FIELDS.iter().zip(values) {
                let cols = columns.entry(field).or_default();
                if cols.is_empty() {
                    cols.resize(v.len(), Vec::new());
                }
                if cols.len() == v.len() {
                    for (c, x) in cols.iter_mut().zip(v) {
                        c.push(*x);
                    }
                }
            }
            for (stream, ms) in step.camera_alignment_ms {
                alignment.entry(stream).or_default().push(ms);
            }
        }
        if scene_obs_fields.is_empty() {
            scene_obs_fields = scene_fields_of(&path);
        }
    }
    let mut clip_counts: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for e in entries.values() {
        for (field, v) in [
            ("rel_actions_world", &e.clipped_world),
            ("rel_actions_gripper", &e.clipped_gripper),
        ] {
            let total = clip_counts.entry(field.to_owned()).or_insert(vec![0; 6]);
            for (t, c) in total.iter_mut().zip(v) {
                *t += c;
            }
        }
    }
    Ok(DerivedStats {
        version: STATS_VERSION,
        dataset: layout.name().to_owned(),
        rate_hz: config.rate_hz,
        params,
        episodes: entries,
        steps: steps_total,
        fields: columns
            .into_iter()
            .filter(|(_, c)| !c.is_empty())
            .map(|(k, mut c)| (k.to_owned(), FieldStats::from_columns(&mut c)))
            .collect(),
        clip_counts,
        scene_obs_fields,
        camera_alignment: alignment
            .into_iter()
            .map(|(k, mut v)| {
                v.sort_by(f64::total_cmp);
                let s = AlignmentStats {
                    p50_ms: derived::quantile_sorted(&v, 0.5),
                    p95_ms: derived::quantile_sorted(&v, 0.95),
                    max_ms: v.last().copied().unwrap_or(0.0),
                };
                (k, s)
            })
            .collect(),
    })
}

/// The `scene_obs_fields` of a derived file's `derived` record.
pub(super) fn scene_fields_of(path: &Path) -> Vec<String> {
    taco_dataset::reader::metadata_records(path)
        .ok()
        .and_then(|r| serde_json::from_str(r.get(DERIVED_RECORD)?.get("scene_obs_fields")?).ok())
        .unwrap_or_default()
}
