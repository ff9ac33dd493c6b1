//! What the dashboard knows about episodes, one module per concern over the one [`Episodes`]
//! (its caches are shared by all of them):
//!
//! - [`list`]: the browser's rows (sidecar + cadence + quality flags) and the list's length
//!   statistics; [`motion`]: the motion figures behind the `still` / `jerky` flags;
//! - [`detail`]: one episode in full (channels, cameras, views, events);
//! - [`events`]: the events lane (teleop events, camera drops);
//! - [`series`]: time series of a view over a window, thinned; `scan` reads a whole file once
//!   in the background when a window is too big to read at once;
//! - [`camera`]: the frame of a camera stream at a time (decoded to JPEG by [`crate::frames`]);
//! - [`curation`]: edits written to the sidecar, one episode or many;
//! - [`download`]: the raw file, streamed, for Foxglove and Rerun.
//!
//! This module holds [`Episodes`] itself, the views, and what every concern needs: files opened
//! with their index, messages of a window, time origins and clock offsets.
//!
//! Time in every answer is seconds from the episode's start (the sidecar's `start_ns`, else the
//! raw file's first message), for the raw 30 Hz view and the derived views alike, so switching
//! views keeps the playback time.

use std::collections::VecDeque;
use std::sync::atomic::AtomicUsize;
use std::sync::{Arc, Mutex, PoisonError};

use taco_dataset::{EpisodeId, Sidecar};

use crate::error::ApiError;
use crate::frames::DepthRange;
use crate::mcap_index::{ChunkCache, McapIndex, Msg, ReadAt, spread};
use crate::store::{Listed, Opened, Store, check_dataset, parse_id};

pub mod camera;
pub mod curation;
pub mod detail;
pub mod download;
pub mod events;
pub mod list;
pub mod motion;
mod scan;
pub mod series;

pub use camera::{Frame, FrameQuery};
pub use curation::{BulkError, BulkReply, BulkRequest, CurationPatch, EpisodeRef};
pub use detail::{ChannelInfo, EpisodeDetail};
pub use events::{Events, TimelineEvent};
pub use list::{EpisodeList, EpisodeSummary, Histogram, ListStats, SHORT_S, length_histogram};
pub use motion::{JERKY_P99_M_S3, Motion, STILL_RANGE_M, motion_of};
pub use series::{ACTION_LABELS, ROBOT_OBS_LABELS, Series, SeriesGroup, SeriesQuery};

use scan::Scan;

/// Which file of an episode a request reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    /// The raw recording (30 Hz cameras).
    Raw,
    /// A derived dataset at this rate.
    Derived(u32),
}

impl View {
    pub fn parse(s: &str) -> Result<Self, ApiError> {
        if s == "raw" {
            return Ok(Self::Raw);
        }
        s.strip_suffix("hz")
            .and_then(|r| r.parse().ok())
            .filter(|r| (1..=1000).contains(r))
            .map(Self::Derived)
            .ok_or_else(|| ApiError::BadRequest(format!("view {s:?} is not `raw` or `<n>hz`")))
    }

    pub fn name(self) -> String {
        match self {
            Self::Raw => "raw".into(),
            Self::Derived(r) => format!("{r}hz"),
        }
    }

    fn rel(self, id: &EpisodeId) -> String {
        match self {
            Self::Raw => format!("raw/{id}.mcap"),
            Self::Derived(r) => format!("derived/{r}hz/{id}.mcap"),
        }
    }

    /// The camera stream (`static/rgb`) of a channel topic of this view's file.
    fn stream_of(self, topic: &str) -> Option<String> {
        match self {
            Self::Raw => {
                let rest = topic.split_once("/camera/")?.1;
                (rest.ends_with("/rgb") || rest.ends_with("/depth")).then(|| rest.to_owned())
            }
            Self::Derived(_) => topic.strip_prefix("camera/").map(str::to_owned),
        }
    }
}

/// Bounded map of recently used values (indexes, motion figures).
#[derive(Debug)]
struct Lru<V> {
    entries: Mutex<VecDeque<(String, V)>>,
    cap: usize,
}

impl<V: Clone> Lru<V> {
    fn new(cap: usize) -> Self {
        Self {
            entries: Mutex::new(VecDeque::new()),
            cap,
        }
    }

    fn get(&self, key: &str) -> Option<V> {
        let mut e = self.entries.lock().unwrap_or_else(PoisonError::into_inner);
        let pos = e.iter().position(|(k, _)| k == key)?;
        let entry = e.remove(pos)?;
        let v = entry.1.clone();
        e.push_back(entry);
        Some(v)
    }

    fn put(&self, key: String, v: V) {
        let mut e = self.entries.lock().unwrap_or_else(PoisonError::into_inner);
        e.retain(|(k, _)| *k != key);
        e.push_back((key, v));
        while e.len() > self.cap {
            e.pop_front();
        }
    }
}

