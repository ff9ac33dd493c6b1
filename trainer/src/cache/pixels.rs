//! Frames as the cache (and the policy server, for live frames) stores them: decoded from
//! the wire's raw or compressed images and brought to a modality's size.

use taco_proto::{CompressedImage, RawImage, WireMessage};

/// A decoded image before it is brought to a modality's size.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Pixels {
    pub width: u32,
    pub height: u32,
    /// `rgb8` or `16UC1` (little-endian millimetres).
    pub encoding: String,
    pub data: Vec<u8>,
}

/// A JPEG or PNG file as pixels: 16-bit greyscale for depth, rgb8 otherwise.
pub fn decode_compressed(data: &[u8], depth: bool) -> Result<Pixels, String> {
    let decoded = image::load_from_memory(data).map_err(|e| e.to_string())?;
    Ok(if depth {
        let d = decoded.to_luma16();
        let (width, height) = d.dimensions();
        Pixels {
            width,
            height,
            encoding: "16UC1".into(),
            data: d.as_raw().iter().flat_map(|v| v.to_le_bytes()).collect(),
        }
    } else {
        let rgb = decoded.to_rgb8();
        let (width, height) = rgb.dimensions();
        Pixels {
            width,
            height,
            encoding: "rgb8".into(),
            data: rgb.into_raw(),
        }
    })
}

/// Decodes a frame to the modality's size: rgb → `H·W·3` bytes, depth → `H·W` i16 LE bytes.
/// `encoding` is the wire type (`foxglove.RawImage` or `foxglove.CompressedImage`). The policy
/// server feeds live frames through [`fit_pixels`], the second half of this, so a served model
/// sees its inputs resized exactly as in training.
pub fn decode_frame(
    encoding: &str,
    data: &[u8],
    depth: bool,
    width: u32,
    height: u32,
) -> Result<Vec<u8>, String> {
    let pixels = if encoding == RawImage::ENCODING {
        let img = taco_proto::decode::<RawImage>(encoding, data).map_err(|e| e.to_string())?;
        Pixels {
            width: img.width,
            height: img.height,
            encoding: img.encoding,
            data: img.data.to_vec(),
        }
    } else if encoding == CompressedImage::ENCODING {
        let img =
            taco_proto::decode::<CompressedImage>(encoding, data).map_err(|e| e.to_string())?;
        decode_compressed(&img.data, depth)?
    } else {
        return Err(format!("{encoding:?} is not an image"));
    };
    fit_pixels(pixels, depth, width, height)
}

/// Pixels at `width × height`: colour resized bilinearly (kept when already that size), depth
/// by nearest neighbour and saturated to int16 millimetres, as the cache stores them.
pub fn fit_pixels(p: Pixels, depth: bool, width: u32, height: u32) -> Result<Vec<u8>, String> {
    let Pixels {
        width: w,
        height: h,
        encoding: raw_encoding,
        data: pixels,
    } = p;
    if depth {
        if raw_encoding != "16UC1" || pixels.len() != (w * h * 2) as usize {
            return Err(format!(
                "depth frame is {raw_encoding} with {} bytes for {w}×{h}",
                pixels.len()
            ));
        }
        let mm: Vec<u16> = pixels
            .chunks_exact(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]))
            .collect();
        let mut out = Vec::with_capacity((width * height * 2) as usize);
        for y in 0..height {
            let sy = (u64::from(y) * u64::from(h) / u64::from(height)) as u32;
            for x in 0..width {
                let sx = (u64::from(x) * u64::from(w) / u64::from(width)) as u32;
                let v = mm[(sy * w + sx) as usize].min(i16::MAX as u16) as i16;
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        Ok(out)
    } else {
        if raw_encoding != "rgb8" || pixels.len() != (w * h * 3) as usize {
            return Err(format!(
                "colour frame is {raw_encoding} with {} bytes for {w}×{h}",
                pixels.len()
            ));
        }
        if (w, h) == (width, height) {
            return Ok(pixels);
        }
        let img = image::RgbImage::from_raw(w, h, pixels).ok_or("frame size mismatch")?;
        Ok(
            image::imageops::resize(&img, width, height, image::imageops::FilterType::Triangle)
                .into_raw(),
        )
    }
}
