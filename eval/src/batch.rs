//! Rollouts in lock step, without a transport: [`RolloutBatch`] keeps up to `parallel`
//! rollouts going, turns each policy step into one request per rollout (its observation, and
//! its goal when the session has not seen that goal yet) and applies the replies' actions.
//! `taco eval` sends the requests over the bus; a trainer selecting checkpoints hands them to
//! an in-process engine — the same requests either way, so both score the same thing.

use taco_proto::{ActRequest, Observation, now_ns};
use taco_sim::cameras::Cameras;
use taco_sim::scene::RestoreError;

use crate::goals::{GoalCase, GoalSetConfig};
use crate::play::PlayLog;
use crate::rollout::{InputSpec, Rollout, RolloutResult, goal_observation};

struct Active {
    id: usize,
    rollout: Rollout,
    cams: Cameras,
    goals: Vec<Observation>,
    sent_goal: Option<usize>,
    seq: u64,
}

/// `cases` driven `parallel` at a time.
pub struct RolloutBatch<'a> {
    log: &'a PlayLog,
    cases: &'a [GoalCase],
    cfg: &'a GoalSetConfig,
    spec: &'a InputSpec,
    parallel: usize,
    session_prefix: String,
    next: usize,
    active: Vec<Active>,
    results: Vec<(usize, RolloutResult)>,
}

impl std::fmt::Debug for RolloutBatch<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RolloutBatch")
            .field("cases", &self.cases.len())
            .field("running", &self.active.len())
            .field("finished", &self.results.len())
            .finish_non_exhaustive()
    }
}

impl<'a> RolloutBatch<'a> {
    /// Session ids are `<session_prefix>-<protocol>-<case index>`: unique per batch as long
    /// as the prefix is (a server keeps a session's goal and plan between requests).
    pub fn new(
        log: &'a PlayLog,
        cases: &'a [GoalCase],
        cfg: &'a GoalSetConfig,
        spec: &'a InputSpec,
        parallel: usize,
        session_prefix: impl Into<String>,
    ) -> Self {
        Self {
            log,
            cases,
            cfg,
            spec,
            parallel: parallel.max(1),
            session_prefix: session_prefix.into(),
            next: 0,
            active: Vec::new(),
            results: Vec::new(),
        }
    }

    /// Rollouts finished so far, of [`Self::total`].
    pub fn finished(&self) -> usize {
        self.results.len()
    }

    pub fn total(&self) -> usize {
        self.cases.len()
    }

    /// The next policy step's requests, one per running rollout (starting new ones as slots
    /// free up); empty when every case is done.
    pub fn requests(&mut self) -> Result<Vec<ActRequest>, RestoreError> {
        while self.active.len() < self.parallel && self.next < self.cases.len() {
            let case = &self.cases[self.next];
            let mut cams = Cameras::new();
            let goals = case
                .goals
                .iter()
                .map(|&g| goal_observation(self.log, g, self.spec, &mut cams))
                .collect::<Result<Vec<_>, _>>()?;
            self.active.push(Active {
                id: self.next,
                rollout: Rollout::new(case, self.log, self.cfg)?,
                cams,
                goals,
                sent_goal: None,
                seq: 0,
            });
            self.next += 1;
        }
        let spec = self.spec;
        let prefix = &self.session_prefix;
        Ok(self
            .active
            .iter_mut()
            .map(|a| {
                // A goal goes out when it changes: the first request and each new subgoal.
                let gi = a.rollout.goal_index();
                let goal = (a.sent_goal != Some(gi)).then(|| a.goals[gi].clone());
                a.sent_goal = Some(gi);
                a.seq += 1;
                ActRequest {
                    session_id: format!("{prefix}-{}-{}", a.rollout.case.protocol.name(), a.id),
                    stamp_ns: now_ns(),
                    seq: a.seq,
                    observation: a.rollout.observe(&mut a.cams, spec),
                    goal,
                }
            })
            .collect())
    }

    /// Applies one action per request of the last [`Self::requests`], in order (`None`
    /// leaves that rollout where it is); returns how many rollouts finished.
    pub fn apply(&mut self, actions: Vec<Option<[f32; 7]>>) -> usize {
        for (a, action) in self.active.iter_mut().zip(actions) {
            if let Some(action) = action {
                a.rollout.step_action(&action, self.spec);
            }
        }
        let before = self.results.len();
        let mut kept = Vec::with_capacity(self.active.len());
        for a in std::mem::take(&mut self.active) {
            if a.rollout.is_done() {
                self.results.push((a.id, a.rollout.result()));
            } else {
                kept.push(a);
            }
        }
        self.active = kept;
        self.results.len() - before
    }

    /// The results in the order of the cases.
    pub fn into_results(mut self) -> Vec<RolloutResult> {
        self.results.sort_by_key(|(id, _)| *id);
        self.results.into_iter().map(|(_, r)| r).collect()
    }
}
