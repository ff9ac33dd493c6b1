//! Adam whose state is ours: libtorch's C++ optimizers do not expose their moments, and a run
//! that resumes without them is not the run that was interrupted. Same update as
//! `torch.optim.Adam` (bias-corrected, no weight decay), plus gradient-norm clipping and the
//! soft target update of the critics.

use tch::Tensor;

/// Why a saved optimizer state does not fit an optimizer.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum OptimStateError {
    #[error("optimizer state lacks {0}")]
    Missing(String),
    #[error("{key} has shape {found:?}, expected {expected:?}")]
    Shape {
        key: String,
        found: Vec<i64>,
        expected: Vec<i64>,
    },
}

#[derive(Debug)]
pub struct Adam {
    pub name: String,
    params: Vec<Tensor>,
    exp_avg: Vec<Tensor>,
    exp_avg_sq: Vec<Tensor>,
    pub lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    pub steps: u64,
}

impl Adam {
    pub fn new(name: &str, params: Vec<Tensor>, lr: f64) -> Self {
        let exp_avg = params
            .iter()
            .map(|p| tch::no_grad(|| p.zeros_like()))
            .collect();
        let exp_avg_sq = params
            .iter()
            .map(|p| tch::no_grad(|| p.zeros_like()))
            .collect();
        Self {
            name: name.to_owned(),
            params,
            exp_avg,
            exp_avg_sq,
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            steps: 0,
        }
    }

    pub fn params(&self) -> &[Tensor] {
        &self.params
    }

    pub fn zero_grad(&mut self) {
        for p in &mut self.params {
            p.zero_grad();
        }
    }

    /// Scales gradients so that their joint L2 norm is at most `max_norm`; returns the norm
    /// before clipping.
    pub fn clip_grad_norm(&mut self, max_norm: f64) -> f64 {
        let grads: Vec<Tensor> = self
            .params
            .iter()
            .map(Tensor::grad)
            .filter(Tensor::defined)
            .collect();
        if grads.is_empty() {
            return 0.0;
        }
        let norms: Vec<Tensor> = grads.iter().map(|g| g.norm()).collect();
        let total = Tensor::stack(&norms, 0).norm().double_value(&[]);
        let scale = max_norm / (total + 1e-6);
        if scale < 1.0 {
            tch::no_grad(|| {
                for mut g in grads {
                    let _ = g.g_mul_scalar_(scale);
                }
            });
        }
        total
    }

    pub fn step(&mut self) {
        self.steps += 1;
        let t = self.steps as i32;
        let bias1 = 1.0 - self.beta1.powi(t);
        let bias2 = 1.0 - self.beta2.powi(t);
        // p ← p − lr/bias1 · m / (√v / √bias2 + ε), with the step folded into the
        // denominator so that the update needs no temporary beyond √v and g².
        let step_size = -self.lr / bias1;
        let scale = 1.0 / (bias2.sqrt() * step_size);
        let eps = self.eps / step_size;
        tch::no_grad(|| {
            for ((p, m), v) in self
                .params
                .iter_mut()
                .zip(&mut self.exp_avg)
                .zip(&mut self.exp_avg_sq)
            {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let _ = m.lerp_(&g, 1.0 - self.beta1);
                let _ = v.lerp_(&g.square(), 1.0 - self.beta2);
                let mut denom = v.sqrt();
                let _ = denom.g_mul_scalar_(scale);
                let _ = denom.g_add_scalar_(eps);
                let _ = p.addcdiv_(m, &denom);
            }
        });
    }

    /// `backward` of `loss`, optional clipping, `step`; gradients zeroed first.
    pub fn minimize(&mut self, loss: &Tensor, clip: Option<f64>) {
        self.minimize_mean(1, clip, |_| loss.shallow_clone());
    }

    /// One step on the mean of `n` micro-batch losses: `loss(i)` builds the i-th, which is
    /// backpropagated (scaled by 1/n) before the next is built, so that one graph is alive
    /// at a time. The summed gradients are the mean's, which for per-sample means over
    /// equal micro-batches is the gradient of one batch of them all; clipping then bounds
    /// that gradient, as it would the big batch's. Gradients are zeroed first.
    pub fn minimize_mean(
        &mut self,
        n: usize,
        clip: Option<f64>,
        mut loss: impl FnMut(usize) -> Tensor,
    ) {
        self.zero_grad();
        for i in 0..n {
            backward_mean(&loss(i), n);
        }
        self.step_clipped(clip);
    }

