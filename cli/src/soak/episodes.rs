//! The soak's episodes at its end: every sidecar's figures, and every file read by the
//! Python `mcap` package (no taco code) with its counts held against the sidecars'.

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use serde_json::Value;

use super::report::{Episodes, IndependentRead};
use super::{DATASET, SoakArgs};

/// The reader of every episode, run with the Python of `make setup`.
const READ_ALL_PY: &str = include_str!("read_all.py");

/// Every episode's sidecar.
pub fn scan_episodes(data: &Path) -> anyhow::Result<Episodes> {
    let layout = taco_dataset::DatasetLayout::new(data, DATASET)?;
    let mut e = Episodes::default();
    let mut sidecars: Vec<PathBuf> = match std::fs::read_dir(layout.meta_dir()) {
        Ok(d) => d
            .filter_map(|f| f.ok().map(|f| f.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "json"))
            .collect(),
        Err(_) => Vec::new(),
    };
    sidecars.sort();
    for path in sidecars {
        let Some(sc) = taco_dataset::Sidecar::read(&path)? else {
            continue;
        };
        e.recorded += 1;
        e.incomplete += usize::from(sc.incomplete);
        e.salvaged += usize::from(sc.salvage.is_some());
        e.total_s += sc.duration_s;
        e.messages += sc.messages;
        e.messages_by_id.insert(sc.episode_id.clone(), sc.messages);
        e.dropped += sc.dropped.values().sum::<u64>();
        e.flags
            .extend(sc.flags.iter().map(|f| format!("{}: {f}", sc.episode_id)));
        if let Ok(id) = sc.episode_id.parse() {
            e.derived += usize::from(layout.derived(15, &id).exists());
        }
    }
    Ok(e)
}

/// Every episode through the Python `mcap` package; its counts against the sidecars'.
pub fn read_independently(
    args: &SoakArgs,
    out: &Path,
    data: &Path,
    episodes: &Episodes,
) -> IndependentRead {
    let python = args
        .python
        .clone()
        .or_else(|| std::env::var_os("TACO_PYTHON").map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from(".venv/bin/python"));
    let mut read = IndependentRead {
        reader: format!("Python mcap ({})", python.display()),
        ..IndependentRead::default()
    };
    let script = out.join("read_all.py");
    let run = std::fs::write(&script, READ_ALL_PY)
        .context("writing the reader")
        .and_then(|()| {
            std::process::Command::new(&python)
                .arg(&script)
                .arg(data.join(DATASET))
                .arg("15")
                .output()
                .with_context(|| format!("running {}", python.display()))
        });
    let output = match run {
        Ok(o) if o.status.success() => o.stdout,
        Ok(o) => {
            read.not_run = Some(
                String::from_utf8_lossy(&o.stderr)
                    .chars()
                    .take(500)
                    .collect(),
            );
            return read;
        }
        Err(e) => {
            read.not_run = Some(format!("{e:#} (run `make setup`, or give --python)"));
            return read;
        }
    };
    let v: Value = serde_json::from_slice(&output).unwrap_or(Value::Null);
    let Some(eps) = v["episodes"].as_object() else {
        read.not_run = Some("the reader printed no episodes".into());
        return read;
    };
    read.episodes = eps.len();
    for (id, ep) in eps {
        let n = ep["raw_messages"].as_u64().unwrap_or(0);
        read.messages += n;
        read.derived_steps += ep["derived_steps"].as_u64().unwrap_or(0);
        let in_sidecar = episodes.messages_by_id.get(id).copied();
        let problem = if let Some(err) = ep["error"].as_str() {
            Some(err.to_owned())
        } else if ep["summary_messages"].as_u64() != Some(n) {
            Some(format!(
                "{n} messages read, the summary counts {}",
                ep["summary_messages"]
            ))
        } else {
            in_sidecar
                .filter(|m| *m != n)
                .map(|m| format!("{n} messages read, the sidecar counts {m}"))
        };
        match problem {
            Some(p) => read.problems.push(format!("{id}: {p}")),
            None => read.read += 1,
        }
    }
    if read.episodes != episodes.recorded {
        read.problems.push(format!(
            "{} raw files, {} sidecars",
            read.episodes, episodes.recorded
        ));
    }
    read
}
