//! `taco dataset pull`: mirrors a remote dataset into a local folder, verifying every file's
//! SHA-256 and resuming after an interruption.
//!
//! Per file of the remote manifest: a local copy with the same size and checksum is kept; else
//! the file is fetched in ranges into `<file>.pull-partial`, continuing from what an earlier,
//! interrupted pull left there, then verified and renamed into place. A partial whose bytes
//! turn out wrong (the remote file changed meanwhile) is fetched once more from the start.
//! Local files the remote no longer lists are left alone and counted.
//!
//! The transport is a [`Remote`]: the Zenoh one lives in [`crate::dataset_node`], tests also
//! use the local files directly.

use std::fs::OpenOptions;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use taco_dataset::DatasetLayout;
use taco_proto::{DatasetManifest, FileRange, ManifestFile};

use crate::dataset_service::{DatasetFiles, ServiceError, dataset_files, dataset_path};

/// Bytes asked for per range.
pub const PULL_CHUNK_BYTES: u64 = 4 << 20;

/// Why a pull stopped. What it fetched so far stays in the `.pull-partial` files.
#[derive(Debug, thiserror::Error)]
pub enum PullError {
    #[error("the remote dataset: {0}")]
    Remote(String),
    /// A dataset on this machine (a [`Remote`] for `&DatasetFiles`) refused a request.
    #[error("the remote dataset: {0}")]
    Local(#[source] ServiceError),
    /// The dataset service gave no answer (`path`: the file it refused, when it refused one).
    #[error("the remote dataset: {}{source}", file_prefix(.path.as_deref()))]
    Service {
        path: Option<String>,
        source: taco_bus::DatasetError,
    },
    #[error("{op} {path}: {source}")]
    Io {
        op: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(
        "{path}: checksum still wrong after fetching it again (remote {expected}, got {actual})"
    )]
    Checksum {
        path: String,
        expected: String,
        actual: String,
    },
    #[error("the manifest lists {0:?}, which is not a dataset file")]
    BadPath(String),
}

fn file_prefix(path: Option<&str>) -> String {
    path.map(|p| format!("{p}: ")).unwrap_or_default()
}

fn io_err(op: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> PullError {
    let path = path.to_owned();
    move |source| PullError::Io { op, path, source }
}

/// Where a dataset comes from.
pub trait Remote {
    fn manifest(&mut self) -> impl Future<Output = Result<DatasetManifest, PullError>>;
    fn range(
        &mut self,
        path: &str,
        range: FileRange,
    ) -> impl Future<Output = Result<Vec<u8>, PullError>>;
}

/// A dataset on this machine, as a [`Remote`] (a local mirror, and tests).
impl Remote for &DatasetFiles {
    async fn manifest(&mut self) -> Result<DatasetManifest, PullError> {
        Ok(DatasetFiles::manifest(self))
    }

    async fn range(&mut self, path: &str, range: FileRange) -> Result<Vec<u8>, PullError> {
        self.read_range(path, range).map_err(PullError::Local)
    }
}

/// Totals of a pull.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PullReport {
    pub files: u64,
    pub fetched: u64,
    pub unchanged: u64,
    pub bytes_fetched: u64,
    /// Bytes an interrupted pull had already fetched, used as they were.
    pub bytes_resumed: u64,
    /// Files fetched again because their first copy failed the checksum.
    pub refetched: u64,
    /// Local dataset files the remote does not list (kept).
    pub local_only: u64,
}

/// Progress of a pull: bytes done and in all, and the file being fetched.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PullProgress<'a> {
    pub bytes_done: u64,
    pub bytes_total: u64,
    pub file: &'a str,
}

fn partial_path(path: &Path) -> PathBuf {
    let mut p = path.as_os_str().to_owned();
    p.push(".pull-partial");
    PathBuf::from(p)
}

