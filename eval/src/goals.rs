//! Goal sets, like the reference's `start_end_tasks`: (start, end) pairs of held-out play in
//! which the oracle sees *exactly* the chosen task(s) completed.
//!
//! - Single task: the first end after a start at which exactly one task holds; two tasks:
//!   exactly two; chains: the ends at which the count grows 1, 2, …, 5, each step adding
//!   exactly one task. A pair is kept only if the recorded play itself did it within the
//!   protocol's time limit (else no policy, not even the recorded one, could).
//! - **One case per instance of play.** Starts are tried every `start_stride` steps, so one
//!   recorded chain of five is found from every start in the 10 s before its first task — up to
//!   fifty near-copies that differ only by how long the policy waits for the first subgoal.
//!   Kept as they were, "25 chains" were one recorded chain (held-out seed 1 000 003: the 25
//!   shortest all begin with `turn_on_red_light`, from 6 to 75 steps before it). So within a
//!   protocol (for single tasks, within a task) no two kept cases overlap in recorded time:
//!   shortest first, as the reference sorts them, a case is kept only if its span
//!   `[start, last goal]` is disjoint from every case kept before it.
//! - **No free successes.** A case the robot solves by standing still with its gripper open or
//!   closed — a block already falling into the container, or over it waiting to be released —
//!   measures nothing (on the default held-out seed the first minutes' `place_block_*` and
//!   `stack_blocks` cases were all such; every policy, trained 100 steps or not, "solved"
//!   them), so it is dropped and the instance's next-shortest start is tried (`keep_idle_solvable` restores the
//!   reference's sets).
//! - [`play_goal_sets`] plays on until each requested count is met or a cap is reached, and
//!   says what is short.

use std::collections::BTreeMap;

use taco_sim::oracle::{Task, completed};

use crate::play::{PlayLog, PlayRecorder};

/// The three protocols.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Protocol {
    /// One task, one goal image (the paper's per-task table).
    Single,
    /// Two tasks, one goal image (LH-MTVis with the last goal only).
    TwoTasks,
    /// Five goal images in a row (LH-MTVis).
    Chain,
}

impl Protocol {
    pub const ALL: [Protocol; 3] = [Self::Single, Self::TwoTasks, Self::Chain];

    pub fn name(self) -> &'static str {
        match self {
            Self::Single => "single",
            Self::TwoTasks => "two_tasks",
            Self::Chain => "chain",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "single" => Some(Self::Single),
            "two" | "two_tasks" | "two-tasks" => Some(Self::TwoTasks),
            "chain" | "chains" => Some(Self::Chain),
            _ => None,
        }
    }
}

/// One start state and its goal(s).
#[derive(Debug, Clone, PartialEq)]
pub struct GoalCase {
    pub protocol: Protocol,
    pub start: usize,
    /// State indices of the (sub)goals.
    pub goals: Vec<usize>,
    /// Per goal, the tasks the oracle saw completed on the way to it.
    pub tasks: Vec<Vec<Task>>,
}

impl GoalCase {
    pub fn recorded_steps(&self) -> usize {
        self.goals.last().map_or(0, |g| g - self.start)
    }

    /// The first state after the case's recorded span.
    fn end(&self) -> usize {
        self.goals.last().copied().unwrap_or(self.start)
    }
}

/// How goal sets are chosen and how long a policy may try.
#[derive(Debug, Clone, PartialEq)]
pub struct GoalSetConfig {
    pub per_task: usize,
    pub two_tasks: usize,
    pub chains: usize,
    /// Starts are tried every this many steps.
    pub start_stride: usize,
    /// Shortest recorded pair, steps (the reference's `10 < seq_len` at 30 Hz).
    pub min_steps: usize,
    /// Time limits, seconds: single task, two tasks, each subgoal of a chain.
    pub single_s: f64,
    pub two_tasks_s: f64,
    pub subgoal_s: f64,
    /// Keep cases an idle robot solves (the reference's sets); by default they are dropped.
    pub keep_idle_solvable: bool,
}

impl Default for GoalSetConfig {
    fn default() -> Self {
        Self {
            per_task: 50,
            two_tasks: 1000,
            chains: 500,
            start_stride: 3,
            // The reference's `10 < seq_len` at 30 Hz.
            min_steps: 6,
            single_s: 6.0,
            two_tasks_s: 10.0,
            // The paper allows 6 s (180 steps at 30 Hz); the scripted operator moves slower
            // between tasks than CALVIN's, and 6 s leaves no recorded chain of five.
            subgoal_s: 10.0,
            keep_idle_solvable: false,
        }
    }
}

impl GoalSetConfig {
    /// The time limit of `protocol` (per subgoal for chains) in steps at `rate_hz`.
    pub fn limit_steps(&self, protocol: Protocol, rate_hz: u32) -> usize {
        let s = match protocol {
            Protocol::Single => self.single_s,
            Protocol::TwoTasks => self.two_tasks_s,
            Protocol::Chain => self.subgoal_s,
        };
        (s * f64::from(rate_hz)).round().max(1.0) as usize
    }
}

