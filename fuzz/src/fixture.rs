//! What the targets run against, made once per process: a recorded and derived dataset (the
//! simulator's play, as the collector writes it), scratch copies of it for the targets that
//! change files, and a small episode written by the recorder itself (the seeds of the MCAP
//! targets: libFuzzer mutates inputs of a few kB best).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use taco_dataset::compression::{Codec, CompressionChoice};
use taco_dataset::recording::{EpisodeRecording, start_metadata};
use taco_dataset::{DatasetLayout, EpisodeId};
use taco_proto::{WireMessage, examples};

/// The dataset name of every fixture.
pub const DATASET: &str = "play";

/// A fixture that cannot be made is a broken fuzzing setup, not a finding: say so and stop.
fn must<T, E: std::fmt::Display>(what: &str, r: Result<T, E>) -> T {
    r.unwrap_or_else(|e| panic!("fuzz fixture: {what}: {e}"))
}

/// A kept temporary folder (the process ends without cleaning up after libFuzzer).
fn kept_dir() -> PathBuf {
    must("a temporary folder", tempfile::tempdir()).keep()
}

/// A recorded and derived dataset `play` (two short simulated episodes, fixed seed and start).
pub fn recorded() -> &'static Path {
    static ROOT: OnceLock<PathBuf> = OnceLock::new();
    ROOT.get_or_init(|| {
        let root = kept_dir();
        let args = taco_sim::generate::GenerateArgs {
            minutes: 0.15,
            seed: 3,
            out: root.clone(),
            dataset: DATASET.into(),
            robot: "r1".into(),
            start_unix_s: Some(1_797_206_400),
            episode_s: vec![4.0, 5.0],
        };
        must(
            "generating play",
            taco_sim::generate::generate(&args, |_, _| {}),
        );
        let layout = must("the layout", DatasetLayout::new(&root, DATASET));
        must(
            "deriving",
            taco_collector::derive::derive_dataset(
                &layout,
                &taco_collector::derive::DeriveConfig::default(),
                |_, _, _| {},
            ),
        );
        root
    })
}

/// A fresh copy of [`recorded`], for a target that changes it.
pub fn scratch() -> PathBuf {
    let dir = kept_dir();
    copy_dir(recorded(), &dir);
    dir
}

fn copy_dir(from: &Path, to: &Path) {
    must("copying the dataset", std::fs::create_dir_all(to));
    for e in must("listing the dataset", std::fs::read_dir(from)).flatten() {
        let dst = to.join(e.file_name());
        if e.file_type().is_ok_and(|t| t.is_dir()) {
            copy_dir(&e.path(), &dst);
        } else {
            must("copying the dataset", std::fs::copy(e.path(), dst));
        }
    }
}

/// The episode ids of [`recorded`]'s raw files.
pub fn episode_ids(root: &Path) -> Vec<EpisodeId> {
    let layout = must("the layout", DatasetLayout::new(root, DATASET));
    let mut ids: Vec<EpisodeId> = std::fs::read_dir(layout.raw_dir())
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.strip_suffix(".mcap")?.parse().ok())
        .collect();
    ids.sort_by_key(ToString::to_string);
    ids
}

/// A small episode as the recorder writes it, uncompressed so that mutations reach the
/// records: (the finished file, snapshots of its `.partial` after each flush).
pub fn small_episode() -> (Vec<u8>, Vec<Vec<u8>>) {
    let root = must("a temporary folder", tempfile::tempdir());
    let layout = must("the layout", DatasetLayout::new(root.path(), DATASET));
    let start_ns = 1_797_206_400_000_000_000;
    let id = must("an episode id", EpisodeId::new(start_ns, "r1", 1));
    let meta = start_metadata(&layout, &id, "fuzz-seed", start_ns, None, BTreeMap::new());
    let choice = CompressionChoice {
        compression: Codec::None,
        ..CompressionChoice::default_zstd()
    };
    let mut rec = must(
        "starting",
        EpisodeRecording::start(&layout, id.clone(), start_ns, meta, &choice),
    );
    let mut partials = Vec::new();
    for k in 0..4u64 {
        let t = start_ns + k * 33_333_333;
        let mut state = examples::robot_state();
        state.stamp_ns = t;
        state.seq = k;
        let mut cmd = examples::ee_command();
        cmd.stamp_ns = t;
        cmd.seq = k;
        let mut rgb = examples::raw_rgb(4, 3);
        rgb.timestamp = Some(taco_proto::frames::timestamp(t));
        for (topic, encoding, bytes) in [
            (
                "r1/robot/state",
                taco_proto::RobotState::ENCODING,
                state.encode(),
            ),
            (
                "r1/robot/cmd",
                taco_proto::EeCommand::ENCODING,
                cmd.encode(),
            ),
            (
                "r1/camera/static/rgb",
                taco_proto::RawImage::ENCODING,
                rgb.encode(),
            ),
        ] {
            let bytes = must("encoding a seed message", bytes);
            must("writing", rec.write(topic, encoding, t, t, Some(k), &bytes));
        }
        must("flushing", rec.flush());
        partials.push(must(
            "reading the partial",
            std::fs::read(layout.raw_partial(&id)),
        ));
    }
    let done = match rec.finish(start_ns + 200_000_000, BTreeMap::new(), BTreeMap::new()) {
        Ok(done) => done,
        Err(e) => panic!("fuzz fixture: finishing: {e}"),
    };
    (
        must("reading the episode", std::fs::read(&done.path)),
        partials,
    )
}
