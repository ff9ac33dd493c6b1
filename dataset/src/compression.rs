//! Chunk compression chosen by measurement: none, lz4 or zstd (both at their fastest level,
//! as the writer runs them), per file.
//!
//! zstd shrinks state, JSON and rendered images many times over; lz4 gets most of that on
//! rendered images and a third off noisy depth at a fraction of zstd's CPU; camera photos
//! shrink little under either, and JPEG not at all. What a codec costs depends on how many
//! bytes a second the streams bring, so the probe measures both sides: for each channel, its
//! byte rate, and every [`PROBE_EVERY_NS`] one payload (or, for small messages, the next
//! [`SAMPLE_BYTES`] of them) compressed with lz4 and with zstd (the size each leaves and the
//! CPU time each takes, on this machine).
//!
//! **The rule** ([`CompressionProbe::choose`]), with every channel weighted by its byte rate:
//! a codec's *cost* is the CPU it would take to keep up with the streams (byte rate ÷ its
//! measured speed, as a fraction of one core), its *file* the estimated compressed size.
//! Going up the ladder none → lz4 → zstd, a codec is taken when its cost fits
//! [`CPU_BUDGET`] and its file is at least [`MIN_SAVING`] smaller than the one chosen so far.
//! So zstd wins wherever it has the time (state, rendered images, one or two raw cameras),
//! lz4 where zstd would eat the writer's core but lz4 still saves, and none for JPEG, camera
//! photos at a high byte rate, or anything that saves less than the CPU is worth. Nothing
//! measured yet (no stream seen): zstd, the safe choice for state and rendered images.
//!
//! The Rust MCAP writer compresses every chunk of a file the same way (the compression is a
//! write option), so the choice is made per file, at each episode start, from what the probe
//! measured on the streams up to then: a camera added, or a scene that changed, counts from
//! the next episode on.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// Fraction of the bytes a codec must save, over the choice below it, to be worth its CPU.
pub const MIN_SAVING: f64 = 0.10;
/// Most of one core a codec may need to keep up with the streams' byte rate: the writer
/// thread keeps the rest of its core for the chunks, indexes and syncs, and the recording
/// keeps CPU to spare on a 2-core robot computer.
pub const CPU_BUDGET: f64 = 0.25;
/// Time between two measured payloads of a channel, and the window its byte rate is
/// measured over.
pub const PROBE_EVERY_NS: u64 = 5_000_000_000;
/// The rate assumed for a channel seen only once (its byte rate unknown yet): taco's highest
/// stream rate, cameras and robot state.
pub const ASSUMED_HZ: f64 = 30.0;
/// Smallest sample a measurement compresses: a channel's consecutive payloads are gathered up
/// to this size (a chunk holds many small messages, and one small payload alone would mostly
/// time and weigh a codec's fixed costs).
pub const SAMPLE_BYTES: usize = 16 << 10;
/// zstd level of raw chunks (the writer's [`crate::episode::write_options`] level).
const ZSTD_LEVEL: i32 = 1;

/// A file's chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Codec {
    None,
    Lz4,
    Zstd,
}

impl Codec {
    /// `none`, `lz4` or `zstd` (the `compression` key of the `episode_start` record).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Lz4 => "lz4",
            Self::Zstd => "zstd",
        }
    }

    /// The MCAP writer's setting.
    pub fn mcap(self) -> Option<mcap::Compression> {
        match self {
            Self::None => None,
            Self::Lz4 => Some(mcap::Compression::Lz4),
            Self::Zstd => Some(mcap::Compression::Zstd),
        }
    }
}

impl std::fmt::Display for Codec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What one codec did to a channel's measured payloads.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CodecMeasure {
    /// Compressed bytes.
    pub bytes_out: u64,
    /// CPU time compressing (this thread's), seconds.
    pub secs: f64,
}

