//! The one client of a dataset service (served by `taco_collector::dataset_node` on
//! `taco/datasets/<dataset>/**` and `taco/curation/<dataset>`): the catalog, the manifest,
//! sidecars, byte ranges of files and curation edits. `taco dataset pull` and the dashboard's
//! `--remote` both ask through it.
//!
//! It lives here, below the collector and the dashboard, because both use it and neither may
//! depend on the other. A refusal keeps the service's [`ErrorCode`] ([`DatasetError::code`]),
//! so callers tell "no such file" from other failures by the code, never by the message text.

use std::time::Duration;

use taco_proto::{
    CurationEdit, DatasetCatalog, DatasetManifest, ErrorCode, FileRange, KeyError, WireMessage,
};

use crate::{Bus, BusError, QueryError};

/// Why a dataset service gave no answer. Each variant shows as its cause does.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// The dataset name or the item asked for cannot be part of a key.
    #[error(transparent)]
    Key(#[from] KeyError),
    /// The query could not be sent, or no reply came in time.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The service refused the request, or its reply did not decode.
    #[error(transparent)]
    Reply(#[from] QueryError),
}

impl DatasetError {
    /// The service's code when it refused the request (`None` when no reply came or it did not
    /// decode).
    pub fn code(&self) -> Option<ErrorCode> {
        match self {
            Self::Reply(QueryError::Remote(r)) => Some(r.code),
            _ => None,
        }
    }
}

/// How many times a request that ended at once without a reply is asked again.
pub const EMPTY_RETRIES: u32 = 4;

/// The dataset service of one dataset.
#[derive(Debug, Clone)]
pub struct DatasetClient {
    bus: Bus,
    dataset: String,
    timeout: Duration,
}

impl DatasetClient {
    /// A client of `dataset`'s service, waiting at most `timeout` for each reply.
    pub fn new(bus: Bus, dataset: &str, timeout: Duration) -> Result<Self, KeyError> {
        bus.keys().dataset_all(dataset)?;
        Ok(Self {
            bus,
            dataset: dataset.to_owned(),
            timeout,
        })
    }

    pub fn dataset(&self) -> &str {
        &self.dataset
    }

    /// The key a dataset file (`raw/<id>.mcap`, …) is read on.
    pub fn file_key(&self, path: &str) -> Result<String, KeyError> {
        self.bus
            .keys()
            .dataset(&self.dataset, &format!("file/{path}"))
    }

    /// The dataset's episodes.
    pub async fn catalog(&self) -> Result<DatasetCatalog, DatasetError> {
        self.get_one("catalog").await
    }

    /// Every file of the dataset with its size and SHA-256.
    pub async fn manifest(&self) -> Result<DatasetManifest, DatasetError> {
        self.get_one("manifest").await
    }

    /// The sidecar JSON of an episode; `None` when the service has none (code `NotFound`).
    pub async fn sidecar(&self, episode_id: &str) -> Result<Option<Vec<u8>>, DatasetError> {
        let key = self
            .bus
            .keys()
            .dataset(&self.dataset, &format!("sidecar/{episode_id}"))?;
        match self.get_bytes::<FileRange>(&key, None).await {
            Err(e) if e.code() == Some(ErrorCode::NotFound) => Ok(None),
            other => other.map(Some),
        }
    }

    /// A byte range of a dataset file (shorter at the end of the file, empty past it).
    pub async fn range(&self, path: &str, range: FileRange) -> Result<Vec<u8>, DatasetError> {
        let key = self.file_key(path)?;
        self.get_bytes(&key, Some(&range)).await
    }

    /// Applies a curation edit where the dataset lives; the episode's new sidecar JSON.
    pub async fn curate(&self, edit: &CurationEdit) -> Result<Vec<u8>, DatasetError> {
        let key = self.bus.keys().curation(&self.dataset)?;
        self.get_bytes(&key, Some(edit)).await
    }

    async fn get_one<Rep: WireMessage>(&self, item: &str) -> Result<Rep, DatasetError> {
        let key = self.bus.keys().dataset(&self.dataset, item)?;
        self.asking(|| async {
            Ok(self
                .bus
                .get_one::<FileRange, Rep>(&key, None, self.timeout)
                .await??)
        })
        .await
    }

    async fn get_bytes<Req: WireMessage>(
        &self,
        key: &str,
        req: Option<&Req>,
    ) -> Result<Vec<u8>, DatasetError> {
        self.asking(|| async { Ok(self.bus.get_bytes(key, req, self.timeout).await??) })
            .await
    }

    /// Runs `ask` again (up to [`EMPTY_RETRIES`] times, waiting 25 ms, then twice as long each
    /// time) while it ends with no reply long before its timeout. Zenoh 1.10 over a TLS link
    /// sometimes delivers a query's final message without its reply while the queryable's
    /// session receives a heavy stream, in bursts of some tens of milliseconds (measured:
    /// `web/tests/secure_deployment.rs`, `tls_replies_lost_under_load`); every request here
    /// reads or applies an idempotent edit, so asking again is safe. A service that is really
    /// absent answers "no reply" at once too: that costs under a second more, not a timeout.
    async fn asking<T, F, Fut>(&self, ask: F) -> Result<T, DatasetError>
    where
        F: Fn() -> Fut,
        Fut: Future<Output = Result<T, DatasetError>>,
    {
        let mut pause = Duration::from_millis(25);
        let mut tries = 0;
        loop {
            tries += 1;
            let started = std::time::Instant::now();
            match ask().await {
                Err(DatasetError::Bus(BusError::NoReply { .. }))
                    if tries <= EMPTY_RETRIES && started.elapsed() < self.timeout / 2 =>
                {
                    tracing::debug!(dataset = %self.dataset, tries, "a query ended without its reply: asking again");
                    tokio::time::sleep(pause).await;
                    pause *= 2;
                }
                other => return other,
            }
        }
    }
}
