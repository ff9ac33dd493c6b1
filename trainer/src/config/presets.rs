//! The presets every run starts from: `paper` (the authors' sizes), `cpu` (the same structure
//! at a size that learns on two CPU cores), `state` (low-dimensional observations).

use std::collections::BTreeMap;

use super::{
    ConfigError, CqlHerConfig, DataConfig, DecoderConfig, GripperGradient, ImageConfig, KnnVariant,
    LmpConfig, ModelConfig, RlConfig, RunConfig, SelectConfig, TrainConfig, TransformerConfig,
    VisionConfig, default_plan_duration_steps,
};
fn image(side: u32, shift_pad: u32) -> ImageConfig {
    ImageConfig {
        height: side,
        width: side,
        shift_pad,
    }
}

impl TrainConfig {
    /// The paper's sizes (Appendix, and the authors' CALVIN configs). Their batch of 64 is
    /// per GPU on 8 GPUs: `--set data.accumulate_batches=8` trains with their 512 windows
    /// (CQL+HER: 256 transitions) per update on one device, at 8× the cost per step.
    pub fn paper() -> Self {
        Self {
            preset: "paper".into(),
            seed: 0,
            data: DataConfig {
                modalities: vec!["rgb_static".into()],
                images: BTreeMap::from([
                    ("rgb_static".into(), image(128, 6)),
                    ("rgb_gripper".into(), image(84, 4)),
                    ("depth_static".into(), image(128, 6)),
                    ("depth_gripper".into(), image(84, 4)),
                ]),
                action_frame: "world".into(),
                min_window: 8,
                max_window: 16,
                batch_size: 64,
                // 1, not the authors' 8 (see `DataConfig::accumulate_batches`): a step costs
                // one batch unless asked.
                accumulate_batches: 1,
                val_fraction: 0.2,
                brightness: 0.1,
                contrast: 0.1,
                hue: 0.02,
                depth_near_m: 0.0,
                depth_far_m: 2.0,
                prefetch: 4,
            },
            model: ModelConfig {
                emb_dim: 32,
                vision: VisionConfig {
                    channels: [32, 64, 64],
                    hidden: 256,
                },
                state_hidden: 256,
                goal_hidden: 256,
                goal_dim: 32,
                plan_dim: 16,
                transformer: TransformerConfig {
                    layers: 2,
                    heads: 8,
                    ffn: 2048,
                    fc_hidden: 4096,
                    dropout: 0.1,
                },
                prior_layers: 3,
                prior_hidden: 256,
                decoder: DecoderConfig {
                    rnn_layers: 2,
                    rnn_hidden: 2048,
                    mixtures: 10,
                    classes: 10,
                    log_scale_min: -5.0,
                },
                critic_layers: 3,
                critic_hidden: 256,
                plan_duration_steps: default_plan_duration_steps(),
            },
            lmp: LmpConfig {
                steps: 100_000,
                lr: 1e-4,
                kl_alpha: 0.8,
                kl_beta: 1e-3,
                gripper_weight: 1.0,
            },
            rl: RlConfig {
                steps: 100_000,
                actor_lr: 1e-4,
                critic_lr: 3e-4,
                alpha_lr: 1e-4,
                decoder_lr: 3e-4,
                finetune_decoder: true,
                discount: 0.95,
                tau: 0.005,
                reward_scale: 10.0,
                n_action_samples: 4,
                with_lagrange: true,
                lagrange_threshold: 5.0,
                conservative_weight: 1.0,
                temp: 1.0,
                deterministic_backup: true,
                bc_epochs: 5.0,
                clip_grad: 1.0,
                target_entropy: -7.0,
                geometric_p: 0.3,
                knn_prob: 0.1,
                knn_neighbours: 32,
                knn_margin: 15,
                knn_variant: KnnVariant::Reference,
            },
            cql_her: CqlHerConfig {
                steps: 100_000,
                batch_size: 32,
                discount: 0.99,
                deterministic_backup: false,
                gumbel_tau: 0.5,
                gripper: GripperGradient::Reference,
            },
            run: RunConfig {
                checkpoint_every: 5000,
                log_every: 50,
                val_every: 1000,
                val_batches: 8,
                keep_checkpoints: 5,
            },
            select: SelectConfig::default(),
        }
    }

    /// The paper's structure at a size that learns on two CPU cores: 64² static camera,
    /// narrower transformer FFN and RNN, batch 32.
    pub fn cpu() -> Self {
        let mut c = Self::paper();
        c.preset = "cpu".into();
        c.data.images.insert("rgb_static".into(), image(64, 3));
        c.data.images.insert("rgb_gripper".into(), image(48, 2));
        c.data.images.insert("depth_static".into(), image(64, 3));
        c.data.images.insert("depth_gripper".into(), image(48, 2));
        c.data.batch_size = 32;
        c.model.vision = VisionConfig {
            channels: [16, 32, 32],
            hidden: 128,
        };
        c.model.transformer.ffn = 256;
        c.model.transformer.fc_hidden = 256;
        c.model.decoder.rnn_hidden = 256;
        c.lmp.steps = 3000;
        c.lmp.lr = 3e-4;
        c.rl.steps = 2000;
        c.rl.bc_epochs = 1.0;
        c.cql_her.steps = 2000;
        c.run.checkpoint_every = 500;
        c.run.log_every = 25;
        c.run.val_every = 250;
        c.run.val_batches = 4;
        c
    }

    /// Low-dimensional observations (robot_obs + scene_obs): fast CPU experiments.
    pub fn state() -> Self {
        let mut c = Self::cpu();
        c.preset = "state".into();
        c.data.modalities = vec!["robot_obs".into(), "scene_obs".into()];
        c.data.batch_size = 64;
        c.model.state_hidden = 128;
        c.lmp.steps = 2000;
        c.lmp.lr = 1e-3;
        c.rl.steps = 2000;
        c
    }

    pub fn preset(name: &str) -> Result<Self, ConfigError> {
        match name {
            "paper" => Ok(Self::paper()),
            "cpu" => Ok(Self::cpu()),
            "state" => Ok(Self::state()),
            _ => Err(ConfigError::UnknownPreset(name.to_owned())),
        }
    }
}
