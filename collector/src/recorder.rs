//! The recorder: samples in, one crash-safe MCAP per episode out, with its sidecar.
//!
//! Capture never waits for the disk. [`Recorder::offer`] parses a sample's stamp and hands it
//! to a writer thread through a bounded queue; when the queue is full the sample is dropped
//! and counted per topic (in the status and the sidecar). The writer thread owns the file:
//! it writes each sample's wire bytes verbatim (log_time = receive time, publish_time = the
//! producer's stamp, sequence = the producer's seq), closes a chunk and syncs at least every
//! `flush_interval`, so a kill -9 or a power cut loses at most that much, and on stop writes
//! the cadence report, the `episode` metadata and the sidecar, then renames the file into
//! place. A write error (a full disk) stops that episode with the error in the status; the
//! `.partial` stays for salvage and nothing else is touched.
//!
//! Low-rate topics (camera calibrations and extrinsics, the teleop status) are latched: the
//! newest of each is written at the start of every episode, so each file is self-contained.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use serde::Deserialize;
use taco_dataset::cadence::Cadence;
use taco_dataset::compression::{CompressionChoice, CompressionProbe};
use taco_dataset::episode;
use taco_dataset::recording::{self, EpisodeRecording, FinishError};
use taco_dataset::{DatasetLayout, EpisodeError, EpisodeId, EpisodeIdError};
use taco_proto::{AnyMessage, DecodeError};
use tokio::sync::oneshot;

/// Recorder settings.
#[derive(Debug, Clone)]
pub struct RecorderConfig {
    pub layout: DatasetLayout,
    pub robot: String,
    pub operator: Option<String>,
    /// `collector` for live recordings.
    pub source: String,
    /// Samples waiting for the disk before new ones are dropped.
    pub queue_capacity: usize,
    /// Longest time between durable flushes while recording.
    pub flush_interval: Duration,
}

/// A sample as it arrived.
#[derive(Debug, Clone)]
pub struct Sample {
    pub topic: String,
    pub encoding: String,
    pub payload: Vec<u8>,
    pub received_ns: u64,
}

/// Why the recorder refused or failed.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    #[error("already recording {0}")]
    AlreadyRecording(String),
    #[error("not recording")]
    NotRecording,
    #[error("no episode to discard")]
    NothingToDiscard,
    /// Writing or finishing the episode failed (the `.partial` stays for salvage).
    #[error("recording {id} stopped: {source}")]
    Failed {
        id: String,
        #[source]
        source: EpisodeError,
    },
    #[error("recording {id} stopped: no file was open")]
    NoFile { id: String },
    /// The next episode id cannot be made.
    #[error(transparent)]
    Id(EpisodeIdError),
    #[error(transparent)]
    Storage(EpisodeError),
    #[error("the writer thread is gone")]
    WriterGone,
}

/// Equal when the same variant says the same thing: the sources (I/O and MCAP errors, which
/// cannot be compared) by their message.
impl PartialEq for RecorderError {
    fn eq(&self, other: &Self) -> bool {
        std::mem::discriminant(self) == std::mem::discriminant(other)
            && self.to_string() == other.to_string()
    }
}

/// A finished (or salvaged) episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Finished {
    pub id: EpisodeId,
    pub path: PathBuf,
    pub bytes: u64,
    pub messages: u64,
    pub duration_s: f64,
    pub cadence: Cadence,
    pub flags: Vec<String>,
    /// Time from the stop to the file being in place, ms.
    pub finalize_ms: f64,
}

/// What the status shows.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecorderStatus {
    pub recording: Option<String>,
    pub queue_depth: u64,
    pub dropped: BTreeMap<String, u64>,
    pub malformed: BTreeMap<String, u64>,
    pub written: u64,
    pub last_error: Option<String>,
    /// The running episode's cadence as of its last flush (at least once a second).
    pub cadence: Option<Cadence>,
}

