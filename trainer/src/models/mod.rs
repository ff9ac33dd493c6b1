//! The networks, layer for layer as in the authors' code (`tacorl-reference.md` §1.2, §1.5):
//! the Play-LMP visual encoder (3 convolutions, spatial soft-argmax, MLP), the goal encoder,
//! the transformer plan recognition (posterior), the MLP plan proposal (prior, later the
//! TACO-RL actor), the ReLU-RNN action decoder with a discretised logistic mixture, and the
//! critics. Variable names follow PyTorch's (`conv1.weight`, `rnn.weight_ih_l0`) so that
//! checkpoints read like state dicts.
//!
//! An observation is a [`Obs`]: one tensor per configured modality, in config order, each with
//! the same leading dims (`[B]` or `[B, T]`): images `[.., C, H, W]` in [−1, 1], low-dimensional
//! modalities `[.., D]` normalised.

mod critic;
mod decoder;
mod encoders;
mod plans;

pub use critic::CriticMlp;
pub use decoder::{ActionDecoder, CONTINUOUS_DIMS, DecoderOut};
pub use encoders::{
    GoalEncoder, PerceptualEncoder, StateEncoder, VisionEncoder, state_goal_encoders,
};
pub use plans::{PlanProposal, PlanRecognition};

use tch::Tensor;
use tch::nn;

use crate::config::TrainConfig;
use crate::dist::{self, TanhNormal};

/// One tensor per modality, in the config's order.
pub type Obs = Vec<Tensor>;

/// Index `i` of dim 1 of every part (a frame of a window).
pub fn obs_frame(obs: &Obs, i: i64) -> Obs {
    obs.iter().map(|t| t.select(1, i)).collect()
}

/// PyTorch's default weight initialisation of `nn.Linear` and `nn.Conv2d`,
/// `kaiming_uniform_(a=√5)`: U(±1/√fan_in). tch's own default (Kaiming uniform with the ReLU
/// gain) is √6 ≈ 2.45× wider, which saturates the posterior's tanh at init; the authors' code
/// uses PyTorch's defaults.
pub const TORCH_DEFAULT_WEIGHTS: nn::Init = nn::Init::Kaiming {
    dist: nn::init::NormalOrUniform::Uniform,
    fan: nn::init::FanInOut::FanIn,
    // gain √(2 / (1 + a²)) with a = √5; the bound is gain·√3/√fan_in = 1/√fan_in.
    non_linearity: nn::init::NonLinearity::ExplicitGain(0.577_350_269_189_625_8),
};

/// A linear layer initialised as PyTorch's `nn.Linear` (bias U(±1/√fan_in), tch's default).
pub fn torch_linear(p: nn::Path<'_>, in_dim: i64, out_dim: i64) -> nn::Linear {
    nn::linear(
        p,
        in_dim,
        out_dim,
        nn::LinearConfig {
            ws_init: TORCH_DEFAULT_WEIGHTS,
            bs_init: None,
            bias: true,
        },
    )
}

/// A convolution initialised as PyTorch's `nn.Conv2d` (bias U(±1/√fan_in); tch's is zero).
fn torch_conv2d(p: nn::Path<'_>, in_c: i64, out_c: i64, kernel: i64, stride: i64) -> nn::Conv2D {
    let bound = 1.0 / ((in_c * kernel * kernel) as f64).sqrt();
    let cfg = nn::ConvConfig {
        stride,
        ws_init: TORCH_DEFAULT_WEIGHTS,
        bs_init: nn::Init::Uniform {
            lo: -bound,
            up: bound,
        },
        ..Default::default()
    };
    nn::conv2d(p, in_c, out_c, kernel, cfg)
}

fn mlp(p: &nn::Path<'_>, dims: &[i64], prefix: &str) -> Vec<nn::Linear> {
    dims.windows(2)
        .enumerate()
        .map(|(i, w)| torch_linear(p / format!("{prefix}{i}"), w[0], w[1]))
        .collect()
}

/// The reference's init of its actors' output heads and the critics' scalar: U(±1e-3)
/// weights and bias.
pub fn small_uniform() -> nn::LinearConfig {
    nn::LinearConfig {
        ws_init: nn::Init::Uniform {
            lo: -1e-3,
            up: 1e-3,
        },
        bs_init: Some(nn::Init::Uniform {
            lo: -1e-3,
            up: 1e-3,
        }),
        bias: true,
    }
}

/// What a model needs to know about the data beyond the config: low-dimensional widths.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ObsDims {
    pub robot_obs: i64,
    pub scene_obs: i64,
}

/// Play-LMP: the low level of TACO-RL and, acting with its prior, the LMP baseline.
#[derive(Debug)]
pub struct Lmp {
    pub perceptual: PerceptualEncoder,
    pub goal_encoder: GoalEncoder,
    pub plan_recognition: PlanRecognition,
    pub plan_proposal: PlanProposal,
    pub action_decoder: ActionDecoder,
}

/// LMP losses of one batch.
#[derive(Debug)]
pub struct LmpLosses {
    pub total: Tensor,
    pub kl: Tensor,
    pub action_nll: Tensor,
    pub gripper_ce: Tensor,
}

impl Lmp {
    pub fn new(p: &nn::Path<'_>, cfg: &TrainConfig, dims: &ObsDims) -> Self {
        let (perceptual, goal_encoder) = state_goal_encoders(p, cfg, dims);
        let e = perceptual.emb_dim;
        let m = &cfg.model;
        Self {
            goal_encoder,
            plan_recognition: PlanRecognition::new(
                &(p / "plan_recognition"),
                e,
                cfg.data.max_window as i64,
                m,
            ),
            plan_proposal: PlanProposal::new(
                &(p / "plan_proposal"),
                e + m.goal_dim,
                m.plan_dim,
                m.prior_layers,
                m.prior_hidden,
            ),
            action_decoder: ActionDecoder::new(&(p / "action_decoder"), m.plan_dim + e, m),
            perceptual,
        }
    }

    /// The prior from embeddings of the current and the goal observation.
    pub fn prior(&self, current_emb: &Tensor, goal_emb: &Tensor) -> TanhNormal {
        self.plan_proposal.forward(&Tensor::cat(
            &[
                current_emb.shallow_clone(),
                self.goal_encoder.forward(goal_emb),
            ],
            -1,
        ))
    }

    /// The training objective on a window batch: `obs` `[B, T, ..]`, `actions` `[B, T, 7]`.
    pub fn losses(&self, obs: &Obs, actions: &Tensor, cfg: &TrainConfig, train: bool) -> LmpLosses {
        let emb = self.perceptual.forward(obs);
        let t = emb.size()[1];
        let posterior = self.plan_recognition.forward(&emb, train);
        let prior = self.prior(&emb.select(1, 0), &emb.select(1, t - 1));
        let (kl_balanced, kl) = dist::kl_balanced(&posterior, &prior, cfg.lmp.kl_alpha);
        let (plan, _) = posterior.rsample();
        let out = self
            .action_decoder
            .forward(&plan, &emb.narrow(1, 0, t - 1), None, train);
        let (action_nll, gripper_ce) = self.action_decoder.loss(&out, &actions.narrow(1, 0, t - 1));
        let total =
            kl_balanced * cfg.lmp.kl_beta + &action_nll + &gripper_ce * cfg.lmp.gripper_weight;
        LmpLosses {
            total,
            kl,
            action_nll,
            gripper_ce,
        }
    }
}
