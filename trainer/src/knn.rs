//! Hard negative goals: for every frame, its nearest frames by L2 distance over the raw
//! (unnormalised) `robot_obs` — states where the arm looks the same but the scene need not —
//! without the frames of its own episode within ±`margin`. The search is exact (the
//! reference's faiss `IndexFlatL2`): blocks of queries against every candidate with one
//! matrix product each.
//!
//! A table covers one split: the frames of the training episodes see only training frames,
//! those of the validation episodes only validation frames (the reference builds one index
//! per split), so no validation frame becomes a training goal. How the margin and `k`
//! combine is the [`KnnVariant`]: the reference's takes the `k` nearest (the query among
//! them) and then drops the window, often leaving few or none; `outside_window` drops the
//! window first and keeps the `k` nearest of the rest.

use tch::{Device, Kind, Tensor};

use crate::config::{KnnVariant, RlConfig};
use crate::sampler::Spans;

/// What a neighbour table is: the variant, neighbours per frame, excluded window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KnnSpec {
    pub variant: KnnVariant,
    pub k: usize,
    pub margin: usize,
}

impl KnnSpec {
    pub fn of(rl: &RlConfig) -> Self {
        Self {
            variant: rl.knn_variant,
            k: rl.knn_neighbours,
            margin: rl.knn_margin,
        }
    }
}

/// `[N, k]` int64 over all `N` frames of `robot_obs` (on the CPU): for each frame of
/// `episodes`, its neighbours among the frames of `episodes`, nearest first, −1 after the
/// last; the rows of every other frame are all −1.
///
/// The distances are computed on `device`: quadratic in the split's frames, 44 s for 100 k
/// frames on 2 CPU cores (≈ 17 min for 9 hours at 15 Hz, once per cache), seconds on a GPU.
pub fn neighbours(
    robot_obs: &Tensor,
    spans: &Spans,
    episodes: &[usize],
    spec: KnnSpec,
    device: Device,
    mut progress: impl FnMut(usize, usize),
) -> Tensor {
    let KnnSpec { variant, k, margin } = spec;
    let k = k as i64;
    let all = robot_obs.size()[0];
    // The split's frames in cache order and, per frame, its episode's first and last
    // position in that order (an episode's frames stay contiguous).
    let (mut frames, mut first, mut last) = (Vec::new(), Vec::new(), Vec::new());
    for &e in episodes {
        let (s, len) = spans.spans[e];
        let base = frames.len() as i64;
        for f in s..s + len {
            frames.push(f as i64);
            first.push(base);
            last.push(base + len as i64 - 1);
        }
    }
    let table = Tensor::full([all, k], -1, (Kind::Int64, Device::Cpu));
    let n = frames.len() as i64;
    if n == 0 {
        return table;
    }
    let frames = Tensor::from_slice(&frames);
    let obs = robot_obs
        .index_select(0, &frames)
        .to_kind(Kind::Float)
        .to_device(device);
    let frames_dev = frames.to_device(device);
    let first = Tensor::from_slice(&first).to_device(device);
    let last = Tensor::from_slice(&last).to_device(device);
    let sq = obs
        .square()
        .sum_dim_intlist([1i64].as_slice(), false, Kind::Float);
    let obs_t = obs.tr().contiguous();
    let kk = k.min(n);
    let margin = margin as i64;
    // About 64 Mi distances per block.
    let block = ((64i64 << 20) / n).clamp(1, 4096);
    let mut rows_out = Vec::new();
    let mut b0 = 0;
    while b0 < n {
        let len = block.min(n - b0);
        let q = obs.narrow(0, b0, len);
        // |q|² + |x|² − 2 q·x in one matrix product with the sum as its bias.
        let bias = sq.narrow(0, b0, len).unsqueeze(1) + sq.unsqueeze(0);
        let mut d = bias.addmm(&(q * -2.0), &obs_t);
        let rows = Tensor::arange_start(b0, b0 + len, (Kind::Int64, device)).unsqueeze(1);
        // The excluded window of each query: its own episode's frames within ±margin.
        let lo = (&rows - margin).maximum(&first.narrow(0, b0, len).unsqueeze(1));
        let hi = (&rows + margin).minimum(&last.narrow(0, b0, len).unsqueeze(1));
        let mut index = match variant {
            KnnVariant::OutsideWindow => {
                let offsets = Tensor::arange(2 * margin + 1, (Kind::Int64, device)).unsqueeze(0);
                // Clamping repeats the window's edge frames, which are inside it anyway.
                let inside = (&lo + offsets).minimum(&hi);
                let _ = d.scatter_value_(1, &inside, f64::INFINITY);
                let (values, index) = d.topk(kk, 1, false, true);
                index.masked_fill(&values.isinf(), -1)
            }
            KnnVariant::Reference => {
                let (_, index) = d.topk(kk, 1, false, true);
                let dropped = index.ge_tensor(&lo).logical_and(&index.le_tensor(&hi));
                // Kept neighbours first, still nearest first (a stable sort on the flag).
                let (_, order) = dropped.to_kind(Kind::Int64).sort_stable(true, 1, false);
                index.masked_fill(&dropped, -1).gather(1, &order, false)
            }
        };
        if kk < k {
            index = Tensor::cat(
                &[
                    index,
                    Tensor::full([len, k - kk], -1, (Kind::Int64, device)),
                ],
                1,
            );
        }
        // Split positions → cache frames.
        let valid = index.ge(0);
        let global = frames_dev
            .index_select(0, &index.clamp_min(0).view([-1]))
            .view([len, k])
            .masked_fill(&valid.logical_not(), -1);
        rows_out.push(global.to_device(Device::Cpu));
        b0 += len;
        progress(b0 as usize, n as usize);
    }
    table.index_copy(0, &frames, &Tensor::cat(&rows_out, 0))
}

