//! The robot seam: what every robot node shares, written once, and the drivers behind it.
//!
//! - [`workspace`]: the region targets may reach, shared with teleop's safety filter.
//! - [`guard`]: the robot-side command guard (refuse non-finite, non-unit quaternion and bad
//!   gripper values; clamp to the workspace; count each).
//! - [`driver`]: the interface a robot driver implements.
//! - [`runner`]: the one node runner (the only bus code of the seam besides the check):
//!   guard, staleness, 30 Hz state, `robot/status`, liveliness.
//! - [`franka`]: the Franka FR3 / Panda driver on `franka-rs` (`taco robot franka`).
//! - [`check`]: `taco robot check`, the conformance check any robot node must pass, over the
//!   bus only.

pub mod check;
pub mod driver;
pub mod franka;
pub mod guard;
pub mod runner;
pub mod workspace;

pub use driver::{DriverFault, DriverHealth, Output, RobotDriver};
pub use guard::{CommandGuard, CommandRejected, GuardConfig, GuardedCommand, check_pose};
pub use runner::{RunReport, RunnerConfig, RunnerError, run};
pub use workspace::Workspace;
