//! `taco collect`: the recorder on the bus. Subscribes to everything under `taco/<robot>/`,
//! starts and stops episodes on teleop's record events, discards on `discard_last`, salvages
//! the `.partial` files a crash left before recording anything, and publishes
//! `collector/status` every second and `collector/episode` on every episode event.

use std::collections::BTreeMap;
use std::future::Future;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use taco_bus::{Bus, BusError, Delivery, Publisher};
use taco_dataset::{DatasetLayout, salvage};
use taco_proto::{
    CollectorStatus, EpisodeEvent, EpisodeEventKind, EpisodeSummary, LiveCadence, TeleopEvent,
    TeleopEventKind, WireMessage, now_ns,
};

use crate::dataset_service::DatasetFiles;
use crate::recorder::{Recorder, RecorderConfig, RecorderError, Sample};

/// Flags of `taco collect` (the bus flags come separately).
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct CollectArgs {
    /// Dataset root: episodes go to `<root>/<dataset>/raw/`.
    #[arg(long, default_value = "data")]
    pub root: PathBuf,
    /// Dataset name.
    #[arg(long, default_value = "play")]
    pub dataset: String,
    /// Operator name recorded with each episode.
    #[arg(long)]
    pub operator: Option<String>,
    /// Samples waiting for the disk before new ones are dropped (and counted).
    #[arg(long, default_value_t = 4096)]
    pub queue: usize,
    /// Longest time between durable flushes while recording, ms (at most 1000).
    #[arg(long, default_value_t = 500)]
    pub flush_ms: u64,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    pub duration_s: Option<f64>,
}

impl Default for CollectArgs {
    fn default() -> Self {
        Self {
            root: PathBuf::from("data"),
            dataset: "play".into(),
            operator: None,
            queue: 4096,
            flush_ms: 500,
            duration_s: None,
        }
    }
}

impl CollectArgs {
    /// The dataset's layout, or why the flags cannot be used (checked before the bus opens).
    pub fn validate(&self) -> Result<DatasetLayout, NodeError> {
        taco_bus::node::check_duration_s(self.duration_s)?;
        if !(1..=1000).contains(&self.flush_ms) {
            return Err(NodeError::Flags(format!(
                "--flush-ms {} must be within 1..=1000 (a crash loses at most this much)",
                self.flush_ms
            )));
        }
        if self.queue == 0 {
            return Err(NodeError::Flags("--queue must be at least 1".into()));
        }
        DatasetLayout::new(&self.root, &self.dataset).map_err(|source| NodeError::Dataset {
            dataset: self.dataset.clone(),
            source,
        })
    }
}

#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("invalid flags: {0}")]
    Flags(String),
    #[error("invalid flags: --dataset {dataset:?}: {source}")]
    Dataset {
        dataset: String,
        #[source]
        source: taco_proto::KeyError,
    },
    #[error("invalid flags: {0}")]
    Flag(#[from] taco_bus::node::FlagError),
}

/// What the node did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CollectReport {
    pub finalized: Vec<String>,
    pub salvaged: Vec<String>,
    pub discarded: Vec<String>,
    pub failed: Vec<String>,
    pub samples: u64,
    /// Worst time from record_stop to the file in place, ms.
    pub worst_finalize_ms: f64,
}

/// A `.partial` the collector could not salvage (it is left in place).
#[derive(Debug, thiserror::Error)]
#[error("salvaging {}: {source}", partial.display())]
pub struct SalvageFailed {
    pub partial: PathBuf,
    #[source]
    pub source: salvage::SalvageError,
}

/// Salvages every `.partial` of the dataset (a crash's leftovers, sidecars included): the
/// `salvaged` event of each, or why it failed (the file is then left in place).
pub fn salvage_all(layout: &DatasetLayout) -> Vec<Result<EpisodeEvent, SalvageFailed>> {
    salvage::partials(layout)
        .into_iter()
        .map(|partial| {
            let s =
                salvage::salvage(layout, &partial, now_ns()).map_err(|source| SalvageFailed {
                    partial: partial.clone(),
                    source,
                })?;
            let info = s.sidecar.salvage.as_ref();
            tracing::warn!(
                episode = %s.id,
                recovered_messages = s.sidecar.messages,
                lost_tail_bytes = info.map_or(0, |i| i.lost_tail_bytes),
                "salvaged an episode left by a crash"
            );
            Ok(EpisodeEvent {
                stamp_ns: now_ns(),
                seq: 0,
                kind: EpisodeEventKind::Salvaged,
                dataset: layout.name().to_owned(),
                episode_id: s.id.to_string(),
                summary: Some(EpisodeSummary {
                    duration_s: s.sidecar.duration_s,
                    message_count: s.sidecar.messages,
                    bytes: s.sidecar.bytes,
                    incomplete: true,
                    flags: s.sidecar.flags,
                }),
            })
        })
        .collect()
}

