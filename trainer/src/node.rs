//! Checkpoints on the bus (DESIGN.md §4): each new checkpoint is put on
//! `taco/models/<name>/checkpoint` as a [`CheckpointAnnouncement`], and the same key answers
//! queries for the bytes, so a policy server anywhere on the network can follow a run:
//!
//! - no parameters → the latest announcement;
//! - `?id=<id>` → the announcement of that checkpoint (size, SHA-256 of its weights);
//! - `?id=<id>;file=meta` → its JSON; `?id=<id>;file=weights;offset=N;len=M` → a byte range of
//!   its safetensors (at most 8 MiB per reply, shorter only at the end).
//!
//! [`fetch`] downloads one into a local directory and verifies the SHA-256 before the JSON
//! that marks it complete is written.

use std::collections::HashMap;
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use sha2::{Digest, Sha256};
use taco_bus::{Bus, BusError};
use taco_proto::collector::MAX_FILE_RANGE_BYTES;
use taco_proto::{CheckpointAnnouncement, ErrorCode, FileRange, KeyError};

use crate::checkpoint::Checkpoint;

#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Key(#[from] KeyError),
    #[error("the checkpoint service answered: {0}")]
    Remote(String),
    /// The checkpoint service refused a request, or its reply did not decode.
    #[error("the checkpoint service answered: {0}")]
    Reply(#[source] taco_bus::QueryError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The pulled checkpoint does not open.
    #[error("{path}: {source}")]
    Pulled {
        path: PathBuf,
        #[source]
        source: crate::checkpoint::CheckpointError,
    },
    #[error("checkpoint {id}: downloaded weights have SHA-256 {got}, announced {expected}")]
    Checksum {
        id: String,
        got: String,
        expected: String,
    },
}

fn sha256_file(path: &Path) -> std::io::Result<(u64, String)> {
    let mut f = std::fs::File::open(path)?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut n = 0u64;
    loop {
        let k = f.read(&mut buf)?;
        if k == 0 {
            break;
        }
        h.update(&buf[..k]);
        n += k as u64;
    }
    Ok((n, h.finalize().iter().map(|b| format!("{b:02x}")).collect()))
}

/// The announcement of `checkpoint` (hashes its weights).
pub fn announcement(
    name: &str,
    checkpoint: &Checkpoint,
    seq: u64,
) -> Result<CheckpointAnnouncement, NodeError> {
    let (size_bytes, sha256) =
        sha256_file(&checkpoint.weights).map_err(|source| NodeError::Io {
            path: checkpoint.weights.clone(),
            source,
        })?;
    Ok(CheckpointAnnouncement {
        stamp_ns: taco_proto::now_ns(),
        seq,
        name: name.to_owned(),
        model: checkpoint.meta.model.clone(),
        checkpoint_id: checkpoint.meta.id.clone(),
        size_bytes,
        sha256,
    })
}

/// The latest announcement of a run, shared between the trainer side and the server.
pub type Latest = Arc<Mutex<Option<CheckpointAnnouncement>>>;

/// Puts `ann` on the model's key and records it as the latest.
pub async fn announce(
    bus: &Bus,
    ann: &CheckpointAnnouncement,
    latest: &Latest,
) -> Result<(), NodeError> {
    let key = bus.keys().model_checkpoint(&ann.name)?;
    bus.put(&key, ann).await?;
    if let Ok(mut l) = latest.lock() {
        *l = Some(ann.clone());
    }
    tracing::info!(model = %ann.name, checkpoint = %ann.checkpoint_id, bytes = ann.size_bytes, "checkpoint announced");
    Ok(())
}

enum Answer {
    Announcement(CheckpointAnnouncement),
    Bytes(Vec<u8>),
}

fn answer(
    dir: &Path,
    name: &str,
    latest: &Latest,
    hashes: &Mutex<HashMap<String, CheckpointAnnouncement>>,
    id: Option<String>,
    file: Option<&str>,
    range: Option<FileRange>,
) -> Result<Answer, (ErrorCode, String)> {
    let Some(id) = id else {
        return latest
            .lock()
            .ok()
            .and_then(|l| l.clone())
            .map(Answer::Announcement)
            .ok_or((ErrorCode::NotReady, "no checkpoint yet".into()));
    };
    let ck = Checkpoint::open(dir, &id).map_err(|e| match e {
        crate::CheckpointError::BadId(_) => (ErrorCode::BadRequest, e.to_string()),
        _ => (ErrorCode::NotFound, format!("no checkpoint {id:?}")),
    })?;
    match file {
        None => {
            if let Some(a) = hashes.lock().ok().and_then(|h| h.get(&id).cloned()) {
                return Ok(Answer::Announcement(a));
            }
            let a = announcement(name, &ck, 0).map_err(|e| (ErrorCode::Internal, e.to_string()))?;
            if let Ok(mut h) = hashes.lock() {
                h.insert(id, a.clone());
            }
            Ok(Answer::Announcement(a))
        }
        Some("meta") => std::fs::read(&ck.meta_path)
            .map(Answer::Bytes)
            .map_err(|e| (ErrorCode::Internal, e.to_string())),
        Some("weights") => {
            let r = range.ok_or((
                ErrorCode::BadRequest,
                "file=weights needs offset=N;len=M".into(),
            ))?;
            if r.len == 0 || r.len > MAX_FILE_RANGE_BYTES {
                return Err((
                    ErrorCode::BadRequest,
                    format!("len must be in 1..={MAX_FILE_RANGE_BYTES}"),
                ));
            }
            let read = || -> std::io::Result<Vec<u8>> {
                let mut f = std::fs::File::open(&ck.weights)?;
                let size = f.metadata()?.len();
                let start = r.offset.min(size);
                f.seek(SeekFrom::Start(start))?;
                let mut buf = vec![0u8; (r.len.min(size - start)) as usize];
                f.read_exact(&mut buf)?;
                Ok(buf)
            };
            read()
                .map(Answer::Bytes)
                .map_err(|e| (ErrorCode::Internal, e.to_string()))
        }
        Some(other) => Err((
            ErrorCode::BadRequest,
            format!("unknown file {other:?}: use meta or weights"),
        )),
    }
}

