//! Raw episode files: one MCAP per episode holding the wire bytes of every topic, verbatim,
//! under the schema of its encoding (DESIGN.md §6).
//!
//! What crosses the bus is what lands in the file: a sample's Zenoh key becomes the channel
//! topic, its encoding (`application/json;taco.RobotState`) picks the schema from
//! [`taco_proto::all_schemas`], and the bytes are not re-encoded. Per message,
//! `log_time` = when the recorder received it, `publish_time` = the producer's `stamp_ns`,
//! `sequence` = the producer's `seq` (DESIGN.md §5). Foxglove and Rerun open the files as they
//! are; so does the Python `mcap` package.
//!
//! A file is written as `raw/<id>.mcap.partial` and renamed to `raw/<id>.mcap` only once
//! complete (summary written and synced), so a finished name always means a complete file.
//! The collector flushes (and syncs) at least once a second, so a crash loses at most the
//! last second; [`crate::salvage`] turns a `.partial` left by a crash into a valid episode.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use taco_proto::Schema;

use crate::{DatasetLayout, EpisodeId};

/// MCAP chunk size (uncompressed): a few ticks of images, so a crash loses little.
const CHUNK_BYTES: u64 = 4 << 20;

/// Why an episode file could not be written.
#[derive(Debug, thiserror::Error)]
pub enum EpisodeError {
    #[error("{op} {path}: {source}")]
    Io {
        op: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("MCAP error in {path}: {source}")]
    Mcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error(transparent)]
    Id(#[from] crate::EpisodeIdError),
    #[error("no schema is known for encoding {0:?}")]
    UnknownEncoding(String),
    #[error("{0} already exists; episode files are never overwritten")]
    Exists(PathBuf),
}

/// Maps an I/O error on `path` to [`EpisodeError::Io`].
pub(crate) fn io_err(op: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> EpisodeError {
    let path = path.to_owned();
    move |source| EpisodeError::Io { op, path, source }
}

/// An MCAP error on `path`; an I/O error underneath (a full disk: "No space left on device")
/// is reported as such, not as the MCAP crate's generic "I/O error from writing".
pub(crate) fn mcap_error(path: &Path, source: mcap::McapError) -> EpisodeError {
    match source {
        mcap::McapError::Io(source) => EpisodeError::Io {
            op: "writing",
            path: path.to_owned(),
            source,
        },
        source => EpisodeError::Mcap {
            path: path.to_owned(),
            source,
        },
    }
}

/// The MCAP message encoding of a Zenoh encoding string (`application/json;…` → `json`).
pub fn message_encoding(encoding: &str) -> Option<&'static str> {
    let mime = encoding.split(';').next()?;
    Some(match mime {
        "application/json" => "json",
        "application/protobuf" => "protobuf",
        "application/cbor" => "cbor",
        _ => return None,
    })
}

/// The MCAP writer settings of every episode file (raw, salvaged, derived), with `compression`
/// for its chunks (see [`crate::compression`] for how a recording chooses).
pub fn write_options(compression: Option<mcap::Compression>) -> mcap::WriteOptions {
    // zstd and lz4 at their fastest level (1): rendered and depth images shrink ~10× under
    // zstd for about a millisecond per tick of sim images; the probe measures both on the
    // streams and picks. Single-threaded, so recording never competes with the robot for
    // cores.
    mcap::WriteOptions::new()
        .compression(compression)
        .compression_level(1)
        .compression_threads(0)
        .chunk_size(Some(CHUNK_BYTES))
        .library(concat!("taco ", env!("CARGO_PKG_VERSION")))
}

/// The channel metadata key that keeps a channel's Zenoh encoding
/// (`application/json;taco.RobotState`), so a file can be replayed onto the bus as it came.
pub const ZENOH_ENCODING_KEY: &str = "zenoh_encoding";

/// Writes one raw episode.
pub struct EpisodeWriter {
    partial: PathBuf,
    finished: PathBuf,
    /// Derived files may replace their previous version; raw episodes never.
    replace: bool,
    writer: mcap::Writer<BufWriter<File>>,
    /// A second handle on the file, to sync what [`EpisodeWriter::flush`] handed to the OS.
    sync: File,
    schemas: HashMap<&'static str, Schema>,
    schema_ids: HashMap<&'static str, u16>,
    channels: HashMap<(String, String), u16>,
    messages: u64,
}

impl std::fmt::Debug for EpisodeWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EpisodeWriter")
            .field("partial", &self.partial)
            .field("messages", &self.messages)
            .finish_non_exhaustive()
    }
}

/// A finished episode file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FinishedEpisode {
    pub path: PathBuf,
    pub messages: u64,
    pub bytes: u64,
}

