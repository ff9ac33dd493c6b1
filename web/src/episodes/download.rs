//! An episode's raw MCAP file for download, so that it can be opened in Foxglove ("Open local
//! file") or Rerun (`rerun FILE.mcap`) from any machine that reaches the dashboard: the file
//! is read through the same store as everything else (locally, or byte ranges from a dataset
//! service with `--remote`), a piece at a time, never whole in memory.

use std::sync::Arc;

use futures_util::Stream;

use crate::error::ApiError;
use crate::mcap_index::ReadAt;

use super::{Episodes, View};

/// Bytes read per piece of a download.
pub const PIECE_BYTES: u64 = 1 << 20;

/// A raw file ready to stream: what to read, its length and the name to save it under.
pub struct RawFile {
    pub file: Arc<dyn ReadAt>,
    pub bytes: u64,
    /// `<episode id>.mcap`.
    pub name: String,
}

impl std::fmt::Debug for RawFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RawFile")
            .field("bytes", &self.bytes)
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

impl Episodes {
    /// The raw recording of one episode; `Broken` while it is still being written (a
    /// `.partial` file has no summary yet and may grow).
    pub fn raw_file(self: &Arc<Self>, dataset: &str, id: &str) -> Result<RawFile, ApiError> {
        let listed = self.listed(dataset, id)?;
        if listed.partial {
            return Err(ApiError::Broken(format!(
                "{} is still being recorded (or was never finished)",
                listed.id
            )));
        }
        let opened = self.store.open(dataset, &View::Raw.rel(&listed.id))?;
        let bytes = opened.file.byte_len()?;
        Ok(RawFile {
            file: opened.file,
            bytes,
            name: format!("{}.mcap", listed.id),
        })
    }
}

impl RawFile {
    /// The file's bytes in pieces of [`PIECE_BYTES`], each read on a blocking thread when the
    /// previous one has been sent (a slow client holds one piece, not the file). A read that
    /// fails ends the stream with the error, which cuts the response short: the client sees a
    /// truncated download (its length is announced), never a file that looks complete.
    pub fn pieces(self) -> impl Stream<Item = Result<Vec<u8>, std::io::Error>> + Send {
        futures_util::stream::try_unfold(
            (self.file, 0u64, self.bytes),
            |(file, at, end)| async move {
                if at >= end {
                    return Ok(None);
                }
                let n = (end - at).min(PIECE_BYTES);
                let reader = Arc::clone(&file);
                let piece = tokio::task::spawn_blocking(move || reader.read_at(at, n))
                    .await
                    .map_err(std::io::Error::other)?
                    .map_err(std::io::Error::other)?;
                if piece.is_empty() {
                    return Err(std::io::Error::new(
                        std::io::ErrorKind::UnexpectedEof,
                        format!("the file ended at byte {at} of {end}"),
                    ));
                }
                let next = at + piece.len() as u64;
                Ok(Some((piece, (file, next, end))))
            },
        )
    }
}
