//! Salvage: a `raw/<id>.mcap.partial` left by a crash (kill -9, power cut) becomes a valid
//! episode `raw/<id>.mcap` holding every record that was completely written — the recorder
//! closes a chunk and syncs at least once a second, so that is all but the last second.
//!
//! The new file is written beside the original and linked into place like any finished
//! episode; its `episode` metadata record says `incomplete = true`; the original `.partial` is
//! moved to `trash/`, never deleted. Records are copied as they were (schemas, channels,
//! messages with their times and sequence numbers, attachments, metadata).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::Record;

use crate::cadence::{Cadence, CadenceTracker};
use crate::episode::write_options;
use crate::sidecar::SalvageInfo;
use crate::{DatasetLayout, EpisodeId};

/// The MCAP magic that starts (and ends) a file.
const MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// Why a `.partial` could not be salvaged (the file is then left where it is).
#[derive(Debug, thiserror::Error)]
pub enum SalvageError {
    #[error("{op} {path}: {source}")]
    Io {
        op: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{0} is not named <episode id>.mcap.partial")]
    NotPartial(PathBuf),
    #[error(transparent)]
    Id(#[from] crate::EpisodeIdError),
    #[error("{0} does not start with the MCAP magic: nothing to salvage")]
    NotMcap(PathBuf),
    #[error("{0} is already finished; the leftover .partial was moved to trash")]
    AlreadyFinished(PathBuf),
    #[error("MCAP error writing {path}: {source}")]
    Mcap {
        path: PathBuf,
        source: mcap::McapError,
    },
}

fn io_err(op: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> SalvageError {
    let path = path.to_owned();
    move |source| SalvageError::Io { op, path, source }
}

/// What a salvage produced.
#[derive(Debug, Clone)]
pub struct Salvaged {
    pub id: EpisodeId,
    /// The new, complete `raw/<id>.mcap`.
    pub path: PathBuf,
    pub bytes: u64,
    pub info: SalvageInfo,
    /// The `episode_start` metadata the recorder wrote when it opened the file, if it got that far.
    pub start_metadata: BTreeMap<String, String>,
    pub first_log_ns: Option<u64>,
    pub last_log_ns: Option<u64>,
    pub cadence: Cadence,
}

/// The `.partial` files of a dataset, oldest id first.
pub fn partials(layout: &DatasetLayout) -> Vec<PathBuf> {
    let mut found: Vec<PathBuf> = std::fs::read_dir(layout.raw_dir())
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.to_str().is_some_and(|s| s.ends_with(".mcap.partial")))
        .collect();
    found.sort();
    found
}

/// The episode id of `raw/<id>.mcap.partial`.
pub fn partial_id(path: &Path) -> Result<EpisodeId, SalvageError> {
    let name = path
        .file_name()
        .and_then(|n| n.to_str())
        .and_then(|n| n.strip_suffix(".mcap.partial"))
        .ok_or_else(|| SalvageError::NotPartial(path.to_owned()))?;
    Ok(name.parse()?)
}

/// Offset just past the last complete top-level record (opcode u8, length u64 LE, body).
fn complete_prefix(buf: &[u8]) -> usize {
    let mut at = MAGIC.len();
    while let Some(head) = buf.get(at..at + 9) {
        let len = u64::from_le_bytes(head[1..9].try_into().unwrap_or([0xff; 8]));
        match usize::try_from(len)
            .ok()
            .and_then(|l| (at + 9).checked_add(l))
        {
            Some(end) if end <= buf.len() => at = end,
            _ => break,
        }
    }
    at.min(buf.len())
}

/// Moves `path` into `trash/` under its own name (never over an existing file).
fn move_to_trash(layout: &DatasetLayout, path: &Path) -> Result<PathBuf, SalvageError> {
    let trash = layout.trash_dir();
    std::fs::create_dir_all(&trash).map_err(io_err("creating", &trash))?;
    let name = path
        .file_name()
        .unwrap_or_default()
        .to_string_lossy()
        .into_owned();
    let mut to = trash.join(&name);
    let mut n = 1;
    while to.exists() {
        to = trash.join(format!("{name}.{n}"));
        n += 1;
    }
    std::fs::rename(path, &to).map_err(io_err("moving to trash", path))?;
    Ok(to)
}

/// Salvages `partial` into `raw/<id>.mcap` of `layout`; `now_ns` stamps the salvage.
pub fn salvage(
    layout: &DatasetLayout,
    partial: &Path,
    now_ns: u64,
) -> Result<Salvaged, SalvageError> {
    let id = partial_id(partial)?;
    let target = layout.raw(&id);
    if target.exists() {
        // A crash between linking the finished file and removing the .partial.
        move_to_trash(layout, partial)?;
        return Err(SalvageError::AlreadyFinished(target));
    }
    let buf = std::fs::read(partial).map_err(io_err("reading", partial))?;
    if !buf.starts_with(MAGIC) {
        return Err(SalvageError::NotMcap(partial.to_owned()));
    }
    let prefix = complete_prefix(&buf);

    let tmp = layout.raw_dir().join(format!("{id}.mcap.salvage"));
    let file = File::create(&tmp).map_err(io_err("creating", &tmp))?;
    let mcap_err = |source| SalvageError::Mcap {
        path: tmp.clone(),
        source,
    };
    let mut out = write_options()
        .create(BufWriter::new(file))
        .map_err(mcap_err)?;

    // Old ids → new ids; topics and whether the channel's messages carry a producer seq.
    let mut schemas: HashMap<u16, u16> = HashMap::new();
    let mut channels: HashMap<u16, (u16, String, bool)> = HashMap::new();
    let mut tracker = CadenceTracker::new();
    let mut start_metadata = BTreeMap::new();
    let (mut first_log, mut last_log) = (None::<u64>, None::<u64>);
    let mut messages = 0u64;
    let mut stopped_at = "end of the complete records".to_owned();
    let reader = mcap::read::ChunkFlattener::new_with_options(
        &buf[..prefix],
        mcap::read::Options::IgnoreEndMagic.into(),
    )
    .map_err(mcap_err)?;
    for record in reader {
        let record = match record {
            Ok(r) => r,
            Err(e) => {
                stopped_at = e.to_string();
                break;
            }
        };
        match record {
            Record::Schema { header, data } => {
                let new = out
                    .add_schema(&header.name, &header.encoding, &data)
                    .map_err(mcap_err)?;
                schemas.insert(header.id, new);
            }
            Record::Channel(c) => {
                // A channel without a known schema id keeps schema 0 (no schema).
                let schema = schemas.get(&c.schema_id).copied().unwrap_or(0);
                let new = out
                    .add_channel(schema, &c.topic, &c.message_encoding, &c.metadata)
                    .map_err(mcap_err)?;
                channels.insert(c.id, (new, c.topic.clone(), c.message_encoding == "json"));
            }
            Record::Message { header, data } => {
                let Some((new, topic, has_seq)) = channels.get(&header.channel_id) else {
                    continue;
                };
                let h = mcap::records::MessageHeader {
                    channel_id: *new,
                    ..header
                };
                out.write_to_known_channel(&h, &data).map_err(mcap_err)?;
                tracker.observe(
                    topic,
                    header.publish_time,
                    has_seq.then_some(u64::from(header.sequence)),
                );
                first_log = Some(first_log.map_or(header.log_time, |f| f.min(header.log_time)));
                last_log = Some(last_log.map_or(header.log_time, |l| l.max(header.log_time)));
                messages += 1;
            }
            Record::Attachment { header, data, .. } => {
                out.attach(&mcap::Attachment {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name,
                    media_type: header.media_type,
                    data,
                })
                .map_err(mcap_err)?;
            }
            Record::Metadata(m) => {
                if m.name == "episode_start" {
                    start_metadata = m.metadata.clone();
                }
                out.write_metadata(&m).map_err(mcap_err)?;
            }
            _ => {}
        }
    }

    let start_ns = start_metadata
        .get("start_ns")
        .and_then(|s| s.parse().ok())
        .or(first_log)
        .unwrap_or(0);
    let end_ns = last_log.unwrap_or(start_ns).max(start_ns);
    let cadence = tracker.finish(start_ns, end_ns);
    let trash_name = partial.file_name().unwrap_or_default().to_owned();
    let info = SalvageInfo {
        original: format!("trash/{}", trash_name.to_string_lossy()),
        original_bytes: buf.len() as u64,
        lost_tail_bytes: (buf.len() - prefix) as u64,
        recovered_messages: messages,
        salvaged_ns: now_ns,
        stopped_at,
    };
    let mut episode = start_metadata.clone();
    episode.extend([
        ("episode_id".to_owned(), id.to_string()),
        ("incomplete".to_owned(), "true".to_owned()),
        ("end_ns".to_owned(), end_ns.to_string()),
        ("messages".to_owned(), messages.to_string()),
        ("salvaged_ns".to_owned(), now_ns.to_string()),
        (
            "lost_tail_bytes".to_owned(),
            info.lost_tail_bytes.to_string(),
        ),
    ]);
    out.write_metadata(&mcap::records::Metadata {
        name: "episode".into(),
        metadata: episode,
    })
    .map_err(mcap_err)?;
    if let Ok(json) = serde_json::to_string(&cadence) {
        out.write_metadata(&mcap::records::Metadata {
            name: "cadence".into(),
            metadata: BTreeMap::from([("json".to_owned(), json)]),
        })
        .map_err(mcap_err)?;
    }
    out.finish().map_err(mcap_err)?;
    let file = out
        .into_inner()
        .into_inner()
        .map_err(|e| e.into_error())
        .map_err(io_err("flushing", &tmp))?;
    file.sync_all().map_err(io_err("syncing", &tmp))?;
    let bytes = file
        .metadata()
        .map_err(io_err("reading the size of", &tmp))?
        .len();
    drop(file);

    // Into place without ever replacing a finished episode; then the original to trash.
    if let Err(e) = std::fs::hard_link(&tmp, &target) {
        let _ = std::fs::remove_file(&tmp);
        return Err(SalvageError::Io {
            op: "linking the salvaged episode to",
            path: target,
            source: e,
        });
    }
    std::fs::remove_file(&tmp).map_err(io_err("removing", &tmp))?;
    move_to_trash(layout, partial)?;
    if let Ok(d) = File::open(layout.raw_dir()) {
        let _ = d.sync_all();
    }
    Ok(Salvaged {
        id,
        path: target,
        bytes,
        info,
        start_metadata,
        first_log_ns: first_log,
        last_log_ns: last_log,
        cadence,
    })
}
