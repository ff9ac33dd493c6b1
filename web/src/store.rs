//! Where the dashboard's episodes come from: the dataset folders under a local root, or, with
//! `--remote`, the dataset services on the bus (`taco/datasets/<name>/…`: catalog, sidecars and
//! byte ranges of files), so the dashboard can run on a laptop away from the robot. Both give
//! the same things — dataset names, episode ids, sidecars, and files as [`ReadAt`] — and the rest
//! of the dashboard does not know which it has.
//!
//! Blocking calls: handlers run them on tokio's blocking pool; the remote store waits for its
//! Zenoh replies there with the runtime's handle.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::{Mutex, PoisonError};
use std::time::{Duration, Instant};

use taco_bus::{Bus, DatasetClient, DatasetError, QueryError};
use taco_dataset::{DatasetLayout, EpisodeId, Sidecar};
use taco_proto::collector::MAX_FILE_RANGE_BYTES;
use taco_proto::{CurationEdit, DatasetCatalog, ErrorCode, FileRange};

use crate::error::ApiError;
use crate::mcap_index::{IndexError, LocalFile, ReadAt};

/// How long one remote query may take.
const REMOTE_TIMEOUT: Duration = Duration::from_secs(10);

/// One episode as a store lists it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Listed {
    pub dataset: String,
    pub id: EpisodeId,
    /// Only a `.partial` exists (being recorded, or a crash not yet salvaged).
    pub partial: bool,
    pub raw_bytes: u64,
    pub derived_rates_hz: Vec<u32>,
}

/// A file opened from a store, with a key that changes whenever the file does (for caches).
#[derive(Clone)]
pub struct Opened {
    pub file: Arc<dyn ReadAt>,
    pub key: String,
}

impl std::fmt::Debug for Opened {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Opened").field("key", &self.key).finish()
    }
}

/// The episodes' source.
#[derive(Debug, Clone)]
pub enum Store {
    Local {
        root: PathBuf,
    },
    Remote {
        bus: Bus,
        datasets: Vec<String>,
        rt: tokio::runtime::Handle,
        cache: Arc<RemoteCache>,
    },
}

/// What a remote store remembers for a short while, so that one page does not cost dozens of
/// round trips: each dataset's catalog (2 s) and each file's length (10 s; raw files never
/// change, derived ones are rewritten only by `taco derive`).
#[derive(Debug, Default)]
pub struct RemoteCache {
    catalogs: Mutex<HashMap<String, (Instant, Vec<Listed>)>>,
    lengths: Mutex<HashMap<String, (Instant, u64)>>,
}

const CATALOG_TTL: Duration = Duration::from_secs(2);
const LENGTH_TTL: Duration = Duration::from_secs(10);

fn fresh<V: Clone>(
    map: &Mutex<HashMap<String, (Instant, V)>>,
    key: &str,
    ttl: Duration,
) -> Option<V> {
    let map = map.lock().unwrap_or_else(PoisonError::into_inner);
    map.get(key)
        .filter(|(at, _)| at.elapsed() < ttl)
        .map(|(_, v)| v.clone())
}

fn remember<V>(map: &Mutex<HashMap<String, (Instant, V)>>, key: &str, v: V) {
    let mut map = map.lock().unwrap_or_else(PoisonError::into_inner);
    if map.len() > 4096 {
        map.clear();
    }
    map.insert(key.to_owned(), (Instant::now(), v));
}

/// Why a dataset service did not take an edit, as the dashboard's error: a refusal answers as
/// its code says.
fn edit_error(dataset: &str, e: DatasetError) -> ApiError {
    match e {
        DatasetError::Reply(QueryError::Remote(r)) => match r.code {
            ErrorCode::BadRequest | ErrorCode::WrongShape => ApiError::BadRequest(r.message),
            ErrorCode::NotFound => ApiError::NotFound(r.message),
            ErrorCode::NotReady => ApiError::Conflict(r.message),
            ErrorCode::Internal => ApiError::Internal(r.message),
        },
        DatasetError::Key(k) => ApiError::BadRequest(k.to_string()),
        e @ DatasetError::Bus(_) => ApiError::Internal(format!(
            "the dataset service of {dataset} did not take the edit: {e}"
        )),
        e @ DatasetError::Reply(QueryError::Decode(_)) => ApiError::Internal(e.to_string()),
    }
}

/// Applies a curation edit to a sidecar, validating every field first (nothing changes on
/// error).
pub fn apply_curation(edit: &CurationEdit, sidecar: &mut Sidecar) -> Result<(), ApiError> {
    taco_dataset::sidecar::apply_curation(edit, sidecar)
        .map_err(|e| ApiError::BadRequest(e.to_string()))
}

