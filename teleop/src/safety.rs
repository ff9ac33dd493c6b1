//! The safety filter between a source of absolute TCP targets (teleop, a policy) and the robot:
//! one piece of code for every command path, on by default.
//!
//! - **Input**: a pose with a non-finite value or a quaternion off unit norm is rejected.
//! - **Workspace**: targets are pulled back inside a box or a hollow cylinder about the base's
//!   z axis (robot_io's shape: too close to the base is as bad as too far).
//! - **Step**: per tick, position and orientation may move at most `max_step_m` /
//!   `max_step_rad` from the previous command; longer steps are shortened.
//! - **Jumps**: a source sample more than `jump_m` from the previous one freezes the target
//!   (the caller decides until when; teleop: until the next clutch).
//! - **Staleness**: the caller asks [`SafetyFilter::is_stale`] with its input's age.
//!
//! Every intervention is counted in [`SafetyCounters`]; nothing here knows the bus or a clock.

use nalgebra::{Isometry3, Translation3, Vector3};
use taco_proto::{Pose, SafetyCounters};

use taco_robot::CommandRejected;
/// Where targets may go: the robot seam's definition, the same region the robot node's guard
/// clamps to.
pub use taco_robot::Workspace;

/// Filter settings.
#[derive(Debug, Clone, PartialEq)]
pub struct SafetyConfig {
    /// Off only for bench tests of a bare robot; every service starts with it on.
    pub enabled: bool,
    pub workspace: Workspace,
    /// Largest position change per tick, metres (at 30 Hz, 0.03 m is 0.9 m/s; scale it with
    /// the command rate).
    pub max_step_m: f64,
    /// Largest orientation change per tick, radians.
    pub max_step_rad: f64,
    /// A source jump beyond this between consecutive samples freezes the target.
    pub jump_m: f64,
    /// Input older than this is stale.
    pub stale_after_ms: f64,
    /// Largest accepted `| |q| − 1 |`.
    pub quat_norm_tolerance: f64,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            workspace: Workspace::default(),
            max_step_m: 0.03,
            max_step_rad: 0.2,
            jump_m: 0.05,
            stale_after_ms: 100.0,
            quat_norm_tolerance: 1e-3,
        }
    }
}

/// Why a [`SafetyConfig`] cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SafetyConfigError {
    #[error("safety: {field} = {value} must be a finite number above 0")]
    NotPositive { field: &'static str, value: f64 },
    #[error("safety: workspace {what} is empty or not finite ({detail})")]
    EmptyWorkspace { what: &'static str, detail: String },
}

impl SafetyConfig {
    /// Every limit finite and positive and the workspace a non-empty region: a filter built on
    /// anything else would clamp to nonsense (or, with a box whose min exceeds its max, panic).
    pub fn validate(&self) -> Result<(), SafetyConfigError> {
        for (field, value) in [
            ("max_step_m", self.max_step_m),
            ("max_step_rad", self.max_step_rad),
            ("jump_m", self.jump_m),
            ("stale_after_ms", self.stale_after_ms),
            ("quat_norm_tolerance", self.quat_norm_tolerance),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(SafetyConfigError::NotPositive { field, value });
            }
        }
        self.workspace
            .validate()
            .map_err(|e| SafetyConfigError::EmptyWorkspace {
                what: e.what,
                detail: e.detail,
            })?;
        Ok(())
    }
}

/// Why an input pose was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InputRejected {
    #[error("non-finite value in the pose")]
    NonFinite,
    #[error("quaternion norm {norm:.6} is not 1 within {tolerance}")]
    NonUnitQuaternion { norm: f64, tolerance: f64 },
}

/// What [`SafetyFilter::limit`] changed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Limited {
    pub workspace: bool,
    pub step: bool,
}

/// The filter and its counters.
#[derive(Debug, Clone, PartialEq)]
pub struct SafetyFilter {
    config: SafetyConfig,
    counters: SafetyCounters,
}

