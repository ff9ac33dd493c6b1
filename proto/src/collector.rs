//! Collector side of the wire: its status, episode lifecycle events, and the catalog answered
//! by the dataset service (`taco/datasets/<dataset>/catalog`).

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::error::Invalid;
use crate::validate::{Validate, in_range, short_text};
use crate::wire::serde_message;

/// `taco/<robot>/collector/status`: 1 Hz.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CollectorStatus {
    pub stamp_ns: u64,
    pub seq: u64,
    pub recording: bool,
    pub dataset: String,
    pub episode_id: Option<String>,
    /// Messages waiting to be written, per channel topic.
    pub queue_depths: BTreeMap<String, u64>,
    /// Messages dropped because a queue was full, per channel topic, this episode.
    pub dropped: BTreeMap<String, u64>,
    /// Free space on the dataset volume, bytes.
    pub disk_free_bytes: Option<u64>,
    /// The last error that stopped or refused a recording.
    pub last_error: Option<String>,
    /// The running episode's cadence so far, per channel topic (empty when not recording).
    #[serde(default)]
    pub cadence: BTreeMap<String, LiveCadence>,
    /// The running episode's cadence flags so far (`<topic>: <reason>`).
    #[serde(default)]
    pub cadence_flags: Vec<String>,
}

/// One channel of the episode being recorded, as of the status.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LiveCadence {
    pub messages: u64,
    pub target_hz: Option<f64>,
    pub achieved_hz: f64,
    /// Frames missing so far, from sequence and stamp gaps.
    pub missing: u64,
    pub worst_gap_ms: f64,
}

impl Validate for CollectorStatus {
    fn validate(&self) -> Result<(), Invalid> {
        short_text("dataset", &self.dataset, 256)?;
        for (topic, c) in &self.cadence {
            short_text("cadence topic", topic, 1024)?;
            crate::validate::finite("cadence", &[c.achieved_hz, c.worst_gap_ms])?;
        }
        if let Some(e) = &self.last_error {
            short_text("last_error", e, 4096)?;
        }
        Ok(())
    }
}
serde_message!(
    CollectorStatus,
    "taco.CollectorStatus",
    Json,
    Status,
    256 * 1024
);

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeEventKind {
    Started,
    Finalized,
    /// Recovered after a crash; the episode is marked incomplete.
    Salvaged,
    /// Moved to `trash/` (recoverable).
    Discarded,
}

/// Headline figures of an episode, sent with its events.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EpisodeSummary {
    pub duration_s: f64,
    pub message_count: u64,
    pub bytes: u64,
    pub incomplete: bool,
    /// Cadence or quality flags raised (e.g. `low_rate`, `gap`).
    pub flags: Vec<String>,
}

/// `taco/<robot>/collector/episode`: on event.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EpisodeEvent {
    pub stamp_ns: u64,
    pub seq: u64,
    pub kind: EpisodeEventKind,
    pub dataset: String,
    pub episode_id: String,
    pub summary: Option<EpisodeSummary>,
}

impl Validate for EpisodeEvent {
    fn validate(&self) -> Result<(), Invalid> {
        short_text("dataset", &self.dataset, 256)?;
        short_text("episode_id", &self.episode_id, 256)?;
        if let Some(s) = &self.summary {
            in_range("summary.duration_s", s.duration_s, 0.0, f64::MAX)?;
        }
        Ok(())
    }
}
serde_message!(EpisodeEvent, "taco.EpisodeEvent", Json, Reliable, 64 * 1024);

/// One episode in a dataset catalog.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CatalogEntry {
    pub episode_id: String,
    /// Size of the raw MCAP file, bytes.
    pub raw_bytes: u64,
    pub duration_s: Option<f64>,
    pub incomplete: bool,
    pub excluded: bool,
    /// Rates (Hz) for which a derived file exists.
    pub derived_rates_hz: Vec<u32>,
}

/// Reply of `taco/datasets/<dataset>/catalog`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DatasetCatalog {
    pub dataset: String,
    pub episodes: Vec<CatalogEntry>,
}

impl Validate for DatasetCatalog {
    fn validate(&self) -> Result<(), Invalid> {
        short_text("dataset", &self.dataset, 256)?;
        for (i, e) in self.episodes.iter().enumerate() {
            short_text(&format!("episodes[{i}].episode_id"), &e.episode_id, 256)?;
            if let Some(d) = e.duration_s {
                in_range(&format!("episodes[{i}].duration_s"), d, 0.0, f64::MAX)?;
            }
        }
        Ok(())
    }
}
serde_message!(
    DatasetCatalog,
    "taco.DatasetCatalog",
    Json,
    Reliable,
    32 << 20
);

