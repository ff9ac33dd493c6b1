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
    /// The dataset it was trained on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dataset: Option<DatasetRef>,
    /// What the network consumes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observation: Option<ObservationSpec>,
    /// What it produces.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action: Option<ActionSpecMeta>,
    /// For TACO-RL: the LMP checkpoint it started from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_from: Option<String>,
    /// How it was chosen, when checkpoint selection picked it (see [`crate::select`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub selection: Option<serde_json::Value>,
}

/// The dataset of a checkpoint: its name, the SHA-256 of its `stats.json` (which pins every
/// derived episode by hash) and the derivation parameters (rate, action scaling, resizing).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetRef {
    pub name: String,
    pub stats_sha256: String,
    pub rate_hz: u32,
    pub episodes: usize,
    pub frames: usize,
    pub derive_params: serde_json::Value,
}

/// One input of the network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModalitySpec {
    pub name: String,
    /// `rgb`, `depth` or `state`.
    pub kind: String,
    /// Camera name for images (`static`, `gripper`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<String>,
    #[serde(default)]
    pub height: u32,
    #[serde(default)]
    pub width: u32,
    /// Width of a state modality.
    #[serde(default)]
    pub dim: i64,
    /// Normalisation of a state modality: `(x − mean) / std`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub mean: Vec<f64>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub std: Vec<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObservationSpec {
    pub modalities: Vec<ModalitySpec>,
    /// Images: `x / 255 · 2 − 1` (rgb), depth clipped to `[near, far]` m and scaled to [−1, 1].
    pub depth_near_m: f64,
    pub depth_far_m: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActionSpecMeta {
    /// 7: six relative pose dimensions in [−1, 1], then the gripper ±1.
    pub dim: u32,
    /// `world` or `gripper` (TCP) frame of the relative actions.
    pub frame: String,
    pub rate_hz: u32,
    pub pos_scale_m: f64,
    pub rot_scale_rad: f64,
    /// Steps between re-plans of the latent plan (LMP, TACO-RL).
    pub plan_duration_steps: u32,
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
    /// The optimizer-state file beside the weights.
    pub fn optim_path(&self) -> PathBuf {
        self.weights.with_extension("optim.safetensors")
    }

    /// Writes `vs` and `meta` under `dir`. The JSON is written last and atomically, so a
    /// checkpoint whose JSON exists is complete.
    pub fn save(dir: &Path, vs: &VarStore, meta: CheckpointMeta) -> Result<Self, CheckpointError> {
        Self::save_with_state(dir, vs, &[], meta)
    }

    /// [`Checkpoint::save`] plus named extra tensors (optimizer moments) in
    /// `<id>.optim.safetensors`, written before the JSON that marks the checkpoint complete.
    pub fn save_with_state(
        dir: &Path,
        vs: &VarStore,
        state: &[(String, tch::Tensor)],
        meta: CheckpointMeta,
    ) -> Result<Self, CheckpointError> {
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
        if !state.is_empty() {
            let path = weights.with_extension("optim.safetensors");
            tch::Tensor::write_safetensors(state, &path).map_err(|source| {
                CheckpointError::Torch {
                    path: path.clone(),
                    source,
                }
            })?;
        }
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

/// Deletes all but the newest `keep` checkpoints (0 keeps all); never `current` nor the
/// best-judged ones in `protected`.
pub fn prune(dir: &Path, keep: usize, current: &str, protected: &[String]) {
    if keep == 0 {
        return;
    }
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let mut ids: Vec<String> = entries
        .filter_map(|e| {
            e.ok()?
                .file_name()
                .to_str()?
                .strip_suffix(".json")
                .map(str::to_owned)
        })
        // Checkpoints only, not `selection.json`.
        .filter(|id| dir.join(format!("{id}.safetensors")).exists())
        .collect();
    ids.sort();
    let excess = ids.len().saturating_sub(keep);
    for id in ids
        .into_iter()
        .take(excess)
        .filter(|i| i != current && !protected.contains(i))
    {
        for ext in ["json", "safetensors", "optim.safetensors"] {
            let _ = std::fs::remove_file(dir.join(format!("{id}.{ext}")));
        }
    }
}
