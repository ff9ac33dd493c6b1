//! Where the files of a dataset live (DESIGN.md §6). Paths are built from parsed
//! [`EpisodeId`]s only, so no user-supplied string can escape the dataset directory.

use std::path::{Path, PathBuf};

use crate::EpisodeId;

/// The directory of one dataset: `<root>/<dataset>/`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DatasetLayout {
    dir: PathBuf,
    name: String,
}

impl DatasetLayout {
    pub fn new(root: &Path, dataset: &str) -> Result<Self, taco_proto::KeyError> {
        taco_proto::validate_id("dataset", dataset)?;
        if dataset.starts_with('.') {
            return Err(taco_proto::KeyError {
                kind: "dataset",
                id: dataset.to_owned(),
                reason: "must not start with '.'",
            });
        }
        Ok(Self {
            dir: root.join(dataset),
            name: dataset.to_owned(),
        })
    }

    /// The dataset's name (the last folder of [`DatasetLayout::dir`]).
    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn raw_dir(&self) -> PathBuf {
        self.dir.join("raw")
    }

    pub fn meta_dir(&self) -> PathBuf {
        self.dir.join("meta")
    }

    pub fn trash_dir(&self) -> PathBuf {
        self.dir.join("trash")
    }

    pub fn derived_dir(&self, rate_hz: u32) -> PathBuf {
        self.dir.join("derived").join(format!("{rate_hz}hz"))
    }

    pub fn raw(&self, id: &EpisodeId) -> PathBuf {
        self.raw_dir().join(format!("{id}.mcap"))
    }

    pub fn raw_partial(&self, id: &EpisodeId) -> PathBuf {
        self.raw_dir().join(format!("{id}.mcap.partial"))
    }

    pub fn sidecar(&self, id: &EpisodeId) -> PathBuf {
        self.meta_dir().join(format!("{id}.json"))
    }

    pub fn derived(&self, rate_hz: u32, id: &EpisodeId) -> PathBuf {
        self.derived_dir(rate_hz).join(format!("{id}.mcap"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_follow_the_design() {
        let l = DatasetLayout::new(Path::new("/data"), "play").unwrap();
        let id: EpisodeId = "20261213T235959Z-r1-0007".parse().unwrap();
        assert_eq!(
            l.raw(&id),
            Path::new("/data/play/raw/20261213T235959Z-r1-0007.mcap")
        );
        assert_eq!(
            l.raw_partial(&id),
            Path::new("/data/play/raw/20261213T235959Z-r1-0007.mcap.partial")
        );
        assert_eq!(
            l.sidecar(&id),
            Path::new("/data/play/meta/20261213T235959Z-r1-0007.json")
        );
        assert_eq!(
            l.derived(15, &id),
            Path::new("/data/play/derived/15hz/20261213T235959Z-r1-0007.mcap")
        );
        assert_eq!(l.name(), "play");
        assert!(DatasetLayout::new(Path::new("/data"), "..").is_err());
        assert!(DatasetLayout::new(Path::new("/data"), "a/b").is_err());
    }
}
