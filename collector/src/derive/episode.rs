//! One episode derived: the second pass picks and resizes the planned frames and writes the
//! derived MCAP (`.partial`, then renamed over the old file).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use taco_dataset::EpisodeId;
use taco_dataset::derived::{self, DERIVED_RECORD, DerivedEntry, STEP_TOPIC};
use taco_dataset::episode::EpisodeWriter;
use taco_dataset::frames;
use taco_proto::{DerivedStep, RawImage, WireMessage};

use super::dataset::mtime_ns;
use super::grid::{camera_stream, encoding_of, open_messages, plan, scan};
use super::{DeriveConfig, DeriveError};

/// A frame ready for the derived file.
#[derive(Debug, Clone)]
pub(super) struct Frame {
    pub(super) encoding: String,
    pub(super) publish_ns: u64,
    pub(super) payload: Vec<u8>,
}

/// Why a frame could not be resized.
#[derive(Debug, thiserror::Error)]
pub enum ResizeError {
    #[error(transparent)]
    Frame(#[from] frames::FrameError),
    #[error("encoding the resized frame: {0}")]
    Encode(#[from] taco_proto::EncodeError),
}

/// Resizes an image message to `(w, h)`; returns a `foxglove.RawImage` (rgb8, or 16UC1 for
/// depth) by the one frame pipeline (`taco_dataset::frames`): colour filtered, depth the
/// nearest pixel, so no depth is invented between an edge and the background.
pub fn resize_image(
    encoding: &str,
    payload: &[u8],
    (w, h): (u32, u32),
) -> Result<Vec<u8>, ResizeError> {
    // A compressed frame of a depth stream would be a 16-bit PNG; colour otherwise.
    let (pixels, timestamp, frame_id) = frames::decode_wire(encoding, payload, false)?;
    let (pixel_encoding, data) = frames::resize(pixels, w, h)?.into_raw();
    let bpp = if pixel_encoding == "16UC1" { 2 } else { 3 };
    Ok(RawImage {
        timestamp,
        frame_id,
        width: w,
        height: h,
        encoding: pixel_encoding.to_owned(),
        step: w * bpp,
        data: data.into(),
    }
    .encode()?)
}

/// What deriving one episode produced.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeDerived {
    pub entry: DerivedEntry,
    pub path: PathBuf,
    /// Raw messages that could not be decoded (skipped).
    pub unreadable: u64,
}

/// Derives one raw episode into `out`.
pub fn derive_episode(
    raw: &Path,
    id: &EpisodeId,
    out: &Path,
    config: &DeriveConfig,
) -> Result<EpisodeDerived, DeriveError> {
    config.validate()?;
    let scan = scan(raw)?;
    let plan = plan(&scan, config.rate_hz, config.scale(), raw)?;
    // Stream → frame ordinal → steps that use it.
    let mut wanted: BTreeMap<String, BTreeMap<u64, Vec<u64>>> = BTreeMap::new();
    for (stream, ordinals) in &plan.frame_of_step {
        let by_frame = wanted.entry(stream.clone()).or_default();
        for (k, o) in ordinals.iter().enumerate() {
            by_frame.entry(*o).or_default().push(k as u64);
        }
    }
    let streams: BTreeSet<String> = wanted.keys().cloned().collect();
    let mut writer = EpisodeWriter::create_replacing(out)?;
    let mut pending: BTreeMap<u64, BTreeMap<String, Frame>> = BTreeMap::new();
    let mut next_step = 0u64;
    let mut ordinals: BTreeMap<String, u64> = BTreeMap::new();
    let read_err = |source: mcap::McapError| DeriveError::Read {
        path: raw.to_owned(),
        source,
    };
    let emit = |writer: &mut EpisodeWriter,
                pending: &mut BTreeMap<u64, BTreeMap<String, Frame>>,
                next_step: &mut u64,
                all: bool|
     -> Result<(), DeriveError> {
        while let Some(step) = plan.steps.get(*next_step as usize) {
            let ready = pending
                .get(next_step)
                .is_some_and(|f| f.len() == streams.len());
            if !ready && !all {
                break;
            }
            let frames = pending.remove(next_step).unwrap_or_default();
            let bytes = step.encode()?;
            let t = step.stamp_ns;
            writer.write(STEP_TOPIC, DerivedStep::ENCODING, t, t, step.seq, &bytes)?;
            for (stream, f) in frames {
                let topic = derived::camera_topic(&stream);
                writer.write(&topic, &f.encoding, t, f.publish_ns, step.seq, &f.payload)?;
            }
            *next_step += 1;
        }
        Ok(())
    };
    for m in open_messages(raw)? {
        let m = m.map_err(read_err)?;
        let Some(stream) = camera_stream(&m.channel.topic) else {
            continue;
        };
        let ordinal = ordinals.entry(stream.to_owned()).or_default();
        let o = *ordinal;
        *ordinal += 1;
        let Some(steps) = wanted.get(stream).and_then(|w| w.get(&o)) else {
            continue;
        };
        let encoding = encoding_of(&m.channel);
        let camera = stream.split('/').next().unwrap_or_default();
        let frame = match config.resize.get(camera) {
            Some(size) => Frame {
                encoding: RawImage::ENCODING.to_owned(),
                publish_ns: m.publish_time,
                payload: resize_image(encoding, &m.data, *size).map_err(|source| {
                    DeriveError::Image {
                        stream: stream.to_owned(),
                        source,
                    }
                })?,
            },
            None => Frame {
                encoding: encoding.to_owned(),
                publish_ns: m.publish_time,
                payload: m.data.into_owned(),
            },
        };
        for k in steps {
            pending
                .entry(*k)
                .or_default()
                .insert(stream.to_owned(), frame.clone());
        }
        emit(&mut writer, &mut pending, &mut next_step, false)?;
    }
    emit(&mut writer, &mut pending, &mut next_step, true)?;
    let (pos, rot) = config.scale();
    let json = |v: serde_json::Value| v.to_string();
    let mut metadata = BTreeMap::from([
        ("episode_id".to_owned(), id.to_string()),
        ("source_sha256".to_owned(), scan.sha256.clone()),
        ("source_bytes".to_owned(), scan.bytes.to_string()),
        ("rate_hz".to_owned(), config.rate_hz.to_string()),
        ("steps".to_owned(), plan.steps.len().to_string()),
        ("params".to_owned(), json(config.params())),
        ("scene_obs_fields".to_owned(), json(serde_json::json!(scan.scene_fields))),
        (
            "robot_obs_fields".to_owned(),
            "tcp_pos(3) tcp_euler_xyz(3) gripper_width_m(1) joint_positions_rad(7) gripper_action(1)"
                .to_owned(),
        ),
        (
            "actions".to_owned(),
            format!("absolute target [x y z roll pitch yaw gripper]; relative: /{pos} m, /{rot} rad, clipped to [-1, 1]"),
        ),
        ("clipped_world".to_owned(), json(serde_json::json!(plan.clipped_world))),
        ("clipped_gripper".to_owned(), json(serde_json::json!(plan.clipped_gripper))),
        ("unreadable_raw_messages".to_owned(), scan.unreadable.to_string()),
        (
            "software".to_owned(),
            concat!("taco ", env!("CARGO_PKG_VERSION")).to_owned(),
        ),
    ]);
    if !scan.clock_offsets_ms.is_empty() {
        metadata.insert(
            "clock_offsets_ms".to_owned(),
            json(serde_json::json!(scan.clock_offsets_ms)),
        );
    }
    let finished = writer.finish_with_record(DERIVED_RECORD, metadata)?;
    Ok(EpisodeDerived {
        entry: DerivedEntry {
            episode_id: id.to_string(),
            source_bytes: scan.bytes,
            source_mtime_ns: mtime_ns(raw)?,
            source_sha256: scan.sha256,
            derived_bytes: finished.bytes,
            steps: plan.steps.len() as u64,
            clipped_world: plan.clipped_world.to_vec(),
            clipped_gripper: plan.clipped_gripper.to_vec(),
        },
        path: finished.path,
        unreadable: scan.unreadable,
    })
}
