//! The evaluation harness: goal sets from held-out play and the seed paper's protocols, scored
//! by the task oracle (tacorl-reference.md §1.6). No bus here: `eval_node.rs` asks a served
//! policy for the actions; this module restores states, renders goals, steps the simulator and
//! keeps the score.
//!
//! - **Play log**: the scripted operator plays on a held-out seed; every policy step (15 Hz) the
//!   complete scene state and the oracle's facts are kept, and the commands of each 30 Hz tick.
//! - **Goal sets**, like the reference's `start_end_tasks`: (start, end) pairs in which the
//!   oracle sees *exactly* the chosen task(s) completed. Single task: the first end after a
//!   start at which exactly one task holds; two tasks: exactly two; chains: the ends at which
//!   the count grows 1, 2, …, 5, each step adding exactly one task. Shortest first, at most
//!   `per_task` per task / `two_tasks` / `chains`; a pair is kept only if the recorded play
//!   itself did it within the protocol's time limit (else no policy, not even the recorded
//!   one, could).
//! - **Goals** are the rendered camera images of the end state (plus its robot_obs and
//!   scene_obs, for state models); the start state is restored exactly (the robot at rest).
//! - **Protocols**: single task (success when the task holds, 6 s), two tasks with one goal
//!   (10 s; 1 and 2 holding at once), chains of 5 goals (10 s per subgoal, no reset in
//!   between; after a subgoal's time limit the next one is given anyway, as in the paper;
//!   1..5 in a row). Average length = mean tasks done in a row; `mean_achieved` counts every
//!   subgoal reached (the reference's score).
//! - The **oracle policy** replays the recorded commands from the start state: the harness's
//!   own ceiling.

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::Isometry3;
use taco_proto::conventions::{robot_obs, robot_obs_of_scene, scene_obs};
use taco_proto::na::{ActionFrame, apply_relative_action, clip_around, pose};
use taco_proto::{Blob, CameraSpec, CommandSource, EeCommand, ImageFrame, Observation, SceneState};

use crate::arm::ArmLimits;
use crate::cameras::Cameras;
use crate::fast::TICK_NS;
use crate::operator::{Operator, OperatorConfig, VR_PERIOD_NS};
use crate::oracle::{Facts, Task, completed, holds};
use crate::scene::{RestoreError, Scene};

/// The simulator's native rate.
pub const SIM_RATE_HZ: u32 = 30;

/// Held-out play: a state per policy step and the commands in between.
#[derive(Debug, Clone)]
pub struct PlayLog {
    pub rate_hz: u32,
    pub ticks_per_step: u32,
    pub states: Vec<SceneState>,
    pub facts: Vec<Facts>,
    /// `commands[i]`: the command (if any) applied before each tick from state i to i + 1.
    pub commands: Vec<Vec<Option<EeCommand>>>,
}

/// Plays `minutes` of the scripted operator with `seed`, keeping a state every policy step
/// at `rate_hz` (a divisor of 30). `progress(done, total)` after each tick.
pub fn record_play(
    seed: u64,
    minutes: f64,
    rate_hz: u32,
    mut progress: impl FnMut(u64, u64),
) -> PlayLog {
    let ticks_per_step = (SIM_RATE_HZ / rate_hz.clamp(1, SIM_RATE_HZ)).max(1);
    let mut scene = Scene::default();
    let mut operator = Operator::new(
        OperatorConfig {
            seed,
            ..OperatorConfig::default()
        },
        &scene,
    );
    let total = (minutes.max(0.0) * 60.0 * 1e9 / TICK_NS as f64).round() as u64;
    let mut log = PlayLog {
        rate_hz: SIM_RATE_HZ / ticks_per_step,
        ticks_per_step,
        states: vec![scene.snapshot(0)],
        facts: vec![Facts::of(&scene)],
        commands: Vec::new(),
    };
    let mut pending = Vec::with_capacity(ticks_per_step as usize);
    for tick in 0..total {
        let mut applied = None;
        for k in 0..3 {
            let stamp_ns = (tick * 3 + k) * VR_PERIOD_NS;
            let sample = operator.step(stamp_ns, &scene);
            if let Some(cmd) = sample.command.filter(|_| k == 2) {
                // A target the arm refuses changes nothing; it is not replayed either.
                if scene.command(&cmd).is_ok() {
                    applied = Some(cmd);
                }
            }
        }
        pending.push(applied);
        scene.step(TICK_NS);
        if pending.len() == ticks_per_step as usize {
            log.commands.push(std::mem::take(&mut pending));
            log.states.push(scene.snapshot(scene.sim_time_ns()));
            log.facts.push(Facts::of(&scene));
        }
        progress(tick + 1, total);
    }
    log
}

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
}

