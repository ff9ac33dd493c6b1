//! What TACO-RL and CQL+HER share: goal-conditioned actors and critics on images, and the
//! CQL(H) critic update with two critics, target networks, a Lagrange-tuned conservative
//! weight and automatic entropy tuning (`tacorl-reference.md` §1.5, `compute_update`).

use tch::nn::{self, VarStore};
use tch::{Kind, Tensor};

use crate::config::{RlConfig, TrainConfig};
use crate::dist::{self, TanhNormal};
use crate::models::{
    CriticMlp, GoalEncoder, Obs, ObsDims, PerceptualEncoder, PlanProposal, state_goal_encoders,
};
use crate::optim::{Adam, soft_update};
use crate::train::{Metrics, sorted_params};

/// `[embedding(s), goal_encoder(embedding(g))]`: what every actor and critic conditions on.
pub fn state_goal_features(
    perceptual: &PerceptualEncoder,
    goal_encoder: &GoalEncoder,
    s: &Obs,
    g: &Obs,
) -> Tensor {
    Tensor::cat(
        &[
            perceptual.forward(s),
            goal_encoder.forward(&perceptual.forward(g)),
        ],
        -1,
    )
}

/// π(z | s, g) with its own encoders: the TACO-RL actor (initialised from the LMP prior).
#[derive(Debug)]
pub struct VisualActor {
    pub perceptual: PerceptualEncoder,
    pub goal_encoder: GoalEncoder,
    pub plan_proposal: PlanProposal,
}

impl VisualActor {
    pub fn new(p: &nn::Path<'_>, cfg: &TrainConfig, dims: &ObsDims, output: i64) -> Self {
        let (perceptual, goal_encoder) = state_goal_encoders(p, cfg, dims);
        let e = perceptual.emb_dim;
        let m = &cfg.model;
        Self {
            goal_encoder,
            plan_proposal: PlanProposal::new(
                &(p / "plan_proposal"),
                e + m.goal_dim,
                output,
                m.prior_layers,
                m.prior_hidden,
            ),
            perceptual,
        }
    }

    pub fn features(&self, s: &Obs, g: &Obs) -> Tensor {
        state_goal_features(&self.perceptual, &self.goal_encoder, s, g)
    }

    pub fn dist(&self, s: &Obs, g: &Obs) -> TanhNormal {
        self.plan_proposal.forward(&self.features(s, g))
    }
}

/// Q(s, g, a) with its own encoders.
#[derive(Debug)]
pub struct VisualCritic {
    pub perceptual: PerceptualEncoder,
    pub goal_encoder: GoalEncoder,
    pub q: CriticMlp,
}

impl VisualCritic {
    pub fn new(p: &nn::Path<'_>, cfg: &TrainConfig, dims: &ObsDims, action: i64) -> Self {
        let (perceptual, goal_encoder) = state_goal_encoders(p, cfg, dims);
        let e = perceptual.emb_dim;
        let m = &cfg.model;
        Self {
            goal_encoder,
            q: CriticMlp::new(
                &(p / "q"),
                e + m.goal_dim + action,
                m.critic_layers,
                m.critic_hidden,
            ),
            perceptual,
        }
    }

    /// `[B, F]` state-and-goal features.
    pub fn features(&self, s: &Obs, g: &Obs) -> Tensor {
        state_goal_features(&self.perceptual, &self.goal_encoder, s, g)
    }

    /// Q for `a` `[B, A]` → `[B]`, or `[B, N, A]` → `[B, N]`.
    pub fn q(&self, features: &Tensor, a: &Tensor) -> Tensor {
        if a.dim() == 3 {
            let n = a.size()[1];
            let f = features.unsqueeze(1).expand([-1, n, -1], false);
            self.q.forward(&Tensor::cat(&[f, a.shallow_clone()], -1))
        } else {
            self.q.forward(&Tensor::cat(
                &[features.shallow_clone(), a.shallow_clone()],
                -1,
            ))
        }
    }
}

/// Two critics, their targets, and the optimizers of the critic side.
#[derive(Debug)]
pub struct Critics {
    pub q1: VisualCritic,
    pub q2: VisualCritic,
    pub target_q1: VisualCritic,
    pub target_q2: VisualCritic,
    pub log_alpha: Tensor,
    pub log_alpha_prime: Tensor,
    target_params: Vec<Tensor>,
    source_params: Vec<Tensor>,
    pub alpha_opt: Adam,
    pub q1_opt: Adam,
    pub q2_opt: Adam,
    pub alpha_prime_opt: Adam,
}

