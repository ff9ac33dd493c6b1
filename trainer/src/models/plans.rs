//! Latent plans: the transformer plan recognition (the posterior over a window) and the MLP
//! plan proposal (the prior from a state and a goal, later the TACO-RL actor).

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use super::{TORCH_DEFAULT_WEIGHTS, mlp, small_uniform, torch_linear};
use crate::config::ModelConfig;
use crate::dist::TanhNormal;

/// A post-LN transformer encoder layer with a ReLU FFN (PyTorch's defaults).
#[derive(Debug)]
struct EncoderLayer {
    in_proj: nn::Linear,
    out_proj: nn::Linear,
    linear1: nn::Linear,
    linear2: nn::Linear,
    norm1: nn::LayerNorm,
    norm2: nn::LayerNorm,
    heads: i64,
    dropout: f64,
}

impl EncoderLayer {
    fn new(p: &nn::Path<'_>, d: i64, heads: i64, ffn: i64, dropout: f64) -> Self {
        let attn = p / "self_attn";
        let bound = (6.0 / (d + 3 * d) as f64).sqrt();
        let in_proj = nn::linear(
            &attn / "in_proj",
            d,
            3 * d,
            nn::LinearConfig {
                ws_init: nn::Init::Uniform {
                    lo: -bound,
                    up: bound,
                },
                bs_init: Some(nn::Init::Const(0.0)),
                bias: true,
            },
        );
        let out_proj = nn::linear(
            &attn / "out_proj",
            d,
            d,
            // PyTorch's MultiheadAttention: out_proj is an nn.Linear (its default weights),
            // the bias then zeroed.
            nn::LinearConfig {
                ws_init: TORCH_DEFAULT_WEIGHTS,
                bs_init: Some(nn::Init::Const(0.0)),
                bias: true,
            },
        );
        Self {
            in_proj,
            out_proj,
            linear1: torch_linear(p / "linear1", d, ffn),
            linear2: torch_linear(p / "linear2", ffn, d),
            norm1: nn::layer_norm(p / "norm1", vec![d], Default::default()),
            norm2: nn::layer_norm(p / "norm2", vec![d], Default::default()),
            heads,
            dropout,
        }
    }

    fn forward(&self, x: &Tensor, train: bool) -> Tensor {
        let (b, t, d) = x.size3().unwrap_or((1, 1, 1));
        let hd = d / self.heads;
        let qkv = self
            .in_proj
            .forward(x)
            .view([b, t, 3, self.heads, hd])
            .permute([2, 0, 3, 1, 4]);
        let (q, k, v) = (qkv.get(0), qkv.get(1), qkv.get(2));
        let p = if train { self.dropout } else { 0.0 };
        let attn =
            Tensor::scaled_dot_product_attention(&q, &k, &v, None::<Tensor>, p, false, None, false);
        let attn = self
            .out_proj
            .forward(&attn.transpose(1, 2).contiguous().view([b, t, d]));
        let x = self.norm1.forward(&(x + attn.dropout(self.dropout, train)));
        let ff = self
            .linear2
            .forward(&self.linear1.forward(&x).relu().dropout(self.dropout, train));
        self.norm2.forward(&(x + ff.dropout(self.dropout, train)))
    }
}

/// The posterior q(z | τ): learned positions, transformer, Linear, mean over time (padded
/// frames included, as the reference), Gaussian heads (std = softplus + 1e-4).
#[derive(Debug)]
pub struct PlanRecognition {
    pad: i64,
    positions: nn::Embedding,
    layers: Vec<EncoderLayer>,
    fc: nn::Linear,
    mean_fc: nn::Linear,
    std_fc: nn::Linear,
    dropout: f64,
}

impl PlanRecognition {
    pub fn new(p: &nn::Path<'_>, emb_dim: i64, max_window: i64, cfg: &ModelConfig) -> Self {
        let tc = &cfg.transformer;
        let d = (emb_dim + tc.heads - 1) / tc.heads * tc.heads;
        Self {
            pad: d - emb_dim,
            positions: nn::embedding(p / "position_embeddings", max_window, d, Default::default()),
            layers: (0..tc.layers)
                .map(|i| EncoderLayer::new(&(p / "layers" / i), d, tc.heads, tc.ffn, tc.dropout))
                .collect(),
            fc: torch_linear(p / "fc", d, tc.fc_hidden),
            mean_fc: torch_linear(p / "mean_fc", tc.fc_hidden, cfg.plan_dim),
            std_fc: torch_linear(p / "std_fc", tc.fc_hidden, cfg.plan_dim),
            dropout: tc.dropout,
        }
    }

    /// `[B, T, emb]` → q(z | τ).
    pub fn forward(&self, emb: &Tensor, train: bool) -> TanhNormal {
        let (b, t, _) = emb.size3().unwrap_or((1, 1, 1));
        let mut x = if self.pad > 0 {
            Tensor::cat(
                &[
                    emb.shallow_clone(),
                    emb.zeros_like().narrow(2, 0, 1).repeat([1, 1, self.pad]),
                ],
                2,
            )
        } else {
            emb.shallow_clone()
        };
        let pos = Tensor::arange(t, (Kind::Int64, emb.device()));
        x = (x + self
            .positions
            .forward(&pos)
            .unsqueeze(0)
            .expand([b, t, -1], false))
        .dropout(self.dropout, train);
        for layer in &self.layers {
            x = layer.forward(&x, train);
        }
        let x = self
            .fc
            .forward(&x)
            .mean_dim([1i64].as_slice(), false, Kind::Float);
        TanhNormal::new(
            self.mean_fc.forward(&x),
            self.std_fc.forward(&x).softplus() + 1e-4,
        )
    }
}

/// The prior p(z | s, g) and the TACO-RL actor: `layers` × (Linear, SiLU), mean and log-std
/// heads initialised U(±1e-3), mean clamped to ±9 and log-std to [−5, 2].
#[derive(Debug)]
pub struct PlanProposal {
    layers: Vec<nn::Linear>,
    mean: nn::Linear,
    log_std: nn::Linear,
}

impl PlanProposal {
    pub fn new(p: &nn::Path<'_>, input: i64, output: i64, layers: i64, hidden: i64) -> Self {
        let mut dims = vec![input];
        dims.extend(std::iter::repeat_n(hidden, layers as usize));
        Self {
            layers: mlp(p, &dims, "fc"),
            mean: nn::linear(p / "fc_mean", hidden, output, small_uniform()),
            log_std: nn::linear(p / "fc_log_std", hidden, output, small_uniform()),
        }
    }

    pub fn trunk(&self, x: &Tensor) -> Tensor {
        self.layers
            .iter()
            .fold(x.shallow_clone(), |x, l| l.forward(&x).silu())
    }

    pub fn forward(&self, x: &Tensor) -> TanhNormal {
        self.heads(&self.trunk(x))
    }

    /// The Gaussian heads on a trunk output.
    pub fn heads(&self, h: &Tensor) -> TanhNormal {
        TanhNormal::new(
            self.mean.forward(h).clamp(-9.0, 9.0),
            self.log_std.forward(h).clamp(-5.0, 2.0).exp(),
        )
    }
}
