//! Serves taco checkpoints to robots over Zenoh, closed loop or request/reply.
//!
//! Not built yet: this crate is a placeholder in the workspace so that the crate map and the
//! dependency rules hold from the start. Its work is issue 7; `taco` reports the
//! subcommand as not available until then.
