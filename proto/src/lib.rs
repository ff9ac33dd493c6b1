//! Wire messages, schemas, encodings and key expressions of taco: pure data, no transport.
//!
//! `proto` owns the contract between taco's processes and with the outside world (VR bridges,
//! Python clients, Foxglove, MCAP readers). It knows nothing of Zenoh: the bus crate carries
//! what this crate encodes. Everything here is deterministic and never panics on input.
//!
//! - [`wire`]: the [`WireMessage`] trait, the single encode/decode path and the formats;
//! - [`keys`]: key-expression builders and id validation;
//! - message modules, by who produces them: [`teleop`], [`robot`], [`camera`], [`scene`],
//!   [`collector`], [`policy`];
//! - [`conventions`]: the Euler convention and the `robot_obs` layout;
//! - [`any`]: decoding by encoding string when the type is not known in advance;
//! - [`examples`]: a valid instance of every message, for tests, benchmarks and docs.

pub mod any;
pub mod camera;
pub mod collector;
pub mod conventions;
mod error;
pub mod examples;
pub mod keys;
#[cfg(feature = "nalgebra")]
pub mod na;
pub mod policy;
pub mod robot;
pub mod scene;
pub mod teleop;
pub mod validate;
pub mod wire;

pub use any::{AnyMessage, all_schemas, decode_any};
pub use camera::{CameraCalibration, CompressedImage, FrameTransform, RawImage, Timestamp};
pub use collector::{
    CatalogEntry, CollectorStatus, DatasetCatalog, EpisodeEvent, EpisodeEventKind, EpisodeSummary,
};
pub use error::{DecodeError, EncodeError, Invalid, KeyError};
pub use keys::{Keys, validate_id};
pub use policy::{
    ActReply, ActRequest, ActionSpec, Blob, CameraSpec, CheckpointAnnouncement, ErrorCode,
    ErrorReply, Goal, ImageFrame, Observation, PolicyCommand, PolicyControl, PolicyInfo,
    ServerTiming,
};
pub use robot::{ARM_JOINTS, CommandSource, EeCommand, Pose, RobotState};
pub use scene::{JointState, LightState, ObjectState, SceneState};
pub use teleop::{
    SafetyCounters, TeleopEvent, TeleopEventKind, TeleopState, TeleopStatus, VrControllerState,
};
pub use wire::{Format, Qos, Schema, WireMessage, decode};

/// The current wall clock as ns since the Unix epoch, the unit of every `stamp_ns`.
/// A clock before 1970 reads as 0 rather than failing.
pub fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}
