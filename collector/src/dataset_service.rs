//! The dataset service's answers, from the files on disk: the catalog, a manifest with
//! checksums, sidecars, and byte ranges of any dataset file — what a trainer or a dashboard on
//! another machine needs to use a dataset, and what `taco dataset pull` mirrors. No bus here
//! ([`crate::dataset_node`] puts it on `taco/datasets/<name>/**`).
//!
//! Only the files of DESIGN.md §6 are served, named by paths that parse as such
//! (`raw/<episode id>.mcap`, `meta/<episode id>.json`, `derived/<n>hz/<episode id>.mcap`,
//! `derived/<n>hz/stats.json`): no other path, and nothing outside the dataset folder, can be
//! asked for. `.partial` files (being written) and `trash/` are not served.

use std::collections::HashMap;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, PoisonError};
use std::time::UNIX_EPOCH;

use taco_dataset::{DatasetLayout, EpisodeId, Sidecar};
use taco_proto::{
    CatalogEntry, DatasetCatalog, DatasetManifest, ErrorCode, FileRange, ManifestFile,
};

/// Why a request could not be answered.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ServiceError {
    #[error("{0}")]
    BadRequest(String),
    #[error("{0} not found")]
    NotFound(String),
    #[error("{0}")]
    Io(String),
    /// Not possible yet (an episode still being recorded).
    #[error("{0}")]
    NotReady(String),
}

impl ServiceError {
    /// The error code of the reply.
    pub fn code(&self) -> ErrorCode {
        match self {
            Self::BadRequest(_) => ErrorCode::BadRequest,
            Self::NotFound(_) => ErrorCode::NotFound,
            Self::Io(_) => ErrorCode::Internal,
            Self::NotReady(_) => ErrorCode::NotReady,
        }
    }
}

/// The rate folder name `15hz` → 15.
fn rate_dir(name: &str) -> Option<u32> {
    name.strip_suffix("hz")?
        .parse::<u32>()
        .ok()
        .filter(|r| (1..=1000).contains(r))
}

fn episode_file(name: &str, ext: &str) -> Option<EpisodeId> {
    name.strip_suffix(ext)?.parse().ok()
}

/// The file of `layout` that a dataset path names, if it is one of DESIGN.md §6's.
pub fn dataset_path(layout: &DatasetLayout, rel: &str) -> Result<PathBuf, ServiceError> {
    let bad = || {
        ServiceError::BadRequest(format!(
            "{rel:?} is not a dataset file (raw/<id>.mcap, meta/<id>.json, \
             derived/<n>hz/<id>.mcap or derived/<n>hz/stats.json)"
        ))
    };
    let parts: Vec<&str> = rel.split('/').collect();
    match parts.as_slice() {
        ["raw", f] => episode_file(f, ".mcap").map(|id| layout.raw(&id)),
        ["meta", f] => episode_file(f, ".json").map(|id| layout.sidecar(&id)),
        ["derived", r, f] => {
            let rate = rate_dir(r).ok_or_else(bad)?;
            if *f == taco_dataset::derived::STATS_FILE {
                Some(layout.derived_dir(rate).join(f))
            } else {
                episode_file(f, ".mcap").map(|id| layout.derived(rate, &id))
            }
        }
        _ => None,
    }
    .ok_or_else(bad)
}

/// Every servable file of the dataset, as dataset paths, sorted.
pub fn dataset_files(layout: &DatasetLayout) -> Vec<String> {
    let names = |dir: &Path| -> Vec<String> {
        std::fs::read_dir(dir)
            .into_iter()
            .flatten()
            .flatten()
            .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
            .filter_map(|e| e.file_name().into_string().ok())
            .collect()
    };
    let mut out = Vec::new();
    for (dir, prefix) in [(layout.raw_dir(), "raw"), (layout.meta_dir(), "meta")] {
        out.extend(names(&dir).into_iter().map(|n| format!("{prefix}/{n}")));
    }
    let derived = layout.dir().join("derived");
    for rate in names_dirs(&derived) {
        out.extend(
            names(&derived.join(&rate))
                .into_iter()
                .map(|n| format!("derived/{rate}/{n}")),
        );
    }
    out.retain(|p| dataset_path(layout, p).is_ok());
    out.sort();
    out
}

fn names_dirs(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
        .filter_map(|e| e.file_name().into_string().ok())
        .filter(|n| rate_dir(n).is_some())
        .collect()
}

/// A file's size and modification time (ns): which version of it a checksum is of.
type FileVersion = (u64, u128);

/// A file's size and modification time, the key of the checksum cache.
fn stamp(path: &Path) -> std::io::Result<FileVersion> {
    let meta = std::fs::metadata(path)?;
    let mtime = meta
        .modified()
        .ok()
        .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_nanos());
    Ok((meta.len(), mtime))
}

/// The answers of one dataset's service. Checksums are computed once per file version (size
/// and mtime) and cached.
#[derive(Debug)]
pub struct DatasetFiles {
    layout: DatasetLayout,
    sha_cache: Mutex<HashMap<PathBuf, (FileVersion, String)>>,
    /// Serialises curation read-modify-writes of sidecars.
    curation: Mutex<()>,
}

impl DatasetFiles {
    pub fn new(layout: DatasetLayout) -> Self {
        Self {
            layout,
            sha_cache: Mutex::new(HashMap::new()),
            curation: Mutex::new(()),
        }
    }

    pub fn layout(&self) -> &DatasetLayout {
        &self.layout
    }

