//! A checkpoint loaded for inference: its acting networks ([`taco_trainer::policy::PolicyNet`],
//! built by the trainer's own constructors from the resolved config stored in the checkpoint,
//! so serving can never disagree with training on a layer), the input specification (image
//! sizes, normalisation), and preprocessing.
//!
//! Preprocessing is the training pipeline's, value for value: rgb `x/255·2−1`, depth clamped
//! to `[near, far]` metres and mapped to [−1, 1], state `(x − mean)/std` with stats.json's
//! statistics (a std under 1e−6 counts as 1). Nothing here knows the bus.

use std::path::Path;

use taco_dataset::frames::{self, FrameError, FramePath, Pixels};
use taco_proto::{ActionSpec, CameraSpec, ImageFrame, Observation, PolicyInfo};
use taco_trainer::checkpoint::{ActionSpecMeta, Checkpoint, CheckpointError};
use taco_trainer::config::{Algorithm, ConfigError, ModalityKind, TrainConfig};
use taco_trainer::models::{CONTINUOUS_DIMS, Obs, ObsDims};
use taco_trainer::policy::PolicyNet;
use taco_trainer::rng::Rng;
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

/// Why a checkpoint cannot be served.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("checkpoint {id}: {source}")]
    Algorithm {
        id: String,
        #[source]
        source: taco_trainer::UnknownAlgorithm,
    },
    #[error("checkpoint {id}: config: {source}")]
    Config {
        id: String,
        #[source]
        source: ConfigError,
    },
    #[error("checkpoint {id}: {reason}")]
    Invalid { id: String, reason: String },
}

/// Why an observation does not fit the model (answered as `WrongShape`).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct ShapeError(pub String);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum StateField {
    RobotObs,
    SceneObs,
}

/// One model input, in the config's modality order.
#[derive(Debug, Clone, PartialEq)]
enum Input {
    Rgb {
        camera: String,
        height: u32,
        width: u32,
        /// The training data's frame size (`taco derive --resize`), if it was resized.
        derived: Option<(u32, u32)>,
    },
    Depth {
        camera: String,
        height: u32,
        width: u32,
        derived: Option<(u32, u32)>,
    },
    State {
        field: StateField,
        mean: Vec<f32>,
        std: Vec<f32>,
    },
}

/// A checkpoint ready to act.
pub struct LoadedPolicy {
    pub id: String,
    pub algorithm: Algorithm,
    pub device: Device,
    pub action: ActionSpecMeta,
    inputs: Vec<Input>,
    depth_near_m: f64,
    depth_far_m: f64,
    plan_dim: i64,
    net: PolicyNet,
    // Owns the weights the modules above point into.
    _vs: VarStore,
}

impl std::fmt::Debug for LoadedPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoadedPolicy")
            .field("id", &self.id)
            .field("algorithm", &self.algorithm)
            .field("device", &self.device)
            .finish_non_exhaustive()
    }
}

fn invalid(id: &str, reason: impl Into<String>) -> LoadError {
    LoadError::Invalid {
        id: id.to_owned(),
        reason: reason.into(),
    }
}

