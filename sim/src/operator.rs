//! The scripted play operator: a seeded stand-in for a person with a VR controller.
//!
//! It does what the seed paper's operators did: calibrates (grip press, a move along the
//! robot's +x, menu press), starts an episode with the menu button, and then plays — it looks
//! at the table, picks a feasible task at random (no fixed sequence), and carries it out with
//! the grip held as a deadman, the trigger for the gripper, varied speeds, via points, pauses,
//! occasional failed grasps and re-clutching when the hand is far from where it is
//! comfortable. After 1–3 minutes it stops the episode with the menu button (and, rarely,
//! holds it to discard the episode), rests, and starts the next.
//!
//! Output, every 1/90 s ([`Operator::step`]):
//! - a [`VrControllerState`] in VR tracking space (y up), with a random but fixed yaw and origin
//!   relative to the robot base, as a SteamVR/OpenXR bridge would publish it;
//! - while engaged, the absolute TCP target the person means (the plan as `robot/cmd`), for
//!   runs that bypass teleop.
//!
//! The hand is computed from the target through the clutch mapping the teleop service uses
//! (latched controller and *measured* TCP poses on each grip press, yaw-only calibration), so
//! that a teleop in the loop turns the VR stream back into the same targets.
//!
//! Plans are built from the true scene state: the operator sees the table. Every dimension it
//! uses comes from [`crate::layout`]; durations and distances are drawn from `Rng`.

use std::collections::VecDeque;
use std::f64::consts::PI;

use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};
use taco_proto::{CommandSource, EeCommand, VrControllerState};

use crate::arm::to_pose;
use crate::rng::Rng;
use crate::scene::{Scene, down_with_yaw};

mod planner;

/// Operator sample period: 90 Hz, three samples per 30 Hz sim tick.
pub const VR_PERIOD_NS: u64 = 11_111_111;
/// Height at which the hand carries things across the table, clear of all furniture.
const TRANSIT_Z_M: f64 = 0.26;
/// The hand re-clutches before a move that would take it this far from its rest position.
const REACH_LIMIT_M: f64 = 0.38;
/// The range of TCP yaw the operator's wrist stays in.
const YAW_LIMIT_RAD: f64 = 2.0;
const TRIGGER_CLOSE: f64 = 0.6;
const TRIGGER_OPEN: f64 = 0.4;

/// How the operator plays.
#[derive(Debug, Clone, PartialEq)]
pub struct OperatorConfig {
    pub seed: u64,
    /// Episode length, seconds: drawn uniformly in this range.
    pub episode_s: (f64, f64),
    /// Rest between episodes, seconds.
    pub rest_s: (f64, f64),
    /// Hand speed while moving, m/s (a min-jerk profile peaks at 1.9× this).
    pub speed_m_s: (f64, f64),
    /// Chance that a grasp is first tried beside the block and misses.
    pub failed_grasp_probability: f64,
    /// Chance of re-clutching between two tasks even when not needed.
    pub reclutch_probability: f64,
    /// Chance, at the end of an episode, of holding the menu to discard it.
    pub discard_probability: f64,
    /// Hand tremor amplitude, metres.
    pub tremor_m: f64,
}

impl Default for OperatorConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            episode_s: (60.0, 180.0),
            rest_s: (3.0, 8.0),
            speed_m_s: (0.12, 0.28),
            failed_grasp_probability: 0.1,
            reclutch_probability: 0.2,
            discard_probability: 0.05,
            tremor_m: 0.0006,
        }
    }
}

/// What the operator did, for the fast generator and for tests.
#[derive(Debug, Clone, PartialEq)]
pub enum OperatorEvent {
    /// The calibration gesture is complete (the menu press after the move along +x).
    CalibrationGesture,
    /// Menu pressed to start recording.
    RecordStart,
    /// Menu pressed to stop recording.
    RecordStop,
    /// Menu held to discard the episode just stopped.
    DiscardLast,
    /// The operator set out to do something; `intent` says what, e.g.
    /// `pick block_red from table, place on container`.
    TaskStarted { intent: String },
    /// The operator considers the task done (the oracle decides whether it was).
    TaskEnded,
    /// Teleop still reported uncalibrated after the gesture: the operator does it again.
    CalibrationRetried,
}

/// What the operator sees of the teleop service in the headset, when it watches one (a
/// live session); the fast generator and `--operator-commands` runs have no teleop to watch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TeleopView {
    /// No teleop status seen recently: nobody is listening to the controller yet.
    Absent,
    /// Teleop is up but has no calibration (or is in the middle of one).
    Uncalibrated,
    /// Teleop is up and calibrated.
    Calibrated,
}

