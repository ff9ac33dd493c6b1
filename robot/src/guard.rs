//! The robot-side command guard: the last check every `robot/cmd` target passes before a
//! driver sees it, whoever sent it (teleop, a policy, a script, a driver in-process).
//!
//! Refused: a non-finite value, a quaternion whose norm is off 1 by more than the tolerance,
//! a gripper action other than ±1. Clamped: a position outside the [`Workspace`]. Each case
//! is counted in [`RobotCommandCounters`], which the node publishes in `robot/status`.
//! Nothing a payload contains can make this code panic.

use taco_proto::{EeCommand, Pose, RobotCommandCounters};

use crate::workspace::{EmptyWorkspace, Workspace};

/// Why a command was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CommandRejected {
    #[error("non-finite value in the commanded pose")]
    NonFinite,
    #[error("commanded quaternion has norm {norm:.6}; must be 1 within {tolerance}")]
    NonUnitQuaternion { norm: f64, tolerance: f64 },
    #[error("gripper action {0} is not +1 or -1")]
    BadGripperAction(i8),
}

/// A command that passed the guard: a finite pose with a unit quaternion, inside the
/// workspace, and a gripper action of ±1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GuardedCommand {
    pub base_from_tcp: Pose,
    /// +1 close, −1 open.
    pub gripper_action: i8,
    /// The position was pulled back inside the workspace.
    pub clamped: bool,
}

/// Settings of the guard.
#[derive(Debug, Clone, PartialEq)]
pub struct GuardConfig {
    pub workspace: Workspace,
    /// Largest accepted `| |q| − 1 |`.
    pub quat_norm_tolerance: f64,
}

impl Default for GuardConfig {
    fn default() -> Self {
        Self {
            workspace: Workspace::default(),
            quat_norm_tolerance: 1e-3,
        }
    }
}

/// The guard and what it has counted.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CommandGuard {
    config: GuardConfig,
    counters: RobotCommandCounters,
}

impl CommandGuard {
    /// A guard with zeroed counters, or why its workspace cannot be used.
    pub fn new(config: GuardConfig) -> Result<Self, EmptyWorkspace> {
        config.workspace.validate()?;
        Ok(Self {
            config,
            counters: RobotCommandCounters::default(),
        })
    }

    pub fn config(&self) -> &GuardConfig {
        &self.config
    }

    pub fn workspace(&self) -> &Workspace {
        &self.config.workspace
    }

    pub fn counters(&self) -> &RobotCommandCounters {
        &self.counters
    }

    /// Counts a `robot/cmd` payload that did not decode (the subscription saw it).
    pub fn set_malformed(&mut self, malformed: u64) {
        self.counters.malformed = malformed;
    }

    /// Counts the command stream going stale.
    pub fn count_stale_hold(&mut self) {
        self.counters.stale_holds += 1;
    }

    /// `cmd` as a target for the driver, or why it is refused; counted either way.
    pub fn check(&mut self, cmd: &EeCommand) -> Result<GuardedCommand, CommandRejected> {
        let result = self.judge(cmd);
        let c = &mut self.counters;
        match &result {
            Ok(g) => {
                c.accepted += 1;
                if g.clamped {
                    c.clamped_workspace += 1;
                }
            }
            Err(CommandRejected::NonFinite) => c.rejected_non_finite += 1,
            Err(CommandRejected::NonUnitQuaternion { .. }) => c.rejected_quaternion += 1,
            Err(CommandRejected::BadGripperAction(_)) => c.rejected_gripper += 1,
        }
        result
    }

    fn judge(&self, cmd: &EeCommand) -> Result<GuardedCommand, CommandRejected> {
        let pose = check_pose(&cmd.base_from_tcp, self.config.quat_norm_tolerance)?;
        if cmd.gripper_action != 1 && cmd.gripper_action != -1 {
            return Err(CommandRejected::BadGripperAction(cmd.gripper_action));
        }
        let pos_m = self.config.workspace.clamp(pose.pos_m);
        Ok(GuardedCommand {
            base_from_tcp: Pose { pos_m, ..pose },
            gripper_action: cmd.gripper_action,
            clamped: pos_m != pose.pos_m,
        })
    }
}

/// `pose` with an exact unit quaternion, or why it is refused: a non-finite value, or a
/// quaternion whose norm is off 1 by more than `tolerance`. The one pose check of every
/// command path (the robot-side guard, teleop's and the policy server's safety filter).
pub fn check_pose(pose: &Pose, tolerance: f64) -> Result<Pose, CommandRejected> {
    if pose
        .pos_m
        .iter()
        .chain(&pose.quat_xyzw)
        .any(|v| !v.is_finite())
    {
        return Err(CommandRejected::NonFinite);
    }
    let norm = pose.quat_norm();
    if (norm - 1.0).abs() > tolerance {
        return Err(CommandRejected::NonUnitQuaternion { norm, tolerance });
    }
    let q = pose.quat_xyzw;
    Ok(Pose {
        pos_m: pose.pos_m,
        quat_xyzw: [q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm],
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use taco_proto::CommandSource;

    fn cmd(pos_m: [f64; 3], quat_xyzw: [f64; 4], gripper_action: i8) -> EeCommand {
        EeCommand {
            stamp_ns: 0,
            seq: 0,
            base_from_tcp: Pose { pos_m, quat_xyzw },
            gripper_action,
            source: CommandSource::Script,
        }
    }

    #[test]
    fn refuses_clamps_and_counts_each_case() {
        let mut g = CommandGuard::default();
        let down = [1.0, 0.0, 0.0, 0.0];
        let ok = g.check(&cmd([0.5, 0.0, 0.3], down, 1)).unwrap();
        assert!(!ok.clamped);
        assert_eq!(
            g.check(&cmd([f64::NAN, 0.0, 0.3], down, 1)),
            Err(CommandRejected::NonFinite)
        );
        assert!(matches!(
            g.check(&cmd([0.5, 0.0, 0.3], [1.0, 1.0, 0.0, 0.0], 1)),
            Err(CommandRejected::NonUnitQuaternion { .. })
        ));
        assert_eq!(
            g.check(&cmd([0.5, 0.0, 0.3], down, 0)),
            Err(CommandRejected::BadGripperAction(0))
        );
        let far = g.check(&cmd([3.0, 0.0, 0.3], down, -1)).unwrap();
        assert!(far.clamped);
        assert_eq!(far.base_from_tcp.pos_m, [0.8, 0.0, 0.3]);
        let c = g.counters();
        assert_eq!(
            (c.accepted, c.clamped_workspace, c.rejected_non_finite),
            (2, 1, 1)
        );
        assert_eq!((c.rejected_quaternion, c.rejected_gripper), (1, 1));
        assert_eq!(c.rejected(), 3);
    }

    #[test]
    fn a_nearly_unit_quaternion_is_normalised() {
        let mut g = CommandGuard::default();
        let q = g
            .check(&cmd([0.5, 0.0, 0.3], [0.0, 0.0, 0.0, 1.0005], 1))
            .unwrap()
            .base_from_tcp
            .quat_xyzw;
        assert!((q[3] - 1.0).abs() < 1e-12);
    }
}