/// The samples the conservative term needs, drawn by the algorithm's actor (no gradient).
#[derive(Debug)]
pub struct ConservativeSamples {
    /// `[B, N, A]` uniform over the action box, and the log of its density.
    pub random: Tensor,
    pub random_log_density: f64,
    /// `[B, N, A]` from π(·|s) and their log-densities `[B, N]`.
    pub current: (Tensor, Tensor),
    /// `[B, N, A]` from π(·|s'), evaluated at s.
    pub next: (Tensor, Tensor),
}

impl Critics {
    pub fn new(vs: &VarStore, cfg: &TrainConfig, dims: &ObsDims, action: i64) -> Self {
        let root = vs.root();
        let q1 = VisualCritic::new(&(&root / "q1"), cfg, dims, action);
        let q2 = VisualCritic::new(&(&root / "q2"), cfg, dims, action);
        let target_q1 = VisualCritic::new(&(&root / "target_q1"), cfg, dims, action);
        let target_q2 = VisualCritic::new(&(&root / "target_q2"), cfg, dims, action);
        let log_alpha = root.var("log_alpha", &[1], nn::Init::Const(0.0));
        let log_alpha_prime = root.var("log_alpha_prime", &[1], nn::Init::Const(0.0));
        let mut target_params = sorted_params(vs, "target_q1.");
        target_params.extend(sorted_params(vs, "target_q2."));
        let mut source_params = sorted_params(vs, "q1.");
        source_params.extend(sorted_params(vs, "q2."));
        for t in &target_params {
            let _ = t.shallow_clone().set_requires_grad(false);
        }
        soft_update(&mut target_params, &source_params, 1.0);
        let rl = &cfg.rl;
        Self {
            alpha_opt: Adam::new("alpha", vec![log_alpha.shallow_clone()], rl.alpha_lr),
            q1_opt: Adam::new("q1", sorted_params(vs, "q1."), rl.critic_lr),
            q2_opt: Adam::new("q2", sorted_params(vs, "q2."), rl.critic_lr),
            alpha_prime_opt: Adam::new(
                "alpha_prime",
                vec![log_alpha_prime.shallow_clone()],
                rl.critic_lr,
            ),
            q1,
            q2,
            target_q1,
            target_q2,
            log_alpha,
            log_alpha_prime,
            target_params,
            source_params,
        }
    }

    /// Re-copies the critics into their targets (after loading initial weights).
    pub fn sync_targets(&mut self) {
        soft_update(&mut self.target_params, &self.source_params, 1.0);
    }

    /// The entropy temperature step on `logp` of fresh policy samples; returns α after it.
    pub fn alpha_step(&mut self, logp: &Tensor, rl: &RlConfig, m: &mut Metrics) -> Tensor {
        let alpha_loss = -(&self.log_alpha * (logp.detach() + rl.target_entropy)).mean(Kind::Float);
        self.alpha_opt.minimize(&alpha_loss, None);
        let alpha = self.log_alpha.exp().detach();
        m.insert("alpha_loss".into(), alpha_loss.double_value(&[]));
        m.insert("alpha".into(), alpha.double_value(&[0]));
        alpha
    }

    /// min(Q1, Q2) on `a` at (s, g) — the actor's objective.
    pub fn min_q(&self, s: &Obs, g: &Obs, a: &Tensor) -> Tensor {
        self.q1
            .q(&self.q1.features(s, g), a)
            .minimum(&self.q2.q(&self.q2.features(s, g), a))
    }