impl EpisodeWriter {
    /// Starts `raw/<id>.mcap.partial` in `layout` (folders are created), zstd chunks.
    pub fn create(layout: &DatasetLayout, id: &EpisodeId) -> Result<Self, EpisodeError> {
        Self::create_with(layout, id, Some(mcap::Compression::Zstd))
    }

    /// [`EpisodeWriter::create`] with the chunk compression given.
    pub fn create_with(
        layout: &DatasetLayout,
        id: &EpisodeId,
        compression: Option<mcap::Compression>,
    ) -> Result<Self, EpisodeError> {
        let raw = layout.raw_dir();
        std::fs::create_dir_all(&raw).map_err(io_err("creating", &raw))?;
        let partial = layout.raw_partial(id);
        let finished = layout.raw(id);
        if finished.exists() {
            return Err(EpisodeError::Exists(finished));
        }
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(&partial)
            .map_err(io_err("creating", &partial))?;
        Self::open(file, partial, finished, false, compression)
    }

    /// Starts `<path>.partial` for a file that [`EpisodeWriter::finish`] renames over `path`
    /// (a derived episode, which can always be made again). A `.partial` left by an
    /// interrupted run is overwritten.
    pub fn create_replacing(path: &Path) -> Result<Self, EpisodeError> {
        let dir = path.parent().unwrap_or(Path::new("."));
        std::fs::create_dir_all(dir).map_err(io_err("creating", dir))?;
        let mut partial = path.as_os_str().to_owned();
        partial.push(".partial");
        let partial = PathBuf::from(partial);
        let file = File::create(&partial).map_err(io_err("creating", &partial))?;
        Self::open(
            file,
            partial,
            path.to_owned(),
            true,
            Some(mcap::Compression::Zstd),
        )
    }

    fn open(
        file: File,
        partial: PathBuf,
        finished: PathBuf,
        replace: bool,
        compression: Option<mcap::Compression>,
    ) -> Result<Self, EpisodeError> {
        let sync = file.try_clone().map_err(io_err("opening", &partial))?;
        let writer = write_options(compression)
            .create(BufWriter::new(file))
            .map_err(|source| mcap_error(&partial, source))?;
        Ok(Self {
            partial,
            finished,
            replace,
            writer,
            sync,
            schemas: taco_proto::all_schemas().into_iter().collect(),
            schema_ids: HashMap::new(),
            channels: HashMap::new(),
            messages: 0,
        })
    }

