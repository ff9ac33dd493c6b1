//! Episode files of taco: ids, the layout of a dataset on disk (DESIGN.md §6), raw episode
//! MCAP files, their sidecars, cadence reports and salvage after a crash.
//!
//! - [`episode_id`]: stable, time-sortable episode ids; [`layout`]: where each file lives.
//! - [`episode::EpisodeWriter`]: wire bytes verbatim into a raw MCAP (`.partial` until
//!   complete, flushed and synced on demand).
//! - [`recording::EpisodeRecording`]: one episode from its start record to its sidecar, shared
//!   by the collector and the simulator's generator.
//! - [`salvage`]: a `.partial` left by a crash → a valid, `incomplete` episode.
//! - [`cadence`]: achieved rates, drops, gaps and camera skew from message stamps; [`clock`]:
//!   producer clocks that disagree with the recorder's, found and mapped.
//! - [`compression`]: chunk compression per file, chosen from per-channel measurements.
//! - [`derived`]: what a derived episode file holds, and `stats.json`.
//! - [`reader`]: summaries and metadata records of files of any size, by seeking.
//! - [`sidecar`]: `meta/<id>.json`, written atomically.

pub mod cadence;
pub mod clock;
pub mod compression;
pub mod derived;
pub mod episode;
pub mod episode_id;
pub mod frames;
pub mod layout;
pub mod mcap_guard;
pub mod reader;
pub mod recording;
pub mod salvage;
pub mod sidecar;

pub use episode::{EpisodeError, EpisodeWriter, FinishedEpisode};
pub use episode_id::{EpisodeId, EpisodeIdError};
pub use layout::DatasetLayout;
pub use sidecar::{Sidecar, SidecarError};
