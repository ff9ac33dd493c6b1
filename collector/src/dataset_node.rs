//! The dataset service on the bus (`taco dataset serve`, and inside `taco collect`): one
//! queryable on `taco/datasets/<dataset>/**` answering
//! - `catalog` → `taco.DatasetCatalog`;
//! - `manifest` → `taco.DatasetManifest` (every file with its size and SHA-256);
//! - `sidecar/<episode id>` → the sidecar's JSON (`application/json`);
//! - `file/<dataset path>` with a `taco.FileRange` payload, or `?offset=N;len=M` parameters
//!   (for clients without our types) → the bytes (`application/octet-stream`);
//!
//! and one on `taco/curation/<dataset>` taking a `taco.CurationEdit` (the dashboard's edits
//! over `--remote`) → the episode's new sidecar JSON.
//!
//! Anything else, or a bad range, gets a typed `ErrorReply`; file work runs off the async
//! threads. [`ZenohRemote`] is the client side, for `taco dataset pull` and the trainer: the
//! shared [`DatasetClient`], which the dashboard's `--remote` asks through too.

use std::sync::Arc;
use std::time::Duration;

use taco_bus::{Bus, BusError, DatasetClient, DatasetError};
use taco_proto::{CurationEdit, DatasetCatalog, DatasetManifest, FileRange};

use crate::dataset_service::{DatasetFiles, ServiceError};
use crate::pull::{PullError, Remote};

/// What a request asks for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Item {
    Catalog,
    Manifest,
    Sidecar(String),
    File(String),
}

/// Parses the part of a key after `taco/datasets/<dataset>/`.
pub fn parse_item(item: &str) -> Result<Item, ServiceError> {
    Ok(match item.split_once('/') {
        None if item == "catalog" => Item::Catalog,
        None if item == "manifest" => Item::Manifest,
        Some(("sidecar", id)) => Item::Sidecar(id.to_owned()),
        Some(("file", path)) => Item::File(path.to_owned()),
        _ => {
            return Err(ServiceError::BadRequest(format!(
                "{item:?}: ask for catalog, manifest, sidecar/<episode id> or file/<path>"
            )));
        }
    })
}

/// Counters of a serving run.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ServeReport {
    pub answered: u64,
    pub refused: u64,
    pub bytes_sent: u64,
}

/// Answers queries on `taco/datasets/<dataset>/**` until `shutdown`.
pub async fn serve(
    bus: &Bus,
    files: Arc<DatasetFiles>,
    shutdown: impl Future<Output = ()>,
) -> Result<ServeReport, BusError> {
    let dataset = files.layout().name().to_owned();
    let key = bus.keys().dataset_all(&dataset)?;
    let prefix = key.trim_end_matches("**").to_owned();
    let queryable = bus.queryable::<FileRange>(&key).await?;
    let curation = bus
        .queryable::<CurationEdit>(&bus.keys().curation(&dataset)?)
        .await?;
    let _alive = bus.alive("dataset", &dataset).await?;
    tracing::info!(%dataset, %key, "dataset service running");
    let mut report = ServeReport::default();
    tokio::pin!(shutdown);
    loop {
        let request = tokio::select! {
            () = &mut shutdown => break,
            r = queryable.recv() => r?,
            r = curation.recv() => {
                curate(r?, &files, &mut report).await;
                continue;
            }
        };
        let item = request.key().strip_prefix(&prefix).map(str::to_owned);
        let range = request.payload.or_else(|| {
            Some(FileRange {
                offset: request.parameter("offset")?.parse().ok()?,
                len: request.parameter("len")?.parse().ok()?,
            })
        });
        let files = files.clone();
        let answer = tokio::task::spawn_blocking(move || answer(&files, item.as_deref(), range))
            .await
            .unwrap_or_else(|e| Err(ServiceError::Io(format!("the request's task failed: {e}"))));
        let sent = match answer {
            Ok(Answer::Catalog(c)) => request.reply(&c).await.map(|()| 0),
            Ok(Answer::Manifest(m)) => request.reply(&m).await.map(|()| 0),
            Ok(Answer::Bytes(encoding, bytes)) => {
                let n = bytes.len() as u64;
                request.reply_bytes(encoding, bytes).await.map(|()| n)
            }
            Err(e) => {
                report.refused += 1;
                tracing::debug!(error = %e, "dataset request refused");
                request
                    .reply_err(e.code(), &e.to_string())
                    .await
                    .map(|()| 0)
            }
        };
        match sent {
            Ok(n) => {
                report.answered += 1;
                report.bytes_sent += n;
            }
            // The asker went away: nothing to do for it, keep serving the others.
            Err(e) => tracing::debug!(error = %e, "dataset reply not delivered"),
        }
    }
    Ok(report)
}

