//! What the LeRobot tests share: running a script of `tests/python/` with the released
//! `lerobot` package (`.venv-lerobot` from `make setup`), offline, and reading a derived
//! episode back as steps and frames. Each test binary uses part of it.

#![allow(dead_code)]

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;
use taco_dataset::derived::{DerivedItem, for_each_item};
use taco_dataset::frames::{Pixels, decode_wire};
use taco_proto::DerivedStep;

/// A camera's rgb frames in step order.
pub struct RgbFrames {
    pub width: u32,
    pub height: u32,
    pub frames: Vec<Vec<u8>>,
}

/// A derived episode: its steps in order, every stream it holds, its rgb cameras decoded.
pub struct DerivedEpisode {
    pub steps: Vec<DerivedStep>,
    pub streams: BTreeSet<String>,
    /// Camera name → frames.
    pub rgb: BTreeMap<String, RgbFrames>,
}

/// Frames with the step each belongs to.
type Numbered = Vec<(u64, Vec<u8>)>;

pub fn read_derived(path: &Path) -> DerivedEpisode {
    let mut steps = Vec::new();
    let mut streams = BTreeSet::new();
    // Camera → (width, height, frames with their step).
    let mut rgb: BTreeMap<String, (u32, u32, Numbered)> = BTreeMap::new();
    for_each_item(path, |item| {
        match item {
            DerivedItem::Step(s) => steps.push(s),
            DerivedItem::Frame {
                stream,
                seq,
                encoding,
                data,
            } => {
                streams.insert(stream.to_owned());
                if let Some(cam) = stream.strip_suffix("/rgb") {
                    let Pixels::Rgb {
                        width,
                        height,
                        data,
                    } = decode_wire(encoding, data, false)?.0
                    else {
                        return Err("depth in an rgb stream".into());
                    };
                    let entry = rgb
                        .entry(cam.to_owned())
                        .or_insert((width, height, Vec::new()));
                    entry.2.push((seq, data));
                }
            }
        }
        Ok(())
    })
    .unwrap();
    steps.sort_by_key(|s| s.seq);
    let rgb = rgb
        .into_iter()
        .map(|(cam, (width, height, mut frames))| {
            frames.sort_by_key(|(seq, _)| *seq);
            let frames = frames.into_iter().map(|(_, px)| px).collect();
            (
                cam,
                RgbFrames {
                    width,
                    height,
                    frames,
                },
            )
        })
        .collect();
    DerivedEpisode {
        steps,
        streams,
        rgb,
    }
}

fn lerobot_python() -> PathBuf {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.venv-lerobot/bin/python");
    assert!(p.exists(), "{} is missing: run `make setup`", p.display());
    p
}

/// Runs `tests/python/<script>` with `args`; its last stdout line, as JSON. `scratch` holds
/// the Hugging Face cache it may write (nothing outside the test's own directory).
pub fn run_lerobot_script(script: &str, args: &[&Path], scratch: &Path) -> Value {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/python")
        .join(script);
    let hf_home = scratch.join("hf-home");
    let output = Command::new(lerobot_python())
        .arg(path)
        .args(args)
        .env("HF_HUB_OFFLINE", "1")
        .env("HF_DATASETS_OFFLINE", "1")
        .env("HF_HOME", &hf_home)
        .env("HF_LEROBOT_HOME", hf_home.join("lerobot"))
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{script} failed:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let stdout = String::from_utf8_lossy(&output.stdout);
    let last = stdout.lines().last().unwrap_or_default();
    serde_json::from_str(last).unwrap_or_else(|e| panic!("{e}: {stdout}"))
}
