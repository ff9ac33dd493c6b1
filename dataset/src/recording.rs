//! One episode being recorded, from its `episode_start` record to its sidecar: the part of
//! recording that the live collector and the simulator's generator share, so that a live
//! session and generated play produce the same files (raw MCAP, `cadence` and `episode`
//! metadata records, `meta/<id>.json`).
//!
//! Synchronous and single-threaded: the collector runs it on its writer thread behind a
//! bounded queue, the generator inline on its simulated clock.

use std::collections::BTreeMap;
use std::path::PathBuf;

use crate::cadence::{CADENCE_RECORD, Cadence, CadenceTracker};
use crate::compression::CompressionChoice;
use crate::episode::{EpisodeError, EpisodeWriter};
use crate::sidecar::{Sidecar, SidecarError};
use crate::{DatasetLayout, EpisodeId};

/// Name of the metadata record written when an episode starts (what a salvage reads back).
pub const EPISODE_START_RECORD: &str = "episode_start";

/// The `episode_start` metadata every episode carries; `extra` (calibration, generator
/// settings…) is added to it.
pub fn start_metadata(
    layout: &DatasetLayout,
    id: &EpisodeId,
    source: &str,
    start_ns: u64,
    operator: Option<&str>,
    extra: BTreeMap<String, String>,
) -> BTreeMap<String, String> {
    let mut m = extra;
    m.extend([
        ("episode_id".to_owned(), id.to_string()),
        ("dataset".to_owned(), layout.name().to_owned()),
        ("robot".to_owned(), id.robot().to_owned()),
        ("source".to_owned(), source.to_owned()),
        ("start_ns".to_owned(), start_ns.to_string()),
        (
            "software".to_owned(),
            concat!("taco ", env!("CARGO_PKG_VERSION")).to_owned(),
        ),
    ]);
    if let Some(op) = operator {
        m.insert("operator".into(), op.to_owned());
    }
    m
}

/// An episode being written.
#[derive(Debug)]
pub struct EpisodeRecording {
    id: EpisodeId,
    layout: DatasetLayout,
    writer: EpisodeWriter,
    tracker: CadenceTracker,
    start_ns: u64,
    start_metadata: BTreeMap<String, String>,
}

/// A finished episode: its file, sidecar facts and cadence.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedEpisode {
    pub id: EpisodeId,
    pub path: PathBuf,
    pub bytes: u64,
    pub messages: u64,
    pub duration_s: f64,
    pub cadence: Cadence,
    /// Cadence flags, and a flag per topic the recorder dropped messages of.
    pub flags: Vec<String>,
    pub sidecar: Sidecar,
}

/// Why an episode could not be finished: the file, or (with the file complete and in place)
/// its sidecar.
#[derive(Debug, thiserror::Error)]
pub enum FinishError {
    #[error(transparent)]
    Episode(#[from] EpisodeError),
    /// The episode file is complete and carries the same facts in its metadata records.
    #[error("episode {} is complete but its sidecar is not: {source}", episode.id)]
    Sidecar {
        episode: Box<RecordedEpisode>,
        source: SidecarError,
    },
}

impl EpisodeRecording {
    /// Opens `raw/<id>.mcap.partial` with the chunk compression `compression` chose and
    /// writes the `episode_start` record (see [`start_metadata`]), the choice and its grounds
    /// included.
    pub fn start(
        layout: &DatasetLayout,
        id: EpisodeId,
        start_ns: u64,
        mut start_metadata: BTreeMap<String, String>,
        compression: &CompressionChoice,
    ) -> Result<Self, EpisodeError> {
        start_metadata.insert(
            "compression".into(),
            compression.compression.as_str().into(),
        );
        start_metadata.insert(
            "compression_probe".into(),
            serde_json::to_string(compression).unwrap_or_default(),
        );
        let mut writer = EpisodeWriter::create_with(layout, &id, compression.mcap())?;
        writer.write_metadata(EPISODE_START_RECORD, start_metadata.clone())?;
        Ok(Self {
            id,
            layout: layout.clone(),
            writer,
            tracker: CadenceTracker::new(),
            start_ns,
            start_metadata,
        })
    }

