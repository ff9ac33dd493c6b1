//! Training configuration: every hyperparameter of the three algorithms in one resolved,
//! serialisable struct. A run starts from a preset (`paper`, `cpu`, `state`), then a TOML file
//! and `--set key=value` pairs override any field; unknown fields are errors, so a typo never
//! silently trains the default. The resolved config is saved with every checkpoint and is
//! enough to rebuild the networks.
//!
//! Defaults follow the authors' code where it differs from the paper (see
//! `shared/reference/tacorl-reference.md` §0): tanh-squashed plans, Lagrange CQL, target
//! entropy −7, the decoder fine-tuned during TACO-RL.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

mod presets;

/// Which model a run trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Algorithm {
    Lmp,
    Tacorl,
    CqlHer,
}

impl Algorithm {
    pub fn name(self) -> &'static str {
        match self {
            Self::Lmp => "lmp",
            Self::Tacorl => "tacorl",
            Self::CqlHer => "cql_her",
        }
    }
}

/// An algorithm name that is none of taco's.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown algorithm {0:?}: use lmp, tacorl or cql-her")]
pub struct UnknownAlgorithm(pub String);

impl std::str::FromStr for Algorithm {
    type Err = UnknownAlgorithm;
    fn from_str(s: &str) -> Result<Self, UnknownAlgorithm> {
        match s {
            "lmp" => Ok(Self::Lmp),
            "tacorl" => Ok(Self::Tacorl),
            "cql_her" | "cql-her" => Ok(Self::CqlHer),
            _ => Err(UnknownAlgorithm(s.to_owned())),
        }
    }
}

/// The observation modalities a model may use: any camera as `rgb:<camera>` or
/// `depth:<camera>` (its `camera/<camera>/rgb` or `/depth` stream in the derived episodes), and
/// the low-dimensional fields. The underscore names are the first two cameras' older spelling.
pub const MODALITIES: [&str; 8] = [
    "rgb:<camera>",
    "depth:<camera>",
    "rgb_static",
    "rgb_gripper",
    "depth_static",
    "depth_gripper",
    "robot_obs",
    "scene_obs",
];

/// The smallest image side the vision encoder's convolutions (8/4, 4/2, 3/1) leave a
/// feature map of: `crate::models::VisionEncoder::feature_side(36) == 1`.
pub const MIN_IMAGE_SIDE: u32 = 36;

