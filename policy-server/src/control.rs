//! The closed loop's command path: a model's relative action → an absolute TCP target,
//! accumulated on the previous target (as the datasets' relative actions are differences of
//! consecutive targets), held within one action step of the measured TCP (the reference's
//! `relative_to_absolute` clip, so a blocked arm is not wound up), then through teleop's
//! safety filter — the one filter every command path shares (workspace, step clamp,
//! staleness). Also the staleness rule of the loop's inputs. No bus, no clock.

use nalgebra::Isometry3;
use taco_proto::na::{ActionFrame, apply_relative_action, clip_around, pose};
use taco_proto::{CommandSource, EeCommand, Pose};
use taco_teleop::safety::{SafetyConfig, SafetyConfigError, SafetyFilter};

/// Inputs older than this stop a closed loop (issue 7: 200 ms).
pub const STALE_AFTER_MS: f64 = 200.0;

/// Turns relative actions into EeCommands for one robot.
#[derive(Debug, Clone)]
pub struct RelativeController {
    frame: ActionFrame,
    pos_scale_m: f64,
    rot_scale_rad: f64,
    target: Option<Isometry3<f64>>,
    filter: SafetyFilter,
    seq: u64,
}

/// The safety settings of the policy path at `rate_hz`: teleop's defaults, the step clamp
/// scaled from its 30 Hz value to the policy's rate, staleness at [`STALE_AFTER_MS`].
pub fn policy_safety(rate_hz: f64) -> SafetyConfig {
    let d = SafetyConfig::default();
    let k = 30.0 / rate_hz.max(1.0);
    SafetyConfig {
        max_step_m: d.max_step_m * k,
        max_step_rad: d.max_step_rad * k,
        stale_after_ms: STALE_AFTER_MS,
        ..d
    }
}

impl RelativeController {
    /// `frame` / scales from the checkpoint's action spec.
    pub fn new(
        frame: ActionFrame,
        pos_scale_m: f64,
        rot_scale_rad: f64,
        safety: SafetyConfig,
    ) -> Result<Self, SafetyConfigError> {
        Ok(Self {
            frame,
            pos_scale_m,
            rot_scale_rad,
            target: None,
            filter: SafetyFilter::new(safety)?,
            seq: 0,
        })
    }

    pub fn filter(&self) -> &SafetyFilter {
        &self.filter
    }

    /// Whether an input of this age stops the loop (counted by the filter).
    pub fn is_stale(&mut self, age_ms: f64) -> bool {
        self.filter.is_stale(age_ms)
    }

    /// The command for `action` given the measured TCP pose. The first command starts from
    /// the measured pose.
    pub fn command(
        &mut self,
        action: &[f32; 7],
        measured: &Pose,
        stamp_ns: u64,
    ) -> Result<EeCommand, taco_teleop::safety::InputRejected> {
        let tcp = self.filter.check_pose(measured)?;
        let previous = self.target.unwrap_or(tcp);
        let six = [0, 1, 2, 3, 4, 5].map(|i| f64::from(action[i]));
        let next = apply_relative_action(
            &previous,
            &six,
            self.frame,
            self.pos_scale_m,
            self.rot_scale_rad,
        );
        let clipped = clip_around(&next, &tcp, self.pos_scale_m, self.rot_scale_rad);
        let (safe, _) = self.filter.limit(&previous, &clipped);
        self.target = Some(safe);
        self.seq += 1;
        Ok(EeCommand {
            stamp_ns,
            seq: self.seq,
            base_from_tcp: pose(&safe),
            gripper_action: if action[6] >= 0.0 { 1 } else { -1 },
            source: CommandSource::Policy,
        })
    }

    /// The last target sent, if any.
    pub fn target(&self) -> Option<Pose> {
        self.target.as_ref().map(pose)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn home() -> Pose {
        Pose {
            pos_m: [0.5, 0.0, 0.3],
            quat_xyzw: [1.0, 0.0, 0.0, 0.0],
        }
    }

    #[test]
    fn actions_accumulate_on_the_previous_target_within_one_step_of_the_tcp() {
        let mut c =
            RelativeController::new(ActionFrame::World, 0.04, 0.1, policy_safety(15.0)).unwrap();
        let a = [0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        let c1 = c.command(&a, &home(), 1).unwrap();
        assert!((c1.base_from_tcp.pos_m[0] - 0.52).abs() < 1e-12);
        assert_eq!(c1.gripper_action, 1);
        assert_eq!(c1.source, CommandSource::Policy);
        // The arm has not moved: the next target accumulates, up to one step past the TCP.
        let c2 = c.command(&a, &home(), 2).unwrap();
        assert!((c2.base_from_tcp.pos_m[0] - 0.54).abs() < 1e-12);
        let c3 = c.command(&a, &home(), 3).unwrap();
        assert!(
            (c3.base_from_tcp.pos_m[0] - 0.54).abs() < 1e-12,
            "clipped to tcp + 0.04"
        );
        assert_eq!(c3.seq, 3);
    }

    #[test]
    fn the_workspace_and_bad_poses_are_enforced() {
        let mut c =
            RelativeController::new(ActionFrame::World, 0.04, 0.1, policy_safety(15.0)).unwrap();
        let mut edge = home();
        edge.pos_m[2] = 0.01;
        let down = [0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0];
        let cmd = c.command(&down, &edge, 1).unwrap();
        assert!(
            cmd.base_from_tcp.pos_m[2] >= 0.0,
            "below the workspace floor"
        );
        assert_eq!(cmd.gripper_action, -1);
        let mut nan = home();
        nan.pos_m[0] = f64::NAN;
        assert!(c.command(&down, &nan, 2).is_err());
        assert!(c.is_stale(250.0));
        assert!(!c.is_stale(150.0));
    }
}
