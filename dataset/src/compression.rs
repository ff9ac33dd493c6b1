//! Chunk compression chosen by measurement. zstd shrinks state, JSON and rendered images many
//! times over but gains nothing on JPEG, which already is compressed (and costs CPU). The
//! Rust MCAP writer compresses every chunk of a file the same way, so the choice is made per
//! file from per-channel measurements: every few seconds one payload of each channel is
//! compressed (zstd level 1, as the writer does) and the byte rate of each channel counted;
//! an episode file is compressed when that would save at least [`MIN_SAVING`] of its bytes.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// Fraction of the bytes compression must save to be worth its CPU.
pub const MIN_SAVING: f64 = 0.10;
/// Time between two measured payloads of a channel.
pub const PROBE_EVERY_NS: u64 = 5_000_000_000;

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ChannelProbe {
    /// Bytes seen since the probe started.
    pub bytes: u64,
    /// Compressed / original size of the measured payloads (1 = incompressible).
    pub zstd_ratio: f64,
    pub measured: u64,
    #[serde(skip)]
    last_probe_ns: Option<u64>,
}

/// Per-channel measurements and the choice they lead to.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CompressionProbe {
    channels: BTreeMap<String, ChannelProbe>,
}

/// The decision for one file, with its grounds (recorded in the file's metadata).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CompressionChoice {
    /// `zstd` or `none`.
    pub compression: String,
    /// Estimated fraction of bytes zstd would save (`None`: nothing measured yet).
    pub estimated_saving: Option<f64>,
    pub channels: BTreeMap<String, ChannelProbe>,
}

impl CompressionChoice {
    pub fn mcap(&self) -> Option<mcap::Compression> {
        (self.compression == "zstd").then_some(mcap::Compression::Zstd)
    }

    /// Zstd without measurements (nothing seen yet: the safe choice for state and rendered
    /// images).
    pub fn default_zstd() -> Self {
        Self {
            compression: "zstd".into(),
            estimated_saving: None,
            channels: BTreeMap::new(),
        }
    }
}

impl CompressionProbe {
    pub fn new() -> Self {
        Self::default()
    }

    /// One sample of `topic` received at `now_ns`: counted, and measured when due.
    pub fn observe(&mut self, topic: &str, payload: &[u8], now_ns: u64) {
        let c = match self.channels.get_mut(topic) {
            Some(c) => c,
            None => self.channels.entry(topic.to_owned()).or_default(),
        };
        c.bytes += payload.len() as u64;
        let due = c
            .last_probe_ns
            .is_none_or(|t| now_ns.saturating_sub(t) >= PROBE_EVERY_NS);
        if due && !payload.is_empty() {
            c.last_probe_ns = Some(now_ns);
            let compressed = zstd::bulk::compress(payload, 1).map_or(payload.len(), |v| v.len());
            let ratio = compressed as f64 / payload.len() as f64;
            // A running mean over the measured payloads.
            c.zstd_ratio = (c.zstd_ratio * c.measured as f64 + ratio) / (c.measured + 1) as f64;
            c.measured += 1;
        }
    }

    /// The choice for the next file: zstd when it saves at least [`MIN_SAVING`] of the bytes
    /// seen, weighting each channel by its bytes.
    pub fn choose(&self) -> CompressionChoice {
        let measured: Vec<&ChannelProbe> =
            self.channels.values().filter(|c| c.measured > 0).collect();
        let total: u64 = measured.iter().map(|c| c.bytes).sum();
        if total == 0 {
            return CompressionChoice::default_zstd();
        }
        let saved: f64 = measured
            .iter()
            .map(|c| c.bytes as f64 * (1.0 - c.zstd_ratio))
            .sum();
        let saving = saved / total as f64;
        CompressionChoice {
            compression: if saving >= MIN_SAVING { "zstd" } else { "none" }.into(),
            estimated_saving: Some(saving),
            channels: self.channels.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn incompressible_streams_are_written_plain_and_state_compressed() {
        let mut p = CompressionProbe::new();
        // Pseudo-random bytes stand in for JPEG: zstd cannot shrink them.
        let noise = taco_proto::examples::incompressible_bytes(100_000, 0x9E37_79B9_7F4A_7C15);
        let state = br#"{"stamp_ns":1,"seq":2,"base_from_tcp":{"pos_m":[0.4,0.0,0.3]}}"#.repeat(4);
        for i in 0..30 {
            p.observe("cam/rgb", &noise, i * 1_000_000_000);
            p.observe("robot/state", &state, i * 1_000_000_000);
        }
        let choice = p.choose();
        assert_eq!(choice.compression, "none", "{choice:?}");
        assert!(choice.channels["cam/rgb"].zstd_ratio > 0.95);
        assert!(choice.channels["robot/state"].zstd_ratio < 0.5);
        assert_eq!(choice.channels["cam/rgb"].measured, 6);
        // Rendered-like images (flat colours) shrink: compressed.
        let mut p = CompressionProbe::new();
        let flat = [200u8, 180, 150].repeat(30_000);
        p.observe("cam/rgb", &flat, 0);
        p.observe("robot/state", &state, 0);
        assert_eq!(p.choose().compression, "zstd");
        assert_eq!(CompressionProbe::new().choose().compression, "zstd");
    }
}
