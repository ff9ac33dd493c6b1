//! Reading an episode file through its MCAP index, never the whole file: the summary (footer →
//! summary section), then single chunks by offset, decompressed on demand and kept in a small
//! cache so that playback reads each chunk once. The bytes come from a [`ReadAt`], a local file
//! or a dataset service on another machine, so the dashboard reads remote episodes the same way.
//!
//! No HTTP here: failures are [`IndexError`]s with their causes, which the dashboard's API turns
//! into its answers (`crate::error`).

use std::collections::{BTreeMap, VecDeque};
use std::io::SeekFrom;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, PoisonError};

use mcap::McapError;
use mcap::records::{ChunkIndex, Record};
use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};

/// Why an episode file could not be read through its index.
#[derive(Debug, thiserror::Error)]
pub enum IndexError {
    /// A local file could not be opened or read.
    #[error("{op} {}: {source}", .path.display())]
    Io {
        op: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    /// The dataset service holding the file did not give its bytes (`key`: the file's key).
    #[error("{key}: {source}")]
    Remote {
        key: String,
        source: taco_bus::DatasetError,
    },
    /// The bytes are not a readable MCAP file: `what` failed.
    #[error("{what}: {source}")]
    Mcap { what: String, source: McapError },
    /// The file is there but cannot be read (no summary, cut short, an index pointing wrong).
    #[error("{0}")]
    Broken(String),
}

impl IndexError {
    fn io(op: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.to_owned();
        move |source| Self::Io { op, path, source }
    }

    fn mcap(what: impl Into<String>) -> impl FnOnce(McapError) -> Self {
        let what = what.into();
        move |source| Self::Mcap { what, source }
    }
}

/// Random access to the bytes of one file.
pub trait ReadAt: Send + Sync {
    /// The file's length, bytes.
    fn byte_len(&self) -> Result<u64, IndexError>;
    /// `len` bytes from `offset` (fewer only at the end of the file).
    fn read_at(&self, offset: u64, len: u64) -> Result<Vec<u8>, IndexError>;
}

/// A local file. Its size and modification time are taken from the open handle, so a cache
/// key made from them names exactly the content read.
#[derive(Debug)]
pub struct LocalFile {
    file: std::fs::File,
    path: PathBuf,
    pub bytes: u64,
    pub mtime_ns: u128,
}

impl LocalFile {
    pub fn open(path: &Path) -> Result<Self, IndexError> {
        let file = std::fs::File::open(path).map_err(IndexError::io("opening", path))?;
        let meta = file.metadata().map_err(IndexError::io("reading", path))?;
        let mtime_ns = meta
            .modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map_or(0, |d| d.as_nanos());
        Ok(Self {
            file,
            path: path.to_owned(),
            bytes: meta.len(),
            mtime_ns,
        })
    }
}

impl ReadAt for LocalFile {
    fn byte_len(&self) -> Result<u64, IndexError> {
        Ok(self.bytes)
    }

