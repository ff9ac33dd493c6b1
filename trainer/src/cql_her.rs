//! The CQL+HER baseline: flat, one-step goal-conditioned CQL(H) on the robot's own actions.
//! Transitions `(s_t, a_t, s_{t+1})` with goals `t + Geom(p)` steps ahead or kNN negatives
//! and `r = done = [goal = t + 1]`; the actor is a tanh-Gaussian over the 6 continuous
//! dimensions plus a 2-way gripper head sampled with a Gumbel-softmax. As in the authors'
//! actor, Q sees the sample's argmax, so only the entropy term trains the gripper head;
//! `cql_her.gripper = "straight_through"` lets Q's gradient through as well (see
//! [`GripperGradient`]).

use tch::nn::{self, Module, VarStore};
use tch::{Device, Kind, Tensor};

use crate::config::{Algorithm, GripperGradient, TrainConfig};
use crate::cql::{ConservativeSamples, CriticBatch, Critics, state_goal_features, uniform_actions};
use crate::learner::{Learner, Metrics, mean_metrics, sorted_params};
use crate::loader::{Batch, BatchKind};
use crate::models::{
    CONTINUOUS_DIMS, GoalEncoder, Obs, ObsDims, PerceptualEncoder, PlanProposal, obs_frame,
    small_uniform, state_goal_encoders, torch_linear,
};
use crate::optim::Adam;

const ACTION_DIM: i64 = CONTINUOUS_DIMS + 1;

/// π(a | s, g) for 7-dimensional actions.
#[derive(Debug)]
pub struct FlatActor {
    pub perceptual: PerceptualEncoder,
    pub goal_encoder: GoalEncoder,
    pub policy: PlanProposal,
    pub gripper: nn::Linear,
    gumbel_tau: f64,
    gripper_gradient: GripperGradient,
}

impl FlatActor {
    /// The actor under `<root>/actor`, where the learner trains it and a checkpoint holds it.
    pub fn under(root: &nn::Path<'_>, cfg: &TrainConfig, dims: &ObsDims) -> Self {
        Self::new(&(root / "actor"), cfg, dims)
    }

    pub fn new(p: &nn::Path<'_>, cfg: &TrainConfig, dims: &ObsDims) -> Self {
        let (perceptual, goal_encoder) = state_goal_encoders(p, cfg, dims);
        let e = perceptual.emb_dim;
        let m = &cfg.model;
        Self {
            goal_encoder,
            policy: PlanProposal::new(
                &(p / "policy"),
                e + m.goal_dim,
                CONTINUOUS_DIMS,
                m.prior_layers,
                m.prior_hidden,
            ),
            gripper: match cfg.cql_her.gripper {
                GripperGradient::Reference => {
                    nn::linear(p / "gripper", m.prior_hidden, 2, small_uniform())
                }
                GripperGradient::StraightThrough => torch_linear(p / "gripper", m.prior_hidden, 2),
            },
            perceptual,
            gumbel_tau: cfg.cql_her.gumbel_tau,
            gripper_gradient: cfg.cql_her.gripper,
        }
    }

    fn trunk(&self, s: &Obs, g: &Obs) -> Tensor {
        let f = state_goal_features(&self.perceptual, &self.goal_encoder, s, g);
        self.policy.trunk(&f)
    }

    /// A reparameterised action `[B, 7]` and its log-density `[B]` (the gripper's carries
    /// the head's gradient; its ±1 carries it only with `straight_through`).
    pub fn rsample(&self, s: &Obs, g: &Obs) -> (Tensor, Tensor) {
        let h = self.trunk(s, g);
        let (continuous, logp_c) = self.policy.heads(&h).rsample();
        let logits = self.gripper.forward(&h);
        let u = logits.rand_like() * (1.0 - 2e-5) + 1e-5;
        let soft = ((&logits - (-u.log()).log()) / self.gumbel_tau).softmax(-1, Kind::Float);
        let index = soft.argmax(-1, true);
        let gripper = match self.gripper_gradient {
            // The reference's `argmax` of the straight-through sample: an index, no gradient.
            GripperGradient::Reference => index.to_kind(Kind::Float) * 2.0 - 1.0,
            GripperGradient::StraightThrough => {
                let hard = soft.zeros_like().scatter_value(-1, &index, 1.0);
                let straight = &hard - soft.detach() + &soft;
                straight.narrow(-1, 1, 1) * 2.0 - 1.0
            }
        };
        let logp_g = logits
            .log_softmax(-1, Kind::Float)
            .gather(-1, &index, false)
            .squeeze_dim(-1);
        (Tensor::cat(&[continuous, gripper], -1), logp_c + logp_g)
    }

