//! Image augmentation on tensors, drawn independently for every frame of a window as the
//! reference does (`tacorl-reference.md` §1.4): DrQ-v2's random shift (replicate-pad, crop
//! back at an integer offset) and colour jitter (brightness, contrast, hue).
//!
//! The loader thread only draws the random numbers (from its seeded [`crate::rng::Rng`], so
//! batches do not depend on libtorch's global generator or on thread timing) and gathers the
//! uint8 frames; the arithmetic runs in the update's thread on the training device, where it
//! uses every core (or the GPU) instead of competing with the update for them.
//!
//! Colour jitter is one affine map per image: brightness `b` and contrast `c` (blend with the
//! image's mean grey) and a hue rotation `H` about the grey axis in YIQ space compose to
//! `x ↦ c·b·H·x + (1 − c)·b·m`, clamped once at the end. torchvision clamps after each of its
//! three steps (in random order) and rotates hue in HSV; the difference is confined to
//! saturated pixels and is the price of one pass over the batch instead of ten.

use tch::{Kind, Tensor};

use crate::rng::Rng;

/// Per-image integer offsets in `[0, 2·pad]` (rows, columns) for [`shift_nhwc`].
pub fn draw_shifts(rng: &mut Rng, n: usize, pad: u32) -> (Vec<i64>, Vec<i64>) {
    let span = 2 * pad as usize;
    let dy = (0..n).map(|_| rng.int_in(0, span) as i64).collect();
    let dx = (0..n).map(|_| rng.int_in(0, span) as i64).collect();
    (dy, dx)
}

/// `x` `[N, H, W, C]` (any dtype): image `n` becomes the `H×W` crop at `(dy[n], dx[n])` of
/// itself padded by `pad` with replicated edges. Returned as `[N, C, H, W]`, contiguous.
///
/// Done as two row gathers (`index_select` copies whole rows, which is fast, where an
/// element-wise `gather` is not): rows of `[N·H, W·C]`, then, transposed, rows of `[N·W, H·C]`.
pub fn shift_nhwc(x: &Tensor, pad: i64, dy: &[i64], dx: &[i64]) -> Tensor {
    let size = x.size();
    let (n, h, w, c) = (size[0], size[1], size[2], size[3]);
    if pad == 0 || n == 0 {
        return x.permute([0, 3, 1, 2]).contiguous();
    }
    let device = x.device();
    // Flat row indices: image k's row i comes from its row clamp(i + d_k − pad).
    let rows_of = |d: &[i64], side: i64| {
        let offsets = Tensor::from_slice(d).to_device(device).unsqueeze(1) - pad;
        let base = (Tensor::arange(n, (Kind::Int64, device)) * side).unsqueeze(1);
        ((Tensor::arange(side, (Kind::Int64, device)).unsqueeze(0) + offsets).clamp(0, side - 1)
            + base)
            .view([-1])
    };
    let x = x
        .contiguous()
        .view([n * h, w * c])
        .index_select(0, &rows_of(dy, h));
    let t = x
        .view([n, h, w, c])
        .permute([0, 2, 1, 3])
        .contiguous()
        .view([n * w, h * c]);
    let t = t.index_select(0, &rows_of(dx, w)).view([n, w, h, c]);
    t.permute([0, 3, 2, 1]).contiguous()
}

/// Jitter factors per image: brightness and contrast in `[1 − s, 1 + s]`, hue in `[−h, h]`
/// turns.
pub fn draw_jitter(
    rng: &mut Rng,
    n: usize,
    brightness: f64,
    contrast: f64,
    hue: f64,
) -> Vec<[f32; 3]> {
    (0..n)
        .map(|_| {
            [
                rng.uniform_in(1.0 - brightness, 1.0 + brightness) as f32,
                rng.uniform_in(1.0 - contrast, 1.0 + contrast) as f32,
                rng.uniform_in(-hue, hue) as f32,
            ]
        })
        .collect()
}

const RGB_TO_YIQ: [[f64; 3]; 3] = [
    [0.299, 0.587, 0.114],
    [0.596, -0.274, -0.322],
    [0.211, -0.523, 0.312],
];
/// The exact inverse of [`RGB_TO_YIQ`] (so that a zero rotation is the identity).
fn yiq_to_rgb() -> [[f64; 3]; 3] {
    let m = RGB_TO_YIQ;
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    let mut inv = [[0.0; 3]; 3];
    for (i, row) in inv.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            let (r0, r1) = ((j + 1) % 3, (j + 2) % 3);
            let (c0, c1) = ((i + 1) % 3, (i + 2) % 3);
            *v = (m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0]) / det;
        }
    }
    inv
}

fn matmul3(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut out = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    out
}

/// The RGB → RGB matrix that rotates hue by `turns` (of a full circle) about the grey axis.
pub fn hue_matrix(turns: f64) -> [[f64; 3]; 3] {
    let (s, c) = (turns * std::f64::consts::TAU).sin_cos();
    let rot = [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]];
    matmul3(&yiq_to_rgb(), &matmul3(&rot, &RGB_TO_YIQ))
}