    fn read_at(&self, offset: u64, len: u64) -> Result<Vec<u8>, IndexError> {
        use std::os::unix::fs::FileExt as _;
        // Lengths come from the file itself: never allocate past its end.
        let len = len.min(self.bytes.saturating_sub(offset));
        let mut buf = vec![0; usize::try_from(len).unwrap_or(usize::MAX).min(1 << 30)];
        let mut done = 0;
        while done < buf.len() {
            match self.file.read_at(&mut buf[done..], offset + done as u64) {
                Ok(0) => break,
                Ok(n) => done += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(IndexError::io("reading", &self.path)(e)),
            }
        }
        buf.truncate(done);
        Ok(buf)
    }
}

/// One message of a decoded chunk.
#[derive(Debug, Clone)]
pub struct Msg {
    pub channel_id: u16,
    pub sequence: u32,
    pub log_time_ns: u64,
    pub publish_time_ns: u64,
    pub data: Arc<[u8]>,
}

/// A channel of the file.
#[derive(Debug, Clone)]
pub struct Channel {
    pub id: u16,
    pub topic: String,
    /// The schema name (`taco.RobotState`, `foxglove.RawImage`…).
    pub schema: String,
    pub messages: u64,
    pub metadata: BTreeMap<String, String>,
}

/// The index of one finished episode file.
#[derive(Debug)]
pub struct McapIndex {
    pub bytes: u64,
    pub start_ns: u64,
    pub end_ns: u64,
    pub channels: BTreeMap<u16, Channel>,
    /// Chunks sorted by their first message time.
    chunks: Vec<ChunkIndex>,
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
}

fn broken(what: impl std::fmt::Display) -> IndexError {
    IndexError::Broken(what.to_string())
}

/// Evenly spread picks of `k` out of `items` (all when `k ≥ len`).
pub fn spread<T: Copy>(items: &[T], k: usize) -> Vec<T> {
    if k >= items.len() {
        return items.to_vec();
    }
    let k = k.max(1);
    (0..k).map(|i| items[i * items.len() / k]).collect()
}

/// The footer (record and magic) at the end of a file, bytes.
const FOOTER_BYTES: u64 = 1 + 8 + 20 + 8;

/// Checks the lengths inside the summary section's records before the parser reads them (it
/// allocates what a damaged string length claims). A file without a footer or summary is
/// left to the parser to refuse.
fn check_summary(file: &dyn ReadAt, bytes: u64) -> Result<(), IndexError> {
    let Some(footer_at) = bytes.checked_sub(FOOTER_BYTES) else {
        return Ok(());
    };
    let footer = file.read_at(footer_at, FOOTER_BYTES)?;
    if footer.len() as u64 != FOOTER_BYTES || footer[0] != mcap::records::op::FOOTER {
        return Ok(());
    }
    let mut start = [0u8; 8];
    start.copy_from_slice(&footer[9..17]);
    let start = u64::from_le_bytes(start);
    if start == 0 || start >= footer_at {
        return Ok(());
    }
    let summary = file.read_at(start, (footer_at - start).min(256 << 20))?;
    taco_dataset::mcap_guard::check_records(&summary, 0)
        .map(|_| ())
        .map_err(|e| broken(format!("damaged summary: {e}")))
}

/// Message times read per chunk: (the chunk's position among its channel's chunks, times).
pub type TimeRuns = Vec<(usize, Vec<u64>)>;

impl McapIndex {
    /// Reads the footer, the summary section and the metadata records. A file without a summary
    /// (a `.partial` being written, or cut short by a crash) is `Broken`.
    pub fn read(file: &dyn ReadAt) -> Result<Self, IndexError> {
        let bytes = file.byte_len()?;
        check_summary(file, bytes)?;
        let mut reader =
            SummaryReader::new_with_options(SummaryReaderOptions::default().with_file_size(bytes));
        let mut pos = 0u64;
        while let Some(event) = reader.next_event() {
            match event.map_err(IndexError::mcap("not a complete MCAP file"))? {
                SummaryReadEvent::ReadRequest(need) => {
                    let got = file.read_at(pos, need as u64)?;
                    reader.insert(got.len()).copy_from_slice(&got);
                    reader.notify_read(got.len());
                    pos += got.len() as u64;
                }
                SummaryReadEvent::SeekRequest(to) => {
                    pos = match to {
                        SeekFrom::Start(p) => p,
                        SeekFrom::End(d) => bytes.saturating_add_signed(d),
                        SeekFrom::Current(d) => pos.saturating_add_signed(d),
                    };
                    reader.notify_seeked(pos);
                }
            }
        }
        let summary = reader
            .finish()
            .ok_or_else(|| broken("the file has no summary (still being written, or cut short)"))?;
        let counts = summary
            .stats
            .as_ref()
            .map(|s| s.channel_message_counts.clone())
            .unwrap_or_default();
        let channels = summary
            .channels
            .iter()
            .map(|(&id, c)| {
                let schema = c
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default();
                let ch = Channel {
                    id,
                    topic: c.topic.clone(),
                    schema,
                    messages: counts.get(&id).copied().unwrap_or(0),
                    metadata: c.metadata.clone(),
                };
                (id, ch)
            })
            .collect();
        let mut chunks = summary.chunk_indexes.clone();
        chunks.sort_by_key(|c| (c.message_start_time, c.chunk_start_offset));
        let (start_ns, end_ns) = summary
            .stats
            .as_ref()
            .map(|s| (s.message_start_time, s.message_end_time))
            .unwrap_or_default();
        let mut metadata = BTreeMap::new();
        for index in &summary.metadata_indexes {
            let buf = file.read_at(index.offset, index.length.min(64 << 20))?;
            taco_dataset::reader::metadata_from(&buf, &mut metadata);
        }
        Ok(Self {
            bytes,
            start_ns,
            end_ns,
            channels,
            chunks,
            metadata,
        })
    }

    /// The channel of `topic`.
    pub fn channel(&self, topic: &str) -> Option<&Channel> {
        self.channels.values().find(|c| c.topic == topic)
    }

    /// Number of chunks.
    pub fn chunk_count(&self) -> usize {
        self.chunks.len()
    }

