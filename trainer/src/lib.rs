//! TACO-RL, Play-LMP and CQL+HER training on libtorch: data pipeline, models, checkpoints.
//!
//! This crate is one of the two that link libtorch (the other is the policy server, which
//! reuses the models and checkpoints defined here).
//!
//! - [`config`]: presets and overrides; the resolved config rebuilds any network.
//! - [`cache`], [`sampler`], [`augment`], [`loader`]: derived datasets → a memory-mapped cache
//!   → windows, goals and transitions → augmented batches from a prefetching thread.
//! - [`dist`], [`models`], [`optim`]: the probability pieces, the networks, Adam with state.
//! - [`learner`]: the algorithm seam (the learner trait, metrics, building one);
//!   [`lmp`], [`tacorl`], [`cql_her`]: each algorithm's learner and inference networks,
//!   [`policy`]: a checkpoint's networks for acting.
//! - [`train`]: the loop (resume, validation, metrics, checkpoints); [`checkpoint`] the format.

pub mod augment;
pub mod cache;
pub mod checkpoint;
pub mod config;
pub mod cql;
pub mod cql_her;
pub mod device;
pub mod dist;
pub mod knn;
pub mod learner;
pub mod lmp;
pub mod loader;
pub mod models;
pub mod node;
pub mod optim;
pub mod policy;
pub mod rng;
pub mod sampler;
pub mod select;
pub mod smoke;
pub mod tacorl;
pub mod train;

pub use checkpoint::{Checkpoint, CheckpointError, CheckpointMeta};
pub use config::{Algorithm, TrainConfig, UnknownAlgorithm};
pub use device::{DeviceError, DevicePreference, UnknownDevice, select_device};
/// The device type of [`select_device`], for callers that do not link `tch` themselves.
pub use tch::Device;