/// Free bytes on the filesystem holding `path` (None where it cannot be read).
fn disk_free_bytes(path: &std::path::Path) -> Option<u64> {
    let probe = std::iter::successors(Some(path), |p| p.parent()).find(|p| p.exists())?;
    let st = rustix::fs::statvfs(probe).ok()?;
    Some(st.f_bavail.saturating_mul(st.f_frsize))
}

/// The node's state between samples: the recorder and what is announced.
struct Collector {
    recorder: Recorder,
    episode_pub: Publisher<EpisodeEvent>,
    dataset: String,
    /// `teleop/event` of this robot: the samples that start, stop and discard episodes.
    event_key: String,
    event_seq: u64,
    last_error: Option<String>,
    report: CollectReport,
}

impl Collector {
    async fn announce(
        &mut self,
        kind: EpisodeEventKind,
        episode_id: String,
        summary: Option<EpisodeSummary>,
    ) -> Result<(), NodeError> {
        self.event_seq += 1;
        let event = EpisodeEvent {
            stamp_ns: now_ns(),
            seq: self.event_seq,
            kind,
            dataset: self.dataset.clone(),
            episode_id,
            summary,
        };
        Ok(self.episode_pub.put(&event).await?)
    }

    fn failed(&mut self, what: &str, e: &RecorderError) {
        tracing::error!(error = %e, "{what}");
        self.last_error = Some(e.to_string());
    }

    /// A sample from the bus: recorded, and acted on when it is a record event of teleop.
    async fn on_sample(&mut self, sample: Sample) -> Result<(), NodeError> {
        let event = (sample.topic == self.event_key)
            .then(|| TeleopEvent::decode(&sample.payload).ok())
            .flatten();
        let received_ns = sample.received_ns;
        match event.map(|e| (e.kind, e.detail)) {
            Some((TeleopEventKind::RecordStart, detail)) => {
                // The event (with the calibration) opens the episode and is its first message.
                match self.recorder.start(received_ns, detail) {
                    Ok(id) => {
                        tracing::info!(episode = %id, "recording");
                        self.recorder.offer(sample);
                        self.announce(EpisodeEventKind::Started, id.to_string(), None)
                            .await?;
                    }
                    Err(e) => {
                        tracing::warn!(error = %e, "record_start ignored");
                        self.recorder.offer(sample);
                    }
                }
            }
            Some((TeleopEventKind::RecordStop, _)) => {
                // The stop event is the episode's last message.
                self.recorder.offer(sample);
                let rx = match self.recorder.stop(received_ns) {
                    Ok(rx) => rx,
                    Err(e) => {
                        tracing::warn!(error = %e, "record_stop ignored");
                        return Ok(());
                    }
                };
                match rx.await.unwrap_or(Err(RecorderError::WriterGone)) {
                    Ok(f) => {
                        tracing::info!(episode = %f.id, messages = f.messages, bytes = f.bytes, finalize_ms = f.finalize_ms, flags = f.flags.len(), "episode finalized");
                        self.report.worst_finalize_ms =
                            self.report.worst_finalize_ms.max(f.finalize_ms);
                        self.report.finalized.push(f.id.to_string());
                        let summary = EpisodeSummary {
                            duration_s: f.duration_s,
                            message_count: f.messages,
                            bytes: f.bytes,
                            incomplete: false,
                            flags: f.flags,
                        };
                        self.announce(EpisodeEventKind::Finalized, f.id.to_string(), Some(summary))
                            .await?;
                    }
                    Err(e) => {
                        self.failed("episode not finalized", &e);
                        self.report.failed.push(e.to_string());
                    }
                }
            }
            Some((TeleopEventKind::DiscardLast, _)) => {
                self.recorder.offer(sample);
                let (id, rx) = match self.recorder.discard_last(received_ns) {
                    Ok(d) => d,
                    Err(e) => {
                        tracing::warn!(error = %e, "discard_last ignored");
                        return Ok(());
                    }
                };
                match rx.await.unwrap_or(Err(RecorderError::WriterGone)) {
                    Ok(to) => {
                        tracing::info!(episode = %id, to = %to.display(), "episode discarded (recoverable)");
                        self.report.discarded.push(id.to_string());
                        self.announce(EpisodeEventKind::Discarded, id.to_string(), None)
                            .await?;
                    }
                    Err(e) => self.failed("discard failed", &e),
                }
            }
            _ => self.recorder.offer(sample),
        }
        Ok(())
    }