impl LoadedPolicy {
    /// Builds the networks of `ckpt`'s config on `device` and loads its weights (strictly:
    /// a missing or misshapen variable is an error).
    pub fn load(ckpt: &Checkpoint, device: Device) -> Result<Self, LoadError> {
        let meta = &ckpt.meta;
        let id = meta.id.clone();
        let algorithm: Algorithm = meta.model.parse().map_err(|source| LoadError::Algorithm {
            id: id.clone(),
            source,
        })?;
        let cfg = TrainConfig::from_json(&meta.config).map_err(|source| LoadError::Config {
            id: id.clone(),
            source,
        })?;
        let spec = meta
            .observation
            .as_ref()
            .ok_or_else(|| invalid(&id, "no observation spec (written before serving existed)"))?;
        let action = meta
            .action
            .clone()
            .ok_or_else(|| invalid(&id, "no action spec"))?;
        let mut inputs = Vec::new();
        let mut dims = ObsDims {
            robot_obs: taco_proto::conventions::ROBOT_OBS_DIM as i64,
            scene_obs: 0,
        };
        for (name, kind) in cfg.modality_kinds() {
            let m = spec
                .modalities
                .iter()
                .find(|m| m.name == name)
                .ok_or_else(|| invalid(&id, format!("observation spec lacks {name}")))?;
            let state = |field| -> Result<Input, LoadError> {
                let dim = usize::try_from(m.dim).unwrap_or(0);
                let mean: Vec<f32> = if m.mean.len() == dim {
                    m.mean.iter().map(|&v| v as f32).collect()
                } else {
                    vec![0.0; dim]
                };
                let std: Vec<f32> = if m.std.len() == dim {
                    m.std
                        .iter()
                        .map(|&v| if v > 1e-6 { v as f32 } else { 1.0 })
                        .collect()
                } else {
                    vec![1.0; dim]
                };
                if dim == 0 {
                    return Err(invalid(&id, format!("{name} has no dimension")));
                }
                Ok(Input::State { field, mean, std })
            };
            inputs.push(match kind {
                ModalityKind::Rgb(c) => Input::Rgb {
                    camera: c.to_owned(),
                    height: m.height,
                    width: m.width,
                    derived: derived_size(ckpt, c),
                },
                ModalityKind::Depth(c) => Input::Depth {
                    camera: c.to_owned(),
                    height: m.height,
                    width: m.width,
                    derived: derived_size(ckpt, c),
                },
                ModalityKind::RobotObs => {
                    dims.robot_obs = m.dim;
                    state(StateField::RobotObs)?
                }
                ModalityKind::SceneObs => {
                    dims.scene_obs = m.dim;
                    state(StateField::SceneObs)?
                }
            });
        }
        let mut vs = VarStore::new(device);
        let net = PolicyNet::new(algorithm, &vs.root(), &cfg, &dims);
        ckpt.load_into(&mut vs)?;
        vs.freeze();
        Ok(Self {
            id,
            algorithm,
            device,
            action,
            inputs,
            depth_near_m: spec.depth_near_m,
            depth_far_m: spec.depth_far_m,
            plan_dim: cfg.model.plan_dim,
            net,
            _vs: vs,
        })
    }

    /// Steps between re-plans (1 for the flat CQL+HER policy).
    pub fn plan_duration_steps(&self) -> u32 {
        if self.net.is_flat() {
            1
        } else {
            self.action.plan_duration_steps.max(1)
        }
    }

    pub fn has_decoder(&self) -> bool {
        !self.net.is_flat()
    }

    pub fn plan_dim(&self) -> i64 {
        self.plan_dim
    }

    /// The camera streams the model reads, at the size it reads them.
    pub fn cameras(&self) -> Vec<CameraSpec> {
        self.inputs
            .iter()
            .filter_map(|i| match i {
                Input::Rgb {
                    camera,
                    height,
                    width,
                    ..
                } => Some(CameraSpec {
                    camera: camera.clone(),
                    encoding: "rgb8".into(),
                    width: *width,
                    height: *height,
                }),
                Input::Depth {
                    camera,
                    height,
                    width,
                    ..
                } => Some(CameraSpec {
                    camera: camera.clone(),
                    encoding: "16UC1".into(),
                    width: *width,
                    height: *height,
                }),
                Input::State { .. } => None,
            })
            .collect()
    }

    fn state_dim(&self, which: StateField) -> usize {
        self.inputs
            .iter()
            .find_map(|i| match i {
                Input::State { field, mean, .. } if *field == which => Some(mean.len()),
                _ => None,
            })
            .unwrap_or(0)
    }

