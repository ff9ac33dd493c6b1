//! Frames as the cache stores them — rgb8, or int16 LE millimetres at a modality's size —
//! through the one frame pipeline (`taco_dataset::frames`), which the policy server's live
//! frames and goals and the simulator's evaluation take too.

use taco_dataset::frames::{self, FrameError};
pub use taco_dataset::frames::{FramePath, Pixels};

/// A JPEG or PNG file as pixels: 16-bit greyscale for depth, rgb8 otherwise.
pub fn decode_compressed(data: &[u8], depth: bool) -> Result<Pixels, FrameError> {
    frames::decode_compressed("compressed", data, depth)
}

/// Decodes a derived frame (`foxglove.RawImage` or `foxglove.CompressedImage` wire bytes) to
/// the modality's size: rgb → `H·W·3` bytes, depth → `H·W` i16 LE bytes. The frame already
/// has the dataset's size, so this is the second of the two resizes a live frame takes.
pub fn decode_frame(
    encoding: &str,
    data: &[u8],
    depth: bool,
    width: u32,
    height: u32,
) -> Result<Vec<u8>, FrameError> {
    let (pixels, _, _) = frames::decode_wire(encoding, data, depth)?;
    fit_pixels(pixels, depth, width, height)
}

/// Pixels at `width × height`, as the cache stores them.
pub fn fit_pixels(p: Pixels, depth: bool, width: u32, height: u32) -> Result<Vec<u8>, FrameError> {
    FramePath {
        derived: None,
        model: (width, height),
    }
    .model_bytes(p, depth)
}