/// One channel's measurements.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ChannelProbe {
    /// Bytes seen since the probe started.
    pub bytes: u64,
    /// Byte rate over the last window of [`PROBE_EVERY_NS`] (until one is complete, since the
    /// first sample); `None` until a second sample came.
    pub bytes_per_s: Option<f64>,
    /// Samples measured, and their bytes.
    pub measured: u64,
    pub measured_bytes: u64,
    /// Compressed / original size of the measured payloads (1 = incompressible).
    pub lz4_ratio: f64,
    pub zstd_ratio: f64,
    /// Compression speed on the measured payloads, MB (of input) per second.
    pub lz4_mb_per_s: f64,
    pub zstd_mb_per_s: f64,
    #[serde(skip)]
    lz4: CodecMeasure,
    #[serde(skip)]
    zstd: CodecMeasure,
    #[serde(skip)]
    last_probe_ns: Option<u64>,
    #[serde(skip)]
    last_seen_ns: u64,
    #[serde(skip)]
    last_len: u64,
    /// Start of the rate window (a sample whose bytes the window does not count) and the
    /// bytes since.
    #[serde(skip)]
    window: Option<(u64, u64)>,
    /// Small payloads being gathered into a sample (`None`: not sampling).
    #[serde(skip)]
    sample: Option<Vec<u8>>,
}

impl ChannelProbe {
    /// The byte rate the choice weighs this channel by.
    fn rate(&self) -> f64 {
        self.bytes_per_s
            .unwrap_or(self.last_len as f64 * ASSUMED_HZ)
    }

    /// The channel's estimated compressed size ratio and CPU seconds per byte under `codec`.
    fn estimate(&self, codec: Codec) -> (f64, f64) {
        let m = match codec {
            Codec::None => return (1.0, 0.0),
            Codec::Lz4 => self.lz4,
            Codec::Zstd => self.zstd,
        };
        let n = self.measured_bytes.max(1) as f64;
        (m.bytes_out as f64 / n, m.secs / n)
    }

    fn count(&mut self, len: u64, now_ns: u64) {
        self.bytes += len;
        self.last_len = len;
        self.last_seen_ns = self.last_seen_ns.max(now_ns);
        let Some((start_ns, bytes)) = self.window.as_mut() else {
            self.window = Some((now_ns, 0));
            return;
        };
        *bytes += len;
        let elapsed_ns = now_ns.saturating_sub(*start_ns);
        if elapsed_ns > 0 {
            self.bytes_per_s = Some(*bytes as f64 * 1e9 / elapsed_ns as f64);
        }
        if elapsed_ns >= PROBE_EVERY_NS {
            self.window = Some((now_ns, 0));
        }
    }
}

/// One codec's estimate for the next file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CodecEstimate {
    pub codec: Codec,
    /// Fraction of the bytes it would save.
    pub saving: f64,
    /// Fraction of one core it would take at the streams' byte rate.
    pub cpu_of_one_core: f64,
}

/// The decision for one file, with its grounds (recorded in the file's metadata).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CompressionChoice {
    pub compression: Codec,
    /// Estimated fraction of bytes the chosen codec saves (`None`: nothing measured yet).
    pub estimated_saving: Option<f64>,
    /// Byte rate of the streams weighed, bytes/s.
    pub bytes_per_s: Option<f64>,
    /// What lz4 and zstd would save and cost (empty: nothing measured yet).
    pub estimates: Vec<CodecEstimate>,
    pub channels: BTreeMap<String, ChannelProbe>,
}

impl CompressionChoice {
    pub fn mcap(&self) -> Option<mcap::Compression> {
        self.compression.mcap()
    }

    /// Zstd without measurements (nothing seen yet: the safe choice for state and rendered
    /// images).
    pub fn default_zstd() -> Self {
        Self {
            compression: Codec::Zstd,
            estimated_saving: None,
            bytes_per_s: None,
            estimates: Vec::new(),
            channels: BTreeMap::new(),
        }
    }
}

/// Per-channel measurements and the choice they lead to.
pub struct CompressionProbe {
    channels: BTreeMap<String, ChannelProbe>,
    /// zstd's context, kept between measurements as the writer keeps its own (a fresh one per
    /// payload would time its setup, not the compression).
    zstd: Option<zstd::bulk::Compressor<'static>>,
    out: Vec<u8>,
}

impl std::fmt::Debug for CompressionProbe {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CompressionProbe")
            .field("channels", &self.channels)
            .finish_non_exhaustive()
    }
}

impl Default for CompressionProbe {
    fn default() -> Self {
        Self::new()
    }
}

impl CompressionProbe {
    pub fn new() -> Self {
        Self {
            channels: BTreeMap::new(),
            zstd: zstd::bulk::Compressor::new(ZSTD_LEVEL).ok(),
            out: Vec::new(),
        }
    }

