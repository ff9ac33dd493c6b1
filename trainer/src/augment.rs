//! Image augmentation on tensors, drawn independently for every frame of a window as the
//! reference does (`tacorl-reference.md` §1.4): DrQ-v2's random shift (replicate-pad, crop
//! back at an integer offset) and colour jitter (brightness, contrast, hue). The random draws
//! come from the caller (the loader's seeded [`crate::rng::Rng`]) so that batches do not
//! depend on libtorch's global generator or on thread timing.
//!
//! Hue is rotated in YIQ space (a rotation about the grey axis), a close, cheap stand-in for
//! torchvision's HSV round trip; the order is fixed (brightness, contrast, hue) where
//! torchvision permutes it.

use tch::{Kind, Tensor};

use crate::rng::Rng;

/// Per-image integer offsets in `[0, 2·pad]` for [`random_shift`].
pub fn draw_shifts(rng: &mut Rng, n: usize, pad: u32) -> (Vec<i64>, Vec<i64>) {
    let span = 2 * pad as usize;
    let dy = (0..n).map(|_| rng.int_in(0, span) as i64).collect();
    let dx = (0..n).map(|_| rng.int_in(0, span) as i64).collect();
    (dy, dx)
}

/// `x` `[N, C, H, W]`: image `n` becomes the `H×W` crop at `(dy[n], dx[n])` of itself padded
/// by `pad` with replicated edges — one gather per axis.
pub fn random_shift(x: &Tensor, pad: i64, dy: &[i64], dx: &[i64]) -> Tensor {
    let (n, c, h, w) = x.size4().unwrap_or((0, 0, 0, 0));
    if pad == 0 || n == 0 {
        return x.shallow_clone();
    }
    let device = x.device();
    let offsets = |v: &[i64]| Tensor::from_slice(v).to_device(device).unsqueeze(1) - pad;
    let rows =
        (Tensor::arange(h, (Kind::Int64, device)).unsqueeze(0) + offsets(dy)).clamp(0, h - 1);
    let cols =
        (Tensor::arange(w, (Kind::Int64, device)).unsqueeze(0) + offsets(dx)).clamp(0, w - 1);
    let x = x.gather(
        2,
        &rows.view([n, 1, h, 1]).expand([n, c, h, w], false),
        false,
    );
    x.gather(
        3,
        &cols.view([n, 1, 1, w]).expand([n, c, h, w], false),
        false,
    )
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
const YIQ_TO_RGB: [[f64; 3]; 3] = [
    [1.0, 0.956, 0.621],
    [1.0, -0.272, -0.647],
    [1.0, -1.106, 1.703],
];

fn matmul3(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut out = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    out
}

/// The RGB → RGB matrix that rotates hue by `turns` (of a full circle).
pub fn hue_matrix(turns: f64) -> [[f64; 3]; 3] {
    let (s, c) = (turns * std::f64::consts::TAU).sin_cos();
    let rot = [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]];
    matmul3(&YIQ_TO_RGB, &matmul3(&rot, &RGB_TO_YIQ))
}

/// `x` `[N, 3, H, W]` in [0, 1] → jittered, clamped to [0, 1].
pub fn colour_jitter(x: &Tensor, factors: &[[f32; 3]]) -> Tensor {
    let (n, _, h, w) = x.size4().unwrap_or((0, 0, 0, 0));
    if n == 0 {
        return x.shallow_clone();
    }
    let device = x.device();
    let column = |i: usize| {
        let v: Vec<f32> = factors.iter().map(|f| f[i]).collect();
        Tensor::from_slice(&v).to_device(device).view([n, 1, 1, 1])
    };
    let x = (x * column(0)).clamp(0.0, 1.0);
    let grey = (x.select(1, 0) * 0.299 + x.select(1, 1) * 0.587 + x.select(1, 2) * 0.114)
        .mean_dim([1i64, 2].as_slice(), true, Kind::Float)
        .unsqueeze(1);
    let contrast = column(1);
    let x = (&x * &contrast + grey * (-contrast + 1.0)).clamp(0.0, 1.0);
    let mats: Vec<f32> = factors
        .iter()
        .flat_map(|f| {
            hue_matrix(f64::from(f[2]))
                .into_iter()
                .flatten()
                .map(|v| v as f32)
        })
        .collect();
    let mats = Tensor::from_slice(&mats).to_device(device).view([n, 3, 3]);
    mats.bmm(&x.view([n, 3, h * w]))
        .view([n, 3, h, w])
        .clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shift_is_a_replicate_padded_crop() {
        // One 1-channel 4×4 image 0..16, pad 1, offset (0, 2): rows shift up by one (the top
        // row replicated), columns shift left by one (the right column replicated).
        let x = Tensor::arange(16, (Kind::Float, tch::Device::Cpu)).view([1, 1, 4, 4]);
        let y = random_shift(&x, 1, &[0], &[2]);
        let got: Vec<f32> = Vec::try_from(y.view([-1])).unwrap_or_default();
        let expected = [
            1., 2., 3., 3., 1., 2., 3., 3., 5., 6., 7., 7., 9., 10., 11., 11.,
        ];
        assert_eq!(got, expected);
        // Offset (pad, pad) is the identity.
        assert!(random_shift(&x, 1, &[1], &[1]).equal(&x));
    }

    #[test]
    fn jitter_identity_and_hue_keeps_grey() {
        let mut rng = Rng::new(1);
        let x = Tensor::rand([2, 3, 5, 5], (Kind::Float, tch::Device::Cpu));
        let same = colour_jitter(&x, &[[1.0, 1.0, 0.0], [1.0, 1.0, 0.0]]);
        assert!((same - &x).abs().max().double_value(&[]) < 1e-5);
        // A hue rotation leaves grey pixels grey and changes colours.
        let grey = Tensor::full([1, 3, 2, 2], 0.4, (Kind::Float, tch::Device::Cpu));
        let g = colour_jitter(&grey, &[[1.0, 1.0, 0.25]]);
        assert!((g - 0.4).abs().max().double_value(&[]) < 1e-3);
        let f = draw_jitter(&mut rng, 1, 0.1, 0.1, 0.02);
        assert!((0.9..=1.1).contains(&f[0][0]) && f[0][2].abs() <= 0.02);
        let m = hue_matrix(0.0);
        for (i, row) in m.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                assert!((v - f64::from(u8::from(i == j))).abs() < 2e-3, "{m:?}");
            }
        }
    }
}
