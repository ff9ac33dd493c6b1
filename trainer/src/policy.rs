//! The networks a checkpoint acts with, built by each algorithm's own constructors under the
//! variable names its learner trains (so serving cannot disagree with training on a layer or
//! a path), and the three ways of acting:
//!
//! - **LMP**: the prior `p(z | s, g)` is *sampled* at each re-plan (the reference's baseline),
//!   then the RNN decoder acts on `[z, embedding(s)]`;
//! - **TACO-RL**: the actor's deterministic output `tanh(mean)` is the plan; the decoder is the
//!   LMP decoder fine-tuned during RL;
//! - **CQL+HER**: a flat policy, `tanh(mean)` and the likelier gripper every step.
//!
//! Inputs are model inputs (see [`crate::models::Obs`]); preprocessing from wire observations
//! is the policy server's.

use tch::nn::Path;
use tch::{Device, Kind, Tensor};

use crate::config::{Algorithm, TrainConfig};
use crate::cql_her::FlatActor;
use crate::models::{ActionDecoder, Lmp, Obs, ObsDims, PerceptualEncoder};
use crate::tacorl::TacoRlNets;

#[derive(Debug)]
enum Net {
    Lmp(Lmp),
    TacoRl(TacoRlNets),
    CqlHer(FlatActor),
}

/// One algorithm's acting networks on one device.
#[derive(Debug)]
pub struct PolicyNet {
    net: Net,
    device: Device,
}

impl PolicyNet {
    /// The networks of `algorithm` under `root`, as its learner names them.
    pub fn new(algorithm: Algorithm, root: &Path<'_>, cfg: &TrainConfig, dims: &ObsDims) -> Self {
        let net = match algorithm {
            Algorithm::Lmp => Net::Lmp(Lmp::new(root, cfg, dims)),
            Algorithm::Tacorl => Net::TacoRl(TacoRlNets::new(root, cfg, dims)),
            Algorithm::CqlHer => Net::CqlHer(FlatActor::under(root, cfg, dims)),
        };
        Self {
            net,
            device: root.device(),
        }
    }

    /// A flat policy acts every step from `(s, g)`; the others decode a latent plan.
    pub fn is_flat(&self) -> bool {
        matches!(self.net, Net::CqlHer(_))
    }

    fn decoder(&self) -> Option<(&ActionDecoder, &PerceptualEncoder)> {
        match &self.net {
            Net::Lmp(lmp) => Some((&lmp.action_decoder, &lmp.perceptual)),
            Net::TacoRl(n) => Some((&n.action_decoder, &n.perceptual)),
            Net::CqlHer(_) => None,
        }
    }

    /// New latent plans `[B, P]` for states `s` and goals `g`; `eps` `[B, P]` is the
    /// standard-normal noise of the LMP prior's sample (unused by TACO-RL's mode). A flat
    /// policy has no plan: `[B, 0]`.
    pub fn plan(&self, s: &Obs, g: &Obs, eps: &Tensor) -> Tensor {
        tch::no_grad(|| match &self.net {
            Net::Lmp(lmp) => {
                let prior = lmp.prior(&lmp.perceptual.forward(s), &lmp.perceptual.forward(g));
                (&prior.mean + &prior.std * eps.to_device(self.device)).tanh()
            }
            Net::TacoRl(n) => n.actor.dist(s, g).mode(),
            Net::CqlHer(_) => Tensor::zeros([s[0].size()[0], 0], (Kind::Float, self.device)),
        })
    }

    /// A zero RNN state for one session, `[layers, 1, hidden]`; none for a flat policy.
    pub fn initial_hidden(&self) -> Option<Tensor> {
        self.decoder()
            .map(|(d, _)| d.initial_hidden(1, self.device))
    }

    /// Mixture components of the decoder (0 without one).
    pub fn mixtures(&self) -> i64 {
        self.decoder().map_or(0, |(d, _)| d.mixtures())
    }

    /// One step for a batch: `plan` `[B, P]`, `hidden` `[layers, B, H]`, the uniform draws
    /// `u_component` `[B, 1, 6, K]` and `u_value` `[B, 1, 6]`. Returns actions `[B, 7]` and
    /// the next hidden state. A flat policy acts on `(s, goal)` (`s` as its own goal when
    /// none is given).
    pub fn act(
        &self,
        s: &Obs,
        goal: Option<&Obs>,
        plan: &Tensor,
        hidden: Option<&Tensor>,
        noise: (&Tensor, &Tensor),
    ) -> (Tensor, Option<Tensor>) {
        tch::no_grad(|| {
            let (decoder, perceptual) = match &self.net {
                Net::Lmp(lmp) => (&lmp.action_decoder, &lmp.perceptual),
                Net::TacoRl(n) => (&n.action_decoder, &n.perceptual),
                Net::CqlHer(actor) => return (actor.mode(s, goal.unwrap_or(s)), None),
            };
            let emb = perceptual.forward(s).unsqueeze(1);
            let out = decoder.forward(&plan.to_device(self.device), &emb, hidden, false);
            let a = decoder.sample_from(
                &out,
                &noise.0.to_device(self.device),
                &noise.1.to_device(self.device),
            );
            (a.select(1, 0), Some(out.hidden))
        })
    }
}
