//! What the dashboard knows about episodes: the browser's rows (sidecar + cadence + motion
//! quality flags), one episode's detail (channels, cameras, events), its time series and frames
//! read on demand through the MCAP index, and curation edits written to the sidecar.
//!
//! Time in every answer is seconds from the episode's start (the sidecar's `start_ns`, else the
//! raw file's first message), for the raw 30 Hz view and the derived views alike, so switching
//! views keeps the playback time.

use std::collections::{BTreeMap, VecDeque};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, PoisonError};

use serde::{Deserialize, Serialize};
use taco_dataset::{EpisodeId, Sidecar};
use taco_proto::conventions::robot_obs;
use taco_proto::{CurationEdit, DerivedStep, EeCommand, RobotState, TeleopEvent, WireMessage};

use crate::error::ApiError;
use crate::frames::{self, DepthRange};
use crate::mcap_index::{ChunkCache, McapIndex, Msg, ReadAt};
use crate::store::{Listed, Opened, Store, check_dataset, parse_id};

/// Shorter episodes are flagged `short`, seconds.
pub const SHORT_S: f64 = 3.0;
/// An episode whose TCP stays within this box (each axis) and whose gripper does not move is
/// `still`, metres.
pub const STILL_RANGE_M: f64 = 0.02;
/// An episode whose 99th-percentile TCP jerk exceeds this is `jerky`, m/s³.
pub const JERKY_P99_M_S3: f64 = 400.0;
/// Chunks read to judge motion (evenly spread; all of them for short episodes).
const QUALITY_CHUNKS: usize = 24;
/// Chunks read for the events lane before it is sampled (and a background scan reads all).
const EVENT_CHUNKS: usize = 32;
/// Camera gaps longer than this many periods are drawn as drops.
const DROP_PERIODS: f64 = 1.5;
/// Most drop events listed for one episode.
const MAX_DROP_EVENTS: usize = 500;
/// Frames a depth stream's colour range is taken from.
const DEPTH_RANGE_FRAMES: usize = 3;
/// Most chunks decompressed for one sampled series answer (~0.3 s on a laptop core).
const SAMPLE_CHUNKS: usize = 64;
/// Most series points asked for in one request.
const MAX_POINTS: usize = 20_000;

/// Labels of `robot_obs` (CALVIN layout).
pub const ROBOT_OBS_LABELS: [&str; 15] = [
    "tcp_x",
    "tcp_y",
    "tcp_z",
    "tcp_rx",
    "tcp_ry",
    "tcp_rz",
    "gripper_width",
    "j1",
    "j2",
    "j3",
    "j4",
    "j5",
    "j6",
    "j7",
    "gripper_action",
];
/// Labels of absolute and relative actions.
pub const ACTION_LABELS: [&str; 7] = ["x", "y", "z", "rx", "ry", "rz", "gripper"];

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

/// One row of the episode browser.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeSummary {
    pub dataset: String,
    pub id: String,
    pub robot: String,
    pub start_ns: u64,
    pub start_utc: String,
    pub date: String,
    pub duration_s: f64,
    pub frames: u64,
    pub bytes: u64,
    pub achieved_hz: Option<f64>,
    pub target_hz: Option<f64>,
    pub drops: u64,
    pub skew_ms: Option<f64>,
    pub tags: Vec<String>,
    pub success: Option<bool>,
    pub notes: String,
    pub excluded: bool,
    pub incomplete: bool,
    pub flags: Vec<String>,
    pub cadence_flags: Vec<String>,
    pub derived_rates_hz: Vec<u32>,
    /// Why the episode cannot be read, if it cannot.
    pub error: Option<String>,
    /// Motion figures behind the `still` / `jerky` flags.
    pub motion: Option<Motion>,
}

/// How the TCP moved, from the robot states of (a sample of) the episode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Motion {
    /// Largest extent of the TCP positions along one axis, m.
    pub tcp_range_m: f64,
    pub gripper_range_m: f64,
    /// 99th percentile of |jerk| between consecutive states, m/s³.
    pub jerk_p99_m_s3: f64,
    pub states_read: u64,
}

/// The episode browser's answer.
#[derive(Debug, Clone, Serialize)]
pub struct EpisodeList {
    pub episodes: Vec<EpisodeSummary>,
    pub stats: ListStats,
}

#[derive(Debug, Clone, Serialize)]
pub struct ListStats {
    pub count: usize,
    pub total_hours: f64,
    pub histogram: Histogram,
}

#[derive(Debug, Clone, Serialize)]
pub struct Histogram {
    pub edges_s: Vec<f64>,
    pub counts: Vec<u64>,
}

/// A histogram of episode lengths with round bin widths.
pub fn length_histogram(durations_s: &[f64]) -> Histogram {
    let ok = |d: f64| if d.is_finite() && d > 0.0 { d } else { 0.0 };
    let max = durations_s.iter().copied().map(ok).fold(0.0, f64::max);
    let mut width = [
        1.0, 2.0, 5.0, 10.0, 15.0, 30.0, 60.0, 120.0, 300.0, 600.0, 1800.0,
    ]
    .into_iter()
    .find(|w| max / w <= 12.0)
    .unwrap_or(3600.0);
    while max / width > 12.0 {
        width *= 2.0;
    }
    let bins = ((max / width).floor() as usize + 1).max(1);
    let mut counts = vec![0; bins];
    for d in durations_s {
        let b = ((ok(*d) / width).floor() as usize).min(bins - 1);
        counts[b] += 1;
    }
    Histogram {
        edges_s: (0..=bins).map(|i| i as f64 * width).collect(),
        counts,
    }
}

/// An event on the episode's timeline.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TimelineEvent {
    pub t_s: f64,
    pub kind: String,
    pub label: String,
    pub detail: BTreeMap<String, String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ChannelInfo {
    pub topic: String,
    pub messages: u64,
    pub hz: Option<f64>,
    pub schema: String,
}

/// One episode in full.
#[derive(Debug, Clone, Serialize)]
pub struct EpisodeDetail {
    #[serde(flatten)]
    pub summary: EpisodeSummary,
    pub end_ns: u64,
    pub operator: Option<String>,
    pub calibration_id: Option<String>,
    pub source: String,
    pub views: Vec<String>,
    pub rates_hz: BTreeMap<String, f64>,
    pub cameras: BTreeMap<String, Vec<String>>,
    pub channels: Vec<ChannelInfo>,
    pub events: Vec<TimelineEvent>,
    /// False when the events lane was read from a sample of the file's chunks.
    pub events_complete: bool,
    pub cadence: Option<taco_dataset::cadence::Cadence>,
    pub salvage: Option<taco_dataset::sidecar::SalvageInfo>,
}

