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

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use crate::config::{ModalityKind, ModelConfig, TrainConfig};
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

/// Output side of a valid (unpadded) convolution.
fn conv_out(side: i64, kernel: i64, stride: i64) -> i64 {
    (side - kernel) / stride + 1
}

const KERNELS: [i64; 3] = [8, 4, 3];
const STRIDES: [i64; 3] = [4, 2, 1];

/// Play-LMP's image encoder: conv 8/4 → 4/2 → 3/1 (ReLU), spatial soft-argmax with a learned
/// temperature (pixel-index coordinates, interleaved x, y), Linear → ReLU → Linear.
#[derive(Debug)]
pub struct VisionEncoder {
    convs: Vec<nn::Conv2D>,
    temperature: Tensor,
    /// `[2, h·w]`: column then row index of every feature-map cell.
    grid: Tensor,
    fc1: nn::Linear,
    fc2: nn::Linear,
}

impl VisionEncoder {
    pub fn new(
        p: &nn::Path<'_>,
        in_channels: i64,
        height: i64,
        width: i64,
        cfg: &ModelConfig,
    ) -> Self {
        let mut channels = in_channels;
        let (mut h, mut w) = (height, width);
        let mut convs = Vec::new();
        for (i, out) in cfg.vision.channels.iter().enumerate() {
            convs.push(torch_conv2d(
                p / format!("conv{}", i + 1),
                channels,
                *out,
                KERNELS[i],
                STRIDES[i],
            ));
            channels = *out;
            h = conv_out(h, KERNELS[i], STRIDES[i]);
            w = conv_out(w, KERNELS[i], STRIDES[i]);
        }
        let temperature = p.var("softmax_temperature", &[1], nn::Init::Const(1.0));
        let device = p.device();
        let cols = Tensor::arange(w, (Kind::Float, device)).repeat([h]);
        let rows = Tensor::arange(h, (Kind::Float, device)).repeat_interleave_self_int(w, 0, None);
        let grid = Tensor::stack(&[cols, rows], 0);
        let fc1 = torch_linear(p / "fc1", 2 * channels, cfg.vision.hidden);
        let fc2 = torch_linear(p / "fc2", cfg.vision.hidden, cfg.emb_dim);
        Self {
            convs,
            temperature,
            grid,
            fc1,
            fc2,
        }
    }

    /// Feature-map side after the convolutions, for an input side.
    pub fn feature_side(side: i64) -> i64 {
        (0..3).fold(side, |s, i| conv_out(s, KERNELS[i], STRIDES[i]))
    }

    /// `[N, C, H, W]` → `[N, emb]`.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let mut x = x.shallow_clone();
        for conv in &self.convs {
            x = conv.forward(&x).relu();
        }
        let (n, c) = (x.size()[0], x.size()[1]);
        let attention = (x.view([n, c, -1]) / &self.temperature).softmax(-1, Kind::Float);
        // [N, C, hw] × [hw, 2] → [N, C, 2]: expected (x, y) per channel, interleaved.
        let keypoints = attention.matmul(&self.grid.tr()).view([n, 2 * c]);
        self.fc2.forward(&self.fc1.forward(&keypoints).relu())
    }
}

/// Linear → ReLU → Linear for a low-dimensional modality.
#[derive(Debug)]
pub struct StateEncoder {
    fc1: nn::Linear,
    fc2: nn::Linear,
}

impl StateEncoder {
    pub fn new(p: &nn::Path<'_>, dim: i64, cfg: &ModelConfig) -> Self {
        Self {
            fc1: torch_linear(p / "fc1", dim, cfg.state_hidden),
            fc2: torch_linear(p / "fc2", cfg.state_hidden, cfg.emb_dim),
        }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.fc2.forward(&self.fc1.forward(x).relu())
    }
}

#[derive(Debug)]
enum ModalityEncoder {
    Vision(VisionEncoder),
    State(StateEncoder),
}

/// Late fusion: one encoder per modality, embeddings concatenated.
#[derive(Debug)]
pub struct PerceptualEncoder {
    encoders: Vec<ModalityEncoder>,
    pub emb_dim: i64,
}

/// What a model needs to know about the data beyond the config: low-dimensional widths.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ObsDims {
    pub robot_obs: i64,
    pub scene_obs: i64,
}

