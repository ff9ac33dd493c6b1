//! Sidecars: `meta/<episode_id>.json`, what people and tools know about an episode beside its
//! immutable MCAP — curation (tags, success, notes, excluded), provenance (operator,
//! calibration, salvage) and the cadence report.
//!
//! Written atomically (a temporary file in the same folder, synced, then renamed over the old
//! one), so a reader or a crash never sees half a sidecar. Unknown fields written by a newer
//! version are kept on rewrite.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::cadence::Cadence;

/// Version of the sidecar format.
pub const SIDECAR_VERSION: u32 = 1;

/// What a salvage recovered from a `.partial` file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SalvageInfo {
    /// Where the original `.partial` was kept (in `trash/`).
    pub original: String,
    pub original_bytes: u64,
    /// Bytes after the last complete record, not recoverable.
    pub lost_tail_bytes: u64,
    pub recovered_messages: u64,
    pub salvaged_ns: u64,
    /// Why reading stopped.
    pub stopped_at: String,
}

/// The sidecar of one episode.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Sidecar {
    pub version: u32,
    pub episode_id: String,
    pub dataset: String,
    pub robot: String,
    #[serde(default)]
    pub operator: Option<String>,
    #[serde(default)]
    pub calibration_id: Option<String>,
    /// Where the data came from: `collector` (live) or `sim-generate`.
    #[serde(default)]
    pub source: String,
    pub start_ns: u64,
    pub end_ns: u64,
    pub duration_s: f64,
    pub messages: u64,
    pub bytes: u64,
    /// True when the episode was salvaged after a crash (its end is missing).
    #[serde(default)]
    pub incomplete: bool,
    #[serde(default)]
    pub salvage: Option<SalvageInfo>,
    /// Messages the recorder dropped, per topic (full queues, a stalled disk).
    #[serde(default)]
    pub dropped: BTreeMap<String, u64>,
    #[serde(default)]
    pub cadence: Option<Cadence>,
    /// Cadence flags and others (`incomplete`), for filtering.
    #[serde(default)]
    pub flags: Vec<String>,
    // Curation, edited by people (the dashboard).
    #[serde(default)]
    pub tags: Vec<String>,
    #[serde(default)]
    pub success: Option<bool>,
    #[serde(default)]
    pub notes: String,
    #[serde(default)]
    pub excluded: bool,
    /// Fields this version does not know, kept as they were.
    #[serde(flatten)]
    pub extra: BTreeMap<String, serde_json::Value>,
}

/// Why a sidecar could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum SidecarError {
    #[error("{op} {path}: {source}")]
    Io {
        op: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not a sidecar: {source}")]
    Corrupt {
        path: PathBuf,
        source: serde_json::Error,
    },
}

impl Sidecar {
    /// The sidecar of a newly written episode of `dataset`, its provenance taken from the
    /// episode's `episode_start` metadata (`operator`, `calibration_id`, `source`, `start_ns`);
    /// curation fields empty.
    pub fn for_episode(
        id: &crate::EpisodeId,
        dataset: &str,
        start_metadata: &BTreeMap<String, String>,
    ) -> Self {
        Self {
            version: SIDECAR_VERSION,
            episode_id: id.to_string(),
            dataset: dataset.to_owned(),
            robot: id.robot().to_owned(),
            operator: start_metadata.get("operator").cloned(),
            calibration_id: start_metadata.get("calibration_id").cloned(),
            source: start_metadata.get("source").cloned().unwrap_or_default(),
            start_ns: start_metadata
                .get("start_ns")
                .and_then(|v| v.parse().ok())
                .unwrap_or(0),
            ..Self::default()
        }
    }

    /// The sidecar of an episode that has none yet (a curation edit before any other): its
    /// identity only.
    pub fn blank(id: &crate::EpisodeId, dataset: &str) -> Self {
        Self {
            version: SIDECAR_VERSION,
            episode_id: id.to_string(),
            dataset: dataset.to_owned(),
            robot: id.robot().to_owned(),
            ..Self::default()
        }
    }