/// Query of a series request.
#[derive(Debug, Clone, Deserialize)]
pub struct SeriesQuery {
    pub view: Option<String>,
    pub from_s: Option<f64>,
    pub to_s: Option<f64>,
    pub max_points: Option<usize>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SeriesGroup {
    pub name: String,
    pub labels: Vec<String>,
    pub t_s: Vec<f64>,
    /// One column per label.
    pub values: Vec<Vec<Option<f64>>>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Series {
    pub view: String,
    pub from_s: f64,
    pub to_s: f64,
    /// False when the answer is a sample of the window (ask for a narrower one for detail).
    pub complete: bool,
    pub groups: Vec<SeriesGroup>,
}

/// Query of a frame request.
#[derive(Debug, Clone, Deserialize)]
pub struct FrameQuery {
    pub view: Option<String>,
    pub stream: String,
    pub t_s: f64,
    pub near_m: Option<f64>,
    pub far_m: Option<f64>,
}

/// A frame for the browser.
#[derive(Debug, Clone)]
pub struct Frame {
    pub jpeg: Vec<u8>,
    /// The frame's time from the episode's start.
    pub t_s: f64,
}

/// A curation edit: fields left out are unchanged.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CurationPatch {
    pub tags: Option<Vec<String>>,
    /// `null` clears the verdict; absent leaves it.
    #[serde(default, deserialize_with = "some_option")]
    pub success: Option<Option<bool>>,
    pub notes: Option<String>,
    pub excluded: Option<bool>,
    #[serde(default)]
    pub add_tags: Vec<String>,
    #[serde(default)]
    pub remove_tags: Vec<String>,
}

/// Tells `"field": null` (Some(None)) from an absent field (None).
fn some_option<'de, D, T>(d: D) -> Result<Option<Option<T>>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: Deserialize<'de>,
{
    Option::<T>::deserialize(d).map(Some)
}

/// An episode named in a bulk request.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq, Eq)]
pub struct EpisodeRef {
    pub dataset: String,
    pub id: String,
}

/// A bulk edit: `{"episodes": [...], ...the fields of a [`CurationPatch`]}`.
#[derive(Debug, Clone)]
pub struct BulkRequest {
    pub episodes: Vec<EpisodeRef>,
    pub patch: CurationPatch,
}

impl BulkRequest {
    /// Parses a bulk edit strictly: an unknown field (a typo) is an error, never ignored.
    pub fn from_json(mut v: serde_json::Value) -> Result<Self, ApiError> {
        let obj = v
            .as_object_mut()
            .ok_or_else(|| ApiError::BadRequest("a bulk edit is a JSON object".into()))?;
        let episodes = obj
            .remove("episodes")
            .ok_or_else(|| ApiError::BadRequest("a bulk edit names its `episodes`".into()))?;
        let episodes = serde_json::from_value(episodes)
            .map_err(|e| ApiError::BadRequest(format!("episodes: {e}")))?;
        let patch = serde_json::from_value(v).map_err(|e| ApiError::BadRequest(e.to_string()))?;
        Ok(Self { episodes, patch })
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct BulkError {
    pub dataset: String,
    pub id: String,
    pub error: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct BulkReply {
    pub updated: usize,
    pub errors: Vec<BulkError>,
}

impl CurationPatch {
    /// The edit as the dataset service takes it (`success: null` → `clear_success`).
    pub fn to_edit(&self, episode_id: &str) -> CurationEdit {
        CurationEdit {
            episode_id: episode_id.to_owned(),
            tags: self.tags.clone(),
            add_tags: self.add_tags.clone(),
            remove_tags: self.remove_tags.clone(),
            success: self.success.flatten(),
            clear_success: matches!(self.success, Some(None)),
            notes: self.notes.clone(),
            excluded: self.excluded,
        }
    }

    /// Applies the edit to a sidecar, validating every field first (nothing changes on error).
    pub fn apply(&self, s: &mut Sidecar) -> Result<(), ApiError> {
        let edit = self.to_edit(&s.episode_id);
        taco_dataset::sidecar::apply_curation(&edit, s)
            .map_err(|e| ApiError::BadRequest(e.to_string()))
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

fn utc_of(id: &EpisodeId) -> (String, String) {
    // `YYYYMMDDTHHMMSSZ` → ISO 8601 and the date.
    let s = id.start_utc();
    if s.len() == 16 && s.is_ascii() {
        let date = format!("{}-{}-{}", &s[0..4], &s[4..6], &s[6..8]);
        let iso = format!("{date}T{}:{}:{}Z", &s[9..11], &s[11..13], &s[13..15]);
        (iso, date)
    } else {
        (s.to_owned(), String::new())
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

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

fn percentile(mut xs: Vec<f64>, q: f64) -> f64 {
    if xs.is_empty() {
        return 0.0;
    }
    xs.sort_by(f64::total_cmp);
    let i = ((xs.len() - 1) as f64 * q).round() as usize;
    xs[i.min(xs.len() - 1)]
}

/// Motion figures from consecutive robot states (`runs`: states of one chunk each, in order;
/// jerk is only taken inside a run, never across a skipped stretch).
pub fn motion_of(runs: &[Vec<(u64, [f64; 3], f64)>]) -> Option<Motion> {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    let (mut g_lo, mut g_hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut jerks = Vec::new();
    let mut n = 0u64;
    for run in runs {
        for (_, p, g) in run {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
            g_lo = g_lo.min(*g);
            g_hi = g_hi.max(*g);
            n += 1;
        }
        for w in run.windows(4) {
            let dt: Vec<f64> = w
                .windows(2)
                .map(|p| (p[1].0 as f64 - p[0].0 as f64) / 1e9)
                .collect();
            if dt.iter().any(|d| *d <= 1e-4 || *d > 0.2) {
                continue;
            }
            let v: Vec<[f64; 3]> = (0..3)
                .map(|i| std::array::from_fn(|a| (w[i + 1].1[a] - w[i].1[a]) / dt[i]))
                .collect();
            let acc: Vec<[f64; 3]> = (0..2)
                .map(|i| {
                    let h = (dt[i] + dt[i + 1]) / 2.0;
                    std::array::from_fn(|a| (v[i + 1][a] - v[i][a]) / h)
                })
                .collect();
            let h = (dt[0] + 2.0 * dt[1] + dt[2]) / 4.0;
            let j: f64 = (0..3)
                .map(|a| ((acc[1][a] - acc[0][a]) / h).powi(2))
                .sum::<f64>()
                .sqrt();
            jerks.push(j);
        }
    }
    (n > 0).then(|| Motion {
        tcp_range_m: (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max),
        gripper_range_m: g_hi - g_lo,
        jerk_p99_m_s3: percentile(jerks, 0.99),
        states_read: n,
    })
}

/// Message times read per chunk: (the chunk's position among its channel's chunks, times).
pub type TimeRuns = Vec<(usize, Vec<u64>)>;

/// Most whole-file scans running at once.
const MAX_SCANS: usize = 2;

/// A running scan's place among [`MAX_SCANS`], given back when the scan thread ends (also when it
/// could not start).
#[derive(Debug)]
struct ScanSlot(Arc<AtomicUsize>);

impl Drop for ScanSlot {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

/// A whole-file series scan.
#[derive(Debug, Clone)]
enum Scan {
    Running,
    Failed,
    Done(Arc<ScanResult>),
}

/// What a whole-file scan read: the view's plot groups and (raw view) every teleop event.
#[derive(Debug)]
struct ScanResult {
    groups: Vec<SeriesGroup>,
    teleop_events: Vec<TimelineEvent>,
}

/// Timeline events of the teleop event messages among `msgs`.
fn teleop_events<'a>(msgs: impl Iterator<Item = &'a Msg>, origin: u64) -> Vec<TimelineEvent> {
    let mut out = Vec::new();
    for m in msgs {
        let Ok(e) = TeleopEvent::decode(&m.data) else {
            continue;
        };
        let kind = serde_json::to_value(e.kind)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_default();
        let mut label = kind.replace('_', " ");
        if !e.detail.is_empty() {
            let d: Vec<String> = e.detail.iter().map(|(k, v)| format!("{k}={v}")).collect();
            label = format!("{label} ({})", d.join(", "));
        }
        out.push(TimelineEvent {
            t_s: secs(m.log_time_ns, origin),
            kind,
            label,
            detail: e.detail,
        });
    }
    out
}

/// The events lane's answer.
#[derive(Debug, Clone, Serialize)]
pub struct Events {
    pub events: Vec<TimelineEvent>,
    /// False while teleop events come from a sample of the chunks (a background scan reads
    /// them all; ask again).
    pub complete: bool,
}

/// Sorts a group's samples by time (chunks may overlap in time).
fn sort_group(g: &mut SeriesGroup) {
    let mut order: Vec<usize> = (0..g.t_s.len()).collect();
    order.sort_by(|&a, &b| g.t_s[a].total_cmp(&g.t_s[b]));
    g.t_s = order.iter().map(|&i| g.t_s[i]).collect();
    for col in &mut g.values {
        *col = order.iter().map(|&i| col[i]).collect();
    }
}

/// The samples of `groups` within `[from_s, to_s]`, at most `max_points` per group (every
/// k-th, the last kept).
fn thin(groups: &[SeriesGroup], from_s: f64, to_s: f64, max_points: usize) -> Vec<SeriesGroup> {
    groups
        .iter()
        .map(|g| {
            let lo = g.t_s.partition_point(|t| *t < from_s);
            let hi = g.t_s.partition_point(|t| *t <= to_s);
            let n = hi.saturating_sub(lo);
            let stride = n.div_ceil(max_points.max(1)).max(1);
            let pick: Vec<usize> = (lo..hi)
                .filter(|i| (i - lo) % stride == 0 || *i + 1 == hi)
                .collect();
            SeriesGroup {
                name: g.name.clone(),
                labels: g.labels.clone(),
                t_s: pick.iter().map(|&i| g.t_s[i]).collect(),
                values: g
                    .values
                    .iter()
                    .map(|col| pick.iter().map(|&i| col[i]).collect())
                    .collect(),
            }
        })
        .collect()
}

/// The time origin of an episode: its sidecar's start, else the raw file's first message.
fn origin_of(sidecar: Option<&Sidecar>, raw: &McapIndex) -> u64 {
    sidecar
        .map(|s| s.start_ns)
        .filter(|t| *t > 0)
        .unwrap_or(raw.start_ns)
}

/// The rate of the raw cameras: the first camera channel's target in the cadence report,
/// else 30 Hz.
fn raw_camera_hz(cadence: Option<&taco_dataset::cadence::Cadence>) -> f64 {
    cadence
        .and_then(|c| {
            c.channels
                .iter()
                .filter(|(t, _)| View::Raw.stream_of(t).is_some())
                .find_map(|(_, ch)| ch.target_hz)
        })
        .unwrap_or(30.0)
}

/// Evenly spread picks of `k` out of `items` (all when `k ≥ len`).
fn spread<T: Copy>(items: &[T], k: usize) -> Vec<T> {
    if k >= items.len() {
        return items.to_vec();
    }
    let k = k.max(1);
    (0..k).map(|i| items[i * items.len() / k]).collect()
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

    /// Motion figures of an episode's raw file (cached per file version).
    fn motion(&self, file: &File) -> Option<Motion> {
        if let Some(m) = self.motion.get(&file.opened.key) {
            return m;
        }
        let m = (|| {
            let state = Self::channel_ending(&file.index, "/robot/state")?;
            let per_chunk = file.index.channels.get(&state)?.messages as usize
                / file.index.chunk_count().max(1);
            let (runs, _) = self
                .messages(
                    file,
                    &[state],
                    0,
                    u64::MAX,
                    QUALITY_CHUNKS * per_chunk.max(1),
                    QUALITY_CHUNKS,
                )
                .ok()?;
            let runs: Vec<Vec<(u64, [f64; 3], f64)>> = runs
                .iter()
                .map(|run| {
                    run.iter()
                        .filter_map(|m| RobotState::decode(&m.data).ok())
                        .map(|s| (s.stamp_ns, s.base_from_tcp.pos_m, s.gripper_width_m))
                        .filter(|(_, p, g)| p.iter().all(|v| v.is_finite()) && g.is_finite())
                        .collect()
                })
                .collect();
            motion_of(&runs)
        })();
        self.motion.put(file.opened.key.clone(), m);
        m
    }

    /// The browser row of one listed episode; a file that cannot be read gives a row with its
    /// error, never a failure of the whole list.
    pub fn summary(&self, listed: &Listed) -> EpisodeSummary {
        let (start_utc, date) = utc_of(&listed.id);
        let mut row = EpisodeSummary {
            dataset: listed.dataset.clone(),
            id: listed.id.to_string(),
            robot: listed.id.robot().to_owned(),
            start_ns: 0,
            start_utc,
            date,
            duration_s: 0.0,
            frames: 0,
            bytes: listed.raw_bytes,
            achieved_hz: None,
            target_hz: None,
            drops: 0,
            skew_ms: None,
            tags: Vec::new(),
            success: None,
            notes: String::new(),
            excluded: false,
            incomplete: listed.partial,
            flags: Vec::new(),
            cadence_flags: Vec::new(),
            derived_rates_hz: listed.derived_rates_hz.clone(),
            error: None,
            motion: None,
        };
        let mut errors = Vec::new();
        let sidecar = match self.store.sidecar(&listed.dataset, &listed.id) {
            Ok(s) => s,
            Err(e) => {
                errors.push(e.to_string());
                None
            }
        };
        if let Some(s) = &sidecar {
            row.start_ns = s.start_ns;
            row.duration_s = s.duration_s;
            row.tags.clone_from(&s.tags);
            row.success = s.success;
            row.notes.clone_from(&s.notes);
            row.excluded = s.excluded;
            row.incomplete |= s.incomplete;
            row.drops = s.dropped.values().sum();
            if let Some(c) = &s.cadence {
                row.cadence_flags.clone_from(&c.flags);
                row.skew_ms = c
                    .camera_skew
                    .iter()
                    .map(|k| k.p95_ms)
                    .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.max(v))));
                let mut worst: Option<(f64, f64, f64)> = None;
                for (topic, ch) in &c.channels {
                    if let Some(target) = ch.target_hz.filter(|t| *t > 0.0) {
                        row.drops += ch.missing_by_seq.max(ch.missing_by_stamp);
                        let ratio = ch.achieved_hz / target;
                        if worst.is_none_or(|w| ratio < w.0) {
                            worst = Some((ratio, ch.achieved_hz, target));
                        }
                        if row.frames == 0 && topic.ends_with("/rgb") {
                            row.frames = ch.messages;
                        }
                    }
                }
                if let Some((ratio, achieved, target)) = worst {
                    row.achieved_hz = Some(achieved);
                    row.target_hz = Some(target);
                    if ratio < taco_dataset::cadence::MIN_RATE_FRACTION {
                        row.flags.push("low_rate".into());
                    }
                }
            }
        }
        if listed.partial {
            errors.push(
                "only a .partial file: being recorded, or cut short by a crash (the collector \
                 salvages it at its next start)"
                    .into(),
            );
        } else {
            match self.open(&listed.dataset, &listed.id, View::Raw) {
                Ok(file) => {
                    if row.start_ns == 0 {
                        row.start_ns = file.index.start_ns;
                    }
                    if row.duration_s <= 0.0 {
                        row.duration_s = secs(file.index.end_ns, file.index.start_ns);
                    }
                    if row.frames == 0 {
                        row.frames = file
                            .index
                            .channels
                            .values()
                            .find(|c| View::Raw.stream_of(&c.topic).is_some())
                            .map_or(0, |c| c.messages);
                    }
                    row.motion = self.motion(&file);
                }
                Err(e) => errors.push(e.to_string()),
            }
        }
        if let Some(m) = row.motion {
            if m.tcp_range_m < STILL_RANGE_M && m.gripper_range_m < STILL_RANGE_M / 4.0 {
                row.flags.push("still".into());
            }
            if m.jerk_p99_m_s3 > JERKY_P99_M_S3 {
                row.flags.push("jerky".into());
            }
        }
        if row.duration_s < SHORT_S {
            row.flags.push("short".into());
        }
        if row.incomplete {
            row.flags.push("incomplete".into());
        }
        if row.excluded {
            row.flags.push("excluded".into());
        }
        if !errors.is_empty() {
            row.error = Some(errors.join("; "));
        }
        row
    }

    /// Every episode of every dataset, with the length statistics.
    pub fn list(&self) -> Result<EpisodeList, ApiError> {
        let mut episodes = Vec::new();
        for dataset in self.store.datasets() {
            for listed in self.store.episodes(&dataset)? {
                episodes.push(self.summary(&listed));
            }
        }
        let durations: Vec<f64> = episodes.iter().map(|e| e.duration_s).collect();
        Ok(EpisodeList {
            stats: ListStats {
                count: episodes.len(),
                total_hours: durations.iter().sum::<f64>() / 3600.0,
                histogram: length_histogram(&durations),
            },
            episodes,
        })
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

    /// One episode in full: `Broken` when its file cannot be read.
    pub fn detail(self: &Arc<Self>, dataset: &str, id: &str) -> Result<EpisodeDetail, ApiError> {
        let listed = self.listed(dataset, id)?;
        let summary = self.summary(&listed);
        if listed.partial {
            return Err(ApiError::Broken(summary.error.unwrap_or_default()));
        }
        let raw = self.open(dataset, &listed.id, View::Raw)?;
        let sidecar = self.store.sidecar(dataset, &listed.id)?;
        let origin = origin_of(sidecar.as_ref(), &raw.index);
        let cadence = sidecar.as_ref().and_then(|s| s.cadence.clone());
        let hz_of = |topic: &str| {
            cadence
                .as_ref()
                .and_then(|c| c.channels.get(topic))
                .map(|c| c.achieved_hz)
        };
        let channels = raw
            .index
            .channels
            .values()
            .map(|c| ChannelInfo {
                topic: c.topic.clone(),
                messages: c.messages,
                hz: hz_of(&c.topic),
                schema: c.schema.clone(),
            })
            .collect();
        let mut views = vec!["raw".to_owned()];
        let mut cameras = BTreeMap::new();
        let mut rates_hz = BTreeMap::new();
        let raw_cams = Self::cameras(&raw.index, View::Raw);
        let raw_rate = raw_camera_hz(cadence.as_ref());
        rates_hz.insert("raw".to_owned(), raw_rate);
        cameras.insert("raw".to_owned(), raw_cams);
        for &r in &listed.derived_rates_hz {
            let view = View::Derived(r);
            if let Ok(f) = self.open(dataset, &listed.id, view) {
                views.push(view.name());
                cameras.insert(view.name(), Self::cameras(&f.index, view));
                rates_hz.insert(view.name(), f64::from(r));
            }
        }
        let (events, events_complete) = self.events_of(&raw, origin, raw_rate)?;
        Ok(EpisodeDetail {
            end_ns: sidecar
                .as_ref()
                .map(|s| s.end_ns)
                .filter(|e| *e > 0)
                .unwrap_or(raw.index.end_ns),
            operator: sidecar.as_ref().and_then(|s| s.operator.clone()),
            calibration_id: sidecar.as_ref().and_then(|s| s.calibration_id.clone()),
            source: sidecar
                .as_ref()
                .map(|s| s.source.clone())
                .unwrap_or_default(),
            salvage: sidecar.as_ref().and_then(|s| s.salvage.clone()),
            summary,
            views,
            rates_hz,
            cameras,
            channels,
            events,
            events_complete,
            cadence,
        })
    }

    fn cameras(index: &McapIndex, view: View) -> Vec<String> {
        let mut out: Vec<String> = index
            .channels
            .values()
            .filter(|c| c.messages > 0)
            .filter_map(|c| view.stream_of(&c.topic))
            .collect();
        out.sort();
        out.dedup();
        out
    }

    /// The events lane: teleop events (engage, release, clamps, record start/stop…) and camera
    /// drops (gaps in the first camera's frame times, from the message indexes).
    fn events_of(
        self: &Arc<Self>,
        raw: &File,
        origin: u64,
        rate_hz: f64,
    ) -> Result<(Vec<TimelineEvent>, bool), ApiError> {
        let mut out = Vec::new();
        let mut complete = true;
        if let Some(ch) = Self::channel_ending(&raw.index, "/teleop/event") {
            let scan_key = format!("{}#{}", raw.opened.key, View::Raw.name());
            if let Some(Scan::Done(r)) = self.scans.get(&scan_key) {
                out.extend(r.teleop_events.iter().cloned());
            } else {
                let (runs, all) =
                    self.messages(raw, &[ch], 0, u64::MAX, EVENT_CHUNKS, EVENT_CHUNKS)?;
                complete &= all;
                out.extend(teleop_events(runs.iter().flatten(), origin));
                if !all {
                    let mut channels = Self::series_channels(View::Raw, &raw.index)?;
                    channels.push(ch);
                    self.start_scan(scan_key, raw.clone(), channels, View::Raw, origin, 0);
                }
            }
        }
        let camera = raw
            .index
            .channels
            .values()
            .find(|c| c.topic.ends_with("/rgb") && View::Raw.stream_of(&c.topic).is_some());
        if let Some(cam) = camera {
            // Every chunk's index locally (small reads); a bounded sample over the bus.
            let budget = if self.store.is_remote() { 256 } else { 50_000 };
            let (runs, all) = raw.index.message_times(raw.read(), cam.id, budget)?;
            complete &= all;
            let period_ns = 1e9 / rate_hz.max(1.0);
            let mut drops = 0;
            // Gaps inside a chunk, and across two chunks only when both were read and are
            // neighbours: a skipped stretch is not a drop.
            let mut pairs: Vec<(u64, u64)> = Vec::new();
            if all {
                let mut times: Vec<u64> =
                    runs.iter().flat_map(|(_, t)| t.iter().copied()).collect();
                times.sort_unstable();
                pairs.extend(times.windows(2).map(|w| (w[0], w[1])));
            }
            for (k, (pos, times)) in runs.iter().enumerate().filter(|_| !all) {
                pairs.extend(times.windows(2).map(|w| (w[0], w[1])));
                if let Some((next_pos, next)) = runs.get(k + 1)
                    && *next_pos == pos + 1
                    && let (Some(&a), Some(&b)) = (times.last(), next.first())
                {
                    pairs.push((a, b));
                }
            }
            for w in pairs {
                let w = [w.0, w.1];
                let gap = w[1].saturating_sub(w[0]) as f64;
                if gap > DROP_PERIODS * period_ns && drops < MAX_DROP_EVENTS {
                    let missing = (gap / period_ns).round() as u64 - 1;
                    let stream = View::Raw.stream_of(&cam.topic).unwrap_or_default();
                    out.push(TimelineEvent {
                        t_s: secs(w[0], origin),
                        kind: "drop".into(),
                        label: format!("{stream}: gap of {:.0} ms (~{missing} frames)", gap / 1e6),
                        detail: BTreeMap::from([
                            ("stream".to_owned(), stream),
                            ("gap_ms".to_owned(), format!("{:.1}", gap / 1e6)),
                        ]),
                    });
                    drops += 1;
                }
            }
        }
        out.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        Ok((out, complete))
    }

    /// The plot groups of `runs` (messages of a view's series channels), times in seconds
    /// from `origin` on the raw file's clock (`offset_ns` is added to derived stamps).
    fn decode_groups(
        view: View,
        index: &McapIndex,
        runs: &[Vec<Msg>],
        origin: u64,
        offset_ns: i64,
    ) -> Vec<SeriesGroup> {
        let group = |name: &str, labels: &[&str]| SeriesGroup {
            name: name.to_owned(),
            labels: labels.iter().map(|l| (*l).to_owned()).collect(),
            t_s: Vec::new(),
            values: vec![Vec::new(); labels.len()],
        };
        let push = |g: &mut SeriesGroup, t: f64, row: &[f64]| {
            g.t_s.push(t);
            for (col, v) in g.values.iter_mut().zip(row) {
                col.push(finite(*v));
            }
        };
        match view {
            View::Raw => {
                let state = Self::channel_ending(index, "/robot/state");
                let mut obs = group("robot_obs", &ROBOT_OBS_LABELS);
                let mut actions = group("actions", &ACTION_LABELS);
                let mut gripper = group("gripper", &["width_m", "action"]);
                for m in runs.iter().flatten() {
                    let t = secs(m.log_time_ns, origin);
                    if Some(m.channel_id) == state {
                        if let Ok(s) = RobotState::decode(&m.data) {
                            push(&mut obs, t, &robot_obs(&s));
                            let g = [s.gripper_width_m, f64::from(s.gripper_action)];
                            push(&mut gripper, t, &g);
                        }
                    } else if let Ok(c) = EeCommand::decode(&m.data) {
                        let e =
                            taco_proto::conventions::euler_xyz_from_quat(c.base_from_tcp.quat_xyzw);
                        let p = c.base_from_tcp.pos_m;
                        let g = f64::from(c.gripper_action);
                        push(&mut actions, t, &[p[0], p[1], p[2], e[0], e[1], e[2], g]);
                    }
                }
                vec![obs, actions, gripper]
            }
            View::Derived(_) => {
                let mut obs = group("robot_obs", &ROBOT_OBS_LABELS);
                let mut actions = group("actions", &ACTION_LABELS);
                let mut world = group("rel_actions_world", &ACTION_LABELS);
                let mut tcp = group("rel_actions_gripper", &ACTION_LABELS);
                let mut gripper = group("gripper", &["width_m", "action"]);
                for m in runs.iter().flatten() {
                    let Ok(s) = DerivedStep::decode(&m.data) else {
                        continue;
                    };
                    let t = secs(m.log_time_ns.saturating_add_signed(offset_ns), origin);
                    push(&mut obs, t, &s.robot_obs);
                    push(&mut actions, t, &s.actions);
                    push(&mut world, t, &s.rel_actions_world);
                    push(&mut tcp, t, &s.rel_actions_gripper);
                    let width = s.robot_obs.get(6).copied().unwrap_or(f64::NAN);
                    let action = s.actions.get(6).copied().unwrap_or(f64::NAN);
                    push(&mut gripper, t, &[width, action]);
                }
                vec![obs, actions, world, tcp, gripper]
            }
        }
    }

    /// The channels a view's plots come from.
    fn series_channels(view: View, index: &McapIndex) -> Result<Vec<u16>, ApiError> {
        Ok(match view {
            View::Raw => ["/robot/state", "/robot/cmd"]
                .into_iter()
                .filter_map(|s| Self::channel_ending(index, s))
                .collect(),
            View::Derived(_) => vec![
                index
                    .channel(taco_dataset::derived::STEP_TOPIC)
                    .map(|c| c.id)
                    .ok_or_else(|| ApiError::Broken("the derived file has no steps".into()))?,
            ],
        })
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

    /// The events lane alone (asked again while `complete` is false).
    pub fn events(self: &Arc<Self>, dataset: &str, id: &str) -> Result<Events, ApiError> {
        let listed = self.listed(dataset, id)?;
        if listed.partial {
            return Err(ApiError::Broken(format!(
                "episode {id} is only a .partial file"
            )));
        }
        let raw = self.open(dataset, &listed.id, View::Raw)?;
        let origin = self.origin_ns(&listed)?;
        let cadence = self
            .store
            .sidecar(dataset, &listed.id)?
            .and_then(|s| s.cadence);
        let rate = raw_camera_hz(cadence.as_ref());
        let (events, complete) = self.events_of(&raw, origin, rate)?;
        Ok(Events { events, complete })
    }

    /// Time series of one view over a window, at most `max_points` per group. Read from every
    /// chunk of the window when that fits the budget; else from chunks spread evenly over it
    /// (`complete: false`, each point still a real sample) while a background scan reads the
    /// whole file once — later requests are answered from it, complete, thinned to
    /// `max_points`.
    pub fn series(
        self: &Arc<Self>,
        dataset: &str,
        id: &str,
        q: &SeriesQuery,
    ) -> Result<Series, ApiError> {
        let listed = self.listed(dataset, id)?;
        let view = Self::view_of(&listed, q.view.as_deref())?;
        let origin = self.origin_ns(&listed)?;
        let offset = self.view_offset_ns(&listed, view)?;
        let file = self.open(dataset, &listed.id, view)?;
        let from_s = q
            .from_s
            .filter(|v| v.is_finite())
            .unwrap_or(f64::NEG_INFINITY);
        let to_s = q.to_s.filter(|v| v.is_finite()).unwrap_or(f64::INFINITY);
        if from_s > to_s {
            return Err(ApiError::BadRequest("from_s is after to_s".into()));
        }
        let max_points = q.max_points.unwrap_or(2000).clamp(10, MAX_POINTS);
        let (first_s, last_s) = (
            secs(file.index.start_ns, origin).min(0.0),
            secs(file.index.end_ns, origin),
        );
        let span = |groups| Series {
            view: view.name(),
            from_s: if from_s.is_finite() { from_s } else { first_s },
            to_s: if to_s.is_finite() { to_s } else { last_s },
            complete: true,
            groups,
        };
        let scan_key = format!("{}#{}", file.opened.key, view.name());
        if let Some(Scan::Done(all)) = self.scans.get(&scan_key) {
            return Ok(span(thin(&all.groups, from_s, to_s, max_points)));
        }
        let channels = Self::series_channels(view, &file.index)?;
        // The window in the view file's own clock.
        let shift = |t_s: f64, dflt: u64| {
            if t_s.is_finite() {
                to_ns(t_s, origin).saturating_add_signed(-offset)
            } else {
                dflt
            }
        };
        let (from_ns, to) = (shift(from_s, 0), shift(to_s, u64::MAX));
        let budget = if view == View::Raw {
            max_points * 2
        } else {
            max_points
        };
        let (runs, complete) =
            self.messages(&file, &channels, from_ns, to, budget, SAMPLE_CHUNKS)?;
        let groups = Self::decode_groups(view, &file.index, &runs, origin, offset);
        if !complete {
            let mut scan_channels = channels;
            if view == View::Raw {
                scan_channels.extend(Self::channel_ending(&file.index, "/teleop/event"));
            }
            self.start_scan(scan_key, file, scan_channels, view, origin, offset);
        }
        Ok(Series {
            complete,
            ..span(groups)
        })
    }

    /// Reads a view's whole series once in the background (one scan per file at a time).
    fn start_scan(
        self: &Arc<Self>,
        key: String,
        file: File,
        channels: Vec<u16>,
        view: View,
        origin: u64,
        offset: i64,
    ) {
        if self.scans.get(&key).is_some() {
            return;
        }
        // At most two scans at once (each keeps a core busy); a later request starts this one.
        if self
            .scanning
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| {
                (n < MAX_SCANS).then_some(n + 1)
            })
            .is_err()
        {
            return;
        }
        self.scans.put(key.clone(), Scan::Running);
        let slot = ScanSlot(Arc::clone(&self.scanning));
        // A weak handle: a dashboard that stops ends its scans.
        let me = Arc::downgrade(self);
        let failed_key = key.clone();
        let spawned = std::thread::Builder::new()
            .name("web-series-scan".into())
            .spawn(move || {
                let _slot = slot;
                let started = std::time::Instant::now();
                let all: Vec<usize> = file.index.chunks_with(&channels, 0, u64::MAX);
                let mut runs = Vec::with_capacity(all.len());
                for i in all {
                    if me.strong_count() == 0 {
                        return;
                    }
                    // Straight from the file: a whole-file scan must not evict playback's chunks.
                    match file.index.decode_chunk(file.read(), i) {
                        Ok(msgs) => runs.push(
                            msgs.into_iter()
                                .filter(|m| channels.contains(&m.channel_id))
                                .collect::<Vec<_>>(),
                        ),
                        Err(e) => {
                            tracing::warn!(file = %key, error = %e, "series scan failed");
                            if let Some(me) = me.upgrade() {
                                me.scans.put(key, Scan::Failed);
                            }
                            return;
                        }
                    }
                }
                let event_ch = Self::channel_ending(&file.index, "/teleop/event")
                    .filter(|_| view == View::Raw);
                let mut teleop = teleop_events(
                    runs.iter()
                        .flatten()
                        .filter(|m| Some(m.channel_id) == event_ch),
                    origin,
                );
                teleop.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
                for run in &mut runs {
                    run.retain(|m| Some(m.channel_id) != event_ch);
                }
                let mut groups = Self::decode_groups(view, &file.index, &runs, origin, offset);
                for g in &mut groups {
                    sort_group(g);
                }
                tracing::info!(
                    file = %key,
                    chunks = runs.len(),
                    seconds = started.elapsed().as_secs_f64(),
                    "series scan done"
                );
                if let Some(me) = me.upgrade() {
                    let result = ScanResult {
                        groups,
                        teleop_events: teleop,
                    };
                    me.scans.put(key, Scan::Done(Arc::new(result)));
                }
            });
        if spawned.is_err() {
            self.scans.put(failed_key, Scan::Failed);
        }
    }

    /// The frame of a camera stream at or just before `t_s` (the first frame before it starts).
    pub fn frame(&self, dataset: &str, id: &str, q: &FrameQuery) -> Result<Frame, ApiError> {
        let listed = self.listed(dataset, id)?;
        let view = Self::view_of(&listed, q.view.as_deref())?;
        if !q.t_s.is_finite() {
            return Err(ApiError::BadRequest("t_s must be a number".into()));
        }
        let origin = self.origin_ns(&listed)?;
        let offset = self.view_offset_ns(&listed, view)?;
        let file = self.open(dataset, &listed.id, view)?;
        let channel = file
            .index
            .channels
            .values()
            .find(|c| view.stream_of(&c.topic).as_deref() == Some(q.stream.as_str()))
            .ok_or_else(|| {
                ApiError::NotFound(format!("camera stream {:?} in {}", q.stream, view.name()))
            })?;
        let t = to_ns(q.t_s, origin).saturating_add_signed(-offset);
        let mut found: Option<Msg> = None;
        for i in file.index.chunks_before(channel.id, t) {
            let msgs = self
                .chunks
                .get(&file.opened.key, &file.index, file.read(), i)?;
            found = msgs
                .iter()
                .filter(|m| m.channel_id == channel.id && m.log_time_ns <= t)
                .max_by_key(|m| m.log_time_ns)
                .cloned();
            if found.is_some() {
                break;
            }
        }
        if found.is_none()
            && let Some(i) = file.index.chunks_after(channel.id, t).next()
        {
            let msgs = self
                .chunks
                .get(&file.opened.key, &file.index, file.read(), i)?;
            found = msgs
                .iter()
                .filter(|m| m.channel_id == channel.id)
                .min_by_key(|m| m.log_time_ns)
                .cloned();
        }
        let m = found.ok_or_else(|| ApiError::NotFound(format!("a frame of {}", q.stream)))?;
        let encoding = channel
            .metadata
            .get(taco_dataset::episode::ZENOH_ENCODING_KEY)
            .cloned()
            .unwrap_or_else(|| format!("application/protobuf;{}", channel.schema));
        // Colour streams need no range: no frames are decoded to find that out.
        let auto = if q.stream.ends_with("/depth") {
            self.depth_range(&file, channel.id, &encoding)?
                .unwrap_or_default()
        } else {
            DepthRange::default()
        };
        let range = DepthRange {
            near_m: q.near_m.filter(|v| v.is_finite()).unwrap_or(auto.near_m),
            far_m: q.far_m.filter(|v| v.is_finite()).unwrap_or(auto.far_m),
        };
        Ok(Frame {
            jpeg: frames::to_jpeg(&encoding, &m.data, range)?,
            t_s: secs(m.log_time_ns.saturating_add_signed(offset), origin),
        })
    }

    /// The colour range of a depth stream, fixed for the whole file (spanning a few frames
    /// spread over it) so that a colour means one distance throughout playback.
    fn depth_range(
        &self,
        file: &File,
        channel: u16,
        encoding: &str,
    ) -> Result<Option<DepthRange>, ApiError> {
        let key = format!("{}#{channel}", file.opened.key);
        if let Some(r) = self.depth_ranges.get(&key) {
            return Ok(r);
        }
        // A frame from the start, the middle and the end: a moving camera (the gripper's) sees
        // near and far during an episode.
        let mut range: Option<DepthRange> = None;
        let chunks = file.index.chunks_with(&[channel], 0, u64::MAX);
        for i in spread(&chunks, DEPTH_RANGE_FRAMES) {
            let msgs = self
                .chunks
                .get(&file.opened.key, &file.index, file.read(), i)?;
            let Some(m) = msgs.iter().find(|m| m.channel_id == channel) else {
                continue;
            };
            if let Some(r) = frames::depth_range_of(encoding, &m.data) {
                range = Some(match range {
                    None => r,
                    Some(o) => DepthRange {
                        near_m: o.near_m.min(r.near_m),
                        far_m: o.far_m.max(r.far_m),
                    },
                });
            }
        }
        self.depth_ranges.put(key, range);
        Ok(range)
    }

    /// Applies a curation edit to an episode's sidecar (written atomically) and returns its row.
    pub fn curate(
        &self,
        dataset: &str,
        id: &str,
        patch: &CurationPatch,
    ) -> Result<EpisodeSummary, ApiError> {
        let listed = self.listed(dataset, id)?;
        if listed.partial {
            // The recorder or the salvage writes this episode's sidecar when it finishes it;
            // an edit now would be overwritten.
            return Err(ApiError::Conflict(format!(
                "episode {id} is still being recorded (or awaits salvage): curate it once it \
                 is finished"
            )));
        }
        {
            let _one_writer = self.curation.lock().unwrap_or_else(PoisonError::into_inner);
            self.store.curate(dataset, &listed.id, patch)?;
        }
        tracing::info!(dataset, episode = id, "curation saved");
        Ok(self.summary(&listed))
    }

    /// A curation edit on many episodes; each one is written on its own (one failing does
    /// not stop the others).
    pub fn bulk(&self, req: &BulkRequest) -> Result<BulkReply, ApiError> {
        // An invalid edit is refused once, before any episode changes.
        req.patch.apply(&mut Sidecar::default())?;
        let mut updated = 0;
        let mut errors = Vec::new();
        for e in &req.episodes {
            match self.curate(&e.dataset, &e.id, &req.patch) {
                Ok(_) => updated += 1,
                Err(err) => errors.push(BulkError {
                    dataset: e.dataset.clone(),
                    id: e.id.clone(),
                    error: err.to_string(),
                }),
            }
        }
        Ok(BulkReply { updated, errors })
    }
}

impl McapIndex {
    /// The log times of every message of `channel`, from the message indexes after each chunk
    /// (no chunk is decompressed), one run per chunk read with its position among the
    /// channel's chunks; at most `max_chunks` chunks are read, evenly spread (the flag says
    /// whether all were).
    pub fn message_times(
        &self,
        file: &dyn ReadAt,
        channel: u16,
        max_chunks: usize,
    ) -> Result<(TimeRuns, bool), ApiError> {
        let all: Vec<usize> = self.chunks_with(&[channel], 0, u64::MAX);
        let positions: Vec<usize> = (0..all.len()).collect();
        let picked = spread(&positions, max_chunks);
        let mut runs = Vec::with_capacity(picked.len());
        for &pos in &picked {
            let Some((offset, len)) = self.message_index_span(all[pos], channel) else {
                continue;
            };
            let buf = file.read_at(offset, len)?;
            for record in mcap::read::LinearReader::sans_magic(&buf) {
                match record {
                    Ok(mcap::records::Record::MessageIndex(ix)) if ix.channel_id == channel => {
                        let mut times: Vec<u64> = ix.records.iter().map(|r| r.log_time).collect();
                        times.sort_unstable();
                        runs.push((pos, times));
                        break;
                    }
                    Ok(_) => continue,
                    Err(_) => break,
                }
            }
        }
        Ok((runs, picked.len() == all.len()))
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn histogram_bins_are_round_and_hold_every_episode() {
        let h = length_histogram(&[0.5, 8.1, 9.9, 31.0, 59.0]);
        assert_eq!(h.edges_s[1] - h.edges_s[0], 5.0);
        assert_eq!(h.counts.iter().sum::<u64>(), 5);
        assert_eq!(h.counts.len() + 1, h.edges_s.len());
        assert!(*h.edges_s.last().unwrap() > 59.0);
        let odd = length_histogram(&[1e300, f64::NAN, -3.0, 5.0]);
        assert!(odd.counts.len() <= 13 && odd.counts.iter().sum::<u64>() == 4);
        let empty = length_histogram(&[]);
        assert_eq!(empty.counts, vec![0]);
    }

    #[test]
    fn motion_tells_still_smooth_and_jerky_apart() {
        let dt = 33_333_333u64;
        let run = |f: &dyn Fn(f64) -> f64| -> Vec<(u64, [f64; 3], f64)> {
            (0..60)
                .map(|i| {
                    let t = i as f64 * dt as f64 / 1e9;
                    (i * dt, [f(t), 0.0, 0.0], 0.04)
                })
                .collect()
        };
        let still = motion_of(&[run(&|_| 0.3)]).unwrap();
        assert!(still.tcp_range_m < 1e-12 && still.jerk_p99_m_s3 < 1e-6);
        let smooth = motion_of(&[run(&|t| 0.3 + 0.1 * (t * 2.0).sin())]).unwrap();
        assert!(smooth.tcp_range_m > STILL_RANGE_M);
        assert!(smooth.jerk_p99_m_s3 < JERKY_P99_M_S3 / 10.0, "{smooth:?}");
        // A 1 cm tremor every other tick.
        let jerky = motion_of(&[run(&|t| 0.3 + 0.01 * ((t * 30.0).round() % 2.0))]).unwrap();
        assert!(jerky.jerk_p99_m_s3 > JERKY_P99_M_S3, "{jerky:?}");
        assert!(motion_of(&[]).is_none());
    }

    #[test]
    fn curation_patches_validate_before_changing_anything() {
        let mut s = Sidecar {
            tags: vec!["a".into()],
            success: Some(true),
            ..Sidecar::default()
        };
        let p: CurationPatch =
            serde_json::from_str(r#"{"add_tags": [" b ", "a"], "notes": "n"}"#).unwrap();
        p.apply(&mut s).unwrap();
        assert_eq!(s.tags, ["a", "b"]);
        assert_eq!(s.success, Some(true), "absent success is unchanged");
        let clear: CurationPatch = serde_json::from_str(r#"{"success": null}"#).unwrap();
        clear.apply(&mut s).unwrap();
        assert_eq!(s.success, None);
        let bad: CurationPatch =
            serde_json::from_str(r#"{"tags": ["ok", ""], "excluded": true}"#).unwrap();
        assert!(bad.apply(&mut s).is_err());
        assert!(!s.excluded && s.tags == ["a", "b"], "nothing changed");
        assert!(serde_json::from_str::<CurationPatch>(r#"{"colour": 1}"#).is_err());
    }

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
}
