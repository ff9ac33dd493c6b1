//! The one robot node runner: everything a robot node does on the bus, the same for every
//! driver.
//!
//! Each tick (30 Hz by default) it takes the `robot/cmd` samples that arrived, passes each
//! through the [`CommandGuard`] (refused / clamped / counted), hands the newest accepted one
//! to the driver, applies the staleness rule (no command for `stale_after_ms` → the driver
//! holds its last target and the mode says `holding`), steps the driver and publishes its
//! `robot/state` and extra outputs, and publishes `robot/status` at 10 Hz and on every mode
//! change. A liveliness token `taco/alive/robot/<robot>` lives as long as the node. Beside
//! each state it publishes the measured pose as `tf/tcp`, and beside each accepted command the
//! pose handed to the driver (after the guard's clamping) as `tf/target`, both as
//! `foxglove.FrameTransform` for viewers ([`taco_proto::frames`]); the runner, not the
//! drivers, does it so that every robot, simulated or real, has them.
//!
//! Bad input never stops the node: undecodable payloads are counted by the subscription and
//! reported as `malformed`; a message a driver produced that does not encode (a NaN) is
//! logged and dropped; a driver fault is reported in the status, and no state is published
//! as fresh until the driver has one again.

use std::collections::HashMap;
use std::future::Future;
use std::time::{Duration, Instant};

use taco_bus::{Bus, BusError, Delivery, RawPublisher, RawSubscriber};
use taco_proto::{
    EeCommand, FrameTransform, RobotCommandCounters, RobotMode, RobotState, RobotStatus,
    decode_any, frames, now_ns,
};

use crate::driver::{DriverHealth, Output, RobotDriver};
use crate::guard::{CommandGuard, GuardConfig};
use crate::workspace::EmptyWorkspace;

/// Settings of the runner.
#[derive(Debug, Clone, PartialEq)]
pub struct RunnerConfig {
    /// Robot tick and `robot/state` rate, Hz.
    pub rate_hz: f64,
    /// No accepted command for this long → hold the last target.
    pub stale_after_ms: f64,
    pub guard: GuardConfig,
    /// Stop after this many seconds (default: until shutdown).
    pub duration_s: Option<f64>,
}

impl Default for RunnerConfig {
    fn default() -> Self {
        Self {
            rate_hz: 30.0,
            stale_after_ms: 200.0,
            guard: GuardConfig::default(),
            duration_s: None,
        }
    }
}