/// Where a modality's data comes from in a derived episode; a camera borrows its name from
/// the modality's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum ModalityKind<'a> {
    /// An rgb8 camera stream (`camera/<name>/rgb`).
    Rgb(&'a str),
    /// A 16UC1 depth stream in millimetres (`camera/<name>/depth`).
    Depth(&'a str),
    RobotObs,
    SceneObs,
}

impl<'a> ModalityKind<'a> {
    pub fn of(name: &'a str) -> Option<Self> {
        if let Some((kind, camera)) = name.split_once(':') {
            if !valid_camera_name(camera) {
                return None;
            }
            return match kind {
                "rgb" => Some(Self::Rgb(camera)),
                "depth" => Some(Self::Depth(camera)),
                _ => None,
            };
        }
        Some(match name {
            "rgb_static" => Self::Rgb("static"),
            "rgb_gripper" => Self::Rgb("gripper"),
            "depth_static" | "depth" => Self::Depth("static"),
            "depth_gripper" => Self::Depth("gripper"),
            "robot_obs" => Self::RobotObs,
            "scene_obs" => Self::SceneObs,
            _ => return None,
        })
    }

    pub fn is_image(self) -> bool {
        matches!(self, Self::Rgb(_) | Self::Depth(_))
    }

    /// Image channels the encoder sees.
    pub fn channels(self) -> i64 {
        match self {
            Self::Rgb(_) => 3,
            _ => 1,
        }
    }
}

/// A camera name is one key level and one path component: letters, digits, `_` and `-`
/// (it names a Zenoh key, a cache file and a variable-store path, where `.` would split it).
pub fn valid_camera_name(camera: &str) -> bool {
    !camera.is_empty()
        && camera.len() <= 64
        && camera
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

/// Size and augmentation of one image modality.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImageConfig {
    pub height: u32,
    pub width: u32,
    /// Random shift: replicate-pad by this many pixels, crop back at a random offset (DrQ-v2).
    pub shift_pad: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    /// Modalities the networks see, in late-fusion order.
    pub modalities: Vec<String>,
    /// Size per image modality; frames are resized to it when the cache is built.
    pub images: BTreeMap<String, ImageConfig>,
    /// `world` (`rel_actions_world`) or `gripper` (`rel_actions_gripper`).
    pub action_frame: String,
    pub min_window: usize,
    pub max_window: usize,
    pub batch_size: usize,
    /// Micro-batches per update (default 1): each update averages the gradients of this
    /// many batches (of `batch_size`, or `cql_her.batch_size` for CQL+HER) before every
    /// optimizer step, so that one device trains with the authors' effective batch. They ran
    /// 8 GPUs × 64 windows (DDP averages the 8 gradients), 512 windows per update: `paper`
    /// needs 8 here for that (CQL+HER: 8 × 32 = 256 transitions); the presets keep 1, and
    /// `cpu` and `state` should, being sized to learn quickly on two cores rather than to
    /// match that batch. Steps count updates, so with 8 a step takes 8× the samples and the
    /// time (and epochs, e.g. `rl.bc_epochs`, pass in 8× fewer steps); all micro-batches of
    /// an update are held on the device at once. [`crate::cql`] says what is averaged in
    /// the CQL updates.
    #[serde(default = "one")]
    pub accumulate_batches: usize,
    /// Fraction of episodes held out for validation (at least one when there are two or more).
    pub val_fraction: f64,
    /// Colour jitter strengths (torchvision's ColorJitter arguments), drawn per frame.
    pub brightness: f64,
    pub contrast: f64,
    pub hue: f64,
    /// Depth clipped to this range (m) and scaled to [−1, 1].
    pub depth_near_m: f64,
    pub depth_far_m: f64,
    /// Batches the background loader keeps ready.
    pub prefetch: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisionConfig {
    /// Output channels of the three convolutions (kernels 8/4/3, strides 4/2/1).
    pub channels: [i64; 3],
    pub hidden: i64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransformerConfig {
    pub layers: i64,
    pub heads: i64,
    pub ffn: i64,
    /// Width of the linear layer before the mean over time.
    pub fc_hidden: i64,
    pub dropout: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DecoderConfig {
    pub rnn_layers: i64,
    pub rnn_hidden: i64,
    pub mixtures: i64,
    /// Discretisation bins per dimension of the logistic mixture.
    pub classes: i64,
    pub log_scale_min: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Embedding per modality (late fusion concatenates them).
    pub emb_dim: i64,
    pub vision: VisionConfig,
    /// Hidden width of the MLP encoding a low-dimensional modality.
    pub state_hidden: i64,
    pub goal_hidden: i64,
    pub goal_dim: i64,
    pub plan_dim: i64,
    pub transformer: TransformerConfig,
    /// Plan proposal / actor MLP.
    pub prior_layers: i64,
    pub prior_hidden: i64,
    pub decoder: DecoderConfig,
    pub critic_layers: i64,
    pub critic_hidden: i64,
    /// Steps a plan is followed before the high-level policy is asked again (the reference's
    /// `plan_duration`: 15 at 15 Hz); recorded in each checkpoint's action spec, which the
    /// policy server and evaluation follow.
    #[serde(default = "default_plan_duration_steps")]
    pub plan_duration_steps: u32,
}

pub(crate) fn default_plan_duration_steps() -> u32 {
    15
}

fn one() -> usize {
    1
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LmpConfig {
    pub steps: u64,
    pub lr: f64,
    pub kl_alpha: f64,
    pub kl_beta: f64,
    pub gripper_weight: f64,
}

/// CQL and relabeling settings shared by TACO-RL and CQL+HER.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RlConfig {
    pub steps: u64,
    pub actor_lr: f64,
    pub critic_lr: f64,
    pub alpha_lr: f64,
    pub decoder_lr: f64,
    pub finetune_decoder: bool,
    pub discount: f64,
    pub tau: f64,
    pub reward_scale: f64,
    pub n_action_samples: i64,
    pub with_lagrange: bool,
    pub lagrange_threshold: f64,
    pub conservative_weight: f64,
    pub temp: f64,
    pub deterministic_backup: bool,
    /// Epochs (passes over the training windows) of behaviour cloning before Q-maximisation.
    pub bc_epochs: f64,
    pub clip_grad: f64,
    pub target_entropy: f64,
    /// p of the geometric goal offset, in window strides.
    pub geometric_p: f64,
    /// Probability of a hard negative goal from the kNN over robot_obs.
    pub knn_prob: f64,
    pub knn_neighbours: usize,
    /// Neighbours within this many frames of the query (same episode) are excluded.
    pub knn_margin: usize,
    /// How the margin and the neighbour count combine (see [`KnnVariant`]). Absent from the
    /// configs saved before it existed, which were trained with `outside_window`.
    #[serde(default = "KnnVariant::legacy")]
    pub knn_variant: KnnVariant,
}

/// Which frames are a frame's hard negatives. Both search only the frames of the query's own
/// split (training or validation) by exact L2 over the raw `robot_obs`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KnnVariant {
    /// The authors' `set_nn_steps_from_step`: the `knn_neighbours` nearest frames (the query
    /// itself among them), then those of its episode within ±`knn_margin` dropped, which on
    /// slow motions often leaves few or none (the sampler then draws a random frame).
    Reference,
    /// The margin's frames excluded first, then the `knn_neighbours` nearest of the rest:
    /// always full lists, at a larger average distance.
    OutsideWindow,
}

impl KnnVariant {
    pub fn name(self) -> &'static str {
        match self {
            Self::Reference => "reference",
            Self::OutsideWindow => "outside_window",
        }
    }

    fn legacy() -> Self {
        Self::OutsideWindow
    }
}

/// What CQL+HER changes from [`RlConfig`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CqlHerConfig {
    pub steps: u64,
    pub batch_size: usize,
    pub discount: f64,
    pub deterministic_backup: bool,
    pub gumbel_tau: f64,
    /// What the critics' gradient does to the gripper head (see [`GripperGradient`]). Absent
    /// from the configs saved before it existed, which were trained with `straight_through`.
    #[serde(default = "GripperGradient::legacy")]
    pub gripper: GripperGradient,
}

/// The CQL+HER actor's 2-way gripper head, sampled with a Gumbel-softmax (τ = `gumbel_tau`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GripperGradient {
    /// The authors' actor: Q sees the argmax of the straight-through sample as ±1, which
    /// carries no gradient, so only the entropy (log-probability) term trains the head; the
    /// head starts U(±1e-3) (weights and bias) like the Gaussian heads.
    Reference,
    /// Q sees the straight-through one-hot, so its gradient reaches the gripper logits too
    /// (a stronger baseline than the authors'); the head starts as PyTorch's `nn.Linear`.
    StraightThrough,
}