    /// Reads a sidecar; `None` when there is none.
    pub fn read(path: &Path) -> Result<Option<Self>, SidecarError> {
        let bytes = match std::fs::read(path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(source) => {
                return Err(SidecarError::Io {
                    op: "reading",
                    path: path.to_owned(),
                    source,
                });
            }
        };
        serde_json::from_slice(&bytes)
            .map(Some)
            .map_err(|source| SidecarError::Corrupt {
                path: path.to_owned(),
                source,
            })
    }

    /// Writes the sidecar atomically at `path` (folders are created).
    pub fn write(&self, path: &Path) -> Result<(), SidecarError> {
        let mut json = serde_json::to_vec_pretty(self).map_err(|source| SidecarError::Corrupt {
            path: path.to_owned(),
            source,
        })?;
        json.push(b'\n');
        write_atomically(path, &json)
    }
}

/// Why a curation edit was refused (the sidecar is left as it was).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CurationError {
    #[error(transparent)]
    Invalid(#[from] taco_proto::Invalid),
    #[error("at most {0} tags")]
    TooManyTags(usize),
}

/// Applies a curation edit (tags, success, notes, excluded) to a sidecar, after checking every
/// field: on error nothing changes. Tags are trimmed and kept once each, in order. Shared by
/// the dashboard (local datasets) and the dataset service (edits over the bus).
pub fn apply_curation(
    edit: &taco_proto::CurationEdit,
    s: &mut Sidecar,
) -> Result<(), CurationError> {
    use taco_proto::validate::Validate as _;
    edit.validate()?;
    let mut tags: Vec<String> = match &edit.tags {
        Some(t) => t.iter().map(|t| t.trim().to_owned()).collect(),
        None => s.tags.clone(),
    };
    tags.extend(edit.add_tags.iter().map(|t| t.trim().to_owned()));
    let remove: Vec<&str> = edit.remove_tags.iter().map(|t| t.trim()).collect();
    tags.retain(|t| !remove.contains(&t.as_str()));
    let mut seen = std::collections::BTreeSet::new();
    tags.retain(|t| seen.insert(t.clone()));
    if tags.len() > taco_proto::collector::MAX_TAGS {
        return Err(CurationError::TooManyTags(taco_proto::collector::MAX_TAGS));
    }
    s.tags = tags;
    if edit.clear_success {
        s.success = None;
    } else if let Some(v) = edit.success {
        s.success = Some(v);
    }
    if let Some(n) = &edit.notes {
        s.notes.clone_from(n);
    }
    if let Some(x) = edit.excluded {
        s.excluded = x;
    }
    Ok(())
}

/// Writes `bytes` at `path` so that readers and a crash see the old file or the new one,
/// never a mix: a temporary file in the same folder, synced, renamed over, folder synced.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), SidecarError> {
    let io = |op: &'static str, p: &Path| {
        let p = p.to_owned();
        move |source| SidecarError::Io {
            op,
            path: p,
            source,
        }
    };
    let dir = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(io("creating", dir))?;
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
    let result = (|| {
        let mut f = File::create(&tmp).map_err(io("creating", &tmp))?;
        f.write_all(bytes).map_err(io("writing", &tmp))?;
        f.sync_all().map_err(io("syncing", &tmp))?;
        std::fs::rename(&tmp, path).map_err(io("renaming into place", path))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result?;
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_atomically_and_keeps_unknown_fields() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("meta/e.json");
        assert!(Sidecar::read(&path).unwrap().is_none());
        let mut s = Sidecar {
            version: SIDECAR_VERSION,
            episode_id: "20261213T235959Z-r1-0007".into(),
            tags: vec!["drawer".into()],
            ..Sidecar::default()
        };
        s.extra
            .insert("future_field".into(), serde_json::json!({"a": 1}));
        s.write(&path).unwrap();
        let back = Sidecar::read(&path).unwrap().unwrap();
        assert_eq!(back, s);
        // No temporary file is left behind.
        let names: Vec<_> = std::fs::read_dir(path.parent().unwrap())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["e.json"]);
        std::fs::write(&path, b"{oops").unwrap();
        assert!(matches!(
            Sidecar::read(&path),
            Err(SidecarError::Corrupt { .. })
        ));
    }
}
