//! Reading episode files without loading them: the summary (channels, counts, indexes) and the
//! metadata records, by seeking to them. For files of any size (a one-hour episode is GBs).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader};

/// Why a file's summary or records could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("{op} {path}: {source}")]
    Io {
        op: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not a complete MCAP file: {source}")]
    Mcap {
        path: PathBuf,
        #[source]
        source: mcap::McapError,
    },
}

/// The summary section of a finished MCAP file; `None` when it has none (a `.partial`).
pub fn summary(path: &Path) -> Result<Option<mcap::Summary>, ReadError> {
    let io = |op: &'static str| {
        let path = path.to_owned();
        move |source| ReadError::Io { op, path, source }
    };
    let mut file = File::open(path).map_err(io("opening"))?;
    let mut reader = SummaryReader::new();
    while let Some(event) = reader.next_event() {
        match event.map_err(|source| ReadError::Mcap {
            path: path.to_owned(),
            source,
        })? {
            SummaryReadEvent::ReadRequest(need) => {
                let n = file.read(reader.insert(need)).map_err(io("reading"))?;
                reader.notify_read(n);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let pos = file.seek(to).map_err(io("seeking in"))?;
                reader.notify_seeked(pos);
            }
        }
    }
    Ok(reader.finish())
}

/// The metadata records in `buf` (the bytes a metadata index points at) into `out`, name →
/// key/values. Their lengths are checked before parsing (a damaged record is left out), and
/// reading stops at the first error: the reader yields the same error again and again, and a
/// loop that skipped errors once ran for ever (found by the mcap_index fuzz target).
pub fn metadata_from(buf: &[u8], out: &mut BTreeMap<String, BTreeMap<String, String>>) {
    if crate::mcap_guard::check_records(buf, 0).is_err() {
        return;
    }
    for record in mcap::read::LinearReader::sans_magic(buf) {
        match record {
            Ok(mcap::records::Record::Metadata(m)) => {
                out.insert(m.name, m.metadata);
            }
            Ok(_) => {}
            Err(_) => break,
        }
    }
}

/// Every metadata record of a finished file (name → key/values), read through the summary's
/// index: only the records themselves are read.
pub fn metadata_records(
    path: &Path,
) -> Result<BTreeMap<String, BTreeMap<String, String>>, ReadError> {
    let Some(summary) = summary(path)? else {
        return Ok(BTreeMap::new());
    };
    let io = |op: &'static str| {
        let path = path.to_owned();
        move |source| ReadError::Io { op, path, source }
    };
    let mut file = File::open(path).map_err(io("opening"))?;
    let mut out = BTreeMap::new();
    for index in &summary.metadata_indexes {
        file.seek(SeekFrom::Start(index.offset))
            .map_err(io("seeking in"))?;
        let mut buf = vec![0; usize::try_from(index.length).unwrap_or(0).min(64 << 20)];
        file.read_exact(&mut buf).map_err(io("reading"))?;
        metadata_from(&buf, &mut out);
    }
    Ok(out)
}
