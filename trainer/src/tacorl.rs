//! The TACO-RL update: CQL on latent plans. Transitions `(s_t, z, s_{t+k−1})` come from
//! windows with hindsight goals; `z` is a sample of the frozen LMP posterior over the window;
//! the actor starts as the LMP prior (with copies of its encoders) and clones the posterior
//! plans for the first `bc_epochs`; the LMP decoder is fine-tuned on the posterior plans.

use tch::nn::{self, VarStore};
use tch::{Device, Kind, Tensor};

use crate::config::{Algorithm, TrainConfig};
use crate::cql::{
    ConservativeSamples, CopyError, CriticBatch, Critics, VisualActor, copy_prefix, uniform_actions,
};
use crate::dist::TanhNormal;
use crate::learner::{Learner, Metrics, mean_metrics, sorted_params};
use crate::loader::{Batch, BatchKind};
use crate::models::{ActionDecoder, Obs, ObsDims, PerceptualEncoder, PlanRecognition, obs_frame};
use crate::optim::Adam;

/// The networks TACO-RL acts with, under the names its learner trains them: the LMP's
/// encoder (frozen) and decoder (fine-tuned), and the actor over latent plans.
#[derive(Debug)]
pub struct TacoRlNets {
    pub perceptual: PerceptualEncoder,
    pub action_decoder: ActionDecoder,
    pub actor: VisualActor,
}

impl TacoRlNets {
    pub fn new(root: &nn::Path<'_>, cfg: &TrainConfig, dims: &ObsDims) -> Self {
        let perceptual = PerceptualEncoder::new(&(root / "perceptual"), cfg, dims);
        let m = &cfg.model;
        Self {
            action_decoder: ActionDecoder::new(
                &(root / "action_decoder"),
                m.plan_dim + perceptual.emb_dim,
                m,
            ),
            actor: VisualActor::new(&(root / "actor"), cfg, dims, m.plan_dim),
            perceptual,
        }
    }
}

#[derive(Debug)]
pub struct TacoRlLearner {
    pub vs: VarStore,
    /// Frozen LMP encoder and posterior: they turn windows into plan "actions".
    pub perceptual: PerceptualEncoder,
    pub plan_recognition: PlanRecognition,
    pub action_decoder: ActionDecoder,
    pub actor: VisualActor,
    pub critics: Critics,
    actor_opt: Adam,
    decoder_opt: Adam,
    cfg: TrainConfig,
}

impl TacoRlLearner {
    pub fn new(cfg: &TrainConfig, dims: &ObsDims, device: Device) -> Self {
        let vs = VarStore::new(device);
        let root = vs.root();
        let TacoRlNets {
            perceptual,
            action_decoder,
            actor,
        } = TacoRlNets::new(&root, cfg, dims);
        let m = &cfg.model;
        let plan_recognition = PlanRecognition::new(
            &(&root / "plan_recognition"),
            perceptual.emb_dim,
            cfg.data.max_window as i64,
            m,
        );
        let critics = Critics::new(&vs, cfg, dims, m.plan_dim);
        for t in sorted_params(&vs, "perceptual.")
            .into_iter()
            .chain(sorted_params(&vs, "plan_recognition."))
        {
            let _ = t.set_requires_grad(false);
        }
        Self {
            actor_opt: Adam::new("actor", sorted_params(&vs, "actor."), cfg.rl.actor_lr),
            decoder_opt: Adam::new(
                "action_decoder",
                sorted_params(&vs, "action_decoder."),
                cfg.rl.decoder_lr,
            ),
            vs,
            perceptual,
            plan_recognition,
            action_decoder,
            actor,
            critics,
            cfg: cfg.clone(),
        }
    }

    /// Initialises from a trained LMP: encoder, posterior and decoder as they are; the actor
    /// from the prior with copies of the encoder and goal encoder; the critics' goal encoders
    /// from the LMP's (their image encoders start fresh).
    pub fn init_from_lmp(&mut self, lmp: &VarStore) -> Result<(), CopyError> {
        copy_prefix(
            &self.vs,
            &["perceptual.", "actor.perceptual."],
            lmp,
            "perceptual.",
        )?;
        copy_prefix(&self.vs, &["plan_recognition."], lmp, "plan_recognition.")?;
        copy_prefix(&self.vs, &["action_decoder."], lmp, "action_decoder.")?;
        copy_prefix(&self.vs, &["actor.plan_proposal."], lmp, "plan_proposal.")?;
        copy_prefix(
            &self.vs,
            &[
                "actor.goal_encoder.",
                "q1.goal_encoder.",
                "q2.goal_encoder.",
            ],
            lmp,
            "goal_encoder.",
        )?;
        self.critics.sync_targets();
        Ok(())
    }

