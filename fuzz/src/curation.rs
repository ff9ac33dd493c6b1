//! Curation edits (`taco/curation/<dataset>` and the dashboard's PATCH, both through
//! [`DatasetFiles::curate`]): the input is a `taco.CurationEdit` payload, applied to a scratch
//! copy of the dataset that keeps every accepted edit. An accepted edit must leave a sidecar
//! that reads back as the JSON returned, and the episode in the catalog.

use std::sync::OnceLock;

use taco_collector::dataset_service::DatasetFiles;
use taco_dataset::{DatasetLayout, EpisodeId, Sidecar};
use taco_proto::{CurationEdit, WireMessage};

use crate::fixture::{DATASET, scratch};

fn files() -> &'static DatasetFiles {
    static FILES: OnceLock<DatasetFiles> = OnceLock::new();
    FILES.get_or_init(|| {
        let layout = DatasetLayout::new(&scratch(), DATASET)
            .unwrap_or_else(|e| panic!("fuzz fixture: the layout: {e}"));
        DatasetFiles::new(layout)
    })
}

pub fn run(data: &[u8]) {
    let Ok(edit) = CurationEdit::decode(data) else {
        return;
    };
    let files = files();
    let Ok(json) = files.curate(&edit) else {
        return;
    };
    let id: EpisodeId = edit
        .episode_id
        .parse()
        .unwrap_or_else(|e| panic!("{:?} was curated: {e}", edit.episode_id));
    let sidecar = Sidecar::read(&files.layout().sidecar(&id))
        .unwrap_or_else(|e| panic!("the curated sidecar of {id} does not read: {e}"))
        .unwrap_or_else(|| panic!("the curated sidecar of {id} is missing"));
    let returned: Sidecar = serde_json::from_slice(&json)
        .unwrap_or_else(|e| panic!("the returned sidecar of {id} does not parse: {e}"));
    assert_eq!(
        returned, sidecar,
        "{id}: the returned and the written sidecar differ"
    );
    assert!(
        files
            .catalog()
            .episodes
            .iter()
            .any(|e| e.episode_id == id.to_string()),
        "{id} left the catalog after an edit"
    );
}
