//! Wire messages, schemas, encodings and key expressions of taco: pure data, no transport.
//!
//! `proto` owns the contract between taco's processes and with the outside world (VR bridges,
//! Python clients, Foxglove, MCAP readers). It knows nothing of Zenoh: the bus crate carries
//! what this crate encodes. Everything here is deterministic and never panics on input.
//!
//! - [`wire`]: the [`WireMessage`] trait, the single encode/decode path and the formats;
//! - [`keys`]: key-expression builders and id validation;
//! - message modules, by who produces them: [`teleop`], [`robot`], [`camera`], [`scene`],
//!   [`collector`], [`policy`]; [`derived`] for the steps of derived datasets;
//! - [`conventions`]: the Euler convention and the `robot_obs` layout;
//! - [`frames`]: frame names and poses as `foxglove.FrameTransform` for viewers;
//! - [`any`]: decoding by encoding string when the type is not known in advance;
//! - [`examples`]: a valid instance of every message, for tests, benchmarks and docs.

pub mod any;
pub mod camera;
pub mod collector;
pub mod conventions;
pub mod derived;
mod error;
pub mod examples;
pub mod frames;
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
    CatalogEntry, CollectorStatus, CurationEdit, DatasetCatalog, DatasetManifest, EpisodeEvent,
    EpisodeEventKind, EpisodeSummary, FileRange, LiveCadence, ManifestFile,
};
pub use derived::{ACTION_DIM, DerivedStep};
pub use error::{DecodeError, EncodeError, FormatError, Invalid, KeyError};
pub use keys::{Keys, validate_id};
pub use policy::{
    ActReply, ActRequest, ActionSpec, Blob, CameraSpec, CheckpointAnnouncement, ErrorCode,
    ErrorReply, Goal, ImageFrame, Observation, PolicyCommand, PolicyControl, PolicyInfo,
    PolicyStatus, ServerTiming,
};
pub use robot::{
    ARM_JOINTS, CommandSource, ControlLoopFigures, EeCommand, Pose, RobotCommandCounters,
    RobotMode, RobotState, RobotStatus,
};
pub use scene::{JointState, LightState, ObjectState, SceneState};
pub use teleop::{
    SafetyCounters, TeleopEvent, TeleopEventKind, TeleopState, TeleopStatus, VrControllerState,
};
pub use wire::{Format, Qos, Schema, WireMessage, decode};

/// The process clock as ns since the Unix epoch, the unit of every `stamp_ns`: the wall clock
/// read once, at the first call, and advanced from then on by the monotonic clock. Stamps of
/// one process therefore never go backwards and every timer built on them (staleness, holds,
/// rates) survives a stepped wall clock (an NTP jump, a manual `date`); NTP's rate corrections
/// still apply, since Linux slews the monotonic clock with them. A step is followed only at
/// the next process start. A clock before 1970 reads as 0 rather than failing.
///
/// [`CLOCK_STEP_ENV`] moves the anchor, as a wall-clock step just before the process started
/// would: CI cannot `date -s`, so tests and drills start a process on a stepped clock this way.
pub fn now_ns() -> u64 {
    static ANCHOR: std::sync::OnceLock<(std::time::Instant, u64)> = std::sync::OnceLock::new();
    let (instant, wall_ns) = ANCHOR.get_or_init(|| {
        let step_ns = clock_step_ns(std::env::var(CLOCK_STEP_ENV).ok().as_deref());
        (
            std::time::Instant::now(),
            wall_clock_ns().saturating_add_signed(step_ns),
        )
    });
    let elapsed_ns = u64::try_from(instant.elapsed().as_nanos()).unwrap_or(u64::MAX);
    wall_ns.saturating_add(elapsed_ns)
}

/// Seconds (signed, fractional) added to this process's clock at its start; see [`now_ns`].
pub const CLOCK_STEP_ENV: &str = "TACO_CLOCK_STEP_S";

/// The step of [`CLOCK_STEP_ENV`] in ns: none when unset or not a number within ±100 years.
fn clock_step_ns(value: Option<&str>) -> i64 {
    value
        .and_then(|v| v.trim().parse::<f64>().ok())
        .filter(|s| s.is_finite() && s.abs() < 100.0 * 365.25 * 86_400.0)
        .map_or(0, |s| (s * 1e9) as i64)
}

/// The system wall clock as ns since the Unix epoch (steps with it); [`now_ns`] is what stamps.
pub fn wall_clock_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

#[cfg(test)]
mod clock_tests {
    use super::*;

    #[test]
    fn a_clock_step_is_read_from_its_variable_or_ignored() {
        assert_eq!(clock_step_ns(None), 0);
        assert_eq!(clock_step_ns(Some("-3600")), -3_600_000_000_000);
        assert_eq!(clock_step_ns(Some(" 0.25 ")), 250_000_000);
        for bad in ["", "soon", "NaN", "inf", "1e12"] {
            assert_eq!(clock_step_ns(Some(bad)), 0, "{bad}");
        }
    }

    #[test]
    fn the_process_clock_never_goes_back_and_tracks_the_wall_clock() {
        let mut last = now_ns();
        for _ in 0..10_000 {
            let t = now_ns();
            assert!(t >= last, "{t} < {last}");
            last = t;
        }
        // Anchored on the wall clock: within a second of it on a machine whose clock is not
        // being stepped during the test.
        let skew_ns = now_ns().abs_diff(wall_clock_ns());
        assert!(skew_ns < 1_000_000_000, "skew {skew_ns} ns");
        assert!(now_ns() > 1_700_000_000_000_000_000, "not Unix ns");
    }
}