/// How long the operator waits after the gesture for teleop to report calibrated.
const CONFIRM_CALIBRATION_S: f64 = 2.0;

/// One 90 Hz sample.
#[derive(Debug, Clone, PartialEq)]
pub struct OperatorSample {
    pub vr: VrControllerState,
    /// The TCP target the person means, while the grip is held; `None` when not engaged.
    pub command: Option<EeCommand>,
    pub events: Vec<OperatorEvent>,
}

#[derive(Debug, Clone, PartialEq)]
enum Act {
    /// Move the intended TCP pose (min-jerk), hand following through the clutch.
    Move {
        to: Isometry3<f64>,
        duration_s: f64,
    },
    Wait {
        duration_s: f64,
    },
    Trigger {
        close: bool,
    },
    /// Hold the menu button; under 2 s is a press, longer discards.
    Menu {
        duration_s: f64,
    },
    GripPress {
        engage: bool,
    },
    GripRelease,
    /// Move the hand in VR space with the grip released (calibration, re-clutching).
    Hand {
        to: Isometry3<f64>,
        duration_s: f64,
    },
    Mark(OperatorEvent),
    /// Hand at rest until a teleop service is seen (instant when not watching one).
    AwaitTeleop,
    /// Until teleop reports calibrated, or the gesture is redone after a while.
    ConfirmCalibration,
    StartEpisode,
    Plan,
}

#[derive(Debug, Clone, PartialEq)]
struct Running {
    act: Act,
    elapsed_s: f64,
    from_target: Isometry3<f64>,
    from_hand: Isometry3<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Clutch {
    hand: Isometry3<f64>,
    tcp: Isometry3<f64>,
    /// The tremor in the sample teleop latched: the robot follows the hand as it really
    /// moved, tremor included, relative to that sample.
    tremor: Vector3<f64>,
}

/// The scripted operator.
#[derive(Debug, Clone)]
pub struct Operator {
    config: OperatorConfig,
    rng: Rng,
    tracking_from_base: Isometry3<f64>,
    rest_hand: Isometry3<f64>,
    hand: Isometry3<f64>,
    target: Isometry3<f64>,
    trigger: f64,
    gripper_action: i8,
    grip: bool,
    menu: bool,
    clutch: Option<Clutch>,
    acts: VecDeque<Act>,
    running: Option<Running>,
    t_s: f64,
    seq: u64,
    cmd_seq: u64,
    episode_end_s: f64,
    episode_length_s: f64,
    tremor_phase: [f64; 6],
    /// `None`: not watching a teleop service (acts that wait for it pass at once).
    teleop: Option<TeleopView>,
    /// Between the menu presses that start and stop an episode.
    recording: bool,
}

fn min_jerk(tau: f64) -> f64 {
    let t = tau.clamp(0.0, 1.0);
    t * t * t * (10.0 - 15.0 * t + 6.0 * t * t)
}

fn interpolate(a: &Isometry3<f64>, b: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    let p = a.translation.vector.lerp(&b.translation.vector, s);
    let r = a
        .rotation
        .try_slerp(&b.rotation, s, 1e-9)
        .unwrap_or(b.rotation);
    Isometry3::from_parts(Translation3::from(p), r)
}

fn pose_at(p: [f64; 3], yaw_rad: f64) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(p[0], p[1], p[2]), down_with_yaw(yaw_rad))
}

