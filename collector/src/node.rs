//! `taco collect`: the recorder on the bus. Subscribes to everything under `taco/<robot>/`,
//! starts and stops episodes on teleop's record events, discards on `discard_last`, salvages
//! the `.partial` files a crash left before recording anything, and publishes
//! `collector/status` every second and `collector/episode` on every episode event.

use std::collections::BTreeMap;
use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;

use taco_bus::{Bus, BusError, Delivery};
use taco_dataset::sidecar::{SIDECAR_VERSION, Sidecar};
use taco_dataset::{DatasetLayout, salvage};
use taco_proto::{
    CollectorStatus, EpisodeEvent, EpisodeEventKind, EpisodeSummary, TeleopEvent, TeleopEventKind,
    WireMessage, now_ns,
};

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
        taco_bus::node::check_duration_s(self.duration_s).map_err(NodeError::Flags)?;
        if !(1..=1000).contains(&self.flush_ms) {
            return Err(NodeError::Flags(format!(
                "--flush-ms {} must be within 1..=1000 (a crash loses at most this much)",
                self.flush_ms
            )));
        }
        if self.queue == 0 {
            return Err(NodeError::Flags("--queue must be at least 1".into()));
        }
        DatasetLayout::new(&self.root, &self.dataset)
            .map_err(|e| NodeError::Flags(format!("--dataset {:?}: {e}", self.dataset)))
    }
}

#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("invalid flags: {0}")]
    Flags(String),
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

