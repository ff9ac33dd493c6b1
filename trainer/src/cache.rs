//! The training cache: a derived dataset decoded once into flat arrays that libtorch
//! memory-maps (`Tensor::from_file`), so a batch is a gather from the page cache and 9 hours of
//! 15 Hz play (≈ 35 GB of 128² + 84² frames) streams from disk instead of filling memory.
//!
//! ```text
//! <cache root>/<key>/meta.json        what is here: episodes as frame ranges, arrays, stats
//!                   <modality>.u8     rgb frames, [N, H, W, 3] uint8, resized to the config
//!                   <modality>.i16    depth frames, [N, H, W] int16 millimetres
//!                   robot_obs.f32     [N, 15]     scene_obs.f32 [N, S]   actions.f32 [N, 7]
//!                   knn_<variant>_k<k>_m<margin>_<split>_<episodes hash>.i64
//!                                     [N, k] hard negatives of one split (built on first use)
//! ```
//! The key hashes `stats.json` (which records every derived episode's source hash) with the
//! image modalities, their sizes and the action frame: a re-derived dataset or another size
//! gets a new cache, the same one is reused. A cache is built in a temporary directory and
//! renamed into place, so a killed build leaves nothing that looks complete.

use std::collections::BTreeMap;
use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use taco_dataset::derived::{self, DerivedItem, DerivedStats, STATS_FILE};
use tch::{Device, Kind, Tensor};

use crate::config::{ModalityKind, TrainConfig};
use crate::knn::KnnSpec;
use crate::sampler::Spans;

mod error;
mod pixels;

use error::io;
pub use error::{ArrayError, CacheError, FrameSinkError};
pub use pixels::{FramePath, Pixels, decode_compressed, decode_frame, fit_pixels};

/// 2: frames resized by the one frame pipeline (`taco_dataset::frames`, bilinear convolution,
/// centre-sampled depth) instead of `image`'s triangle filter and top-left depth.
const CACHE_VERSION: u32 = 2;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CacheEpisode {
    pub id: String,
    pub start: usize,
    pub frames: usize,
}

/// One flat array: `[frames, shape..]` of `dtype` (`u8`, `i16`, `f32`, `i64`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CacheArray {
    pub file: String,
    pub dtype: String,
    pub shape: Vec<i64>,
}

/// Mean and std per dimension (from `stats.json`), for normalising low-dimensional inputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalisation {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CacheMeta {
    pub version: u32,
    pub key: String,
    pub source: PathBuf,
    pub dataset: String,
    pub rate_hz: u32,
    /// SHA-256 of the `stats.json` the cache was built from: the dataset's identity.
    pub stats_sha256: String,
    pub frames: usize,
    pub episodes: Vec<CacheEpisode>,
    pub arrays: BTreeMap<String, CacheArray>,
    pub normalisation: BTreeMap<String, Normalisation>,
    pub action_frame: String,
    pub scene_obs_fields: Vec<String>,
}

/// An open cache: every array memory-mapped.
#[derive(Debug)]
pub struct Cache {
    pub dir: PathBuf,
    pub meta: CacheMeta,
    pub arrays: BTreeMap<String, Tensor>,
    pub spans: Spans,
}

/// `<dataset>/derived/<rate>hz`, given that directory, the dataset directory or its derived/.
pub fn derived_dir(path: &Path, rate_hz: u32) -> Result<PathBuf, CacheError> {
    for candidate in [
        path.to_owned(),
        path.join(format!("{rate_hz}hz")),
        path.join("derived").join(format!("{rate_hz}hz")),
    ] {
        if candidate.join(STATS_FILE).is_file() {
            return Ok(candidate);
        }
    }
    Err(CacheError::NotDerived(path.to_owned()))
}

fn stream_of(kind: ModalityKind<'_>) -> Option<String> {
    match kind {
        ModalityKind::Rgb(cam) => Some(format!("{cam}/rgb")),
        ModalityKind::Depth(cam) => Some(format!("{cam}/depth")),
        _ => None,
    }
}

/// The image modalities a config needs, with their sizes, in config order.
fn image_specs(cfg: &TrainConfig) -> Vec<(String, ModalityKind<'_>, u32, u32)> {
    cfg.modality_kinds()
        .into_iter()
        .filter(|(_, k)| k.is_image())
        .map(|(name, kind)| {
            let (h, w) = cfg.image(&name).map_or((128, 128), |i| (i.height, i.width));
            (name, kind, h, w)
        })
        .collect()
}

fn cache_key(stats_bytes: &[u8], cfg: &TrainConfig) -> String {
    let mut h = Sha256::new();
    h.update(CACHE_VERSION.to_le_bytes());
    h.update(stats_bytes);
    for (name, _, height, width) in image_specs(cfg) {
        h.update(format!("|{name}:{height}x{width}").as_bytes());
    }
    h.update(format!("|actions:{}", cfg.data.action_frame).as_bytes());
    let digest = h.finalize();
    digest.iter().take(8).map(|b| format!("{b:02x}")).collect()
}