    pub fn id(&self) -> &EpisodeId {
        &self.id
    }

    pub fn messages(&self) -> u64 {
        self.writer.messages()
    }

    /// Writes one sample's wire bytes and counts it for the cadence (see
    /// [`EpisodeWriter::write`] for the times).
    pub fn write(
        &mut self,
        topic: &str,
        encoding: &str,
        log_time_ns: u64,
        publish_time_ns: u64,
        seq: Option<u64>,
        payload: &[u8],
    ) -> Result<(), EpisodeError> {
        self.write_latched(topic, encoding, log_time_ns, publish_time_ns, seq, payload)?;
        self.tracker
            .observe_received(topic, publish_time_ns, log_time_ns, seq);
        Ok(())
    }

    /// Writes a sample from before the episode (a latched calibration): in the file, not in
    /// the cadence.
    pub fn write_latched(
        &mut self,
        topic: &str,
        encoding: &str,
        log_time_ns: u64,
        publish_time_ns: u64,
        seq: Option<u64>,
        payload: &[u8],
    ) -> Result<(), EpisodeError> {
        self.writer.write(
            topic,
            encoding,
            log_time_ns,
            publish_time_ns,
            seq.unwrap_or(0),
            payload,
        )
    }

    pub fn attach(
        &mut self,
        name: &str,
        media_type: &str,
        data: &[u8],
    ) -> Result<(), EpisodeError> {
        self.writer.attach(name, media_type, data)
    }

    /// The cadence report of what was written so far, as if the episode ended at `now_ns`.
    pub fn cadence_so_far(&self, now_ns: u64) -> Cadence {
        self.tracker
            .finish(self.start_ns, now_ns.max(self.start_ns))
    }

    /// See [`EpisodeWriter::flush`].
    pub fn flush(&mut self) -> Result<(), EpisodeError> {
        self.writer.flush()
    }

    /// Ends the episode at `end_ns`: writes the `cadence` and `episode` records, puts the file
    /// in place and writes its sidecar. `dropped` = messages the recorder dropped per topic;
    /// `extra` joins the `episode` record (`ended_by`…).
    pub fn finish(
        self,
        end_ns: u64,
        dropped: BTreeMap<String, u64>,
        extra: BTreeMap<String, String>,
    ) -> Result<RecordedEpisode, FinishError> {
        let Self {
            id,
            layout,
            mut writer,
            tracker,
            start_ns,
            start_metadata,
        } = self;
        let end_ns = end_ns.max(start_ns);
        let cadence = tracker.finish(start_ns, end_ns);
        let mut flags = cadence.flags.clone();
        for (topic, n) in &dropped {
            flags.push(format!("{topic}: {n} dropped by the recorder"));
        }
        let messages = writer.messages();
        let mut metadata = start_metadata.clone();
        metadata.extend(extra);
        metadata.extend([
            ("end_ns".to_owned(), end_ns.to_string()),
            ("messages".to_owned(), messages.to_string()),
            ("incomplete".to_owned(), "false".to_owned()),
            ("flags".to_owned(), flags.join("; ")),
        ]);
        writer.write_metadata(CADENCE_RECORD, cadence.to_metadata())?;
        let finished = writer.finish(metadata)?;
        let duration_s = (end_ns - start_ns) as f64 / 1e9;
        let sidecar = Sidecar {
            end_ns,
            duration_s,
            messages,
            bytes: finished.bytes,
            dropped,
            cadence: Some(cadence.clone()),
            flags: flags.clone(),
            ..Sidecar::for_episode(&id, layout.name(), &start_metadata)
        };
        let written = sidecar.write(&layout.sidecar(&id));
        let episode = RecordedEpisode {
            id,
            path: finished.path,
            bytes: finished.bytes,
            messages,
            duration_s,
            cadence,
            flags,
            sidecar,
        };
        match written {
            Ok(()) => Ok(episode),
            Err(source) => Err(FinishError::Sidecar {
                episode: Box::new(episode),
                source,
            }),
        }
    }
}
