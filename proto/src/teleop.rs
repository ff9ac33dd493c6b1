//! Teleoperation side of the wire: controller input from a VR bridge, and what the teleop
//! service reports about itself.
//!
//! `VrControllerState` is the contract with VR bridges (SteamVR, OpenXR, a replayed recording):
//! any program that can put this JSON on `taco/<robot>/vr/controller` drives the robot.
//! Its pose is in VR tracking space as those runtimes report it (metres, y up, right-handed);
//! calibration in the teleop service finds its yaw and origin relative to the robot base.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::error::Invalid;
use crate::robot::Pose;
use crate::validate::{Validate, finite, in_range, short_text};
use crate::wire::serde_message;

/// `taco/<robot>/vr/controller`: one controller sample, 60–120 Hz.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct VrControllerState {
    /// Bridge clock, ns since the Unix epoch, when the pose was sampled.
    pub stamp_ns: u64,
    /// Per-bridge sequence number; gaps mean lost samples.
    pub seq: u64,
    /// Controller pose in VR tracking space (y up).
    pub tracking_from_controller: Pose,
    /// False when the runtime lost tracking; the pose is then stale and must not be followed.
    pub tracking_valid: bool,
    /// Grip button held (the deadman / clutch).
    pub grip: bool,
    /// Application-menu button held.
    pub menu: bool,
    /// Analog trigger, 0 (released) to 1 (fully pressed).
    pub trigger: f64,
    /// Trackpad or thumbstick position, each axis in [-1, 1].
    pub trackpad: [f64; 2],
    /// Trackpad or thumbstick pressed.
    pub trackpad_pressed: bool,
}

impl Validate for VrControllerState {
    fn validate(&self) -> Result<(), Invalid> {
        self.tracking_from_controller
            .validate()
            .map_err(|e| e.within("tracking_from_controller"))?;
        in_range("trigger", self.trigger, 0.0, 1.0)?;
        finite("trackpad", &self.trackpad)?;
        in_range("trackpad[0]", self.trackpad[0], -1.0, 1.0)?;
        in_range("trackpad[1]", self.trackpad[1], -1.0, 1.0)
    }
}
serde_message!(
    VrControllerState,
    "taco.VrControllerState",
    Json,
    Control,
    16 * 1024
);

/// The teleop state machine (seed paper, Appendix "Teleoperation Interface").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum TeleopState {
    Uncalibrated,
    Calibrating,
    /// Calibrated, grip released: the robot holds.
    Idle,
    /// Grip held: the robot follows the controller.
    Engaged,
}

/// How often each safety intervention fired since the service started.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct SafetyCounters {
    /// Targets pulled back inside the workspace.
    pub workspace_clamps: u64,
    /// Per-tick position or orientation steps shortened.
    pub step_clamps: u64,
    /// Controller jumps that froze the target until the next clutch.
    pub tracking_jumps: u64,
    /// Disengagements because controller input went stale.
    pub stale_inputs: u64,
    /// Samples refused as non-finite or with a non-unit quaternion.
    pub rejected_inputs: u64,
    /// Engage attempts refused for lack of a fresh robot state.
    pub refused_engages: u64,
}

/// `taco/<robot>/teleop/status`: 10 Hz and on every change.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TeleopStatus {
    pub stamp_ns: u64,
    pub seq: u64,
    pub state: TeleopState,
    /// Id of the calibration in force, if any.
    pub calibration_id: Option<String>,
    /// True between record_start and record_stop.
    pub recording: bool,
    pub counters: SafetyCounters,
    /// Age of the newest controller sample, ms; `None` before the first one.
    pub input_age_ms: Option<f64>,
    /// Human-readable explanation of the current state (e.g. why calibration was refused).
    pub message: Option<String>,
}

impl Validate for TeleopStatus {
    fn validate(&self) -> Result<(), Invalid> {
        if let Some(age) = self.input_age_ms {
            in_range("input_age_ms", age, 0.0, f64::MAX)?;
        }
        if let Some(id) = &self.calibration_id {
            short_text("calibration_id", id, 256)?;
        }
        if let Some(m) = &self.message {
            short_text("message", m, 4096)?;
        }
        Ok(())
    }
}
serde_message!(TeleopStatus, "taco.TeleopStatus", Json, Status, 64 * 1024);

/// What happened, for `TeleopEvent`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum TeleopEventKind {
    Calibrated,
    Engaged,
    Released,
    RecordStart,
    RecordStop,
    DiscardLast,
    Clamped,
    Frozen,
}

/// `taco/<robot>/teleop/event`: on event. Also put by the dashboard's record buttons.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TeleopEvent {
    pub stamp_ns: u64,
    pub seq: u64,
    pub kind: TeleopEventKind,
    /// Who sent it: `teleop`, `web`, `operator`…
    pub origin: String,
    /// Free-form details (which limit clamped, the calibration id…).
    #[serde(default)]
    pub detail: BTreeMap<String, String>,
}

impl Validate for TeleopEvent {
    fn validate(&self) -> Result<(), Invalid> {
        short_text("origin", &self.origin, 256)?;
        for (k, v) in &self.detail {
            short_text("detail", k, 256)?;
            short_text("detail", v, 4096)?;
        }
        Ok(())
    }
}
serde_message!(TeleopEvent, "taco.TeleopEvent", Json, Reliable, 64 * 1024);
