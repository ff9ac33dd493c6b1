//! Camera messages: Foxglove's protobuf schemas, used as they are so that Foxglove and Rerun
//! open our MCAP files directly. RGB is `rgb8` RawImage or a JPEG/PNG CompressedImage; depth is
//! `16UC1` RawImage in millimetres (DESIGN.md §4).

pub use foxglove::messages::{
    CameraCalibration, CompressedImage, FrameTransform, Quaternion, RawImage, Timestamp, Vector3,
};

use std::borrow::Cow;

use crate::error::Invalid;
use crate::validate::{Validate, finite, short_text};
use crate::wire::{Format, Qos, Schema, WireMessage, protobuf_decode, protobuf_encode};

/// Largest image side accepted, pixels.
pub const MAX_IMAGE_SIDE: u32 = 8192;

/// Bytes per pixel of the raw encodings we accept.
pub fn bytes_per_pixel(encoding: &str) -> Option<u32> {
    Some(match encoding {
        "mono8" | "8UC1" => 1,
        "mono16" | "16UC1" => 2,
        "rgb8" | "bgr8" => 3,
        "rgba8" | "bgra8" | "32FC1" => 4,
        _ => return None,
    })
}

fn timestamp(ts: Option<&Timestamp>) -> Result<(), Invalid> {
    match ts {
        Some(t) if t.nsec() >= 1_000_000_000 => Err(Invalid::new(
            "timestamp.nsec",
            format!("is {}; must be below 1e9", t.nsec()),
        )),
        _ => Ok(()),
    }
}

fn side(field: &str, v: u32) -> Result<(), Invalid> {
    if v == 0 || v > MAX_IMAGE_SIDE {
        return Err(Invalid::new(
            field,
            format!("is {v}; must be in 1..={MAX_IMAGE_SIDE}"),
        ));
    }
    Ok(())
}

impl Validate for RawImage {
    fn validate(&self) -> Result<(), Invalid> {
        timestamp(self.timestamp.as_ref())?;
        short_text("frame_id", &self.frame_id, 256)?;
        side("width", self.width)?;
        side("height", self.height)?;
        let bpp = bytes_per_pixel(&self.encoding).ok_or_else(|| {
            Invalid::new(
                "encoding",
                format!("{:?} is not a supported raw encoding", self.encoding),
            )
        })?;
        let row = u64::from(self.width) * u64::from(bpp);
        if u64::from(self.step) < row {
            return Err(Invalid::new(
                "step",
                format!(
                    "is {}; a row of {} {} pixels needs {row}",
                    self.step, self.width, self.encoding
                ),
            ));
        }
        let expected = u64::from(self.step) * u64::from(self.height);
        if self.data.len() as u64 != expected {
            return Err(Invalid::new(
                "data",
                format!("has {} bytes; step × height = {expected}", self.data.len()),
            ));
        }
        Ok(())
    }
}

impl Validate for CompressedImage {
    fn validate(&self) -> Result<(), Invalid> {
        timestamp(self.timestamp.as_ref())?;
        short_text("frame_id", &self.frame_id, 256)?;
        if !matches!(self.format.as_str(), "jpeg" | "png" | "webp") {
            return Err(Invalid::new(
                "format",
                format!("{:?} is not jpeg, png or webp", self.format),
            ));
        }
        if self.data.is_empty() {
            return Err(Invalid::new("data", "is empty"));
        }
        Ok(())
    }
}

impl Validate for CameraCalibration {
    fn validate(&self) -> Result<(), Invalid> {
        timestamp(self.timestamp.as_ref())?;
        short_text("frame_id", &self.frame_id, 256)?;
        side("width", self.width)?;
        side("height", self.height)?;
        for (field, values, len) in [
            ("k", &self.k, 9usize),
            ("r", &self.r, 9),
            ("p", &self.p, 12),
        ] {
            if values.len() != len {
                return Err(Invalid::new(
                    field,
                    format!("has {} values; expected {len}", values.len()),
                ));
            }
            finite(field, values)?;
        }
        if self.d.len() > 16 {
            return Err(Invalid::new(
                "d",
                format!("has {} values; at most 16", self.d.len()),
            ));
        }
        finite("d", &self.d)
    }
}

/// A camera's extrinsics: `parent_frame_id` from `child_frame_id` (the optical frame, z
/// forward, x right, y down). Foxglove's CameraCalibration has no extrinsics field, so they
/// travel beside it as Foxglove's own FrameTransform, which its 3D panel understands.
impl Validate for FrameTransform {
    fn validate(&self) -> Result<(), Invalid> {
        timestamp(self.timestamp.as_ref())?;
        short_text("parent_frame_id", &self.parent_frame_id, 256)?;
        short_text("child_frame_id", &self.child_frame_id, 256)?;
        let t = self
            .translation
            .as_ref()
            .ok_or_else(|| Invalid::new("translation", "is missing"))?;
        finite("translation", &[t.x, t.y, t.z])?;
        let q = self
            .rotation
            .as_ref()
            .ok_or_else(|| Invalid::new("rotation", "is missing"))?;
        finite("rotation", &[q.x, q.y, q.z, q.w])?;
        let norm = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
        if (norm - 1.0).abs() > 1e-3 {
            return Err(Invalid::new(
                "rotation",
                format!("has norm {norm:.6}; must be a unit quaternion"),
            ));
        }
        Ok(())
    }
}

fn foxglove_schema<T: foxglove::Encode>(name: &'static str) -> Schema {
    let data = T::get_schema()
        .map(|s| s.data)
        .unwrap_or(Cow::Borrowed(&[]));
    Schema {
        name,
        encoding: "protobuf",
        data,
    }
}

macro_rules! foxglove_message {
    ($ty:ty, $name:literal, $qos:ident, $max:expr) => {
        impl WireMessage for $ty {
            const NAME: &'static str = $name;
            const ENCODING: &'static str = concat!("application/protobuf;", $name);
            const FORMAT: Format = Format::Protobuf;
            const QOS: Qos = Qos::$qos;
            const MAX_BYTES: usize = $max;

            fn encode(&self) -> Result<Vec<u8>, crate::EncodeError> {
                protobuf_encode(Self::NAME, Self::MAX_BYTES, self)
            }

            fn decode(bytes: &[u8]) -> Result<Self, crate::DecodeError> {
                protobuf_decode(Self::NAME, Self::MAX_BYTES, bytes)
            }

            fn schema() -> Schema {
                foxglove_schema::<$ty>($name)
            }
        }
    };
}

// 64 MiB holds an 8-bit 4K RGBA frame; anything larger is a bug or an attack.
foxglove_message!(RawImage, "foxglove.RawImage", Stream, 64 << 20);
foxglove_message!(
    CompressedImage,
    "foxglove.CompressedImage",
    Stream,
    64 << 20
);
foxglove_message!(
    CameraCalibration,
    "foxglove.CameraCalibration",
    Status,
    64 * 1024
);
foxglove_message!(FrameTransform, "foxglove.FrameTransform", Status, 64 * 1024);
