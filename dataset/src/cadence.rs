//! Honest cadence: what rate each channel of an episode really achieved, and where it did not.
//!
//! LeRobot stamps frames with `index / fps` whatever the real rate; here every message's own
//! stamp (`publish_time`) and sequence number are kept, and per channel the episode reports the
//! achieved rate, frames missing from sequence gaps (messages that carry a `seq`) and from
//! stamp gaps (images, which do not), the worst gap, and the skew between cameras. A channel
//! with a target rate is flagged below 95 % of it or with a gap over two periods; the episode
//! carries the union of its channels' flags. Pure arithmetic on stamps: the collector and the
//! simulator's generator feed it the same way.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::clock;

/// Below this fraction of its target rate a channel is flagged.
pub const MIN_RATE_FRACTION: f64 = 0.95;
/// A gap longer than this many periods flags the channel.
pub const MAX_GAP_PERIODS: f64 = 2.0;

/// The cadence of one channel over an episode.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ChannelCadence {
    pub messages: u64,
    /// The rate the producer is meant to run at, when the channel has one.
    pub target_hz: Option<f64>,
    /// Messages per second over the episode window.
    pub achieved_hz: f64,
    /// Frames missing from sequence-number gaps (0 for channels without a `seq`).
    pub missing_by_seq: u64,
    /// Frames missing from stamp gaps (a gap of k periods is k − 1 frames), with a target.
    pub missing_by_stamp: u64,
    /// Stamps that did not increase (a reordered or repeated message).
    pub non_increasing_stamps: u64,
    /// The longest time between consecutive stamps, ms (also from the window's start and to
    /// its end, so a channel that stopped early shows it).
    pub worst_gap_ms: f64,
    pub first_stamp_ns: Option<u64>,
    pub last_stamp_ns: Option<u64>,
    pub flags: Vec<String>,
    /// Set when the producer's clock disagreed with the recorder's beyond
    /// [`crate::clock::CLOCK_TOLERANCE_NS`] (a wall-clock step between the two processes'
    /// starts, or another machine's clock): the offsets of each stretch of the stream, ms, by
    /// which its stamps were mapped onto the recorder's clock before the gaps and the window
    /// were measured (the stamps above are then on the recorder's clock).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub clock_offsets_ms: Vec<f64>,
}

/// Skew between two cameras: for each frame of the first, the distance to the nearest frame
/// of the second, ms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Skew {
    pub between: [String; 2],
    pub pairs: u64,
    pub p50_ms: f64,
    pub p95_ms: f64,
    pub max_ms: f64,
}

/// The cadence of a whole episode.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Cadence {
    pub window_start_ns: u64,
    pub window_end_ns: u64,
    pub channels: BTreeMap<String, ChannelCadence>,
    pub camera_skew: Vec<Skew>,
    /// `<topic>: <reason>` for every flagged channel.
    pub flags: Vec<String>,
}

/// Name of the MCAP metadata record that holds an episode's cadence report.
pub const CADENCE_RECORD: &str = "cadence";

impl Cadence {
    pub fn flagged(&self) -> bool {
        !self.flags.is_empty()
    }

    /// The report as the content of its MCAP metadata record: the JSON under the key `json`.
    pub fn to_metadata(&self) -> BTreeMap<String, String> {
        let json = serde_json::to_string(self).unwrap_or_default();
        BTreeMap::from([("json".to_owned(), json)])
    }
}

#[derive(Debug, Clone, Default)]
struct Track {
    target_hz: Option<f64>,
    messages: u64,
    last_seq: Option<u64>,
    missing_by_seq: u64,
    non_increasing: u64,
    stamps: Vec<u64>,
    /// The recorder's receive time of each message, beside `stamps`.
    received: Vec<u64>,
}

/// Collects stamps while an episode is written; [`CadenceTracker::finish`] reports.
#[derive(Debug, Clone, Default)]
pub struct CadenceTracker {
    tracks: BTreeMap<String, Track>,
}

/// Whether a topic is a camera's RGB stream, whose frames are paired for the skew.
fn is_camera_rgb(topic: &str) -> bool {
    topic.contains("/camera/") && topic.ends_with("/rgb")
}

/// The target rate of a topic of DESIGN.md §4, from its key (`taco/r1/robot/state` → 30 Hz).
/// Commands (sent only while engaged), controller samples (the headset's rate), events,
/// slow streams and the viewers' transforms (`tf/*`, which follow the state and the commands)
/// have none: they are reported, never flagged.
pub fn default_target_hz(topic: &str) -> Option<f64> {
    let camera_stream =
        topic.contains("/camera/") && (topic.ends_with("/rgb") || topic.ends_with("/depth"));
    if camera_stream || topic.ends_with("/robot/state") || topic.ends_with("/sim/scene") {
        Some(30.0)
    } else if topic.ends_with("/teleop/status") {
        Some(10.0)
    } else {
        None
    }
}

