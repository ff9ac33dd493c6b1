//! Salvage of a damaged `.partial` (what `taco collect` does at start-up with the files a
//! crash left): the input is the partial's bytes. A salvage that succeeds must leave a
//! complete MCAP whose messages all read and a sidecar that reads; each input starts from an
//! empty `raw/`.

use std::path::PathBuf;
use std::sync::{Mutex, OnceLock, PoisonError};

use taco_dataset::salvage::salvage;
use taco_dataset::{DatasetLayout, EpisodeId, Sidecar};

use crate::fixture::DATASET;

struct Place {
    layout: DatasetLayout,
    id: EpisodeId,
}

fn place() -> &'static Mutex<Place> {
    static PLACE: OnceLock<Mutex<Place>> = OnceLock::new();
    PLACE.get_or_init(|| {
        let root: PathBuf = tempfile::tempdir()
            .unwrap_or_else(|e| panic!("fuzz fixture: a temporary folder: {e}"))
            .keep();
        let layout = DatasetLayout::new(&root, DATASET)
            .unwrap_or_else(|e| panic!("fuzz fixture: the layout: {e}"));
        let id = EpisodeId::new(1_797_206_400_000_000_000, "r1", 1)
            .unwrap_or_else(|e| panic!("fuzz fixture: an episode id: {e}"));
        for dir in [layout.raw_dir(), layout.meta_dir()] {
            std::fs::create_dir_all(&dir)
                .unwrap_or_else(|e| panic!("fuzz fixture: creating {dir:?}: {e}"));
        }
        Mutex::new(Place { layout, id })
    })
}

fn clear(dir: &std::path::Path) {
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let _ = std::fs::remove_file(e.path());
    }
}

pub fn run(data: &[u8]) {
    let place = place().lock().unwrap_or_else(PoisonError::into_inner);
    let layout = &place.layout;
    for dir in [layout.raw_dir(), layout.meta_dir(), layout.trash_dir()] {
        clear(&dir);
    }
    let partial = layout.raw_partial(&place.id);
    std::fs::write(&partial, data).unwrap_or_else(|e| panic!("writing {partial:?}: {e}"));
    let Ok(saved) = salvage(layout, &partial, 1_797_206_500_000_000_000) else {
        return;
    };
    let bytes = std::fs::read(&saved.path).unwrap_or_else(|e| panic!("{:?}: {e}", saved.path));
    assert!(
        taco_dataset::reader::summary(&saved.path)
            .unwrap_or_else(|e| panic!("the salvaged file does not read: {e}"))
            .is_some(),
        "the salvaged file has no summary"
    );
    let stream = mcap::MessageStream::new(&bytes)
        .unwrap_or_else(|e| panic!("the salvaged file does not start as MCAP: {e}"));
    for m in stream {
        if let Err(e) = m {
            panic!("a message of the salvaged file does not read: {e}");
        }
    }
    Sidecar::read(&layout.sidecar(&saved.id))
        .unwrap_or_else(|e| panic!("the salvage's sidecar does not read: {e}"))
        .unwrap_or_else(|| panic!("the salvage wrote no sidecar"));
}
