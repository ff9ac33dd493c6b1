//! The CQL+HER baseline: flat, one-step goal-conditioned CQL(H) on the robot's own actions.
//! Transitions `(s_t, a_t, s_{t+1})` with goals `t + Geom(p)` steps ahead or kNN negatives
//! and `r = done = [goal = t + 1]`; the actor is a tanh-Gaussian over the 6 continuous
//! dimensions plus a 2-way gripper head sampled with a straight-through Gumbel-softmax.

use tch::nn::{self, Module, VarStore};
use tch::{Device, Kind, Tensor};

use crate::config::{Algorithm, TrainConfig};
use crate::cql::{ConservativeSamples, Critics, state_goal_features, uniform_actions};
use crate::loader::{Batch, BatchKind};
use crate::models::{
    CONTINUOUS_DIMS, GoalEncoder, Obs, ObsDims, PerceptualEncoder, PlanProposal, obs_frame,
    state_goal_encoders,
};
use crate::optim::Adam;
use crate::train::{Learner, Metrics, sorted_params};

const ACTION_DIM: i64 = CONTINUOUS_DIMS + 1;

/// π(a | s, g) for 7-dimensional actions.
#[derive(Debug)]
pub struct FlatActor {
    pub perceptual: PerceptualEncoder,
    pub goal_encoder: GoalEncoder,
    pub policy: PlanProposal,
    pub gripper: nn::Linear,
    gumbel_tau: f64,
}

impl FlatActor {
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
            gripper: crate::models::torch_linear(p / "gripper", m.prior_hidden, 2),
            perceptual,
            gumbel_tau: cfg.cql_her.gumbel_tau,
        }
    }

    fn trunk(&self, s: &Obs, g: &Obs) -> Tensor {
        let f = state_goal_features(&self.perceptual, &self.goal_encoder, s, g);
        self.policy.trunk(&f)
    }

    /// A reparameterised action `[B, 7]` and its log-density `[B]`.
    pub fn rsample(&self, s: &Obs, g: &Obs) -> (Tensor, Tensor) {
        let h = self.trunk(s, g);
        let (continuous, logp_c) = self.policy.heads(&h).rsample();
        let logits = self.gripper.forward(&h);
        let u = logits.rand_like() * (1.0 - 2e-5) + 1e-5;
        let soft = ((&logits - (-u.log()).log()) / self.gumbel_tau).softmax(-1, Kind::Float);
        let index = soft.argmax(-1, true);
        let hard = soft.zeros_like().scatter_value(-1, &index, 1.0);
        let straight = &hard - soft.detach() + &soft;
        let gripper = straight.narrow(-1, 1, 1) * 2.0 - 1.0;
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
        let actor = FlatActor::new(&(vs.root() / "actor"), cfg, dims);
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

    fn step(&mut self, batch: &Batch, epoch: f64) -> Metrics {
        let rl = self.cfg.rl.clone();
        let mut m = Metrics::new();
        let (s, s_next, g, reward) = parts(batch);
        let a_data = &batch.actions;
        let (a_pi, logp_pi) = self.actor.rsample(&s, g);
        let alpha = self.critics.alpha_step(&logp_pi, &rl, &mut m);
        let bc = epoch < rl.bc_epochs;
        let actor_loss = if bc {
            (&alpha * &logp_pi - self.actor.log_prob(&s, g, a_data)).mean(Kind::Float)
        } else {
            (&alpha * &logp_pi - self.critics.min_q(&s, g, &a_pi)).mean(Kind::Float)
        };
        m.insert("actor_loss".into(), actor_loss.double_value(&[]));
        m.insert(
            "policy_logp".into(),
            logp_pi.mean(Kind::Float).double_value(&[]),
        );
        m.insert("bc".into(), f64::from(u8::from(bc)));
        let n = rl.n_action_samples;
        let b = batch.size as i64;
        let (target_next, samples) = tch::no_grad(|| {
            let (a_next, logp_next) = self.actor.rsample(&s_next, g);
            let mut target = self.critics.target_min(&s_next, g, &a_next);
            if !self.cfg.cql_her.deterministic_backup {
                target -= &alpha * logp_next;
            }
            let (continuous, _) = uniform_actions(b, n, CONTINUOUS_DIMS, a_data.device());
            let gripper = Tensor::randint(2, [b, n, 1], (Kind::Float, a_data.device())) * 2.0 - 1.0;
            let samples = ConservativeSamples {
                random: Tensor::cat(&[continuous, gripper], -1),
                random_log_density: ACTION_DIM as f64 * 0.5f64.ln(),
                current: self.actor.sample_n(&s, g, n),
                next: self.actor.sample_n(&s_next, g, n),
            };
            (target, samples)
        });
        self.actor_opt.minimize(&actor_loss, Some(rl.clip_grad));
        self.critics.update(
            &s,
            g,
            a_data,
            reward,
            &target_next,
            &samples,
            &rl,
            self.cfg.cql_her.discount,
            &mut m,
        );
        m.insert(
            "positives".into(),
            reward.mean(Kind::Float).double_value(&[]),
        );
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
