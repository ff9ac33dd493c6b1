//! The one frame pipeline: every camera frame a model reads — in the derived dataset, in the
//! training cache, as a served policy's live frame or goal, in the simulator's evaluation —
//! is decoded and resized here, so a closed loop feeds its policy the bytes it was trained on.
//!
//! - **Decode**: `foxglove.RawImage` (rgb8, bgr8, rgba8, bgra8, mono8; 16UC1 / mono16 depth
//!   in millimetres; rows with padding) or `foxglove.CompressedImage` (JPEG, PNG; 16-bit PNG
//!   for depth) into [`Pixels`]: rgb8, or u16 millimetres.
//! - **Resize**: colour by a bilinear convolution (anti-aliased when shrinking,
//!   `fast_image_resize`); depth by the nearest pixel to each destination pixel's centre, so
//!   no depth is invented between an edge and the background.
//! - **A model's input** ([`FramePath`]): training resizes twice — `taco derive` to the
//!   dataset's size, then the cache to the model's — so a live frame takes the same two steps
//!   (a frame already at either size skips what it has had); depth is saturated to int16
//!   millimetres, as the cache stores it.

use fast_image_resize as fir;
use taco_proto::{CompressedImage, RawImage, WireMessage};

/// A frame that cannot become pixels.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    #[error("{0:?} is not an image message")]
    NotAnImage(String),
    #[error("image message does not decode: {0}")]
    Wire(#[source] taco_proto::DecodeError),
    #[error("unsupported pixel encoding {0:?}")]
    Encoding(String),
    #[error("{what}: {got} bytes for {width}×{height} (step {step})")]
    Size {
        what: String,
        got: usize,
        width: u32,
        height: u32,
        step: u32,
    },
    #[error("{format} image does not decode: {source}")]
    Compressed {
        format: String,
        #[source]
        source: image::ImageError,
    },
    #[error("a {0} frame where a {1} frame was expected")]
    Kind(&'static str, &'static str),
    /// The pixels do not make an image of their stated size.
    #[error("resizing: {0}")]
    ResizeBuffer(#[source] fir::ImageBufferError),
    #[error("resizing: {0}")]
    Resize(#[source] fir::ResizeError),
}

/// Equal when the same variant says the same thing: the sources (decoder errors, which cannot
/// be compared) by their message.
impl PartialEq for FrameError {
    fn eq(&self, other: &Self) -> bool {
        std::mem::discriminant(self) == std::mem::discriminant(other)
            && self.to_string() == other.to_string()
    }
}

impl Eq for FrameError {}

/// Decoded pixels: `rgb8` (`w·h·3` bytes) or depth (`w·h` u16 millimetres).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Pixels {
    Rgb {
        width: u32,
        height: u32,
        data: Vec<u8>,
    },
    Depth {
        width: u32,
        height: u32,
        mm: Vec<u16>,
    },
}

impl Pixels {
    pub fn size(&self) -> (u32, u32) {
        match self {
            Self::Rgb { width, height, .. } | Self::Depth { width, height, .. } => {
                (*width, *height)
            }
        }
    }

    pub fn is_depth(&self) -> bool {
        matches!(self, Self::Depth { .. })
    }

    /// Raw bytes and their encoding: rgb8, or 16UC1 little-endian.
    pub fn into_raw(self) -> (&'static str, Vec<u8>) {
        match self {
            Self::Rgb { data, .. } => ("rgb8", data),
            Self::Depth { mm, .. } => ("16UC1", mm.iter().flat_map(|v| v.to_le_bytes()).collect()),
        }
    }
}

/// Raw pixel bytes as they come in a `RawImage` or an observation's `ImageFrame`.
pub fn decode_raw(
    encoding: &str,
    width: u32,
    height: u32,
    step: u32,
    data: &[u8],
) -> Result<Pixels, FrameError> {
    let bpp: u32 = match encoding {
        "rgb8" | "bgr8" => 3,
        "rgba8" | "bgra8" => 4,
        "mono8" | "8UC1" => 1,
        "16UC1" | "mono16" => 2,
        other => return Err(FrameError::Encoding(other.to_owned())),
    };
    let row = (width * bpp) as usize;
    let step = if step == 0 { width * bpp } else { step };
    let need = (step as usize) * (height.max(1) as usize - 1) + row;
    if (step as usize) < row || data.len() < need || (height == 0 && !data.is_empty()) {
        return Err(FrameError::Size {
            what: encoding.to_owned(),
            got: data.len(),
            width,
            height,
            step,
        });
    }
    let rows = (0..height as usize).map(|r| &data[r * step as usize..r * step as usize + row]);
    Ok(match encoding {
        "16UC1" | "mono16" => Pixels::Depth {
            width,
            height,
            mm: rows
                .flat_map(|r| r.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]])))
                .collect(),
        },
        _ => {
            let mut out = Vec::with_capacity((width * height * 3) as usize);
            for r in rows {
                for px in r.chunks_exact(bpp as usize) {
                    match encoding {
                        "rgb8" => out.extend_from_slice(px),
                        "bgr8" => out.extend_from_slice(&[px[2], px[1], px[0]]),
                        "rgba8" => out.extend_from_slice(&px[..3]),
                        "bgra8" => out.extend_from_slice(&[px[2], px[1], px[0]]),
                        _ => out.extend_from_slice(&[px[0], px[0], px[0]]),
                    }
                }
            }
            Pixels::Rgb {
                width,
                height,
                data: out,
            }
        }
    })
}

