//! An episode recorded with lz4 chunks (the probe's middle choice) reads back through every
//! reader of this crate: the summary and metadata readers, a plain message read (what derive
//! does), and salvage of its `.partial` after a crash.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::collections::BTreeMap;

use taco_dataset::compression::{Codec, CompressionChoice};
use taco_dataset::recording::{EpisodeRecording, start_metadata};
use taco_dataset::{DatasetLayout, EpisodeId, reader, salvage};
use taco_proto::{RawImage, RobotState, WireMessage, examples};

const PERIOD_NS: u64 = 33_333_333;
const DEPTH: &str = "taco/r1/camera/static/depth";
const STATE: &str = "taco/r1/robot/state";

fn lz4_choice() -> CompressionChoice {
    CompressionChoice {
        compression: Codec::Lz4,
        ..CompressionChoice::default_zstd()
    }
}

/// Writes `ticks` ticks (a depth frame and a state each) into `rec`; their payloads.
fn write_ticks(rec: &mut EpisodeRecording, from: u64, ticks: u64) -> Vec<Vec<u8>> {
    let depth = examples::raw_depth(320, 240).encode().unwrap();
    let mut written = Vec::new();
    for i in from..from + ticks {
        let ns = 1_000 + i * PERIOD_NS;
        let state = RobotState {
            stamp_ns: ns,
            seq: i,
            ..examples::robot_state()
        }
        .encode()
        .unwrap();
        rec.write(DEPTH, RawImage::ENCODING, ns, ns, None, &depth)
            .unwrap();
        rec.write(STATE, RobotState::ENCODING, ns, ns, Some(i), &state)
            .unwrap();
        written.extend([depth.clone(), state]);
    }
    written
}

#[test]
fn an_lz4_episode_reads_back_through_the_dataset_readers() {
    let dir = tempfile::tempdir().unwrap();
    let layout = DatasetLayout::new(dir.path(), "play").unwrap();
    let id = EpisodeId::new(1_797_206_400_000_000_000, "r1", 1).unwrap();
    let meta = start_metadata(&layout, &id, "test", 1_000, None, BTreeMap::new());
    let mut rec = EpisodeRecording::start(&layout, id.clone(), 1_000, meta, &lz4_choice()).unwrap();
    let written = write_ticks(&mut rec, 0, 60);
    let done = rec
        .finish(1_000 + 60 * PERIOD_NS, BTreeMap::new(), BTreeMap::new())
        .unwrap();

    let summary = reader::summary(&done.path).unwrap().unwrap();
    assert!(!summary.chunk_indexes.is_empty());
    for c in &summary.chunk_indexes {
        assert_eq!(c.compression, "lz4");
        // lz4 shrank the (very regular) example depth frames.
        assert!(c.compressed_size < c.uncompressed_size / 2, "{c:?}");
    }
    assert_eq!(summary.stats.unwrap().message_count, 120);
    let records = reader::metadata_records(&done.path).unwrap();
    assert_eq!(records["episode_start"]["compression"], "lz4");
    assert_eq!(records["episode"]["messages"], "120");

    let file = std::fs::File::open(&done.path).unwrap();
    let read: Vec<Vec<u8>> = mcap::io::MessageReader::new(std::io::BufReader::new(file))
        .map(|m| m.unwrap().data.into_owned())
        .collect();
    assert_eq!(read, written);
}

#[test]
fn an_lz4_partial_is_salvaged_into_zstd() {
    let dir = tempfile::tempdir().unwrap();
    let layout = DatasetLayout::new(dir.path(), "play").unwrap();
    let id = EpisodeId::new(1_797_206_400_000_000_000, "r1", 1).unwrap();
    let meta = start_metadata(&layout, &id, "test", 1_000, None, BTreeMap::new());
    let mut rec = EpisodeRecording::start(&layout, id.clone(), 1_000, meta, &lz4_choice()).unwrap();
    write_ticks(&mut rec, 0, 30);
    rec.flush().unwrap();
    // What a crash right after this flush leaves: the .partial as it is on disk now (copied
    // under another episode's name, since this writer still holds its own).
    let crashed = EpisodeId::new(1_797_206_400_000_000_000, "r1", 2).unwrap();
    std::fs::copy(layout.raw_partial(&id), layout.raw_partial(&crashed)).unwrap();
    write_ticks(&mut rec, 30, 10);
    drop(rec);

    let salvaged = salvage::salvage(&layout, &layout.raw_partial(&crashed), 5).unwrap();
    assert_eq!(salvaged.id, crashed);
    assert_eq!(salvaged.sidecar.messages, 60);
    let summary = reader::summary(&salvaged.path).unwrap().unwrap();
    assert!(
        summary
            .chunk_indexes
            .iter()
            .all(|c| c.compression == "zstd")
    );
    assert_eq!(summary.stats.unwrap().message_count, 60);
}
