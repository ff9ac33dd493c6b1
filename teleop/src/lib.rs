//! VR controller to absolute end-effector targets: calibration, clutch and the safety filter shared with the policy server.
//!
//! Not built yet: this crate is a placeholder in the workspace so that the crate map and the
//! dependency rules hold from the start. Its work is issue 4; `taco` reports the
//! subcommand as not available until then.