impl GripperGradient {
    fn legacy() -> Self {
        Self::StraightThrough
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    pub checkpoint_every: u64,
    pub log_every: u64,
    pub val_every: u64,
    pub val_batches: usize,
    /// Checkpoints kept (the newest); 0 keeps every one.
    pub keep_checkpoints: usize,
}

/// Checkpoint selection by rollouts ([`crate::select`]): every `every_steps` (0 = off) the
/// new checkpoint is rolled out on a fixed single-task goal set from held-out play of operator
/// seed `seed` (`minutes` long, ≤ `per_task` cases per task); the best `keep_best` are kept
/// beside the newest, and the best is served. A judge is built by the caller (`taco train`,
/// `taco experiment`); this crate runs none itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SelectConfig {
    pub every_steps: u64,
    /// Never a training seed, never the evaluation's (1000003).
    pub seed: u64,
    pub minutes: f64,
    pub per_task: usize,
    pub keep_best: usize,
}

impl Default for SelectConfig {
    fn default() -> Self {
        Self {
            every_steps: 0,
            seed: 2_000_003,
            minutes: 20.0,
            per_task: 2,
            keep_best: 3,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub preset: String,
    pub seed: u64,
    pub data: DataConfig,
    pub model: ModelConfig,
    pub lmp: LmpConfig,
    pub rl: RlConfig,
    pub cql_her: CqlHerConfig,
    pub run: RunConfig,
    /// Absent in configs from before selection existed.
    #[serde(default)]
    pub select: SelectConfig,
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("unknown preset {0:?}: use paper, cpu or state")]
    UnknownPreset(String),
    #[error("config override is not valid TOML: {0}")]
    Toml(#[source] toml::de::Error),
    /// The preset did not serialize to TOML to be merged with the overrides.
    #[error("config override is not valid TOML: {0}")]
    TomlSer(#[source] toml::ser::Error),
    #[error("--set {0:?}: expected key=value (e.g. lmp.lr=3e-4)")]
    BadSet(String),
    /// The merged TOML does not fit the config's fields.
    #[error("config does not fit the schema: {0}")]
    Schema(#[source] toml::de::Error),
    /// A stored (JSON) config does not fit the config's fields.
    #[error("config does not fit the schema: {0}")]
    SchemaJson(#[source] serde_json::Error),
    #[error("config is inconsistent: {0}")]
    Invalid(String),
}

impl TrainConfig {
    /// `preset`, then the TOML document `overrides` (any subset of the fields), then each
    /// `key=value` of `sets` (a TOML dotted key and a value in TOML syntax; a bare word is
    /// taken as a string).
    pub fn resolve(
        preset: &str,
        overrides: Option<&str>,
        sets: &[String],
    ) -> Result<Self, ConfigError> {
        let base = Self::preset(preset)?;
        let mut value = toml::Value::try_from(&base).map_err(ConfigError::TomlSer)?;
        if let Some(text) = overrides {
            let patch: toml::Table = toml::from_str(text).map_err(ConfigError::Toml)?;
            merge(&mut value, toml::Value::Table(patch));
        }
        for set in sets {
            let (key, raw) = set
                .split_once('=')
                .ok_or_else(|| ConfigError::BadSet(set.clone()))?;
            // The key is a TOML dotted key (so `data.images."rgb:wrist"` quotes a segment).
            let key = key.trim();
            let patch = toml::from_str::<toml::Table>(&format!("{key} = {raw}"))
                .or_else(|_| {
                    let quoted = toml::Value::String(raw.to_owned());
                    toml::from_str::<toml::Table>(&format!("{key} = {quoted}"))
                })
                .map(toml::Value::Table)
                .map_err(|_| ConfigError::BadSet(set.clone()))?;
            merge(&mut value, patch);
        }
        let mut config: Self = value.try_into().map_err(ConfigError::Schema)?;
        // `depth` is the static camera's depth.
        for m in &mut config.data.modalities {
            if m == "depth" {
                "depth_static".clone_into(m);
            }
        }
        config.validate()?;
        Ok(config)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# unserialisable: {e}\n"))
    }

    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).unwrap_or(serde_json::Value::Null)
    }

    pub fn from_json(value: &serde_json::Value) -> Result<Self, ConfigError> {
        let config: Self =
            serde_json::from_value(value.clone()).map_err(ConfigError::SchemaJson)?;
        config.validate()?;
        Ok(config)
    }

    /// The modalities in fusion order with their kinds.
    pub fn modality_kinds(&self) -> Vec<(String, ModalityKind<'_>)> {
        self.data
            .modalities
            .iter()
            .filter_map(|m| ModalityKind::of(m).map(|k| (m.clone(), k)))
            .collect()
    }

    pub fn image(&self, modality: &str) -> Option<&ImageConfig> {
        self.data.images.get(modality)
    }

    fn validate(&self) -> Result<(), ConfigError> {
        let bad = |s: String| Err(ConfigError::Invalid(s));
        let sel = &self.select;
        if !(sel.minutes.is_finite() && sel.minutes > 0.0) || sel.per_task == 0 {
            return bad("select.minutes must be positive and select.per_task at least 1".into());
        }
        if self.data.modalities.is_empty() {
            return bad("data.modalities is empty".into());
        }
        let mut seen = std::collections::BTreeSet::new();
        let mut streams = std::collections::BTreeSet::new();
        for m in &self.data.modalities {
            let Some(kind) = ModalityKind::of(m) else {
                return bad(format!(
                    "unknown modality {m:?}; known: {}",
                    MODALITIES.join(", ")
                ));
            };
            if !seen.insert(m) {
                return bad(format!("modality {m:?} listed twice"));
            }
            // `rgb_static` and `rgb:static` are one stream; reading it twice is a mistake.
            if !streams.insert(kind) {
                return bad(format!("modality {m:?} reads a stream another one reads"));
            }
            if kind.is_image() {
                match self.data.images.get(m) {
                    None => return bad(format!("data.images has no size for {m:?}")),
                    Some(i) if i.height < MIN_IMAGE_SIDE || i.width < MIN_IMAGE_SIDE => {
                        return bad(format!(
                            "{m}: images must be at least {MIN_IMAGE_SIDE}×{MIN_IMAGE_SIDE} \
                             (the vision encoder's convolutions leave nothing of a smaller one)"
                        ));
                    }
                    Some(i) if i.shift_pad * 2 >= i.height.min(i.width) => {
                        return bad(format!("{m}: shift_pad too large for the image"));
                    }
                    Some(_) => {}
                }
            }
        }
        if !matches!(self.data.action_frame.as_str(), "world" | "gripper") {
            return bad("data.action_frame must be world or gripper".into());
        }
        if self.data.min_window < 2 || self.data.min_window > self.data.max_window {
            return bad("need 2 ≤ data.min_window ≤ data.max_window".into());
        }
        if self.data.batch_size == 0 || self.cql_her.batch_size == 0 {
            return bad("batch sizes must be positive".into());
        }
        if self.data.accumulate_batches == 0 {
            return bad("data.accumulate_batches must be at least 1".into());
        }
        if !(0.0..1.0).contains(&self.data.val_fraction) {
            return bad("data.val_fraction must be in [0, 1)".into());
        }
        if self.data.depth_far_m <= self.data.depth_near_m {
            return bad("data.depth_far_m must exceed depth_near_m".into());
        }
        let m = &self.model;
        let positive = [
            m.emb_dim,
            m.vision.hidden,
            m.state_hidden,
            m.goal_hidden,
            m.goal_dim,
            m.plan_dim,
            m.transformer.layers,
            m.transformer.heads,
            m.transformer.ffn,
            m.transformer.fc_hidden,
            m.prior_layers,
            m.prior_hidden,
            m.decoder.rnn_layers,
            m.decoder.rnn_hidden,
            m.decoder.mixtures,
            m.critic_layers,
            m.critic_hidden,
        ];
        if positive.iter().any(|&v| v <= 0) || m.vision.channels.iter().any(|&c| c <= 0) {
            return bad("every model size must be positive".into());
        }
        if m.plan_duration_steps == 0 {
            return bad("model.plan_duration_steps must be at least 1".into());
        }
        if m.decoder.classes < 2 {
            return bad("model.decoder.classes must be at least 2".into());
        }
        if !(0.0..1.0).contains(&m.transformer.dropout) {
            return bad("model.transformer.dropout must be in [0, 1)".into());
        }
        let rl = &self.rl;
        if !(0.0 < rl.geometric_p && rl.geometric_p <= 1.0 && (0.0..=1.0).contains(&rl.knn_prob)) {
            return bad("rl.geometric_p must be in (0, 1] and rl.knn_prob in [0, 1]".into());
        }
        if !(0.0..=1.0).contains(&rl.tau) || !(0.0..1.0).contains(&rl.discount) {
            return bad("rl.tau must be in [0, 1] and rl.discount in [0, 1)".into());
        }
        if rl.n_action_samples < 1 || rl.knn_neighbours == 0 {
            return bad("rl.n_action_samples and rl.knn_neighbours must be positive".into());
        }
        if self.run.checkpoint_every == 0 || self.run.log_every == 0 || self.run.val_every == 0 {
            return bad("run intervals must be positive".into());
        }
        Ok(())
    }
}

/// Deep-merges `patch` into `base` (tables merge; anything else replaces).
fn merge(base: &mut toml::Value, patch: toml::Value) {
    match (base, patch) {
        (toml::Value::Table(b), toml::Value::Table(p)) => {
            for (k, v) in p {
                match b.get_mut(&k) {
                    Some(existing) => merge(existing, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (b, p) => *b = p,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_smallest_image_is_the_smallest_the_encoder_reads() {
        let side = |s: u32| crate::models::VisionEncoder::feature_side(i64::from(s));
        assert_eq!(side(MIN_IMAGE_SIDE), 1);
        assert_eq!(side(MIN_IMAGE_SIDE - 1), 0);
        let e = TrainConfig::resolve(
            "cpu",
            None,
            &["data.images.rgb_static={height=35, width=64, shift_pad=2}".into()],
        )
        .unwrap_err();
        assert!(e.to_string().contains("at least 36×36"), "{e}");
    }

    #[test]
    fn any_camera_is_a_modality_by_name() {
        assert_eq!(
            ModalityKind::of("rgb:wrist"),
            Some(ModalityKind::Rgb("wrist"))
        );
        assert_eq!(
            ModalityKind::of("depth:front-2"),
            Some(ModalityKind::Depth("front-2"))
        );
        assert_eq!(
            ModalityKind::of("rgb:static"),
            ModalityKind::of("rgb_static")
        );
        for bad in ["rgb:", "rgb:a.b", "rgb:a/b", "ir:wrist", "rgb_wrist"] {
            assert_eq!(ModalityKind::of(bad), None, "{bad}");
        }
        let c = TrainConfig::resolve(
            "cpu",
            None,
            &[
                "data.modalities=[\"rgb:static\", \"rgb:wrist\", \"robot_obs\"]".into(),
                "data.images.\"rgb:wrist\"={height=48, width=48, shift_pad=2}".into(),
                "data.images.\"rgb:static\"={height=64, width=64, shift_pad=4}".into(),
            ],
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let kinds: Vec<_> = c.modality_kinds().into_iter().map(|(_, k)| k).collect();
        assert_eq!(
            kinds,
            [
                ModalityKind::Rgb("static"),
                ModalityKind::Rgb("wrist"),
                ModalityKind::RobotObs
            ]
        );
        // A camera without a size, and one stream under two names, are refused.
        let e = TrainConfig::resolve("cpu", None, &["data.modalities=[\"rgb:left\"]".into()])
            .unwrap_err();
        assert!(e.to_string().contains("no size for \"rgb:left\""), "{e}");
        let e = TrainConfig::resolve(
            "cpu",
            None,
            &[
                "data.modalities=[\"rgb_static\", \"rgb:static\"]".into(),
                "data.images.\"rgb:static\"={height=64, width=64, shift_pad=4}".into(),
            ],
        )
        .unwrap_err();
        assert!(e.to_string().contains("another one reads"), "{e}");
    }

    #[test]
    fn presets_resolve_and_round_trip() {
        for p in ["paper", "cpu", "state"] {
            let c = TrainConfig::resolve(p, None, &[]).unwrap_or_else(|e| panic!("{p}: {e}"));
            assert_eq!(c.preset, p);
            let back = TrainConfig::from_json(&c.to_json()).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(back, c);
            let toml_back =
                TrainConfig::resolve(p, Some(&c.to_toml()), &[]).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(toml_back, c);
        }
    }

    #[test]
    fn overrides_apply_and_typos_fail() {
        let c = TrainConfig::resolve(
            "paper",
            Some("seed = 9\n[lmp]\nlr = 3e-4\n[model.decoder]\nrnn_hidden = 64\n"),
            &[
                "data.batch_size=8".into(),
                "data.modalities=[\"robot_obs\"]".into(),
                "data.action_frame=gripper".into(),
            ],
        )
        .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(c.seed, 9);
        assert_eq!(c.lmp.lr, 3e-4);
        assert_eq!(c.model.decoder.rnn_hidden, 64);
        assert_eq!(c.model.decoder.rnn_layers, 2);
        assert_eq!(c.data.batch_size, 8);
        assert_eq!(c.data.modalities, vec!["robot_obs".to_string()]);
        assert_eq!(c.data.action_frame, "gripper");
        assert!(matches!(
            TrainConfig::resolve("paper", Some("[lmp]\nlearning_rate = 1\n"), &[]),
            Err(ConfigError::Schema(_))
        ));
        assert!(matches!(
            TrainConfig::resolve("paper", None, &["data.modalities=[\"lidar\"]".into()]),
            Err(ConfigError::Invalid(_))
        ));
        assert!(matches!(
            TrainConfig::resolve("huge", None, &[]),
            Err(ConfigError::UnknownPreset(_))
        ));
        assert!(matches!(
            TrainConfig::resolve("paper", None, &["lr".into()]),
            Err(ConfigError::BadSet(_))
        ));
        let depth = TrainConfig::resolve(
            "cpu",
            None,
            &["data.modalities=[\"rgb_static\",\"depth\"]".into()],
        )
        .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(depth.data.modalities, ["rgb_static", "depth_static"]);
    }

    #[test]
    fn the_plan_duration_comes_from_the_config() {
        let c = TrainConfig::resolve("state", None, &[]).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(c.model.plan_duration_steps, 15, "the reference's");
        let c = TrainConfig::resolve("state", None, &["model.plan_duration_steps=7".into()])
            .unwrap_or_else(|e| panic!("{e}"));
        let spec = crate::train::action_spec(&c, 15, &serde_json::Value::Null);
        assert_eq!(spec.plan_duration_steps, 7);
        assert!(matches!(
            TrainConfig::resolve("state", None, &["model.plan_duration_steps=0".into()]),
            Err(ConfigError::Invalid(_))
        ));
    }

    #[test]
    fn review_options_default_to_the_reference_and_old_configs_read_as_trained() {
        let c = TrainConfig::resolve("paper", None, &[]).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(c.rl.knn_variant, KnnVariant::Reference);
        assert_eq!(c.cql_her.gripper, GripperGradient::Reference);
        assert_eq!(c.data.accumulate_batches, 1);
        let c = TrainConfig::resolve(
            "cpu",
            None,
            &[
                "rl.knn_variant=outside_window".into(),
                "cql_her.gripper=straight_through".into(),
                "data.accumulate_batches=8".into(),
            ],
        )
        .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(c.rl.knn_variant, KnnVariant::OutsideWindow);
        assert_eq!(c.cql_her.gripper, GripperGradient::StraightThrough);
        assert_eq!(c.data.accumulate_batches, 8);
        // A checkpoint's config from before these keys: what it was trained with.
        let mut old = c.to_json();
        for (section, key) in [
            ("rl", "knn_variant"),
            ("cql_her", "gripper"),
            ("data", "accumulate_batches"),
        ] {
            old[section].as_object_mut().map(|o| o.remove(key));
        }
        let back = TrainConfig::from_json(&old).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(back.rl.knn_variant, KnnVariant::OutsideWindow);
        assert_eq!(back.cql_her.gripper, GripperGradient::StraightThrough);
        assert_eq!(back.data.accumulate_batches, 1);
        for bad in ["data.accumulate_batches=0", "rl.knn_variant=faiss"] {
            assert!(
                TrainConfig::resolve("cpu", None, &[bad.into()]).is_err(),
                "{bad}"
            );
        }
    }
}
