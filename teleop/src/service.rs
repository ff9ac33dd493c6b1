//! The teleop state machine (seed paper, Appendix "Teleoperation Interface"), without a bus or
//! a clock: the node feeds it controller samples and robot states with their receive times and
//! calls [`Teleop::tick`] at the robot's rate.
//!
//! - **Calibration.** Uncalibrated → grip press (start position recorded) → calibrating → menu
//!   press → calibrated (yaw from the horizontal displacement), or refused under 5 cm.
//! - **Clutch.** On each grip press edge the controller pose and the robot's *measured* TCP
//!   are latched; while the grip is held, target position = latched TCP + R·(p − p_latched),
//!   orientation = R·(R_vr·R_vr_latchedᵀ)·Rᵀ·R_tcp_latched, with R = base_from_tracking.
//!   Engaging starts at the measured TCP, so it never jumps; on release nothing is sent.
//! - **Gripper.** Trigger above 0.6 closes (+1), below 0.4 opens (−1), in between holds.
//! - **Menu.** After calibration a press (released within 2 s) toggles recording; holding it
//!   2 s discards the last episode.
//! - **Safety** ([`crate::safety`]): rejected samples, tracking jumps (freeze until the next
//!   clutch), stale input (disengage), no fresh robot state (refuse to engage), workspace and
//!   step limits on every command (a `Clamped` event starts each streak of clamped commands).

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Translation3};
use taco_proto::{
    CommandSource, EeCommand, RobotState, TeleopEvent, TeleopEventKind, TeleopState, TeleopStatus,
    VrControllerState,
};

use crate::calibration::Calibration;
use crate::safety::{SafetyConfig, SafetyConfigError, SafetyFilter};

/// Teleop settings.
#[derive(Debug, Clone, PartialEq)]
pub struct TeleopConfig {
    pub robot: String,
    pub safety: SafetyConfig,
    pub trigger_close: f64,
    pub trigger_open: f64,
    /// Holding the menu this long discards the last episode.
    pub menu_hold_ns: u64,
    /// A robot state older than this is not fresh enough to engage on.
    pub robot_state_max_age_ns: u64,
}