/// Salvages every `.partial` of the dataset (a crash's leftovers) and writes their sidecars.
pub fn salvage_all(layout: &DatasetLayout, dataset: &str) -> Vec<Result<EpisodeEvent, String>> {
    salvage::partials(layout)
        .into_iter()
        .map(|partial| {
            let s = salvage::salvage(layout, &partial, now_ns())
                .map_err(|e| format!("salvaging {}: {e}", partial.display()))?;
            let end_ns = s.last_log_ns.unwrap_or(0);
            let start_ns = s
                .start_metadata
                .get("start_ns")
                .and_then(|v| v.parse().ok())
                .or(s.first_log_ns)
                .unwrap_or(0);
            let mut flags = vec!["incomplete".to_owned()];
            flags.extend(s.cadence.flags.iter().cloned());
            let duration_s = end_ns.saturating_sub(start_ns) as f64 / 1e9;
            let sidecar = Sidecar {
                version: SIDECAR_VERSION,
                episode_id: s.id.to_string(),
                dataset: dataset.to_owned(),
                robot: s.id.robot().to_owned(),
                operator: s.start_metadata.get("operator").cloned(),
                calibration_id: s.start_metadata.get("calibration_id").cloned(),
                source: s
                    .start_metadata
                    .get("source")
                    .cloned()
                    .unwrap_or_else(|| "collector".into()),
                start_ns,
                end_ns,
                duration_s,
                messages: s.info.recovered_messages,
                bytes: s.bytes,
                incomplete: true,
                salvage: Some(s.info.clone()),
                cadence: Some(s.cadence.clone()),
                flags: flags.clone(),
                ..Sidecar::default()
            };
            sidecar
                .write(&layout.sidecar(&s.id))
                .map_err(|e| format!("writing the sidecar of {}: {e}", s.id))?;
            tracing::warn!(
                episode = %s.id,
                recovered_messages = s.info.recovered_messages,
                lost_tail_bytes = s.info.lost_tail_bytes,
                "salvaged an episode left by a crash"
            );
            Ok(EpisodeEvent {
                stamp_ns: now_ns(),
                seq: 0,
                kind: EpisodeEventKind::Salvaged,
                dataset: dataset.to_owned(),
                episode_id: s.id.to_string(),
                summary: Some(EpisodeSummary {
                    duration_s,
                    message_count: s.info.recovered_messages,
                    bytes: s.bytes,
                    incomplete: true,
                    flags,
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
    let mut report = CollectReport::default();
    let mut event_seq = 0u64;
    let mut last_error: Option<String> = None;

    for result in salvage_all(&layout, &args.dataset) {
        match result {
            Ok(mut ev) => {
                event_seq += 1;
                ev.seq = event_seq;
                report.salvaged.push(ev.episode_id.clone());
                episode_pub.put(&ev).await?;
            }
            Err(e) => {
                tracing::error!(error = %e, "salvage failed; the .partial is left in place");
                last_error = Some(e);
            }
        }
    }

    let mut recorder = Recorder::new(RecorderConfig {
        layout: layout.clone(),
        dataset: args.dataset.clone(),
        robot: keys.robot().to_owned(),
        operator: args.operator.clone(),
        source: "collector".into(),
        queue_capacity: args.queue,
        flush_interval: Duration::from_millis(args.flush_ms),
    });
    let mut samples = bus
        .raw_subscriber(&keys.robot_all(), Delivery::Queue(args.queue))
        .await?;
    let own = [keys.collector_status(), keys.collector_episode()];
    let event_key = keys.teleop_event();
    let mut ticker = tokio::time::interval(Duration::from_secs(1));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let stop = taco_bus::node::until(shutdown, args.duration_s);
    tokio::pin!(stop);
    let mut status_seq = 0u64;
    tracing::info!(dataset = %args.dataset, root = %args.root.display(), "collector running");

    let episode_event = |kind, id: &str, summary, seq: &mut u64| {
        *seq += 1;
        EpisodeEvent {
            stamp_ns: now_ns(),
            seq: *seq,
            kind,
            dataset: args.dataset.clone(),
            episode_id: id.to_owned(),
            summary,
        }
    };

    loop {
        tokio::select! {
            () = &mut stop => break,
            raw = samples.recv() => {
                let raw = raw?;
                if own.contains(&raw.key) {
                    continue;
                }
                report.samples += 1;
                let teleop_event = (raw.key == event_key)
                    .then(|| TeleopEvent::decode(&raw.payload.to_bytes()).ok())
                    .flatten();
                let sample = Sample {
                    topic: raw.key.clone(),
                    encoding: raw.encoding.clone(),
                    payload: raw.payload.to_bytes().into_owned(),
                    received_ns: raw.received_ns,
                };
                let Some(ev) = teleop_event else {
                    recorder.offer(sample);
                    continue;
                };
                match ev.kind {
                    TeleopEventKind::RecordStart => {
                        let metadata: BTreeMap<String, String> = ev.detail.clone();
                        match recorder.start(raw.received_ns, metadata) {
                            Ok(id) => {
                                tracing::info!(episode = %id, "recording");
                                recorder.offer(sample);
                                let e = episode_event(EpisodeEventKind::Started, &id.to_string(), None, &mut event_seq);
                                episode_pub.put(&e).await?;
                            }
                            Err(e) => {
                                tracing::warn!(error = %e, "record_start ignored");
                                recorder.offer(sample);
                            }
                        }
                    }
                    TeleopEventKind::RecordStop => {
                        // The stop event is the episode's last message.
                        recorder.offer(sample);
                        match recorder.stop(raw.received_ns) {
                            Ok(rx) => {
                                let result = rx.await.unwrap_or(Err(RecorderError::WriterGone));
                                match result {
                                    Ok(f) => {
                                        tracing::info!(episode = %f.id, messages = f.messages, bytes = f.bytes, finalize_ms = f.finalize_ms, flags = f.flags.len(), "episode finalized");
                                        report.worst_finalize_ms = report.worst_finalize_ms.max(f.finalize_ms);
                                        report.finalized.push(f.id.to_string());
                                        let summary = EpisodeSummary {
                                            duration_s: f.duration_s,
                                            message_count: f.messages,
                                            bytes: f.bytes,
                                            incomplete: false,
                                            flags: f.flags.clone(),
                                        };
                                        let e = episode_event(EpisodeEventKind::Finalized, &f.id.to_string(), Some(summary), &mut event_seq);
                                        episode_pub.put(&e).await?;
                                    }
                                    Err(e) => {
                                        tracing::error!(error = %e, "episode not finalized");
                                        report.failed.push(e.to_string());
                                        last_error = Some(e.to_string());
                                    }
                                }
                            }
                            Err(e) => tracing::warn!(error = %e, "record_stop ignored"),
                        }
                    }
                    TeleopEventKind::DiscardLast => {
                        recorder.offer(sample);
                        match recorder.discard_last(raw.received_ns) {
                            Ok((id, rx)) => match rx.await.unwrap_or(Err(RecorderError::WriterGone)) {
                                Ok(to) => {
                                    tracing::info!(episode = %id, to = %to.display(), "episode discarded (recoverable)");
                                    report.discarded.push(id.to_string());
                                    let e = episode_event(EpisodeEventKind::Discarded, &id.to_string(), None, &mut event_seq);
                                    episode_pub.put(&e).await?;
                                }
                                Err(e) => {
                                    tracing::error!(error = %e, "discard failed");
                                    last_error = Some(e.to_string());
                                }
                            },
                            Err(e) => tracing::warn!(error = %e, "discard_last ignored"),
                        }
                    }
                    _ => recorder.offer(sample),
                }
            }
            _ = ticker.tick() => {
                let s = recorder.status();
                status_seq += 1;
                let mut dropped = s.dropped.clone();
                for (k, v) in &s.malformed {
                    dropped.insert(format!("malformed:{k}"), *v);
                }
                let sub = samples.stats();
                if sub.overflowed > 0 {
                    dropped.insert("subscriber queue".into(), sub.overflowed);
                }
                let status = CollectorStatus {
                    stamp_ns: now_ns(),
                    seq: status_seq,
                    recording: s.recording.is_some(),
                    dataset: args.dataset.clone(),
                    episode_id: s.recording.clone().or_else(|| recorder.recording().map(ToString::to_string)),
                    queue_depths: BTreeMap::from([("writer".to_owned(), s.queue_depth)]),
                    dropped,
                    disk_free_bytes: disk_free_bytes(&args.root),
                    last_error: s.last_error.clone().or_else(|| last_error.clone()),
                };
                status_pub.put(&status).await?;
            }
        }
    }
    let end_ns = now_ns();
    let result = tokio::task::spawn_blocking(move || recorder.shutdown(end_ns))
        .await
        .ok()
        .flatten();
    if let Some(result) = result {
        match result {
            Ok(f) => report.finalized.push(f.id.to_string()),
            Err(e) => report.failed.push(e.to_string()),
        }
    }
    tracing::info!(
        finalized = report.finalized.len(),
        salvaged = report.salvaged.len(),
        samples = report.samples,
        "collector stopped"
    );
    Ok(report)
}
