//! The checkpoint format: `<dir>/<id>.safetensors` (the VarStore, PyTorch state-dict names
//! with `.` separators) and `<dir>/<id>.json` (what model it is, at which step, and the
//! resolved config that built it). Weights round-trip bit-exactly; the JSON is enough to
//! rebuild the network before loading them, in the trainer or in the policy server.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tch::nn::VarStore;

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("checkpoint id {0:?} must be non-empty and use only [A-Za-z0-9._-]")]
    BadId(String),
    #[error("writing {path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("reading {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("checkpoint metadata {path} is malformed: {source}")]
    Meta {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("libtorch failed on {path}: {source}")]
    Torch {
        path: PathBuf,
        source: tch::TchError,
    },
}

/// The JSON sidecar of a checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    pub id: String,
    /// `lmp`, `tacorl`, `cql_her`, or `smoke` for the setup check.
    pub model: String,
    /// Optimizer steps taken.
    pub step: u64,
    /// The resolved training config (every field, after presets and overrides).
    pub config: serde_json::Value,
    /// Figures at save time (losses…), free-form.
    #[serde(default)]
    pub metrics: serde_json::Value,
    /// Wall clock when saved, ns since the Unix epoch.
    pub saved_ns: u64,
}

/// A checkpoint on disk.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    pub weights: PathBuf,
    pub meta_path: PathBuf,
    pub meta: CheckpointMeta,
}

fn check_id(id: &str) -> Result<(), CheckpointError> {
    let ok = !id.is_empty()
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
        && !id.starts_with('.');
    if ok {
        Ok(())
    } else {
        Err(CheckpointError::BadId(id.to_owned()))
    }
}

impl Checkpoint {
    /// Writes `vs` and `meta` under `dir`. The JSON is written last and atomically, so a
    /// checkpoint whose JSON exists is complete.
    pub fn save(dir: &Path, vs: &VarStore, meta: CheckpointMeta) -> Result<Self, CheckpointError> {
        check_id(&meta.id)?;
        std::fs::create_dir_all(dir).map_err(|source| CheckpointError::Write {
            path: dir.to_owned(),
            source,
        })?;
        let weights = dir.join(format!("{}.safetensors", meta.id));
        vs.save(&weights).map_err(|source| CheckpointError::Torch {
            path: weights.clone(),
            source,
        })?;
        let meta_path = dir.join(format!("{}.json", meta.id));
        let tmp = dir.join(format!(".{}.json.tmp", meta.id));
        let json = serde_json::to_vec_pretty(&meta).map_err(|source| CheckpointError::Meta {
            path: meta_path.clone(),
            source,
        })?;
        std::fs::write(&tmp, json)
            .and_then(|()| std::fs::rename(&tmp, &meta_path))
            .map_err(|source| CheckpointError::Write {
                path: meta_path.clone(),
                source,
            })?;
        Ok(Self {
            weights,
            meta_path,
            meta,
        })
    }

    /// Reads the JSON sidecar of checkpoint `id` in `dir`.
    pub fn open(dir: &Path, id: &str) -> Result<Self, CheckpointError> {
        check_id(id)?;
        let meta_path = dir.join(format!("{id}.json"));
        let bytes = std::fs::read(&meta_path).map_err(|source| CheckpointError::Read {
            path: meta_path.clone(),
            source,
        })?;
        let meta: CheckpointMeta =
            serde_json::from_slice(&bytes).map_err(|source| CheckpointError::Meta {
                path: meta_path.clone(),
                source,
            })?;
        Ok(Self {
            weights: dir.join(format!("{id}.safetensors")),
            meta_path,
            meta,
        })
    }

    /// Loads the weights into `vs`, which must hold a network built from `meta.config`.
    /// Strict: a missing or misshapen variable is an error.
    pub fn load_into(&self, vs: &mut VarStore) -> Result<(), CheckpointError> {
        vs.load(&self.weights)
            .map_err(|source| CheckpointError::Torch {
                path: self.weights.clone(),
                source,
            })
    }
}