impl CadenceTracker {
    pub fn new() -> Self {
        Self::default()
    }

    /// One message of `topic` with its producer stamp and, when it has one, its sequence
    /// number, stamped and received on one clock (generated play, a replay).
    pub fn observe(&mut self, topic: &str, stamp_ns: u64, seq: Option<u64>) {
        self.observe_received(topic, stamp_ns, stamp_ns, seq);
    }

    /// One message of `topic` with its producer's stamp, the recorder's receive time and,
    /// when it has one, its sequence number.
    pub fn observe_received(
        &mut self,
        topic: &str,
        stamp_ns: u64,
        received_ns: u64,
        seq: Option<u64>,
    ) {
        let track = self
            .tracks
            .entry(topic.to_owned())
            .or_insert_with(|| Track {
                target_hz: default_target_hz(topic),
                ..Track::default()
            });
        track.messages += 1;
        if let Some(s) = seq {
            if let Some(last) = track.last_seq
                && s > last + 1
            {
                track.missing_by_seq += s - last - 1;
            }
            track.last_seq = Some(s);
        }
        if track.stamps.last().is_some_and(|last| stamp_ns <= *last) {
            track.non_increasing += 1;
        }
        track.stamps.push(stamp_ns);
        track.received.push(received_ns);
    }

    /// The report for an episode recorded from `start_ns` to `end_ns`.
    pub fn finish(&self, start_ns: u64, end_ns: u64) -> Cadence {
        let mut cadence = Cadence {
            window_start_ns: start_ns,
            window_end_ns: end_ns,
            ..Cadence::default()
        };
        let window_s = end_ns.saturating_sub(start_ns) as f64 / 1e9;
        for (topic, t) in &self.tracks {
            let c = channel_cadence(t, start_ns, end_ns, window_s);
            for f in &c.flags {
                cadence.flags.push(format!("{topic}: {f}"));
            }
            cadence.channels.insert(topic.clone(), c);
        }
        let cameras: Vec<(&String, &Track)> = self
            .tracks
            .iter()
            .filter(|(topic, _)| is_camera_rgb(topic))
            .collect();
        for (i, (a, ta)) in cameras.iter().enumerate() {
            for (b, tb) in &cameras[i + 1..] {
                if let Some(s) = skew(a, &ta.stamps, b, &tb.stamps) {
                    cadence.camera_skew.push(s);
                }
            }
        }
        cadence
    }
}

fn channel_cadence(t: &Track, start_ns: u64, end_ns: u64, window_s: f64) -> ChannelCadence {
    let pairs: Vec<(u64, u64)> = t
        .stamps
        .iter()
        .copied()
        .zip(t.received.iter().copied())
        .collect();
    let offsets = clock::stream_offsets(&pairs);
    // The window is on the recorder's clock; a producer on another clock is measured on it.
    let mapped = offsets.iter().any(|o| o.abs() > clock::CLOCK_TOLERANCE_NS);
    let mut sorted: Vec<u64> = if mapped {
        pairs
            .iter()
            .zip(&offsets)
            .map(|(&(stamp, _), &o)| clock::on_receiver_clock(stamp, o))
            .collect()
    } else {
        t.stamps.clone()
    };
    sorted.sort_unstable();
    let achieved_hz = if window_s > 0.0 {
        t.messages as f64 / window_s
    } else {
        0.0
    };
    let period_ns = t.target_hz.filter(|hz| *hz > 0.0).map(|hz| 1e9 / hz);
    // Frames missing between messages: a gap of k periods is k − 1 frames.
    let inner_gaps = sorted.windows(2).map(|w| w[1] - w[0]);
    let missing_by_stamp = period_ns.map_or(0, |p| {
        inner_gaps
            .clone()
            .map(|gap| ((gap as f64 / p).round() as u64).saturating_sub(1))
            .sum()
    });
    // The worst gap also counts the window's start to the first message and the last to its
    // end: a camera that died mid-episode shows as one long gap.
    let edge_gaps = match (sorted.first(), sorted.last()) {
        (Some(&first), Some(&last)) => {
            [first.saturating_sub(start_ns), end_ns.saturating_sub(last)]
        }
        _ => [end_ns.saturating_sub(start_ns), 0],
    };
    let worst_gap_ns = inner_gaps.chain(edge_gaps).max().unwrap_or(0);
    let mut flags = Vec::new();
    if let Some(target) = t.target_hz {
        if achieved_hz < MIN_RATE_FRACTION * target {
            flags.push(format!(
                "low rate: {achieved_hz:.2} Hz of {target} Hz ({:.1} %)",
                100.0 * achieved_hz / target
            ));
        }
        if let Some(p) = period_ns
            && worst_gap_ns as f64 > MAX_GAP_PERIODS * p
        {
            flags.push(format!(
                "gap of {:.1} ms ({:.1} periods)",
                worst_gap_ns as f64 / 1e6,
                worst_gap_ns as f64 / p
            ));
        }
    }
    ChannelCadence {
        messages: t.messages,
        target_hz: t.target_hz,
        achieved_hz,
        missing_by_seq: t.missing_by_seq,
        missing_by_stamp,
        non_increasing_stamps: t.non_increasing,
        worst_gap_ms: worst_gap_ns as f64 / 1e6,
        first_stamp_ns: sorted.first().copied(),
        last_stamp_ns: sorted.last().copied(),
        flags,
        clock_offsets_ms: if mapped {
            clock::offsets_ms(&offsets)
        } else {
            Vec::new()
        },
    }
}

