//! What TACO-RL and CQL+HER share: goal-conditioned actors and critics on images, and the
//! CQL(H) critic update with two critics, target networks, a Lagrange-tuned conservative
//! weight and automatic entropy tuning (`tacorl-reference.md` §1.5, `compute_update`).
//!
//! An update may span several micro-batches (`data.accumulate_batches`), and is then the
//! update of one batch of them all: every loss is a mean of per-sample terms over
//! equal-sized micro-batches, so the mean of the micro-batch losses is the big batch's.
//! In the reference's order:
//! - **α** (entropy temperature): its loss on every micro-batch's fresh actor samples,
//!   averaged, one step. The actor samples keep their graphs until the actor loss, which
//!   uses the α after this step, as the reference's does.
//! - **actor**: the mean of its micro-batch losses, gradient clipped once, one step. The
//!   Bellman bootstraps and the conservative samples are drawn from the actor before it.
//! - **critics**: Bellman + conservative losses per micro-batch, averaged, each critic's
//!   gradient clipped once, one step each; the targets are soft-updated once per update.
//! - **α′** (Lagrange): the conservative weight is α′ before its step (as with one batch);
//!   its loss uses the conservative gaps averaged over the micro-batches, one step.
//! - TACO-RL's decoder fine-tuning: the mean of its micro-batch losses, one step.
//!
//! The cost is memory: every micro-batch of an update and its actor graph are alive until
//! the actor steps (the critics' graphs are freed one micro-batch at a time).

use tch::nn::{self, VarStore};
use tch::{Kind, Tensor};

use crate::config::{RlConfig, TrainConfig};
use crate::dist::{self, TanhNormal};
use crate::learner::{Metrics, mean_metrics, sorted_params};
use crate::models::{
    CriticMlp, GoalEncoder, Obs, ObsDims, PerceptualEncoder, PlanProposal, state_goal_encoders,
};
use crate::optim::{Adam, backward_mean, mean_of, soft_update};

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

/// One micro-batch as the critics see it.
#[derive(Debug)]
pub struct CriticBatch<'a> {
    pub s: &'a Obs,
    pub g: &'a Obs,
    pub a_data: &'a Tensor,
    /// `[B]`, 1 where the goal is reached; `done` = reward.
    pub reward: &'a Tensor,
    /// The bootstrapped value of s' before reward and discount, no gradient.
    pub target_next: Tensor,
    pub discount: f64,
    pub samples: &'a ConservativeSamples,
}