#[derive(Clone)]
struct Message {
    topic: String,
    encoding: String,
    payload: Vec<u8>,
    log_ns: u64,
    publish_ns: u64,
    seq: Option<u64>,
}

enum Job {
    Start {
        id: EpisodeId,
        start_ns: u64,
        metadata: BTreeMap<String, String>,
        latched: Vec<Message>,
        compression: CompressionChoice,
    },
    Message(Message),
    Stop {
        end_ns: u64,
        reply: oneshot::Sender<Result<Finished, RecorderError>>,
    },
    Discard {
        id: EpisodeId,
        reply: oneshot::Sender<Result<PathBuf, RecorderError>>,
    },
}

/// What the live side and the writer thread share: counters bumped per sample are atomics,
/// the rest (touched on events and drops) sits behind a lock.
#[derive(Debug, Default)]
struct Shared {
    status: Mutex<RecorderStatus>,
    queue_depth: AtomicU64,
    written: AtomicU64,
}

impl Shared {
    fn with<R>(&self, f: impl FnOnce(&mut RecorderStatus) -> R) -> R {
        f(&mut self.status.lock().unwrap_or_else(PoisonError::into_inner))
    }

    fn snapshot(&self) -> RecorderStatus {
        RecorderStatus {
            queue_depth: self.queue_depth.load(Ordering::Relaxed),
            written: self.written.load(Ordering::Relaxed),
            ..self.with(|s| s.clone())
        }
    }
}

/// The producer's stamp and seq of a JSON message (every taco JSON message has both).
#[derive(Deserialize)]
struct StampSeq {
    stamp_ns: Option<u64>,
    seq: Option<u64>,
}

fn proto_stamp(t: Option<&taco_proto::Timestamp>) -> Option<u64> {
    t.map(taco_proto::Timestamp::total_nanos)
}

/// A sample's producer stamp and seq, after checking that it decodes as its encoding says.
pub fn stamp_and_seq(
    encoding: &str,
    payload: &[u8],
) -> Result<(Option<u64>, Option<u64>), DecodeError> {
    let msg = taco_proto::decode_any(encoding, payload)?;
    Ok(match &msg {
        AnyMessage::RawImage(m) => (proto_stamp(m.timestamp.as_ref()), None),
        AnyMessage::CompressedImage(m) => (proto_stamp(m.timestamp.as_ref()), None),
        AnyMessage::CameraCalibration(m) => (proto_stamp(m.timestamp.as_ref()), None),
        AnyMessage::FrameTransform(m) => (proto_stamp(m.timestamp.as_ref()), None),
        _ => serde_json::from_slice::<StampSeq>(payload)
            .map(|s| (s.stamp_ns, s.seq))
            .unwrap_or((None, None)),
    })
}

/// Topics whose newest sample opens every episode.
fn is_latched(topic: &str) -> bool {
    topic.ends_with("/calibration")
        || topic.ends_with("/extrinsics")
        || topic.ends_with("/teleop/status")
}

/// The live side of the recorder; the writer thread does the I/O.
pub struct Recorder {
    config: RecorderConfig,
    tx: Option<SyncSender<Job>>,
    thread: Option<std::thread::JoinHandle<()>>,
    shared: Arc<Shared>,
    recording: Option<EpisodeId>,
    last_finished: Option<EpisodeId>,
    next_counter: u32,
    latched: BTreeMap<String, Message>,
    /// Measures what lz4 and zstd gain and cost per channel, to choose each file's compression.
    probe: CompressionProbe,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("recording", &self.recording)
            .finish_non_exhaustive()
    }
}

/// The next free episode counter of `robot`: one past every id in raw/, meta/ and trash/.
fn next_counter(layout: &DatasetLayout, robot: &str) -> u32 {
    [layout.raw_dir(), layout.meta_dir(), layout.trash_dir()]
        .iter()
        .flat_map(|d| std::fs::read_dir(d).into_iter().flatten().flatten())
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let stem = name.split('.').next()?.to_owned();
            stem.parse::<EpisodeId>().ok()
        })
        .filter(|id| id.robot() == robot)
        .map(|id| id.counter() + 1)
        .max()
        .unwrap_or(1)
}