/// The dashboard's episode logic over a [`Store`].
#[derive(Debug)]
pub struct Episodes {
    store: Store,
    chunks: ChunkCache,
    indexes: Lru<Arc<McapIndex>>,
    motion: Lru<Option<Motion>>,
    /// The depth colour range of each depth stream of a file, from its first frame.
    depth_ranges: Lru<Option<DepthRange>>,
    /// Receive-minus-producer clock offset of each raw file.
    offsets: Lru<i64>,
    /// Time origin of each raw file version (from its sidecar).
    origins: Lru<u64>,
    /// Whole-file series scans, per file version and view.
    scans: Lru<Scan>,
    /// Scans running now.
    scanning: Arc<AtomicUsize>,
    /// Serialises sidecar read-modify-writes (a bulk edit and a single edit of one episode).
    curation: Mutex<()>,
}

/// An opened episode file with its index.
#[derive(Clone)]
struct File {
    opened: Opened,
    index: Arc<McapIndex>,
}

impl File {
    fn read(&self) -> &dyn ReadAt {
        self.opened.file.as_ref()
    }
}

// Differences are taken in integers: an f64 near 1.8e18 ns resolves only ~256 ns.
fn secs(t_ns: u64, origin_ns: u64) -> f64 {
    (i128::from(t_ns) - i128::from(origin_ns)) as f64 / 1e9
}

fn to_ns(t_s: f64, origin_ns: u64) -> u64 {
    if !t_s.is_finite() {
        return origin_ns;
    }
    let d = (t_s * 1e9).round().clamp(i64::MIN as f64, i64::MAX as f64) as i64;
    origin_ns.saturating_add_signed(d)
}

/// The time origin of an episode: its sidecar's start, else the raw file's first message.
fn origin_of(sidecar: Option<&Sidecar>, raw: &McapIndex) -> u64 {
    sidecar
        .map(|s| s.start_ns)
        .filter(|t| *t > 0)
        .unwrap_or(raw.start_ns)
}

/// The rate of the raw recording: the first camera channel's target in the cadence report;
/// for a recording without cameras (an OGBench episode at 20 Hz), the robot state's target;
/// else 30 Hz, the collector's default.
fn raw_camera_hz(cadence: Option<&taco_dataset::cadence::Cadence>) -> f64 {
    let Some(c) = cadence else {
        return 30.0;
    };
    let target_of = |wanted: &dyn Fn(&str) -> bool| {
        c.channels
            .iter()
            .filter(|(t, _)| wanted(t))
            .find_map(|(_, ch)| ch.target_hz)
    };
    target_of(&|t| View::Raw.stream_of(t).is_some())
        .or_else(|| target_of(&|t| t.ends_with("/robot/state")))
        .unwrap_or(30.0)
}

impl Episodes {
    pub fn new(store: Store) -> Self {
        Self {
            store,
            chunks: ChunkCache::default(),
            indexes: Lru::new(64),
            motion: Lru::new(4096),
            depth_ranges: Lru::new(1024),
            offsets: Lru::new(1024),
            origins: Lru::new(1024),
            scans: Lru::new(4),
            scanning: Arc::default(),
            curation: Mutex::new(()),
        }
    }

    pub fn store(&self) -> &Store {
        &self.store
    }

    fn open(&self, dataset: &str, id: &EpisodeId, view: View) -> Result<File, ApiError> {
        let opened = self.store.open(dataset, &view.rel(id))?;
        let index = match self.indexes.get(&opened.key) {
            Some(i) => i,
            None => {
                let i = Arc::new(McapIndex::read(opened.file.as_ref())?);
                self.indexes.put(opened.key.clone(), Arc::clone(&i));
                i
            }
        };
        Ok(File { opened, index })
    }

    /// Messages of `channels` within `[from_ns, to_ns]` in time order, from every chunk that
    /// holds them, or from an even sample of those chunks when there are more than
    /// `max_messages` in the window or more than `max_chunks` chunks (the flag says which).
    fn messages(
        &self,
        file: &File,
        channels: &[u16],
        from_ns: u64,
        to_ns: u64,
        max_messages: usize,
        max_chunks: usize,
    ) -> Result<(Vec<Vec<Msg>>, bool), ApiError> {
        let all = file.index.chunks_with(channels, 0, u64::MAX);
        let total: u64 = channels
            .iter()
            .filter_map(|id| file.index.channels.get(id))
            .map(|c| c.messages)
            .sum();
        let per_chunk = (total as f64 / all.len().max(1) as f64).max(1.0);
        let window = file.index.chunks_with(channels, from_ns, to_ns);
        let budget =
            ((max_messages as f64 / per_chunk).ceil() as usize).clamp(2, max_chunks.max(2));
        let picked = spread(&window, budget);
        let complete = picked.len() == window.len();
        let mut runs = Vec::with_capacity(picked.len());
        for i in picked {
            let msgs = self
                .chunks
                .get(&file.opened.key, &file.index, file.read(), i)?;
            let mut run: Vec<Msg> = msgs
                .iter()
                .filter(|m| channels.contains(&m.channel_id))
                .filter(|m| (from_ns..=to_ns).contains(&m.log_time_ns))
                .cloned()
                .collect();
            run.sort_by_key(|m| m.log_time_ns);
            runs.push(run);
        }
        Ok((runs, complete))
    }

