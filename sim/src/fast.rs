//! The fast in-process mode: simulator and scripted operator on a simulated clock, as fast as
//! the CPU allows (one tick of physics and both cameras takes about 1.5 ms, so 20× real time),
//! producing the very messages the live node publishes — the same keys, encodings and bytes.
//!
//! Stamps come from the simulated clock: `stamp_ns = start_stamp_ns + sim_time`. Nothing
//! travels over a network, so a recorder's receive time equals the stamp. The operator's
//! targets drive the robot directly (source `script`); once the teleop service exists its
//! mapping can sit between the VR samples and the robot instead. What the live robot node's
//! runner adds is added here too: `tf/tcp` beside each state and `tf/target` beside each
//! command.

use taco_proto::{
    EeCommand, EncodeError, FrameTransform, Keys, VrControllerState, WireMessage, frames,
};

use crate::arm::CommandRejected;
use crate::cameras::Cameras;
use crate::operator::{Operator, OperatorConfig, OperatorEvent, VR_PERIOD_NS};
use crate::outputs::{Outgoing, tick_outputs};
use crate::scene::Scene;

/// One simulator tick: three operator samples at 90 Hz.
pub const TICK_NS: u64 = 3 * VR_PERIOD_NS;
const CALIBRATION_EVERY_TICKS: u64 = 30;

/// What to simulate.
#[derive(Debug, Clone, PartialEq)]
pub struct FastConfig {
    pub operator: OperatorConfig,
    /// Simulated duration, seconds.
    pub duration_s: f64,
    /// Wall-clock time the simulated clock starts at, ns since the Unix epoch.
    pub start_stamp_ns: u64,
}

/// One item of the stream.
#[derive(Debug)]
pub enum FastItem<'a> {
    /// A message as it would cross the bus.
    Wire {
        key: &'a str,
        encoding: &'static str,
        stamp_ns: u64,
        /// The producer's sequence number; images (Foxglove messages) have none, as live.
        seq: Option<u64>,
        payload: &'a [u8],
    },
    /// Something the operator did (episode boundaries among them).
    Operator {
        event: &'a OperatorEvent,
        stamp_ns: u64,
    },
}

/// Why a fast run stopped early.
#[derive(Debug, thiserror::Error)]
pub enum FastError<E: std::error::Error + 'static> {
    #[error(transparent)]
    Encode(#[from] EncodeError),
    #[error(transparent)]
    Key(#[from] taco_proto::KeyError),
    #[error("the operator sent a command the robot rejected: {0}")]
    Rejected(#[from] CommandRejected),
    #[error(transparent)]
    Sink(E),
}

/// Totals of a fast run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FastReport {
    pub ticks: u64,
    pub messages: u64,
    pub bytes: u64,
    pub sim_time_ns: u64,
}

/// Runs `config`, handing every message and operator event to `sink` in stream order and
/// calling `progress(ticks_done, ticks_total)` after each tick.
pub fn run<E: std::error::Error + 'static>(
    config: &FastConfig,
    keys: &Keys,
    mut sink: impl FnMut(FastItem<'_>) -> Result<(), E>,
    mut progress: impl FnMut(u64, u64),
) -> Result<FastReport, FastError<E>> {
    let mut scene = Scene::default();
    let mut operator = Operator::new(config.operator.clone(), &scene);
    let mut cams = Cameras::new();
    let total = (config.duration_s.max(0.0) * 1e9 / TICK_NS as f64).round() as u64;
    let vr_key = keys.vr_controller();
    let cmd_key = keys.robot_cmd();
    let tcp_key = keys.transform(frames::TCP_FRAME)?;
    let target_key = keys.transform(frames::TARGET_FRAME)?;
    let mut report = FastReport::default();
    let mut outgoing = Vec::new();
    for tick in 0..total {
        for k in 0..3 {
            let stamp_ns = config.start_stamp_ns + (tick * 3 + k) * VR_PERIOD_NS;
            let sample = operator.step(stamp_ns, &scene);
            for event in &sample.events {
                sink(FastItem::Operator { event, stamp_ns }).map_err(FastError::Sink)?;
            }
            let vr = sample.vr.encode()?;
            let item = wire(
                &vr_key,
                VrControllerState::ENCODING,
                stamp_ns,
                Some(sample.vr.seq),
                &vr,
            );
            emit(&mut sink, &mut report, item)?;
            // Commands at the robot's rate, like teleop: the last sample before each tick.
            if let Some(cmd) = sample.command.as_ref().filter(|_| k == 2) {
                let bytes = cmd.encode()?;
                let item = wire(
                    &cmd_key,
                    EeCommand::ENCODING,
                    stamp_ns,
                    Some(cmd.seq),
                    &bytes,
                );
                emit(&mut sink, &mut report, item)?;
                let target = cmd.target_transform().encode()?;
                let item = wire(
                    &target_key,
                    FrameTransform::ENCODING,
                    stamp_ns,
                    None,
                    &target,
                );
                emit(&mut sink, &mut report, item)?;
                scene.command(cmd)?;
            }
        }
        scene.step(TICK_NS);
        let stamp_ns = config.start_stamp_ns + scene.sim_time_ns();
        tick_outputs(
            &mut scene,
            &mut cams,
            stamp_ns,
            tick % CALIBRATION_EVERY_TICKS == 0,
            &mut outgoing,
        );
        for msg in &outgoing {
            let key = msg.key(keys, &cams)?;
            let bytes = msg.encode()?;
            let seq = match msg {
                Outgoing::State(m) => Some(m.seq),
                Outgoing::Scene(m) => Some(m.seq),
                _ => None,
            };
            emit(
                &mut sink,
                &mut report,
                wire(&key, msg.encoding(), stamp_ns, seq, &bytes),
            )?;
            if let Outgoing::State(state) = msg {
                let tcp = state.tcp_transform().encode()?;
                let item = wire(&tcp_key, FrameTransform::ENCODING, stamp_ns, None, &tcp);
                emit(&mut sink, &mut report, item)?;
            }
        }
        report.ticks += 1;
        progress(tick + 1, total);
    }
    report.sim_time_ns = scene.sim_time_ns();
    Ok(report)
}

fn wire<'a>(
    key: &'a str,
    encoding: &'static str,
    stamp_ns: u64,
    seq: Option<u64>,
    payload: &'a [u8],
) -> FastItem<'a> {
    FastItem::Wire {
        key,
        encoding,
        stamp_ns,
        seq,
        payload,
    }
}

fn emit<E: std::error::Error + 'static>(
    sink: &mut impl FnMut(FastItem<'_>) -> Result<(), E>,
    report: &mut FastReport,
    item: FastItem<'_>,
) -> Result<(), FastError<E>> {
    if let FastItem::Wire { payload, .. } = &item {
        report.messages += 1;
        report.bytes += payload.len() as u64;
    }
    sink(item).map_err(FastError::Sink)
}
