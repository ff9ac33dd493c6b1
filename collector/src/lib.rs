//! Crash-safe MCAP recording, cadence statistics, 30 to 15 Hz derivation and the dataset service.
//!
//! Not built yet: this crate is a placeholder in the workspace so that the crate map and the
//! dependency rules hold from the start. Its work is issue 5; `taco` reports the
//! subcommand as not available until then.
