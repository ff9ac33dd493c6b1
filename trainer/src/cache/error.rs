//! What can go wrong building, opening and reading the training cache, each with its source.

use std::path::{Path, PathBuf};

use taco_dataset::derived;

#[derive(Debug, thiserror::Error)]
pub enum CacheError {
    #[error("{0} has no stats.json: derive the dataset first (`taco derive`)")]
    NotDerived(PathBuf),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// `stats.json` of the derived dataset does not read.
    #[error("{path}: {source}")]
    Stats {
        path: PathBuf,
        #[source]
        source: Box<derived::DerivedError>,
    },
    /// An array did not copy out of libtorch.
    #[error("{path}: {source}")]
    Tch {
        path: PathBuf,
        #[source]
        source: tch::TchError,
    },
    /// The cache's `meta.json` did not serialize.
    #[error("{path}: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("episode {episode}: {reason}")]
    Episode { episode: String, reason: String },
    /// A derived episode did not read (or a frame of it did not fit the cache).
    #[error("episode {episode}: {source}")]
    EpisodeRead {
        episode: String,
        #[source]
        source: Box<derived::DerivedError>,
    },
    #[error("the dataset has no usable episodes: {0}")]
    Empty(String),
    #[error("cache {path} is damaged ({reason}); delete it to rebuild")]
    Damaged { path: PathBuf, reason: String },
    #[error("cache {path} is damaged ({source}); delete it to rebuild")]
    DamagedMeta {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("cache {path} is damaged ({source}); delete it to rebuild")]
    DamagedArray {
        path: PathBuf,
        #[source]
        source: ArrayError,
    },
}

/// Why an array of a cache cannot be mapped.
#[derive(Debug, thiserror::Error)]
pub enum ArrayError {
    #[error("unknown dtype {0}")]
    UnknownDtype(String),
    #[error("{file}: {source}")]
    Stat {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file} has {len} bytes, expected {expected}")]
    Size {
        file: String,
        len: u64,
        expected: u64,
    },
    #[error("{} is not UTF-8", .0.display())]
    NotUtf8(PathBuf),
    #[error(transparent)]
    Tch(#[from] tch::TchError),
}

/// Why a camera frame of a derived episode did not go into the cache (the source of the
/// episode's [`CacheError::EpisodeRead`]).
#[derive(Debug, thiserror::Error)]
pub enum FrameSinkError {
    #[error("{stream} frame {seq}: {source}")]
    Decode {
        stream: String,
        seq: u64,
        #[source]
        source: taco_dataset::frames::FrameError,
    },
    #[error("writing {}: {source}", .path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

pub(super) fn io(path: &Path) -> impl Fn(std::io::Error) -> CacheError + '_ {
    move |source| CacheError::Io {
        path: path.to_owned(),
        source,
    }
}
