//! The dataset service's requests (`taco/datasets/<dataset>/**`), through the node's own
//! dispatch ([`taco_collector::dataset_node::answer`]): the key after the prefix, then a `0`
//! byte, then the range — `0` and a `taco.FileRange` payload, or `1` and two little-endian
//! u64s (offset, len) as the `?offset=N;len=M` parameters give them, unchecked. A file answer
//! must be exactly those bytes of a file inside the dataset folder.

use std::sync::OnceLock;

use taco_collector::dataset_node::{Answer, answer};
use taco_collector::dataset_service::{DatasetFiles, dataset_path};
use taco_dataset::DatasetLayout;
use taco_proto::{FileRange, WireMessage};

use crate::fixture::{DATASET, recorded};

fn files() -> &'static DatasetFiles {
    static FILES: OnceLock<DatasetFiles> = OnceLock::new();
    FILES.get_or_init(|| {
        let layout = DatasetLayout::new(recorded(), DATASET)
            .unwrap_or_else(|e| panic!("fuzz fixture: the layout: {e}"));
        DatasetFiles::new(layout)
    })
}

fn range_of(payload: &[u8]) -> Option<FileRange> {
    match payload.split_first()? {
        (0, p) => FileRange::decode(p).ok(),
        (1, p) if p.len() >= 16 => {
            let word = |i: usize| {
                let mut b = [0u8; 8];
                b.copy_from_slice(&p[i..i + 8]);
                u64::from_le_bytes(b)
            };
            Some(FileRange {
                offset: word(0),
                len: word(8),
            })
        }
        _ => None,
    }
}

pub fn run(data: &[u8]) {
    let (item, payload) = crate::split_text(data);
    let range = range_of(payload);
    let files = files();
    let Ok(answer) = answer(files, Some(item), range) else {
        return;
    };
    let Answer::Bytes(encoding, bytes) = answer else {
        return;
    };
    if let Some(id) = item.strip_prefix("sidecar/") {
        assert_eq!(encoding, "application/json");
        assert!(
            serde_json::from_slice::<serde_json::Value>(&bytes).is_ok(),
            "the sidecar of {id:?} is not JSON"
        );
        return;
    }
    let rel = item
        .strip_prefix("file/")
        .unwrap_or_else(|| panic!("{item:?} answered with bytes"));
    let range = range.unwrap_or_else(|| panic!("{item:?} answered without a range"));
    let path = dataset_path(files.layout(), rel).unwrap_or_else(|e| panic!("{rel:?}: {e}"));
    let real = std::fs::canonicalize(&path).unwrap_or_else(|e| panic!("{path:?}: {e}"));
    let dir = std::fs::canonicalize(files.layout().dir()).unwrap_or_else(|e| panic!("{e}"));
    assert!(
        real.starts_with(&dir),
        "{rel:?} served {real:?}, outside {dir:?}"
    );
    let whole = std::fs::read(&real).unwrap_or_else(|e| panic!("{real:?}: {e}"));
    let from = usize::try_from(range.offset).map_or(whole.len(), |o| o.min(whole.len()));
    let to = usize::try_from(range.len)
        .ok()
        .and_then(|l| from.checked_add(l))
        .map_or(whole.len(), |t| t.min(whole.len()));
    assert_eq!(
        bytes,
        whole[from..to],
        "{rel:?} {range:?}: not the file's bytes"
    );
}
