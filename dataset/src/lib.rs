//! Episode files of taco: ids, the layout of a dataset on disk, raw episode MCAP files;
//! later sidecars, catalog and readers.
//!
//! What exists so far: stable, time-sortable episode ids, the directory layout of
//! DESIGN.md §6, and [`episode::EpisodeWriter`], which writes wire bytes verbatim into a raw
//! MCAP episode (`.partial` until complete). Sidecars, salvage, readers and the catalog come
//! with the collector (issue 5).

pub mod episode;
pub mod episode_id;
pub mod layout;

pub use episode::{EpisodeError, EpisodeWriter, FinishedEpisode};
pub use episode_id::{EpisodeId, EpisodeIdError};
pub use layout::DatasetLayout;