fn skew(a_name: &str, a: &[u64], b_name: &str, b: &[u64]) -> Option<Skew> {
    if a.is_empty() || b.is_empty() {
        return None;
    }
    let mut b_sorted = b.to_vec();
    b_sorted.sort_unstable();
    let mut d: Vec<u64> = a
        .iter()
        .map(|&t| {
            let i = b_sorted.partition_point(|&x| x < t);
            let after = b_sorted.get(i).map(|&x| x - t);
            let before = i.checked_sub(1).map(|j| t - b_sorted[j]);
            after.into_iter().chain(before).min().unwrap_or(u64::MAX)
        })
        .collect();
    d.sort_unstable();
    let q = |f: f64| d[((d.len() - 1) as f64 * f).round() as usize] as f64 / 1e6;
    Some(Skew {
        between: [a_name.to_owned(), b_name.to_owned()],
        pairs: d.len() as u64,
        p50_ms: q(0.5),
        p95_ms: q(0.95),
        max_ms: q(1.0),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const STATE: &str = "taco/r1/robot/state";
    const STATIC: &str = "taco/r1/camera/static/rgb";
    const GRIPPER: &str = "taco/r1/camera/gripper/rgb";

    #[test]
    fn a_steady_channel_is_clean() {
        let mut t = CadenceTracker::new();
        let period = 1_000_000_000 / 30;
        for i in 0..300u64 {
            t.observe(STATE, i * period, Some(i));
        }
        let c = t.finish(0, 300 * period);
        let s = &c.channels[STATE];
        assert!((s.achieved_hz - 30.0).abs() < 0.01, "{}", s.achieved_hz);
        assert_eq!((s.missing_by_seq, s.missing_by_stamp), (0, 0));
        assert!((s.worst_gap_ms - 33.333).abs() < 0.01);
        assert!(!c.flagged(), "{:?}", c.flags);
    }

    #[test]
    fn a_producer_on_another_clock_is_measured_on_the_recorders() {
        let period = 1_000_000_000 / 30;
        let hour = 3_600_000_000_000u64;
        let start = 2 * hour;
        // The producer started after the wall clock was stepped an hour back; the recorder
        // before. Received 1 ms after each stamp, on the recorder's clock.
        let mut t = CadenceTracker::new();
        for i in 0..300u64 {
            let stamp = start - hour + i * period;
            t.observe_received(STATE, stamp, stamp + hour + MS, Some(i));
        }
        let c = t.finish(start, start + 300 * period);
        assert!(!c.flagged(), "{:?}", c.flags);
        let s = &c.channels[STATE];
        assert_eq!(s.clock_offsets_ms, vec![3_600_001.0]);
        assert!((s.worst_gap_ms - 33.333).abs() < 1.01, "{}", s.worst_gap_ms);
        // Started again half-way, 0.2 s later, after a step of an hour forward: one stretch
        // each, no hour-long gap, and the 0.2 s restart is the one gap there was.
        let mut t = CadenceTracker::new();
        for i in 0..300u64 {
            let received = start + i * period + MS;
            let stamp = if i < 150 {
                received - MS
            } else {
                received - MS + 200 * MS + hour
            };
            let received = if i < 150 {
                received
            } else {
                received + 200 * MS
            };
            t.observe_received(STATE, stamp, received, Some(i % 150));
        }
        let c = t.finish(start, start + 300 * period + 200 * MS);
        let s = &c.channels[STATE];
        assert_eq!(s.clock_offsets_ms.len(), 2, "{s:?}");
        assert!((s.worst_gap_ms - 233.3).abs() < 1.01, "{}", s.worst_gap_ms);
        // Clocks that agree are read exactly as stamped.
        let mut t = CadenceTracker::new();
        for i in 0..300u64 {
            t.observe_received(STATE, i * period, i * period + 3 * MS, Some(i));
        }
        let c = t.finish(0, 300 * period);
        assert!(c.channels[STATE].clock_offsets_ms.is_empty());
        assert_eq!(c.channels[STATE].last_stamp_ns, Some(299 * period));
    }

    #[test]
    fn drops_gaps_and_low_rates_are_counted_and_flagged() {
        let mut t = CadenceTracker::new();
        let period = 1_000_000_000 / 30;
        // 300 ticks; seq 100..=109 never arrive (10 frames, a 11-period gap).
        for i in (0..300u64).filter(|i| !(100..110).contains(i)) {
            t.observe(STATE, i * period, Some(i));
        }
        let c = t.finish(0, 300 * period);
        let s = &c.channels[STATE];
        assert_eq!(s.missing_by_seq, 10);
        assert_eq!(s.missing_by_stamp, 10);
        assert!(
            (s.worst_gap_ms - 11.0 * 33.333).abs() < 0.1,
            "{}",
            s.worst_gap_ms
        );
        assert!((s.achieved_hz - 29.0).abs() < 0.01);
        assert_eq!(s.flags.len(), 1, "29 Hz is above 95 % of 30: {:?}", s.flags);
        assert!(c.flags[0].contains("gap of"), "{:?}", c.flags);

        // Every other frame missing: half rate, flagged for the rate and not for gaps (2 periods).
        let mut t = CadenceTracker::new();
        for i in (0..300u64).step_by(2) {
            t.observe(STATE, i * period, Some(i));
        }
        let c = t.finish(0, 300 * period);
        let s = &c.channels[STATE];
        assert_eq!(s.missing_by_seq, 149);
        assert_eq!(s.flags.len(), 1, "{:?}", s.flags);
        assert!(s.flags[0].starts_with("low rate"));
    }

    #[test]
    fn a_channel_that_stops_early_shows_the_gap_to_the_end() {
        let mut t = CadenceTracker::new();
        let period = 1_000_000_000 / 30;
        for i in 0..150u64 {
            t.observe(STATIC, i * period, None);
        }
        let c = t.finish(0, 300 * period);
        let s = &c.channels[STATIC];
        assert!(s.worst_gap_ms > 4900.0, "{}", s.worst_gap_ms);
        assert_eq!(s.missing_by_seq, 0);
        assert_eq!(s.flags.len(), 2, "{:?}", s.flags);
    }

    #[test]
    fn camera_skew_is_measured_between_nearest_frames() {
        let mut t = CadenceTracker::new();
        let period = 1_000_000_000 / 30;
        for i in 0..100u64 {
            t.observe(STATIC, i * period, None);
            // The gripper camera lags by 2 ms, and by 10 ms every 10th frame.
            let lag = if i % 10 == 0 { 10 * MS } else { 2 * MS };
            t.observe(GRIPPER, i * period + lag, None);
        }
        t.observe("taco/r1/vr/controller", 5, Some(1));
        let c = t.finish(0, 100 * period);
        assert_eq!(c.camera_skew.len(), 1);
        let s = &c.camera_skew[0];
        assert_eq!(s.pairs, 100);
        assert!((s.p50_ms - 2.0).abs() < 1e-9, "{s:?}");
        assert!((s.p95_ms - 10.0).abs() < 1e-9, "{s:?}");
        assert!((s.max_ms - 10.0).abs() < 1e-9);
        // No target: reported, never flagged.
        assert!(c.channels["taco/r1/vr/controller"].flags.is_empty());
    }

    #[test]
    fn reordered_stamps_are_counted() {
        let mut t = CadenceTracker::new();
        for (s, q) in [(0, 0), (2 * MS, 1), (MS, 2), (3 * MS, 3)] {
            t.observe("taco/r1/vr/controller", s, Some(q));
        }
        let c = t.finish(0, 3 * MS);
        assert_eq!(c.channels["taco/r1/vr/controller"].non_increasing_stamps, 1);
    }
}