impl PerceptualEncoder {
    pub fn new(p: &nn::Path<'_>, cfg: &TrainConfig, dims: &ObsDims) -> Self {
        let mut encoders = Vec::new();
        for (name, kind) in cfg.modality_kinds() {
            let q = p / name.as_str();
            encoders.push(match kind {
                ModalityKind::Rgb(_) | ModalityKind::Depth(_) => {
                    let img = cfg
                        .image(&name)
                        .map_or((128, 128), |i| (i64::from(i.height), i64::from(i.width)));
                    ModalityEncoder::Vision(VisionEncoder::new(
                        &q,
                        kind.channels(),
                        img.0,
                        img.1,
                        &cfg.model,
                    ))
                }
                ModalityKind::RobotObs => {
                    ModalityEncoder::State(StateEncoder::new(&q, dims.robot_obs, &cfg.model))
                }
                ModalityKind::SceneObs => {
                    ModalityEncoder::State(StateEncoder::new(&q, dims.scene_obs, &cfg.model))
                }
            });
        }
        let emb_dim = cfg.model.emb_dim * encoders.len() as i64;
        Self { encoders, emb_dim }
    }

    /// Parts with any leading dims `L` → `[L.., emb_dim]`.
    pub fn forward(&self, obs: &Obs) -> Tensor {
        let parts: Vec<Tensor> = self
            .encoders
            .iter()
            .zip(obs)
            .map(|(enc, x)| match enc {
                ModalityEncoder::Vision(v) => {
                    let size = x.size();
                    let lead = &size[..size.len() - 3];
                    let flat = x.view([
                        -1,
                        size[size.len() - 3],
                        size[size.len() - 2],
                        size[size.len() - 1],
                    ]);
                    let e = v.forward(&flat);
                    e.view([lead, &[-1]].concat().as_slice())
                }
                ModalityEncoder::State(s) => s.forward(x),
            })
            .collect();
        Tensor::cat(&parts, -1)
    }
}

/// MLP emb → hidden → hidden → goal_dim (ReLU).
#[derive(Debug)]
pub struct GoalEncoder {
    layers: Vec<nn::Linear>,
}

impl GoalEncoder {
    pub fn new(p: &nn::Path<'_>, emb_dim: i64, cfg: &ModelConfig) -> Self {
        Self {
            layers: mlp(
                p,
                &[emb_dim, cfg.goal_hidden, cfg.goal_hidden, cfg.goal_dim],
                "fc",
            ),
        }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        let n = self.layers.len();
        self.layers
            .iter()
            .enumerate()
            .fold(x.shallow_clone(), |x, (i, l)| {
                let y = l.forward(&x);
                if i + 1 < n { y.relu() } else { y }
            })
    }
}

/// The observation encoder and goal encoder every network conditions on, under
/// `<p>/perceptual` and `<p>/goal_encoder`.
pub fn state_goal_encoders(
    p: &nn::Path<'_>,
    cfg: &TrainConfig,
    dims: &ObsDims,
) -> (PerceptualEncoder, GoalEncoder) {
    let perceptual = PerceptualEncoder::new(&(p / "perceptual"), cfg, dims);
    let goal_encoder = GoalEncoder::new(&(p / "goal_encoder"), perceptual.emb_dim, &cfg.model);
    (perceptual, goal_encoder)
}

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

/// Q(s, g, a): `layers` × (Linear, SiLU) then a scalar head initialised U(±1e-3).
#[derive(Debug)]
pub struct CriticMlp {
    layers: Vec<nn::Linear>,
    out: nn::Linear,
}

impl CriticMlp {
    pub fn new(p: &nn::Path<'_>, input: i64, layers: i64, hidden: i64) -> Self {
        let mut dims = vec![input];
        dims.extend(std::iter::repeat_n(hidden, layers as usize));
        Self {
            layers: mlp(p, &dims, "fc"),
            out: nn::linear(p / "out", hidden, 1, small_uniform()),
        }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        let h = self
            .layers
            .iter()
            .fold(x.shallow_clone(), |x, l| l.forward(&x).silu());
        self.out.forward(&h).squeeze_dim(-1)
    }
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