/// The neighbour lists of `table` as rows of frames, for tests and inspection.
pub fn rows(table: &Tensor) -> Vec<Vec<usize>> {
    let k = table.size()[1] as usize;
    let flat = Vec::<i64>::try_from(table.view([-1])).unwrap_or_default();
    flat.chunks(k.max(1))
        .map(|r| r.iter().filter_map(|&v| usize::try_from(v).ok()).collect())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// Slow random walks, one per episode, 5-dimensional: the nearest frames are mostly
    /// temporal neighbours, which the window excludes.
    fn walks(spans: &Spans, seed: u64) -> (Vec<f32>, Tensor) {
        let mut rng = Rng::new(seed);
        let n: usize = spans.spans.iter().map(|s| s.1).sum();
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
        let t = Tensor::from_slice(&data).view([n as i64, 5]);
        (data, t)
    }

    fn dist2(data: &[f32], a: usize, b: usize) -> f64 {
        (0..5)
            .map(|d| f64::from(data[a * 5 + d] - data[b * 5 + d]).powi(2))
            .sum()
    }

    fn episode_of(spans: &Spans, f: usize) -> usize {
        spans
            .spans
            .iter()
            .position(|&(s, n)| (s..s + n).contains(&f))
            .unwrap_or(usize::MAX)
    }

    fn in_window(spans: &Spans, q: usize, j: usize, margin: usize) -> bool {
        episode_of(spans, q) == episode_of(spans, j) && q.abs_diff(j) <= margin
    }

    #[test]
    fn outside_window_is_exact_outside_the_window() {
        let spans = Spans {
            spans: vec![(0, 60), (60, 50)],
        };
        let (data, obs) = walks(&spans, 11);
        let n = 110;
        let (k, margin) = (8, 15);
        let spec = KnnSpec {
            variant: KnnVariant::OutsideWindow,
            k,
            margin,
        };
        let got = neighbours(&obs, &spans, &[0, 1], spec, Device::Cpu, |_, _| {});
        assert_eq!(got.size(), [n as i64, k as i64]);
        for (q, row) in rows(&got).iter().enumerate() {
            // Brute force in f64.
            let mut cands: Vec<f64> = (0..n)
                .filter(|&j| !in_window(&spans, q, j, margin))
                .map(|j| dist2(&data, q, j))
                .collect();
            cands.sort_by(f64::total_cmp);
            assert_eq!(row.len(), k, "{q}: the list is always full");
            for (c, &j) in row.iter().enumerate() {
                assert!(
                    !in_window(&spans, q, j, margin),
                    "{q}: {j} is inside ±{margin}"
                );
                // Same distance as the c-th exact neighbour (ties may swap indices).
                let dj = dist2(&data, q, j);
                assert!(
                    (dj - cands[c]).abs() < 1e-5,
                    "{q}: {c} at {dj}, exact {}",
                    cands[c]
                );
            }
        }
    }

    #[test]
    fn reference_drops_the_window_after_the_top_k() {
        let spans = Spans {
            spans: vec![(0, 60), (60, 50)],
        };
        let (data, obs) = walks(&spans, 11);
        let n = 110;
        // A window (21 frames) wider than k, so that some lists come out empty. (With the
        // reference's 32 and ±15, 31 frames, at least one neighbour always survives.)
        let (k, margin) = (16, 10);
        let spec = KnnSpec {
            variant: KnnVariant::Reference,
            k,
            margin,
        };
        let got = neighbours(&obs, &spans, &[0, 1], spec, Device::Cpu, |_, _| {});
        let (mut checked, mut short, mut empty) = (0, 0, 0);
        for (q, row) in rows(&got).iter().enumerate() {
            // Brute force: the k nearest of every frame (q itself included), then the window
            // dropped, in distance order.
            let mut all: Vec<(f64, usize)> = (0..n).map(|j| (dist2(&data, q, j), j)).collect();
            all.sort_by(|a, b| a.0.total_cmp(&b.0));
            // A near-tie at the k-th place may go either way in f32: skip those queries.
            if all[k].0 - all[k - 1].0 < 1e-4 {
                continue;
            }
            let expected: Vec<usize> = all[..k]
                .iter()
                .map(|&(_, j)| j)
                .filter(|&j| !in_window(&spans, q, j, margin))
                .collect();
            let mut got_sorted = row.clone();
            let mut exp_sorted = expected.clone();
            got_sorted.sort_unstable();
            exp_sorted.sort_unstable();
            assert_eq!(got_sorted, exp_sorted, "query {q}");
            // Nearest first.
            for w in row.windows(2) {
                assert!(
                    dist2(&data, q, w[0]) <= dist2(&data, q, w[1]) + 1e-5,
                    "{q}: {row:?}"
                );
            }
            checked += 1;
            short += usize::from(row.len() < k);
            empty += usize::from(row.is_empty());
        }
        assert!(checked > 90, "only {checked} queries without near-ties");
        // The window eats into the top k: lists come out shorter, some empty.
        assert!(short == checked, "{short} of {checked} shorter than k");
        assert!(empty > 0 && empty < checked, "{empty} of {checked} empty");
    }

    #[test]
    fn splits_see_only_their_own_frames() {
        // Episode 1 replays episode 0 almost exactly: in one table over every frame, its
        // frames would be episode 0's nearest neighbours.
        let spans = Spans {
            spans: vec![(0, 50), (50, 50), (100, 40)],
        };
        let (mut data, _) = walks(&spans, 4);
        for i in 0..50 {
            for d in 0..5 {
                data[(50 + i) * 5 + d] = data[i * 5 + d] + 1e-4;
            }
        }
        let obs = Tensor::from_slice(&data).view([140, 5]);
        let train = [0usize, 2];
        let val = [1usize];
        for variant in [KnnVariant::Reference, KnnVariant::OutsideWindow] {
            let spec = KnnSpec {
                variant,
                k: 16,
                margin: 5,
            };
            let t = neighbours(&obs, &spans, &train, spec, Device::Cpu, |_, _| {});
            let v = neighbours(&obs, &spans, &val, spec, Device::Cpu, |_, _| {});
            let (t, v) = (rows(&t), rows(&v));
            let mut listed = 0;
            for f in 0..140 {
                let e = episode_of(&spans, f);
                if train.contains(&e) {
                    assert!(
                        v[f].is_empty(),
                        "{variant:?}: train frame {f} in the val table"
                    );
                    for &j in &t[f] {
                        assert!(train.contains(&episode_of(&spans, j)), "{f} → {j}");
                    }
                    listed += t[f].len();
                } else {
                    assert!(
                        t[f].is_empty(),
                        "{variant:?}: val frame {f} in the train table"
                    );
                    for &j in &v[f] {
                        assert_eq!(episode_of(&spans, j), 1, "{f} → {j}");
                    }
                }
            }
            assert!(listed > 0);
        }
        // Over every frame, the copies are found: the isolation above is the split's doing.
        let spec = KnnSpec {
            variant: KnnVariant::OutsideWindow,
            k: 16,
            margin: 5,
        };
        let both = rows(&neighbours(
            &obs,
            &spans,
            &[0, 1, 2],
            spec,
            Device::Cpu,
            |_, _| {},
        ));
        assert!((0..50).all(|f| both[f].contains(&(50 + f))));
    }

    #[test]
    fn fewer_candidates_than_k_are_marked() {
        let spans = Spans {
            spans: vec![(0, 10)],
        };
        let obs = Tensor::arange(10, (Kind::Float, Device::Cpu)).view([10, 1]);
        let spec = |variant, margin| KnnSpec {
            variant,
            k: 4,
            margin,
        };
        let outside = spec(KnnVariant::OutsideWindow, 6);
        let got = neighbours(&obs, &spans, &[0], outside, Device::Cpu, |_, _| {});
        // Frame 0 can only use 7..=9; frame 5 has none outside ±6 within 0..=9.
        let r = rows(&got);
        assert_eq!(r[0], vec![7, 8, 9]);
        assert!(r[5].is_empty());
        assert_eq!(got.int64_value(&[0, 3]), -1);
        // The reference: the 4 nearest of frame 0 are 0..=3, all inside ±6.
        let reference = spec(KnnVariant::Reference, 2);
        let got = neighbours(&obs, &spans, &[0], reference, Device::Cpu, |_, _| {});
        let r = rows(&got);
        assert_eq!(r[0], vec![3]);
        assert!(r[5].is_empty());
    }
}