    /// `n` actions per row `[B, n, 7]` with log-densities `[B, n]`, no gradient.
    pub fn sample_n(&self, s: &Obs, g: &Obs, n: i64) -> (Tensor, Tensor) {
        tch::no_grad(|| {
            let h = self.trunk(s, g);
            let (continuous, logp_c) = self.policy.heads(&h).sample_n(n);
            let logits = self
                .gripper
                .forward(&h)
                .unsqueeze(1)
                .expand([-1, n, -1], false);
            let u = logits.rand_like() * (1.0 - 2e-5) + 1e-5;
            let index = (&logits - (-u.log()).log()).argmax(-1, true);
            let gripper = index.to_kind(Kind::Float) * 2.0 - 1.0;
            let logp_g = logits
                .log_softmax(-1, Kind::Float)
                .gather(-1, &index, false)
                .squeeze_dim(-1);
            (Tensor::cat(&[continuous, gripper], -1), logp_c + logp_g)
        })
    }

    /// log π(a | s, g) of dataset actions (gripper ±1).
    pub fn log_prob(&self, s: &Obs, g: &Obs, a: &Tensor) -> Tensor {
        let h = self.trunk(s, g);
        let lp_c = self
            .policy
            .heads(&h)
            .log_prob(&a.narrow(-1, 0, CONTINUOUS_DIMS));
        let open = a
            .narrow(-1, CONTINUOUS_DIMS, 1)
            .gt(0.0)
            .to_kind(Kind::Int64);
        let lp_g = self
            .gripper
            .forward(&h)
            .log_softmax(-1, Kind::Float)
            .gather(-1, &open, false)
            .squeeze_dim(-1);
        lp_c + lp_g
    }

    /// The deterministic action: tanh(mean) and the likelier gripper state.
    pub fn mode(&self, s: &Obs, g: &Obs) -> Tensor {
        let h = self.trunk(s, g);
        let continuous = self.policy.heads(&h).mode();
        let gripper = self
            .gripper
            .forward(&h)
            .argmax(-1, true)
            .to_kind(Kind::Float)
            * 2.0
            - 1.0;
        Tensor::cat(&[continuous, gripper], -1)
    }
}

#[derive(Debug)]
pub struct CqlHerLearner {
    pub vs: VarStore,
    pub actor: FlatActor,
    pub critics: Critics,
    actor_opt: Adam,
    cfg: TrainConfig,
}

impl CqlHerLearner {
    pub fn new(cfg: &TrainConfig, dims: &ObsDims, device: Device) -> Self {
        let vs = VarStore::new(device);
        let actor = FlatActor::under(&vs.root(), cfg, dims);
        let critics = Critics::new(&vs, cfg, dims, ACTION_DIM);
        Self {
            actor_opt: Adam::new("actor", sorted_params(&vs, "actor."), cfg.rl.actor_lr),
            vs,
            actor,
            critics,
            cfg: cfg.clone(),
        }
    }
}

impl CqlHerLearner {
    /// One micro-batch before any step: s, s', the goal, a reparameterised action (with its
    /// graph, for the actor loss after the α step) and, without gradient, the Bellman
    /// bootstrap and the conservative samples from the actor as it is now.
    fn prepare<'a>(&self, batch: &'a Batch) -> Micro<'a> {
        let (s, s_next, g, reward) = parts(batch);
        let a_data = &batch.actions;
        let (a_pi, logp_pi) = self.actor.rsample(&s, g);
        let n = self.cfg.rl.n_action_samples;
        let b = batch.size as i64;
        let (next_value, next_logp, samples) = tch::no_grad(|| {
            let (a_next, logp_next) = self.actor.rsample(&s_next, g);
            let value = self.critics.target_min(&s_next, g, &a_next);
            let (continuous, _) = uniform_actions(b, n, CONTINUOUS_DIMS, a_data.device());
            let gripper = Tensor::randint(2, [b, n, 1], (Kind::Float, a_data.device())) * 2.0 - 1.0;
            let samples = ConservativeSamples {
                random: Tensor::cat(&[continuous, gripper], -1),
                random_log_density: ACTION_DIM as f64 * 0.5f64.ln(),
                current: self.actor.sample_n(&s, g, n),
                next: self.actor.sample_n(&s_next, g, n),
            };
            (value, logp_next, samples)
        });
        Micro {
            s,
            g,
            reward,
            a_data,
            a_pi,
            logp_pi,
            next_value,
            next_logp,
            samples,
        }
    }
}

