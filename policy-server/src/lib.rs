//! Serves taco checkpoints to robots over Zenoh, closed loop or request/reply.
//!
//! - [`model`]: a checkpoint rebuilt from its stored config and loaded for inference; the
//!   training pipeline's preprocessing; how LMP, TACO-RL and CQL+HER act.
//! - [`engine`]: sessions (goal, latent plan, RNN state, per-session noise) and one batched
//!   forward pass over every waiting request.
//! - [`handle`]: the inference thread that owns the engine, off the async runtime, and
//!   checkpoint swaps ordered behind the queued requests.
//! - [`control`]: relative actions → absolute targets through teleop's safety filter.
//! - [`goals`]: closed-loop goals (a sim state, a recorded frame, an observation) as inputs.
//! - [`select`]: checkpoints judged by rollouts in process (a fixed held-out single-task goal
//!   set through the same engine), for the trainer's checkpoint selection.
//! - [`openpi`]: the openpi-compatible WebSocket endpoint (`--websocket`): msgpack-NumPy
//!   observation dicts in, action dicts out, through the same inference thread.
//! - [`node`]: `taco serve` on the bus — info/act queryables, status, liveliness, checkpoint
//!   following, closed loops (the only module that knows the bus).

pub mod control;
pub mod engine;
pub mod goals;
pub mod handle;
pub mod model;
pub mod node;
pub mod openpi;
pub mod select;

pub use engine::{ActError, Engine, Pending};
pub use handle::EngineHandle;
pub use model::{LoadError, LoadedPolicy};
pub use node::{ServeArgs, ServeError, ServeReport};
