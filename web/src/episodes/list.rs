//! The episode browser's rows and the list: per episode the sidecar's curation, the cadence
//! report's rates and drops, and the quality flags (`short`, `low_rate`, `incomplete`,
//! `excluded`, and `still` / `jerky` from [`motion`](super::motion)); for the list, the count,
//! hours and length histogram. A file that cannot be read gives a row with the reason rather
//! than failing the list, so one broken episode never hides the others.

use serde::Serialize;
use taco_dataset::EpisodeId;

use super::motion::{JERKY_P99_M_S3, Motion, STILL_RANGE_M};
use super::{Episodes, View, secs};
use crate::error::ApiError;
use crate::store::Listed;

/// Shorter episodes are flagged `short`, seconds.
pub const SHORT_S: f64 = 3.0;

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

impl Episodes {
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
}
