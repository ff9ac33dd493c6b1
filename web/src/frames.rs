//! Camera frames for the browser: any recorded frame (`foxglove.RawImage` rgb8/bgr8/rgba8/mono,
//! 16UC1 depth, or a JPEG/PNG `foxglove.CompressedImage`) as one JPEG; depth colour-mapped
//! over a fixed range so that colours mean the same distance in every frame of an episode.

use image::codecs::jpeg::JpegEncoder;
use taco_dataset::frames::Pixels;
use taco_proto::{CompressedImage, RawImage, WireMessage};

use crate::error::ApiError;

/// JPEG quality of served frames.
const JPEG_QUALITY: u8 = 85;

/// The depth range mapped to colours, metres (closer or farther saturates; 0 = no reading,
/// drawn black).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthRange {
    pub near_m: f64,
    pub far_m: f64,
}

impl Default for DepthRange {
    fn default() -> Self {
        Self {
            near_m: 0.2,
            far_m: 2.0,
        }
    }
}

/// Colour stops of the depth map, near (warm) to far (cool): distinct in brightness as well as
/// hue, so it reads in greyscale too.
const STOPS: [[f64; 3]; 5] = [
    [252.0, 230.0, 90.0],
    [240.0, 120.0, 40.0],
    [190.0, 40.0, 90.0],
    [80.0, 30.0, 140.0],
    [20.0, 10.0, 50.0],
];

fn depth_colour(mm: u16, range: DepthRange) -> [u8; 3] {
    if mm == 0 {
        return [0, 0, 0];
    }
    let m = f64::from(mm) / 1000.0;
    let x = ((m - range.near_m) / (range.far_m - range.near_m).max(1e-6)).clamp(0.0, 1.0);
    let pos = x * (STOPS.len() - 1) as f64;
    let i = (pos.floor() as usize).min(STOPS.len() - 2);
    let f = pos - i as f64;
    let mut out = [0u8; 3];
    for (c, o) in out.iter_mut().enumerate() {
        *o = (STOPS[i][c] + (STOPS[i + 1][c] - STOPS[i][c]) * f).round() as u8;
    }
    out
}