/// Answers checkpoint queries for model `name` from `dir` until `shutdown`.
pub async fn serve(
    bus: &Bus,
    name: &str,
    dir: PathBuf,
    latest: Latest,
    shutdown: impl Future<Output = ()>,
) -> Result<u64, NodeError> {
    let key = bus.keys().model_checkpoint(name)?;
    let queryable = bus.queryable::<FileRange>(&key).await?;
    let _alive = bus.alive("trainer", name).await?;
    let hashes = Arc::new(Mutex::new(HashMap::new()));
    let mut answered = 0u64;
    tokio::pin!(shutdown);
    loop {
        let request = tokio::select! {
            () = &mut shutdown => break,
            r = queryable.recv() => r?,
        };
        let id = request.parameter("id");
        let file = request.parameter("file");
        let range = request.payload.or_else(|| {
            Some(FileRange {
                offset: request.parameter("offset")?.parse().ok()?,
                len: request.parameter("len")?.parse().ok()?,
            })
        });
        let (dir, name, latest, hashes) =
            (dir.clone(), name.to_owned(), latest.clone(), hashes.clone());
        let result = tokio::task::spawn_blocking(move || {
            answer(&dir, &name, &latest, &hashes, id, file.as_deref(), range)
        })
        .await
        .unwrap_or_else(|e| Err((ErrorCode::Internal, e.to_string())));
        let sent = match result {
            Ok(Answer::Announcement(a)) => request.reply(&a).await,
            Ok(Answer::Bytes(b)) => request.reply_bytes("application/octet-stream", b).await,
            Err((code, msg)) => request.reply_err(code, &msg).await,
        };
        match sent {
            Ok(()) => answered += 1,
            Err(e) => tracing::debug!(error = %e, "checkpoint reply not delivered"),
        }
    }
    Ok(answered)
}

/// Downloads checkpoint `id` (the latest when `None`) of model `name` into `dest` and opens it.
/// The weights are fetched in 4 MiB ranges and checked against the announced SHA-256; an
/// existing identical copy is reused.
pub async fn fetch(
    bus: &Bus,
    name: &str,
    id: Option<&str>,
    dest: &Path,
    timeout: Duration,
) -> Result<Checkpoint, NodeError> {
    let key = bus.keys().model_checkpoint(name)?;
    let selector = match id {
        Some(id) => format!("{key}?id={id}"),
        None => key.clone(),
    };
    let ann: CheckpointAnnouncement = bus
        .get_one::<FileRange, CheckpointAnnouncement>(&selector, None, timeout)
        .await?
        .map_err(NodeError::Reply)?;
    let id = ann.checkpoint_id.clone();
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source: std::io::Error| NodeError::Io {
            path: path.clone(),
            source,
        }
    };
    std::fs::create_dir_all(dest).map_err(io(dest))?;
    let weights = dest.join(format!("{id}.safetensors"));
    let have = sha256_file(&weights).ok();
    if have.as_ref().map(|h| h.1.as_str()) != Some(ann.sha256.as_str()) {
        let partial = dest.join(format!(".{id}.safetensors.partial"));
        let mut f = std::fs::File::create(&partial).map_err(io(&partial))?;
        let chunk = 4u64 << 20;
        let mut offset = 0;
        while offset < ann.size_bytes {
            let sel = format!("{key}?id={id};file=weights;offset={offset};len={chunk}");
            let bytes = bus
                .get_bytes::<FileRange>(&sel, None, timeout)
                .await?
                .map_err(NodeError::Reply)?;
            if bytes.is_empty() {
                return Err(NodeError::Remote(format!(
                    "weights end at {offset}, announced {}",
                    ann.size_bytes
                )));
            }
            f.write_all(&bytes).map_err(io(&partial))?;
            offset += bytes.len() as u64;
        }
        f.sync_all().map_err(io(&partial))?;
        let (_, got) = sha256_file(&partial).map_err(io(&partial))?;
        if got != ann.sha256 {
            let _ = std::fs::remove_file(&partial);
            return Err(NodeError::Checksum {
                id,
                got,
                expected: ann.sha256,
            });
        }
        std::fs::rename(&partial, &weights).map_err(io(&weights))?;
    }
    let meta = bus
        .get_bytes::<FileRange>(&format!("{key}?id={id};file=meta"), None, timeout)
        .await?
        .map_err(NodeError::Reply)?;
    let meta_path = dest.join(format!("{id}.json"));
    let tmp = dest.join(format!(".{id}.json.tmp"));
    std::fs::write(&tmp, meta)
        .and_then(|()| std::fs::rename(&tmp, &meta_path))
        .map_err(io(&meta_path))?;
    Checkpoint::open(dest, &id).map_err(|source| NodeError::Pulled {
        path: meta_path,
        source,
    })
}
