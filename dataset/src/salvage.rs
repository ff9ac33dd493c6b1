//! Salvage: a `raw/<id>.mcap.partial` left by a crash (kill -9, power cut) becomes a valid
//! episode `raw/<id>.mcap` holding every record that was completely written — the recorder
//! closes a chunk and syncs at least once a second, so that is all but the last second.
//!
//! The new file is written beside the original and linked into place like any finished
//! episode; its `episode` metadata record and its sidecar say `incomplete`; the original
//! `.partial` is moved to `trash/`, never deleted. Records are copied as they were (schemas,
//! channels, messages with their times and sequence numbers, attachments, metadata).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::Record;

use crate::cadence::{CADENCE_RECORD, Cadence, CadenceTracker};
use crate::episode::{close, io_err, move_to_trash, place, write_options};
use crate::mcap_guard::MAGIC;
use crate::sidecar::{SalvageInfo, Sidecar};
use crate::{DatasetLayout, EpisodeError, EpisodeId};

/// Why a `.partial` could not be salvaged (the file is then left where it is).
#[derive(Debug, thiserror::Error)]
pub enum SalvageError {
    #[error(transparent)]
    Episode(#[from] EpisodeError),
    #[error("{0} is not named <episode id>.mcap.partial")]
    NotPartial(PathBuf),
    #[error(transparent)]
    Id(#[from] crate::EpisodeIdError),
    #[error("{0} does not start with the MCAP magic: nothing to salvage")]
    NotMcap(PathBuf),
    #[error("{0} is already finished; the leftover .partial was moved to trash")]
    AlreadyFinished(PathBuf),
    #[error(transparent)]
    Sidecar(#[from] crate::SidecarError),
}

/// What a salvage produced.
#[derive(Debug, Clone)]
pub struct Salvaged {
    pub id: EpisodeId,
    /// The new, complete `raw/<id>.mcap`.
    pub path: PathBuf,
    /// Its sidecar, as written to `meta/<id>.json` (`incomplete`, with the salvage info).
    pub sidecar: Sidecar,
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

/// Why copying stopped when nothing stopped it before the last complete record.
const END_OF_RECORDS: &str = "end of the complete records";

/// What the complete records of a `.partial` held, as copied.
struct Copied {
    start_metadata: BTreeMap<String, String>,
    first_log_ns: Option<u64>,
    last_log_ns: Option<u64>,
    messages: u64,
    tracker: CadenceTracker,
    stopped_at: String,
}

/// Copies every record of `records` (an MCAP without its end) into `out`, until the first
/// that does not read.
fn copy_records(
    records: &[u8],
    out: &mut mcap::Writer<BufWriter<File>>,
    mcap_err: impl Fn(mcap::McapError) -> EpisodeError,
) -> Result<Copied, EpisodeError> {
    // Old ids → new ids; topics and whether the channel's messages carry a producer seq.
    let mut schemas: HashMap<u16, u16> = HashMap::new();
    let mut channels: HashMap<u16, (u16, String, bool)> = HashMap::new();
    let mut c = Copied {
        start_metadata: BTreeMap::new(),
        first_log_ns: None,
        last_log_ns: None,
        messages: 0,
        tracker: CadenceTracker::new(),
        stopped_at: END_OF_RECORDS.to_owned(),
    };
    let reader = mcap::read::ChunkFlattener::new_with_options(
        records,
        mcap::read::Options::IgnoreEndMagic.into(),
    )
    .map_err(&mcap_err)?;
    for record in reader {
        let record = match record {
            Ok(r) => r,
            Err(e) => {
                c.stopped_at = e.to_string();
                break;
            }
        };
        match record {
            Record::Schema { header, data } => {
                let new = out
                    .add_schema(&header.name, &header.encoding, &data)
                    .map_err(&mcap_err)?;
                schemas.insert(header.id, new);
            }
            Record::Channel(ch) => {
                // A channel without a known schema id keeps schema 0 (no schema).
                let schema = schemas.get(&ch.schema_id).copied().unwrap_or(0);
                let new = out
                    .add_channel(schema, &ch.topic, &ch.message_encoding, &ch.metadata)
                    .map_err(&mcap_err)?;
                channels.insert(ch.id, (new, ch.topic, ch.message_encoding == "json"));
            }
            Record::Message { header, data } => {
                let Some((new, topic, has_seq)) = channels.get(&header.channel_id) else {
                    continue;
                };
                let h = mcap::records::MessageHeader {
                    channel_id: *new,
                    ..header
                };
                out.write_to_known_channel(&h, &data).map_err(&mcap_err)?;
                c.tracker.observe_received(
                    topic,
                    header.publish_time,
                    header.log_time,
                    has_seq.then_some(u64::from(header.sequence)),
                );
                c.first_log_ns = Some(
                    c.first_log_ns
                        .map_or(header.log_time, |f| f.min(header.log_time)),
                );
                c.last_log_ns = Some(
                    c.last_log_ns
                        .map_or(header.log_time, |l| l.max(header.log_time)),
                );
                c.messages += 1;
            }
            Record::Attachment { header, data, .. } => {
                out.attach(&mcap::Attachment {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name,
                    media_type: header.media_type,
                    data,
                })
                .map_err(&mcap_err)?;
            }
            Record::Metadata(m) => {
                if m.name == crate::recording::EPISODE_START_RECORD {
                    c.start_metadata.clone_from(&m.metadata);
                }
                out.write_metadata(&m).map_err(&mcap_err)?;
            }
            _ => {}
        }
    }
    Ok(c)
}

/// Salvages `partial` into `raw/<id>.mcap` of `layout` and writes its sidecar; `now_ns`
/// stamps the salvage.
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
    // The complete records, up to the first whose lengths do not fit (a damaged one the
    // parser would take a length from and allocate for).
    let (prefix, refused) = crate::mcap_guard::safe_prefix(&buf);

    let tmp = layout.raw_dir().join(format!("{id}.mcap.salvage"));
    let file = File::create(&tmp).map_err(io_err("creating", &tmp))?;
    let mcap_err = |source| crate::episode::mcap_error(&tmp, source);
    // A salvage is rare and small: always zstd, whatever the original chose.
    let mut out = write_options(Some(mcap::Compression::Zstd))
        .create(BufWriter::new(file))
        .map_err(mcap_err)?;
    let mut copied = copy_records(&buf[..prefix], &mut out, mcap_err)?;
    if let Some(refused) = refused
        && copied.stopped_at == END_OF_RECORDS
    {
        copied.stopped_at = format!("a damaged record: {refused}");
    }

    let start_ns = copied
        .start_metadata
        .get("start_ns")
        .and_then(|s| s.parse().ok())
        .or(copied.first_log_ns)
        .unwrap_or(0);
    let end_ns = copied.last_log_ns.unwrap_or(start_ns).max(start_ns);
    let cadence: Cadence = copied.tracker.finish(start_ns, end_ns);
    let info = SalvageInfo {
        original: format!(
            "trash/{}",
            partial.file_name().unwrap_or_default().to_string_lossy()
        ),
        original_bytes: buf.len() as u64,
        lost_tail_bytes: (buf.len() - prefix) as u64,
        recovered_messages: copied.messages,
        salvaged_ns: now_ns,
        stopped_at: copied.stopped_at,
    };
    let mut episode = copied.start_metadata.clone();
    episode.extend([
        ("episode_id".to_owned(), id.to_string()),
        ("incomplete".to_owned(), "true".to_owned()),
        ("end_ns".to_owned(), end_ns.to_string()),
        ("messages".to_owned(), copied.messages.to_string()),
        ("salvaged_ns".to_owned(), now_ns.to_string()),
        (
            "lost_tail_bytes".to_owned(),
            info.lost_tail_bytes.to_string(),
        ),
    ]);
    for (name, metadata) in [
        (CADENCE_RECORD, cadence.to_metadata()),
        ("episode", episode),
    ] {
        out.write_metadata(&mcap::records::Metadata {
            name: name.to_owned(),
            metadata,
        })
        .map_err(mcap_err)?;
    }
    let bytes = close(out, &tmp)?;

    // Into place without ever replacing a finished episode; then the original to trash.
    if let Err(e) = place(&tmp, &target) {
        let _ = std::fs::remove_file(&tmp);
        return Err(e.into());
    }
    move_to_trash(layout, partial)?;

    let mut flags = vec!["incomplete".to_owned()];
    flags.extend(cadence.flags.iter().cloned());
    let sidecar = Sidecar {
        start_ns,
        end_ns,
        duration_s: (end_ns - start_ns) as f64 / 1e9,
        messages: copied.messages,
        bytes,
        incomplete: true,
        salvage: Some(info),
        cadence: Some(cadence),
        flags,
        ..Sidecar::for_episode(&id, layout.name(), &copied.start_metadata)
    };
    sidecar.write(&layout.sidecar(&id))?;
    Ok(Salvaged {
        id,
        path: target,
        sidecar,
    })
}