    /// Chunks (their positions in time order) holding messages of any of `channels` and
    /// overlapping `[from_ns, to_ns]`.
    pub fn chunks_with(&self, channels: &[u16], from_ns: u64, to_ns: u64) -> Vec<usize> {
        self.chunks
            .iter()
            .enumerate()
            .filter(|(_, c)| c.message_end_time >= from_ns && c.message_start_time <= to_ns)
            .filter(|(_, c)| {
                // A writer without message indexes: every chunk may hold anything.
                c.message_index_offsets.is_empty()
                    || channels
                        .iter()
                        .any(|id| c.message_index_offsets.contains_key(id))
            })
            .map(|(i, _)| i)
            .collect()
    }

    /// The chunks holding `channel` whose first message is at or before `t_ns`, newest first:
    /// where the message at or just before `t_ns` is.
    pub fn chunks_before(&self, channel: u16, t_ns: u64) -> impl Iterator<Item = usize> + '_ {
        let end = self
            .chunks
            .partition_point(|c| c.message_start_time <= t_ns);
        (0..end).rev().filter(move |&i| {
            let c = &self.chunks[i];
            c.message_index_offsets.is_empty() || c.message_index_offsets.contains_key(&channel)
        })
    }

    /// The chunks holding `channel` that start after `t_ns`, oldest first.
    pub fn chunks_after(&self, channel: u16, t_ns: u64) -> impl Iterator<Item = usize> + '_ {
        let start = self
            .chunks
            .partition_point(|c| c.message_start_time <= t_ns);
        (start..self.chunks.len()).filter(move |&i| {
            let c = &self.chunks[i];
            c.message_index_offsets.is_empty() || c.message_index_offsets.contains_key(&channel)
        })
    }

    /// Where chunk `i`'s message index of `channel` starts, and the bytes from there to the end
    /// of the chunk's message indexes.
    pub fn message_index_span(&self, i: usize, channel: u16) -> Option<(u64, u64)> {
        let c = self.chunks.get(i)?;
        let start = *c.message_index_offsets.get(&channel)?;
        let end = c
            .chunk_start_offset
            .checked_add(c.chunk_length)?
            .checked_add(c.message_index_length)?;
        (end > start).then(|| (start, (end - start).min(64 << 20)))
    }

    /// Decompresses chunk `i` into its messages.
    pub fn decode_chunk(&self, file: &dyn ReadAt, i: usize) -> Result<Vec<Msg>, IndexError> {
        let c = self
            .chunks
            .get(i)
            .ok_or_else(|| broken(format!("chunk {i} is not in the index")))?;
        // The record is opcode (1) + length (8) + body.
        let start = c
            .chunk_start_offset
            .checked_add(9)
            .ok_or_else(|| broken("a chunk offset overflows"))?;
        let body = file.read_at(start, c.chunk_length.saturating_sub(9))?;
        if (body.len() as u64) < c.chunk_length.saturating_sub(9) {
            return Err(broken(format!(
                "chunk at {} runs past the end of the file",
                c.chunk_start_offset
            )));
        }
        let at = || IndexError::mcap(format!("chunk at {}", c.chunk_start_offset));
        // Lengths the parser would allocate for are checked against the chunk first.
        taco_dataset::mcap_guard::check_body(mcap::records::op::CHUNK, &body)
            .map_err(|e| broken(format!("chunk at {}: {e}", c.chunk_start_offset)))?;
        let (header, data) = match mcap::read::parse_record(mcap::records::op::CHUNK, &body) {
            Ok(Record::Chunk { header, data }) => (header, data),
            Ok(_) => return Err(broken("the chunk index points at something else")),
            Err(e) => return Err(at()(e)),
        };
        let mut out = Vec::new();
        let reader = mcap::read::ChunkReader::new(header, &data).map_err(at())?;
        for record in reader {
            match record.map_err(at())? {
                Record::Message { header, data } => out.push(Msg {
                    channel_id: header.channel_id,
                    sequence: header.sequence,
                    log_time_ns: header.log_time,
                    publish_time_ns: header.publish_time,
                    data: Arc::from(data.as_ref()),
                }),
                _ => continue,
            }
        }
        Ok(out)
    }

    /// The log times of every message of `channel`, from the message indexes after each chunk
    /// (no chunk is decompressed), one run per chunk read with its position among the
    /// channel's chunks; at most `max_chunks` chunks are read, evenly spread (the flag says
    /// whether all were).
    pub fn message_times(
        &self,
        file: &dyn ReadAt,
        channel: u16,
        max_chunks: usize,
    ) -> Result<(TimeRuns, bool), IndexError> {
        let all: Vec<usize> = self.chunks_with(&[channel], 0, u64::MAX);
        let positions: Vec<usize> = (0..all.len()).collect();
        let picked = spread(&positions, max_chunks);
        let mut runs = Vec::with_capacity(picked.len());
        for &pos in &picked {
            let Some((offset, len)) = self.message_index_span(all[pos], channel) else {
                continue;
            };
            let buf = file.read_at(offset, len)?;
            for record in mcap::read::LinearReader::sans_magic(&buf) {
                match record {
                    Ok(Record::MessageIndex(ix)) if ix.channel_id == channel => {
                        let mut times: Vec<u64> = ix.records.iter().map(|r| r.log_time).collect();
                        times.sort_unstable();
                        runs.push((pos, times));
                        break;
                    }
                    Ok(_) => continue,
                    Err(_) => break,
                }
            }
        }
        Ok((runs, picked.len() == all.len()))
    }
}

