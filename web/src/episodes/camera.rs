//! The frame of a camera stream at a playback time (at or just before it; the first frame
//! before the stream starts), found through the chunk index and decoded to JPEG by
//! [`crate::frames`], with a depth stream's colour range fixed per file. (Named `camera`, not
//! `frames`: `crate::frames` is the decoder; this is where in a file a frame is.)

use serde::Deserialize;

use super::{Episodes, File, secs, to_ns};
use crate::error::ApiError;
use crate::frames::{self, DepthRange};
use crate::mcap_index::{Msg, spread};

/// Frames a depth stream's colour range is taken from.
const DEPTH_RANGE_FRAMES: usize = 3;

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

impl Episodes {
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
}