impl Recorder {
    /// A recorder writing into `config.layout` (folders are created when the first episode
    /// starts, so a bad root is reported then, in the status).
    pub fn new(config: RecorderConfig) -> Self {
        let (tx, rx) = mpsc::sync_channel(config.queue_capacity.max(1));
        let shared = Arc::new(Shared::default());
        let writer = WriterThread {
            config: config.clone(),
            shared: shared.clone(),
            active: None,
        };
        let thread = std::thread::Builder::new()
            .name("collector-writer".into())
            .spawn(move || writer.run(&rx))
            .ok();
        Self {
            next_counter: next_counter(&config.layout, &config.robot),
            config,
            tx: Some(tx),
            thread,
            shared,
            recording: None,
            last_finished: None,
            latched: BTreeMap::new(),
            probe: CompressionProbe::new(),
        }
    }

    pub fn status(&self) -> RecorderStatus {
        self.shared.snapshot()
    }

    fn send(&self, job: Job) -> Result<(), RecorderError> {
        self.tx
            .as_ref()
            .ok_or(RecorderError::WriterGone)?
            .send(job)
            .map_err(|_| RecorderError::WriterGone)
    }

    /// Starts an episode at `now_ns`; `metadata` joins the `episode` record (calibration…).
    pub fn start(
        &mut self,
        now_ns: u64,
        metadata: BTreeMap<String, String>,
    ) -> Result<EpisodeId, RecorderError> {
        if let Some(id) = &self.recording {
            return Err(RecorderError::AlreadyRecording(id.to_string()));
        }
        let id = EpisodeId::new(now_ns, &self.config.robot, self.next_counter)
            .map_err(RecorderError::Id)?;
        self.next_counter += 1;
        let metadata = recording::start_metadata(
            &self.config.layout,
            &id,
            &self.config.source,
            now_ns,
            self.config.operator.as_deref(),
            metadata,
        );
        let latched = self.latched.values().cloned().collect();
        self.shared.with(|s| {
            s.recording = Some(id.to_string());
            s.last_error = None;
        });
        self.send(Job::Start {
            id: id.clone(),
            start_ns: now_ns,
            metadata,
            latched,
            compression: self.probe.choose(),
        })?;
        self.recording = Some(id.clone());
        Ok(id)
    }

    /// Offers one sample; never blocks. Malformed samples and samples that find the queue
    /// full are counted, not written.
    pub fn offer(&mut self, sample: Sample) {
        let (stamp, seq) = match stamp_and_seq(&sample.encoding, &sample.payload) {
            Ok(s) => s,
            Err(e) => {
                tracing::debug!(topic = %sample.topic, error = %e, "malformed sample not recorded");
                self.shared
                    .with(|s| *s.malformed.entry(sample.topic).or_default() += 1);
                return;
            }
        };
        self.probe
            .observe(&sample.topic, &sample.payload, sample.received_ns);
        let msg = Message {
            publish_ns: stamp.unwrap_or(sample.received_ns),
            log_ns: sample.received_ns,
            seq,
            topic: sample.topic,
            encoding: sample.encoding,
            payload: sample.payload,
        };
        if is_latched(&msg.topic) {
            self.latched.insert(msg.topic.clone(), msg.clone());
        }
        if self.recording.is_none() {
            return;
        }
        let Some(tx) = &self.tx else { return };
        match tx.try_send(Job::Message(msg)) {
            Ok(()) => {
                self.shared.queue_depth.fetch_add(1, Ordering::Relaxed);
            }
            Err(TrySendError::Full(Job::Message(m))) => {
                self.shared
                    .with(|s| *s.dropped.entry(m.topic).or_default() += 1);
            }
            Err(_) => {}
        }
    }