    /// One sample of `topic` received at `now_ns`: counted, and measured when due.
    pub fn observe(&mut self, topic: &str, payload: &[u8], now_ns: u64) {
        let c = match self.channels.get_mut(topic) {
            Some(c) => c,
            None => self.channels.entry(topic.to_owned()).or_default(),
        };
        c.count(payload.len() as u64, now_ns);
        if let Some(sample) = &mut c.sample {
            sample.extend_from_slice(payload);
            if sample.len() >= SAMPLE_BYTES {
                let sample = c.sample.take().unwrap_or_default();
                self.measure_into(topic, &sample);
            }
            return;
        }
        let due = c
            .last_probe_ns
            .is_none_or(|t| now_ns.saturating_sub(t) >= PROBE_EVERY_NS);
        if !due || payload.is_empty() {
            return;
        }
        c.last_probe_ns = Some(now_ns);
        if payload.len() < SAMPLE_BYTES {
            c.sample = Some(payload.to_vec());
            return;
        }
        self.measure_into(topic, payload);
    }

    /// Compresses `sample` with both codecs and adds the result to `topic`'s measurements.
    fn measure_into(&mut self, topic: &str, sample: &[u8]) {
        let lz4 = measure_lz4(sample, &mut self.out);
        let zstd = match &mut self.zstd {
            Some(z) => measure_zstd(z, sample, &mut self.out),
            // No context (out of memory at start): as if incompressible, and never chosen.
            None => CodecMeasure {
                bytes_out: sample.len() as u64,
                secs: f64::INFINITY,
            },
        };
        let Some(c) = self.channels.get_mut(topic) else {
            return;
        };
        c.measured += 1;
        c.measured_bytes += sample.len() as u64;
        for (sum, m) in [(&mut c.lz4, lz4), (&mut c.zstd, zstd)] {
            sum.bytes_out += m.bytes_out;
            sum.secs += m.secs;
        }
        let n = c.measured_bytes as f64;
        c.lz4_ratio = c.lz4.bytes_out as f64 / n;
        c.zstd_ratio = c.zstd.bytes_out as f64 / n;
        c.lz4_mb_per_s = n / 1e6 / c.lz4.secs.max(1e-9);
        c.zstd_mb_per_s = n / 1e6 / c.zstd.secs.max(1e-9);
    }

    /// The choice for the next file (see the module docs for the rule). Channels silent for
    /// two windows before the newest sample (a camera unplugged) are left out.
    pub fn choose(&self) -> CompressionChoice {
        let newest_ns = self.channels.values().map(|c| c.last_seen_ns).max();
        let live: Vec<&ChannelProbe> = self
            .channels
            .values()
            .filter(|c| c.measured > 0)
            .filter(|c| {
                newest_ns.is_some_and(|t| t.saturating_sub(c.last_seen_ns) <= 2 * PROBE_EVERY_NS)
            })
            .collect();
        let rate: f64 = live.iter().map(|c| c.rate()).sum();
        if live.is_empty() || rate <= 0.0 {
            return CompressionChoice {
                channels: self.channels.clone(),
                ..CompressionChoice::default_zstd()
            };
        }
        let estimates: Vec<CodecEstimate> = [Codec::Lz4, Codec::Zstd]
            .into_iter()
            .map(|codec| {
                let (mut out, mut cpu) = (0.0, 0.0);
                for c in &live {
                    let (ratio, secs_per_byte) = c.estimate(codec);
                    out += c.rate() * ratio;
                    cpu += c.rate() * secs_per_byte;
                }
                CodecEstimate {
                    codec,
                    saving: 1.0 - out / rate,
                    cpu_of_one_core: cpu,
                }
            })
            .collect();
        let mut chosen = Codec::None;
        let mut file = 1.0;
        for e in &estimates {
            if e.cpu_of_one_core <= CPU_BUDGET && 1.0 - e.saving <= file * (1.0 - MIN_SAVING) {
                chosen = e.codec;
                file = 1.0 - e.saving;
            }
        }
        CompressionChoice {
            compression: chosen,
            estimated_saving: Some(1.0 - file),
            bytes_per_s: Some(rate),
            estimates,
            channels: self.channels.clone(),
        }
    }
}

/// This thread's CPU time, seconds: what compressing costs, whatever else the machine runs
/// (wall time would count the moments another process had the core).
fn thread_cpu_s() -> f64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

