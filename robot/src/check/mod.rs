//! `taco robot check`: the conformance check every robot node must pass, over the bus only
//! (`robot/cmd` out; `robot/state` and `robot/status` in), so a driver written in any
//! language can be checked the same way.
//!
//! It measures the state stream (rate, inter-arrival p50/p99), step responses of `step_m`
//! along each base axis and `step_deg` about each (rise time 10→90 %, overshoot, final
//! error), the gripper closing and opening, four bad commands (NaN, a non-unit quaternion,
//! a target outside the workspace, a gripper value of 0: each must be refused or clamped,
//! counted in `robot/status`, and the robot must not move toward it), 500 ms of silence
//! (the robot holds within `hold_mm`) and a command after that pause. Every figure is judged
//! by a [`Rule`]; the report says which passed.
//!
//! Nothing else may command the robot while the check runs (disengage teleop, stop policies).

pub mod analysis;
mod procedure;
mod samples;

use serde::Serialize;

pub use analysis::{RateFigures, StepFigures};
pub use procedure::{CheckError, run_check};

/// Flags of `taco robot check` (the bus flags come separately).
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct CheckArgs {
    /// Seconds to wait for the robot's first state.
    #[arg(long, default_value_t = 10.0)]
    pub timeout_s: f64,
    /// The state rate the robot must hold, Hz.
    #[arg(long, default_value_t = 30.0)]
    pub rate_hz: f64,
    /// Translation step, metres.
    #[arg(long, default_value_t = 0.05)]
    pub step_m: f64,
    /// Rotation step, degrees.
    #[arg(long, default_value_t = 30.0)]
    pub step_deg: f64,
    /// Seconds each step is held before it is judged.
    #[arg(long, default_value_t = 2.0)]
    pub settle_s: f64,
    /// Largest accepted rise time (10→90 %), s.
    #[arg(long, default_value_t = 1.0)]
    pub max_rise_s: f64,
    /// Largest accepted overshoot, fraction of the step.
    #[arg(long, default_value_t = 0.1)]
    pub max_overshoot: f64,
    /// Largest accepted final position error, mm.
    #[arg(long, default_value_t = 2.0)]
    pub max_error_mm: f64,
    /// Largest accepted final orientation error, degrees.
    #[arg(long, default_value_t = 1.0)]
    pub max_error_deg: f64,
    /// Largest accepted motion while holding (silence, refused commands), mm.
    #[arg(long, default_value_t = 1.0)]
    pub hold_mm: f64,
    /// For a simulator that runs below real time: its control loop's nominal rate, Hz. Each
    /// step is then held, and its rise time judged, in the robot's own time: stretched by
    /// this over the loop rate `robot/status` reports during the step (at most 4×). Leave it
    /// off for a real arm, whose loop either keeps its rate or stops.
    #[arg(long)]
    pub loop_nominal_hz: Option<f64>,
}

impl Default for CheckArgs {
    fn default() -> Self {
        Self {
            timeout_s: 10.0,
            rate_hz: 30.0,
            step_m: 0.05,
            step_deg: 30.0,
            settle_s: 2.0,
            max_rise_s: 1.0,
            max_overshoot: 0.1,
            max_error_mm: 2.0,
            max_error_deg: 1.0,
            hold_mm: 1.0,
            loop_nominal_hz: None,
        }
    }
}

impl CheckArgs {
    /// Every setting finite and positive.
    pub fn validate(&self) -> Result<(), CheckError> {
        for (name, v) in [
            ("--timeout-s", self.timeout_s),
            ("--rate-hz", self.rate_hz),
            ("--step-m", self.step_m),
            ("--step-deg", self.step_deg),
            ("--settle-s", self.settle_s),
            ("--max-rise-s", self.max_rise_s),
            ("--max-overshoot", self.max_overshoot),
            ("--max-error-mm", self.max_error_mm),
            ("--max-error-deg", self.max_error_deg),
            ("--hold-mm", self.hold_mm),
            ("--loop-nominal-hz", self.loop_nominal_hz.unwrap_or(1.0)),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(CheckError::Flags(format!(
                    "{name} {v} must be a positive number"
                )));
            }
        }
        if self.step_m > 0.2 || self.step_deg > 60.0 {
            return Err(CheckError::Flags(
                "--step-m at most 0.2 and --step-deg at most 60: the check moves a real arm".into(),
            ));
        }
        Ok(())
    }
}