    /// The serving handshake for this checkpoint under `name`.
    pub fn info(&self, name: &str) -> PolicyInfo {
        let frame = match self.action.frame.as_str() {
            "gripper" | "tcp" => "tcp",
            _ => "world",
        };
        PolicyInfo {
            name: name.to_owned(),
            model: self.algorithm.name().to_owned(),
            checkpoint_id: self.id.clone(),
            cameras: self.cameras(),
            robot_obs_dim: self.state_dim(StateField::RobotObs).max(ROBOT_OBS_MIN) as u32,
            scene_obs_dim: self.state_dim(StateField::SceneObs) as u32,
            action: ActionSpec {
                dim: self.action.dim,
                frame: frame.into(),
                pos_scale_m: self.action.pos_scale_m,
                rot_scale_rad: self.action.rot_scale_rad,
            },
            rate_hz: f64::from(self.action.rate_hz),
            plan_duration_steps: self.plan_duration_steps(),
        }
    }

    /// One observation as model inputs (CPU, no batch dimension), or why it does not fit.
    pub fn preprocess(&self, obs: &Observation) -> Result<Obs, ShapeError> {
        self.inputs
            .iter()
            .map(|input| match input {
                Input::Rgb {
                    camera,
                    height,
                    width,
                    derived,
                } => {
                    let img = find_image(obs, camera, false)?;
                    let path = FramePath {
                        derived: *derived,
                        model: (*width, *height),
                    };
                    let pixels = model_bytes(img, false, &path)?;
                    Ok(Tensor::from_slice(&pixels)
                        .view([i64::from(*height), i64::from(*width), 3])
                        .permute([2, 0, 1])
                        .to_kind(Kind::Float)
                        * (2.0 / 255.0)
                        - 1.0)
                }
                Input::Depth {
                    camera,
                    height,
                    width,
                    derived,
                } => {
                    let img = find_image(obs, camera, true)?;
                    let path = FramePath {
                        derived: *derived,
                        model: (*width, *height),
                    };
                    let mm: Vec<i16> = model_bytes(img, true, &path)?
                        .chunks_exact(2)
                        .map(|c| i16::from_le_bytes([c[0], c[1]]))
                        .collect();
                    let (near, far) = (self.depth_near_m, self.depth_far_m);
                    let m = Tensor::from_slice(&mm)
                        .view([1, i64::from(*height), i64::from(*width)])
                        .to_kind(Kind::Float)
                        / 1000.0;
                    Ok((m.clamp(near, far) - near) / ((far - near) / 2.0) - 1.0)
                }
                Input::State { field, mean, std } => {
                    let (name, values) = match field {
                        StateField::RobotObs => ("robot_obs", &obs.robot_obs),
                        StateField::SceneObs => ("scene_obs", &obs.scene_obs),
                    };
                    if values.len() != mean.len() {
                        return Err(ShapeError(format!(
                            "{name} has {} values; the model reads {}",
                            values.len(),
                            mean.len()
                        )));
                    }
                    let v: Vec<f32> = values
                        .iter()
                        .zip(mean.iter().zip(std))
                        .map(|(x, (m, s))| (x - m) / s)
                        .collect();
                    Ok(Tensor::from_slice(&v))
                }
            })
            .collect()
    }

    /// Per-row inputs stacked into a batch on the model's device.
    pub fn stack(&self, rows: &[&Obs]) -> Obs {
        (0..self.inputs.len())
            .map(|m| {
                let parts: Vec<&Tensor> = rows.iter().map(|r| &r[m]).collect();
                Tensor::stack(&parts, 0).to_device(self.device)
            })
            .collect()
    }

    /// New latent plans `[B, P]` (see [`PolicyNet::plan`]).
    pub fn plan(&self, s: &Obs, g: &Obs, eps: &Tensor) -> Tensor {
        self.net.plan(s, g, eps)
    }

    /// A zero RNN state for one session, none for the flat policy.
    pub fn initial_hidden(&self) -> Option<Tensor> {
        self.net.initial_hidden()
    }

