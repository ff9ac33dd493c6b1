//! One episode in full: its row, where its time starts and ends, who recorded it, its views
//! (raw and each derived rate) with their cameras and rates, its channels, the events lane, the
//! cadence report and any salvage record.

use std::collections::BTreeMap;
use std::sync::Arc;

use serde::Serialize;

use super::{EpisodeSummary, Episodes, TimelineEvent, View, origin_of, raw_camera_hz};
use crate::error::ApiError;
use crate::mcap_index::McapIndex;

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

impl Episodes {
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
}