/// What one micro-batch contributes to an update (see [`CqlHerLearner::prepare`]).
struct Micro<'a> {
    s: Obs,
    g: &'a Obs,
    reward: &'a Tensor,
    a_data: &'a Tensor,
    a_pi: Tensor,
    logp_pi: Tensor,
    /// min(Q̄1, Q̄2)(s', a′) and log π(a′|s′) of a′ ~ π(·|s′), no gradient.
    next_value: Tensor,
    next_logp: Tensor,
    samples: ConservativeSamples,
}

/// The actor's loss on one micro-batch: α·log π minus, while cloning, the data's
/// log-likelihood, after it min(Q1, Q2) of the actor's own action.
fn actor_loss(
    actor: &FlatActor,
    critics: &Critics,
    u: &Micro<'_>,
    alpha: &Tensor,
    bc: bool,
) -> Tensor {
    let fit = if bc {
        actor.log_prob(&u.s, u.g, u.a_data)
    } else {
        critics.min_q(&u.s, u.g, &u.a_pi)
    };
    (alpha * &u.logp_pi - fit).mean(Kind::Float)
}

fn parts(batch: &Batch) -> (Obs, Obs, &Obs, &Tensor) {
    let (g, r) = batch.goal_and_reward();
    (obs_frame(&batch.obs, 0), obs_frame(&batch.obs, 1), g, r)
}

impl Learner for CqlHerLearner {
    fn algorithm(&self) -> Algorithm {
        Algorithm::CqlHer
    }

    fn batch_kind(&self) -> BatchKind {
        BatchKind::Transitions
    }

    fn step(&mut self, batches: &[Batch], epoch: f64) -> Metrics {
        let rl = self.cfg.rl.clone();
        let n = batches.len();
        let mut m = Metrics::new();
        let micro: Vec<Micro<'_>> = batches.iter().map(|b| self.prepare(b)).collect();
        let logps: Vec<&Tensor> = micro.iter().map(|u| &u.logp_pi).collect();
        let alpha = self.critics.alpha_step(&logps, &rl, &mut m);
        let bc = epoch < rl.bc_epochs;
        let (actor, critics) = (&self.actor, &self.critics);
        let mut list = Vec::with_capacity(n);
        self.actor_opt.minimize_mean(n, Some(rl.clip_grad), |i| {
            let u = &micro[i];
            let loss = actor_loss(actor, critics, u, &alpha, bc);
            list.push(crate::cql::actor_metrics(&loss, &u.logp_pi, u.reward));
            loss
        });
        m.extend(mean_metrics(&list));
        m.insert("bc".into(), f64::from(u8::from(bc)));
        let discount = self.cfg.cql_her.discount;
        let deterministic = self.cfg.cql_her.deterministic_backup;
        let critic_batches: Vec<CriticBatch<'_>> = micro
            .iter()
            .map(|u| CriticBatch {
                s: &u.s,
                g: u.g,
                a_data: u.a_data,
                reward: u.reward,
                target_next: crate::cql::backup_target(
                    &u.next_value,
                    &u.next_logp,
                    &alpha,
                    deterministic,
                ),
                discount,
                samples: &u.samples,
            })
            .collect();
        self.critics.update(&critic_batches, &rl, &mut m);
        m.insert("lr_actor".into(), self.actor_opt.lr);
        m.insert("lr_critic".into(), self.critics.q1_opt.lr);
        m
    }

    fn validate(&self, batch: &Batch) -> Metrics {
        tch::no_grad(|| {
            let (s, s_next, g, reward) = parts(batch);
            let target = self
                .critics
                .target_min(&s_next, g, &self.actor.mode(&s_next, g));
            let y = reward * self.cfg.rl.reward_scale
                + (-reward + 1.0) * self.cfg.cql_her.discount * target;
            let q1 = self
                .critics
                .q1
                .q(&self.critics.q1.features(&s, g), &batch.actions);
            Metrics::from([
                ("q1_data".to_owned(), q1.mean(Kind::Float).double_value(&[])),
                (
                    "q1_bellman".to_owned(),
                    q1.mse_loss(&y, tch::Reduction::Mean).double_value(&[]),
                ),
                (
                    "actor_data_logp".to_owned(),
                    self.actor
                        .log_prob(&s, g, &batch.actions)
                        .mean(Kind::Float)
                        .double_value(&[]),
                ),
            ])
        })
    }

    fn var_store(&self) -> &VarStore {
        &self.vs
    }

