//! Rollouts: the start state restored exactly (the robot at rest), the policy's observations
//! rendered at the cameras' own size (the server resizes them as its training data), relative actions applied as the reference's
//! environment applies them, and the protocol's success checks at every 30 Hz tick.
//!
//! Single task: success when the task holds (6 s); two tasks with one goal: 10 s, 1 and 2
//! holding at once; chains of 5 goals: 10 s per subgoal, no reset in between, after a
//! subgoal's time limit the next one is given anyway (as in the paper), scored 1..5 in a row;
//! `achieved` counts every subgoal reached (the reference's score). The oracle replays the
//! recorded commands from the start state: the harness's own ceiling.

use std::collections::BTreeSet;

use nalgebra::Isometry3;
use taco_proto::conventions::{robot_obs, robot_obs_of_scene, scene_obs};
use taco_proto::na::{ActionFrame, apply_relative_action, clip_around, pose};
use taco_proto::{Blob, CameraSpec, CommandSource, EeCommand, ImageFrame, Observation};
use taco_sim::arm::ArmLimits;
use taco_sim::cameras::Cameras;
use taco_sim::fast::TICK_NS;
use taco_sim::oracle::{Facts, Task, holds};
use taco_sim::scene::{RestoreError, Scene};

use crate::goals::{GoalCase, GoalSetConfig, Protocol};
use crate::play::PlayLog;

/// A handshake this harness cannot drive.
#[derive(Debug, thiserror::Error)]
#[error("unknown action frame {0:?}")]
pub struct UnknownFrame(pub String);

/// What a policy reads (from its handshake).
#[derive(Debug, Clone, PartialEq)]
pub struct InputSpec {
    pub cameras: Vec<CameraSpec>,
    pub scene_obs: bool,
    pub frame: ActionFrame,
    pub pos_scale_m: f64,
    pub rot_scale_rad: f64,
}

impl InputSpec {
    /// What the model reads and how its actions are scaled, from its handshake.
    pub fn from_info(info: &taco_proto::PolicyInfo) -> Result<Self, UnknownFrame> {
        Ok(Self {
            cameras: info.cameras.clone(),
            scene_obs: info.scene_obs_dim > 0,
            frame: ActionFrame::parse(&info.action.frame)
                .ok_or_else(|| UnknownFrame(info.action.frame.clone()))?,
            pos_scale_m: info.action.pos_scale_m,
            rot_scale_rad: info.action.rot_scale_rad,
        })
    }
}

fn camera_index(name: &str) -> usize {
    usize::from(name == taco_sim::cameras::GRIPPER)
}

/// The observation of `scene` as `spec` reads it: the cameras' frames rendered at their own
/// size (the server resizes them as their training data was).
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

/// The rendered frame as the camera sends it — rgb8, or 16UC1 millimetres — at the camera's
/// own size: the policy server resizes it by the steps its training data took (the one frame
/// pipeline, `taco_dataset::frames`), so the closed loop sees what training saw.
fn fit(frame: &taco_sim::render::RgbdFrame, c: &CameraSpec) -> ImageFrame {
    let data = if c.encoding == "16UC1" {
        frame
            .depth_mm
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect()
    } else {
        frame.rgb.clone()
    };
    ImageFrame {
        camera: c.camera.clone(),
        encoding: c.encoding.clone(),
        width: frame.width,
        height: frame.height,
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

    /// The absolute target the next relative action starts from: the last one commanded, or
    /// the measured TCP before the first.
    pub fn commanded_target(&self) -> Isometry3<f64> {
        self.target.unwrap_or(*self.scene.base_from_tcp())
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
