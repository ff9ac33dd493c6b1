//! The simulated arm's end effector and gripper: how the TCP follows absolute targets from
//! `robot/cmd`, like a Cartesian impedance controller with velocity and acceleration limits.
//!
//! Pure kinematics on a simulated clock: no bus, no wall time. Each [`Arm::step`] moves the TCP
//! toward the latest accepted target along a braking profile — speed at most `v_max` and at
//! most what can still brake to rest within the remaining distance (the discrete-time form of
//! `sqrt(2·a_max·distance)`), changing by at most `a_max·dt` per step — so motion
//! is smooth, bounded, and stops at the target without overshoot. Orientation follows the same
//! profile about the axis of the remaining rotation. The gripper width moves toward open
//! (0.08 m) or closed (0 m, or the width of whatever is between the fingers) at a finite speed.
//!
//! Commands pass the robot seam's shared guard ([`taco_robot::CommandGuard`]) before they are
//! accepted: non-finite values, a quaternion whose norm is off by more than a tolerance or a
//! bad gripper action are rejected, a target outside the workspace is clamped onto it; each
//! case is counted. Nothing a payload contains can make this code panic.

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use taco_proto::{EeCommand, Pose};
pub use taco_robot::CommandRejected;
use taco_robot::{CommandGuard, GuardConfig, GuardedCommand};

/// Fully open gripper, metres.
pub const GRIPPER_OPEN_M: f64 = 0.08;

/// Motion limits of the simulated arm.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmLimits {
    pub max_speed_m_s: f64,
    pub max_accel_m_s2: f64,
    pub max_angular_speed_rad_s: f64,
    pub max_angular_accel_rad_s2: f64,
    /// Finger opening speed, metres of width per second.
    pub gripper_speed_m_s: f64,
    /// The command guard's workspace and quaternion tolerance (the robot seam's defaults).
    pub guard: GuardConfig,
}

impl Default for ArmLimits {
    fn default() -> Self {
        Self {
            // Close to what a Panda does under teleop impedance control.
            max_speed_m_s: 0.6,
            max_accel_m_s2: 3.0,
            max_angular_speed_rad_s: 2.0,
            max_angular_accel_rad_s2: 10.0,
            // Fully open to closed in 0.8 s.
            gripper_speed_m_s: 0.1,
            guard: GuardConfig::default(),
        }
    }
}

/// How commands fared since the arm was created.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CommandCounters {
    pub accepted: u64,
    pub rejected: u64,
    /// Accepted after clamping the position onto the workspace box.
    pub clamped: u64,
}

/// End effector and gripper state.
#[derive(Debug, Clone, PartialEq)]
pub struct Arm {
    limits: ArmLimits,
    base_from_tcp: Isometry3<f64>,
    linear_velocity_m_s: Vector3<f64>,
    angular_speed_rad_s: f64,
    gripper_width_m: f64,
    gripper_action: i8,
    target: Isometry3<f64>,
    guard: CommandGuard,
}

/// The highest speed from which braking at `accel` in steps of `dt` stops within `distance`:
/// the discrete-time form of `sqrt(2·a·d)`. Braking then takes k steps of `a·dt` each and
/// covers `a·dt²·k(k+1)/2`; solving for k gives the speed `a·dt·k`.
fn braking_speed(distance: f64, accel: f64, dt: f64) -> f64 {
    let step = accel * dt;
    let k = ((1.0 + 8.0 * distance / (step * dt)).sqrt() - 1.0) / 2.0;
    step * k
}

pub use taco_proto::na::{isometry, pose as to_pose};

impl Arm {
    /// An arm at rest at `home`, gripper open, holding `home` as its target.
    pub fn new(limits: ArmLimits, home: &Pose) -> Self {
        let home = isometry(home);
        // An unusable workspace in the limits falls back to the default one.
        let guard = CommandGuard::new(limits.guard.clone()).unwrap_or_default();
        Self {
            guard,
            limits,
            base_from_tcp: home,
            linear_velocity_m_s: Vector3::zeros(),
            angular_speed_rad_s: 0.0,
            gripper_width_m: GRIPPER_OPEN_M,
            gripper_action: -1,
            target: home,
        }
    }