/// A JPEG or PNG file: 16-bit greyscale for depth, rgb8 otherwise.
pub fn decode_compressed(format: &str, data: &[u8], depth: bool) -> Result<Pixels, FrameError> {
    let decoded = image::load_from_memory(data).map_err(|source| FrameError::Compressed {
        format: format.to_owned(),
        source,
    })?;
    Ok(if depth {
        let d = decoded.to_luma16();
        let (width, height) = d.dimensions();
        Pixels::Depth {
            width,
            height,
            mm: d.into_raw(),
        }
    } else {
        let rgb = decoded.to_rgb8();
        let (width, height) = rgb.dimensions();
        Pixels::Rgb {
            width,
            height,
            data: rgb.into_raw(),
        }
    })
}

/// A wire camera message (`foxglove.RawImage` or `foxglove.CompressedImage` bytes, by their
/// Zenoh encoding); `depth` says how a compressed image is read. Also returns the message's
/// stamp and frame id.
pub fn decode_wire(
    wire_encoding: &str,
    payload: &[u8],
    depth: bool,
) -> Result<(Pixels, Option<taco_proto::Timestamp>, String), FrameError> {
    if wire_encoding == RawImage::ENCODING {
        let img = RawImage::decode(payload).map_err(FrameError::Wire)?;
        let p = decode_raw(&img.encoding, img.width, img.height, img.step, &img.data)?;
        Ok((p, img.timestamp, img.frame_id))
    } else if wire_encoding == CompressedImage::ENCODING {
        let img = CompressedImage::decode(payload).map_err(FrameError::Wire)?;
        let p = decode_compressed(&img.format, &img.data, depth)?;
        Ok((p, img.timestamp, img.frame_id))
    } else {
        Err(FrameError::NotAnImage(wire_encoding.to_owned()))
    }
}

/// `p` at `width × height` (unchanged when already that size).
pub fn resize(p: Pixels, width: u32, height: u32) -> Result<Pixels, FrameError> {
    if p.size() == (width, height) {
        return Ok(p);
    }
    Ok(match p {
        Pixels::Rgb {
            width: sw,
            height: sh,
            data,
        } => {
            let src = fir::images::Image::from_vec_u8(sw, sh, data, fir::PixelType::U8x3)
                .map_err(FrameError::ResizeBuffer)?;
            let mut dst = fir::images::Image::new(width, height, fir::PixelType::U8x3);
            let options = fir::ResizeOptions::new()
                .resize_alg(fir::ResizeAlg::Convolution(fir::FilterType::Bilinear));
            fir::Resizer::new()
                .resize(&src, &mut dst, &options)
                .map_err(FrameError::Resize)?;
            Pixels::Rgb {
                width,
                height,
                data: dst.into_vec(),
            }
        }
        Pixels::Depth {
            width: sw,
            height: sh,
            mm,
        } => {
            let (sw, sh) = (sw as usize, sh as usize);
            let (w, h) = (width as usize, height as usize);
            let mut out = Vec::with_capacity(w * h);
            for y in 0..h {
                // The centre of the destination pixel, mapped back.
                let sy = ((y * 2 + 1) * sh / (h * 2)).min(sh.saturating_sub(1));
                for x in 0..w {
                    let sx = ((x * 2 + 1) * sw / (w * 2)).min(sw.saturating_sub(1));
                    out.push(mm.get(sy * sw + sx).copied().unwrap_or(0));
                }
            }
            Pixels::Depth {
                width,
                height,
                mm: out,
            }
        }
    })
}