/// lz4 (the block format at its default acceleration: what the writer's frames hold).
fn measure_lz4(payload: &[u8], out: &mut Vec<u8>) -> CodecMeasure {
    let bound = lz4::block::compress_bound(payload.len()).unwrap_or(payload.len() * 2 + 64);
    out.resize(bound, 0);
    let t = thread_cpu_s();
    let n = lz4::block::compress_to_buffer(payload, None, false, out).unwrap_or(payload.len());
    CodecMeasure {
        bytes_out: n as u64,
        secs: thread_cpu_s() - t,
    }
}

fn measure_zstd(
    z: &mut zstd::bulk::Compressor<'static>,
    payload: &[u8],
    out: &mut Vec<u8>,
) -> CodecMeasure {
    out.resize(zstd::zstd_safe::compress_bound(payload.len()), 0);
    let t = thread_cpu_s();
    let n = z.compress_to_buffer(payload, out).unwrap_or(payload.len());
    CodecMeasure {
        bytes_out: n as u64,
        secs: thread_cpu_s() - t,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PERIOD_NS: u64 = 33_333_333;

    fn state() -> Vec<u8> {
        br#"{"stamp_ns":1,"seq":2,"base_from_tcp":{"pos_m":[0.4,0.0,0.3]}}"#.repeat(4)
    }

    /// `hz` samples a second of each payload for `secs` seconds.
    fn feed(p: &mut CompressionProbe, streams: &[(&str, &[u8])], hz: u64, secs: u64) {
        for i in 0..hz * secs {
            for (topic, payload) in streams {
                p.observe(topic, payload, i * 1_000_000_000 / hz);
            }
        }
    }

    fn estimate(choice: &CompressionChoice, codec: Codec) -> CodecEstimate {
        *choice
            .estimates
            .iter()
            .find(|e| e.codec == codec)
            .expect("both codecs are estimated")
    }

    #[test]
    fn incompressible_streams_are_written_plain() {
        let mut p = CompressionProbe::new();
        // Pseudo-random bytes stand in for JPEG: neither codec can shrink them.
        let noise = taco_proto::examples::incompressible_bytes(100_000, 0x9E37_79B9_7F4A_7C15);
        feed(
            &mut p,
            &[("cam/rgb", &noise), ("robot/state", &state())],
            30,
            30,
        );
        let choice = p.choose();
        assert_eq!(choice.compression, Codec::None, "{choice:?}");
        assert_eq!(choice.estimated_saving, Some(0.0));
        let cam = &choice.channels["cam/rgb"];
        assert!(cam.zstd_ratio > 0.95 && cam.lz4_ratio > 0.95, "{cam:?}");
        assert_eq!(cam.measured, 6);
        // 100 kB at 30 Hz.
        let rate = cam.bytes_per_s.unwrap();
        assert!((rate - 3.0e6).abs() < 0.05e6, "{rate}");
        assert!(choice.channels["robot/state"].zstd_ratio < 0.5);
        assert!(estimate(&choice, Codec::Zstd).saving < MIN_SAVING);
    }

    #[test]
    fn compressible_streams_at_a_low_rate_are_zstd() {
        // Rendered-like images (flat colours) and state: zstd has all the time it needs.
        let mut p = CompressionProbe::new();
        let flat = [200u8, 180, 150].repeat(30_000);
        feed(
            &mut p,
            &[("cam/rgb", &flat), ("robot/state", &state())],
            30,
            2,
        );
        let choice = p.choose();
        assert_eq!(choice.compression, Codec::Zstd, "{choice:?}");
        assert!(choice.estimated_saving.unwrap() > 0.9);
        // Seen once: weighed at 30 Hz, and still zstd.
        let mut p = CompressionProbe::new();
        p.observe("cam/rgb", &flat, 0);
        p.observe("robot/state", &state(), 0);
        assert_eq!(p.choose().compression, Codec::Zstd);
        // Small messages alone are measured on a sample of many, as a chunk holds them: zstd
        // (on one 240-byte state, zstd's frame overhead would leave more than lz4).
        let mut p = CompressionProbe::new();
        feed(&mut p, &[("robot/state", &state())], 30, 4);
        let choice = p.choose();
        let s = &choice.channels["robot/state"];
        assert_eq!(choice.compression, Codec::Zstd, "{choice:?}");
        assert!(s.measured_bytes >= SAMPLE_BYTES as u64, "{s:?}");
        assert!(s.zstd_ratio < 0.1, "{s:?}");
        // Nothing seen: zstd.
        assert_eq!(CompressionProbe::new().choose().compression, Codec::Zstd);
    }

    /// Byte-pair data that lz4 halves and zstd shrinks further: (hi, lo) pairs with a smooth
    /// high byte and a noisy low byte, like 16-bit depth.
    fn depth_like(len: usize) -> Vec<u8> {
        let noise = taco_proto::examples::incompressible_bytes(len / 2, 7);
        noise
            .iter()
            .enumerate()
            .flat_map(|(i, &n)| [(i / 4096) as u8, if n < 128 { 0 } else { n % 4 }])
            .collect()
    }

    #[test]
    fn the_rule_climbs_to_the_codec_the_cpu_budget_allows() {
        let data = depth_like(1 << 20);
        let mut p = CompressionProbe::new();
        feed(&mut p, &[("cam/depth", &data)], 30, 6);
        let mut c = p.channels["cam/depth"].clone();
        // Measured speeds are this machine's; pin them so the rule itself is tested.
        let n = c.measured_bytes as f64;
        c.lz4.secs = n / 1000e6; // 1 GB/s
        c.zstd.secs = n / 300e6; // 300 MB/s
        assert!(c.zstd_ratio < c.lz4_ratio * (1.0 - MIN_SAVING), "{c:?}");
        assert!(c.lz4_ratio < 1.0 - MIN_SAVING, "{c:?}");
        let at_rate = |bytes_per_s: f64| {
            let mut p = CompressionProbe::new();
            let mut c = c.clone();
            c.bytes_per_s = Some(bytes_per_s);
            p.channels.insert("cam/depth".into(), c);
            p.choose()
        };
        // 30 MB/s: zstd needs 10 % of a core.
        assert_eq!(at_rate(30e6).compression, Codec::Zstd);
        // 150 MB/s: zstd would need half a core, lz4 15 %.
        let mid = at_rate(150e6);
        assert_eq!(mid.compression, Codec::Lz4, "{mid:?}");
        assert!((estimate(&mid, Codec::Zstd).cpu_of_one_core - 0.5).abs() < 1e-6);
        assert!((mid.estimated_saving.unwrap() - (1.0 - c.lz4_ratio)).abs() < 1e-9);
        // 300 MB/s: lz4 would need 30 %.
        assert_eq!(at_rate(300e6).compression, Codec::None);
    }

    #[test]
    fn zstd_must_beat_lz4_by_the_minimum_saving() {
        let mut c = ChannelProbe {
            measured: 1,
            measured_bytes: 1000,
            bytes_per_s: Some(1e6),
            lz4: CodecMeasure {
                bytes_out: 500,
                secs: 1e-6,
            },
            zstd: CodecMeasure {
                bytes_out: 460,
                secs: 3e-6,
            },
            ..ChannelProbe::default()
        };
        let choose = |c: &ChannelProbe| {
            let mut p = CompressionProbe::new();
            p.channels.insert("s".into(), c.clone());
            p.choose().compression
        };
        // 8 % smaller than lz4's file: not worth zstd's CPU.
        assert_eq!(choose(&c), Codec::Lz4);
        c.zstd.bytes_out = 440; // 12 % smaller
        assert_eq!(choose(&c), Codec::Zstd);
        c.lz4.bytes_out = 950; // lz4 saves 5 %: not worth it either
        c.zstd.bytes_out = 930;
        assert_eq!(choose(&c), Codec::None);
    }

    #[test]
    fn a_silent_channel_stops_counting_and_rates_follow_the_window() {
        let noise = taco_proto::examples::incompressible_bytes(1 << 20, 3);
        let flat = vec![0u8; 1 << 20];
        let mut p = CompressionProbe::new();
        // A noise camera for 10 s, then only a flat one for 20 s.
        feed(&mut p, &[("noisy", &noise), ("flat", &flat)], 30, 10);
        assert_eq!(p.choose().channels.len(), 2);
        for i in 0..600u64 {
            p.observe("flat", &flat, 10_000_000_000 + i * PERIOD_NS);
        }
        let choice = p.choose();
        assert_eq!(choice.compression, Codec::Zstd, "{choice:?}");
        // Only the flat camera is weighed: a 1 MiB frame at 30 Hz.
        let rate = choice.bytes_per_s.unwrap();
        assert!(
            (rate - 30.0 * (1 << 20) as f64).abs() < 0.02 * rate,
            "{rate}"
        );
        assert!(choice.estimated_saving.unwrap() > 0.99);
    }
}