impl Cache {
    /// Opens the cache of `derived` for `cfg` under `root`, building it first when missing.
    /// `progress(done_steps, total_steps)` is called while building.
    pub fn build_or_open(
        derived: &Path,
        root: &Path,
        cfg: &TrainConfig,
        mut progress: impl FnMut(u64, u64),
    ) -> Result<Self, CacheError> {
        let stats_path = derived.join(STATS_FILE);
        let stats_bytes = std::fs::read(&stats_path).map_err(io(&stats_path))?;
        let key = cache_key(&stats_bytes, cfg);
        let dir = root.join(&key);
        if dir.join("meta.json").is_file() {
            return Self::open(&dir);
        }
        let stats = DerivedStats::read(&stats_path)
            .map_err(|source| CacheError::Stats {
                path: stats_path.clone(),
                source: Box::new(source),
            })?
            .ok_or_else(|| CacheError::NotDerived(derived.to_owned()))?;
        std::fs::create_dir_all(root).map_err(io(root))?;
        let tmp = root.join(format!(".build-{key}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        std::fs::create_dir_all(&tmp).map_err(io(&tmp))?;
        let built = build(
            derived,
            &tmp,
            &stats,
            &stats_bytes,
            &key,
            cfg,
            &mut progress,
        );
        match built {
            Ok(()) => {
                if std::fs::rename(&tmp, &dir).is_err() {
                    // Another process finished the same cache first: use theirs.
                    let _ = std::fs::remove_dir_all(&tmp);
                }
                Self::open(&dir)
            }
            Err(e) => {
                let _ = std::fs::remove_dir_all(&tmp);
                Err(e)
            }
        }
    }

    pub fn open(dir: &Path) -> Result<Self, CacheError> {
        let meta_path = dir.join("meta.json");
        let bytes = std::fs::read(&meta_path).map_err(io(&meta_path))?;
        let meta: CacheMeta =
            serde_json::from_slice(&bytes).map_err(|source| CacheError::DamagedMeta {
                path: dir.to_owned(),
                source,
            })?;
        if meta.version != CACHE_VERSION {
            return Err(CacheError::Damaged {
                path: dir.to_owned(),
                reason: format!("version {} (expected {CACHE_VERSION})", meta.version),
            });
        }
        let mut arrays = BTreeMap::new();
        for (name, a) in &meta.arrays {
            let array =
                map_array(dir, a, meta.frames).map_err(|source| CacheError::DamagedArray {
                    path: dir.to_owned(),
                    source,
                })?;
            arrays.insert(name.clone(), array);
        }
        let spans = Spans {
            spans: meta.episodes.iter().map(|e| (e.start, e.frames)).collect(),
        };
        Ok(Self {
            dir: dir.to_owned(),
            meta,
            arrays,
            spans,
        })
    }

    pub fn array(&self, name: &str) -> Option<&Tensor> {
        self.arrays.get(name)
    }

    /// Width of a low-dimensional array (0 when absent).
    pub fn dim(&self, name: &str) -> i64 {
        self.meta
            .arrays
            .get(name)
            .and_then(|a| a.shape.first().copied())
            .unwrap_or(0)
    }

    /// The hard-negative neighbours of one split (`split` names it, `episodes` are its
    /// episodes; see [`crate::knn::neighbours`]), computed on `device` and stored on first
    /// use. The array's name carries the variant, `k`, the margin, the split's name and a
    /// hash of its episodes' ids, so another variant or another split is another table.
    pub fn knn(
        &mut self,
        spec: &KnnSpec,
        split: &str,
        episodes: &[usize],
        device: Device,
        progress: impl FnMut(usize, usize),
    ) -> Result<Tensor, CacheError> {
        let mut h = Sha256::new();
        for &e in episodes {
            let id = self.meta.episodes.get(e).map_or("?", |ep| ep.id.as_str());
            h.update(format!("{id}|").as_bytes());
        }
        let digest: String = h.finalize()[..4]
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        let name = format!(
            "knn_{}_k{}_m{}_{split}_{digest}",
            spec.variant.name(),
            spec.k,
            spec.margin
        );
        if let Some(t) = self.arrays.get(&name) {
            return Ok(t.shallow_clone());
        }
        let obs = self
            .arrays
            .get("robot_obs")
            .ok_or_else(|| CacheError::Damaged {
                path: self.dir.clone(),
                reason: "no robot_obs".into(),
            })?;
        let table = crate::knn::neighbours(obs, &self.spans, episodes, *spec, device, progress);
        let file = format!("{name}.i64");
        let path = self.dir.join(&file);
        let tmp = self.dir.join(format!(".{file}.tmp"));
        let values: Vec<i64> =
            Vec::<i64>::try_from(table.view([-1])).map_err(|source| CacheError::Tch {
                path: path.clone(),
                source,
            })?;
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(&tmp, bytes)
            .and_then(|()| std::fs::rename(&tmp, &path))
            .map_err(io(&path))?;
        let array = CacheArray {
            file,
            dtype: "i64".into(),
            shape: vec![spec.k as i64],
        };
        self.meta.arrays.insert(name.clone(), array);
        write_meta(&self.dir, &self.meta)?;
        self.arrays.insert(name, table.shallow_clone());
        Ok(table)
    }
}

fn kind_of(dtype: &str) -> Option<(Kind, usize)> {
    Some(match dtype {
        "u8" => (Kind::Uint8, 1),
        "i16" => (Kind::Int16, 2),
        "f32" => (Kind::Float, 4),
        "i64" => (Kind::Int64, 8),
        _ => return None,
    })
}

fn map_array(dir: &Path, a: &CacheArray, frames: usize) -> Result<Tensor, ArrayError> {
    let (kind, bytes) =
        kind_of(&a.dtype).ok_or_else(|| ArrayError::UnknownDtype(a.dtype.clone()))?;
    let per_frame: i64 = a.shape.iter().product();
    let numel = per_frame * frames as i64;
    let path = dir.join(&a.file);
    let len = std::fs::metadata(&path)
        .map_err(|source| ArrayError::Stat {
            file: a.file.clone(),
            source,
        })?
        .len();
    if len != numel as u64 * bytes as u64 {
        return Err(ArrayError::Size {
            file: a.file.clone(),
            len,
            expected: numel as u64 * bytes as u64,
        });
    }
    let path_str = path
        .to_str()
        .ok_or_else(|| ArrayError::NotUtf8(path.clone()))?;
    let t = Tensor::f_from_file(path_str, false, numel, (kind, Device::Cpu))?;
    let mut shape = vec![frames as i64];
    shape.extend(&a.shape);
    Ok(t.view(shape.as_slice()))
}

fn write_meta(dir: &Path, meta: &CacheMeta) -> Result<(), CacheError> {
    let path = dir.join("meta.json");
    let tmp = dir.join(".meta.json.tmp");
    let json = serde_json::to_vec_pretty(meta).map_err(|source| CacheError::Json {
        path: path.clone(),
        source,
    })?;
    std::fs::write(&tmp, json)
        .and_then(|()| std::fs::rename(&tmp, &path))
        .map_err(io(&path))
}

fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// One image modality being written: frames go straight to their offset in the file.
struct ImageSink {
    name: String,
    stream: String,
    depth: bool,
    height: u32,
    width: u32,
    file: File,
    path: PathBuf,
    frame_bytes: u64,
    written: Vec<bool>,
}

fn build(
    derived: &Path,
    out: &Path,
    stats: &DerivedStats,
    stats_bytes: &[u8],
    key: &str,
    cfg: &TrainConfig,
    progress: &mut impl FnMut(u64, u64),
) -> Result<(), CacheError> {
    let action_field = if cfg.data.action_frame == "gripper" {
        "rel_actions_gripper"
    } else {
        "rel_actions_world"
    };
    let mut sinks = Vec::new();
    for (name, kind, height, width) in image_specs(cfg) {
        let depth = matches!(kind, ModalityKind::Depth(_));
        let ext = if depth { "i16" } else { "u8" };
        let path = out.join(format!("{name}.{ext}"));
        let file = File::create(&path).map_err(io(&path))?;
        sinks.push(ImageSink {
            stream: stream_of(kind).unwrap_or_default(),
            name,
            depth,
            height,
            width,
            file,
            path,
            frame_bytes: u64::from(height * width) * if depth { 2 } else { 3 },
            written: Vec::new(),
        });
    }
    let total: u64 = stats.episodes.values().map(|e| e.steps).sum();
    let mut done = 0u64;
    let (mut robot_obs, mut scene_obs, mut actions) =
        (Vec::<f32>::new(), Vec::<f32>::new(), Vec::<f32>::new());
    let mut scene_dim: Option<usize> = None;
    let mut episodes = Vec::new();
    let mut frames = 0usize;
    let mut skipped = Vec::new();
    for id in stats.episodes.keys() {
        let path = derived.join(format!("{id}.mcap"));
        if !path.is_file() {
            skipped.push(format!("{id} (no derived file)"));
            continue;
        }
        let episode_err = |reason: String| CacheError::Episode {
            episode: id.clone(),
            reason,
        };
        let start = frames;
        let mut steps: BTreeMap<u64, taco_proto::DerivedStep> = BTreeMap::new();
        for s in &mut sinks {
            s.written.clear();
        }
        derived::for_each_item(&path, |item| {
            match item {
                DerivedItem::Step(step) => {
                    steps.insert(step.seq, step);
                }
                DerivedItem::Frame {
                    stream,
                    seq,
                    encoding,
                    data,
                } => {
                    for s in sinks.iter_mut().filter(|s| s.stream == stream) {
                        let bytes = decode_frame(encoding, data, s.depth, s.width, s.height)
                            .map_err(|source| FrameSinkError::Decode {
                                stream: stream.to_owned(),
                                seq,
                                source,
                            })?;
                        let offset = (start as u64 + seq) * s.frame_bytes;
                        s.file.write_all_at(&bytes, offset).map_err(|source| {
                            FrameSinkError::Write {
                                path: s.path.clone(),
                                source,
                            }
                        })?;
                        let i = seq as usize;
                        if s.written.len() <= i {
                            s.written.resize(i + 1, false);
                        }
                        s.written[i] = true;
                    }
                }
            }
            Ok(())
        })
        .map_err(|source| CacheError::EpisodeRead {
            episode: id.clone(),
            source: Box::new(source),
        })?;
        let n = steps.len();
        if steps.keys().copied().ne(0..n as u64) {
            return Err(episode_err("step sequence numbers are not 0..n".into()));
        }
        for s in &sinks {
            if let Some(missing) = (0..n).find(|&i| !s.written.get(i).copied().unwrap_or(false)) {
                return Err(episode_err(format!(
                    "step {missing} has no camera/{} frame",
                    s.stream
                )));
            }
        }
        for step in steps.values() {
            let rel = if action_field == "rel_actions_gripper" {
                &step.rel_actions_gripper
            } else {
                &step.rel_actions_world
            };
            if step.robot_obs.len() != 15 || rel.len() != 7 {
                return Err(episode_err(format!(
                    "step {} has the wrong widths",
                    step.seq
                )));
            }
            let dim = *scene_dim.get_or_insert(step.scene_obs.len());
            if step.scene_obs.len() != dim {
                return Err(episode_err(format!(
                    "step {}: scene_obs width changed",
                    step.seq
                )));
            }
            robot_obs.extend(step.robot_obs.iter().map(|&v| v as f32));
            scene_obs.extend(step.scene_obs.iter().map(|&v| v as f32));
            actions.extend(rel.iter().map(|&v| v as f32));
        }
        frames += n;
        done += n as u64;
        progress(done, total.max(done));
        episodes.push(CacheEpisode {
            id: id.clone(),
            start,
            frames: n,
        });
    }
    if frames == 0 {
        return Err(CacheError::Empty(if skipped.is_empty() {
            "no derived episodes".into()
        } else {
            skipped.join(", ")
        }));
    }
    let mut arrays = BTreeMap::new();
    for s in &sinks {
        s.file.sync_all().map_err(io(&s.path))?;
        let file = s
            .path
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default();
        let shape = if s.depth {
            vec![i64::from(s.height), i64::from(s.width)]
        } else {
            vec![i64::from(s.height), i64::from(s.width), 3]
        };
        let dtype = if s.depth { "i16" } else { "u8" };
        arrays.insert(
            s.name.clone(),
            CacheArray {
                file,
                dtype: dtype.into(),
                shape,
            },
        );
    }
    let scene_dim = scene_dim.unwrap_or(0);
    let mut floats = vec![("robot_obs", robot_obs, 15usize), ("actions", actions, 7)];
    if scene_dim > 0 {
        floats.push(("scene_obs", scene_obs, scene_dim));
    }
    for (name, values, dim) in floats {
        let file = format!("{name}.f32");
        let path = out.join(&file);
        std::fs::write(&path, f32_bytes(&values)).map_err(io(&path))?;
        arrays.insert(
            name.to_owned(),
            CacheArray {
                file,
                dtype: "f32".into(),
                shape: vec![dim as i64],
            },
        );
    }
    let mut normalisation = BTreeMap::new();
    for field in ["robot_obs", "scene_obs"] {
        if let Some(f) = stats.fields.get(field) {
            normalisation.insert(
                field.to_owned(),
                Normalisation {
                    mean: f.mean.clone(),
                    std: f.std.clone(),
                },
            );
        }
    }
    let meta = CacheMeta {
        version: CACHE_VERSION,
        key: key.to_owned(),
        source: derived.to_owned(),
        dataset: stats.dataset.clone(),
        rate_hz: stats.rate_hz,
        stats_sha256: Sha256::digest(stats_bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect(),
        frames,
        episodes,
        arrays,
        normalisation,
        action_frame: cfg.data.action_frame.clone(),
        scene_obs_fields: stats.scene_obs_fields.clone(),
    };
    if !skipped.is_empty() {
        tracing::warn!(skipped = %skipped.join(", "), "episodes left out of the cache");
    }
    write_meta(out, &meta)
}
