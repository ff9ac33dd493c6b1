//! Live recording (crash-safe MCAP episodes with honest cadence) and derived datasets.
//!
//! - [`recorder`]: samples in, one MCAP per episode out, on a writer thread behind a bounded
//!   queue (capture never waits for the disk), flushed and synced at least once a second,
//!   with the cadence report and the sidecar on stop. No bus here: tests drive it directly.
//! - [`node`]: `taco collect`, the recorder on the bus (record events from teleop, salvage of
//!   a crash's `.partial` files at start, status and episode events).
//! - [`derive`](mod@derive): `taco derive`, raw episodes → resampled steps with relative actions and
//!   `stats.json`, incrementally. Pure file work, no bus.
//! - [`dataset_service`]: the answers of the dataset service (catalog, manifest with
//!   checksums, sidecars, file ranges) from the files; [`dataset_node`] puts them on
//!   `taco/datasets/<name>/**` and is the client; [`pull`] mirrors a dataset and resumes;
//!   [`checksum`] is their SHA-256.

pub mod checksum;
pub mod dataset_node;
pub mod dataset_service;
pub mod derive;
pub mod node;
pub mod pull;
pub mod recorder;

pub use node::{CollectArgs, CollectReport};
pub use recorder::{Finished, Recorder, RecorderConfig, RecorderError, RecorderStatus, Sample};
