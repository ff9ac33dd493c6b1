//! The evaluation harness: goal sets from held-out play and the seed paper's protocols, scored
//! by the task oracle (tacorl-reference.md §1.6). The simulator is the world; this crate is a
//! client of it and of the policy server.
//!
//! - [`play`]: held-out play — a complete scene state per policy step (15 Hz), the oracle's
//!   facts and the commands of every 30 Hz tick; it can play on.
//! - [`goals`]: goal sets like the reference's `start_end_tasks`, one case per instance of
//!   play, playing on until the requested counts are met or a cap says what is short.
//! - [`rollout`]: restore, observe, act, check — the protocols' rules; [`batch`]: rollouts in
//!   lock step as requests and replies, for any transport (the bus, or an engine in process).
//! - [`score`](mod@score): the paper's tables and JSON.
//! - [`node`]: `taco eval`, which drives rollouts with policies served over Zenoh (the only
//!   module that knows the bus).

pub mod batch;
pub mod goals;
pub mod node;
pub mod play;
pub mod rollout;
pub mod score;

pub use batch::RolloutBatch;
pub use goals::{
    GoalCase, GoalSearch, GoalSetConfig, GoalSets, Protocol, Shortfall, goal_sets, play_goal_sets,
};
pub use play::{PlayLog, PlayRecorder, SIM_RATE_HZ, record_play};
pub use rollout::{InputSpec, Rollout, RolloutResult, goal_observation, observe};
pub use score::{ProtocolScore, markdown, score, score_json};
pub use taco_sim::scene::RestoreError;