    /// Mixture components of the decoder (0 without one).
    pub fn mixtures(&self) -> i64 {
        self.net.mixtures()
    }

    /// One step for a batch (see [`PolicyNet::act`]).
    pub fn act(
        &self,
        s: &Obs,
        goal: Option<&Obs>,
        plan: &Tensor,
        hidden: Option<&Tensor>,
        noise: (&Tensor, &Tensor),
    ) -> (Tensor, Option<Tensor>) {
        self.net.act(s, goal, plan, hidden, noise)
    }
}

impl LoadedPolicy {
    /// One fresh plan toward `goal` and its first action from `obs`, with this policy's noise
    /// drawn from `rng` as a session's is: what a new session's first request returns, for
    /// diagnostics that need no session.
    pub fn first_action(
        &self,
        obs: &Observation,
        goal: &Observation,
        rng: &mut Rng,
    ) -> Result<[f32; 7], ShapeError> {
        let s = self.preprocess(obs)?;
        let g = self
            .preprocess(goal)
            .map_err(|e| ShapeError(format!("goal: {e}")))?;
        let (s, g) = (self.stack(&[&s]), self.stack(&[&g]));
        let p = self.plan_dim();
        let eps = Tensor::from_slice(&draw_normal(rng, p as usize)).view([1, p]);
        let plan = self.plan(&s, &g, &eps);
        let (comp, value) = draw_noise(rng, self.mixtures());
        let comp = Tensor::from_slice(&comp).view([1, 1, CONTINUOUS_DIMS, self.mixtures().max(1)]);
        let value = Tensor::from_slice(&value).view([1, 1, CONTINUOUS_DIMS]);
        let hidden = self.initial_hidden();
        let (a, _) = self.act(&s, Some(&g), &plan, hidden.as_ref(), (&comp, &value));
        let a: Vec<f32> = Vec::try_from(a.view([-1]).to_device(Device::Cpu))
            .map_err(|e| ShapeError(format!("action: {e}")))?;
        a.try_into()
            .map_err(|a: Vec<f32>| ShapeError(format!("the model gave {} action values", a.len())))
    }
}

/// At least the CALVIN robot_obs length is announced even for image-only models, so that a
/// client always sends it (the server ignores it then).
const ROBOT_OBS_MIN: usize = taco_proto::conventions::ROBOT_OBS_DIM;

/// A session's random draws for one step: its own generator, so the action does not depend
/// on who else is in the batch.
pub fn draw_noise(rng: &mut Rng, mixtures: i64) -> (Vec<f32>, Vec<f32>) {
    let n = (CONTINUOUS_DIMS * mixtures.max(1)) as usize;
    let comp = (0..n).map(|_| rng.uniform() as f32).collect();
    let value = (0..CONTINUOUS_DIMS as usize)
        .map(|_| rng.uniform() as f32)
        .collect();
    (comp, value)
}

/// `n` standard-normal draws (Box–Muller).
pub fn draw_normal(rng: &mut Rng, n: usize) -> Vec<f32> {
    (0..n)
        .map(|_| {
            let u1 = rng.uniform().max(1e-12);
            let u2 = rng.uniform();
            ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
        })
        .collect()
}

/// Whether a frame is depth (`16UC1`, or a 16-bit greyscale PNG) or colour (`rgb8`, JPEG, an
/// 8-bit PNG); `None` for anything else. A PNG's kind is read from its IHDR header, since
/// colour and depth streams of one camera share its name.
pub fn is_depth_frame(img: &ImageFrame) -> Option<bool> {
    match img.encoding.as_str() {
        "16UC1" => Some(true),
        "rgb8" | "jpeg" => Some(false),
        "png" => {
            let d = &img.data.0;
            // Signature (8), IHDR length (4) and type (4), width (4), height (4), then bit
            // depth and colour type.
            if d.len() < 26 || &d[12..16] != b"IHDR" {
                return None;
            }
            Some(d[24] == 16 && d[25] == 0)
        }
        _ => None,
    }
}