/// One file of a dataset, as `taco/datasets/<dataset>/manifest` lists it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct ManifestFile {
    /// Path inside the dataset folder: `raw/<id>.mcap`, `meta/<id>.json`,
    /// `derived/<rate>hz/<id>.mcap` or `derived/<rate>hz/stats.json`.
    pub path: String,
    pub bytes: u64,
    /// SHA-256 of the content, lowercase hex.
    pub sha256: String,
}

/// Reply of `taco/datasets/<dataset>/manifest`: every file a mirror needs, with checksums.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DatasetManifest {
    pub dataset: String,
    pub files: Vec<ManifestFile>,
}

impl Validate for DatasetManifest {
    fn validate(&self) -> Result<(), Invalid> {
        short_text("dataset", &self.dataset, 256)?;
        for (i, f) in self.files.iter().enumerate() {
            short_text(&format!("files[{i}].path"), &f.path, 1024)?;
            if f.sha256.len() != 64 || !f.sha256.bytes().all(|b| b.is_ascii_hexdigit()) {
                return Err(Invalid::new(
                    format!("files[{i}].sha256"),
                    "must be 64 hex digits",
                ));
            }
        }
        Ok(())
    }
}
serde_message!(
    DatasetManifest,
    "taco.DatasetManifest",
    Json,
    Reliable,
    32 << 20
);

/// Largest byte range one `file/**` query may ask for.
pub const MAX_FILE_RANGE_BYTES: u64 = 8 << 20;

/// Request of `taco/datasets/<dataset>/file/<path>`: a byte range of a dataset file. The reply
/// is the bytes (`application/octet-stream`), shorter than `len` only at the end of the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct FileRange {
    pub offset: u64,
    pub len: u64,
}

impl Validate for FileRange {
    fn validate(&self) -> Result<(), Invalid> {
        if self.len == 0 || self.len > MAX_FILE_RANGE_BYTES {
            return Err(Invalid::new(
                "len",
                format!("is {}; must be in 1..={MAX_FILE_RANGE_BYTES}", self.len),
            ));
        }
        Ok(())
    }
}
serde_message!(FileRange, "taco.FileRange", Json, Reliable, 1024);

/// Most tags on one episode, and the longest tag and notes a curation edit may carry.
pub const MAX_TAGS: usize = 64;
pub const MAX_TAG_CHARS: usize = 64;
pub const MAX_NOTES_BYTES: usize = 64 * 1024;

/// Query of `taco/curation/<dataset>`: an edit of one episode's curation fields, applied by
/// the dataset service to the sidecar where the dataset lives (the dashboard over `--remote`).
/// Fields left out are unchanged; the reply is the sidecar's new JSON.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CurationEdit {
    pub episode_id: String,
    /// Replaces the tags.
    #[serde(default)]
    pub tags: Option<Vec<String>>,
    #[serde(default)]
    pub add_tags: Vec<String>,
    #[serde(default)]
    pub remove_tags: Vec<String>,
    #[serde(default)]
    pub success: Option<bool>,
    /// Clears the verdict (`success` is then ignored).
    #[serde(default)]
    pub clear_success: bool,
    #[serde(default)]
    pub notes: Option<String>,
    #[serde(default)]
    pub excluded: Option<bool>,
}

impl Validate for CurationEdit {
    fn validate(&self) -> Result<(), Invalid> {
        short_text("episode_id", &self.episode_id, 256)?;
        let tags = self
            .tags
            .iter()
            .flatten()
            .chain(&self.add_tags)
            .chain(&self.remove_tags);
        for t in tags {
            if t.trim().is_empty()
                || t.chars().count() > MAX_TAG_CHARS
                || t.chars().any(char::is_control)
            {
                return Err(Invalid::new(
                    "tags",
                    format!("{t:?} must be 1..={MAX_TAG_CHARS} printable characters"),
                ));
            }
        }
        if self.tags.as_ref().is_some_and(|t| t.len() > MAX_TAGS) || self.add_tags.len() > MAX_TAGS
        {
            return Err(Invalid::new("tags", format!("at most {MAX_TAGS}")));
        }
        if self
            .notes
            .as_ref()
            .is_some_and(|n| n.len() > MAX_NOTES_BYTES)
        {
            return Err(Invalid::new(
                "notes",
                format!("at most {MAX_NOTES_BYTES} bytes"),
            ));
        }
        Ok(())
    }
}
serde_message!(
    CurationEdit,
    "taco.CurationEdit",
    Json,
    Reliable,
    128 * 1024
);
