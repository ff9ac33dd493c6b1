//! Tabletop simulator of the TACO-RL play table: kinematics, interaction rules, renderer, scripted operator, task oracle and evaluation harness.
//!
//! Not built yet: this crate is a placeholder in the workspace so that the crate map and the
//! dependency rules hold from the start. Its work is issue 3; `taco` reports the
//! subcommand as not available until then.