impl Operator {
    /// An operator about to start a session, standing at a random place and heading relative
    /// to the robot; `scene` is the table it will play with.
    pub fn new(config: OperatorConfig, scene: &Scene) -> Self {
        let mut rng = Rng::new(config.seed);
        // VR tracking space: y up. Base x (forward) maps to tracking −z, base y to −x, base z
        // to +y, then a random heading about the vertical and a random origin.
        let axes = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
            0.0, -1.0, 0.0, //
            0.0, 0.0, 1.0, //
            -1.0, 0.0, 0.0,
        ));
        let heading = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), rng.range(-PI, PI));
        let rotation = heading * UnitQuaternion::from_rotation_matrix(&axes);
        let origin = Vector3::new(
            rng.range(-2.0, 2.0),
            rng.range(-0.1, 0.1),
            rng.range(-2.0, 2.0),
        );
        let tracking_from_base = Isometry3::from_parts(Translation3::from(origin), rotation);
        // The hand rests in front of the person's chest, about 1.1 m above the floor.
        let rest_hand = Isometry3::from_parts(
            Translation3::new(
                rng.range(-0.3, 0.3),
                rng.range(1.0, 1.2),
                rng.range(-0.3, 0.3),
            ),
            UnitQuaternion::from_euler_angles(rng.range(-0.3, 0.3), rng.range(-PI, PI), 0.0),
        );
        let mut tremor_phase = [0.0; 6];
        for p in &mut tremor_phase {
            *p = rng.range(0.0, 2.0 * PI);
        }
        let mut op = Self {
            config,
            rng,
            tracking_from_base,
            rest_hand,
            hand: rest_hand,
            target: *scene.base_from_tcp(),
            trigger: 0.0,
            gripper_action: -1,
            grip: false,
            menu: false,
            clutch: None,
            acts: VecDeque::new(),
            running: None,
            t_s: 0.0,
            seq: 0,
            cmd_seq: 0,
            episode_end_s: 0.0,
            episode_length_s: 0.0,
            tremor_phase,
            teleop: None,
            recording: false,
        };
        op.acts.push_back(Act::AwaitTeleop);
        op.calibration_gesture();
        op.acts.push_back(Act::StartEpisode);
        op
    }

    /// From now on the operator watches the teleop service: it waits for one before the
    /// calibration gesture and redoes the gesture while teleop reports uncalibrated. Call
    /// [`Operator::see_teleop`] with what the headset shows before each step.
    pub fn watch_teleop(&mut self) {
        self.teleop.get_or_insert(TeleopView::Absent);
    }

    /// What the teleop service shows now (ignored unless watching, see
    /// [`Operator::watch_teleop`]).
    pub fn see_teleop(&mut self, view: TeleopView) {
        if let Some(v) = self.teleop.as_mut() {
            *v = view;
        }
    }

    /// The session is ending: let go of the grip, stop the episode being recorded (a menu
    /// press) and stand still from then on, as a person does before the robot is switched off.
    pub fn wind_down(&mut self) {
        self.acts.clear();
        self.running = None;
        self.menu = false;
        self.acts.push_back(Act::GripRelease);
        if self.recording {
            self.acts.extend([
                Act::Wait { duration_s: 0.3 },
                Act::Menu { duration_s: 0.2 },
                Act::Mark(OperatorEvent::RecordStop),
            ]);
        }
        self.acts.push_back(Act::Wait { duration_s: 1e9 });
    }

    /// Whether an episode the operator started is still being recorded.
    pub fn is_recording(&self) -> bool {
        self.recording
    }

    fn teleop_calibrated(&self) -> bool {
        self.teleop.is_none_or(|v| v == TeleopView::Calibrated)
    }

    /// Where the robot base is in VR tracking space (what calibration should find).
    pub fn tracking_from_base(&self) -> &Isometry3<f64> {
        &self.tracking_from_base
    }

    pub fn is_engaged(&self) -> bool {
        self.grip && self.clutch.is_some()
    }

    fn calibration_gesture(&mut self) {
        let r = &mut self.rng;
        let along_x = r.range(0.15, 0.25);
        let sideways = r.range(-0.015, 0.015);
        let dir = self.tracking_from_base.rotation
            * Vector3::new(along_x, sideways, r.range(-0.01, 0.01));
        let moved = Isometry3::from_parts(
            Translation3::from(self.rest_hand.translation.vector + dir),
            self.rest_hand.rotation,
        );
        let settle = r.range(0.5, 1.5);
        let move_s = r.range(0.8, 1.5);
        let rest_again = r.range(1.0, 2.0);
        self.acts.extend([
            Act::Wait { duration_s: settle },
            Act::GripPress { engage: false },
            Act::Wait { duration_s: 0.2 },
            Act::GripRelease,
            Act::Hand {
                to: moved,
                duration_s: move_s,
            },
            Act::Wait { duration_s: 0.3 },
            Act::Menu { duration_s: 0.2 },
            Act::Mark(OperatorEvent::CalibrationGesture),
            Act::Hand {
                to: self.rest_hand,
                duration_s: 1.0,
            },
            Act::Wait {
                duration_s: rest_again,
            },
            Act::ConfirmCalibration,
        ]);
    }

    /// The hand pose that makes teleop's clutch mapping produce `target`.
    fn hand_for(&self, target: &Isometry3<f64>) -> Isometry3<f64> {
        let Some(c) = self.clutch else {
            return self.hand;
        };
        let r_tb = self.tracking_from_base.rotation;
        let p = c.hand.translation.vector
            + r_tb * (target.translation.vector - c.tcp.translation.vector);
        let r =
            r_tb * (target.rotation * c.tcp.rotation.inverse()) * r_tb.inverse() * c.hand.rotation;
        Isometry3::from_parts(Translation3::from(p), r)
    }

    /// Tremor offset in tracking space at operator time `t`.
    fn tremor_at(&self, t: f64) -> Vector3<f64> {
        let a = self.config.tremor_m;
        let ph = &self.tremor_phase;
        Vector3::new(
            a * ((2.0 * PI * 1.3 * t + ph[0]).sin() + 0.5 * (2.0 * PI * 7.1 * t + ph[1]).sin()),
            a * ((2.0 * PI * 1.7 * t + ph[2]).sin() + 0.5 * (2.0 * PI * 6.3 * t + ph[3]).sin()),
            a * ((2.0 * PI * 1.1 * t + ph[4]).sin() + 0.5 * (2.0 * PI * 5.3 * t + ph[5]).sin()),
        )
    }

    /// Advances 1/90 s. `scene` is what the operator sees (and, on a grip press, the measured
    /// TCP it latches); `stamp_ns` stamps the samples.
    pub fn step(&mut self, stamp_ns: u64, scene: &Scene) -> OperatorSample {
        let dt_s = VR_PERIOD_NS as f64 * 1e-9;
        let mut events = Vec::new();
        let mut budget = 64;
        // Instantaneous acts run until one takes time.
        while self.running.is_none() && budget > 0 {
            budget -= 1;
            let Some(act) = self.acts.pop_front() else {
                self.acts.push_back(Act::Plan);
                continue;
            };
            self.begin(act, scene, &mut events);
        }
        if let Some(mut run) = self.running.take() {
            run.elapsed_s += dt_s;
            let done = self.advance(&run);
            if !done {
                self.running = Some(run);
            } else {
                self.finish(&run.act);
            }
        }
        self.t_s += dt_s;
        if self.trigger >= TRIGGER_CLOSE {
            self.gripper_action = 1;
        } else if self.trigger <= TRIGGER_OPEN {
            self.gripper_action = -1;
        }
        self.seq += 1;
        let tremor = self.tremor_at(self.t_s);
        let hand = Isometry3::from_parts(
            Translation3::from(self.hand.translation.vector + tremor),
            self.hand.rotation,
        );
        let vr = VrControllerState {
            stamp_ns,
            seq: self.seq,
            tracking_from_controller: to_pose(&hand),
            tracking_valid: true,
            grip: self.grip,
            menu: self.menu,
            trigger: self.trigger,
            trackpad: [0.0, 0.0],
            trackpad_pressed: false,
        };
        let command = if self.is_engaged() {
            self.cmd_seq += 1;
            let target = Isometry3::from_parts(
                Translation3::from(
                    self.target.translation.vector
                        + self.tracking_from_base.rotation.inverse()
                            * (tremor - self.clutch.map_or(tremor, |c| c.tremor)),
                ),
                self.target.rotation,
            );
            Some(EeCommand {
                stamp_ns,
                seq: self.cmd_seq,
                base_from_tcp: to_pose(&target),
                gripper_action: self.gripper_action,
                source: CommandSource::Script,
            })
        } else {
            None
        };
        OperatorSample {
            vr,
            command,
            events,
        }
    }

    fn begin(&mut self, act: Act, scene: &Scene, events: &mut Vec<OperatorEvent>) {
        match act {
            Act::Mark(e) => {
                match e {
                    OperatorEvent::RecordStart => self.recording = true,
                    OperatorEvent::RecordStop => self.recording = false,
                    _ => {}
                }
                events.push(e);
            }
            Act::GripPress { engage } => {
                self.grip = true;
                if engage {
                    let tcp = *scene.base_from_tcp();
                    // This step's sample is stamped after the clock advances.
                    let dt_s = VR_PERIOD_NS as f64 * 1e-9;
                    self.clutch = Some(Clutch {
                        hand: self.hand,
                        tcp,
                        tremor: self.tremor_at(self.t_s + dt_s),
                    });
                    // The person accepts where the robot is and goes on from there.
                    self.target = tcp;
                    // Hold still for the sample teleop latches on.
                    self.start(Act::Wait { duration_s: 0.0 });
                }
            }
            Act::GripRelease => {
                self.grip = false;
                self.clutch = None;
            }
            Act::StartEpisode if !self.teleop_calibrated() => {
                // Teleop lost its calibration (restarted): calibrate again first.
                self.acts.push_front(Act::StartEpisode);
                self.acts.push_front(Act::AwaitTeleop);
                let rest: Vec<Act> = self.acts.drain(..).collect();
                self.calibration_gesture();
                self.acts.extend(rest);
            }
            Act::StartEpisode => {
                let (lo, hi) = self.config.episode_s;
                self.episode_length_s = self.rng.range(lo, hi);
                self.episode_end_s = self.t_s + self.episode_length_s;
                self.acts.extend([
                    Act::Menu { duration_s: 0.2 },
                    Act::Mark(OperatorEvent::RecordStart),
                    Act::Wait { duration_s: 0.5 },
                    Act::GripPress { engage: true },
                    Act::Plan,
                ]);
            }
            Act::Plan => {
                let acts = self.plan(scene);
                for a in acts.into_iter().rev() {
                    self.acts.push_front(a);
                }
            }
            Act::Move { to, duration_s } => {
                // Re-clutch first if this move would take the hand too far from rest.
                if self.is_engaged() {
                    let hand_end = self.hand_for(&to);
                    let reach =
                        (hand_end.translation.vector - self.rest_hand.translation.vector).norm();
                    if reach > REACH_LIMIT_M {
                        let fresh = (self.hand.translation.vector
                            - self.rest_hand.translation.vector)
                            .norm()
                            < 0.12;
                        if fresh {
                            // Too long a reach even from rest: do it in two strokes.
                            let mid = interpolate(&self.target, &to, 0.5);
                            self.acts.push_front(Act::Move {
                                to,
                                duration_s: duration_s / 2.0,
                            });
                            self.acts.push_front(Act::Move {
                                to: mid,
                                duration_s: duration_s / 2.0,
                            });
                        } else {
                            self.acts.push_front(Act::Move { to, duration_s });
                            for a in self.reclutch().into_iter().rev() {
                                self.acts.push_front(a);
                            }
                        }
                        return;
                    }
                }
                self.start(Act::Move { to, duration_s });
            }
            // Already satisfied (or not watching a teleop): no time passes.
            Act::AwaitTeleop if self.teleop.is_none_or(|v| v != TeleopView::Absent) => {}
            Act::ConfirmCalibration if self.teleop_calibrated() => {}
            other => self.start(other),
        }
    }

    fn start(&mut self, act: Act) {
        if let Act::Menu { .. } = act {
            self.menu = true;
        }
        self.running = Some(Running {
            act,
            elapsed_s: 0.0,
            from_target: self.target,
            from_hand: self.hand,
        });
    }

    /// Applies a running act at its elapsed time; true when it is over.
    fn advance(&mut self, run: &Running) -> bool {
        match &run.act {
            Act::Move { to, duration_s } => {
                let s = min_jerk(run.elapsed_s / duration_s);
                self.target = interpolate(&run.from_target, to, s);
                self.hand = self.hand_for(&self.target);
                run.elapsed_s >= *duration_s
            }
            Act::Hand { to, duration_s } => {
                let s = min_jerk(run.elapsed_s / duration_s);
                self.hand = interpolate(&run.from_hand, to, s);
                run.elapsed_s >= *duration_s
            }
            Act::Wait { duration_s } | Act::Menu { duration_s } => run.elapsed_s >= *duration_s,
            Act::AwaitTeleop => self.teleop.is_none_or(|v| v != TeleopView::Absent),
            Act::ConfirmCalibration => {
                self.teleop_calibrated() || run.elapsed_s >= CONFIRM_CALIBRATION_S
            }
            Act::Trigger { close } => {
                // A finger squeezes or lets go over ~0.15 s.
                let s = (run.elapsed_s / 0.15).min(1.0);
                self.trigger = if *close { 0.95 * s } else { 0.95 * (1.0 - s) };
                s >= 1.0
            }
            _ => true,
        }
    }

    fn finish(&mut self, act: &Act) {
        match act {
            Act::Menu { .. } => self.menu = false,
            Act::ConfirmCalibration if !self.teleop_calibrated() => {
                let rest: Vec<Act> = self.acts.drain(..).collect();
                self.acts
                    .push_back(Act::Mark(OperatorEvent::CalibrationRetried));
                self.acts.push_back(Act::AwaitTeleop);
                self.calibration_gesture();
                self.acts.extend(rest);
            }
            _ => {}
        }
    }
}
