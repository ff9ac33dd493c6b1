//! The simulated robot as the rest of taco sees it: commands in, [`RobotState`] out. Joins the
//! arm's motion ([`crate::arm`]) and the joint angles ([`crate::ik`]) on a simulated clock.

use taco_proto::{EeCommand, Pose, RobotState};

use crate::arm::{Arm, ArmLimits, CommandRejected, to_pose};
use crate::ik;

/// IK iterations per tick: enough to track 30 Hz motion from a warm start.
const IK_ITERATIONS_PER_TICK: usize = 8;

/// Arm, gripper and joint angles, stepped on a simulated clock.
#[derive(Debug, Clone, PartialEq)]
pub struct SimRobot {
    arm: Arm,
    joints_rad: [f64; ik::JOINTS],
    sim_time_ns: u64,
    seq: u64,
}

impl SimRobot {
    /// A robot at rest in the neutral posture, gripper open.
    pub fn new(limits: ArmLimits) -> Self {
        let home = to_pose(&ik::forward(&ik::NEUTRAL_RAD));
        Self {
            arm: Arm::new(limits, &home),
            joints_rad: ik::NEUTRAL_RAD,
            sim_time_ns: 0,
            seq: 0,
        }
    }

    /// A robot at rest at a snapshot's pose, gripper and joints (see [`crate::scene::Scene::restore`]).
    pub fn at_rest(
        limits: ArmLimits,
        base_from_tcp: &Pose,
        gripper_width_m: f64,
        gripper_action: i8,
        joints_rad: [f64; ik::JOINTS],
        sim_time_ns: u64,
    ) -> Self {
        Self {
            arm: Arm::at_rest(limits, base_from_tcp, gripper_width_m, gripper_action),
            joints_rad,
            sim_time_ns,
            seq: 0,
        }
    }

    /// The TCP pose of the neutral posture.
    pub fn home_pose() -> Pose {
        to_pose(&ik::forward(&ik::NEUTRAL_RAD))
    }

    pub fn arm(&self) -> &Arm {
        &self.arm
    }

    pub fn joints_rad(&self) -> &[f64; ik::JOINTS] {
        &self.joints_rad
    }

    pub fn sim_time_ns(&self) -> u64 {
        self.sim_time_ns
    }

    /// Hands a command to the arm (see [`Arm::command`]).
    pub fn command(&mut self, cmd: &EeCommand) -> Result<(), CommandRejected> {
        self.arm.command(cmd)
    }

    /// Takes a target that already passed the robot node's guard.
    pub fn set_target(&mut self, command: &taco_robot::GuardedCommand) {
        self.arm.set_target(command);
    }

    /// Advances by `dt_ns`; `closed_width_m` is where closing fingers stop.
    pub fn step(&mut self, dt_ns: u64, closed_width_m: f64) {
        self.arm.step(dt_ns as f64 * 1e-9, closed_width_m);
        let solution = ik::solve(
            self.arm.base_from_tcp(),
            &self.joints_rad,
            IK_ITERATIONS_PER_TICK,
        );
        self.joints_rad = solution.joints_rad;
        self.sim_time_ns = self.sim_time_ns.saturating_add(dt_ns);
    }

    /// The state to publish on `robot/state`, stamped `stamp_ns` by the caller's clock.
    pub fn state(&mut self, stamp_ns: u64) -> RobotState {
        self.seq += 1;
        RobotState {
            stamp_ns,
            seq: self.seq,
            base_from_tcp: to_pose(self.arm.base_from_tcp()),
            gripper_width_m: self.arm.gripper_width_m(),
            joint_positions_rad: self.joints_rad,
            gripper_action: self.arm.gripper_action(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use taco_proto::{CommandSource, WireMessage};

    #[test]
    fn follows_a_command_and_reports_consistent_joints() {
        let mut robot = SimRobot::new(ArmLimits::default());
        let mut target = SimRobot::home_pose();
        target.pos_m[0] += 0.1;
        target.pos_m[2] -= 0.1;
        robot
            .command(&EeCommand {
                stamp_ns: 0,
                seq: 1,
                base_from_tcp: target,
                gripper_action: 1,
                source: CommandSource::Script,
            })
            .unwrap();
        let dt_ns = 33_333_333;
        for _ in 0..60 {
            robot.step(dt_ns, 0.0);
        }
        let state = robot.state(1);
        assert_eq!(state.seq, 1);
        assert_eq!(robot.sim_time_ns(), 60 * dt_ns);
        for i in 0..3 {
            assert!((state.base_from_tcp.pos_m[i] - target.pos_m[i]).abs() < 1e-6);
        }
        // The joints put the flange where the TCP is.
        let fk = ik::forward(&state.joint_positions_rad);
        let p = fk.translation.vector;
        let d = ((p.x - target.pos_m[0]).powi(2)
            + (p.y - target.pos_m[1]).powi(2)
            + (p.z - target.pos_m[2]).powi(2))
        .sqrt();
        assert!(d < 1e-3, "FK of the reported joints is {d} m from the TCP");
        assert!(state.gripper_width_m < 1e-9, "gripper did not close");
        assert_eq!(state.gripper_action, 1);
        // What the sim publishes is a valid wire message.
        let bytes = state.encode().unwrap();
        assert_eq!(RobotState::decode(&bytes).unwrap(), state);
    }
}