fn find_image<'a>(
    obs: &'a Observation,
    camera: &str,
    depth: bool,
) -> Result<&'a ImageFrame, ShapeError> {
    obs.images
        .iter()
        .find(|i| i.camera == camera && is_depth_frame(i) == Some(depth))
        .ok_or_else(|| {
            ShapeError(format!(
                "no {} image for camera {camera:?}",
                if depth { "16UC1 depth" } else { "rgb8" }
            ))
        })
}

/// An image frame's pixels as it came (raw, or a JPEG / PNG decoded), before any resizing.
pub fn frame_pixels(img: &ImageFrame, depth: bool) -> Result<Pixels, FrameError> {
    match img.encoding.as_str() {
        "jpeg" | "png" => frames::decode_compressed(&img.encoding, &img.data.0, depth),
        raw => frames::decode_raw(raw, img.width, img.height, 0, &img.data.0),
    }
}

/// The size `taco derive` resized `camera`'s frames to for the checkpoint's dataset.
fn derived_size(ckpt: &Checkpoint, camera: &str) -> Option<(u32, u32)> {
    let wh = ckpt
        .meta
        .dataset
        .as_ref()?
        .derive_params
        .get("resize")?
        .get(camera)?;
    Some((
        u32::try_from(wh.get(0)?.as_u64()?).ok()?,
        u32::try_from(wh.get(1)?.as_u64()?).ok()?,
    ))
}

/// A frame of any size as the model's input, by the training data's own steps
/// (`taco_dataset::frames`).
fn model_bytes(img: &ImageFrame, depth: bool, path: &FramePath) -> Result<Vec<u8>, ShapeError> {
    let pixels = frame_pixels(img, depth)
        .map_err(|e| ShapeError(format!("{} image does not decode: {e}", img.camera)))?;
    path.model_bytes(pixels, depth)
        .map_err(|e| ShapeError(format!("{}: {e}", img.camera)))
}

/// A checkpoint of `algorithm` with `cfg`'s initial (seeded) weights, written to `dir` as the
/// trainer writes one: the serving path's fixture for the benchmark and for tests that need
/// no trained behaviour. Low-dimensional inputs are not normalised; `scene_obs_dim`
/// is the width of `scene_obs` when the config reads it.
pub fn fresh_checkpoint(
    dir: &Path,
    id: &str,
    algorithm: Algorithm,
    cfg: &TrainConfig,
    scene_obs_dim: i64,
) -> Result<Checkpoint, CheckpointError> {
    use taco_trainer::checkpoint::CheckpointMeta;
    use taco_trainer::learner::build_learner;
    use taco_trainer::train::{action_spec, observation_spec_with};
    let dims = ObsDims {
        robot_obs: taco_proto::conventions::ROBOT_OBS_DIM as i64,
        scene_obs: scene_obs_dim,
    };
    tch::manual_seed(cfg.seed as i64);
    let learner = build_learner(algorithm, cfg, &dims, Device::Cpu);
    let dim = |name: &str| match ModalityKind::of(name) {
        Some(ModalityKind::RobotObs) => dims.robot_obs,
        Some(ModalityKind::SceneObs) => dims.scene_obs,
        _ => 0,
    };
    let meta = CheckpointMeta {
        id: id.to_owned(),
        model: algorithm.name().to_owned(),
        step: 0,
        config: cfg.to_json(),
        metrics: serde_json::Value::Null,
        saved_ns: taco_proto::now_ns(),
        dataset: None,
        observation: Some(observation_spec_with(cfg, dim, |_| None)),
        action: Some(action_spec(cfg, 15, &serde_json::Value::Null)),
        init_from: None,
        selection: None,
    };
    Checkpoint::save(dir, learner.var_store(), meta)
}
