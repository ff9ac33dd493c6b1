//! Derived datasets (`derived/<rate>hz/<episode>.mcap`): one [`DerivedStep`] per step of the
//! resampled time grid, on the `step` channel, next to the camera frames picked for it. A file
//! format rather than a bus message, but it is defined here so that its JSON Schema lands in the
//! files like every other, and the trainer, the dashboard and Python read one definition.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::conventions::ROBOT_OBS_DIM;
use crate::error::Invalid;
use crate::validate::{Validate, finite, short_text};
use crate::wire::serde_message;

/// Length of an action: position (3), euler xyz (3), gripper (1).
pub const ACTION_DIM: usize = 7;

/// One step of a derived episode.
///
/// `actions` is the absolute target the robot tracked during this step (from this step's
/// observation to the next one's) — the paper's `a_t`; the relative actions are that target
/// against the previous step's, scaled and clipped (DESIGN.md §5), gripper unscaled (±1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DerivedStep {
    /// The grid time of the step (the raw episode's producer clock), ns.
    pub stamp_ns: u64,
    /// Step index in the episode, from 0.
    pub seq: u64,
    /// `robot_obs` (15, CALVIN layout) of the robot state nearest to `stamp_ns`.
    pub robot_obs: Vec<f64>,
    /// `scene_obs` of the nearest scene state (layout in the file's `derived` record); empty
    /// when the episode has none (a real robot).
    pub scene_obs: Vec<f64>,
    /// Absolute target: tcp position (m), euler xyz (rad), gripper ±1.
    pub actions: Vec<f64>,
    /// Relative action in the robot base frame, scaled to [−1, 1], gripper ±1.
    pub rel_actions_world: Vec<f64>,
    /// Relative action in the previous target's TCP frame, scaled to [−1, 1], gripper ±1.
    pub rel_actions_gripper: Vec<f64>,
    /// Stamp of the robot state used.
    pub robot_state_stamp_ns: u64,
    /// Stamp of the command giving `actions`; `None` before the first command, when the robot
    /// holds its measured pose and `actions` is that pose.
    pub command_stamp_ns: Option<u64>,
    pub scene_stamp_ns: Option<u64>,
    /// Per camera stream (`static/rgb`…): |frame stamp − `stamp_ns`|, ms.
    pub camera_alignment_ms: BTreeMap<String, f64>,
}

impl Validate for DerivedStep {
    fn validate(&self) -> Result<(), Invalid> {
        let dims = [
            ("robot_obs", &self.robot_obs, ROBOT_OBS_DIM),
            ("actions", &self.actions, ACTION_DIM),
            ("rel_actions_world", &self.rel_actions_world, ACTION_DIM),
            ("rel_actions_gripper", &self.rel_actions_gripper, ACTION_DIM),
        ];
        for (field, xs, n) in dims {
            if xs.len() != n {
                return Err(Invalid::new(
                    field,
                    format!("has {} values, not {n}", xs.len()),
                ));
            }
            finite(field, xs)?;
        }
        finite("scene_obs", &self.scene_obs)?;
        for (camera, ms) in &self.camera_alignment_ms {
            short_text("camera_alignment_ms key", camera, 256)?;
            finite("camera_alignment_ms", &[*ms])?;
        }
        Ok(())
    }
}
serde_message!(DerivedStep, "taco.DerivedStep", Json, Reliable, 1 << 20);
