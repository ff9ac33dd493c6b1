//! TACO-RL, Play-LMP and CQL+HER training on libtorch: data pipeline, models, checkpoints.
//!
//! This crate is one of the two that link libtorch (the other is the policy server, which
//! reuses the models and checkpoints defined here). What exists so far: device selection, the
//! checkpoint format (safetensors weights + a JSON sidecar with the resolved config) and the
//! libtorch setup check ([`smoke`]). The data pipeline, the models and the training loops come
//! with issue 6.

pub mod checkpoint;
pub mod device;
pub mod smoke;

pub use checkpoint::{Checkpoint, CheckpointError, CheckpointMeta};
pub use device::{DevicePreference, select_device};