/// One judged figure.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Rule {
    pub name: String,
    pub passed: bool,
    /// The measured value (NaN-free: a value that could not be measured is reported as
    /// failed with `detail`).
    pub value: f64,
    /// What it must be, e.g. `<= 2 mm`.
    pub limit: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
}

/// One step response.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepResult {
    /// e.g. `+x 50 mm`, `about z 30°`.
    pub name: String,
    pub figures: StepFigures,
    /// The unit of `final_error`: `mm` or `deg`.
    pub unit: &'static str,
    /// How much slower than real time the robot's loop ran during the step (1 unless
    /// `--loop-nominal-hz`); the rise limit was multiplied by it.
    pub time_stretch: f64,
}

/// The gripper's answer to close and open.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct GripperFigures {
    pub open_width_m: f64,
    pub closed_width_m: f64,
    pub reopened_width_m: f64,
    /// From the close command until the width stopped changing, s.
    pub close_time_s: Option<f64>,
    pub open_time_s: Option<f64>,
    /// The state's `gripper_action` followed each command.
    pub action_followed: bool,
}

/// A bad command and what became of it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BadCommandResult {
    pub name: String,
    pub sent: u64,
    /// Increase of the status counters that should count it (refused + malformed, or clamped).
    pub counted: u64,
    /// Largest distance from where the robot was, mm (for the clamped target: past the
    /// workspace boundary).
    pub moved_mm: f64,
}

/// The whole report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckReport {
    pub passed: bool,
    pub robot: String,
    pub driver: Option<String>,
    pub duration_s: f64,
    pub state: RateFigures,
    pub steps: Vec<StepResult>,
    pub gripper: GripperFigures,
    pub bad_commands: Vec<BadCommandResult>,
    /// Largest motion during 500 ms without commands, mm.
    pub silence_drift_mm: f64,
    /// The status said `holding` during the silence.
    pub silence_mode_holding: bool,
    pub after_pause: Option<StepResult>,
    pub rules: Vec<Rule>,
}

impl CheckReport {
    /// The rules that failed.
    pub fn failures(&self) -> impl Iterator<Item = &Rule> {
        self.rules.iter().filter(|r| !r.passed)
    }
}

/// `value <= limit`, with a rule name and unit.
pub(crate) fn at_most(name: &str, value: Option<f64>, limit: f64, unit: &str) -> Rule {
    rule(name, value, format!("<= {limit} {unit}"), |v| v <= limit)
}

/// A yes/no rule: passed when `ok`.
pub(crate) fn holds(name: &str, ok: bool) -> Rule {
    at_least(name, Some(f64::from(u8::from(ok))), 1.0, "(1 = yes)")
}

pub(crate) fn at_least(name: &str, value: Option<f64>, limit: f64, unit: &str) -> Rule {
    rule(name, value, format!(">= {limit} {unit}"), |v| v >= limit)
}

fn rule(name: &str, value: Option<f64>, limit: String, ok: impl Fn(f64) -> bool) -> Rule {
    match value {
        Some(v) if v.is_finite() => Rule {
            name: name.to_owned(),
            passed: ok(v),
            value: v,
            limit,
            detail: None,
        },
        _ => Rule {
            name: name.to_owned(),
            passed: false,
            value: 0.0,
            limit,
            detail: Some("not measured".into()),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rules_fail_on_missing_or_out_of_range_values() {
        assert!(at_most("e", Some(1.0), 2.0, "mm").passed);
        assert!(!at_most("e", Some(2.5), 2.0, "mm").passed);
        let missing = at_most("rise", None, 1.0, "s");
        assert!(!missing.passed && missing.detail.is_some());
        assert!(!at_least("rate", Some(f64::NAN), 27.0, "Hz").passed);
        assert!(CheckArgs::default().validate().is_ok());
        let big = CheckArgs {
            step_m: 0.5,
            ..CheckArgs::default()
        };
        assert!(big.validate().is_err());
    }
}
