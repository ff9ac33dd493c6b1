//! The events lane: teleop events (engage, release, clamps, record start/stop…) and camera
//! drops (gaps in the first camera's frame times, from the message indexes, so no frame is
//! decompressed). Teleop events are read from a sample of the chunks at first; a background
//! scan (`scan.rs`) reads them all, and the lane says when it is complete.

use std::collections::BTreeMap;
use std::sync::Arc;

use serde::Serialize;
use taco_proto::{TeleopEvent, WireMessage as _};

use super::scan::Scan;
use super::{Episodes, File, View, raw_camera_hz, secs};
use crate::error::ApiError;
use crate::mcap_index::Msg;

/// Chunks read for the events lane before it is sampled (and a background scan reads all).
const EVENT_CHUNKS: usize = 32;
/// Camera gaps longer than this many periods are drawn as drops.
const DROP_PERIODS: f64 = 1.5;
/// Most drop events listed for one episode.
const MAX_DROP_EVENTS: usize = 500;

/// An event on the episode's timeline.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TimelineEvent {
    pub t_s: f64,
    pub kind: String,
    pub label: String,
    pub detail: BTreeMap<String, String>,
}

/// Timeline events of the teleop event messages among `msgs`.
pub(super) fn teleop_events<'a>(
    msgs: impl Iterator<Item = &'a Msg>,
    origin: u64,
) -> Vec<TimelineEvent> {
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

impl Episodes {
    /// The events lane: teleop events (engage, release, clamps, record start/stop…) and camera
    /// drops (gaps in the first camera's frame times, from the message indexes).
    pub(super) fn events_of(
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
}
