//! Tabletop simulator of the TACO-RL play table: kinematics, interaction rules, renderer,
//! scripted operator, task oracle and evaluation harness.
//!
//! In progress (issue 3). What exists: [`arm`], the end effector and gripper following
//! absolute targets with velocity and acceleration limits, with command validation, and
//! [`ik`], Panda-like forward kinematics and a warm-started IK for the joint angles of
//! `robot_obs`, joined in [`robot::SimRobot`] (commands in, `RobotState` out). The
//! scene, interaction rules, cameras, oracle, operator and the `taco sim` node are not built
//! yet; `taco sim` reports itself as not available until they are.

pub mod arm;
pub mod ik;
pub mod robot;
