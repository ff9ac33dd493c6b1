//! The probability pieces of the three algorithms, as plain tensor functions so that each is
//! tested against hand-computed values: the decoder's discretised logistic mixture, the
//! tanh-squashed Gaussian of latent plans (and of CQL+HER's continuous actions), KL
//! balancing, and CQL(H)'s logsumexp term.

use tch::{Kind, Tensor};

/// Diagonal Gaussian parameters; the plan is `tanh` of a sample.
#[derive(Debug)]
pub struct TanhNormal {
    pub mean: Tensor,
    pub std: Tensor,
}

const LOG_SQRT_2PI: f64 = 0.918_938_533_204_672_7;
const LN_2: f64 = std::f64::consts::LN_2;

impl TanhNormal {
    pub fn new(mean: Tensor, std: Tensor) -> Self {
        Self { mean, std }
    }

    /// Log-density of the pre-tanh value `u`, summed over the last dimension, with the tanh
    /// change of variables `log(1 − tanh(u)²) = 2(log 2 − u − softplus(−2u))`.
    pub fn log_prob_pre_tanh(&self, u: &Tensor) -> Tensor {
        let normal = -((u - &self.mean) / &self.std).square() * 0.5 - self.std.log() - LOG_SQRT_2PI;
        let correction = (-u - (u * -2.0).softplus() + LN_2) * 2.0;
        (normal - correction).sum_dim_intlist([-1i64].as_slice(), false, Kind::Float)
    }

    /// Log-density of a squashed value `z` ∈ (−1, 1), clamped to ±0.999 before `atanh` as the
    /// reference does, so data at the bounds has a finite density.
    pub fn log_prob(&self, z: &Tensor) -> Tensor {
        let u = z.clamp(-0.999, 0.999).atanh();
        self.log_prob_pre_tanh(&u)
    }

    /// A reparameterised sample and its log-density.
    pub fn rsample(&self) -> (Tensor, Tensor) {
        let u = &self.mean + &self.std * self.mean.randn_like();
        let logp = self.log_prob_pre_tanh(&u);
        (u.tanh(), logp)
    }

    /// `n` samples per row: `[B, n, D]` and `[B, n]`, no gradient.
    pub fn sample_n(&self, n: i64) -> (Tensor, Tensor) {
        tch::no_grad(|| {
            let mean = self.mean.unsqueeze(1);
            let std = self.std.unsqueeze(1);
            let size = [self.mean.size()[0], n, self.mean.size()[1]];
            let u = &mean + &std * Tensor::randn(size, (Kind::Float, self.mean.device()));
            let d = TanhNormal::new(mean, std);
            let logp = d.log_prob_pre_tanh(&u);
            (u.tanh(), logp)
        })
    }

    /// The deterministic output used at evaluation: `tanh(mean)`.
    pub fn mode(&self) -> Tensor {
        self.mean.tanh()
    }

    pub fn detach(&self) -> Self {
        Self::new(self.mean.detach(), self.std.detach())
    }
}

/// KL(q ‖ p) of diagonal Gaussians, summed over the last dimension: `[B]`.
pub fn kl_normal(q: &TanhNormal, p: &TanhNormal) -> Tensor {
    let var_ratio = (&q.std / &p.std).square();
    let mean_term = ((&q.mean - &p.mean) / &p.std).square();
    ((var_ratio + mean_term - 1.0) * 0.5 - (&q.std / &p.std).log()).sum_dim_intlist(
        [-1i64].as_slice(),
        false,
        Kind::Float,
    )
}

/// KL balancing (Hafner et al. 2021) on the pre-tanh Gaussians, averaged over the batch:
/// `α·KL(sg(q) ‖ p) + (1 − α)·KL(q ‖ sg(p))`. Its value equals KL(q ‖ p); the gradient moves
/// the prior `α/(1−α)` times faster than the posterior. Returns (balanced, plain KL).
pub fn kl_balanced(q: &TanhNormal, p: &TanhNormal, alpha: f64) -> (Tensor, Tensor) {
    let to_prior = kl_normal(&q.detach(), p).mean(Kind::Float);
    let to_posterior = kl_normal(q, &p.detach()).mean(Kind::Float);
    let plain = to_prior.detach();
    (to_prior * alpha + to_posterior * (1.0 - alpha), plain)
}