    /// Every finished episode with its headline facts (from the sidecars).
    pub fn catalog(&self) -> DatasetCatalog {
        let derived = self.layout.dir().join("derived");
        let rates: Vec<u32> = names_dirs(&derived)
            .iter()
            .filter_map(|n| rate_dir(n))
            .collect();
        let mut episodes = Vec::new();
        for path in dataset_files(&self.layout) {
            let Some(id) = path
                .strip_prefix("raw/")
                .and_then(|f| episode_file(f, ".mcap"))
            else {
                continue;
            };
            let raw_bytes = std::fs::metadata(self.layout.raw(&id)).map_or(0, |m| m.len());
            let sidecar = Sidecar::read(&self.layout.sidecar(&id)).ok().flatten();
            let mut derived_rates_hz: Vec<u32> = rates
                .iter()
                .copied()
                .filter(|r| self.layout.derived(*r, &id).exists())
                .collect();
            derived_rates_hz.sort_unstable();
            episodes.push(CatalogEntry {
                episode_id: id.to_string(),
                raw_bytes,
                duration_s: sidecar.as_ref().map(|s| s.duration_s),
                incomplete: sidecar.as_ref().is_some_and(|s| s.incomplete),
                excluded: sidecar.as_ref().is_some_and(|s| s.excluded),
                derived_rates_hz,
            });
        }
        DatasetCatalog {
            dataset: self.layout.name().to_owned(),
            episodes,
        }
    }

    /// SHA-256 of a file, from the cache when the file has not changed.
    fn sha256(&self, path: &Path) -> Result<(u64, String), ServiceError> {
        let io = |e: std::io::Error| ServiceError::Io(format!("{}: {e}", path.display()));
        let key = stamp(path).map_err(io)?;
        let cached = self
            .sha_cache
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .get(path)
            .filter(|(k, _)| *k == key)
            .map(|(_, h)| h.clone());
        if let Some(h) = cached {
            return Ok((key.0, h));
        }
        let h = crate::checksum::sha256_file(path).map_err(io)?;
        self.sha_cache
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .insert(path.to_owned(), (key, h.clone()));
        Ok((key.0, h))
    }

    /// Every servable file with its size and SHA-256. A file that vanishes while it is listed
    /// (discarded, re-derived) is left out.
    pub fn manifest(&self) -> DatasetManifest {
        let files = dataset_files(&self.layout)
            .into_iter()
            .filter_map(|rel| {
                let path = dataset_path(&self.layout, &rel).ok()?;
                let (bytes, sha256) = self.sha256(&path).ok()?;
                Some(ManifestFile {
                    path: rel,
                    bytes,
                    sha256,
                })
            })
            .collect();
        DatasetManifest {
            dataset: self.layout.name().to_owned(),
            files,
        }
    }

    /// A byte range of a dataset file (shorter at the end of the file, empty past it).
    pub fn read_range(&self, rel: &str, range: FileRange) -> Result<Vec<u8>, ServiceError> {
        if range.len == 0 || range.len > taco_proto::collector::MAX_FILE_RANGE_BYTES {
            return Err(ServiceError::BadRequest(format!(
                "len {} must be in 1..={}",
                range.len,
                taco_proto::collector::MAX_FILE_RANGE_BYTES
            )));
        }
        let path = dataset_path(&self.layout, rel)?;
        let mut file = match File::open(&path) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(ServiceError::NotFound(rel.to_owned()));
            }
            Err(e) => return Err(ServiceError::Io(format!("{rel}: {e}"))),
        };
        let io = |e: std::io::Error| ServiceError::Io(format!("{rel}: {e}"));
        file.seek(SeekFrom::Start(range.offset)).map_err(io)?;
        let mut buf = Vec::with_capacity(usize::try_from(range.len).unwrap_or(0));
        file.take(range.len).read_to_end(&mut buf).map_err(io)?;
        Ok(buf)
    }

    /// Applies a curation edit to a finished episode's sidecar (written atomically) and returns
    /// the sidecar's new JSON. An episode still being recorded is refused: the recorder writes
    /// its sidecar when it finishes it.
    pub fn curate(&self, edit: &taco_proto::CurationEdit) -> Result<Vec<u8>, ServiceError> {
        let id: EpisodeId = edit
            .episode_id
            .parse()
            .map_err(|e: taco_dataset::EpisodeIdError| ServiceError::BadRequest(e.to_string()))?;
        if !self.layout.raw(&id).exists() {
            return Err(if self.layout.raw_partial(&id).exists() {
                ServiceError::NotReady(format!(
                    "episode {id} is still being recorded (or awaits salvage): curate it once it \
                     is finished"
                ))
            } else {
                ServiceError::NotFound(format!("episode {id}"))
            });
        }
        let _one_writer = self.curation.lock().unwrap_or_else(PoisonError::into_inner);
        let path = self.layout.sidecar(&id);
        let mut sidecar = Sidecar::read(&path)
            .map_err(|e| ServiceError::Io(e.to_string()))?
            .unwrap_or_else(|| Sidecar::blank(&id, self.layout.name()));
        taco_dataset::sidecar::apply_curation(edit, &mut sidecar)
            .map_err(|e| ServiceError::BadRequest(e.to_string()))?;
        sidecar
            .write(&path)
            .map_err(|e| ServiceError::Io(e.to_string()))?;
        tracing::info!(episode = %id, "curation saved");
        serde_json::to_vec(&sidecar).map_err(|e| ServiceError::Io(e.to_string()))
    }

    /// The sidecar of an episode, as its JSON.
    pub fn sidecar(&self, id: &str) -> Result<Vec<u8>, ServiceError> {
        let id: EpisodeId = id
            .parse()
            .map_err(|e: taco_dataset::EpisodeIdError| ServiceError::BadRequest(e.to_string()))?;
        match std::fs::read(self.layout.sidecar(&id)) {
            Ok(b) => Ok(b),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                Err(ServiceError::NotFound(format!("the sidecar of {id}")))
            }
            Err(e) => Err(ServiceError::Io(e.to_string())),
        }
    }
}