/// How a frame becomes a model's input: the dataset's size (`taco derive --resize`) if it
/// had one, then the model's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FramePath {
    pub derived: Option<(u32, u32)>,
    pub model: (u32, u32),
}

impl FramePath {
    /// The model's input bytes: rgb8, or int16 LE millimetres (saturated). A frame at the
    /// model's size is taken as it is, one at the dataset's size is resized once, any other
    /// takes both steps as the training data did.
    pub fn model_bytes(&self, p: Pixels, depth: bool) -> Result<Vec<u8>, FrameError> {
        match (depth, p.is_depth()) {
            (true, false) => return Err(FrameError::Kind("colour", "depth")),
            (false, true) => return Err(FrameError::Kind("depth", "colour")),
            _ => {}
        }
        let size = p.size();
        let p = match self.derived {
            Some(d) if size != self.model && size != d => resize(p, d.0, d.1)?,
            _ => p,
        };
        let p = resize(p, self.model.0, self.model.1)?;
        Ok(match p {
            Pixels::Rgb { data, .. } => data,
            Pixels::Depth { mm, .. } => mm
                .iter()
                .flat_map(|&v| (v.min(i16::MAX as u16) as i16).to_le_bytes())
                .collect(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_encodings_with_row_padding_decode_to_rgb_and_millimetres() {
        // 2×2, rows padded to 8 bytes.
        let bgr = [1, 2, 3, 4, 5, 6, 0, 0, 7, 8, 9, 10, 11, 12, 0, 0];
        let p = decode_raw("bgr8", 2, 2, 8, &bgr).unwrap();
        assert_eq!(
            p,
            Pixels::Rgb {
                width: 2,
                height: 2,
                data: vec![3, 2, 1, 6, 5, 4, 9, 8, 7, 12, 11, 10]
            }
        );
        let rgba = [1, 2, 3, 255, 4, 5, 6, 255];
        assert_eq!(
            decode_raw("rgba8", 2, 1, 0, &rgba).unwrap().into_raw().1,
            vec![1, 2, 3, 4, 5, 6]
        );
        let depth = [0x10, 0x27, 0xff, 0xff];
        assert_eq!(
            decode_raw("16UC1", 2, 1, 4, &depth).unwrap(),
            Pixels::Depth {
                width: 2,
                height: 1,
                mm: vec![10_000, 65_535]
            }
        );
        assert!(matches!(
            decode_raw("rgb8", 4, 4, 12, &[0; 40]),
            Err(FrameError::Size { .. })
        ));
        assert!(matches!(
            decode_raw("yuv422", 1, 1, 0, &[0; 2]),
            Err(FrameError::Encoding(_))
        ));
    }

    #[test]
    fn the_path_takes_the_training_data_steps_and_saturates_depth() {
        let big = Pixels::Rgb {
            width: 40,
            height: 30,
            data: (0..40 * 30 * 3).map(|i| (i * 7 % 251) as u8).collect(),
        };
        let path = FramePath {
            derived: Some((20, 20)),
            model: (8, 8),
        };
        // Two steps from the camera's size …
        let two = resize(resize(big.clone(), 20, 20).unwrap(), 8, 8).unwrap();
        assert_eq!(
            path.model_bytes(big.clone(), false).unwrap(),
            two.into_raw().1
        );
        // … one from the dataset's, none at the model's.
        let derived = resize(big, 20, 20).unwrap();
        let once = resize(derived.clone(), 8, 8).unwrap();
        assert_eq!(
            path.model_bytes(derived, false).unwrap(),
            once.clone().into_raw().1
        );
        assert_eq!(
            path.model_bytes(once.clone(), false).unwrap(),
            once.into_raw().1
        );
        let d = Pixels::Depth {
            width: 2,
            height: 2,
            mm: vec![1, 40_000, 3, 4],
        };
        let p = FramePath {
            derived: None,
            model: (2, 2),
        };
        assert_eq!(
            p.model_bytes(d.clone(), true).unwrap(),
            [1i16, i16::MAX, 3, 4]
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect::<Vec<_>>()
        );
        assert_eq!(
            p.model_bytes(d, false),
            Err(FrameError::Kind("depth", "colour"))
        );
    }
}