    /// Stops the episode at `now_ns`; the receiver gets the finished episode.
    pub fn stop(
        &mut self,
        now_ns: u64,
    ) -> Result<oneshot::Receiver<Result<Finished, RecorderError>>, RecorderError> {
        let id = self.recording.take().ok_or(RecorderError::NotRecording)?;
        let (reply, rx) = oneshot::channel();
        self.send(Job::Stop {
            end_ns: now_ns,
            reply,
        })?;
        self.last_finished = Some(id);
        Ok(rx)
    }

    /// Moves the last episode (stopping it first if it is being recorded) to `trash/`.
    pub fn discard_last(
        &mut self,
        now_ns: u64,
    ) -> Result<(EpisodeId, oneshot::Receiver<Result<PathBuf, RecorderError>>), RecorderError> {
        if self.recording.is_some() {
            // Its result arrives before the discard's, on the same ordered queue.
            drop(self.stop(now_ns)?);
        }
        let id = self
            .last_finished
            .take()
            .ok_or(RecorderError::NothingToDiscard)?;
        let (reply, rx) = oneshot::channel();
        self.send(Job::Discard {
            id: id.clone(),
            reply,
        })?;
        Ok((id, rx))
    }

    /// Stops a running episode (finalized normally) and waits for the writer to end.
    pub fn shutdown(mut self, now_ns: u64) -> Option<Result<Finished, RecorderError>> {
        let rx = self.stop(now_ns).ok();
        self.join_writer();
        // The writer answered before it ended: the reply is there.
        rx.and_then(|mut rx| rx.try_recv().ok())
    }

