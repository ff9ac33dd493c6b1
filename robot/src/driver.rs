//! The interface a robot driver implements, and what it hands back to the node runner.
//!
//! A driver owns one robot (the simulator's table, a Franka through its FCI): it takes
//! guarded targets, advances or polls the robot once per tick, and reports its state and
//! health. It knows nothing of Zenoh: the runner ([`crate::runner`]) does the bus, the guard,
//! the staleness rule, the status and liveliness, the same for every driver.

use taco_proto::{AnyMessage, ControlLoopFigures, Keys, RobotState};

use crate::guard::GuardedCommand;

/// One message a driver publishes besides `robot/state` (the simulator's cameras, scene and
/// operator), on `key`.
#[derive(Debug, Clone, PartialEq)]
pub struct Output {
    pub key: String,
    pub message: AnyMessage,
}

/// How a driver is doing, for `robot/status`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DriverHealth {
    /// Still reaching the robot (before its first state, or reconnecting).
    pub connecting: bool,
    /// The robot refused or lost control and has not recovered: the reason, in the robot's
    /// own words where it gave any.
    pub fault: Option<String>,
    /// The most recent error, kept after a recovery.
    pub last_error: Option<String>,
    /// The driver's own control loop, where it has one.
    pub control_loop: Option<ControlLoopFigures>,
}

/// Why a tick produced no state: the robot is gone or in a fault. The runner reports it and
/// publishes nothing as fresh; the driver reconnects or recovers by its own rule.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct DriverFault(pub String);

/// A robot behind taco's robot node.
pub trait RobotDriver: Send {
    /// Short name for logs, liveliness and `robot/status` (`sim`, `franka`).
    fn name(&self) -> &str;

    /// Calls of [`RobotDriver::substep`] per robot tick, the tick's own included (the
    /// simulator's operator samples the controller at three times the robot's rate).
    fn substeps(&self) -> u32 {
        1
    }

    /// Keys beyond `robot/cmd` the driver wants to see; what arrives goes to
    /// [`RobotDriver::input`].
    fn inputs(&self, _keys: &Keys) -> Vec<String> {
        Vec::new()
    }

    /// A message on one of [`RobotDriver::inputs`].
    fn input(&mut self, _key: &str, _message: AnyMessage) {}

    /// The newest target that passed the guard. `resumed` is true for the first command
    /// after the stream was idle or stale (an operator engaging again): the one moment a
    /// driver may recover from a fault, never in the middle of a motion.
    fn command(&mut self, command: &GuardedCommand, resumed: bool);

    /// The command stream went stale: hold the last target, never drift. Drivers that hold
    /// their last target by themselves (position targets) need nothing here.
    fn hold(&mut self) {}

    /// Between robot ticks, when [`RobotDriver::substeps`] is above 1.
    fn substep(&mut self, _stamp_ns: u64, _out: &mut Vec<Output>) {}

    /// One robot tick stamped `stamp_ns`, `dt_ns` after the previous: advance (a simulator)
    /// or poll (a real robot) and return the measured state, or `None` when there is no
    /// fresh one yet. Extra messages go to `out`.
    fn step(
        &mut self,
        stamp_ns: u64,
        dt_ns: u64,
        out: &mut Vec<Output>,
    ) -> Result<Option<RobotState>, DriverFault>;

    fn health(&self) -> DriverHealth;
}