    /// Bellman + conservative losses and steps of both critics, then the soft target update.
    /// `target_q` is the bootstrapped value of s' (no gradient) before reward and discount.
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        s: &Obs,
        g: &Obs,
        a_data: &Tensor,
        reward: &Tensor,
        target_next: &Tensor,
        samples: &ConservativeSamples,
        rl: &RlConfig,
        discount: f64,
        m: &mut Metrics,
    ) {
        let done = reward;
        let y = (reward * rl.reward_scale + (-done + 1.0) * discount * target_next).detach();
        let mut losses = Vec::new();
        let mut conservative = Vec::new();
        for (name, critic) in [("q1", &self.q1), ("q2", &self.q2)] {
            let f = critic.features(s, g);
            let q_data = critic.q(&f, a_data);
            let bellman = q_data.mse_loss(&y, tch::Reduction::Mean);
            let lse = dist::cql_logsumexp(
                &critic.q(&f, &samples.random),
                samples.random_log_density,
                &critic.q(&f, &samples.current.0),
                &samples.current.1,
                &critic.q(&f, &samples.next.0),
                &samples.next.1,
                rl.temp,
            );
            let cons = (&lse - q_data.mean(Kind::Float)) * rl.conservative_weight;
            m.insert(
                format!("{name}_data"),
                q_data.mean(Kind::Float).double_value(&[]),
            );
            m.insert(format!("{name}_bellman"), bellman.double_value(&[]));
            m.insert(format!("{name}_cql"), cons.double_value(&[]));
            losses.push(bellman);
            conservative.push(cons);
        }
        m.insert("q_target".into(), y.mean(Kind::Float).double_value(&[]));
        if rl.with_lagrange {
            let alpha_prime = self.log_alpha_prime.exp().clamp(0.0, 1e6);
            let gaps: Vec<Tensor> = conservative
                .iter()
                .map(|c| c.detach() - rl.lagrange_threshold)
                .collect();
            let alpha_prime_loss = -(&alpha_prime * (&gaps[0] + &gaps[1])).sum(Kind::Float) * 0.5;
            self.alpha_prime_opt.minimize(&alpha_prime_loss, None);
            let weight = alpha_prime.detach();
            m.insert("alpha_prime".into(), weight.double_value(&[0]));
            conservative = conservative
                .into_iter()
                .map(|c| ((c - rl.lagrange_threshold) * &weight).sum(Kind::Float))
                .collect();
        }
        let clip = Some(rl.clip_grad);
        let q1_loss = &losses[0] + &conservative[0];
        let q2_loss = &losses[1] + &conservative[1];
        m.insert("q1_loss".into(), q1_loss.double_value(&[]));
        m.insert("q2_loss".into(), q2_loss.double_value(&[]));
        self.q1_opt.minimize(&q1_loss, clip);
        self.q2_opt.minimize(&q2_loss, clip);
        soft_update(&mut self.target_params, &self.source_params, rl.tau);
    }

    /// min(Q̄1, Q̄2)(s', a') without gradient.
    pub fn target_min(&self, s_next: &Obs, g: &Obs, a_next: &Tensor) -> Tensor {
        tch::no_grad(|| {
            self.target_q1
                .q(&self.target_q1.features(s_next, g), a_next)
                .minimum(
                    &self
                        .target_q2
                        .q(&self.target_q2.features(s_next, g), a_next),
                )
        })
    }

    pub fn optimizers(&mut self) -> Vec<&mut Adam> {
        vec![
            &mut self.alpha_opt,
            &mut self.q1_opt,
            &mut self.q2_opt,
            &mut self.alpha_prime_opt,
        ]
    }
}

/// Uniform samples `[B, N, dims]` in [−1, 1] and their log-density `dims·ln ½`.
pub fn uniform_actions(batch: i64, n: i64, dims: i64, device: tch::Device) -> (Tensor, f64) {
    (
        Tensor::rand([batch, n, dims], (Kind::Float, device)) * 2.0 - 1.0,
        dims as f64 * 0.5f64.ln(),
    )
}

/// Copies every variable of `src` under `src_prefix` into `dst` under each of `dst_prefixes`;
/// all must exist with the same shape.
pub fn copy_prefix(
    dst: &VarStore,
    dst_prefixes: &[&str],
    src: &VarStore,
    src_prefix: &str,
) -> Result<usize, String> {
    let src_vars = src.variables();
    let dst_vars = dst.variables();
    let mut copied = 0;
    tch::no_grad(|| {
        for (name, value) in src_vars.iter().filter(|(n, _)| n.starts_with(src_prefix)) {
            let rest = &name[src_prefix.len()..];
            for prefix in dst_prefixes {
                let target = format!("{prefix}{rest}");
                let mut t = dst_vars
                    .get(&target)
                    .ok_or_else(|| format!("{target} is missing (copying {name})"))?
                    .shallow_clone();
                if t.size() != value.size() {
                    return Err(format!(
                        "{target} is {:?} but {name} is {:?}",
                        t.size(),
                        value.size()
                    ));
                }
                t.copy_(value);
                copied += 1;
            }
        }
        Ok(copied)
    })
}