impl SafetyFilter {
    /// A filter with zeroed counters, or why `config` cannot be used.
    pub fn new(config: SafetyConfig) -> Result<Self, SafetyConfigError> {
        config.validate()?;
        Ok(Self {
            config,
            counters: SafetyCounters::default(),
        })
    }

    pub fn config(&self) -> &SafetyConfig {
        &self.config
    }

    pub fn counters(&self) -> &SafetyCounters {
        &self.counters
    }

    /// Counts an engage refused for lack of a fresh robot state.
    pub fn count_refused_engage(&mut self) {
        self.counters.refused_engages += 1;
    }

    /// The pose as an isometry, or why it is refused (counted).
    pub fn check_pose(&mut self, pose: &Pose) -> Result<Isometry3<f64>, InputRejected> {
        let result = check(pose, self.config.quat_norm_tolerance);
        if result.is_err() {
            self.counters.rejected_inputs += 1;
        }
        result
    }

    /// Whether input of this age is stale; counts when it is.
    pub fn is_stale(&mut self, age_ms: f64) -> bool {
        let stale = age_ms.is_nan() || age_ms > self.config.stale_after_ms;
        if stale && self.config.enabled {
            self.counters.stale_inputs += 1;
        }
        stale && self.config.enabled
    }

    /// Whether a source moved from `previous` to `next` in one sample by more than `jump_m`;
    /// counts when it did.
    pub fn is_jump(&mut self, previous: &Vector3<f64>, next: &Vector3<f64>) -> bool {
        let jump = self.config.enabled && (next - previous).norm() > self.config.jump_m;
        if jump {
            self.counters.tracking_jumps += 1;
        }
        jump
    }

    /// `target` pulled inside the workspace and at most one step from `previous` (the last
    /// command sent, or the measured TCP when there is none).
    pub fn limit(
        &mut self,
        previous: &Isometry3<f64>,
        target: &Isometry3<f64>,
    ) -> (Isometry3<f64>, Limited) {
        let mut out = *target;
        let mut limited = Limited::default();
        if !self.config.enabled {
            return (out, limited);
        }
        let p = clamp_to_workspace(&self.config.workspace, &out.translation.vector);
        if p != out.translation.vector {
            limited.workspace = true;
            self.counters.workspace_clamps += 1;
            out.translation = Translation3::from(p);
        }
        let dp = out.translation.vector - previous.translation.vector;
        if dp.norm() > self.config.max_step_m {
            limited.step = true;
            out.translation = Translation3::from(
                previous.translation.vector + dp * (self.config.max_step_m / dp.norm()),
            );
        }
        let dr = out.rotation * previous.rotation.inverse();
        let angle = dr.angle();
        if angle > self.config.max_step_rad {
            limited.step = true;
            let s = self.config.max_step_rad / angle;
            out.rotation = previous
                .rotation
                .try_slerp(&out.rotation, s, 1e-9)
                .unwrap_or(previous.rotation);
        }
        if limited.step {
            self.counters.step_clamps += 1;
            // A step toward a clamped target can cut through a non-convex workspace (the
            // hollow cylinder's inner radius): clamp the stepped point too.
            let p = clamp_to_workspace(&self.config.workspace, &out.translation.vector);
            if p != out.translation.vector {
                limited.workspace = true;
                out.translation = Translation3::from(p);
            }
        }
        (out, limited)
    }
}

fn check(pose: &Pose, tolerance: f64) -> Result<Isometry3<f64>, InputRejected> {
    match taco_robot::check_pose(pose, tolerance) {
        Ok(p) => Ok(taco_proto::na::isometry(&p)),
        Err(CommandRejected::NonUnitQuaternion { norm, tolerance }) => {
            Err(InputRejected::NonUnitQuaternion { norm, tolerance })
        }
        Err(_) => Err(InputRejected::NonFinite),
    }
}

fn clamp_to_workspace(w: &Workspace, p: &Vector3<f64>) -> Vector3<f64> {
    Vector3::from(w.clamp([p.x, p.y, p.z]))
}