fn jpeg(rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>, ApiError> {
    let mut out = Vec::with_capacity(rgb.len() / 8 + 1024);
    JpegEncoder::new_with_quality(&mut out, JPEG_QUALITY)
        .encode(rgb, width, height, image::ExtendedColorType::Rgb8)
        .map_err(|e| ApiError::Internal(format!("encoding a JPEG: {e}")))?;
    Ok(out)
}

fn colour_map(mm: impl Iterator<Item = u16>, range: DepthRange) -> Vec<u8> {
    mm.flat_map(|v| depth_colour(v, range)).collect()
}

fn pixels(img: &RawImage) -> Result<Pixels, taco_dataset::frames::FrameError> {
    taco_dataset::frames::decode_raw(&img.encoding, img.width, img.height, img.step, &img.data)
}

/// A raw image as rgb8 pixels: decoded by the one frame pipeline (`taco_dataset::frames`, the
/// decoder every model input takes), depth colour-mapped; 32FC1 metres (which no model reads)
/// here.
fn raw_to_rgb(img: &RawImage, range: DepthRange) -> Result<Vec<u8>, ApiError> {
    if img.encoding == "32FC1" {
        let (w, h, step) = (img.width as usize, img.height as usize, img.step as usize);
        if step < w * 4 || img.data.len() < step * h.saturating_sub(1) + w * 4 {
            return Err(ApiError::Broken(format!(
                "{w}×{h} 32FC1 frame has {} bytes",
                img.data.len()
            )));
        }
        let mm = (0..h).flat_map(|y| {
            img.data[y * step..y * step + w * 4]
                .chunks_exact(4)
                .map(|p| {
                    let m = f32::from_le_bytes([p[0], p[1], p[2], p[3]]);
                    if m.is_finite() && m > 0.0 {
                        (m * 1000.0).min(65535.0) as u16
                    } else {
                        0
                    }
                })
        });
        return Ok(colour_map(mm, range));
    }
    match pixels(img).map_err(|e| ApiError::Broken(format!("frame: {e}")))? {
        Pixels::Rgb { data, .. } => Ok(data),
        Pixels::Depth { mm, .. } => Ok(colour_map(mm.into_iter(), range)),
    }
}

/// Depth values of a depth frame, mm (`None` for colour frames and undecodable ones).
fn depth_mm(encoding: &str, data: &[u8]) -> Option<Vec<u16>> {
    if encoding == RawImage::ENCODING {
        let img = taco_proto::decode::<RawImage>(encoding, data).ok()?;
        match pixels(&img).ok()? {
            Pixels::Depth { mm, .. } => Some(mm),
            Pixels::Rgb { .. } => None,
        }
    } else if encoding == CompressedImage::ENCODING {
        let img = taco_proto::decode::<CompressedImage>(encoding, data).ok()?;
        match image::load_from_memory(&img.data).ok()? {
            image::DynamicImage::ImageLuma16(d) => Some(d.into_raw()),
            _ => None,
        }
    } else {
        None
    }
}

/// The range that spans a depth frame's readings (2nd to 98th percentile), for a colour map
/// that uses its whole scale on this camera; `None` for colour frames.
pub fn depth_range_of(encoding: &str, data: &[u8]) -> Option<DepthRange> {
    let mut mm: Vec<u16> = depth_mm(encoding, data)?
        .into_iter()
        .filter(|v| *v > 0)
        .collect();
    if mm.is_empty() {
        return None;
    }
    mm.sort_unstable();
    let at = |q: f64| f64::from(mm[((mm.len() - 1) as f64 * q) as usize]) / 1000.0;
    let (near_m, far_m) = (at(0.02), at(0.98));
    Some(DepthRange {
        near_m,
        far_m: far_m.max(near_m + 0.05),
    })
}

/// One recorded frame message (`encoding` is the channel's Zenoh encoding,
/// `application/protobuf;foxglove.RawImage`…) as a JPEG for the browser.
pub fn to_jpeg(encoding: &str, data: &[u8], range: DepthRange) -> Result<Vec<u8>, ApiError> {
    if encoding == RawImage::ENCODING {
        let img = taco_proto::decode::<RawImage>(encoding, data)
            .map_err(|e| ApiError::Broken(format!("frame: {e}")))?;
        let rgb = raw_to_rgb(&img, range)?;
        jpeg(&rgb, img.width, img.height)
    } else if encoding == CompressedImage::ENCODING {
        let img = taco_proto::decode::<CompressedImage>(encoding, data)
            .map_err(|e| ApiError::Broken(format!("frame: {e}")))?;
        if img.format.eq_ignore_ascii_case("jpeg") || img.format.eq_ignore_ascii_case("jpg") {
            return Ok(img.data.to_vec());
        }
        let decoded = image::load_from_memory(&img.data)
            .map_err(|e| ApiError::Broken(format!("{} frame: {e}", img.format)))?;
        let (w, h) = (decoded.width(), decoded.height());
        let rgb = match decoded {
            image::DynamicImage::ImageLuma16(d) => colour_map(d.as_raw().iter().copied(), range),
            other => other.to_rgb8().into_raw(),
        };
        jpeg(&rgb, w, h)
    } else {
        Err(ApiError::Broken(format!("{encoding:?} is not an image")))
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn depth_colours_run_from_near_to_far_and_zero_is_black() {
        let r = DepthRange::default();
        assert_eq!(depth_colour(0, r), [0, 0, 0]);
        assert_eq!(depth_colour(100, r), [252, 230, 90]);
        assert_eq!(depth_colour(5000, r), [20, 10, 50]);
        let mid = depth_colour(1100, r);
        assert_ne!(mid, depth_colour(200, r));
        // Brightness falls with distance.
        let lum = |c: [u8; 3]| u32::from(c[0]) + u32::from(c[1]) + u32::from(c[2]);
        let mut last = u32::MAX;
        for mm in (200..=2000).step_by(100) {
            let l = lum(depth_colour(mm, r));
            assert!(l <= last, "{mm} mm");
            last = l;
        }
    }

    #[test]
    fn a_depth_range_spans_the_frames_readings() {
        let mut img = taco_proto::examples::raw_depth(10, 10);
        let mm: Vec<u16> = (0..100)
            .map(|i| if i == 0 { 0 } else { 300 + 10 * i })
            .collect();
        img.data = mm
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect::<Vec<u8>>()
            .into();
        let bytes = img.encode().unwrap();
        let r = depth_range_of(RawImage::ENCODING, &bytes).unwrap();
        assert!(
            (0.31..0.34).contains(&r.near_m) && (1.25..1.29).contains(&r.far_m),
            "{r:?}"
        );
        let rgb = taco_proto::examples::raw_rgb(4, 4).encode().unwrap();
        assert_eq!(depth_range_of(RawImage::ENCODING, &rgb), None);
    }

    #[test]
    fn raw_frames_become_jpegs_of_their_size() {
        for img in [
            taco_proto::examples::raw_rgb(16, 12),
            taco_proto::examples::raw_depth(16, 12),
        ] {
            let bytes = img.encode().unwrap();
            let jpg = to_jpeg(RawImage::ENCODING, &bytes, DepthRange::default()).unwrap();
            let back = image::load_from_memory(&jpg).unwrap();
            assert_eq!((back.width(), back.height()), (16, 12));
        }
        let mut short = taco_proto::examples::raw_rgb(16, 12);
        short.data.truncate(10);
        assert!(matches!(
            raw_to_rgb(&short, DepthRange::default()),
            Err(ApiError::Broken(_))
        ));
        assert!(matches!(
            to_jpeg(RawImage::ENCODING, b"\xff\xff", DepthRange::default()),
            Err(ApiError::Broken(_))
        ));
    }
}