/// The goal sets of a play log.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GoalSets {
    pub single: Vec<GoalCase>,
    pub two_tasks: Vec<GoalCase>,
    pub chains: Vec<GoalCase>,
    /// Candidates dropped because an idle robot solves them.
    pub idle_solvable: usize,
}

impl GoalSets {
    pub fn get(&self, p: Protocol) -> &[GoalCase] {
        match p {
            Protocol::Single => &self.single,
            Protocol::TwoTasks => &self.two_tasks,
            Protocol::Chain => &self.chains,
        }
    }

    /// Single-task cases per task.
    pub fn per_task(&self) -> BTreeMap<Task, usize> {
        let mut n = BTreeMap::new();
        for c in &self.single {
            if let Some(&t) = c.tasks.first().and_then(|t| t.first()) {
                *n.entry(t).or_insert(0) += 1;
            }
        }
        n
    }

    /// What `protocols` lack of `cfg`'s counts: single tasks need `per_task` cases of every
    /// one of the oracle's tasks.
    pub fn shortfall(&self, cfg: &GoalSetConfig, protocols: &[Protocol]) -> Vec<Shortfall> {
        let mut out = Vec::new();
        for &p in protocols {
            match p {
                Protocol::Single => {
                    let have = self.per_task();
                    for t in Task::all() {
                        let found = have.get(&t).copied().unwrap_or(0);
                        if found < cfg.per_task {
                            out.push(Shortfall {
                                what: format!("single {}", t.name()),
                                found,
                                wanted: cfg.per_task,
                            });
                        }
                    }
                }
                Protocol::TwoTasks | Protocol::Chain => {
                    let wanted = if p == Protocol::Chain {
                        cfg.chains
                    } else {
                        cfg.two_tasks
                    };
                    let found = self.get(p).len();
                    if found < wanted {
                        out.push(Shortfall {
                            what: p.name().to_owned(),
                            found,
                            wanted,
                        });
                    }
                }
            }
        }
        out
    }
}

/// A requested count the held-out play did not yield.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Shortfall {
    pub what: String,
    pub found: usize,
    pub wanted: usize,
}

impl std::fmt::Display for Shortfall {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {} of {}", self.what, self.found, self.wanted)
    }
}

/// Idle checks already made, by (start, goals): a log that plays on keeps its earlier states,
/// so their answers hold.
pub type IdleMemo = std::collections::HashMap<(usize, Vec<usize>), bool>;

/// Chooses the goal sets of `log` (see the module docs).
pub fn goal_sets(log: &PlayLog, cfg: &GoalSetConfig) -> GoalSets {
    goal_sets_memo(log, cfg, &mut IdleMemo::new())
}

/// [`goal_sets`] reusing (and extending) `memo`.
pub fn goal_sets_memo(log: &PlayLog, cfg: &GoalSetConfig, memo: &mut IdleMemo) -> GoalSets {
    let n = log.facts.len();
    let single_max = cfg.limit_steps(Protocol::Single, log.rate_hz);
    let two_max = cfg.limit_steps(Protocol::TwoTasks, log.rate_hz);
    let sub_max = cfg.limit_steps(Protocol::Chain, log.rate_hz);
    let mut single: BTreeMap<Task, Vec<GoalCase>> = BTreeMap::new();
    let mut two = Vec::new();
    let mut chains = Vec::new();
    for start in (0..n).step_by(cfg.start_stride.max(1)) {
        let f0 = &log.facts[start];
        // Single and two tasks: scan forward until more than two tasks hold.
        let mut got_single = false;
        let mut got_two = false;
        for end in start + cfg.min_steps..n.min(start + two_max.max(single_max) + 1) {
            let done = completed(f0, &log.facts[end]);
            match done.len() {
                1 if !got_single && end - start <= single_max => {
                    got_single = true;
                    single.entry(done[0]).or_default().push(GoalCase {
                        protocol: Protocol::Single,
                        start,
                        goals: vec![end],
                        tasks: vec![done],
                    });
                }
                2 if !got_two && end - start <= two_max => {
                    got_two = true;
                    two.push(GoalCase {
                        protocol: Protocol::TwoTasks,
                        start,
                        goals: vec![end],
                        tasks: vec![done],
                    });
                }
                k if k > 2 => break,
                _ => {}
            }
            if got_two {
                break;
            }
        }
        if let Some(c) = chain_from(log, start, sub_max, cfg.min_steps) {
            chains.push(c);
        }
    }
    let mut out = GoalSets::default();
    let mut idle = 0;
    let mut keep = |c: &GoalCase| {
        let ok = cfg.keep_idle_solvable
            || !*memo
                .entry((c.start, c.goals.clone()))
                .or_insert_with(|| solved_idle(log, c, cfg));
        idle += usize::from(!ok);
        ok
    };
    for task in Task::all() {
        if let Some(v) = single.remove(&task) {
            out.single
                .extend(one_per_instance(v, cfg.per_task, &mut keep));
        }
    }
    out.two_tasks = one_per_instance(two, cfg.two_tasks, &mut keep);
    out.chains = one_per_instance(chains, cfg.chains, &mut keep);
    out.idle_solvable = idle;
    out
}