/// Discretised logistic mixture (PixelCNN++, as in the authors' decoder) over actions in
/// `[low, high]` with `classes` bins. `actions` `[.., D]`; `means`, `log_scales`, `logits`
/// `[.., D, M]`. Returns the mean over the leading dims of the negative log-likelihood summed
/// over `D`.
pub fn logistic_mixture_nll(
    actions: &Tensor,
    means: &Tensor,
    log_scales: &Tensor,
    logits: &Tensor,
    classes: i64,
    log_scale_min: f64,
    (low, high): (f64, f64),
) -> Tensor {
    let a = actions.unsqueeze(-1);
    let log_s = log_scales.clamp_min(log_scale_min);
    let centered = &a - means;
    let inv_s = (-&log_s).exp();
    let half_bin = (high - low) / 2.0 / (classes - 1) as f64;
    let plus_in = &inv_s * (&centered + half_bin);
    let min_in = &inv_s * (&centered - half_bin);
    let cdf_delta = plus_in.sigmoid() - min_in.sigmoid();
    let log_cdf_plus = &plus_in - plus_in.softplus();
    let log_one_minus_cdf_min = -min_in.softplus();
    let mid_in = &inv_s * &centered;
    let log_pdf_mid = &mid_in - &log_s - mid_in.softplus() * 2.0;
    // `x.where_self(c, y)` is `c ? x : y`.
    let inner_inner = cdf_delta.clamp_min(1e-12).log().where_self(
        &cdf_delta.gt(1e-5),
        &(log_pdf_mid - ((classes - 1) as f64 / 2.0).ln()),
    );
    let inner = log_one_minus_cdf_min.where_self(&a.gt(high - 1e-3), &inner_inner);
    let log_probs =
        log_cdf_plus.where_self(&a.lt(low + 1e-3), &inner) + logits.log_softmax(-1, Kind::Float);
    let per_dim = log_probs.logsumexp([-1i64].as_slice(), false);
    -per_dim
        .sum_dim_intlist([-1i64].as_slice(), false, Kind::Float)
        .mean(Kind::Float)
}

/// One action per dimension from the mixture: a component by Gumbel-max, then an inverse-CDF
/// logistic sample, `μ + s·(log u − log(1 − u))`. Not clamped (the robot side clips), as the
/// reference.
pub fn logistic_mixture_sample(
    means: &Tensor,
    log_scales: &Tensor,
    logits: &Tensor,
    log_scale_min: f64,
) -> Tensor {
    let u_component = logits.rand_like();
    let u_value = means.select(-1, 0).rand_like();
    logistic_mixture_sample_from(
        means,
        log_scales,
        logits,
        log_scale_min,
        &u_component,
        &u_value,
    )
}

/// [`logistic_mixture_sample`] with its uniform draws given: `u_component` shaped like
/// `logits`, `u_value` like `means` without the mixture dimension, both in [0, 1). The policy
/// server draws them from each session's own generator, so an action does not depend on which
/// other sessions share its forward pass.
pub fn logistic_mixture_sample_from(
    means: &Tensor,
    log_scales: &Tensor,
    logits: &Tensor,
    log_scale_min: f64,
    u_component: &Tensor,
    u_value: &Tensor,
) -> Tensor {
    let u = u_component * (1.0 - 2e-5) + 1e-5;
    let gumbel = -(-u.log()).log();
    let k = (logits + gumbel).argmax(-1, true);
    let mu = means.gather(-1, &k, false).squeeze_dim(-1);
    let log_s = log_scales
        .clamp_min(log_scale_min)
        .gather(-1, &k, false)
        .squeeze_dim(-1);
    let u = u_value * (1.0 - 2e-5) + 1e-5;
    mu + log_s.exp() * (u.log() - (-&u + 1.0).log())
}

