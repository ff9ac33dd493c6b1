//! The data pipeline's random numbers: window lengths, starts, goal offsets, shifts and colour
//! jitter. They come from this seeded generator rather than libtorch's global one so that the
//! batches are identical for a seed whatever the loader thread's timing, and so that the
//! sampling rules can be tested without tensors.

/// SplitMix64 (Steele, Lea & Flood 2014): small, fast, and good enough for sampling.
#[derive(Debug, Clone)]
pub struct Rng {
    state: u64,
}

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self {
            state: seed ^ 0x5DEE_CE66_D1CE_4E5B,
        }
    }

    /// A generator for stream `stream` of `seed`, independent of the others in practice.
    pub fn stream(seed: u64, stream: u64) -> Self {
        let mut r = Self::new(seed.wrapping_add(stream.wrapping_mul(0x9E37_79B9_7F4A_7C15)));
        r.next_u64();
        r
    }

    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn uniform_in(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Uniform integer in [0, n); `n` must be positive.
    pub fn below(&mut self, n: usize) -> usize {
        // Lemire's multiply-shift; the bias for n ≪ 2^64 is negligible here.
        ((u128::from(self.next_u64()) * n as u128) >> 64) as usize
    }

    /// Uniform integer in [lo, hi] (inclusive).
    pub fn int_in(&mut self, lo: usize, hi: usize) -> usize {
        lo + self.below(hi - lo + 1)
    }

    /// Number of Bernoulli(p) trials up to and including the first success: 1, 2, …
    /// (`numpy.random.geometric`), by inversion.
    pub fn geometric(&mut self, p: f64) -> usize {
        if p >= 1.0 {
            return 1;
        }
        let u = 1.0 - self.uniform(); // (0, 1]
        let k = (u.ln() / (1.0 - p).ln()).ceil();
        if k.is_finite() && k >= 1.0 {
            k.min(1e9) as usize
        } else {
            1
        }
    }

    pub fn chance(&mut self, p: f64) -> bool {
        self.uniform() < p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn geometric_matches_its_distribution() {
        let mut r = Rng::new(1);
        let n = 200_000;
        let mut counts = [0usize; 4];
        let mut sum = 0usize;
        for _ in 0..n {
            let k = r.geometric(0.3);
            assert!(k >= 1);
            sum += k;
            if k <= 3 {
                counts[k] += 1;
            }
        }
        // P(1) = 0.3, P(2) = 0.21, P(3) = 0.147, mean 1/p.
        for (k, p) in [(1, 0.3), (2, 0.21), (3, 0.147)] {
            let f = counts[k] as f64 / n as f64;
            assert!((f - p).abs() < 0.005, "P({k}) = {f}, expected {p}");
        }
        let mean = sum as f64 / n as f64;
        assert!((mean - 1.0 / 0.3).abs() < 0.03, "mean {mean}");
    }

    #[test]
    fn ranges_are_inclusive_and_covered() {
        let mut r = Rng::new(2);
        let mut seen = [false; 9];
        for _ in 0..1000 {
            let v = r.int_in(8, 16);
            assert!((8..=16).contains(&v));
            seen[v - 8] = true;
        }
        assert!(seen.iter().all(|&s| s));
    }
}