    /// An arm at rest at `pose` with the given gripper state, holding `pose` as its target:
    /// how a restored snapshot starts.
    pub fn at_rest(
        limits: ArmLimits,
        pose: &Pose,
        gripper_width_m: f64,
        gripper_action: i8,
    ) -> Self {
        let mut arm = Self::new(limits, pose);
        arm.gripper_width_m = gripper_width_m.clamp(0.0, GRIPPER_OPEN_M);
        arm.gripper_action = if gripper_action > 0 { 1 } else { -1 };
        arm
    }

    pub fn limits(&self) -> &ArmLimits {
        &self.limits
    }

    pub fn base_from_tcp(&self) -> &Isometry3<f64> {
        &self.base_from_tcp
    }

    pub fn target(&self) -> &Isometry3<f64> {
        &self.target
    }

    pub fn linear_speed_m_s(&self) -> f64 {
        self.linear_velocity_m_s.norm()
    }

    pub fn angular_speed_rad_s(&self) -> f64 {
        self.angular_speed_rad_s
    }

    pub fn gripper_width_m(&self) -> f64 {
        self.gripper_width_m
    }

    pub fn gripper_action(&self) -> i8 {
        self.gripper_action
    }

    pub fn counters(&self) -> CommandCounters {
        let c = self.guard.counters();
        CommandCounters {
            accepted: c.accepted,
            rejected: c.rejected(),
            clamped: c.clamped_workspace,
        }
    }

    /// Accepts `cmd` as the new target, clamped onto the workspace, or rejects it (the
    /// shared guard decides and counts).
    pub fn command(&mut self, cmd: &EeCommand) -> Result<(), CommandRejected> {
        let g = self.guard.check(cmd)?;
        self.set_target(&g);
        Ok(())
    }

    /// Takes a target that already passed a guard (the robot node's).
    pub fn set_target(&mut self, g: &GuardedCommand) {
        self.target = isometry(&g.base_from_tcp);
        self.gripper_action = g.gripper_action;
    }

