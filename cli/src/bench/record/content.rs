//! What the recording bench records: camera-like synthetic frames (a textured scene under
//! sensor noise, depth planes with range noise and holes), raw and as JPEG, several variants
//! per camera so that compression sees changing content.

use anyhow::Context as _;
use taco_proto::{CompressedImage, RawImage, Timestamp, WireMessage};

use super::{HD_CAMERAS, HD_HEIGHT, HD_WIDTH, HEIGHT, VARIANTS, WIDTH};

/// A xorshift stream of pseudo-random numbers.
pub(super) struct Noise(pub(super) u64);

impl Noise {
    pub(super) fn new(seed: u64) -> Self {
        Self(0x9E37_79B9_7F4A_7C15 ^ seed.wrapping_add(1).wrapping_mul(0xD1B5_4A32_D192_ED03))
    }

    pub(super) fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    /// Roughly normal, mean 0 and standard deviation 1: a sum of three uniforms on
    /// 0..65536 (mean 98 302.5, standard deviation 65 536 · √(3/12) = 32 768).
    pub(super) fn normal(&mut self) -> f32 {
        let x = self.next();
        let sum: u32 = (0..3).map(|i| ((x >> (16 * i)) & 0xFFFF) as u32).sum();
        (sum as f32 - 98_302.5) / 32_768.0
    }
}

/// A fixed fine texture (surface detail that every frame shares), -1..1.
pub(super) fn texture(x: u32, y: u32) -> f32 {
    let mut h = (u64::from(x / 2) * 0x9E37_79B9) ^ (u64::from(y / 2) * 0x85EB_CA6B);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2C1B_3C6D);
    h ^= h >> 12;
    (h & 0xFF) as f32 / 127.5 - 1.0
}

/// A camera-like 1280×720 rgb8 frame: a lit wall and a wooden table with objects, surface
/// texture, the camera shaking by a pixel or two between frames, and sensor noise (σ ≈ 2.5
/// levels) that differs in every frame. Real camera frames compress about as poorly.
pub(super) fn photo_rgb(camera: usize, variant: usize) -> Vec<u8> {
    let (w, h) = (HD_WIDTH, HD_HEIGHT);
    let mut noise = Noise::new((camera * 1000 + variant) as u64);
    let shift = (variant % 3) as f32 + camera as f32 * 37.0;
    let mut px = Vec::with_capacity((w * h * 3) as usize);
    for y in 0..h {
        for x in 0..w {
            let (fx, fy) = (x as f32 + shift, y as f32);
            let light = 0.75 + 0.25 * (fx * 0.002).sin() * (fy * 0.003 + 0.5).cos();
            let table = fy > 0.45 * h as f32;
            let mut c = if table {
                let grain = (fx * 0.04 + (fy * 0.015).sin() * 4.0).sin() * 14.0;
                [150.0 + grain, 105.0 + grain * 0.8, 70.0 + grain * 0.5]
            } else {
                [190.0 - fy * 0.05, 185.0 - fy * 0.05, 175.0 - fy * 0.04]
            };
            let (ox, oy) = ((fx - 640.0) / 110.0, (fy - 450.0) / 90.0);
            if ox * ox + oy * oy < 1.0 {
                let shade = 1.0 - 0.3 * (ox + oy);
                c = [200.0 * shade, 40.0 * shade, 35.0 * shade];
            } else if (fx - 300.0).abs() < 80.0 && (fy - 420.0).abs() < 60.0 {
                c = [40.0, 90.0 + (fy - 360.0) * 0.3, 160.0];
            }
            let t = texture(x + shift as u32, y) * 6.0;
            for v in c {
                let v = v * light + t + noise.normal() * 2.5;
                px.push(v.clamp(0.0, 255.0) as u8);
            }
        }
    }
    px
}

/// The depth (16UC1, mm) of the same view: the table receding, the objects standing on it,
/// range noise of 0.5 % of the distance and 2 % holes (0 = no return), new in every frame.
pub(super) fn depth_mm(camera: usize, variant: usize) -> Vec<u8> {
    let (w, h) = (HD_WIDTH, HD_HEIGHT);
    let mut noise = Noise::new((camera * 1000 + variant) as u64 ^ 0xDEE9);
    let shift = (variant % 3) as f32 + camera as f32 * 37.0;
    let mut out = Vec::with_capacity((w * h * 2) as usize);
    for y in 0..h {
        for x in 0..w {
            let (fx, fy) = (x as f32 + shift, y as f32);
            let mut d = if fy > 0.45 * h as f32 {
                1600.0 - (fy - 0.45 * h as f32) * 1.6
            } else {
                1900.0 + fx * 0.05
            };
            let (ox, oy) = ((fx - 640.0) / 110.0, (fy - 450.0) / 90.0);
            if ox * ox + oy * oy < 1.0 {
                d = 1050.0 + 60.0 * (ox * ox + oy * oy);
            } else if (fx - 300.0).abs() < 80.0 && (fy - 420.0).abs() < 60.0 {
                d = 1150.0;
            }
            let hole = noise.next() % 100 < 2;
            let v = if hole {
                0.0
            } else {
                d * (1.0 + 0.005 * noise.normal())
            };
            out.extend_from_slice(&(v.max(0.0) as u16).to_le_bytes());
        }
    }
    out
}

