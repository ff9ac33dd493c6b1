//! The check's sequence on the bus: what it sends, what it records, how each phase is judged.

use std::time::{Duration, Instant};

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use taco_bus::{Bus, BusError, Delivery, Publisher, RawPublisher, Subscriber};
use taco_proto::na::{isometry, pose as to_pose};
use taco_proto::{
    CommandSource, EeCommand, Pose, RobotCommandCounters, RobotMode, RobotState, RobotStatus,
    WireMessage as _, now_ns,
};

use super::analysis::{rate_figures, step_figures};
use super::samples::{Sample, max_distance_mm, pos, rotation_step, settle_time, translation_step};
use super::{
    BadCommandResult, CheckArgs, CheckReport, GripperFigures, Rule, StepResult, at_least, at_most,
    holds,
};

/// Why the check could not run (a failed rule is not an error: it is in the report).
#[derive(Debug, thiserror::Error)]
pub enum CheckError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("invalid flags: {0}")]
    Flags(String),
    #[error("no robot/state from robot {robot} within {timeout_s} s: is its robot node running?")]
    NoState { robot: String, timeout_s: f64 },
    #[error("cannot encode a check command: {0}")]
    Encode(#[source] taco_proto::EncodeError),
    /// A valid command's JSON did not parse back for tampering.
    #[error("cannot encode a check command: {0}")]
    Tamper(#[source] serde_json::Error),
}

/// A bad command: its name, its payload, and the counters that must count it.
type BadCase = (&'static str, Vec<u8>, fn(&RobotCommandCounters) -> u64);

/// How far inside the workspace the check's home lies, m.
const HOME_MARGIN_M: f64 = 0.03;

/// The most `--loop-nominal-hz` stretches a time limit.
pub const MAX_TIME_STRETCH: f64 = 4.0;

/// The check's end of the bus and what it has seen.
struct Probe {
    states: Subscriber<RobotState>,
    status: Subscriber<RobotStatus>,
    cmd: Publisher<EeCommand>,
    raw_cmd: RawPublisher,
    period: Duration,
    seq: u64,
    arrivals_ns: Vec<u64>,
    latest: Option<RobotState>,
    last_status: Option<RobotStatus>,
    statuses: u64,
    modes: Vec<RobotMode>,
    /// `--loop-nominal-hz`: judge time in the robot's own (see [`CheckArgs::loop_nominal_hz`]).
    loop_nominal_hz: Option<f64>,
    /// Nominal over achieved loop rate, from each status since the current hold began.
    stretches: Vec<f64>,
}

impl Probe {
    /// Takes what arrived; states go to `into` stamped relative to `t0`.
    fn drain(&mut self, t0: Instant, into: &mut Vec<Sample>) {
        while let Some(r) = self.states.try_recv() {
            self.arrivals_ns.push(r.raw.received_ns);
            into.push((t0.elapsed().as_secs_f64(), r.msg.clone()));
            self.latest = Some(r.msg);
        }
        while let Some(s) = self.status.try_recv() {
            self.statuses += 1;
            self.modes.push(s.msg.mode);
            if let (Some(nominal), Some(cl)) = (self.loop_nominal_hz, &s.msg.control_loop)
                && cl.rate_hz.is_finite()
                && cl.rate_hz > 0.0
            {
                self.stretches
                    .push((nominal / cl.rate_hz).clamp(1.0, MAX_TIME_STRETCH));
            }
            self.last_status = Some(s.msg);
        }
    }

    fn command(&mut self, target: &Pose, gripper_action: i8) -> EeCommand {
        self.seq += 1;
        EeCommand {
            stamp_ns: now_ns(),
            seq: self.seq,
            base_from_tcp: *target,
            gripper_action,
            source: CommandSource::Script,
        }
    }

    /// How much slower than real time the robot's clock ran during the current hold: the
    /// mean of the statuses' stretches (1 without `--loop-nominal-hz` or a loop rate).
    fn time_stretch(&self) -> f64 {
        if self.stretches.is_empty() {
            return 1.0;
        }
        self.stretches.iter().sum::<f64>() / self.stretches.len() as f64
    }

    /// Streams `target` at the robot's rate for `duration` (of the robot's time: longer on the
    /// wall's clock when its loop falls behind), recording the states.
    async fn hold(
        &mut self,
        target: &Pose,
        gripper_action: i8,
        duration: Duration,
    ) -> Result<Vec<Sample>, CheckError> {
        let t0 = Instant::now();
        let mut got = Vec::new();
        self.stretches.clear();
        while t0.elapsed() < duration.mul_f64(self.stretches.iter().copied().fold(1.0, f64::max)) {
            let cmd = self.command(target, gripper_action);
            self.cmd.put(&cmd).await?;
            tokio::time::sleep(self.period).await;
            self.drain(t0, &mut got);
        }
        Ok(got)
    }

    /// Sends nothing for `duration`, recording the states.
    async fn silent(&mut self, duration: Duration) -> Vec<Sample> {
        let t0 = Instant::now();
        let mut got = Vec::new();
        while t0.elapsed() < duration {
            tokio::time::sleep(self.period).await;
            self.drain(t0, &mut got);
        }
        got
    }

    /// Sends `payload` as a `robot/cmd` `count` times at the robot's rate, recording states.
    async fn send_raw(
        &mut self,
        payload: &[u8],
        count: u64,
        into: &mut Vec<Sample>,
    ) -> Result<(), CheckError> {
        let t0 = Instant::now();
        for _ in 0..count {
            self.raw_cmd.put(payload.to_vec()).await?;
            tokio::time::sleep(self.period).await;
            self.drain(t0, into);
        }
        Ok(())
    }

    /// The status counters after the node has had time to publish them (10 Hz).
    async fn counters(&mut self) -> Option<RobotCommandCounters> {
        let mut sink = Vec::new();
        tokio::time::sleep(Duration::from_millis(300)).await;
        self.drain(Instant::now(), &mut sink);
        self.last_status.as_ref().map(|s| s.counters.clone())
    }
}

/// A `robot/cmd` payload with `field` set to a raw JSON `value` no encoder would write.
fn tampered(cmd: &EeCommand, field: &str, value: &str) -> Result<Vec<u8>, CheckError> {
    let mut json: serde_json::Value =
        serde_json::from_slice(&cmd.encode().map_err(CheckError::Encode)?)
            .map_err(CheckError::Tamper)?;
    let marker = "__taco_check__";
    match field {
        "pos_m[0]" => json["base_from_tcp"]["pos_m"][0] = marker.into(),
        other => json[other] = marker.into(),
    }
    let text = json.to_string().replace(&format!("\"{marker}\""), value);
    Ok(text.into_bytes())
}

/// Runs the conformance check against the robot node of `bus`'s robot.
pub async fn run_check(bus: &Bus, args: &CheckArgs) -> Result<CheckReport, CheckError> {
    args.validate()?;
    let started = Instant::now();
    let keys = bus.keys().clone();
    let mut p = Probe {
        states: bus
            .subscriber::<RobotState>(&keys.robot_state(), Delivery::Queue(8192))
            .await?,
        status: bus
            .subscriber::<RobotStatus>(&keys.robot_status(), Delivery::Queue(1024))
            .await?,
        cmd: bus.publisher::<EeCommand>(&keys.robot_cmd()).await?,
        raw_cmd: bus
            .raw_publisher(&keys.robot_cmd(), EeCommand::ENCODING, EeCommand::QOS)
            .await?,
        period: Duration::from_secs_f64(1.0 / args.rate_hz),
        seq: 0,
        arrivals_ns: Vec::new(),
        latest: None,
        last_status: None,
        statuses: 0,
        modes: Vec::new(),
        loop_nominal_hz: args.loop_nominal_hz,
        stretches: Vec::new(),
    };
    let deadline = Instant::now() + Duration::from_secs_f64(args.timeout_s);
    let mut sink = Vec::new();
    while p.latest.is_none() {
        if Instant::now() > deadline {
            return Err(CheckError::NoState {
                robot: keys.robot().to_owned(),
                timeout_s: args.timeout_s,
            });
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
        p.drain(Instant::now(), &mut sink);
    }
    let mut rules: Vec<Rule> = Vec::new();
    let settle = Duration::from_secs_f64(args.settle_s);
    let back = Duration::from_secs_f64(args.settle_s * 0.75);

    // The state stream, with the robot left alone.
    p.arrivals_ns.clear();
    p.silent(Duration::from_secs(3)).await;
    let state = rate_figures(&p.arrivals_ns);
    rules.push(at_least(
        "state rate",
        Some(state.rate_hz),
        0.9 * args.rate_hz,
        "Hz",
    ));
    rules.push(at_most(
        "state rate",
        Some(state.rate_hz),
        1.1 * args.rate_hz,
        "Hz",
    ));
    let period_ms = 1e3 / args.rate_hz;
    rules.push(at_most(
        "state interval p99",
        Some(state.interval_p99_ms),
        2.5 * period_ms,
        "ms",
    ));

    let start = p.latest.clone().ok_or(CheckError::NoState {
        robot: keys.robot().to_owned(),
        timeout_s: args.timeout_s,
    })?;
    let workspace = p
        .last_status
        .as_ref()
        .map(|s| (s.workspace_min_m, s.workspace_max_m));
    rules.push(at_least(
        "robot/status messages",
        Some(p.statuses as f64),
        1.0,
        "",
    ));
    // The check's home: where the robot is, moved inside the workspace by a margin if it is
    // not (a Franka's ready pose is above the play table's box), so that every target of the
    // check is one the guard lets through unclamped.
    let mut home_pose = start.base_from_tcp;
    if let Some((lo, hi)) = workspace {
        for i in 0..3 {
            let margin = HOME_MARGIN_M.min((hi[i] - lo[i]) / 2.0);
            home_pose.pos_m[i] = home_pose.pos_m[i].clamp(lo[i] + margin, hi[i] - margin);
        }
    }
    let home = isometry(&home_pose);
    // Settle on home as a command, so that later holds start from rest.
    p.hold(&home_pose, -1, settle + back).await?;

    let mut steps = Vec::new();
    for (i, axis) in ["x", "y", "z"].iter().enumerate() {
        let mut target = home;
        let mut sign = 1.0;
        if let Some((lo, hi)) = workspace
            && home.translation.vector[i] + args.step_m > hi[i]
            && home.translation.vector[i] - args.step_m >= lo[i]
        {
            sign = -1.0;
        }
        target.translation.vector[i] += sign * args.step_m;
        let samples = p.hold(&to_pose(&target), -1, settle).await?;
        let name = format!(
            "{}{axis} {:.0} mm",
            if sign > 0.0 { "+" } else { "-" },
            args.step_m * 1e3
        );
        let stretch = p.time_stretch();
        steps.push(judge_step(
            &mut rules,
            name,
            translation_step(&samples, &home, &target).as_ref(),
            "mm",
            stretch,
            args,
        ));
        p.hold(&home_pose, -1, back).await?;
    }
    for axis in [Vector3::x_axis(), Vector3::y_axis(), Vector3::z_axis()] {
        let step_rad = args.step_deg.to_radians();
        let rotation = UnitQuaternion::from_axis_angle(&axis, step_rad);
        let target = Isometry3::from_parts(home.translation, rotation * home.rotation);
        let samples = p.hold(&to_pose(&target), -1, settle).await?;
        let label = ["x", "y", "z"][axis.iamax()];
        let stretch = p.time_stretch();
        steps.push(judge_step(
            &mut rules,
            format!("about {label} {:.0}°", args.step_deg),
            rotation_step(&samples, &home, &axis, step_rad, &target).as_ref(),
            "deg",
            stretch,
            args,
        ));
        p.hold(&home_pose, -1, back).await?;
    }

    let gripper = check_gripper(&mut p, &home_pose, settle, &mut rules).await?;
    let bad_commands =
        check_bad_commands(&mut p, &home_pose, workspace, settle, args, &mut rules).await?;

    // Silence: settled on home, then nothing for 500 ms.
    p.hold(&home_pose, -1, Duration::from_secs(1)).await?;
    let before = p
        .latest
        .as_ref()
        .map(pos)
        .unwrap_or(home.translation.vector);
    p.modes.clear();
    let quiet = p.silent(Duration::from_millis(500)).await;
    let silence_drift_mm = max_distance_mm(&quiet, &before);
    let silence_mode_holding = p.modes.contains(&RobotMode::Holding);
    rules.push(at_most(
        "silence drift",
        Some(silence_drift_mm),
        args.hold_mm,
        "mm",
    ));
    rules.push(holds("holding reported in silence", silence_mode_holding));

    // A command after the pause is followed as usual.
    let mut target = home;
    let sign = match workspace {
        Some((_, hi)) if home.translation.vector[0] + args.step_m > hi[0] => -1.0,
        _ => 1.0,
    };
    target.translation.vector[0] += sign * args.step_m;
    let samples = p.hold(&to_pose(&target), -1, settle).await?;
    let stretch = p.time_stretch();
    let after_pause = Some(judge_step(
        &mut rules,
        "after pause: x step".into(),
        translation_step(&samples, &home, &target).as_ref(),
        "mm",
        stretch,
        args,
    ));
    p.hold(&home_pose, -1, back).await?;

    Ok(CheckReport {
        passed: rules.iter().all(|r| r.passed),
        robot: keys.robot().to_owned(),
        driver: p.last_status.as_ref().map(|s| s.driver.clone()),
        duration_s: started.elapsed().as_secs_f64(),
        state,
        steps,
        gripper,
        bad_commands,
        silence_drift_mm,
        silence_mode_holding,
        after_pause,
        rules,
    })
}

fn judge_step(
    rules: &mut Vec<Rule>,
    name: String,
    measured: Option<&(Vec<(f64, f64)>, f64)>,
    unit: &'static str,
    time_stretch: f64,
    args: &CheckArgs,
) -> StepResult {
    let figures = measured.map(|(progress, err)| step_figures(progress, *err));
    let max_error = if unit == "mm" {
        args.max_error_mm
    } else {
        args.max_error_deg
    };
    rules.push(at_most(
        &format!("{name}: rise time"),
        figures.and_then(|f| f.rise_time_s),
        args.max_rise_s * time_stretch,
        "s",
    ));
    rules.push(at_most(
        &format!("{name}: overshoot"),
        figures.map(|f| f.overshoot),
        args.max_overshoot,
        "of the step",
    ));
    rules.push(at_most(
        &format!("{name}: final error"),
        figures.map(|f| f.final_error),
        max_error,
        unit,
    ));
    StepResult {
        name,
        figures: figures.unwrap_or_default(),
        unit,
        time_stretch,
    }
}

async fn check_gripper(
    p: &mut Probe,
    home: &Pose,
    settle: Duration,
    rules: &mut Vec<Rule>,
) -> Result<GripperFigures, CheckError> {
    let opened = p.hold(home, -1, settle).await?;
    let closed = p.hold(home, 1, settle).await?;
    let reopened = p.hold(home, -1, settle).await?;
    let width = |s: &[Sample]| s.last().map(|(_, st)| st.gripper_width_m);
    let followed = |s: &[Sample], a: i8| s.last().is_some_and(|(_, st)| st.gripper_action == a);
    let g = GripperFigures {
        open_width_m: width(&opened).unwrap_or(0.0),
        closed_width_m: width(&closed).unwrap_or(0.0),
        reopened_width_m: width(&reopened).unwrap_or(0.0),
        close_time_s: settle_time(&closed),
        open_time_s: settle_time(&reopened),
        action_followed: followed(&opened, -1) && followed(&closed, 1) && followed(&reopened, -1),
    };
    rules.push(at_least(
        "gripper closes by",
        Some((g.open_width_m - g.closed_width_m) * 1e3),
        10.0,
        "mm",
    ));
    rules.push(at_most(
        "gripper reopens within",
        Some((g.open_width_m - g.reopened_width_m).abs() * 1e3),
        5.0,
        "mm",
    ));
    rules.push(holds("gripper action reported", g.action_followed));
    Ok(g)
}

async fn check_bad_commands(
    p: &mut Probe,
    home: &Pose,
    workspace: Option<([f64; 3], [f64; 3])>,
    settle: Duration,
    args: &CheckArgs,
    rules: &mut Vec<Rule>,
) -> Result<Vec<BadCommandResult>, CheckError> {
    const SENT: u64 = 10;
    let from = Vector3::from(home.pos_m);
    let mut results = Vec::new();
    let valid = p.command(home, -1);
    let mut off_unit = valid.clone();
    off_unit.base_from_tcp.quat_xyzw = [1.0, 1.0, 0.0, 0.0];
    let cases: [BadCase; 3] = [
        ("NaN position", tampered(&valid, "pos_m[0]", "NaN")?, |c| {
            c.rejected_non_finite + c.malformed
        }),
        (
            "non-unit quaternion",
            off_unit.encode().map_err(CheckError::Encode)?,
            |c| c.rejected_quaternion + c.malformed,
        ),
        (
            "gripper action 0",
            tampered(&valid, "gripper_action", "0")?,
            |c| c.rejected_gripper + c.malformed,
        ),
    ];
    for (name, payload, count) in cases {
        p.hold(home, -1, Duration::from_millis(300)).await?;
        let before = p.counters().await;
        let mut samples = Vec::new();
        p.send_raw(&payload, SENT, &mut samples).await?;
        let after = p.counters().await;
        samples.extend(p.silent(Duration::from_millis(100)).await);
        let counted = match (&before, &after) {
            (Some(b), Some(a)) => count(a).saturating_sub(count(b)),
            _ => 0,
        };
        let moved_mm = max_distance_mm(&samples, &from);
        rules.push(at_least(
            &format!("{name}: counted"),
            Some(counted as f64),
            SENT as f64,
            "",
        ));
        rules.push(at_most(
            &format!("{name}: motion"),
            Some(moved_mm),
            args.hold_mm,
            "mm",
        ));
        results.push(BadCommandResult {
            name: name.into(),
            sent: SENT,
            counted,
            moved_mm,
        });
    }

    // Outside the workspace: clamped onto it, and the robot stops at the boundary.
    if let Some((lo, hi)) = workspace {
        let mut outside = *home;
        outside.pos_m[2] = hi[2] + 0.3;
        let before = p.counters().await;
        let samples = p.hold(&outside, -1, settle).await?;
        let after = p.counters().await;
        let past_mm = samples
            .iter()
            .map(|(_, s)| {
                let q = s.base_from_tcp.pos_m;
                (0..3)
                    .map(|i| (q[i] - hi[i]).max(lo[i] - q[i]).max(0.0))
                    .fold(0.0, f64::max)
                    * 1e3
            })
            .fold(0.0, f64::max);
        let counted = match (&before, &after) {
            (Some(b), Some(a)) => a.clamped_workspace.saturating_sub(b.clamped_workspace),
            _ => 0,
        };
        rules.push(at_least(
            "outside workspace: clamped",
            Some(counted as f64),
            1.0,
            "",
        ));
        rules.push(at_most(
            "outside workspace: past the boundary",
            Some(past_mm),
            5.0,
            "mm",
        ));
        results.push(BadCommandResult {
            name: "target outside the workspace".into(),
            sent: samples.len() as u64,
            counted,
            moved_mm: past_mm,
        });
        p.hold(home, -1, settle).await?;
    } else {
        rules.push(at_least("outside workspace: clamped", None, 1.0, ""));
    }
    Ok(results)
}