    /// Advances the arm by `dt_s` seconds. `closed_width_m` is where closing fingers stop:
    /// 0, or the width of an object between them.
    pub fn step(&mut self, dt_s: f64, closed_width_m: f64) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        self.step_position(dt_s);
        self.step_orientation(dt_s);
        let goal = if self.gripper_action > 0 {
            closed_width_m.clamp(0.0, GRIPPER_OPEN_M)
        } else {
            GRIPPER_OPEN_M
        };
        let max_change = self.limits.gripper_speed_m_s * dt_s;
        self.gripper_width_m += (goal - self.gripper_width_m).clamp(-max_change, max_change);
    }

    fn step_position(&mut self, dt: f64) {
        let l = &self.limits;
        let error = self.target.translation.vector - self.base_from_tcp.translation.vector;
        let distance = error.norm();
        let desired = if distance > 1e-9 {
            let speed = l
                .max_speed_m_s
                .min(braking_speed(distance, l.max_accel_m_s2, dt));
            // Never ask for more than reaches the target within this step.
            error * (speed.min(distance / dt) / distance)
        } else {
            Vector3::zeros()
        };
        let dv = desired - self.linear_velocity_m_s;
        let max_dv = l.max_accel_m_s2 * dt;
        let dv = if dv.norm() > max_dv {
            dv * (max_dv / dv.norm())
        } else {
            dv
        };
        self.linear_velocity_m_s += dv;
        self.base_from_tcp.translation.vector += self.linear_velocity_m_s * dt;
    }

    fn step_orientation(&mut self, dt: f64) {
        let l = &self.limits;
        let error = self.target.rotation * self.base_from_tcp.rotation.inverse();
        let Some((axis, angle)) = error.axis_angle() else {
            self.angular_speed_rad_s = 0.0;
            self.base_from_tcp.rotation = self.target.rotation;
            return;
        };
        let desired = l
            .max_angular_speed_rad_s
            .min(braking_speed(angle, l.max_angular_accel_rad_s2, dt))
            .min(angle / dt);
        let max_dw = l.max_angular_accel_rad_s2 * dt;
        self.angular_speed_rad_s += (desired - self.angular_speed_rad_s).clamp(-max_dw, max_dw);
        let turn = (self.angular_speed_rad_s * dt).min(angle);
        self.base_from_tcp.rotation =
            UnitQuaternion::from_axis_angle(&axis, turn) * self.base_from_tcp.rotation;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use taco_proto::CommandSource;

    const DT: f64 = 1.0 / 30.0;

    fn home() -> Pose {
        Pose {
            pos_m: [0.45, 0.0, 0.3],
            quat_xyzw: [1.0, 0.0, 0.0, 0.0],
        }
    }

    fn cmd(pos_m: [f64; 3], quat_xyzw: [f64; 4], gripper_action: i8) -> EeCommand {
        EeCommand {
            stamp_ns: 0,
            seq: 0,
            base_from_tcp: Pose { pos_m, quat_xyzw },
            gripper_action,
            source: CommandSource::Script,
        }
    }

    #[test]
    fn reaches_a_target_without_exceeding_the_limits() {
        let mut arm = Arm::new(ArmLimits::default(), &home());
        arm.command(&cmd([0.6, 0.2, 0.1], [1.0, 0.0, 0.0, 0.0], -1))
            .unwrap();
        let l = arm.limits().clone();
        let mut last_v = Vector3::zeros();
        let mut prev = arm.base_from_tcp().translation.vector;
        for _ in 0..90 {
            arm.step(DT, 0.0);
            let p = arm.base_from_tcp().translation.vector;
            let v = (p - prev) / DT;
            assert!(v.norm() <= l.max_speed_m_s + 1e-9, "speed {}", v.norm());
            assert!(
                (v - last_v).norm() / DT <= l.max_accel_m_s2 + 1e-6,
                "accel {}",
                (v - last_v).norm() / DT
            );
            last_v = v;
            prev = p;
        }
        let err = (arm.target().translation.vector - arm.base_from_tcp().translation.vector).norm();
        assert!(err < 1e-6, "still {err} m away after 3 s");
        assert!(arm.linear_speed_m_s() < 1e-6);
    }

    #[test]
    fn does_not_overshoot() {
        let mut arm = Arm::new(ArmLimits::default(), &home());
        arm.command(&cmd([0.45, 0.3, 0.3], [1.0, 0.0, 0.0, 0.0], -1))
            .unwrap();
        for _ in 0..120 {
            arm.step(DT, 0.0);
            assert!(arm.base_from_tcp().translation.y <= 0.3 + 1e-9);
        }
    }

    #[test]
    fn rotates_to_the_target_at_a_bounded_rate() {
        let mut arm = Arm::new(ArmLimits::default(), &home());
        // 90° about z on top of pointing down.
        let q = UnitQuaternion::from_euler_angles(
            std::f64::consts::PI,
            0.0,
            std::f64::consts::FRAC_PI_2,
        );
        let c = q.coords;
        arm.command(&cmd([0.45, 0.0, 0.3], [c.x, c.y, c.z, c.w], -1))
            .unwrap();
        let mut prev = *arm.base_from_tcp();
        for _ in 0..60 {
            arm.step(DT, 0.0);
            let turned = prev.rotation.angle_to(&arm.base_from_tcp().rotation);
            assert!(turned / DT <= arm.limits().max_angular_speed_rad_s + 1e-9);
            prev = *arm.base_from_tcp();
        }
        assert!(arm.base_from_tcp().rotation.angle_to(&q) < 1e-6);
    }

    #[test]
    fn gripper_moves_at_finite_speed_and_stops_on_an_object() {
        let mut arm = Arm::new(ArmLimits::default(), &home());
        arm.command(&cmd([0.45, 0.0, 0.3], [1.0, 0.0, 0.0, 0.0], 1))
            .unwrap();
        arm.step(DT, 0.0);
        assert!(arm.gripper_width_m() > 0.07, "closed in one step");
        for _ in 0..60 {
            arm.step(DT, 0.05);
        }
        assert!((arm.gripper_width_m() - 0.05).abs() < 1e-9);
        arm.command(&cmd([0.45, 0.0, 0.3], [1.0, 0.0, 0.0, 0.0], -1))
            .unwrap();
        for _ in 0..60 {
            arm.step(DT, 0.05);
        }
        assert!((arm.gripper_width_m() - GRIPPER_OPEN_M).abs() < 1e-9);
        assert_eq!(arm.gripper_action(), -1);
    }

    #[test]
    fn bad_commands_are_rejected_or_clamped_and_counted() {
        let mut arm = Arm::new(ArmLimits::default(), &home());
        let before = *arm.target();
        assert_eq!(
            arm.command(&cmd([f64::NAN, 0.0, 0.3], [1.0, 0.0, 0.0, 0.0], 1)),
            Err(CommandRejected::NonFinite)
        );
        assert_eq!(
            arm.command(&cmd([0.4, 0.0, f64::INFINITY], [1.0, 0.0, 0.0, 0.0], 1)),
            Err(CommandRejected::NonFinite)
        );
        assert!(matches!(
            arm.command(&cmd([0.4, 0.0, 0.3], [0.5, 0.0, 0.0, 0.5], 1)),
            Err(CommandRejected::NonUnitQuaternion { .. })
        ));
        assert!(matches!(
            arm.command(&cmd([0.4, 0.0, 0.3], [0.0; 4], 1)),
            Err(CommandRejected::NonUnitQuaternion { .. })
        ));
        assert_eq!(
            arm.command(&cmd([0.4, 0.0, 0.3], [1.0, 0.0, 0.0, 0.0], 0)),
            Err(CommandRejected::BadGripperAction(0))
        );
        assert_eq!(*arm.target(), before, "a rejected command moved the target");

        arm.command(&cmd([5.0, -5.0, -1.0], [1.0, 0.0, 0.0, 0.0], 1))
            .unwrap();
        let t = arm.target().translation.vector;
        let (min_m, max_m) = arm.limits().guard.workspace.bounding_box();
        assert_eq!([t.x, t.y, t.z], [max_m[0], min_m[1], min_m[2]]);
        assert_eq!(
            arm.counters(),
            CommandCounters {
                accepted: 1,
                rejected: 5,
                clamped: 1
            }
        );

        // Degenerate time steps change nothing.
        let snapshot = arm.clone();
        arm.step(f64::NAN, 0.0);
        arm.step(-1.0, 0.0);
        arm.step(0.0, 0.0);
        assert_eq!(arm, snapshot);
    }

    #[test]
    fn pose_conversion_round_trips() {
        let p = Pose {
            pos_m: [0.1, -0.2, 0.3],
            quat_xyzw: [
                0.0,
                0.0,
                std::f64::consts::FRAC_1_SQRT_2,
                std::f64::consts::FRAC_1_SQRT_2,
            ],
        };
        let back = to_pose(&isometry(&p));
        for i in 0..3 {
            assert!((back.pos_m[i] - p.pos_m[i]).abs() < 1e-12);
        }
        for i in 0..4 {
            assert!((back.quat_xyzw[i] - p.quat_xyzw[i]).abs() < 1e-12);
        }
    }
}