/// Parses an episode id from a URL.
pub fn parse_id(id: &str) -> Result<EpisodeId, ApiError> {
    id.parse()
        .map_err(|e: taco_dataset::EpisodeIdError| ApiError::BadRequest(e.to_string()))
}

/// Checks a dataset name from a URL (no path can be built from anything else).
pub fn check_dataset(dataset: &str) -> Result<(), ApiError> {
    DatasetLayout::new(Path::new("."), dataset)
        .map(|_| ())
        .map_err(|e| ApiError::BadRequest(e.to_string()))
}

impl Store {
    /// A store reading `datasets` through their dataset services on `bus`.
    pub fn remote(bus: Bus, datasets: Vec<String>, rt: tokio::runtime::Handle) -> Self {
        Self::Remote {
            bus,
            datasets,
            rt,
            cache: Arc::default(),
        }
    }

    pub fn is_remote(&self) -> bool {
        matches!(self, Self::Remote { .. })
    }

    fn layout(root: &Path, dataset: &str) -> Result<DatasetLayout, ApiError> {
        DatasetLayout::new(root, dataset).map_err(|e| ApiError::BadRequest(e.to_string()))
    }

    /// The dataset service of `dataset` (a name that cannot be a key is a bad request).
    fn client(bus: &Bus, dataset: &str) -> Result<DatasetClient, ApiError> {
        DatasetClient::new(bus.clone(), dataset, REMOTE_TIMEOUT)
            .map_err(|e| ApiError::BadRequest(e.to_string()))
    }

    /// The dataset names, sorted.
    pub fn datasets(&self) -> Vec<String> {
        match self {
            Self::Local { root } => {
                let mut out: Vec<String> = std::fs::read_dir(root)
                    .into_iter()
                    .flatten()
                    .flatten()
                    .filter(|e| e.path().join("raw").is_dir())
                    .filter_map(|e| e.file_name().into_string().ok())
                    .filter(|n| check_dataset(n).is_ok())
                    .collect();
                out.sort();
                out
            }
            Self::Remote { datasets, .. } => datasets.clone(),
        }
    }

    /// The episodes of `dataset`, oldest first.
    pub fn episodes(&self, dataset: &str) -> Result<Vec<Listed>, ApiError> {
        check_dataset(dataset)?;
        let mut out = match self {
            Self::Local { root } => local_episodes(&Self::layout(root, dataset)?),
            Self::Remote { cache, .. } => {
                if let Some(l) = fresh(&cache.catalogs, dataset, CATALOG_TTL) {
                    return Ok(l);
                }
                let catalog = self.remote_catalog(dataset)?;
                let listed: Vec<Listed> = catalog
                    .episodes
                    .into_iter()
                    .filter_map(|e| {
                        Some(Listed {
                            dataset: dataset.to_owned(),
                            id: e.episode_id.parse().ok()?,
                            partial: false,
                            raw_bytes: e.raw_bytes,
                            derived_rates_hz: e.derived_rates_hz,
                        })
                    })
                    .collect();
                remember(&cache.catalogs, dataset, listed.clone());
                listed
            }
        };
        out.sort_by(|a, b| a.id.cmp(&b.id));
        Ok(out)
    }

    /// One episode of the listing (`NotFound` when the dataset has no such episode).
    pub fn episode(&self, dataset: &str, id: &EpisodeId) -> Result<Listed, ApiError> {
        match self {
            Self::Local { root } => {
                let layout = Self::layout(root, dataset)?;
                local_episode(&layout, id)
                    .ok_or_else(|| ApiError::NotFound(format!("episode {id} of {dataset}")))
            }
            Self::Remote { .. } => self
                .episodes(dataset)?
                .into_iter()
                .find(|e| e.id == *id)
                .ok_or_else(|| ApiError::NotFound(format!("episode {id} of {dataset}"))),
        }
    }

    /// The sidecar of an episode, if it has one.
    pub fn sidecar(&self, dataset: &str, id: &EpisodeId) -> Result<Option<Sidecar>, ApiError> {
        match self {
            Self::Local { root } => {
                let path = Self::layout(root, dataset)?.sidecar(id);
                Sidecar::read(&path).map_err(|e| ApiError::Broken(e.to_string()))
            }
            Self::Remote { bus, rt, .. } => {
                let client = Self::client(bus, dataset)?;
                match rt.block_on(client.sidecar(&id.to_string())) {
                    Ok(Some(bytes)) => serde_json::from_slice(&bytes)
                        .map(Some)
                        .map_err(|e| ApiError::Broken(format!("the sidecar of {id}: {e}"))),
                    Ok(None) => Ok(None),
                    Err(DatasetError::Key(e)) => Err(ApiError::BadRequest(e.to_string())),
                    Err(e @ DatasetError::Bus(_)) => Err(ApiError::Internal(format!(
                        "dataset service of {dataset}: {e}"
                    ))),
                    Err(e) => Err(ApiError::Internal(e.to_string())),
                }
            }
        }
    }

