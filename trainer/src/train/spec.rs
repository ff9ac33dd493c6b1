//! What a checkpoint records about its run besides weights: where its LMP came from, what it
//! observes and what its actions mean (the policy server reads both back).

use std::path::Path;

use crate::cache::Cache;
use crate::checkpoint::{
    ActionSpecMeta, Checkpoint, CheckpointError, ModalitySpec, ObservationSpec,
};
use crate::config::{ModalityKind, TrainConfig};

/// The newest complete checkpoint of a `checkpoints/` folder (what a resumed run continues).
pub fn latest_checkpoint(dir: &Path) -> Result<Checkpoint, CheckpointError> {
    let latest = dir.join("latest");
    let id = std::fs::read_to_string(&latest).map_err(|source| CheckpointError::Read {
        path: latest.clone(),
        source,
    })?;
    Checkpoint::open(dir, id.trim())
}

/// Resolves a run dir, checkpoints dir or checkpoint JSON to a checkpoint: for a folder, the
/// one checkpoint selection chose (`checkpoints/selected`, see [`crate::select`]) when there
/// is one, else the newest (`latest`). Resuming a run reads `latest` itself.
pub fn resolve_checkpoint(path: &Path) -> Result<Checkpoint, CheckpointError> {
    let read_latest = |dir: &Path| -> Result<Checkpoint, CheckpointError> {
        if let Ok(id) = std::fs::read_to_string(dir.join(crate::select::SELECTED_FILE))
            && let Ok(ck) = Checkpoint::open(dir, id.trim())
        {
            return Ok(ck);
        }
        latest_checkpoint(dir)
    };
    if path.is_dir() {
        if path.join("checkpoints").is_dir() {
            return read_latest(&path.join("checkpoints"));
        }
        return read_latest(path);
    }
    let dir = path.parent().unwrap_or(Path::new("."));
    let id = path
        .file_name()
        .map(|f| f.to_string_lossy().trim_end_matches(".json").to_owned())
        .unwrap_or_default();
    Checkpoint::open(dir, &id)
}

pub(super) fn observation_spec(cfg: &TrainConfig, cache: &Cache) -> ObservationSpec {
    observation_spec_with(
        cfg,
        |name| cache.dim(name),
        |name| cache.meta.normalisation.get(name),
    )
}

/// The observation spec a checkpoint records: per modality its kind, camera, image size or
/// width, and normalisation; `dim` and `norm` answer for the low-dimensional modalities.
pub fn observation_spec_with<'a>(
    cfg: &TrainConfig,
    dim: impl Fn(&str) -> i64,
    norm: impl Fn(&str) -> Option<&'a crate::cache::Normalisation>,
) -> ObservationSpec {
    let modalities = cfg
        .modality_kinds()
        .into_iter()
        .map(|(name, kind)| {
            let (h, w) = cfg.image(&name).map_or((0, 0), |i| (i.height, i.width));
            let norm = norm(&name);
            let (kind_name, camera) = match kind {
                ModalityKind::Rgb(c) => ("rgb", Some(c.to_owned())),
                ModalityKind::Depth(c) => ("depth", Some(c.to_owned())),
                _ => ("state", None),
            };
            ModalitySpec {
                kind: kind_name.into(),
                camera,
                height: if kind.is_image() { h } else { 0 },
                width: if kind.is_image() { w } else { 0 },
                dim: if kind.is_image() { 0 } else { dim(&name) },
                mean: if kind.is_image() {
                    Vec::new()
                } else {
                    norm.map(|n| n.mean.clone()).unwrap_or_default()
                },
                std: if kind.is_image() {
                    Vec::new()
                } else {
                    norm.map(|n| n.std.clone()).unwrap_or_default()
                },
                name,
            }
        })
        .collect();
    ObservationSpec {
        modalities,
        depth_near_m: cfg.data.depth_near_m,
        depth_far_m: cfg.data.depth_far_m,
    }
}

pub(super) fn derive_params(cache: &Cache) -> serde_json::Value {
    let path = cache.meta.source.join(taco_dataset::derived::STATS_FILE);
    taco_dataset::derived::DerivedStats::read(&path)
        .ok()
        .flatten()
        .map_or(serde_json::Value::Null, |s| s.params)
}

/// The action spec a checkpoint records: relative actions in the config's frame, scaled as
/// the derivation's parameters say (DESIGN.md §5's 0.04 m / 0.1 rad at 15 Hz when absent),
/// re-planned every `model.plan_duration_steps` (15, as the reference evaluates).
pub fn action_spec(
    cfg: &TrainConfig,
    rate_hz: u32,
    derive_params: &serde_json::Value,
) -> ActionSpecMeta {
    let param = |k: &str, default: f64| {
        derive_params
            .get(k)
            .and_then(serde_json::Value::as_f64)
            .unwrap_or(default)
    };
    ActionSpecMeta {
        dim: 7,
        frame: cfg.data.action_frame.clone(),
        rate_hz,
        pos_scale_m: param("rel_pos_scale_m", 0.04),
        rot_scale_rad: param("rel_rot_scale_rad", 0.1),
        plan_duration_steps: cfg.model.plan_duration_steps,
    }
}