/// CQL(H)'s soft maximum over sampled actions:
/// `temp · logsumexp([Q(s,z_rand) − log_density_rand, Q(s,z_π(s)) − log π(z|s),
/// Q(s,z_π(s')) − log π(z|s')] / temp)`, averaged over the batch. Inputs `[B, N]`.
pub fn cql_logsumexp(
    q_rand: &Tensor,
    random_log_density: f64,
    q_curr: &Tensor,
    logp_curr: &Tensor,
    q_next: &Tensor,
    logp_next: &Tensor,
    temp: f64,
) -> Tensor {
    let cat = Tensor::cat(
        &[
            q_rand - random_log_density,
            q_curr - logp_curr,
            q_next - logp_next,
        ],
        1,
    );
    (cat / temp)
        .logsumexp([1i64].as_slice(), false)
        .mean(Kind::Float)
        * temp
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(v: &[f32]) -> Tensor {
        Tensor::from_slice(v)
    }

    fn close(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() < tol, "{a} vs {b}");
    }

    #[test]
    fn tanh_normal_log_prob_by_hand() {
        // u = 0.5, μ = 0.2, σ = 0.5: N(u) = −0.5·0.36 − ln 0.5 − ln √(2π)
        // = −0.18 + 0.693147 − 0.918939 = −0.405792; log(1 − tanh²(0.5)) = −0.433781.
        let d = TanhNormal::new(t(&[0.2]).view([1, 1]), t(&[0.5]).view([1, 1]));
        let lp = d
            .log_prob_pre_tanh(&t(&[0.5]).view([1, 1]))
            .double_value(&[0]);
        let expected = -0.405_792 - (1.0 - 0.5f64.tanh().powi(2)).ln();
        close(lp, expected, 1e-5);
        // Through the squashed value.
        let lp2 = d
            .log_prob(&t(&[0.5f32.tanh()]).view([1, 1]))
            .double_value(&[0]);
        close(lp2, expected, 1e-4);
        // Two dimensions add.
        let d2 = TanhNormal::new(t(&[0.2, 0.2]).view([1, 2]), t(&[0.5, 0.5]).view([1, 2]));
        close(
            d2.log_prob_pre_tanh(&t(&[0.5, 0.5]).view([1, 2]))
                .double_value(&[0]),
            2.0 * expected,
            1e-5,
        );
    }

    #[test]
    fn kl_balancing_by_hand() {
        // q = N(1, 1), p = N(0, 2): KL = ln 2 + (1 + 1)/(2·4) − 1/2 = 0.693147 + 0.25 − 0.5.
        let q = TanhNormal::new(
            t(&[1.0]).view([1, 1]).set_requires_grad(true),
            t(&[1.0]).view([1, 1]),
        );
        let p = TanhNormal::new(
            t(&[0.0]).view([1, 1]).set_requires_grad(true),
            t(&[2.0]).view([1, 1]),
        );
        let kl = 2f64.ln() + 0.25 - 0.5;
        close(kl_normal(&q, &p).double_value(&[0]), kl, 1e-6);
        let (bal, plain) = kl_balanced(&q, &p, 0.8);
        close(bal.double_value(&[]), kl, 1e-6);
        close(plain.double_value(&[]), kl, 1e-6);
        bal.backward();
        // d KL / d μq = (μq − μp)/σp² = 0.25, scaled by 1 − α; d KL / d μp = −0.25, scaled by α.
        close(q.mean.grad().double_value(&[0, 0]), 0.2 * 0.25, 1e-6);
        close(p.mean.grad().double_value(&[0, 0]), 0.8 * -0.25, 1e-6);
    }

    #[test]
    fn logistic_mixture_by_hand() {
        // One component (logit 0), μ = 0, log s = 0 (s = 1), 10 classes on [−1, 1]: Δ = 1/9.
        let one = |v: f32| t(&[v]).view([1, 1, 1]);
        let nll = |a: f32| {
            logistic_mixture_nll(
                &t(&[a]).view([1, 1]),
                &one(0.0),
                &one(0.0),
                &one(0.0),
                10,
                -5.0,
                (-1.0, 1.0),
            )
            .double_value(&[])
        };
        let sig = |x: f64| 1.0 / (1.0 + (-x).exp());
        let d = 1.0 / 9.0;
        // Interior: −log(σ(a + Δ) − σ(a − Δ)).
        close(nll(0.3), -(sig(0.3 + d) - sig(0.3 - d)).ln(), 1e-5);
        // Lower edge: −log σ(a + Δ).
        close(nll(-1.0), -sig(-1.0 + d).ln(), 1e-5);
        // Upper edge: −log(1 − σ(a − Δ)).
        close(nll(1.0), -(1.0 - sig(1.0 - d)).ln(), 1e-5);
        // Two equal components give the same likelihood; log scales clamp at −5.
        let two = |v: f32| t(&[v, v]).view([1, 1, 2]);
        let nll2 = logistic_mixture_nll(
            &t(&[0.3]).view([1, 1]),
            &two(0.0),
            &two(0.0),
            &two(0.0),
            10,
            -5.0,
            (-1.0, 1.0),
        );
        close(nll2.double_value(&[]), nll(0.3), 1e-5);
        let clamped = logistic_mixture_nll(
            &t(&[0.3]).view([1, 1]),
            &one(0.3),
            &one(-9.0),
            &one(0.0),
            10,
            -5.0,
            (-1.0, 1.0),
        );
        let s = (-5f64).exp();
        close(
            clamped.double_value(&[]),
            -(sig(d / s) - sig(-d / s)).ln(),
            1e-4,
        );
    }

    #[test]
    fn cql_logsumexp_by_hand() {
        let q = |v: &[f32]| t(v).view([1, 2]);
        let z = q(&[0.0, 0.0]);
        let got = cql_logsumexp(
            &q(&[1.0, 2.0]),
            -1.0,
            &q(&[0.5, 0.0]),
            &q(&[-0.5, 0.0]),
            &q(&[3.0, 1.0]),
            &z,
            1.0,
        )
        .double_value(&[]);
        // values: 2, 3, 1, 0, 3, 1
        let expected = [2f64, 3.0, 1.0, 0.0, 3.0, 1.0]
            .iter()
            .map(|v| v.exp())
            .sum::<f64>()
            .ln();
        close(got, expected, 1e-5);
    }

    #[test]
    fn mixture_samples_follow_the_component() {
        tch::manual_seed(3);
        let n = 20_000;
        let means = Tensor::full([n, 1, 2], 0.0, (Kind::Float, tch::Device::Cpu));
        let _ = means.narrow(2, 1, 1).fill_(0.5);
        let log_s = Tensor::full([n, 1, 2], -3.0, (Kind::Float, tch::Device::Cpu));
        let logits = Tensor::from_slice(&[-20.0f32, 20.0])
            .view([1, 1, 2])
            .expand([n, 1, 2], false);
        let a = logistic_mixture_sample(&means, &log_s, &logits, -5.0);
        close(a.mean(Kind::Float).double_value(&[]), 0.5, 0.01);
    }
}
