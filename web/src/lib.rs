//! The taco browser dashboard (`taco web`): an axum server with its front end embedded in the
//! binary (plain JS, no CDN: it works offline).
//!
//! - [`store`]: where episodes come from — a local dataset root, or dataset services over
//!   Zenoh (`--remote`).
//! - [`mcap_index`]: episode files read through their MCAP index, one chunk at a time.
//! - [`episodes`]: the browser's rows, an episode's detail, series, frames and curation.
//! - [`frames`]: recorded frames (RGB, depth colour-mapped) as JPEGs.
//! - [`live`]: the newest status and frame of every robot and policy, for the live view.
//! - [`runs`]: training runs (metrics, checkpoints) and evaluation results; [`reports`]:
//!   `taco experiment` reports and their plots.
//! - [`xr`]: the WebXR teleop link: a headset's browser streams its controller to the bus.
//! - [`app`]: the routes and the guard (loopback by default, tokens, host check).
//! - [`node`]: `taco web`'s flags, the server and its subscriptions.
//! - [`tls`]: `--tls`: the persisted self-signed certificate for the LAN and its listener.

pub mod app;
pub mod episodes;
pub mod error;
pub mod foxglove;
pub mod frames;
pub mod live;
pub mod mcap_index;
pub mod node;
pub mod reports;
pub mod runs;
pub mod store;
pub mod tls;
pub mod xr;

pub use error::ApiError;
pub use node::{Dashboard, WebArgs, WebError};