    fn mcap_err(&self) -> impl Fn(mcap::McapError) -> EpisodeError + '_ {
        |source| mcap_error(&self.partial, source)
    }

    fn channel(&mut self, topic: &str, encoding: &str) -> Result<u16, EpisodeError> {
        if let Some(id) = self.channels.get(&(topic.to_owned(), encoding.to_owned())) {
            return Ok(*id);
        }
        let (&enc_key, schema) = self
            .schemas
            .get_key_value(encoding)
            .ok_or_else(|| EpisodeError::UnknownEncoding(encoding.to_owned()))?;
        let msg_encoding = message_encoding(encoding)
            .ok_or_else(|| EpisodeError::UnknownEncoding(encoding.to_owned()))?;
        let schema_id = match self.schema_ids.get(enc_key) {
            Some(id) => *id,
            None => {
                let (name, enc, data) = (schema.name, schema.encoding, schema.data.clone());
                let id = self
                    .writer
                    .add_schema(name, enc, &data)
                    .map_err(self.mcap_err())?;
                self.schema_ids.insert(enc_key, id);
                id
            }
        };
        let id = self
            .writer
            .add_channel(
                schema_id,
                topic,
                msg_encoding,
                &BTreeMap::from([(ZENOH_ENCODING_KEY.to_owned(), encoding.to_owned())]),
            )
            .map_err(self.mcap_err())?;
        self.channels
            .insert((topic.to_owned(), encoding.to_owned()), id);
        Ok(id)
    }

    /// Appends one sample: its key, its encoding and its bytes as they were on the wire.
    pub fn write(
        &mut self,
        topic: &str,
        encoding: &str,
        log_time_ns: u64,
        publish_time_ns: u64,
        sequence: u64,
        payload: &[u8],
    ) -> Result<(), EpisodeError> {
        let channel_id = self.channel(topic, encoding)?;
        let header = mcap::records::MessageHeader {
            channel_id,
            // MCAP sequences are 32-bit; they wrap, as the format allows.
            sequence: sequence as u32,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        self.writer
            .write_to_known_channel(&header, payload)
            .map_err(self.mcap_err())?;
        self.messages += 1;
        Ok(())
    }

    /// Adds an attachment (a calibration, the configs in force).
    pub fn attach(
        &mut self,
        name: &str,
        media_type: &str,
        data: &[u8],
    ) -> Result<(), EpisodeError> {
        let attachment = mcap::Attachment {
            log_time: 0,
            create_time: 0,
            name: name.to_owned(),
            media_type: media_type.to_owned(),
            data: std::borrow::Cow::Borrowed(data),
        };
        self.writer.attach(&attachment).map_err(self.mcap_err())
    }

    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Writes a metadata record now (e.g. `episode_start`, so that a salvage knows whose
    /// episode it is).
    pub fn write_metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), EpisodeError> {
        let record = mcap::records::Metadata {
            name: name.to_owned(),
            metadata,
        };
        self.writer.write_metadata(&record).map_err(self.mcap_err())
    }

    /// Makes everything written so far durable: closes the current chunk (a reader, and a
    /// salvage after a crash, sees only whole chunks), flushes it to the OS and syncs the
    /// file's data. The collector calls it at least once a second.
    pub fn flush(&mut self) -> Result<(), EpisodeError> {
        self.writer.flush().map_err(self.mcap_err())?;
        self.sync
            .sync_data()
            .map_err(io_err("syncing", &self.partial))
    }

    /// Writes the `episode` metadata record and the summary, syncs, and renames the file to
    /// its final name.
    pub fn finish(
        self,
        metadata: BTreeMap<String, String>,
    ) -> Result<FinishedEpisode, EpisodeError> {
        self.finish_with_record("episode", metadata)
    }

    /// [`EpisodeWriter::finish`] with the closing metadata record named `record`.
    pub fn finish_with_record(
        mut self,
        record: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<FinishedEpisode, EpisodeError> {
        self.write_metadata(record, metadata)?;
        let bytes = close(self.writer, &self.partial)?;
        if self.replace {
            std::fs::rename(&self.partial, &self.finished)
                .map_err(io_err("renaming", &self.partial))?;
            sync_dir(self.finished.parent());
        } else {
            place(&self.partial, &self.finished)?;
        }
        Ok(FinishedEpisode {
            path: self.finished,
            messages: self.messages,
            bytes,
        })
    }
}

/// Writes the summary and footer, flushes and syncs the file at `path`; returns its size.
pub(crate) fn close(
    mut writer: mcap::Writer<BufWriter<File>>,
    path: &Path,
) -> Result<u64, EpisodeError> {
    writer.finish().map_err(|source| mcap_error(path, source))?;
    let file = writer
        .into_inner()
        .into_inner()
        .map_err(|e| e.into_error())
        .map_err(io_err("flushing", path))?;
    file.sync_all().map_err(io_err("syncing", path))?;
    Ok(file
        .metadata()
        .map_err(io_err("reading the size of", path))?
        .len())
}

/// Moves a complete file `from` to its final name `to`, never replacing `to`: a hard link
/// fails if the name exists, so a finished episode is never overwritten, even by one that
/// started before it was written. Then syncs the folder so the name survives a power cut.
pub(crate) fn place(from: &Path, to: &Path) -> Result<(), EpisodeError> {
    match std::fs::hard_link(from, to) {
        Ok(()) => std::fs::remove_file(from).map_err(io_err("removing", from))?,
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
            return Err(EpisodeError::Exists(to.to_owned()));
        }
        // Filesystems without hard links: check, then rename.
        Err(_) if !to.exists() => std::fs::rename(from, to).map_err(io_err("renaming", from))?,
        Err(_) => return Err(EpisodeError::Exists(to.to_owned())),
    }
    sync_dir(to.parent());
    Ok(())
}

/// Makes a rename durable where the platform allows it; failure only weakens durability.
fn sync_dir(dir: Option<&Path>) {
    if let Some(d) = dir
        && let Ok(f) = File::open(d)
    {
        let _ = f.sync_all();
    }
}

/// Moves `path` into `trash/` under its own name (recoverable; never over a file already there).
pub(crate) fn move_to_trash(layout: &DatasetLayout, path: &Path) -> Result<PathBuf, EpisodeError> {
    let trash = layout.trash_dir();
    std::fs::create_dir_all(&trash).map_err(io_err("creating", &trash))?;
    let to = trash.join(path.file_name().unwrap_or_default());
    if to.exists() {
        return Err(EpisodeError::Exists(to));
    }
    std::fs::rename(path, &to).map_err(io_err("moving to trash", path))?;
    Ok(to)
}

/// Moves a finished episode and its sidecar (when it has one) to `trash/` (recoverable), as a
/// discard does. Returns where the episode file went.
pub fn discard(layout: &DatasetLayout, id: &EpisodeId) -> Result<PathBuf, EpisodeError> {
    let to = move_to_trash(layout, &layout.raw(id))?;
    let sidecar = layout.sidecar(id);
    if sidecar.exists() {
        move_to_trash(layout, &sidecar)?;
    }
    Ok(to)
}