/// Answers one curation edit (`taco/curation/<dataset>`) with the sidecar's new JSON.
async fn curate(
    request: taco_bus::Request<CurationEdit>,
    files: &Arc<DatasetFiles>,
    report: &mut ServeReport,
) {
    let files = Arc::clone(files);
    let edit = request.payload.clone();
    let answer = tokio::task::spawn_blocking(move || {
        let edit = edit.ok_or_else(|| {
            ServiceError::BadRequest("a curation edit needs a taco.CurationEdit payload".into())
        })?;
        files.curate(&edit)
    })
    .await
    .unwrap_or_else(|e| Err(ServiceError::Io(format!("the request's task failed: {e}"))));
    let sent = match answer {
        Ok(json) => request.reply_bytes("application/json", json).await,
        Err(e) => {
            report.refused += 1;
            tracing::debug!(error = %e, "curation edit refused");
            request.reply_err(e.code(), &e.to_string()).await
        }
    };
    match sent {
        Ok(()) => report.answered += 1,
        Err(e) => tracing::debug!(error = %e, "curation reply not delivered"),
    }
}

/// The answer to a dataset query.
#[derive(Debug, Clone, PartialEq)]
pub enum Answer {
    Catalog(DatasetCatalog),
    Manifest(DatasetManifest),
    /// The reply's encoding and bytes.
    Bytes(&'static str, Vec<u8>),
}

/// Answers one query on `taco/datasets/<dataset>/**`: `item` is the key after that prefix
/// (none when the key is not under it), `range` the query's `FileRange` (its payload or its
/// parameters). Blocking file work; the node runs it off the async threads.
pub fn answer(
    files: &DatasetFiles,
    item: Option<&str>,
    range: Option<FileRange>,
) -> Result<Answer, ServiceError> {
    let item = item.ok_or_else(|| ServiceError::BadRequest("not a dataset key".into()))?;
    Ok(match parse_item(item)? {
        Item::Catalog => Answer::Catalog(files.catalog()),
        Item::Manifest => Answer::Manifest(files.manifest()),
        Item::Sidecar(id) => Answer::Bytes("application/json", files.sidecar(&id)?),
        Item::File(path) => {
            let range = range.ok_or_else(|| {
                ServiceError::BadRequest(
                    "file/… needs a FileRange payload or ?offset=N;len=M".into(),
                )
            })?;
            Answer::Bytes("application/octet-stream", files.read_range(&path, range)?)
        }
    })
}

/// A dataset served over Zenoh, as a [`Remote`]: the shared [`DatasetClient`].
#[derive(Debug, Clone)]
pub struct ZenohRemote {
    client: DatasetClient,
}

impl ZenohRemote {
    pub fn new(bus: Bus, dataset: &str, timeout: Duration) -> Result<Self, BusError> {
        Ok(Self {
            client: DatasetClient::new(bus, dataset, timeout)?,
        })
    }

    /// The remote catalog.
    pub async fn catalog(&self) -> Result<DatasetCatalog, PullError> {
        self.client
            .catalog()
            .await
            .map_err(|source| PullError::Service { path: None, source })
    }
}

impl Remote for ZenohRemote {
    async fn manifest(&mut self) -> Result<DatasetManifest, PullError> {
        self.client
            .manifest()
            .await
            .map_err(|source| PullError::Service { path: None, source })
    }

    async fn range(&mut self, path: &str, range: FileRange) -> Result<Vec<u8>, PullError> {
        self.client
            .range(path, range)
            .await
            .map_err(|source| PullError::Service {
                // A refusal names the file; a lost link or a bad key does not need it.
                path: matches!(source, DatasetError::Reply(_)).then(|| path.to_owned()),
                source,
            })
    }
}

/// `taco dataset …`.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum DatasetAction {
    /// Serve a local dataset on `taco/datasets/<dataset>/**` (catalog, manifest, sidecars,
    /// file ranges). `taco collect` serves its dataset too.
    Serve(ServeArgs),
    /// Mirror a served dataset into a local folder: checksums verified, resumes after an
    /// interruption.
    Pull(PullArgs),
    /// Print the catalog of a served dataset as JSON.
    Catalog(RemoteArgs),
}

#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {
    #[command(flatten)]
    pub bus: taco_bus::BusArgs,
    /// Dataset root (holds `<dataset>/raw/`).
    #[arg(long, default_value = "data")]
    pub root: std::path::PathBuf,
    #[arg(long, default_value = "play")]
    pub dataset: String,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    pub duration_s: Option<f64>,
}

#[derive(Debug, Clone, clap::Args)]
pub struct RemoteArgs {
    #[command(flatten)]
    pub bus: taco_bus::BusArgs,
    /// Name of the served dataset.
    #[arg(long, default_value = "play")]
    pub dataset: String,
    /// Seconds to wait for each reply.
    #[arg(long, default_value_t = 30.0)]
    pub timeout_s: f64,
}

#[derive(Debug, Clone, clap::Args)]
pub struct PullArgs {
    #[command(flatten)]
    pub remote: RemoteArgs,
    /// Local dataset root: the mirror is `<to>/<dataset>/`.
    #[arg(long, default_value = "data")]
    pub to: std::path::PathBuf,
}

/// `--timeout-s` outside (0, 3600].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("--timeout-s {0} must be in (0, 3600]")]
pub struct TimeoutFlagError(pub f64);

impl RemoteArgs {
    pub fn timeout(&self) -> Result<Duration, TimeoutFlagError> {
        if self.timeout_s.is_finite() && self.timeout_s > 0.0 && self.timeout_s <= 3600.0 {
            Ok(Duration::from_secs_f64(self.timeout_s))
        } else {
            Err(TimeoutFlagError(self.timeout_s))
        }
    }
}