    fn channel_ending(index: &McapIndex, suffix: &str) -> Option<u16> {
        index
            .channels
            .values()
            .find(|c| c.topic.ends_with(suffix))
            .map(|c| c.id)
    }

    fn listed(&self, dataset: &str, id: &str) -> Result<Listed, ApiError> {
        check_dataset(dataset)?;
        let id = parse_id(id)?;
        if !self.store.datasets().iter().any(|d| d == dataset) {
            return Err(ApiError::NotFound(format!("dataset {dataset}")));
        }
        self.store.episode(dataset, &id)
    }

    /// The time origin of an episode: its sidecar's start, else the raw file's first message.
    /// Remembered per raw file version once the sidecar gives it: every frame request needs it,
    /// and a sidecar read per frame (a query per frame over `--remote`) is not.
    fn origin_ns(&self, listed: &Listed) -> Result<u64, ApiError> {
        let raw = self.open(&listed.dataset, &listed.id, View::Raw)?;
        if let Some(o) = self.origins.get(&raw.opened.key) {
            return Ok(o);
        }
        let sidecar = self.store.sidecar(&listed.dataset, &listed.id)?;
        let origin = origin_of(sidecar.as_ref(), &raw.index);
        if sidecar.is_some_and(|s| s.start_ns > 0) {
            self.origins.put(raw.opened.key.clone(), origin);
        }
        Ok(origin)
    }

    fn view_of(listed: &Listed, view: Option<&str>) -> Result<View, ApiError> {
        let view = View::parse(view.unwrap_or("raw"))?;
        if let View::Derived(r) = view
            && !listed.derived_rates_hz.contains(&r)
        {
            return Err(ApiError::NotFound(format!(
                "episode {} has no {r} Hz derived file (run `taco derive --rate-hz {r}`)",
                listed.id
            )));
        }
        Ok(view)
    }

    /// How much later the raw file's receive clock (`log_time`) reads than the producers'
    /// stamps (`publish_time`), median over the first chunk's robot states: derived files are
    /// on the producers' clock, and this puts them on the raw file's, so that switching views
    /// keeps the time even when the robot's clock is another machine's.
    fn clock_offset_ns(&self, raw: &File) -> Result<i64, ApiError> {
        if let Some(o) = self.offsets.get(&raw.opened.key) {
            return Ok(o);
        }
        let mut offset = 0;
        if let Some(state) = Self::channel_ending(&raw.index, "/robot/state")
            && let Some(i) = raw.index.chunks_after(state, 0).next()
        {
            let msgs = self
                .chunks
                .get(&raw.opened.key, &raw.index, raw.read(), i)?;
            let mut d: Vec<i64> = msgs
                .iter()
                .filter(|m| m.channel_id == state)
                .map(|m| {
                    let d = i128::from(m.log_time_ns) - i128::from(m.publish_time_ns);
                    d.clamp(i128::from(i64::MIN), i128::from(i64::MAX)) as i64
                })
                .collect();
            d.sort_unstable();
            offset = d.get(d.len() / 2).copied().unwrap_or(0);
        }
        self.offsets.put(raw.opened.key.clone(), offset);
        Ok(offset)
    }

    /// The offset to add to a view's times (0 for raw).
    fn view_offset_ns(&self, listed: &Listed, view: View) -> Result<i64, ApiError> {
        match view {
            View::Raw => Ok(0),
            View::Derived(_) => {
                let raw = self.open(&listed.dataset, &listed.id, View::Raw)?;
                self.clock_offset_ns(&raw)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn views_parse_and_name_streams() {
        assert_eq!(View::parse("raw").unwrap(), View::Raw);
        assert_eq!(View::parse("15hz").unwrap(), View::Derived(15));
        assert!(View::parse("../x").is_err() && View::parse("0hz").is_err());
        assert_eq!(
            View::Raw.stream_of("taco/r1/camera/static/rgb").as_deref(),
            Some("static/rgb")
        );
        assert_eq!(
            View::Raw.stream_of("taco/r1/camera/static/calibration"),
            None
        );
        assert_eq!(
            View::Derived(15)
                .stream_of("camera/gripper/depth")
                .as_deref(),
            Some("gripper/depth")
        );
    }

    #[test]
    fn the_raw_rate_is_the_cameras_else_the_states_else_30_hz() {
        use taco_dataset::cadence::{Cadence, ChannelCadence};
        let channel = |hz| ChannelCadence {
            target_hz: Some(hz),
            ..ChannelCadence::default()
        };
        let mut c = Cadence::default();
        c.channels
            .insert("taco/r1/robot/state".into(), channel(20.0));
        assert_eq!(raw_camera_hz(Some(&c)), 20.0, "no camera: the state's rate");
        c.channels
            .insert("taco/r1/camera/static/rgb".into(), channel(15.0));
        assert_eq!(raw_camera_hz(Some(&c)), 15.0);
        assert_eq!(raw_camera_hz(None), 30.0);
        assert_eq!(raw_camera_hz(Some(&Cadence::default())), 30.0);
    }
}
