//! `taco bench derive`: raw 30 Hz episodes → 15 Hz derived files, in MB of raw episode per
//! second, against just reading the same raw files through the same MCAP reader (chunks
//! decompressed, every message visited) in the same run. The episodes come from
//! `taco sim generate` (not timed).

use std::time::Instant;

use anyhow::Context as _;
use serde_json::{Value, json};
use taco_collector::derive::{self, DeriveConfig, Outcome};
use taco_dataset::DatasetLayout;

use super::Case;

/// Reads every message of every raw episode (the floor under any derivation).
fn read_all(layout: &DatasetLayout) -> anyhow::Result<(u64, u64)> {
    let (mut bytes, mut messages) = (0, 0);
    for entry in std::fs::read_dir(layout.raw_dir())? {
        let path = entry?.path();
        bytes += std::fs::metadata(&path)?.len();
        let file = std::io::BufReader::with_capacity(1 << 20, std::fs::File::open(&path)?);
        for m in mcap::io::MessageReader::new(file) {
            std::hint::black_box(m?.data.len());
            messages += 1;
        }
    }
    Ok((bytes, messages))
}

pub fn cases(scale: f64) -> anyhow::Result<(Value, Vec<Case>)> {
    let dir = tempfile::tempdir()?;
    let minutes = (1.0 * scale).max(0.2);
    let args = taco_sim::generate::GenerateArgs {
        minutes,
        seed: 5,
        out: dir.path().to_owned(),
        dataset: "bench".into(),
        robot: "r1".into(),
        start_unix_s: Some(1_797_206_400),
        episode_s: vec![10.0, 15.0],
    };
    let generated = taco_sim::generate::generate(&args, |_, _| {}).context("generating play")?;
    let layout = DatasetLayout::new(dir.path(), "bench")?;

    let t = Instant::now();
    let (raw_bytes, messages) = read_all(&layout)?;
    let read_s = t.elapsed().as_secs_f64();
    let mb = raw_bytes as f64 / 1e6;

    let mut cases = Vec::new();
    let mut runs = Vec::new();
    for (name, resize) in [
        ("derive 30→15 Hz, frames as recorded", vec![]),
        (
            "derive 30→15 Hz, resized 128² / 84²",
            vec![
                ("static".to_owned(), (128, 128)),
                ("gripper".to_owned(), (84, 84)),
            ],
        ),
    ] {
        let config = DeriveConfig {
            resize: resize.into_iter().collect(),
            force: true,
            ..DeriveConfig::default()
        };
        let t = Instant::now();
        let report = derive::derive_dataset(&layout, &config, |_, _, _| {})?;
        let derive_s = t.elapsed().as_secs_f64();
        let failed = report.count(|o| matches!(o, Outcome::Failed(_)));
        anyhow::ensure!(failed == 0, "{failed} episodes failed to derive");
        let derived_bytes: u64 = report
            .stats
            .episodes
            .values()
            .map(|e| e.derived_bytes)
            .sum();
        runs.push(json!({
            "case": name, "steps": report.stats.steps, "seconds": derive_s,
            "derived_mb": derived_bytes as f64 / 1e6,
        }));
        cases.push(Case {
            name,
            unit: "MB/s",
            taco: mb / derive_s,
            baseline_name: "read every raw message (same reader)",
            baseline: mb / read_s,
            lower_is_better: false,
        });
    }
    Ok((
        json!({
            "simulated_minutes": minutes, "episodes": generated.episodes.len(),
            "raw_mb": mb, "raw_messages": messages, "read_seconds": read_s, "runs": runs,
        }),
        cases,
    ))
}