    fn var_store_mut(&mut self) -> &mut VarStore {
        &mut self.vs
    }

    fn optimizers(&mut self) -> Vec<&mut Adam> {
        let mut v = vec![&mut self.actor_opt];
        v.extend(self.critics.optimizers());
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DIMS: ObsDims = ObsDims {
        robot_obs: 15,
        scene_obs: 24,
    };

    fn learner(gripper: &str) -> CqlHerLearner {
        let cfg = TrainConfig::resolve("state", None, &[format!("cql_her.gripper={gripper}")])
            .unwrap_or_else(|e| panic!("{e}"));
        CqlHerLearner::new(&cfg, &DIMS, Device::Cpu)
    }

    /// Transitions of state observations with goals.
    fn batch(b: i64) -> Batch {
        let f = (Kind::Float, Device::Cpu);
        let obs = |lead: &[i64], d: i64| {
            let mut shape = lead.to_vec();
            shape.push(d);
            Tensor::randn(shape.as_slice(), f)
        };
        Batch {
            obs: vec![obs(&[b, 2], 15), obs(&[b, 2], 24)],
            actions: Tensor::cat(
                &[
                    Tensor::rand([b, 6], f) * 2.0 - 1.0,
                    Tensor::randint(2, [b, 1], f) * 2.0 - 1.0,
                ],
                -1,
            ),
            goal: Some(vec![obs(&[b], 15), obs(&[b], 24)]),
            reward: Some(Tensor::randint(2, [b], f)),
            size: b as usize,
            frames: Vec::new(),
            lens: vec![2; b as usize],
            goal_frames: Vec::new(),
        }
    }

    /// |∂loss/∂(gripper head weights)|, summed (0 when the loss does not reach them).
    fn head_gradient(l: &CqlHerLearner, loss: &Tensor) -> f64 {
        let g = Tensor::run_backward(&[loss], &[&l.actor.gripper.ws], true, false);
        if g[0].defined() {
            g[0].abs().sum(Kind::Float).double_value(&[])
        } else {
            0.0
        }
    }

    #[test]
    fn only_the_entropy_term_trains_the_reference_gripper_head() {
        let b = batch(16);
        for (mode, q_reaches_head) in [("reference", false), ("straight_through", true)] {
            let l = learner(mode);
            let u = l.prepare(&b);
            let zero = Tensor::zeros([1], (Kind::Float, Device::Cpu));
            let one = Tensor::ones([1], (Kind::Float, Device::Cpu));
            // Past the BC epochs: α·log π − min Q. With α = 0, the Q term alone.
            let q_term = head_gradient(&l, &actor_loss(&l.actor, &l.critics, &u, &zero, false));
            let entropy = head_gradient(&l, &u.logp_pi.mean(Kind::Float));
            let both = head_gradient(&l, &actor_loss(&l.actor, &l.critics, &u, &one, false));
            assert!(
                entropy > 0.0,
                "{mode}: the log-probability reaches the head"
            );
            if q_reaches_head {
                assert!(q_term > 0.0, "{mode}: Q's gradient reaches the head");
                assert!((both - entropy).abs() > 0.0);
            } else {
                assert_eq!(q_term, 0.0, "{mode}: Q's gradient reaches the head");
                assert!(
                    (both - entropy).abs() <= 1e-6 * entropy,
                    "{mode}: {both} vs {entropy}"
                );
            }
            // The action Q sees is the same ±1 either way.
            let g = u.a_pi.narrow(-1, CONTINUOUS_DIMS, 1);
            assert!(g.abs().eq(1.0).all().int64_value(&[]) == 1);
        }
    }

    #[test]
    fn the_reference_gripper_head_starts_within_a_thousandth() {
        let bound = |l: &CqlHerLearner| {
            let w = l.actor.gripper.ws.abs().max().double_value(&[]);
            let b = l
                .actor
                .gripper
                .bs
                .as_ref()
                .map_or(0.0, |b| b.abs().max().double_value(&[]));
            (w, b)
        };
        let (w, b) = bound(&learner("reference"));
        assert!(w <= 1e-3 && b <= 1e-3, "weights {w}, bias {b}");
        assert!(w > 0.0 && b > 0.0, "initialised, not zero");
        // straight_through keeps PyTorch's nn.Linear: U(±1/√fan_in), far wider.
        let l = learner("straight_through");
        let fan_in = l.cfg.model.prior_hidden as f64;
        let (w, b) = bound(&l);
        assert!(w > 1e-2 && w <= 1.0 / fan_in.sqrt() && b <= 1.0 / fan_in.sqrt());
    }
}