    fn join_writer(&mut self) {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Recorder {
    /// An episode still running is finalized (nobody waits for the result); never blocks on
    /// anything but the writer thread finishing its queue.
    fn drop(&mut self) {
        if self.recording.is_some() {
            drop(self.stop(taco_proto::now_ns()));
        }
        self.join_writer();
    }
}

struct Active {
    /// `None` once a write failed (the `.partial` stays on disk for salvage).
    recording: Option<EpisodeRecording>,
    id: EpisodeId,
    dropped_at_start: BTreeMap<String, u64>,
    /// Why the episode stopped, kept for `stop` to report.
    error: Option<EpisodeError>,
    last_flush: Instant,
}

struct WriterThread {
    config: RecorderConfig,
    shared: Arc<Shared>,
    active: Option<Active>,
}

impl WriterThread {
    fn run(mut self, rx: &mpsc::Receiver<Job>) {
        loop {
            let wait = self.active.as_ref().map_or(Duration::from_secs(3600), |a| {
                self.config
                    .flush_interval
                    .saturating_sub(a.last_flush.elapsed())
            });
            match rx.recv_timeout(wait) {
                Ok(job) => self.handle(job),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => return,
            }
            self.flush_if_due();
        }
    }

    fn fail(&mut self, e: EpisodeError) {
        if let Some(a) = &mut self.active {
            let reason = e.to_string();
            tracing::error!(episode = %a.id, error = %reason, "recording stopped");
            a.recording = None;
            a.error = Some(e);
            let id = a.id.to_string();
            self.shared.with(|s| {
                s.last_error = Some(format!("recording {id} stopped: {reason}"));
                s.recording = None;
            });
        }
    }

    fn flush_if_due(&mut self) {
        let Some(a) = &mut self.active else { return };
        if a.last_flush.elapsed() < self.config.flush_interval {
            return;
        }
        a.last_flush = Instant::now();
        if let Some(r) = &mut a.recording {
            let cadence = r.cadence_so_far(taco_proto::now_ns());
            self.shared.with(|s| s.cadence = Some(cadence));
            if let Err(e) = r.flush() {
                self.fail(e);
            }
        }
    }

    fn handle(&mut self, job: Job) {
        match job {
            Job::Start {
                id,
                start_ns,
                metadata,
                latched,
                compression,
            } => self.start(id, start_ns, metadata, &latched, &compression),
            Job::Message(m) => {
                self.shared.queue_depth.fetch_sub(1, Ordering::Relaxed);
                self.write(&m, false);
            }
            Job::Stop { end_ns, reply } => {
                let _ = reply.send(self.stop(end_ns));
            }
            Job::Discard { id, reply } => {
                let _ = reply.send(self.discard(&id));
            }
        }
    }

    fn start(
        &mut self,
        id: EpisodeId,
        start_ns: u64,
        metadata: BTreeMap<String, String>,
        latched: &[Message],
        compression: &CompressionChoice,
    ) {
        let dropped_at_start = self.shared.with(|s| s.dropped.clone());
        let opened = EpisodeRecording::start(
            &self.config.layout,
            id.clone(),
            start_ns,
            metadata,
            compression,
        );
        self.active = Some(Active {
            recording: None,
            id,
            dropped_at_start,
            error: None,
            last_flush: Instant::now(),
        });
        match opened {
            Ok(r) => {
                if let Some(a) = &mut self.active {
                    a.recording = Some(r);
                }
                for m in latched {
                    // Not counted for cadence: they belong to before the episode.
                    self.write(m, true);
                }
            }
            Err(e) => self.fail(e),
        }
    }

    fn write(&mut self, m: &Message, latched: bool) {
        let Some(r) = self.active.as_mut().and_then(|a| a.recording.as_mut()) else {
            return;
        };
        let write = if latched {
            EpisodeRecording::write_latched
        } else {
            EpisodeRecording::write
        };
        let written = write(
            r,
            &m.topic,
            &m.encoding,
            m.log_ns,
            m.publish_ns,
            m.seq,
            &m.payload,
        );
        match written {
            Ok(()) => {
                self.shared.written.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => self.fail(e),
        }
    }

    fn stop(&mut self, end_ns: u64) -> Result<Finished, RecorderError> {
        let t0 = Instant::now();
        let a = self.active.take().ok_or(RecorderError::NotRecording)?;
        self.shared.with(|s| {
            s.recording = None;
            s.cadence = None;
        });
        let failed = |source: EpisodeError| RecorderError::Failed {
            id: a.id.to_string(),
            source,
        };
        if let Some(e) = a.error {
            return Err(failed(e));
        }
        let rec = a.recording.ok_or_else(|| RecorderError::NoFile {
            id: a.id.to_string(),
        })?;
        let dropped: BTreeMap<String, u64> = self.shared.with(|s| {
            s.dropped
                .iter()
                .filter_map(|(k, v)| {
                    let n = v - a.dropped_at_start.get(k).copied().unwrap_or(0);
                    (n > 0).then(|| (k.clone(), n))
                })
                .collect()
        });
        let episode = match rec.finish(end_ns, dropped, BTreeMap::new()) {
            Ok(e) => e,
            Err(FinishError::Sidecar { episode, source }) => {
                // The episode file is complete and carries the same facts in its metadata;
                // the missing sidecar is reported, not retried.
                self.shared
                    .with(|s| s.last_error = Some(source.to_string()));
                *episode
            }
            Err(FinishError::Episode(e)) => {
                self.shared
                    .with(|s| s.last_error = Some(format!("finalizing {}: {e}", a.id)));
                return Err(failed(e));
            }
        };
        Ok(Finished {
            id: episode.id,
            path: episode.path,
            bytes: episode.bytes,
            messages: episode.messages,
            duration_s: episode.duration_s,
            cadence: episode.cadence,
            flags: episode.flags,
            finalize_ms: t0.elapsed().as_secs_f64() * 1e3,
        })
    }

    fn discard(&mut self, id: &EpisodeId) -> Result<PathBuf, RecorderError> {
        episode::discard(&self.config.layout, id).map_err(RecorderError::Storage)
    }
}
