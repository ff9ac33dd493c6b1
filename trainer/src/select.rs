//! Checkpoint selection by a score better than a loss, as the authors chose theirs (their
//! callbacks keep the top 20 by rollout accuracy, plus the last): every `select.every_steps`
//! the training loop hands its new checkpoint to a [`Judge`] (in practice single-task rollouts
//! on held-out play, in process — the policy server's `RolloutCheck`; this crate only sees the
//! trait), records the score next to the losses, keeps the best `select.keep_best` checkpoints
//! safe from pruning, and names the best in `checkpoints/selected`, which serving and
//! `taco train tacorl --lmp RUN` then use instead of `latest`.
//!
//! ```text
//! checkpoints/selection.json   how checkpoints were judged, every score, the selected one
//! checkpoints/selected         id of the best-scoring checkpoint (absent until one is judged)
//! ```
//!
//! The selected checkpoint's JSON also says how it was chosen (its `selection` field).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::checkpoint::{Checkpoint, CheckpointError};

/// Why a checkpoint's judgement could not be recorded.
#[derive(Debug, thiserror::Error)]
pub enum SelectError {
    #[error("judging checkpoint {checkpoint} by rollouts failed: {source}")]
    Judge {
        checkpoint: String,
        #[source]
        source: JudgeError,
    },
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
}

/// An error of a judge (it lives in another crate).
pub type JudgeError = Box<dyn std::error::Error + Send + Sync>;

/// Scores checkpoints; higher is better.
pub trait Judge {
    /// What the score is, for the records ("single-task rollout success, seed 2000003, 50
    /// cases").
    fn describe(&self) -> String;
    fn judge(&mut self, checkpoint: &Checkpoint) -> Result<Judgement, JudgeError>;
}

/// One checkpoint's score.
#[derive(Debug, Clone, PartialEq)]
pub struct Judgement {
    pub score: f64,
    pub rollouts: usize,
    /// Free-form detail (per-task counts…).
    pub details: serde_json::Value,
}

/// A judged checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Judged {
    pub id: String,
    pub step: u64,
    pub score: f64,
    pub rollouts: usize,
    #[serde(default)]
    pub details: serde_json::Value,
}

/// `checkpoints/selection.json`: every score ever recorded (the success-vs-step curve), also
/// of checkpoints pruned since; the best `keep_best` are never pruned.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Selection {
    pub by: String,
    pub every_steps: u64,
    pub keep_best: usize,
    pub judged: Vec<Judged>,
    pub selected: Option<Judged>,
    pub latest_step: u64,
}

/// The file names.
pub const SELECTION_FILE: &str = "selection.json";
pub const SELECTED_FILE: &str = "selected";

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes)
        .and_then(|()| std::fs::rename(&tmp, path))
        .map_err(|source| CheckpointError::Write {
            path: path.to_owned(),
            source,
        })
}

impl Selection {
    pub fn new(by: String, every_steps: u64, keep_best: usize) -> Self {
        Self {
            by,
            every_steps,
            keep_best,
            judged: Vec::new(),
            selected: None,
            latest_step: 0,
        }
    }

    /// The record in `dir` (a run's `checkpoints/`), if any.
    pub fn read(dir: &Path) -> Result<Option<Self>, CheckpointError> {
        let path = dir.join(SELECTION_FILE);
        match std::fs::read(&path) {
            Ok(bytes) => serde_json::from_slice(&bytes)
                .map(Some)
                .map_err(|source| CheckpointError::Meta { path, source }),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(source) => Err(CheckpointError::Read { path, source }),
        }
    }

    /// Best first: higher score, then the later step (more training at the same score).
    pub fn ranked(&self) -> Vec<&Judged> {
        let mut v: Vec<&Judged> = self.judged.iter().collect();
        v.sort_by(|a, b| b.score.total_cmp(&a.score).then(b.step.cmp(&a.step)));
        v
    }