impl GoalSets {
    pub fn get(&self, p: Protocol) -> &[GoalCase] {
        match p {
            Protocol::Single => &self.single,
            Protocol::TwoTasks => &self.two_tasks,
            Protocol::Chain => &self.chains,
        }
    }
}

/// Chooses the goal sets of `log` (see the module docs).
pub fn goal_sets(log: &PlayLog, cfg: &GoalSetConfig) -> GoalSets {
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
    for task in Task::all() {
        if let Some(mut v) = single.remove(&task) {
            v.sort_by_key(GoalCase::recorded_steps);
            v.truncate(cfg.per_task);
            out.single.extend(v);
        }
    }
    two.sort_by_key(GoalCase::recorded_steps);
    two.truncate(cfg.two_tasks);
    out.two_tasks = two;
    chains.sort_by_key(GoalCase::recorded_steps);
    chains.truncate(cfg.chains);
    out.chains = chains;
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

/// What a policy reads (from its handshake).
#[derive(Debug, Clone, PartialEq)]
pub struct InputSpec {
    pub cameras: Vec<CameraSpec>,
    pub scene_obs: bool,
    pub frame: ActionFrame,
    pub pos_scale_m: f64,
    pub rot_scale_rad: f64,
}

fn camera_index(name: &str) -> usize {
    usize::from(name == crate::cameras::GRIPPER)
}

/// The observation of `scene` as `spec` reads it: images rendered and resized as the training
/// cache resizes (bilinear colour, nearest depth).
pub fn observe(
    scene: &mut Scene,
    cams: &mut Cameras,
    spec: &InputSpec,
    stamp_ns: u64,
) -> Observation {
    let robot = robot_obs(&scene.robot_state(stamp_ns));
    let scene_values = if spec.scene_obs {
        scene_obs(&scene.snapshot(stamp_ns)).1
    } else {
        Vec::new()
    };
    let mut images = Vec::new();
    if !spec.cameras.is_empty() {
        cams.prepare(scene);
        for c in &spec.cameras {
            let frame = cams.render_one(camera_index(&c.camera), scene);
            images.push(fit(frame, c));
        }
    }
    Observation {
        robot_obs: robot.iter().map(|&v| v as f32).collect(),
        scene_obs: scene_values.iter().map(|&v| v as f32).collect(),
        images,
    }
}

fn fit(frame: &crate::render::RgbdFrame, c: &CameraSpec) -> ImageFrame {
    let (w, h) = (frame.width, frame.height);
    let data = if c.encoding == "16UC1" {
        let mut out = Vec::with_capacity((c.width * c.height * 2) as usize);
        for y in 0..c.height {
            let sy = (u64::from(y) * u64::from(h) / u64::from(c.height)) as u32;
            for x in 0..c.width {
                let sx = (u64::from(x) * u64::from(w) / u64::from(c.width)) as u32;
                let v = frame.depth_mm[(sy * w + sx) as usize].min(i16::MAX as u16);
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        out
    } else if (w, h) == (c.width, c.height) {
        frame.rgb.clone()
    } else {
        image::RgbImage::from_raw(w, h, frame.rgb.clone()).map_or_else(Vec::new, |img| {
            image::imageops::resize(
                &img,
                c.width,
                c.height,
                image::imageops::FilterType::Triangle,
            )
            .into_raw()
        })
    };
    ImageFrame {
        camera: c.camera.clone(),
        encoding: c.encoding.clone(),
        width: c.width,
        height: c.height,
        data: Blob(data),
    }
}

/// The goal observation of state `index` of `log`: the state restored and rendered.
pub fn goal_observation(
    log: &PlayLog,
    index: usize,
    spec: &InputSpec,
    cams: &mut Cameras,
) -> Result<Observation, RestoreError> {
    let state = &log.states[index];
    let mut scene = Scene::restore(state, ArmLimits::default())?;
    let mut obs = observe(&mut scene, cams, spec, state.sim_time_ns);
    // The recorded state itself, not the restored robot's (identical but for the joints' IK).
    obs.robot_obs = robot_obs_of_scene(state)
        .iter()
        .map(|&v| v as f32)
        .collect();
    Ok(obs)
}

/// Who acts in a rollout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Driver {
    /// Relative actions from a policy.
    Policy,
    /// The recorded commands, replayed.
    Oracle,
}

/// One rollout of one goal case.
#[derive(Debug)]
pub struct Rollout {
    pub case: GoalCase,
    scene: Scene,
    /// Current subgoal.
    goal: usize,
    /// Steps since the current (sub)goal began, and since the start.
    steps_in_goal: usize,
    steps: usize,
    limit: usize,
    goal_start: Facts,
    achieved: BTreeSet<Task>,
    /// Single / two tasks: most of the goal's tasks holding at one check.
    best: usize,
    /// Chains: subgoals reached before the first one missed, and whether one was missed.
    in_a_row: usize,
    broken: bool,
    target: Option<Isometry3<f64>>,
    ticks_per_step: u32,
    rejected: u64,
    done: bool,
    seq: u64,
}

/// How a rollout ended.
#[derive(Debug, Clone, PartialEq)]
pub struct RolloutResult {
    pub protocol: Protocol,
    pub start: usize,
    /// Tasks done: 0/1 (single), 0–2 at once (two tasks), subgoals in a row (chains).
    pub score: usize,
    /// Chains: subgoals reached at all (the reference's |achieved ∩ evaluated|); else = score.
    pub achieved: usize,
    pub out_of: usize,
    pub tasks: Vec<String>,
    pub steps: usize,
    pub rejected_commands: u64,
}

impl Rollout {
    pub fn new(case: &GoalCase, log: &PlayLog, cfg: &GoalSetConfig) -> Result<Self, RestoreError> {
        let start = &log.states[case.start];
        let scene = Scene::restore(start, ArmLimits::default())?;
        Ok(Self {
            goal_start: Facts::of(&scene),
            scene,
            case: case.clone(),
            goal: 0,
            steps_in_goal: 0,
            steps: 0,
            limit: cfg.limit_steps(case.protocol, log.rate_hz),
            achieved: BTreeSet::new(),
            best: 0,
            in_a_row: 0,
            broken: false,
            target: None,
            ticks_per_step: log.ticks_per_step,
            rejected: 0,
            done: false,
            seq: 0,
        })
    }

    pub fn is_done(&self) -> bool {
        self.done
    }

    /// Index into `case.goals` of the goal the policy should see now.
    pub fn goal_index(&self) -> usize {
        self.goal.min(self.case.goals.len().saturating_sub(1))
    }

    pub fn observe(&mut self, cams: &mut Cameras, spec: &InputSpec) -> Observation {
        let t = self.scene.sim_time_ns();
        observe(&mut self.scene, cams, spec, t)
    }

    /// One policy step with a relative action.
    pub fn step_action(&mut self, action: &[f32; 7], spec: &InputSpec) {
        let tcp = *self.scene.base_from_tcp();
        let previous = self.target.unwrap_or(tcp);
        let six = [0, 1, 2, 3, 4, 5].map(|i| f64::from(action[i]));
        let next = apply_relative_action(
            &previous,
            &six,
            spec.frame,
            spec.pos_scale_m,
            spec.rot_scale_rad,
        );
        let target = clip_around(&next, &tcp, spec.pos_scale_m, spec.rot_scale_rad);
        self.target = Some(target);
        self.seq += 1;
        let cmd = EeCommand {
            stamp_ns: self.scene.sim_time_ns(),
            seq: self.seq,
            base_from_tcp: pose(&target),
            gripper_action: if action[6] >= 0.0 { 1 } else { -1 },
            source: CommandSource::Policy,
        };
        let cmds = vec![Some(cmd); 1];
        self.advance(&cmds);
    }

    /// One policy step replaying the recorded commands (the oracle).
    pub fn step_recorded(&mut self, log: &PlayLog) {
        let i = self.case.start + self.steps;
        let cmds = log.commands.get(i).cloned().unwrap_or_default();
        self.advance(&cmds);
    }

    fn advance(&mut self, cmds: &[Option<EeCommand>]) {
        if self.done {
            return;
        }
        for tick in 0..self.ticks_per_step as usize {
            if let Some(Some(cmd)) = cmds.get(tick)
                && self.scene.command(cmd).is_err()
            {
                self.rejected += 1;
            }
            self.scene.step(TICK_NS);
            // A subgoal reached mid-step does not cut the step short (the oracle's
            // recorded commands stay on their ticks); only the end of the rollout does.
            self.check();
            if self.done {
                break;
            }
        }
        self.steps += 1;
        self.steps_in_goal += 1;
        if !self.done && self.steps_in_goal >= self.limit {
            match self.case.protocol {
                // As the paper: after the time limit the next subgoal is given anyway; the
                // chain is no longer "in a row" from here.
                Protocol::Chain => {
                    self.broken = true;
                    self.next_subgoal(Facts::of(&self.scene));
                }
                Protocol::Single | Protocol::TwoTasks => self.done = true,
            }
        }
    }

    fn next_subgoal(&mut self, now: Facts) {
        self.goal += 1;
        self.steps_in_goal = 0;
        self.goal_start = now;
        if self.goal >= self.case.goals.len() {
            self.done = true;
        }
    }

    /// Scores the current state: the tasks of the goal that hold *now* (the reference's
    /// `set(selected) == set(completed)` at one check), and for chains the subgoal's task.
    fn check(&mut self) {
        let now = Facts::of(&self.scene);
        match self.case.protocol {
            Protocol::Single | Protocol::TwoTasks => {
                let holding: Vec<Task> = self.case.tasks[0]
                    .iter()
                    .copied()
                    .filter(|&t| holds(t, &self.goal_start, &now))
                    .collect();
                if holding.len() > self.best {
                    self.best = holding.len();
                    self.achieved = holding.into_iter().collect();
                }
                if self.best == self.case.tasks[0].len() {
                    self.done = true;
                }
            }
            Protocol::Chain => {
                let t = self.case.tasks[self.goal][0];
                if holds(t, &self.goal_start, &now) {
                    self.achieved.insert(t);
                    if !self.broken {
                        self.in_a_row += 1;
                    }
                    // The next subgoal's image goes out with the next request.
                    self.next_subgoal(now);
                }
            }
        }
    }

    pub fn result(&self) -> RolloutResult {
        let (score, out_of) = match self.case.protocol {
            Protocol::Single | Protocol::TwoTasks => {
                (self.achieved.len(), self.case.tasks[0].len())
            }
            Protocol::Chain => (self.in_a_row, self.case.goals.len()),
        };
        RolloutResult {
            protocol: self.case.protocol,
            start: self.case.start,
            score,
            achieved: match self.case.protocol {
                Protocol::Chain => self.achieved.len(),
                _ => score,
            },
            out_of,
            tasks: self.case.tasks.iter().flatten().map(Task::name).collect(),
            steps: self.steps,
            rejected_commands: self.rejected,
        }
    }
}

/// The score of one policy on one protocol.
#[derive(Debug, Clone, PartialEq)]
pub struct ProtocolScore {
    pub protocol: Protocol,
    pub rollouts: usize,
    /// Single task: per task name, (successes, rollouts).
    pub per_task: BTreeMap<String, (usize, usize)>,
    /// Fraction of rollouts with at least k tasks done, k = 1..=n.
    pub in_a_row: Vec<f64>,
    pub avg_len: f64,
    /// Mean tasks reached at all (chains go on after a missed subgoal, as in the paper).
    pub mean_achieved: f64,
}

/// Scores the results of one protocol.
pub fn score(protocol: Protocol, results: &[RolloutResult]) -> ProtocolScore {
    let n = results.len().max(1) as f64;
    let depth = match protocol {
        Protocol::Single => 1,
        Protocol::TwoTasks => 2,
        Protocol::Chain => 5,
    };
    let in_a_row = (1..=depth)
        .map(|k| results.iter().filter(|r| r.score >= k).count() as f64 / n)
        .collect();
    let mut per_task: BTreeMap<String, (usize, usize)> = BTreeMap::new();
    if protocol == Protocol::Single {
        for r in results {
            if let Some(t) = r.tasks.first() {
                let e = per_task.entry(t.clone()).or_default();
                e.0 += usize::from(r.score > 0);
                e.1 += 1;
            }
        }
    }
    ProtocolScore {
        protocol,
        rollouts: results.len(),
        per_task,
        in_a_row,
        avg_len: results.iter().map(|r| r.score as f64).sum::<f64>() / n,
        mean_achieved: results.iter().map(|r| r.achieved as f64).sum::<f64>() / n,
    }
}

fn pct(v: f64) -> String {
    format!("{:.1}%", v * 100.0)
}

/// Markdown tables in the paper's layouts, one column (single task) or row (chains) per
/// method: `scores[method][protocol]`.
pub fn markdown(methods: &[(String, BTreeMap<Protocol, ProtocolScore>)], seeds: &str) -> String {
    let mut md = String::new();
    let any = |p: Protocol| methods.iter().any(|(_, s)| s.contains_key(&p));
    if any(Protocol::Single) {
        md.push_str(
            "### Single task, one goal image (success rate; rollouts per task in parentheses)\n\n",
        );
        md.push_str("| Task \\ Method |");
        for (m, _) in methods {
            md.push_str(&format!(" {m} |"));
        }
        md.push_str("\n|---|");
        md.push_str(&"---|".repeat(methods.len()));
        md.push('\n');
        let mut averages = vec![Vec::new(); methods.len()];
        for task in Task::all() {
            let name = task.name();
            let cells: Vec<Option<(usize, usize)>> = methods
                .iter()
                .map(|(_, s)| {
                    s.get(&Protocol::Single)
                        .and_then(|s| s.per_task.get(&name).copied())
                })
                .collect();
            if cells.iter().all(Option::is_none) {
                continue;
            }
            md.push_str(&format!("| {name} |"));
            for (i, c) in cells.iter().enumerate() {
                match c {
                    Some((k, n)) if *n > 0 => {
                        let r = *k as f64 / *n as f64;
                        averages[i].push(r);
                        md.push_str(&format!(" {} ({n}) |", pct(r)));
                    }
                    _ => md.push_str(" – |"),
                }
            }
            md.push('\n');
        }
        md.push_str("| **Average over tasks** |");
        for a in &averages {
            // A method without a single rollout has no average: say so, never 0 %.
            if a.is_empty() {
                md.push_str(" no rollouts |");
            } else {
                let v = a.iter().sum::<f64>() / a.len() as f64;
                md.push_str(&format!(" **{}** |", pct(v)));
            }
        }
        md.push_str("\n\n");
    }
    for (p, title, depth) in [
        (
            Protocol::TwoTasks,
            "Two tasks, one goal image (no. of tasks in a row)",
            2,
        ),
        (
            Protocol::Chain,
            "Chains of 5 goal images (no. of instructions in a row)",
            5,
        ),
    ] {
        if !any(p) {
            continue;
        }
        md.push_str(&format!("### {title}\n\n| Method |"));
        for k in 1..=depth {
            md.push_str(&format!(" {k} |"));
        }
        md.push_str(" Avg. Len. | rollouts |\n|---|");
        md.push_str(&"---|".repeat(depth + 2));
        md.push('\n');
        for (m, scores) in methods {
            if let Some(s) = scores.get(&p) {
                md.push_str(&format!("| {m} |"));
                if s.rollouts == 0 {
                    // No goal set of this protocol was found in the held-out play: nothing
                    // was measured, which a 0.00 would hide.
                    md.push_str(&" – |".repeat(depth));
                    md.push_str(" no rollouts | 0 |\n");
                    continue;
                }
                for v in &s.in_a_row {
                    md.push_str(&format!(" {} |", pct(*v)));
                }
                md.push_str(&format!(" {:.2} | {} |\n", s.avg_len, s.rollouts));
            }
        }
        md.push('\n');
    }
    md.push_str(&format!("Seeds: {seeds}\n"));
    md
}

/// The JSON of one method's scores.
pub fn score_json(s: &ProtocolScore) -> serde_json::Value {
    serde_json::json!({
        "protocol": s.protocol.name(),
        "rollouts": s.rollouts,
        // Nothing measured is null, not 0.
        "in_a_row": (s.rollouts > 0).then_some(&s.in_a_row),
        "avg_len": (s.rollouts > 0).then_some(s.avg_len),
        "mean_achieved": (s.rollouts > 0).then_some(s.mean_achieved),
        "per_task": s.per_task.iter().map(|(k, (ok, n))| (k.clone(), serde_json::json!({"success": ok, "rollouts": n, "rate": *ok as f64 / (*n).max(1) as f64}))).collect::<serde_json::Map<_, _>>(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_protocol_without_rollouts_says_so_instead_of_scoring_zero() {
        let done = RolloutResult {
            protocol: Protocol::Chain,
            start: 0,
            score: 2,
            achieved: 3,
            out_of: 5,
            tasks: vec!["open_drawer".into(); 5],
            steps: 10,
            rejected_commands: 0,
        };
        let table = vec![
            (
                "measured".to_owned(),
                BTreeMap::from([(Protocol::Chain, score(Protocol::Chain, &[done]))]),
            ),
            (
                "empty".to_owned(),
                BTreeMap::from([
                    (Protocol::Chain, score(Protocol::Chain, &[])),
                    (Protocol::Single, score(Protocol::Single, &[])),
                ]),
            ),
        ];
        let md = markdown(&table, "seed 1");
        assert!(
            md.contains("| measured | 100.0% | 100.0% | 0.0% | 0.0% | 0.0% | 2.00 | 1 |"),
            "{md}"
        );
        assert!(
            md.contains("| empty | – | – | – | – | – | no rollouts | 0 |"),
            "{md}"
        );
        assert!(
            md.contains("| **Average over tasks** | no rollouts |"),
            "{md}"
        );
        let j = score_json(&score(Protocol::Chain, &[]));
        assert!(j["avg_len"].is_null() && j["in_a_row"].is_null(), "{j}");
    }
}