    /// Window embeddings and posterior plan samples from the frozen LMP (no gradient).
    fn posterior_plans(&self, obs: &Obs) -> (Tensor, Tensor) {
        tch::no_grad(|| {
            let emb = self.perceptual.forward(obs);
            let (z, _) = self.plan_recognition.forward(&emb, false).rsample();
            (emb, z)
        })
    }

    /// One micro-batch before any step: its states, the frozen LMP's embeddings and
    /// posterior plans, a reparameterised actor sample (with its graph, for the actor loss
    /// after the α step) and, without gradient, the Bellman bootstrap and the conservative
    /// samples from the actor as it is now.
    fn prepare<'a>(&self, batch: &'a Batch) -> Micro<'a> {
        let (g, reward) = batch.goal_and_reward();
        let t = batch.obs[0].size()[1];
        let s = obs_frame(&batch.obs, 0);
        let s_next = obs_frame(&batch.obs, t - 1);
        let (emb, z_data) = self.posterior_plans(&batch.obs);
        let pi = self.actor.dist(&s, g);
        let (z_pi, logp_pi) = pi.rsample();
        let n = self.cfg.rl.n_action_samples;
        let b = batch.size as i64;
        let (next_value, next_logp, samples) = tch::no_grad(|| {
            let pi_next = self.actor.dist(&s_next, g);
            let (z_next, logp_next) = pi_next.rsample();
            let value = self.critics.target_min(&s_next, g, &z_next);
            let (random, random_log_density) =
                uniform_actions(b, n, self.cfg.model.plan_dim, z_data.device());
            let samples = ConservativeSamples {
                random,
                random_log_density,
                current: pi.detach().sample_n(n),
                next: pi_next.sample_n(n),
            };
            (value, logp_next, samples)
        });
        Micro {
            s,
            g,
            reward,
            emb,
            z_data,
            pi,
            z_pi,
            logp_pi,
            next_value,
            next_logp,
            samples,
        }
    }
}

/// What one micro-batch contributes to an update (see [`TacoRlLearner::prepare`]).
struct Micro<'a> {
    s: Obs,
    g: &'a Obs,
    reward: &'a Tensor,
    emb: Tensor,
    z_data: Tensor,
    pi: TanhNormal,
    z_pi: Tensor,
    logp_pi: Tensor,
    /// min(Q̄1, Q̄2)(s', z′) and log π(z′|s′) of z′ ~ π(·|s′), no gradient.
    next_value: Tensor,
    next_logp: Tensor,
    samples: ConservativeSamples,
}

/// The decoder's losses on the posterior plans, the goal frame's action dropped.
fn decoder_loss(
    decoder: &ActionDecoder,
    emb: &Tensor,
    actions: &Tensor,
    z: &Tensor,
    train: bool,
) -> (Tensor, Tensor) {
    let t = emb.size()[1];
    let out = decoder.forward(z, &emb.narrow(1, 0, t - 1), None, train);
    decoder.loss(&out, &actions.narrow(1, 0, t - 1))
}

impl Learner for TacoRlLearner {
    fn algorithm(&self) -> Algorithm {
        Algorithm::Tacorl
    }

    fn batch_kind(&self) -> BatchKind {
        BatchKind::WindowsWithGoals
    }

