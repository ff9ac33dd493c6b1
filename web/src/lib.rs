//! The taco browser dashboard: axum server with an embedded front end.
//!
//! Not built yet: this crate is a placeholder in the workspace so that the crate map and the
//! dependency rules hold from the start. Its work is issue 8; `taco` reports the
//! subcommand as not available until then.