impl Default for TeleopConfig {
    fn default() -> Self {
        Self {
            robot: "r1".into(),
            safety: SafetyConfig::default(),
            trigger_close: 0.6,
            trigger_open: 0.4,
            menu_hold_ns: 2_000_000_000,
            robot_state_max_age_ns: 200_000_000,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Clutch {
    hand: Isometry3<f64>,
    tcp: Isometry3<f64>,
}

/// The teleop service's logic.
#[derive(Debug, Clone)]
pub struct Teleop {
    config: TeleopConfig,
    filter: SafetyFilter,
    state: TeleopState,
    calibration: Option<Calibration>,
    calibration_start: Option<[f64; 3]>,
    last_sample: Option<(VrControllerState, u64)>,
    /// Receive time of the newest sample with a tracked, valid pose: what staleness measures,
    /// so lost tracking under a held grip still disengages.
    last_accepted_ns: Option<u64>,
    last_hand: Option<Isometry3<f64>>,
    /// Tracking space placed in the base frame: the calibration's rotation, with the origin
    /// put where the latest clutch made the controller and the measured TCP coincide (the
    /// calibration has no origin of its own). For showing the controller, never for control.
    base_from_tracking: Option<Isometry3<f64>>,
    /// Whether the last command was clamped: `Clamped` events mark the start of a streak.
    clamping: bool,
    robot: Option<(Isometry3<f64>, u64)>,
    clutch: Option<Clutch>,
    frozen: bool,
    target: Option<Isometry3<f64>>,
    last_sent: Option<Isometry3<f64>>,
    gripper_action: i8,
    recording: bool,
    menu_down_since: Option<u64>,
    menu_consumed: bool,
    message: Option<String>,
    events: Vec<TeleopEvent>,
    event_seq: u64,
    status_seq: u64,
    cmd_seq: u64,
    changed: bool,
}

impl Teleop {
    /// A service, calibrated if `calibration` is given (e.g. loaded from disk), or why the
    /// safety settings cannot be used.
    pub fn new(
        config: TeleopConfig,
        calibration: Option<Calibration>,
    ) -> Result<Self, SafetyConfigError> {
        let state = if calibration.is_some() {
            TeleopState::Idle
        } else {
            TeleopState::Uncalibrated
        };
        Ok(Self {
            filter: SafetyFilter::new(config.safety.clone())?,
            config,
            state,
            calibration,
            calibration_start: None,
            last_sample: None,
            last_accepted_ns: None,
            last_hand: None,
            base_from_tracking: None,
            clamping: false,
            robot: None,
            clutch: None,
            frozen: false,
            target: None,
            last_sent: None,
            gripper_action: -1,
            recording: false,
            menu_down_since: None,
            menu_consumed: false,
            message: None,
            events: Vec::new(),
            event_seq: 0,
            status_seq: 0,
            cmd_seq: 0,
            changed: true,
        })
    }

    pub fn state(&self) -> TeleopState {
        self.state
    }

    /// The controller in the robot base frame, for viewers: `None` before the first clutch
    /// after a calibration, or while the controller is not tracked. Between clutches it keeps
    /// the latest clutch's placement, so it drifts from the TCP only as the hand moves
    /// disengaged.
    pub fn base_from_controller(&self) -> Option<Isometry3<f64>> {
        let tracked = self
            .last_sample
            .as_ref()
            .is_some_and(|(s, _)| s.tracking_valid);
        match (self.base_from_tracking, self.last_hand) {
            (Some(base_from_tracking), Some(hand)) if tracked => Some(base_from_tracking * hand),
            _ => None,
        }
    }

    pub fn calibration(&self) -> Option<&Calibration> {
        self.calibration.as_ref()
    }

    pub fn recording(&self) -> bool {
        self.recording
    }

    pub fn filter(&self) -> &SafetyFilter {
        &self.filter
    }

    fn event(&mut self, kind: TeleopEventKind, now_ns: u64, detail: &[(&str, String)]) {
        self.event_seq += 1;
        self.changed = true;
        self.events.push(TeleopEvent {
            stamp_ns: now_ns,
            seq: self.event_seq,
            kind,
            origin: "teleop".into(),
            detail: detail
                .iter()
                .map(|(k, v)| ((*k).to_owned(), v.clone()))
                .collect::<BTreeMap<_, _>>(),
        });
    }

    /// A record event another sender put on the bus (the dashboard's Start / Stop buttons):
    /// recording follows it, so that the status tells the truth and the menu's next press
    /// toggles from there. Teleop's own events are ignored.
    pub fn on_record_event(&mut self, event: &TeleopEvent) {
        if event.origin == "teleop" {
            return;
        }
        let recording = match event.kind {
            TeleopEventKind::RecordStart => true,
            TeleopEventKind::RecordStop => false,
            _ => return,
        };
        if recording != self.recording {
            self.recording = recording;
            self.changed = true;
        }
    }

    /// Events since the last call, in order.
    pub fn take_events(&mut self) -> Vec<TeleopEvent> {
        std::mem::take(&mut self.events)
    }

    /// A measured robot state, received at `now_ns`.
    pub fn on_robot_state(&mut self, state: &RobotState, now_ns: u64) {
        if let Ok(tcp) = self.filter.check_pose(&state.base_from_tcp) {
            self.robot = Some((tcp, now_ns));
        }
    }

    fn set_state(&mut self, state: TeleopState) {
        if self.state != state {
            self.state = state;
            self.changed = true;
        }
    }

    /// A controller sample, received at `now_ns`.
    pub fn on_controller(&mut self, sample: &VrControllerState, now_ns: u64) {
        let previous = self
            .last_sample
            .replace((sample.clone(), now_ns))
            .map(|(s, _)| s);
        // The first sample has no edges: a grip already held at start does not engage.
        let (grip_was, menu_was) = previous
            .as_ref()
            .map_or((sample.grip, sample.menu), |p| (p.grip, p.menu));
        let hand = if sample.tracking_valid {
            self.filter
                .check_pose(&sample.tracking_from_controller)
                .ok()
        } else {
            None
        };
        if hand.is_some() {
            self.last_accepted_ns = Some(now_ns);
        }

        // Trigger with hysteresis.
        if sample.trigger >= self.config.trigger_close {
            self.gripper_action = 1;
        } else if sample.trigger <= self.config.trigger_open {
            self.gripper_action = -1;
        }

        // Menu: press edge, hold, release edge.
        if sample.menu && !menu_was {
            self.menu_down_since = Some(now_ns);
            self.menu_consumed = false;
            if self.state == TeleopState::Calibrating {
                self.menu_consumed = true;
                self.finish_calibration(hand.as_ref(), now_ns);
            }
        }
        if sample.menu
            && !self.menu_consumed
            && self
                .menu_down_since
                .is_some_and(|t| now_ns.saturating_sub(t) >= self.config.menu_hold_ns)
        {
            self.menu_consumed = true;
            if self.calibration.is_some() {
                self.event(TeleopEventKind::DiscardLast, now_ns, &[]);
            }
        }
        if !sample.menu && menu_was {
            if !self.menu_consumed && self.calibration.is_some() {
                self.recording = !self.recording;
                let kind = if self.recording {
                    TeleopEventKind::RecordStart
                } else {
                    TeleopEventKind::RecordStop
                };
                // The whole calibration rides on the event, so that every episode's recording
                // holds the frame its commands were made in.
                let detail = self.calibration.as_ref().map(|c| {
                    [
                        ("calibration_id", c.id.clone()),
                        ("yaw_rad", format!("{}", c.yaw_rad)),
                        (
                            "base_from_tracking_xyzw",
                            format!("{:?}", c.base_from_tracking_xyzw),
                        ),
                    ]
                });
                self.event(kind, now_ns, detail.as_ref().map_or(&[], |d| d.as_slice()));
            }
            self.menu_down_since = None;
            self.menu_consumed = false;
        }

        // Grip: press and release edges.
        if sample.grip && !grip_was {
            match self.state {
                TeleopState::Uncalibrated => match hand {
                    Some(h) => {
                        let t = h.translation.vector;
                        self.calibration_start = Some([t.x, t.y, t.z]);
                        self.message = Some(
                            "calibrating: move the controller along the robot's +x, then press menu"
                                .into(),
                        );
                        self.set_state(TeleopState::Calibrating);
                    }
                    None => self.message = Some("calibration needs a tracked controller".into()),
                },
                TeleopState::Idle => self.engage(hand, now_ns),
                TeleopState::Calibrating | TeleopState::Engaged => {}
            }
        }
        if !sample.grip && grip_was && self.state == TeleopState::Engaged {
            self.release(now_ns, "grip released");
        }

        // While engaged: follow the controller, unless frozen.
        if self.state == TeleopState::Engaged
            && let (Some(h), Some(c), Some(r)) = (
                hand,
                self.clutch,
                self.calibration
                    .as_ref()
                    .map(Calibration::base_from_tracking),
            )
        {
            let jumped = self.last_hand.is_some_and(|prev| {
                self.filter
                    .is_jump(&prev.translation.vector, &h.translation.vector)
            });
            if jumped && !self.frozen {
                self.frozen = true;
                self.event(
                    TeleopEventKind::Frozen,
                    now_ns,
                    &[("reason", "tracking jump".into())],
                );
                self.message = Some("tracking jump: target frozen until the next clutch".into());
            }
            if !self.frozen {
                let p = c.tcp.translation.vector
                    + r * (h.translation.vector - c.hand.translation.vector);
                let q = r * (h.rotation * c.hand.rotation.inverse()) * r.inverse() * c.tcp.rotation;
                self.target = Some(Isometry3::from_parts(Translation3::from(p), q));
            }
        }
        if hand.is_some() {
            self.last_hand = hand;
        }
    }

    fn finish_calibration(&mut self, hand: Option<&Isometry3<f64>>, now_ns: u64) {
        let (Some(start), Some(h)) = (self.calibration_start.take(), hand) else {
            self.message = Some("calibration failed: no tracked controller pose".into());
            self.set_state(TeleopState::Uncalibrated);
            return;
        };
        let t = h.translation.vector;
        match Calibration::from_gesture(&self.config.robot, start, [t.x, t.y, t.z], now_ns) {
            Ok(cal) => {
                let id = cal.id.clone();
                self.base_from_tracking = None;
                let yaw = format!("{:.4}", cal.yaw_rad);
                self.calibration = Some(cal);
                self.message = Some(format!("calibrated ({id})"));
                self.set_state(TeleopState::Idle);
                self.event(
                    TeleopEventKind::Calibrated,
                    now_ns,
                    &[("calibration_id", id), ("yaw_rad", yaw)],
                );
            }
            Err(e) => {
                self.message = Some(e.to_string());
                self.set_state(TeleopState::Uncalibrated);
            }
        }
    }

    fn engage(&mut self, hand: Option<Isometry3<f64>>, now_ns: u64) {
        let fresh = self
            .robot
            .filter(|(_, t)| now_ns.saturating_sub(*t) <= self.config.robot_state_max_age_ns);
        match (hand, fresh) {
            (Some(h), Some((tcp, _))) => {
                self.clutch = Some(Clutch { hand: h, tcp });
                if let Some(r) = self
                    .calibration
                    .as_ref()
                    .map(Calibration::base_from_tracking)
                {
                    let origin = tcp.translation.vector - r * h.translation.vector;
                    self.base_from_tracking =
                        Some(Isometry3::from_parts(Translation3::from(origin), r));
                }
                // Jumps are measured from the engaging sample, not from before the clutch.
                self.last_hand = Some(h);
                self.target = Some(tcp);
                self.last_sent = Some(tcp);
                self.frozen = false;
                self.message = None;
                self.set_state(TeleopState::Engaged);
                self.event(TeleopEventKind::Engaged, now_ns, &[]);
            }
            (None, _) => self.message = Some("cannot engage: the controller is not tracked".into()),
            (_, None) => {
                self.filter.count_refused_engage();
                self.message = Some("cannot engage: no fresh robot/state".into());
                self.changed = true;
            }
        }
    }

    fn release(&mut self, now_ns: u64, reason: &str) {
        self.clutch = None;
        self.target = None;
        self.frozen = false;
        self.set_state(TeleopState::Idle);
        self.event(
            TeleopEventKind::Released,
            now_ns,
            &[("reason", reason.into())],
        );
    }

    /// Called at the robot's rate: the command to send, if engaged.
    pub fn tick(&mut self, now_ns: u64) -> Option<EeCommand> {
        if self.state != TeleopState::Engaged {
            return None;
        }
        let age_ms = self
            .last_accepted_ns
            .map_or(f64::INFINITY, |t| now_ns.saturating_sub(t) as f64 / 1e6);
        if self.filter.is_stale(age_ms) {
            self.message = Some(format!("controller input stale ({age_ms:.0} ms): released"));
            self.release(now_ns, "stale input");
            return None;
        }
        let target = self.target?;
        let previous = self.last_sent.unwrap_or(target);
        let (limited, how) = self.filter.limit(&previous, &target);
        let clamped = how.workspace || how.step;
        if clamped && !self.clamping {
            let mut which = Vec::new();
            if how.workspace {
                which.push("workspace");
            }
            if how.step {
                which.push("step");
            }
            self.event(
                TeleopEventKind::Clamped,
                now_ns,
                &[("limit", which.join(","))],
            );
        }
        self.clamping = clamped;
        self.last_sent = Some(limited);
        self.cmd_seq += 1;
        Some(EeCommand {
            stamp_ns: now_ns,
            seq: self.cmd_seq,
            base_from_tcp: taco_proto::na::pose(&limited),
            gripper_action: self.gripper_action,
            source: CommandSource::Teleop,
        })
    }

    /// Whether the status changed since the last [`Teleop::status`].
    pub fn status_changed(&self) -> bool {
        self.changed
    }

    /// The status to publish now.
    pub fn status(&mut self, now_ns: u64) -> TeleopStatus {
        self.changed = false;
        self.status_seq += 1;
        TeleopStatus {
            stamp_ns: now_ns,
            seq: self.status_seq,
            state: self.state,
            calibration_id: self.calibration.as_ref().map(|c| c.id.clone()),
            recording: self.recording,
            counters: self.filter.counters().clone(),
            input_age_ms: self
                .last_sample
                .as_ref()
                .map(|(_, t)| now_ns.saturating_sub(*t) as f64 / 1e6),
            message: self.message.clone(),
        }
    }
}