/// Recently decoded chunks, shared by every request (playback asks for neighbouring frames of
/// the same chunk many times). Bounded by count and by bytes.
#[derive(Debug, Default)]
pub struct ChunkCache {
    inner: Mutex<ChunkCacheInner>,
}

#[derive(Debug, Default)]
struct ChunkCacheInner {
    /// Oldest first.
    entries: VecDeque<CachedChunk>,
    bytes: usize,
}

/// One decoded chunk: (file key, chunk), its messages, their size.
#[derive(Debug)]
struct CachedChunk {
    key: (String, usize),
    msgs: Arc<Vec<Msg>>,
    bytes: usize,
}

/// Most bytes of decoded chunks kept.
const CHUNK_CACHE_BYTES: usize = 256 << 20;

impl ChunkCache {
    /// Chunk `i` of the file `key` (a name that changes when the file does), decoded once.
    pub fn get(
        &self,
        key: &str,
        index: &McapIndex,
        file: &dyn ReadAt,
        i: usize,
    ) -> Result<Arc<Vec<Msg>>, IndexError> {
        let k = (key.to_owned(), i);
        {
            let mut inner = self.inner.lock().unwrap_or_else(PoisonError::into_inner);
            if let Some(pos) = inner.entries.iter().position(|e| e.key == k)
                && let Some(entry) = inner.entries.remove(pos)
            {
                let msgs = Arc::clone(&entry.msgs);
                inner.entries.push_back(entry);
                return Ok(msgs);
            }
        }
        let msgs = Arc::new(index.decode_chunk(file, i)?);
        let size: usize = msgs.iter().map(|m| m.data.len() + 48).sum();
        let mut inner = self.inner.lock().unwrap_or_else(PoisonError::into_inner);
        inner.bytes += size;
        inner.entries.push_back(CachedChunk {
            key: k,
            msgs: Arc::clone(&msgs),
            bytes: size,
        });
        while inner.bytes > CHUNK_CACHE_BYTES && inner.entries.len() > 1 {
            if let Some(e) = inner.entries.pop_front() {
                inner.bytes -= e.bytes;
            }
        }
        Ok(msgs)
    }
}

#[cfg(test)]
mod tests {
    use taco_dataset::{DatasetLayout, EpisodeId, EpisodeWriter};
    use taco_proto::{RawImage, WireMessage as _, examples};

    use super::*;

    /// The index reads chunks itself: lz4 ones (the compression probe's middle choice) decode
    /// like zstd and plain ones.
    #[test]
    fn lz4_chunks_decode_through_the_index() {
        let dir = tempfile::tempdir().unwrap();
        let layout = DatasetLayout::new(dir.path(), "play").unwrap();
        let id = EpisodeId::new(1_797_206_400_000_000_000, "r1", 1).unwrap();
        let mut w = EpisodeWriter::create_with(&layout, &id, Some(mcap::Compression::Lz4)).unwrap();
        let frame = examples::raw_depth(640, 480).encode().unwrap();
        for i in 0..20u64 {
            let ns = 1_000 + i * 33_333_333;
            w.write(
                "taco/r1/camera/static/depth",
                RawImage::ENCODING,
                ns,
                ns,
                i,
                &frame,
            )
            .unwrap();
        }
        let done = w.finish(BTreeMap::new()).unwrap();
        let file = LocalFile::open(&done.path).unwrap();
        let index = McapIndex::read(&file).unwrap();
        assert!(index.chunk_count() > 1);
        let mut msgs = Vec::new();
        for i in 0..index.chunk_count() {
            msgs.extend(index.decode_chunk(&file, i).unwrap());
        }
        assert_eq!(msgs.len(), 20);
        assert!(msgs.iter().all(|m| *m.data == frame[..]));
        assert_eq!(msgs[19].sequence, 19);
    }
}
