//! What a batch is gathered from (a modality of the cache) and what the loader thread hands
//! over per modality: frames gathered, augmentation drawn, converted and applied by
//! [`RawPart::finish`] on the training device.

use tch::{Device, Kind, Tensor};

use crate::augment;
use crate::models::Obs;

#[derive(Debug)]
pub(super) enum Source {
    Rgb {
        frames: Tensor,
        pad: i64,
    },
    Depth {
        frames: Tensor,
        pad: i64,
        near_m: f64,
        far_m: f64,
    },
    State {
        values: Tensor,
        mean: Tensor,
        std: Tensor,
    },
}

/// One modality of a [`RawBatch`]: gathered frames and the augmentation drawn for them.
#[derive(Debug)]
pub(super) enum RawPart {
    /// `[N, H, W, 3]` uint8.
    Rgb {
        pixels: Tensor,
        pad: i64,
        shifts: Option<(Vec<i64>, Vec<i64>)>,
        jitter: Option<Vec<[f32; 3]>>,
    },
    /// `[N, H, W]` int16 millimetres.
    Depth {
        mm: Tensor,
        pad: i64,
        shifts: Option<(Vec<i64>, Vec<i64>)>,
        near_m: f64,
        far_m: f64,
    },
    /// `[N, D]` normalised.
    State(Tensor),
}

impl RawPart {
    /// Converts and augments on `device`, then reshapes to `lead` leading dims.
    pub(super) fn finish(self, device: Device, lead: &[i64]) -> Tensor {
        let shape = |t: &Tensor| -> Vec<i64> {
            lead.iter()
                .copied()
                .chain(t.size()[1..].iter().copied())
                .collect()
        };
        match self {
            Self::Rgb {
                pixels,
                pad,
                shifts,
                jitter,
            } => {
                let x = pixels.to_device(device);
                // NCHW, contiguous: the layout the convolutions are fastest on.
                let x = match &shifts {
                    Some((dy, dx)) => augment::shift_nhwc(&x, pad, dy, dx),
                    None => x.permute([0, 3, 1, 2]).contiguous(),
                }
                .to_kind(Kind::Float);
                let (n, c, h, w) = x.size4().unwrap_or((0, 0, 0, 0));
                let out = match &jitter {
                    Some(f) => {
                        // [0, 255] → jitter → [0, 1] clamp → [−1, 1], in one affine map.
                        let (a, d) = augment::jitter_affine(&x, f);
                        let d = d * (2.0 / 255.0) - 1.0;
                        let mut y = d.unsqueeze(-1).baddbmm(
                            &(a * (2.0 / 255.0)),
                            &x.view([n, c, h * w]),
                            1.0,
                            1.0,
                        );
                        let _ = y.clamp_(-1.0, 1.0);
                        y.view([n, c, h, w])
                    }
                    None => x * (2.0 / 255.0) - 1.0,
                };
                out.view(shape(&out).as_slice())
            }
            Self::Depth {
                mm,
                pad,
                shifts,
                near_m,
                far_m,
            } => {
                let x = mm.to_device(device).unsqueeze(-1);
                let x = match &shifts {
                    Some((dy, dx)) => augment::shift_nhwc(&x, pad, dy, dx),
                    None => x.permute([0, 3, 1, 2]),
                };
                let m = x.to_kind(Kind::Float) / 1000.0;
                let out = (m.clamp(near_m, far_m) - near_m) / ((far_m - near_m) / 2.0) - 1.0;
                out.view(shape(&out).as_slice())
            }
            Self::State(t) => {
                let t = t.to_device(device);
                t.view(shape(&t).as_slice())
            }
        }
    }
}

pub(super) fn finish_parts(parts: Vec<RawPart>, device: Device, lead: &[i64]) -> Obs {
    parts.into_iter().map(|p| p.finish(device, lead)).collect()
}