    /// Applies a curation edit to its episode's sidecar where the dataset lives: written
    /// atomically here, or by the dataset service over the bus (`taco/curation/<dataset>`).
    pub fn curate(&self, dataset: &str, edit: &CurationEdit) -> Result<Sidecar, ApiError> {
        match self {
            Self::Local { root } => {
                let layout = Self::layout(root, dataset)?;
                let id = parse_id(&edit.episode_id)?;
                let path = layout.sidecar(&id);
                let mut sidecar = Sidecar::read(&path)
                    .map_err(|e| ApiError::Broken(e.to_string()))?
                    .unwrap_or_else(|| Sidecar::blank(&id, dataset));
                apply_curation(edit, &mut sidecar)?;
                sidecar
                    .write(&path)
                    .map_err(|e| ApiError::Internal(e.to_string()))?;
                Ok(sidecar)
            }
            Self::Remote { bus, rt, cache, .. } => {
                let client = Self::client(bus, dataset)?;
                // Refused here, with the reason, before anything is sent.
                apply_curation(edit, &mut Sidecar::default())?;
                let bytes = rt
                    .block_on(client.curate(edit))
                    .map_err(|e| edit_error(dataset, e))?;
                // The next list shows the edit.
                cache
                    .catalogs
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .remove(dataset);
                serde_json::from_slice(&bytes)
                    .map_err(|e| ApiError::Internal(format!("the service's sidecar: {e}")))
            }
        }
    }

    /// Opens a dataset file: `raw/<id>.mcap` or `derived/<n>hz/<id>.mcap`.
    pub fn open(&self, dataset: &str, rel: &str) -> Result<Opened, ApiError> {
        match self {
            Self::Local { root } => {
                let layout = Self::layout(root, dataset)?;
                let path = local_path(&layout, rel)?;
                let file = LocalFile::open(&path)?;
                let key = format!("{}:{}:{}", path.display(), file.bytes, file.mtime_ns);
                Ok(Opened {
                    file: Arc::new(file),
                    key,
                })
            }
            Self::Remote { bus, rt, cache, .. } => {
                let client = Self::client(bus, dataset)?;
                let key = client
                    .file_key(rel)
                    .map_err(|e| ApiError::BadRequest(e.to_string()))?;
                // A raw file's length is in the catalog; others are remembered once probed.
                let known = match rel
                    .strip_prefix("raw/")
                    .and_then(|f| f.strip_suffix(".mcap"))
                {
                    Some(id) => self
                        .episodes(dataset)?
                        .into_iter()
                        .find(|e| e.id.to_string() == id)
                        .map(|e| e.raw_bytes),
                    None => fresh(&cache.lengths, &key, LENGTH_TTL),
                };
                let file = RemoteFile {
                    client,
                    rt: rt.clone(),
                    path: rel.to_owned(),
                    key,
                    len: std::sync::OnceLock::new(),
                };
                if let Some(n) = known {
                    let _ = file.len.set(n);
                }
                let len = file.byte_len()?;
                remember(&cache.lengths, &file.key, len);
                if len == 0 {
                    return Err(ApiError::NotFound(format!("{rel} of {dataset}")));
                }
                Ok(Opened {
                    key: format!("{}:{len}", file.key),
                    file: Arc::new(file),
                })
            }
        }
    }

    /// The catalog of a remote dataset.
    fn remote_catalog(&self, dataset: &str) -> Result<DatasetCatalog, ApiError> {
        let Self::Remote { bus, rt, .. } = self else {
            return Err(ApiError::Internal("not a remote store".into()));
        };
        let client = Self::client(bus, dataset)?;
        rt.block_on(client.catalog()).map_err(|e| match e {
            DatasetError::Key(k) => ApiError::BadRequest(k.to_string()),
            e => ApiError::Internal(format!("dataset service of {dataset}: {e}")),
        })
    }
}