/// Mirrors `remote` into `local`.
pub async fn pull(
    remote: &mut impl Remote,
    local: &DatasetLayout,
    mut progress: impl FnMut(PullProgress<'_>),
) -> Result<PullReport, PullError> {
    let manifest = remote.manifest().await?;
    let total: u64 = manifest.files.iter().map(|f| f.bytes).sum();
    let mut report = PullReport {
        files: manifest.files.len() as u64,
        ..PullReport::default()
    };
    let mut done = 0u64;
    for file in &manifest.files {
        let path =
            dataset_path(local, &file.path).map_err(|_| PullError::BadPath(file.path.clone()))?;
        progress(PullProgress {
            bytes_done: done,
            bytes_total: total,
            file: &file.path,
        });
        if same_file(&path, file) {
            report.unchanged += 1;
        } else {
            fetch(remote, file, &path, &mut report, |n| {
                progress(PullProgress {
                    bytes_done: done + n,
                    bytes_total: total,
                    file: &file.path,
                });
            })
            .await?;
            report.fetched += 1;
        }
        done += file.bytes;
    }
    let listed: std::collections::BTreeSet<&str> =
        manifest.files.iter().map(|f| f.path.as_str()).collect();
    report.local_only = dataset_files(local)
        .iter()
        .filter(|p| !listed.contains(p.as_str()))
        .count() as u64;
    progress(PullProgress {
        bytes_done: total,
        bytes_total: total,
        file: "",
    });
    Ok(report)
}

fn same_file(path: &Path, file: &ManifestFile) -> bool {
    std::fs::metadata(path).is_ok_and(|m| m.len() == file.bytes)
        && crate::checksum::sha256_file(path).is_ok_and(|h| h == file.sha256)
}

async fn fetch(
    remote: &mut impl Remote,
    file: &ManifestFile,
    path: &Path,
    report: &mut PullReport,
    mut progress: impl FnMut(u64),
) -> Result<(), PullError> {
    let partial = partial_path(path);
    if let Some(dir) = partial.parent() {
        std::fs::create_dir_all(dir).map_err(io_err("creating", dir))?;
    }
    for attempt in 0..2 {
        let have = std::fs::metadata(&partial).map_or(0, |m| m.len());
        let start = if have <= file.bytes { have } else { 0 };
        if attempt == 0 {
            report.bytes_resumed += start;
        }
        let out = OpenOptions::new()
            .create(true)
            .write(true)
            .truncate(false)
            .open(&partial)
            .map_err(io_err("opening", &partial))?;
        out.set_len(start).map_err(io_err("truncating", &partial))?;
        let mut out = std::io::BufWriter::new(out);
        std::io::Seek::seek(&mut out, std::io::SeekFrom::Start(start))
            .map_err(io_err("seeking in", &partial))?;
        let mut offset = start;
        while offset < file.bytes {
            let len = (file.bytes - offset).min(PULL_CHUNK_BYTES);
            let bytes = remote.range(&file.path, FileRange { offset, len }).await?;
            if bytes.is_empty() {
                break; // the remote file got shorter: the checksum decides
            }
            out.write_all(&bytes).map_err(io_err("writing", &partial))?;
            offset += bytes.len() as u64;
            report.bytes_fetched += bytes.len() as u64;
            progress(offset);
        }
        let out = out
            .into_inner()
            .map_err(|e| e.into_error())
            .map_err(io_err("flushing", &partial))?;
        out.sync_all().map_err(io_err("syncing", &partial))?;
        drop(out);
        let actual = crate::checksum::sha256_file(&partial).map_err(io_err("reading", &partial))?;
        if actual == file.sha256 {
            std::fs::rename(&partial, path).map_err(io_err("renaming", &partial))?;
            return Ok(());
        }
        std::fs::remove_file(&partial).map_err(io_err("removing", &partial))?;
        if attempt == 1 {
            return Err(PullError::Checksum {
                path: file.path.clone(),
                expected: file.sha256.clone(),
                actual,
            });
        }
        report.refetched += 1;
    }
    Ok(())
}