/// The mean of a list of values (0 for none).
pub fn mean(values: &[f64]) -> f64 {
    values.iter().sum::<f64>() / values.len().max(1) as f64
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

    /// The entropy temperature step on `logps`, the log-densities of fresh policy samples of
    /// each micro-batch (their mean loss); returns α after it.
    pub fn alpha_step(&mut self, logps: &[&Tensor], rl: &RlConfig, m: &mut Metrics) -> Tensor {
        let log_alpha = &self.log_alpha;
        let mut losses = Vec::with_capacity(logps.len());
        self.alpha_opt.minimize_mean(logps.len(), None, |i| {
            let loss = -(log_alpha * (logps[i].detach() + rl.target_entropy)).mean(Kind::Float);
            losses.push(loss.double_value(&[]));
            loss
        });
        let alpha = self.log_alpha.exp().detach();
        m.insert("alpha_loss".into(), mean(&losses));
        m.insert("alpha".into(), alpha.double_value(&[0]));
        alpha
    }

    /// min(Q1, Q2) on `a` at (s, g) — the actor's objective.
    pub fn min_q(&self, s: &Obs, g: &Obs, a: &Tensor) -> Tensor {
        self.q1
            .q(&self.q1.features(s, g), a)
            .minimum(&self.q2.q(&self.q2.features(s, g), a))
    }

    /// Bellman + conservative losses of both critics on every micro-batch, one step each on
    /// their mean, then the soft target update.
    pub fn update(&mut self, micro: &[CriticBatch<'_>], rl: &RlConfig, m: &mut Metrics) {
        let n = micro.len();
        // The Lagrange weight of this update: α′ before its step.
        let alpha_prime = rl
            .with_lagrange
            .then(|| self.log_alpha_prime.exp().clamp(0.0, 1e6));
        let weight = alpha_prime.as_ref().map(Tensor::detach);
        self.q1_opt.zero_grad();
        self.q2_opt.zero_grad();
        let mut gaps: [Option<Tensor>; 2] = [None, None];
        let mut list = Vec::with_capacity(n);
        for b in micro {
            let mut mm = Metrics::new();
            let done = b.reward;
            let y =
                (b.reward * rl.reward_scale + (-done + 1.0) * b.discount * &b.target_next).detach();
            let mut total = Vec::with_capacity(2);
            for (j, (name, critic)) in [("q1", &self.q1), ("q2", &self.q2)].into_iter().enumerate()
            {
                let f = critic.features(b.s, b.g);
                let q_data = critic.q(&f, b.a_data);
                let bellman = q_data.mse_loss(&y, tch::Reduction::Mean);
                let samples = b.samples;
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
                mm.insert(
                    format!("{name}_data"),
                    q_data.mean(Kind::Float).double_value(&[]),
                );
                mm.insert(format!("{name}_bellman"), bellman.double_value(&[]));
                mm.insert(format!("{name}_cql"), cons.double_value(&[]));
                let cons = match &weight {
                    Some(w) => {
                        let c = cons.detach();
                        gaps[j] = Some(match gaps[j].take() {
                            Some(sum) => sum + c,
                            None => c,
                        });
                        ((cons - rl.lagrange_threshold) * w).sum(Kind::Float)
                    }
                    None => cons,
                };
                let loss = bellman + cons;
                mm.insert(format!("{name}_loss"), loss.double_value(&[]));
                total.push(loss);
            }
            mm.insert("q_target".into(), y.mean(Kind::Float).double_value(&[]));
            // The critics share nothing: one backward of the sum fills each one's gradient.
            backward_mean(&(&total[0] + &total[1]), n);
            list.push(mm);
        }
        m.extend(mean_metrics(&list));
        if let (Some(alpha_prime), [Some(g1), Some(g2)]) = (alpha_prime, gaps) {
            let gap1 = mean_of(g1, n) - rl.lagrange_threshold;
            let gap2 = mean_of(g2, n) - rl.lagrange_threshold;
            let alpha_prime_loss = -(&alpha_prime * (gap1 + gap2)).sum(Kind::Float) * 0.5;
            self.alpha_prime_opt.minimize(&alpha_prime_loss, None);
            m.insert("alpha_prime".into(), alpha_prime.double_value(&[0]));
        }
        let clip = Some(rl.clip_grad);
        self.q1_opt.step_clipped(clip);
        self.q2_opt.step_clipped(clip);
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

/// The actor step's figures of one micro-batch (TACO-RL and CQL+HER log the same).
pub fn actor_metrics(loss: &Tensor, logp_pi: &Tensor, reward: &Tensor) -> Metrics {
    Metrics::from([
        ("actor_loss".to_owned(), loss.double_value(&[])),
        (
            "policy_logp".to_owned(),
            logp_pi.mean(Kind::Float).double_value(&[]),
        ),
        (
            "positives".to_owned(),
            reward.mean(Kind::Float).double_value(&[]),
        ),
    ])
}

/// The value of s′ in the Bellman target: `V̄(s′)`, less `α·log π(a′|s′)` unless the backup
/// is deterministic.
pub fn backup_target(
    next_value: &Tensor,
    next_logp: &Tensor,
    alpha: &Tensor,
    deterministic: bool,
) -> Tensor {
    if deterministic {
        next_value.shallow_clone()
    } else {
        next_value - alpha * next_logp
    }
}

/// Uniform samples `[B, N, dims]` in [−1, 1] and their log-density `dims·ln ½`.
pub fn uniform_actions(batch: i64, n: i64, dims: i64, device: tch::Device) -> (Tensor, f64) {
    (
        Tensor::rand([batch, n, dims], (Kind::Float, device)) * 2.0 - 1.0,
        dims as f64 * 0.5f64.ln(),
    )
}

/// Why weights could not be copied between variable stores.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CopyError {
    #[error("{target} is missing (copying {from})")]
    Missing { target: String, from: String },
    #[error("{target} is {found:?} but {from} is {expected:?}")]
    Shape {
        target: String,
        found: Vec<i64>,
        from: String,
        expected: Vec<i64>,
    },
}

/// Copies every variable of `src` under `src_prefix` into `dst` under each of `dst_prefixes`;
/// all must exist with the same shape.
pub fn copy_prefix(
    dst: &VarStore,
    dst_prefixes: &[&str],
    src: &VarStore,
    src_prefix: &str,
) -> Result<usize, CopyError> {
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
                    .ok_or_else(|| CopyError::Missing {
                        target: target.clone(),
                        from: name.clone(),
                    })?
                    .shallow_clone();
                if t.size() != value.size() {
                    return Err(CopyError::Shape {
                        target,
                        found: t.size(),
                        from: name.clone(),
                        expected: value.size(),
                    });
                }
                t.copy_(value);
                copied += 1;
            }
        }
        Ok(copied)
    })
}