/// The file a dataset path names (`raw/<id>.mcap`, `derived/<n>hz/<id>.mcap`), built from the
/// parsed id only.
fn local_path(layout: &DatasetLayout, rel: &str) -> Result<PathBuf, ApiError> {
    let bad = || ApiError::BadRequest(format!("{rel:?} is not an episode file"));
    let parts: Vec<&str> = rel.split('/').collect();
    match parts.as_slice() {
        ["raw", f] => Ok(layout.raw(&parse_id(f.strip_suffix(".mcap").ok_or_else(bad)?)?)),
        ["derived", r, f] => {
            let rate: u32 = r
                .strip_suffix("hz")
                .and_then(|n| n.parse().ok())
                .filter(|n| (1..=1000).contains(n))
                .ok_or_else(bad)?;
            Ok(layout.derived(rate, &parse_id(f.strip_suffix(".mcap").ok_or_else(bad)?)?))
        }
        _ => Err(bad()),
    }
}

fn derived_rates(layout: &DatasetLayout) -> Vec<u32> {
    let mut rates: Vec<u32> = std::fs::read_dir(layout.dir().join("derived"))
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.file_name().into_string().ok())
        .filter_map(|n| n.strip_suffix("hz").and_then(|r| r.parse().ok()))
        .filter(|r| (1..=1000).contains(r))
        .collect();
    rates.sort_unstable();
    rates
}

fn local_episode(layout: &DatasetLayout, id: &EpisodeId) -> Option<Listed> {
    let (partial, bytes) = match std::fs::metadata(layout.raw(id)) {
        Ok(m) => (false, m.len()),
        Err(_) => (true, std::fs::metadata(layout.raw_partial(id)).ok()?.len()),
    };
    let derived_rates_hz = derived_rates(layout)
        .into_iter()
        .filter(|r| layout.derived(*r, id).exists())
        .collect();
    Some(Listed {
        dataset: layout.name().to_owned(),
        id: id.clone(),
        partial,
        raw_bytes: bytes,
        derived_rates_hz,
    })
}

fn local_episodes(layout: &DatasetLayout) -> Vec<Listed> {
    let mut ids: Vec<EpisodeId> = std::fs::read_dir(layout.raw_dir())
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.file_name().into_string().ok())
        .filter_map(|n| {
            n.strip_suffix(".mcap")
                .or_else(|| n.strip_suffix(".mcap.partial"))
                .and_then(|s| s.parse().ok())
        })
        .collect();
    ids.sort();
    ids.dedup();
    ids.iter()
        .filter_map(|id| local_episode(layout, id))
        .collect()
}

/// A file of a remote dataset, read in ranges over the bus.
struct RemoteFile {
    client: DatasetClient,
    rt: tokio::runtime::Handle,
    /// The dataset path (`raw/<id>.mcap`, …).
    path: String,
    /// Its key, which errors name.
    key: String,
    len: std::sync::OnceLock<u64>,
}

impl RemoteFile {
    fn range(&self, offset: u64, len: u64) -> Result<Vec<u8>, IndexError> {
        let req = FileRange { offset, len };
        self.rt
            .block_on(self.client.range(&self.path, req))
            .map_err(|source| IndexError::Remote {
                key: self.key.clone(),
                source,
            })
    }

    /// Whether the file has a byte at `offset` (the service answers past the end with none).
    fn has_byte(&self, offset: u64) -> Result<bool, IndexError> {
        Ok(!self.range(offset, 1)?.is_empty())
    }
}

impl ReadAt for RemoteFile {
    fn byte_len(&self) -> Result<u64, IndexError> {
        if let Some(&n) = self.len.get() {
            return Ok(n);
        }
        // The service has no size query: find the end by doubling, then bisecting (~2 log₂ n
        // one-byte reads, tens of milliseconds).
        if !self.has_byte(0)? {
            return Ok(*self.len.get_or_init(|| 0));
        }
        let mut lo = 0u64; // has a byte
        let mut hi = 1u64 << 20;
        while self.has_byte(hi)? {
            lo = hi;
            hi = hi.saturating_mul(2);
        }
        while hi - lo > 1 {
            let mid = lo + (hi - lo) / 2;
            if self.has_byte(mid)? {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Ok(*self.len.get_or_init(|| lo + 1))
    }

    fn read_at(&self, offset: u64, len: u64) -> Result<Vec<u8>, IndexError> {
        let mut out = Vec::with_capacity(usize::try_from(len).unwrap_or(0).min(64 << 20));
        while (out.len() as u64) < len {
            let at = offset + out.len() as u64;
            let want = (len - out.len() as u64).min(MAX_FILE_RANGE_BYTES);
            let got = self.range(at, want)?;
            let short = (got.len() as u64) < want;
            out.extend_from_slice(&got);
            if short {
                break;
            }
        }
        Ok(out)
    }
}
