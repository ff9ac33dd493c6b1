//! The report's behaviour diagnostics: what each served checkpoint does on the training play's
//! validation episodes (the last `data.val_fraction` of them, which no update trained on).
//! From every `STRIDE`-th step, with the frame `LEAD_STEPS` ahead as the goal, the policy
//! re-plans and acts once — through the serving path's own preprocessing, planning and noise —
//! and its action is set against the one recorded there: the size of its continuous part (the
//! recorded play's alongside), how much it changes from state to state, its cosine with the
//! recorded action, and whether the gripper agrees. A policy whose action barely depends on
//! the state or the goal shows here before any rollout does.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use serde_json::{Value, json};
use taco_dataset::derived::{self, DerivedItem};
use taco_policy_server::goals::fit_wire_image;
use taco_policy_server::model::LoadedPolicy;
use taco_proto::{DerivedStep, ImageFrame, Observation};
use taco_trainer::config::TrainConfig;
use taco_trainer::loader::split_episodes;
use taco_trainer::rng::Rng;

/// The goal is this many steps ahead (one second at 15 Hz, the plan's duration).
const LEAD_STEPS: usize = 15;
/// One case every this many steps.
const STRIDE: usize = 10;
/// At most this many cases per checkpoint.
const MAX_CASES: usize = 300;
/// Continuous action dimensions (position and rotation deltas).
const CONTINUOUS: usize = 6;

/// One checkpoint's figures.
#[derive(Debug, Clone, PartialEq)]
pub struct Behaviour {
    pub cases: usize,
    /// RMS of the continuous action dimensions: the policy's and the recorded play's.
    pub action_rms: f64,
    pub recorded_rms: f64,
    /// RMS over dimensions of each dimension's standard deviation across cases.
    pub spread: f64,
    pub recorded_spread: f64,
    /// Cosine of the continuous parts, policy against recorded, over all cases.
    pub cosine: f64,
    pub gripper_agreement: f64,
}

#[derive(Default)]
struct Sums {
    actions: Vec<[f64; CONTINUOUS]>,
    recorded: Vec<[f64; CONTINUOUS]>,
    gripper_agree: usize,
}

fn rms(rows: &[[f64; CONTINUOUS]]) -> f64 {
    let n = (rows.len() * CONTINUOUS).max(1) as f64;
    (rows.iter().flatten().map(|v| v * v).sum::<f64>() / n).sqrt()
}

fn spread(rows: &[[f64; CONTINUOUS]]) -> f64 {
    let n = rows.len().max(1) as f64;
    let var: f64 = (0..CONTINUOUS)
        .map(|d| {
            let mean = rows.iter().map(|r| r[d]).sum::<f64>() / n;
            rows.iter().map(|r| (r[d] - mean).powi(2)).sum::<f64>() / n
        })
        .sum::<f64>()
        / CONTINUOUS as f64;
    var.sqrt()
}

impl Sums {
    fn finish(&self) -> Behaviour {
        let dot: f64 = self
            .actions
            .iter()
            .zip(&self.recorded)
            .map(|(a, r)| a.iter().zip(r).map(|(x, y)| x * y).sum::<f64>())
            .sum();
        let norms =
            rms(&self.actions) * rms(&self.recorded) * (self.actions.len() * CONTINUOUS) as f64;
        Behaviour {
            cases: self.actions.len(),
            action_rms: rms(&self.actions),
            recorded_rms: rms(&self.recorded),
            spread: spread(&self.actions),
            recorded_spread: spread(&self.recorded),
            cosine: if norms > 0.0 { dot / norms } else { 0.0 },
            gripper_agreement: self.gripper_agree as f64 / self.actions.len().max(1) as f64,
        }
    }
}