/// Why the runner stopped with an error (the bus, or settings it cannot use).
#[derive(Debug, thiserror::Error)]
pub enum RunnerError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Workspace(#[from] EmptyWorkspace),
    #[error(transparent)]
    Key(#[from] taco_proto::KeyError),
    #[error("invalid runner settings: {0}")]
    Settings(String),
    #[error("invalid runner settings: {0}")]
    Flag(#[from] taco_bus::node::FlagError),
}

/// What the node did, for its exit log and for tests.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunReport {
    pub ticks: u64,
    pub states_published: u64,
    pub counters: RobotCommandCounters,
    /// Robot ticks that started more than one period late (the machine could not keep up).
    pub late_ticks: u64,
    /// Transitions into the fault mode.
    pub faults: u64,
    pub last_error: Option<String>,
}

const STATUS_PERIOD: Duration = Duration::from_millis(100);

/// Runs `driver` as the robot node of `bus`'s robot until `shutdown` resolves or
/// `config.duration_s` passes.
pub async fn run<D: RobotDriver + ?Sized>(
    bus: &Bus,
    driver: &mut D,
    config: &RunnerConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<RunReport, RunnerError> {
    taco_bus::node::check_rate_hz(config.rate_hz)?;
    taco_bus::node::check_duration_s(config.duration_s)?;
    if !(config.stale_after_ms.is_finite() && config.stale_after_ms > 0.0) {
        return Err(RunnerError::Settings(format!(
            "stale_after_ms {} must be a positive number",
            config.stale_after_ms
        )));
    }
    let mut guard = CommandGuard::new(config.guard.clone())?;
    let keys = bus.keys().clone();
    let mut commands = bus
        .subscriber::<EeCommand>(&keys.robot_cmd(), Delivery::Queue(256))
        .await?;
    let state_pub = bus.publisher::<RobotState>(&keys.robot_state()).await?;
    let status_pub = bus.publisher::<RobotStatus>(&keys.robot_status()).await?;
    let tcp_pub = bus
        .publisher::<FrameTransform>(&keys.transform(frames::TCP_FRAME)?)
        .await?;
    let target_pub = bus
        .publisher::<FrameTransform>(&keys.transform(frames::TARGET_FRAME)?)
        .await?;
    let mut inputs: Vec<RawSubscriber> = Vec::new();
    for key in driver.inputs(&keys) {
        inputs.push(bus.raw_subscriber(&key, Delivery::Queue(64)).await?);
    }
    let mut outputs = OutputPublishers::default();
    let _alive = bus.alive("robot", keys.robot()).await?;

    let tick_ns = (1e9 / config.rate_hz).round() as u64;
    let substeps = u64::from(driver.substeps().max(1));
    let period = Duration::from_nanos(tick_ns / substeps);
    let mut interval = tokio::time::interval(period);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let stale_ns = (config.stale_after_ms * 1e6) as u64;
    tracing::info!(
        robot = keys.robot(),
        driver = driver.name(),
        rate_hz = config.rate_hz,
        stale_after_ms = config.stale_after_ms,
        "robot node running"
    );

    let mut report = RunReport::default();
    let mut out = Vec::new();
    let mut substep: u64 = 0;
    let mut expected = Instant::now();
    let mut late = false;
    let mut mode = RobotMode::Connecting;
    let mut command_mode = RobotMode::Idle;
    let mut last_command_ns: Option<u64> = None;
    let mut status = StatusState::new(driver.name());
    let mut last_reject_log: Option<Instant> = None;
    let stop = taco_bus::node::until(shutdown, config.duration_s);
    tokio::pin!(stop);
    loop {
        tokio::select! {
            () = &mut stop => break,
            at = interval.tick() => {
                // Skipped grid points mean the loop fell behind; counted once per robot tick.
                late |= at.into_std() > expected + period;
                expected = at.into_std() + period;
            }
        }
        for sub in &mut inputs {
            while let Some(raw) = sub.try_recv() {
                match decode_any(&raw.encoding, &raw.payload.to_bytes()) {
                    Ok(msg) => driver.input(&raw.key, msg),
                    Err(e) => tracing::debug!(key = %raw.key, error = %e, "undecodable input"),
                }
            }
        }
        substep += 1;
        if !substep.is_multiple_of(substeps) {
            out.clear();
            driver.substep(now_ns(), &mut out);
            outputs.publish(bus, &mut out).await?;
            continue;
        }
        if std::mem::take(&mut late) {
            report.late_ticks += 1;
        }

        let mut newest = None;
        while let Some(received) = commands.try_recv() {
            match guard.check(&received.msg) {
                Ok(g) => newest = Some(g),
                Err(e) => {
                    if last_reject_log.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
                        last_reject_log = Some(Instant::now());
                        tracing::warn!(seq = received.msg.seq, error = %e, "rejected robot/cmd");
                    }
                }
            }
        }
        guard.set_malformed(commands.stats().malformed);
        let now = now_ns();
        if let Some(g) = newest {
            let resumed = command_mode != RobotMode::Following;
            driver.command(&g, resumed);
            // Stamped when the driver got it, on the robot's clock like its states.
            let target = frames::frame_transform(
                frames::BASE_FRAME,
                frames::TARGET_FRAME,
                now,
                &g.base_from_tcp,
            );
            put_transform(&target_pub, &target).await?;
            last_command_ns = Some(now);
            command_mode = RobotMode::Following;
        } else if command_mode == RobotMode::Following
            && last_command_ns.is_some_and(|t| now.saturating_sub(t) > stale_ns)
        {
            command_mode = RobotMode::Holding;
            guard.count_stale_hold();
            driver.hold();
        }

        out.clear();
        let stepped = driver.step(now, tick_ns, &mut out);
        let health = driver.health();
        let fault = match &stepped {
            Err(e) => Some(e.0.clone()),
            Ok(_) => health.fault.clone(),
        };
        let new_mode = match (&fault, health.connecting) {
            (Some(_), _) => RobotMode::Fault,
            (None, true) => RobotMode::Connecting,
            (None, false) => command_mode,
        };
        if let Ok(Some(state)) = &stepped {
            match state_pub.put(state).await {
                Ok(()) => {
                    report.states_published += 1;
                    status.states_in_window += 1;
                }
                Err(BusError::Encode(e)) => {
                    tracing::warn!(error = %e, "driver state does not encode; not published");
                }
                Err(e) => return Err(e.into()),
            }
            put_transform(&tcp_pub, &state.tcp_transform()).await?;
        }
        outputs.publish(bus, &mut out).await?;
        report.ticks += 1;

        if new_mode != mode {
            if new_mode == RobotMode::Fault {
                report.faults += 1;
                tracing::error!(
                    driver = driver.name(),
                    reason = fault.as_deref().unwrap_or(""),
                    "robot fault"
                );
            } else {
                tracing::info!(driver = driver.name(), from = ?mode, to = ?new_mode, "robot mode");
            }
        }
        if let Some(f) = &fault {
            status.last_error = Some(f.clone());
        } else if health.last_error.is_some() {
            status.last_error = health.last_error.clone();
        }
        let changed = new_mode != mode;
        mode = new_mode;
        if changed || status.due() {
            let msg = status.message(mode, &guard, &health, last_command_ns, report.late_ticks);
            if let Err(e) = status_pub.put(&msg).await {
                tracing::warn!(error = %e, "robot/status not published");
            }
        }
    }
    report.counters = guard.counters().clone();
    report.last_error = status.last_error.clone();
    tracing::info!(
        driver = driver.name(),
        ticks = report.ticks,
        accepted = report.counters.accepted,
        rejected = report.counters.rejected(),
        clamped = report.counters.clamped_workspace,
        malformed = report.counters.malformed,
        stale_holds = report.counters.stale_holds,
        late_ticks = report.late_ticks,
        faults = report.faults,
        "robot node stopped"
    );
    Ok(report)
}

/// Publishes a pose for viewers; one that does not encode (a pose the driver or guard let
/// through with a zero quaternion) is logged and skipped, like a state that does not encode.
async fn put_transform(
    publisher: &taco_bus::Publisher<FrameTransform>,
    transform: &FrameTransform,
) -> Result<(), BusError> {
    match publisher.put(transform).await {
        Err(BusError::Encode(e)) => {
            tracing::debug!(child = %transform.child_frame_id, error = %e, "transform not published");
            Ok(())
        }
        other => other,
    }
}

/// Publishers for a driver's extra outputs, declared on first use of each key.
#[derive(Default)]
struct OutputPublishers {
    by_key: HashMap<String, RawPublisher>,
}

impl OutputPublishers {
    async fn publish(&mut self, bus: &Bus, out: &mut Vec<Output>) -> Result<(), BusError> {
        for o in out.drain(..) {
            let bytes = match o.message.encode() {
                Ok(b) => b,
                Err(e) => {
                    tracing::warn!(key = %o.key, error = %e, "driver output does not encode; dropped");
                    continue;
                }
            };
            if !self.by_key.contains_key(&o.key) {
                let p = bus
                    .raw_publisher(&o.key, o.message.encoding(), o.message.qos())
                    .await?;
                self.by_key.insert(o.key.clone(), p);
            }
            if let Some(p) = self.by_key.get(&o.key) {
                p.put(bytes).await?;
            }
        }
        Ok(())
    }
}

/// The status message's running figures.
struct StatusState {
    driver: String,
    seq: u64,
    last_sent: Option<Instant>,
    window_start: Instant,
    states_in_window: u64,
    state_rate_hz: f64,
    last_error: Option<String>,
}

impl StatusState {
    fn new(driver: &str) -> Self {
        Self {
            driver: driver.to_owned(),
            seq: 0,
            last_sent: None,
            window_start: Instant::now(),
            states_in_window: 0,
            state_rate_hz: 0.0,
            last_error: None,
        }
    }

    fn due(&self) -> bool {
        self.last_sent.is_none_or(|t| t.elapsed() >= STATUS_PERIOD)
    }

    fn message(
        &mut self,
        mode: RobotMode,
        guard: &CommandGuard,
        health: &DriverHealth,
        last_command_ns: Option<u64>,
        late_ticks: u64,
    ) -> RobotStatus {
        let window_s = self.window_start.elapsed().as_secs_f64();
        if window_s >= 0.5 {
            self.state_rate_hz = self.states_in_window as f64 / window_s;
            self.states_in_window = 0;
            self.window_start = Instant::now();
        }
        self.last_sent = Some(Instant::now());
        self.seq += 1;
        let (workspace_min_m, workspace_max_m) = guard.workspace().bounding_box();
        let now = now_ns();
        RobotStatus {
            stamp_ns: now,
            seq: self.seq,
            driver: self.driver.clone(),
            mode,
            last_error: self.last_error.clone(),
            counters: guard.counters().clone(),
            workspace_min_m,
            workspace_max_m,
            state_rate_hz: self.state_rate_hz,
            late_ticks,
            command_age_ms: last_command_ns.map(|t| now.saturating_sub(t) as f64 * 1e-6),
            control_loop: health.control_loop.clone(),
        }
    }
}