    fn status(
        &self,
        seq: u64,
        subscriber_overflow: u64,
        root: &std::path::Path,
    ) -> CollectorStatus {
        let s = self.recorder.status();
        let mut dropped = s.dropped;
        for (k, v) in s.malformed {
            dropped.insert(format!("malformed:{k}"), v);
        }
        if subscriber_overflow > 0 {
            dropped.insert("subscriber queue".into(), subscriber_overflow);
        }
        CollectorStatus {
            stamp_ns: now_ns(),
            seq,
            recording: s.recording.is_some(),
            dataset: self.dataset.clone(),
            episode_id: s.recording,
            queue_depths: BTreeMap::from([("writer".to_owned(), s.queue_depth)]),
            dropped,
            disk_free_bytes: disk_free_bytes(root),
            last_error: s.last_error.or_else(|| self.last_error.clone()),
            cadence_flags: s
                .cadence
                .as_ref()
                .map(|c| c.flags.clone())
                .unwrap_or_default(),
            cadence: s
                .cadence
                .map(|c| {
                    c.channels
                        .into_iter()
                        .map(|(topic, ch)| {
                            let live = LiveCadence {
                                messages: ch.messages,
                                target_hz: ch.target_hz,
                                achieved_hz: ch.achieved_hz,
                                missing: ch.missing_by_seq + ch.missing_by_stamp,
                                worst_gap_ms: ch.worst_gap_ms,
                            };
                            (topic, live)
                        })
                        .collect()
                })
                .unwrap_or_default(),
        }
    }
}

/// Runs the node until `shutdown` resolves or `--duration-s` passes.
pub async fn run(
    bus: &Bus,
    args: &CollectArgs,
    shutdown: impl Future<Output = ()>,
) -> Result<CollectReport, NodeError> {
    let layout = args.validate()?;
    let keys = bus.keys().clone();
    let status_pub = bus
        .publisher::<CollectorStatus>(&keys.collector_status())
        .await?;
    let episode_pub = bus
        .publisher::<EpisodeEvent>(&keys.collector_episode())
        .await?;
    let _alive = bus.alive("collector", keys.robot()).await?;
    let salvaged = salvage_all(&layout);
    // The dataset service answers for the dataset being recorded, beside the recording.
    let (stop_service, service_stopped) = tokio::sync::oneshot::channel::<()>();
    let service = {
        let bus = bus.clone();
        let files = Arc::new(DatasetFiles::new(layout.clone()));
        tokio::spawn(async move {
            crate::dataset_node::serve(&bus, files, async {
                let _ = service_stopped.await;
            })
            .await
        })
    };
    let mut node = Collector {
        recorder: Recorder::new(RecorderConfig {
            layout,
            robot: keys.robot().to_owned(),
            operator: args.operator.clone(),
            source: "collector".into(),
            queue_capacity: args.queue,
            flush_interval: Duration::from_millis(args.flush_ms),
        }),
        episode_pub,
        dataset: args.dataset.clone(),
        event_key: keys.teleop_event(),
        event_seq: 0,
        last_error: None,
        report: CollectReport::default(),
    };
    for result in salvaged {
        match result {
            Ok(ev) => {
                node.report.salvaged.push(ev.episode_id.clone());
                node.announce(ev.kind, ev.episode_id, ev.summary).await?;
            }
            Err(e) => {
                tracing::error!(error = %e, "salvage failed; the .partial is left in place");
                node.last_error = Some(e.to_string());
            }
        }
    }

    let mut samples = bus
        .raw_subscriber(&keys.robot_all(), Delivery::Queue(args.queue))
        .await?;
    let own = [keys.collector_status(), keys.collector_episode()];
    let mut ticker = tokio::time::interval(Duration::from_secs(1));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let stop = taco_bus::node::until(shutdown, args.duration_s);
    tokio::pin!(stop);
    let mut status_seq = 0u64;
    tracing::info!(dataset = %args.dataset, root = %args.root.display(), "collector running");
    loop {
        tokio::select! {
            () = &mut stop => break,
            raw = samples.recv() => {
                let raw = raw?;
                if own.contains(&raw.key) {
                    continue;
                }
                node.report.samples += 1;
                node.on_sample(Sample {
                    payload: raw.payload.to_bytes().into_owned(),
                    topic: raw.key,
                    encoding: raw.encoding,
                    received_ns: raw.received_ns,
                })
                .await?;
            }
            _ = ticker.tick() => {
                status_seq += 1;
                let status = node.status(status_seq, samples.stats().overflowed, &args.root);
                status_pub.put(&status).await?;
            }
        }
    }
    let Collector {
        recorder,
        mut report,
        ..
    } = node;
    let end_ns = now_ns();
    let result = tokio::task::spawn_blocking(move || recorder.shutdown(end_ns))
        .await
        .ok()
        .flatten();
    let _ = stop_service.send(());
    match service.await {
        Ok(Ok(served)) => tracing::info!(
            answered = served.answered,
            bytes = served.bytes_sent,
            "dataset service stopped"
        ),
        Ok(Err(e)) => tracing::warn!(error = %e, "the dataset service stopped with an error"),
        Err(e) => tracing::warn!(error = %e, "the dataset service task failed"),
    }
    match result {
        Some(Ok(f)) => report.finalized.push(f.id.to_string()),
        Some(Err(e)) => report.failed.push(e.to_string()),
        None => {}
    }
    tracing::info!(
        finalized = report.finalized.len(),
        salvaged = report.salvaged.len(),
        samples = report.samples,
        "collector stopped"
    );
    Ok(report)
}
