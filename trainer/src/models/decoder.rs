//! The ReLU-RNN action decoder with a discretised logistic mixture over the six continuous
//! dimensions and a binary gripper head.

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use super::torch_linear;
use crate::config::ModelConfig;
use crate::dist::{self};

/// The low-level policy π(a | s, z): a ReLU RNN over [plan, embedding] per step and, per
/// continuous dimension, a logistic mixture; the gripper is a 2-way classifier.
#[derive(Debug)]
pub struct ActionDecoder {
    rnn: Vec<Tensor>,
    layers: i64,
    hidden: i64,
    mean_fc: nn::Linear,
    log_scale_fc: nn::Linear,
    prob_fc: nn::Linear,
    gripper_fc: nn::Linear,
    mixtures: i64,
    classes: i64,
    log_scale_min: f64,
}

/// Continuous action dimensions (the 7th is the gripper).
pub const CONTINUOUS_DIMS: i64 = 6;

/// Decoder outputs for `[B, T]` steps.
#[derive(Debug)]
pub struct DecoderOut {
    pub means: Tensor,
    pub log_scales: Tensor,
    pub logits: Tensor,
    pub gripper_logits: Tensor,
    pub hidden: Tensor,
}

impl ActionDecoder {
    pub fn new(p: &nn::Path<'_>, input: i64, cfg: &ModelConfig) -> Self {
        let d = &cfg.decoder;
        let k = 1.0 / (d.rnn_hidden as f64).sqrt();
        let init = nn::Init::Uniform { lo: -k, up: k };
        let q = p / "rnn";
        let mut rnn = Vec::new();
        for l in 0..d.rnn_layers {
            let in_l = if l == 0 { input } else { d.rnn_hidden };
            rnn.push(q.var(&format!("weight_ih_l{l}"), &[d.rnn_hidden, in_l], init));
            rnn.push(q.var(
                &format!("weight_hh_l{l}"),
                &[d.rnn_hidden, d.rnn_hidden],
                init,
            ));
            rnn.push(q.var(&format!("bias_ih_l{l}"), &[d.rnn_hidden], init));
            rnn.push(q.var(&format!("bias_hh_l{l}"), &[d.rnn_hidden], init));
        }
        let heads = CONTINUOUS_DIMS * d.mixtures;
        Self {
            rnn,
            layers: d.rnn_layers,
            hidden: d.rnn_hidden,
            mean_fc: torch_linear(p / "mean_fc", d.rnn_hidden, heads),
            log_scale_fc: torch_linear(p / "log_scale_fc", d.rnn_hidden, heads),
            prob_fc: torch_linear(p / "prob_fc", d.rnn_hidden, heads),
            gripper_fc: torch_linear(p / "gripper_fc", d.rnn_hidden, 2),
            mixtures: d.mixtures,
            classes: d.classes,
            log_scale_min: d.log_scale_min,
        }
    }

    /// A zero hidden state for `batch` sequences.
    pub fn initial_hidden(&self, batch: i64, device: tch::Device) -> Tensor {
        Tensor::zeros([self.layers, batch, self.hidden], (Kind::Float, device))
    }

    /// `plan` `[B, P]` held over `emb` `[B, T, E]`.
    pub fn forward(
        &self,
        plan: &Tensor,
        emb: &Tensor,
        hidden: Option<&Tensor>,
        train: bool,
    ) -> DecoderOut {
        let (b, t, _) = emb.size3().unwrap_or((1, 1, 1));
        let input = Tensor::cat(
            &[
                plan.unsqueeze(1).expand([b, t, -1], false),
                emb.shallow_clone(),
            ],
            2,
        );
        let h0 = hidden.map_or_else(
            || self.initial_hidden(b, emb.device()),
            Tensor::shallow_clone,
        );
        let (out, hidden) =
            input.rnn_relu(&h0, &self.rnn, true, self.layers, 0.0, train, false, true);
        let shape = [b, t, CONTINUOUS_DIMS, self.mixtures];
        DecoderOut {
            means: self.mean_fc.forward(&out).view(shape),
            log_scales: self.log_scale_fc.forward(&out).view(shape),
            logits: self.prob_fc.forward(&out).view(shape),
            gripper_logits: self.gripper_fc.forward(&out),
            hidden,
        }
    }

    /// (logistic NLL, gripper cross-entropy) of `actions` `[B, T, 7]` (gripper −1 closed, +1
    /// open) under `out`.
    pub fn loss(&self, out: &DecoderOut, actions: &Tensor) -> (Tensor, Tensor) {
        let continuous = actions.narrow(-1, 0, CONTINUOUS_DIMS);
        let nll = dist::logistic_mixture_nll(
            &continuous,
            &out.means,
            &out.log_scales,
            &out.logits,
            self.classes,
            self.log_scale_min,
            (-1.0, 1.0),
        );
        let target = actions
            .select(-1, CONTINUOUS_DIMS)
            .gt(0.0)
            .to_kind(Kind::Int64)
            .view([-1]);
        let ce = out
            .gripper_logits
            .view([-1, 2])
            .cross_entropy_for_logits(&target);
        (nll, ce)
    }

    /// Samples `[B, T, 7]` actions (gripper ±1 by the larger logit).
    pub fn sample(&self, out: &DecoderOut) -> Tensor {
        let continuous = dist::logistic_mixture_sample(
            &out.means,
            &out.log_scales,
            &out.logits,
            self.log_scale_min,
        );
        self.with_gripper(out, continuous)
    }

    /// [`ActionDecoder::sample`] with its uniform draws given (see
    /// [`dist::logistic_mixture_sample_from`]): `u_component` `[B, T, 6, K]`, `u_value`
    /// `[B, T, 6]`.
    pub fn sample_from(&self, out: &DecoderOut, u_component: &Tensor, u_value: &Tensor) -> Tensor {
        let continuous = dist::logistic_mixture_sample_from(
            &out.means,
            &out.log_scales,
            &out.logits,
            self.log_scale_min,
            u_component,
            u_value,
        );
        self.with_gripper(out, continuous)
    }

    /// Mixture components per continuous dimension.
    pub fn mixtures(&self) -> i64 {
        self.mixtures
    }

    fn with_gripper(&self, out: &DecoderOut, continuous: Tensor) -> Tensor {
        let gripper = out.gripper_logits.argmax(-1, true).to_kind(Kind::Float) * 2.0 - 1.0;
        Tensor::cat(&[continuous, gripper], -1)
    }
}
