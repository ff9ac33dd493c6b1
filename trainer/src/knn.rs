//! Hard negative goals: for every frame, its nearest frames by L2 distance over the raw
//! (unnormalised) `robot_obs` — states where the arm looks the same but the scene need not —
//! excluding the frames of its own episode within ±`margin` (the reference's faiss
//! `IndexFlatL2` over 32 neighbours with a ±15 window). The search is exact: blocks of queries
//! against every frame with one matrix product each.
//!
//! Unlike the reference, which takes 32 neighbours and then drops those inside the window
//! (often leaving none on slow motions), we drop the window first and keep the `k` nearest
//! outside it.

use tch::{Device, Kind, Tensor};

use crate::sampler::Spans;

/// `[N, k]` int64 neighbour frames (on the CPU), nearest first, −1 where fewer than `k` exist.
/// The distances are computed on `device`: quadratic in the frames, 44 s for 100 k frames on
/// 2 CPU cores (≈ 17 min for 9 hours at 15 Hz, once per cache), seconds on a GPU.
pub fn neighbours(
    robot_obs: &Tensor,
    spans: &Spans,
    k: usize,
    margin: usize,
    device: Device,
    mut progress: impl FnMut(usize, usize),
) -> Tensor {
    let obs = robot_obs.to_kind(Kind::Float).to_device(device);
    let n = obs.size()[0];
    let mut first = Vec::with_capacity(n as usize);
    let mut last = Vec::with_capacity(n as usize);
    for &(s, len) in &spans.spans {
        for _ in 0..len {
            first.push(s as i64);
            last.push((s + len - 1) as i64);
        }
    }
    let first = Tensor::from_slice(&first).to_device(device);
    let last = Tensor::from_slice(&last).to_device(device);
    let sq = obs
        .square()
        .sum_dim_intlist([1i64].as_slice(), false, Kind::Float);
    let obs_t = obs.tr().contiguous();
    let kk = (k as i64).min(n);
    let offsets = Tensor::arange_start(-(margin as i64), margin as i64 + 1, (Kind::Int64, device))
        .unsqueeze(0);
    // About 64 Mi distances per block.
    let block = ((64i64 << 20) / n.max(1)).clamp(1, 4096);
    let mut out = Vec::new();
    let mut b0 = 0;
    while b0 < n {
        let len = block.min(n - b0);
        let q = obs.narrow(0, b0, len);
        // |q|² + |x|² − 2 q·x in one matrix product with the sum as its bias.
        let bias = sq.narrow(0, b0, len).unsqueeze(1) + sq.unsqueeze(0);
        let mut d = bias.addmm(&(q * -2.0), &obs_t);
        // The excluded window of each query: its own episode's frames within ±margin (the
        // clamp repeats the episode's edge frames, which are inside the window anyway).
        let rows = Tensor::arange_start(b0, b0 + len, (Kind::Int64, device)).unsqueeze(1);
        let lo = first.narrow(0, b0, len).unsqueeze(1);
        let hi = last.narrow(0, b0, len).unsqueeze(1);
        let inside = (&rows + &offsets).maximum(&lo).minimum(&hi);
        let _ = d.scatter_value_(1, &inside, f64::INFINITY);
        let (values, index) = d.topk(kk, 1, false, true);
        let mut index = index.masked_fill(&values.isinf(), -1);
        if kk < k as i64 {
            index = Tensor::cat(
                &[
                    index,
                    Tensor::full([len, k as i64 - kk], -1, (Kind::Int64, device)),
                ],
                1,
            );
        }
        out.push(index.to_device(Device::Cpu));
        b0 += len;
        progress(b0 as usize, n as usize);
    }
    Tensor::cat(&out, 0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn exact_and_outside_the_window() {
        // Two episodes of a slow random walk (so the nearest frames are temporal neighbours,
        // which must be excluded), 5-dimensional.
        let mut rng = Rng::new(11);
        let spans = Spans {
            spans: vec![(0, 60), (60, 50)],
        };
        let n = 110;
        let mut data = vec![0f32; n * 5];
        for e in &spans.spans {
            let mut x = [0f64; 5];
            for i in e.0..e.0 + e.1 {
                for (d, xd) in x.iter_mut().enumerate() {
                    *xd += rng.uniform_in(-0.05, 0.05);
                    data[i * 5 + d] = *xd as f32;
                }
            }
        }
        let obs = Tensor::from_slice(&data).view([n as i64, 5]);
        let (k, margin) = (8, 15);
        let got = neighbours(&obs, &spans, k, margin, Device::Cpu, |_, _| {});
        assert_eq!(got.size(), [n as i64, k as i64]);
        let episode = |i: usize| usize::from(i >= 60);
        for q in 0..n {
            // Brute force in f64.
            let mut cands: Vec<(f64, usize)> = (0..n)
                .filter(|&j| !(episode(j) == episode(q) && j.abs_diff(q) <= margin))
                .map(|j| {
                    let d: f64 = (0..5)
                        .map(|d| f64::from(data[q * 5 + d] - data[j * 5 + d]).powi(2))
                        .sum();
                    (d, j)
                })
                .collect();
            cands.sort_by(|a, b| a.0.total_cmp(&b.0));
            let row: Vec<i64> = (0..k)
                .map(|c| got.int64_value(&[q as i64, c as i64]))
                .collect();
            for (c, &j) in row.iter().enumerate() {
                let j = j as usize;
                assert!(
                    !(episode(j) == episode(q) && j.abs_diff(q) <= margin),
                    "{q}: {j} is inside ±{margin}"
                );
                // Same distance as the c-th exact neighbour (ties may swap indices).
                let dj: f64 = (0..5)
                    .map(|d| f64::from(data[q * 5 + d] - data[j * 5 + d]).powi(2))
                    .sum();
                assert!(
                    (dj - cands[c].0).abs() < 1e-5,
                    "{q}: neighbour {c} at {dj}, exact {}",
                    cands[c].0
                );
            }
        }
    }

    #[test]
    fn fewer_candidates_than_k_are_marked() {
        let spans = Spans {
            spans: vec![(0, 10)],
        };
        let obs = Tensor::arange(10, (Kind::Float, Device::Cpu)).view([10, 1]);
        let got = neighbours(&obs, &spans, 4, 6, Device::Cpu, |_, _| {});
        // Frame 0 can only use 7..=9; frame 5 has none outside ±6 within 0..=9... except none.
        let row0: Vec<i64> = (0..4).map(|c| got.int64_value(&[0, c])).collect();
        assert_eq!(row0, vec![7, 8, 9, -1]);
        let row5: Vec<i64> = (0..4).map(|c| got.int64_value(&[5, c])).collect();
        assert_eq!(row5, vec![-1, -1, -1, -1]);
    }
}