/// The validation episodes' files of `derived` for a config's split.
fn validation_files(derived: &Path, cfg: &TrainConfig) -> anyhow::Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(derived)
        .with_context(|| format!("reading {}", derived.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    let (_, val) = split_episodes(files.len(), cfg.data.val_fraction);
    Ok(val.into_iter().map(|i| files[i].clone()).collect())
}

/// Frames by (step, stream).
type Frames = BTreeMap<(usize, String), ImageFrame>;

/// One episode's steps and, for the steps in `wanted`, the frames of the policy's cameras.
fn read_episode(
    path: &Path,
    policy: &LoadedPolicy,
    wanted: impl Fn(usize) -> bool,
) -> anyhow::Result<(Vec<DerivedStep>, Frames)> {
    let cameras = policy.cameras();
    let streams: BTreeMap<String, &taco_proto::CameraSpec> = cameras
        .iter()
        .map(|c| {
            let kind = if c.encoding == "16UC1" {
                "depth"
            } else {
                "rgb"
            };
            (format!("{}/{kind}", c.camera), c)
        })
        .collect();
    let mut steps = Vec::new();
    let mut frames = BTreeMap::new();
    derived::for_each_item(path, |item| {
        match item {
            DerivedItem::Step(s) => steps.push(s),
            DerivedItem::Frame {
                stream,
                seq,
                encoding,
                data,
            } => {
                let seq = usize::try_from(seq).unwrap_or(usize::MAX);
                if let Some(spec) = streams.get(stream).filter(|_| wanted(seq)) {
                    let mut img = fit_wire_image(encoding, data, spec)?;
                    spec.camera.clone_into(&mut img.camera);
                    frames.insert((seq, stream.to_owned()), img);
                }
            }
        }
        Ok(())
    })?;
    Ok((steps, frames))
}

/// The figures of the checkpoint `run` serves, on `derived`'s validation episodes.
pub fn measure(run: &Path, derived: &Path) -> anyhow::Result<Behaviour> {
    let ckpt = taco_trainer::train::resolve_checkpoint(run)?;
    let cfg = TrainConfig::from_json(&ckpt.meta.config)?;
    let policy = LoadedPolicy::load(&ckpt, taco_trainer::Device::Cpu)?;
    let mut rng = Rng::new(0x7ac0);
    let mut sums = Sums::default();
    'episodes: for path in validation_files(derived, &cfg)? {
        let due = |i: usize| {
            i.is_multiple_of(STRIDE) || (i >= LEAD_STEPS && (i - LEAD_STEPS).is_multiple_of(STRIDE))
        };
        let (steps, frames) = read_episode(&path, &policy, due)?;
        let images = |i: usize| -> Vec<ImageFrame> {
            frames
                .range((i, String::new())..(i + 1, String::new()))
                .map(|(_, f)| f.clone())
                .collect()
        };
        let obs = |i: usize| Observation {
            robot_obs: steps[i].robot_obs.iter().map(|&v| v as f32).collect(),
            scene_obs: steps[i].scene_obs.iter().map(|&v| v as f32).collect(),
            images: images(i),
        };
        for i in (0..steps.len().saturating_sub(LEAD_STEPS)).step_by(STRIDE) {
            if sums.actions.len() >= MAX_CASES {
                break 'episodes;
            }
            let a = policy
                .first_action(&obs(i), &obs(i + LEAD_STEPS), &mut rng)
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            let recorded = if cfg.data.action_frame == "gripper" {
                &steps[i].rel_actions_gripper
            } else {
                &steps[i].rel_actions_world
            };
            anyhow::ensure!(recorded.len() > CONTINUOUS, "a recorded action is short");
            let mut row = [0.0; CONTINUOUS];
            let mut rec = [0.0; CONTINUOUS];
            for d in 0..CONTINUOUS {
                row[d] = f64::from(a[d]);
                rec[d] = recorded[d];
            }
            sums.actions.push(row);
            sums.recorded.push(rec);
            sums.gripper_agree +=
                usize::from((a[CONTINUOUS] > 0.0) == (recorded[CONTINUOUS] > 0.0));
        }
    }
    anyhow::ensure!(
        !sums.actions.is_empty(),
        "no validation episode is long enough"
    );
    Ok(sums.finish())
}

/// The behaviour section for `runs` = (seed, method, run directory) on `derived`.
pub fn section(runs: &[(u64, &str, &Path)], derived: &Path) -> (String, Value) {
    let mut md = String::new();
    let mut rows = Vec::new();
    let mut json_rows = Vec::new();
    let mut errors = BTreeSet::new();
    for &(seed, method, dir) in runs {
        // A run still training has no complete checkpoint yet.
        if !dir.join("checkpoints").join("latest").is_file() {
            continue;
        }
        match measure(dir, derived) {
            Ok(b) => {
                rows.push(format!(
                    "| {seed} | {method} | {} | {:.3} ({:.3}) | {:.3} ({:.3}) | {:.2} | {:.0}% |",
                    b.cases,
                    b.action_rms,
                    b.recorded_rms,
                    b.spread,
                    b.recorded_spread,
                    b.cosine,
                    b.gripper_agreement * 100.0
                ));
                json_rows.push(json!({
                    "seed": seed, "method": method, "cases": b.cases,
                    "action_rms": b.action_rms, "recorded_rms": b.recorded_rms,
                    "spread": b.spread, "recorded_spread": b.recorded_spread,
                    "cosine": b.cosine, "gripper_agreement": b.gripper_agreement,
                }));
            }
            Err(e) => {
                errors.insert(format!("seed {seed} {method}: {e:#}"));
            }
        }
    }
    if rows.is_empty() && errors.is_empty() {
        return (md, Value::Null);
    }
    md.push_str("### Behaviour on the training play's validation episodes\n\n");
    let _ = writeln!(
        md,
        "Each served checkpoint re-plans and acts once from every {STRIDE}th step of the \
         validation episodes (no update trained on them) toward the frame {LEAD_STEPS} steps \
         ahead, through the serving path; its action against the one recorded there. Size: \
         RMS of the continuous action (the recorded play's in parentheses); spread: how much \
         it varies across states (RMS of the per-dimension standard deviations); cosine with \
         the recorded action; gripper agreement.\n"
    );
    md.push_str("| seed | method | cases | size | spread | cosine | gripper |\n|---|---|---|---|---|---|---|\n");
    for r in &rows {
        let _ = writeln!(md, "{r}");
    }
    md.push('\n');
    for e in &errors {
        let _ = writeln!(md, "- not measured: {e}");
    }
    if !errors.is_empty() {
        md.push('\n');
    }
    (md, Value::Array(json_rows))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_figures_compare_the_policy_with_the_recorded_play() {
        let recorded = vec![
            [0.1, 0.0, 0.0, 0.0, 0.0, 0.0],
            [-0.1, 0.0, 0.0, 0.0, 0.0, 0.0],
        ];
        // Following the recording: cosine 1, the same spread.
        let follow = Sums {
            actions: recorded.clone(),
            recorded: recorded.clone(),
            gripper_agree: 1,
        }
        .finish();
        assert!((follow.cosine - 1.0).abs() < 1e-12);
        assert!((follow.spread - follow.recorded_spread).abs() < 1e-12);
        assert!((follow.gripper_agreement - 0.5).abs() < 1e-12);
        // A constant action: no spread, cosine 0 against a recording that averages out.
        let constant = Sums {
            actions: vec![[0.05, 0.0, 0.0, 0.0, 0.0, 0.0]; 2],
            recorded,
            gripper_agree: 2,
        }
        .finish();
        assert_eq!(constant.spread, 0.0);
        assert!(constant.cosine.abs() < 1e-12);
        assert!((constant.action_rms - 0.05 / 6f64.sqrt()).abs() < 1e-12);
    }
}