    /// Optional clipping and `step` on the gradients already accumulated.
    pub fn step_clipped(&mut self, clip: Option<f64>) {
        if let Some(c) = clip {
            self.clip_grad_norm(c);
        }
        self.step();
    }

    /// The moments and step count, for a checkpoint.
    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = vec![(
            format!("{}.steps", self.name),
            Tensor::from_slice(&[self.steps as i64]),
        )];
        for (i, (m, v)) in self.exp_avg.iter().zip(&self.exp_avg_sq).enumerate() {
            out.push((format!("{}.{i}.exp_avg", self.name), m.shallow_clone()));
            out.push((format!("{}.{i}.exp_avg_sq", self.name), v.shallow_clone()));
        }
        out
    }

    /// Restores what [`Adam::state`] saved; every tensor must be there with the right shape.
    pub fn load_state(
        &mut self,
        saved: &std::collections::HashMap<String, Tensor>,
    ) -> Result<(), OptimStateError> {
        let get = |k: String| saved.get(&k).ok_or(OptimStateError::Missing(k));
        let steps = get(format!("{}.steps", self.name))?.int64_value(&[0]);
        tch::no_grad(|| {
            for (i, (m, v)) in self
                .exp_avg
                .iter_mut()
                .zip(&mut self.exp_avg_sq)
                .enumerate()
            {
                for (dst, key) in [(m, "exp_avg"), (v, "exp_avg_sq")] {
                    let src = get(format!("{}.{i}.{key}", self.name))?;
                    if src.size() != dst.size() {
                        return Err(OptimStateError::Shape {
                            key: format!("{}.{i}.{key}", self.name),
                            found: src.size(),
                            expected: dst.size(),
                        });
                    }
                    dst.copy_(src);
                }
            }
            Ok(())
        })?;
        self.steps = u64::try_from(steps).unwrap_or(0);
        Ok(())
    }
}

/// Backpropagates one of `n` micro-batch losses scaled by 1/n (unscaled when `n` is 1, so
/// that a single batch runs exactly the operations it did before accumulation existed).
pub fn backward_mean(loss: &Tensor, n: usize) {
    if n == 1 {
        loss.backward();
    } else {
        (loss / n as f64).backward();
    }
}

/// `sum / n` for the mean of `n` detached micro-batch values (`sum` itself when `n` is 1).
pub fn mean_of(sum: Tensor, n: usize) -> Tensor {
    if n == 1 { sum } else { sum / n as f64 }
}

/// θ̄ ← (1 − τ) θ̄ + τ θ for matching lists.
pub fn soft_update(target: &mut [Tensor], source: &[Tensor], tau: f64) {
    tch::no_grad(|| {
        for (t, s) in target.iter_mut().zip(source) {
            let _ = t.lerp_(s, tau);
        }
    });
}

/// Every element of a list of tensors, for counting parameters.
pub fn numel(params: &[Tensor]) -> i64 {
    params.iter().map(|p| p.numel() as i64).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adam_matches_the_reference_update() {
        // One parameter, gradient 2 (loss 2p): after one step p moves by lr (bias-corrected
        // m̂ = g, v̂ = g²); after two identical steps by 2·lr.
        let p = Tensor::from_slice(&[1.0f32]).set_requires_grad(true);
        let mut opt = Adam::new("a", vec![p.shallow_clone()], 0.1);
        for expected in [0.9, 0.8] {
            let loss = (&p * 2.0).sum(tch::Kind::Float);
            opt.minimize(&loss, None);
            assert!(
                (p.double_value(&[0]) - expected).abs() < 1e-6,
                "{}",
                p.double_value(&[0])
            );
        }
        // The state round-trips.
        let saved: std::collections::HashMap<_, _> = opt.state().into_iter().collect();
        let mut other = Adam::new("a", vec![p.shallow_clone()], 0.1);
        other.load_state(&saved).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(other.steps, 2);
    }

    #[test]
    fn clipping_scales_to_the_bound() {
        let p = Tensor::from_slice(&[0.0f32, 0.0]).set_requires_grad(true);
        let mut opt = Adam::new("a", vec![p.shallow_clone()], 0.1);
        let loss = (&p * Tensor::from_slice(&[3.0f32, 4.0])).sum(tch::Kind::Float);
        opt.zero_grad();
        loss.backward();
        let norm = opt.clip_grad_norm(1.0);
        assert!((norm - 5.0).abs() < 1e-5);
        let g = p.grad();
        assert!(
            (g.double_value(&[0]) - 0.6).abs() < 1e-4 && (g.double_value(&[1]) - 0.8).abs() < 1e-4
        );
    }
}