/// Whether a robot that does nothing but hold or switch its gripper — no motion, the gripper
/// kept open or kept closed — scores on `case` (for a chain: reaches its first subgoal). The
/// second covers the release of a block already over its target: a policy that always
/// opens would get it free.
pub fn solved_idle(log: &PlayLog, case: &GoalCase, cfg: &GoalSetConfig) -> bool {
    let spec = crate::rollout::InputSpec {
        cameras: Vec::new(),
        scene_obs: false,
        frame: taco_proto::na::ActionFrame::World,
        pos_scale_m: 0.02,
        rot_scale_rad: 0.05,
    };
    [1.0f32, -1.0].into_iter().any(|gripper| {
        let Ok(mut r) = crate::rollout::Rollout::new(case, log, cfg) else {
            return false;
        };
        while !r.is_done() && r.goal_index() == 0 {
            r.step_action(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, gripper], &spec);
        }
        r.result().achieved > 0
    })
}

/// Shortest first, the cases whose recorded spans overlap none kept before and that `keep`
/// accepts (a refused case does not block its instance's longer starts), at most `limit`.
fn one_per_instance(
    mut cases: Vec<GoalCase>,
    limit: usize,
    keep: &mut impl FnMut(&GoalCase) -> bool,
) -> Vec<GoalCase> {
    cases.sort_by_key(|c| (c.recorded_steps(), c.start));
    // Kept spans, disjoint, by start: a new span overlaps one iff the last kept span starting
    // at or before its end reaches its start.
    let mut kept: BTreeMap<usize, usize> = BTreeMap::new();
    let mut out = Vec::new();
    for c in cases {
        if out.len() >= limit {
            break;
        }
        let (s, e) = (c.start, c.end());
        let overlaps = kept.range(..=e).next_back().is_some_and(|(_, &ke)| ke >= s);
        if !overlaps && keep(&c) {
            kept.insert(s, e);
            out.push(c);
        }
    }
    out
}

/// A chain of five subgoals from `start`, each adding exactly one task within `sub_max` steps.
fn chain_from(log: &PlayLog, start: usize, sub_max: usize, min_steps: usize) -> Option<GoalCase> {
    let mut goals = Vec::new();
    let mut tasks = Vec::new();
    let mut prev = start;
    let mut count = 0;
    let mut end = start + min_steps;
    while goals.len() < 5 {
        if end >= log.facts.len() || end - prev > sub_max {
            return None;
        }
        let c = completed(&log.facts[start], &log.facts[end]).len();
        if c < count || c > count + 1 {
            return None;
        }
        if c == count + 1 {
            let step = completed(&log.facts[prev], &log.facts[end]);
            if step.len() != 1 {
                return None;
            }
            goals.push(end);
            tasks.push(step);
            prev = end;
            count = c;
            end += min_steps;
            continue;
        }
        end += 1;
    }
    Some(GoalCase {
        protocol: Protocol::Chain,
        start,
        goals,
        tasks,
    })
}

/// How far [`play_goal_sets`] had to play.
#[derive(Debug, Clone, PartialEq)]
pub struct GoalSearch {
    pub sets: GoalSets,
    pub minutes: f64,
    /// Counts still short at the cap (empty when every request was met).
    pub shortfall: Vec<Shortfall>,
}

/// Plays `recorder` on in steps of `step_minutes` (from at least `min_minutes`) until the goal
/// sets of `protocols` meet `cfg`'s counts or `max_minutes` of play are reached.
/// `progress(minutes_played, max_minutes)` after each step.
pub fn play_goal_sets(
    recorder: &mut PlayRecorder,
    cfg: &GoalSetConfig,
    protocols: &[Protocol],
    min_minutes: f64,
    max_minutes: f64,
    mut progress: impl FnMut(f64, f64),
) -> GoalSearch {
    let max_minutes = max_minutes.max(min_minutes);
    let step = min_minutes.max(1.0);
    let mut minutes = min_minutes.min(max_minutes);
    let mut memo = IdleMemo::new();
    loop {
        recorder.play_until(minutes, |_, _| {});
        progress(minutes, max_minutes);
        let sets = goal_sets_memo(recorder.log(), cfg, &mut memo);
        let shortfall = sets.shortfall(cfg, protocols);
        if shortfall.is_empty() || minutes >= max_minutes {
            return GoalSearch {
                sets,
                minutes,
                shortfall,
            };
        }
        minutes = (minutes + step).min(max_minutes);
    }
}
