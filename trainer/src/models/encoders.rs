//! Observation encoders: the Play-LMP vision encoder (3 convolutions, spatial soft-argmax,
//! MLP), the state MLP, one per modality fused by concatenation, and the goal encoder.

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use super::{Obs, ObsDims, mlp, torch_conv2d, torch_linear};
use crate::config::{ModalityKind, ModelConfig, TrainConfig};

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