    /// Ids pruning must keep: the best `keep_best`.
    pub fn protected(&self) -> Vec<String> {
        self.ranked()
            .into_iter()
            .take(self.keep_best.max(1))
            .map(|j| j.id.clone())
            .collect()
    }

    /// Adds (or replaces, on a resumed run) a score and re-selects.
    pub fn record(&mut self, j: Judged) {
        self.judged.retain(|o| o.id != j.id);
        self.latest_step = self.latest_step.max(j.step);
        self.judged.push(j);
        self.judged.sort_by_key(|j| j.step);
        self.selected = self.ranked().first().map(|j| (*j).clone());
    }

    /// Has `judge` score `ck`, records it and writes the record to `dir`; returns the figures
    /// for the metrics file (success, rollouts, wall seconds). A judge that fails is an error:
    /// a score silently missing would select on the others.
    pub fn judge(
        &mut self,
        judge: &mut dyn Judge,
        ck: &Checkpoint,
        dir: &Path,
    ) -> Result<std::collections::BTreeMap<String, f64>, SelectError> {
        let t0 = std::time::Instant::now();
        let verdict = judge.judge(ck).map_err(|source| SelectError::Judge {
            checkpoint: ck.meta.id.clone(),
            source,
        })?;
        let figures = [
            ("success".to_owned(), verdict.score),
            ("rollouts".to_owned(), verdict.rollouts as f64),
            ("wall_s".to_owned(), t0.elapsed().as_secs_f64()),
        ]
        .into();
        self.record(Judged {
            id: ck.meta.id.clone(),
            step: ck.meta.step,
            score: verdict.score,
            rollouts: verdict.rollouts,
            details: verdict.details,
        });
        self.write(dir)?;
        Ok(figures)
    }

    /// Writes `selection.json`, `selected`, and the selected checkpoint's `selection` field.
    pub fn write(&self, dir: &Path) -> Result<(), CheckpointError> {
        let path = dir.join(SELECTION_FILE);
        let json = serde_json::to_vec_pretty(self).map_err(|source| CheckpointError::Meta {
            path: path.clone(),
            source,
        })?;
        write_atomic(&path, &json)?;
        let Some(best) = &self.selected else {
            return Ok(());
        };
        let mut ck = Checkpoint::open(dir, &best.id)?;
        ck.meta.selection = Some(serde_json::json!({
            "by": self.by,
            "score": best.score,
            "rollouts": best.rollouts,
            "rank": 1,
            "of_judged": self.judged.len(),
            "every_steps": self.every_steps,
            "chosen_at_step": self.latest_step,
        }));
        let meta = serde_json::to_vec_pretty(&ck.meta).map_err(|source| CheckpointError::Meta {
            path: ck.meta_path.clone(),
            source,
        })?;
        write_atomic(&ck.meta_path, &meta)?;
        write_atomic(&dir.join(SELECTED_FILE), best.id.as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn j(id: &str, step: u64, score: f64) -> Judged {
        Judged {
            id: id.into(),
            step,
            score,
            rollouts: 10,
            details: serde_json::Value::Null,
        }
    }

    #[test]
    fn the_best_score_is_selected_and_the_best_k_are_protected() {
        let mut s = Selection::new("test".into(), 100, 2);
        s.record(j("a-100", 100, 0.2));
        s.record(j("a-200", 200, 0.5));
        s.record(j("a-300", 300, 0.5));
        s.record(j("a-400", 400, 0.1));
        // Ties go to the later step.
        assert_eq!(s.selected.as_ref().unwrap().id, "a-300");
        assert_eq!(s.protected(), vec!["a-300".to_owned(), "a-200".to_owned()]);
        assert_eq!(s.latest_step, 400);
        // A resumed run judging a checkpoint again replaces its score.
        s.record(j("a-100", 100, 0.9));
        assert_eq!(s.selected.as_ref().unwrap().id, "a-100");
        assert_eq!(s.judged.len(), 4);
    }
}
