//! Checkpoints judged by rollouts, in process, as the authors chose theirs: a small fixed goal
//! set of single tasks from held-out play (a seed of its own, never the evaluation's), driven
//! through the same engine `taco serve` answers with — the same preprocessing, sessions,
//! re-planning and noise — and scored by the oracle's rules. The trainer calls it after each
//! checkpoint it is asked to judge; success is the mean over tasks of each task's success rate
//! (the paper's "average over tasks").

use std::collections::BTreeMap;

use taco_eval::{
    GoalCase, GoalSetConfig, InputSpec, PlayLog, Protocol, RolloutBatch, goal_sets, record_play,
    score,
};
use taco_proto::now_ns;
use taco_trainer::checkpoint::Checkpoint;

use crate::engine::{Engine, Pending};
use crate::model::{LoadError, LoadedPolicy};

/// Why a checkpoint could not be judged.
#[derive(Debug, thiserror::Error)]
pub enum CheckError {
    #[error(transparent)]
    Load(#[from] LoadError),
    #[error(transparent)]
    Spec(#[from] taco_eval::rollout::UnknownFrame),
    #[error("a goal state does not restore: {0}")]
    Restore(#[from] taco_eval::RestoreError),
    #[error("the policy refused a rollout's request: {}", .0.message)]
    Act(#[source] crate::engine::ActError),
    #[error("the held-out play ({minutes} min, seed {seed}) holds no single-task goal")]
    NoCases { seed: u64, minutes: f64 },
    #[error("the checkpoint runs at {got} Hz, the goal set was made for {want} Hz")]
    Rate { got: f64, want: u32 },
}

/// The fixed goal set.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckSpec {
    /// Held-out play seed (not a training seed, not the evaluation's).
    pub seed: u64,
    pub minutes: f64,
    /// Single-task cases per task, at most.
    pub per_task: usize,
    /// Rollouts driven at once (one forward pass for all).
    pub parallel: usize,
    pub rate_hz: u32,
}

/// How one checkpoint did.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckScore {
    /// Mean over tasks of each task's success rate, 0..=1.
    pub success: f64,
    pub rollouts: usize,
    /// Per task: (successes, rollouts).
    pub per_task: BTreeMap<String, (usize, usize)>,
}

impl CheckScore {
    pub fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "success": self.success,
            "rollouts": self.rollouts,
            "per_task": self.per_task.iter().map(|(t, (k, n))| (t.clone(), serde_json::json!([k, n]))).collect::<serde_json::Map<_, _>>(),
        })
    }
}

/// The goal set, played once, judging any number of checkpoints.
#[derive(Debug)]
pub struct RolloutCheck {
    pub spec: CheckSpec,
    log: PlayLog,
    cfg: GoalSetConfig,
    cases: Vec<GoalCase>,
}

impl RolloutCheck {
    pub fn new(spec: CheckSpec) -> Result<Self, CheckError> {
        let log = record_play(spec.seed, spec.minutes, spec.rate_hz, |_, _| {});
        let cfg = GoalSetConfig {
            per_task: spec.per_task,
            ..GoalSetConfig::default()
        };
        let cases = goal_sets(&log, &cfg).single;
        if cases.is_empty() {
            return Err(CheckError::NoCases {
                seed: spec.seed,
                minutes: spec.minutes,
            });
        }
        Ok(Self {
            spec,
            log,
            cfg,
            cases,
        })
    }

    /// Cases in the goal set.
    pub fn cases(&self) -> usize {
        self.cases.len()
    }

    /// Loads `checkpoint` on the CPU and rolls out every case.
    pub fn judge(&self, checkpoint: &Checkpoint) -> Result<CheckScore, CheckError> {
        let policy = LoadedPolicy::load(checkpoint, tch::Device::Cpu)?;
        self.judge_policy(policy)
    }

    pub fn judge_policy(&self, policy: LoadedPolicy) -> Result<CheckScore, CheckError> {
        let info = policy.info("select");
        if (info.rate_hz - f64::from(self.spec.rate_hz)).abs() > 1e-6 {
            return Err(CheckError::Rate {
                got: info.rate_hz,
                want: self.spec.rate_hz,
            });
        }
        let input = InputSpec::from_info(&info)?;
        let mut engine = Engine::new(policy, self.spec.seed);
        let mut batch = RolloutBatch::new(
            &self.log,
            &self.cases,
            &self.cfg,
            &input,
            self.spec.parallel,
            "select",
        );
        loop {
            let requests = batch.requests()?;
            if requests.is_empty() {
                break;
            }
            let pending = requests
                .into_iter()
                .map(|request| Pending {
                    request,
                    received_ns: now_ns(),
                })
                .collect();
            let actions = engine
                .act(pending, now_ns)
                .into_iter()
                .map(|r| r.map(|reply| Some(reply.action)))
                .collect::<Result<Vec<_>, _>>()
                .map_err(CheckError::Act)?;
            batch.apply(actions);
        }
        let s = score(Protocol::Single, &batch.into_results());
        let rates: Vec<f64> = s
            .per_task
            .values()
            .map(|&(k, n)| k as f64 / n.max(1) as f64)
            .collect();
        Ok(CheckScore {
            success: rates.iter().sum::<f64>() / rates.len().max(1) as f64,
            rollouts: s.rollouts,
            per_task: s.per_task,
        })
    }
}

impl taco_trainer::select::Judge for RolloutCheck {
    fn describe(&self) -> String {
        format!(
            "single-task rollout success (mean over tasks) on held-out play seed {} ({} min, {} cases, ≤ {} per task)",
            self.spec.seed,
            self.spec.minutes,
            self.cases.len(),
            self.spec.per_task
        )
    }

    fn judge(
        &mut self,
        checkpoint: &Checkpoint,
    ) -> Result<taco_trainer::select::Judgement, taco_trainer::select::JudgeError> {
        let s = RolloutCheck::judge(self, checkpoint)?;
        Ok(taco_trainer::select::Judgement {
            score: s.success,
            rollouts: s.rollouts,
            details: s.json(),
        })
    }
}