    fn step(&mut self, batches: &[Batch], epoch: f64) -> Metrics {
        let rl = self.cfg.rl.clone();
        let n = batches.len();
        let mut m = Metrics::new();
        let micro: Vec<Micro<'_>> = batches.iter().map(|b| self.prepare(b)).collect();

        // 1. Entropy temperature, then the actor: behaviour cloning of the posterior plans
        //    for the first epochs, Q-maximisation after.
        let logps: Vec<&Tensor> = micro.iter().map(|u| &u.logp_pi).collect();
        let alpha = self.critics.alpha_step(&logps, &rl, &mut m);
        let bc = epoch < rl.bc_epochs;
        let critics = &self.critics;
        let mut actor = Vec::with_capacity(n);
        self.actor_opt.minimize_mean(n, Some(rl.clip_grad), |i| {
            let u = &micro[i];
            let loss = if bc {
                (&alpha * &u.logp_pi - u.pi.log_prob(&u.z_data)).mean(Kind::Float)
            } else {
                (&alpha * &u.logp_pi - critics.min_q(&u.s, u.g, &u.z_pi)).mean(Kind::Float)
            };
            actor.push(crate::cql::actor_metrics(&loss, &u.logp_pi, u.reward));
            loss
        });
        m.extend(mean_metrics(&actor));
        m.insert("bc".into(), f64::from(u8::from(bc)));

        // 2.–3. Critics: Bellman targets from π(·|s') and CQL(H) samples, drawn above.
        let critic_batches: Vec<CriticBatch<'_>> = micro
            .iter()
            .map(|u| {
                let target_next = crate::cql::backup_target(
                    &u.next_value,
                    &u.next_logp,
                    &alpha,
                    rl.deterministic_backup,
                );
                CriticBatch {
                    s: &u.s,
                    g: u.g,
                    a_data: &u.z_data,
                    reward: u.reward,
                    target_next,
                    discount: rl.discount,
                    samples: &u.samples,
                }
            })
            .collect();
        self.critics.update(&critic_batches, &rl, &mut m);

        // 4. Decoder fine-tuning on the posterior plans.
        if rl.finetune_decoder {
            let (decoder, gripper_weight) = (&self.action_decoder, self.cfg.lmp.gripper_weight);
            let mut parts = Vec::with_capacity(n);
            self.decoder_opt.minimize_mean(n, None, |i| {
                let u = &micro[i];
                let (nll, ce) = decoder_loss(decoder, &u.emb, &batches[i].actions, &u.z_data, true);
                parts.push(Metrics::from([
                    ("decoder_nll".to_owned(), nll.double_value(&[])),
                    ("decoder_gripper_ce".to_owned(), ce.double_value(&[])),
                ]));
                &nll + &ce * gripper_weight
            });
            m.extend(mean_metrics(&parts));
        }
        m.insert("lr_actor".into(), self.actor_opt.lr);
        m.insert("lr_critic".into(), self.critics.q1_opt.lr);
        m.insert("lr_decoder".into(), self.decoder_opt.lr);
        m
    }

    fn validate(&self, batch: &Batch) -> Metrics {
        tch::no_grad(|| {
            let rl = &self.cfg.rl;
            let (g, reward) = batch.goal_and_reward();
            let t = batch.obs[0].size()[1];
            let s = obs_frame(&batch.obs, 0);
            let s_next = obs_frame(&batch.obs, t - 1);
            let (emb, z_data) = self.posterior_plans(&batch.obs);
            let pi_next = self.actor.dist(&s_next, g);
            let target = self.critics.target_min(&s_next, g, &pi_next.mode());
            let y = reward * rl.reward_scale + (-reward + 1.0) * rl.discount * target;
            let q1 = self.critics.q1.q(&self.critics.q1.features(&s, g), &z_data);
            let pi = self.actor.dist(&s, g);
            let (nll, ce) =
                decoder_loss(&self.action_decoder, &emb, &batch.actions, &z_data, false);
            Metrics::from([
                ("q1_data".to_owned(), q1.mean(Kind::Float).double_value(&[])),
                (
                    "q1_bellman".to_owned(),
                    q1.mse_loss(&y, tch::Reduction::Mean).double_value(&[]),
                ),
                (
                    "actor_data_logp".to_owned(),
                    pi.log_prob(&z_data).mean(Kind::Float).double_value(&[]),
                ),
                ("decoder_nll".to_owned(), nll.double_value(&[])),
                ("decoder_gripper_ce".to_owned(), ce.double_value(&[])),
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
        let mut v = vec![&mut self.actor_opt, &mut self.decoder_opt];
        v.extend(self.critics.optimizers());
        v
    }
}
