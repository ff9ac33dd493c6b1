//! VR controller to absolute end-effector targets: calibration, clutch and the safety filter
//! shared with the policy server.
//!
//! - [`calibration`]: the yaw-only rotation from VR tracking space to the robot base, from the
//!   paper's gesture; saved per robot.
//! - [`safety`]: the reusable filter (input checks, workspace, step clamp, jumps, staleness).
//! - [`service`]: the state machine (calibrate, clutch, gripper, menu), with no bus or clock.
//! - [`node`]: `taco teleop`, the service on the bus (the crate's only bus code).
//!
//! The reference VR bridge (Python, outside the Rust build) is `bridges/python/`.

pub mod calibration;
pub mod node;
pub mod safety;
pub mod service;

pub use calibration::{Calibration, CalibrationError};
pub use safety::{SafetyConfig, SafetyConfigError, SafetyFilter, Workspace};
pub use service::{Teleop, TeleopConfig};