/// `x` `[N, 3, H, W]` float in [0, 1] → jittered, in [0, 1].
pub fn colour_jitter(x: &Tensor, factors: &[[f32; 3]]) -> Tensor {
    let (n, c, h, w) = x.size4().unwrap_or((0, 0, 0, 0));
    if n == 0 {
        return x.shallow_clone();
    }
    let (a, d) = jitter_affine(x, factors);
    (a.bmm(&x.view([n, c, h * w])) + d.unsqueeze(-1))
        .clamp(0.0, 1.0)
        .view([n, c, h, w])
}

/// The per-image affine map of the jitter: `A` `[N, 3, 3]` and `d` `[N, 3]` with
/// `x' = A·x + d` for pixels `x` of `[N, 3, H, W]` (in whatever scale `x` is).
pub fn jitter_affine(x: &Tensor, factors: &[[f32; 3]]) -> (Tensor, Tensor) {
    let n = factors.len() as i64;
    let device = x.device();
    let column = |i: usize| {
        let v: Vec<f32> = factors.iter().map(|f| f[i]).collect();
        Tensor::from_slice(&v).to_device(device).view([n, 1])
    };
    let (b, c) = (column(0), column(1));
    let hue: Vec<f32> = factors
        .iter()
        .flat_map(|f| {
            hue_matrix(f64::from(f[2]))
                .into_iter()
                .flatten()
                .map(|v| v as f32)
        })
        .collect();
    let hue = Tensor::from_slice(&hue).to_device(device).view([n, 3, 3]);
    let grey_weights = Tensor::from_slice(&[0.299f32, 0.587, 0.114]).to_device(device);
    // Mean grey per image, from the per-channel means: [N, 3] · [3].
    let mean = x
        .to_kind(Kind::Float)
        .mean_dim([2i64, 3].as_slice(), false, Kind::Float)
        .matmul(&grey_weights);
    let scale = (&c * &b).unsqueeze(-1);
    let a = hue * scale;
    let d = ((-&c + 1.0) * &b * mean.unsqueeze(1)).expand([n, 3], false);
    (a, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shift_is_a_replicate_padded_crop() {
        // One 4×4 single-channel image 0..16, pad 1, offset (0, 2): rows shift down by one
        // (the top row replicated), columns left by one (the right column replicated).
        let x = Tensor::arange(16, (Kind::Uint8, tch::Device::Cpu)).view([1, 4, 4, 1]);
        let y = shift_nhwc(&x, 1, &[0], &[2]);
        let got: Vec<u8> = Vec::try_from(y.view([-1])).unwrap_or_default();
        let expected = [1, 2, 3, 3, 1, 2, 3, 3, 5, 6, 7, 7, 9, 10, 11, 11];
        assert_eq!(got, expected);
        let nchw = x.permute([0, 3, 1, 2]);
        assert!(shift_nhwc(&x, 1, &[1], &[1]).equal(&nchw));
        // Several images and channels: each shifted by its own offsets, channels kept apart.
        let x = Tensor::arange(2 * 5 * 6 * 3, (Kind::Int64, tch::Device::Cpu)).view([2, 5, 6, 3]);
        let (dy, dx) = ([0i64, 4], [3i64, 1]);
        let y = shift_nhwc(&x, 2, &dy, &dx);
        assert_eq!(y.size(), [2, 3, 5, 6]);
        for k in 0..2usize {
            for ch in 0..3 {
                for i in 0..5i64 {
                    for j in 0..6i64 {
                        let si = (i + dy[k] - 2).clamp(0, 4);
                        let sj = (j + dx[k] - 2).clamp(0, 5);
                        let expected = x.int64_value(&[k as i64, si, sj, ch]);
                        assert_eq!(y.int64_value(&[k as i64, ch, i, j]), expected);
                    }
                }
            }
        }
    }

    #[test]
    fn jitter_identity_brightness_and_hue() {
        let mut rng = Rng::new(1);
        let x = Tensor::rand([2, 3, 5, 5], (Kind::Float, tch::Device::Cpu)) * 0.8 + 0.1;
        let same = colour_jitter(&x, &[[1.0, 1.0, 0.0], [1.0, 1.0, 0.0]]);
        assert!((same - &x).abs().max().double_value(&[]) < 1e-5);
        // Brightness alone scales; contrast alone blends with the mean grey.
        let bright = colour_jitter(&x, &[[1.1, 1.0, 0.0], [1.1, 1.0, 0.0]]);
        assert!(
            (bright - (&x * 1.1).clamp(0.0, 1.0))
                .abs()
                .max()
                .double_value(&[])
                < 1e-5
        );
        let grey = Tensor::full([1, 3, 2, 2], 0.4, (Kind::Float, tch::Device::Cpu));
        let g = colour_jitter(&grey, &[[1.0, 0.5, 0.25]]);
        assert!(
            (g - 0.4).abs().max().double_value(&[]) < 1e-5,
            "grey must stay grey"
        );
        let red = Tensor::from_slice(&[0.8f32, 0.1, 0.1]).view([1, 3, 1, 1]);
        let turned = colour_jitter(&red, &[[1.0, 1.0, 1.0 / 3.0]]);
        assert!(
            turned.get(0).get(0).double_value(&[0, 0]) < 0.5,
            "a third of a turn moves red away"
        );
        let f = draw_jitter(&mut rng, 1, 0.1, 0.1, 0.02);
        assert!((0.9..=1.1).contains(&f[0][0]) && f[0][2].abs() <= 0.02);
    }
}
