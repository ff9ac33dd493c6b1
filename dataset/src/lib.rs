//! Episode files of taco: ids, the layout of a dataset on disk, sidecars, catalog and readers.
//!
//! What exists so far: stable, time-sortable episode ids and the directory layout of
//! DESIGN.md §6. Sidecars, MCAP readers and the catalog come with the collector (issue 5).

pub mod episode_id;
pub mod layout;

pub use episode_id::{EpisodeId, EpisodeIdError};
pub use layout::DatasetLayout;