pub(super) fn raw_image(width: u32, encoding: &str, bytes_per_px: u32, data: Vec<u8>) -> RawImage {
    RawImage {
        timestamp: stamp(0),
        frame_id: "cam".into(),
        width,
        height: data.len() as u32 / (width * bytes_per_px),
        encoding: encoding.into(),
        step: width * bytes_per_px,
        data: data.into(),
    }
}

/// One stream of a bench: its key and its frames (decoded, to be restamped when published).
pub(super) struct Feed {
    pub(super) key: String,
    pub(super) frames: Vec<RawImage>,
}

/// The RGB-D case's image streams: for each camera `c<i>`, rgb and depth.
pub(super) fn hd_feeds(keys: &taco_proto::Keys) -> anyhow::Result<Vec<Feed>> {
    let mut feeds = Vec::new();
    for c in 0..HD_CAMERAS {
        let name = format!("c{c}");
        feeds.push(Feed {
            key: keys.camera_rgb(&name)?,
            frames: (0..VARIANTS)
                .map(|v| raw_image(HD_WIDTH, "rgb8", 3, photo_rgb(c, v)))
                .collect(),
        });
        feeds.push(Feed {
            key: keys.camera_depth(&name)?,
            frames: (0..VARIANTS)
                .map(|v| raw_image(HD_WIDTH, "16UC1", 2, depth_mm(c, v)))
                .collect(),
        });
    }
    Ok(feeds)
}

pub(super) fn stamp(ns: u64) -> Option<Timestamp> {
    Some(Timestamp::new(
        (ns / 1_000_000_000) as u32,
        (ns % 1_000_000_000) as u32,
    ))
}

/// A textured 640×480 scene with sensor noise, different per variant: raw rgb8 pixels.
pub(super) fn scene_pixels(variant: usize) -> Vec<u8> {
    let mut x = 0x9E37_79B9_7F4A_7C15u64 ^ (variant as u64 + 1).wrapping_mul(0xD1B5_4A32_D192_ED03);
    let mut px = Vec::with_capacity((WIDTH * HEIGHT * 3) as usize);
    for r in 0..HEIGHT {
        for c in 0..WIDTH {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let noise = (x % 9) as i32 - 4;
            let checker = ((r / 40 + c / 40 + variant as u32) % 2) as i32 * 60;
            let base = [
                90 + checker + (c / 8) as i32 % 40,
                110 + checker / 2 + (r / 8) as i32 % 30,
                70 + (variant as i32 * 13) % 50,
            ];
            px.extend(base.map(|v| (v + noise).clamp(0, 255) as u8));
        }
    }
    px
}

/// Frame payloads of one camera: raw `foxglove.RawImage` or JPEG `CompressedImage` (q 85).
pub(super) fn frames(jpeg: bool) -> anyhow::Result<Vec<(String, Vec<u8>)>> {
    (0..VARIANTS)
        .map(|v| {
            let px = scene_pixels(v);
            if jpeg {
                let mut buf = Vec::new();
                image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, 85)
                    .encode(&px, WIDTH, HEIGHT, image::ExtendedColorType::Rgb8)
                    .context("encoding a JPEG frame")?;
                let m = CompressedImage {
                    timestamp: stamp(0),
                    frame_id: "cam".into(),
                    data: buf.into(),
                    format: "jpeg".into(),
                };
                Ok((CompressedImage::ENCODING.to_owned(), m.encode()?))
            } else {
                let m = RawImage {
                    timestamp: stamp(0),
                    frame_id: "cam".into(),
                    width: WIDTH,
                    height: HEIGHT,
                    encoding: "rgb8".into(),
                    step: WIDTH * 3,
                    data: px.into(),
                };
                Ok((RawImage::ENCODING.to_owned(), m.encode()?))
            }
        })
        .collect()
}
