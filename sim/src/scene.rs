//! The play table's state and its interaction rules: what happens to blocks, drawer, sliding
//! door and buttons when the end effector moves. Kinematic, deterministic, no contact physics.
//!
//! Rules, applied in this order on every [`Scene::step`] (geometry in [`crate::layout`]):
//!
//! 1. **Grasp.** With the gripper closing (action +1) and open wider than the object, an object
//!    is *between the fingers* when the TCP (the fingertip centre) points down within 30°, and
//!    - a block: its centre is within 2 cm horizontally of the TCP, the TCP height is inside
//!      the block's height less 5 mm at either end, and the TCP yaw matches a block face within
//!      25° (modulo 90°);
//!    - the drawer handle (a bar along y): the TCP is within 2 cm of the bar in x and z, within
//!      its length in y, and the finger axis is along x within 30°;
//!    - the slider handle (a fin thin along y): within its length in x, 1.5 cm in y, 2.5 cm
//!      in z, finger axis along y within 30°.
//!
//!    The fingers then stop at the object's width, and the object is grasped once they touch.
//! 2. **Release.** Opening (action −1) releases at once. A released block lands on the
//!    highest surface below its centre: table, drawer top, inside the (open) drawer, slider
//!    floor, container floor, or another block's top.
//! 3. **Carry.** A grasped block keeps its offset to the TCP in the TCP's yaw frame and turns
//!    with the TCP's yaw; it stays upright. A grasped handle moves its drawer (x) or door (y)
//!    by the TCP's motion along that axis, within the joint's travel; if the TCP ends up more
//!    than 4 cm from the handle bar, the handle slips out and the fingers close on nothing.
//! 4. **Push.** A nearly closed gripper (under 2 cm) holding nothing, whose TCP is inside a
//!    block's footprint grown by 1 cm and between its bottom and 5 mm below its top, moves that
//!    block by the TCP's horizontal motion. Blocks do not push each other.
//! 5. **Drawer contents.** Blocks standing inside the drawer, and blocks stacked on them,
//!    move with the drawer.
//! 6. **Gravity.** Every block not in the gripper rests on the highest surface under its
//!    centre that is not above its bottom (so a block pushed off an edge, or left on top of a
//!    block that was taken away, drops at once); a block just released may land on a surface
//!    up to 1 cm above its bottom.
//! 7. **Buttons.** A TCP over a button's cap and below its rest height depresses it (up to
//!    12 mm of travel); crossing 8 mm on the way down from above the cap — the press edge —
//!    toggles its light.
//!    Caps spring back when the TCP leaves.
//!
//! The gripper passes through fixed furniture: the sim is kinematic, and the operator's plans
//! keep clear of it. [`Scene::snapshot`] and [`Scene::restore`] round-trip through
//! `SceneState` exactly; a restored robot starts at rest.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use taco_proto::{EeCommand, RobotState};

use crate::arm::{ArmLimits, CommandRejected};
use crate::layout::{self as l, Rect};
use crate::robot::SimRobot;

mod snapshot;

/// Fingers narrower than this count as closed for pushing.
const PUSH_MAX_WIDTH_M: f64 = 0.02;
const PUSH_MARGIN_M: f64 = 0.01;
/// A block rests on a surface when its bottom is this close to the surface top.
const REST_TOLERANCE_M: f64 = 0.003;
/// A released block may be this far below a surface top and still land on it (fingers
/// sometimes release a block slightly sunk into its support).
const LAND_TOLERANCE_M: f64 = 0.01;
const HANDLE_SLIP_M: f64 = 0.04;

/// A block: centre position and orientation, always a pure yaw (blocks stay upright). The
/// rotation is kept as a quaternion, not an angle, so a snapshot restores bit for bit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Block {
    pub pos_m: Vector3<f64>,
    pub rotation: UnitQuaternion<f64>,
}

impl Block {
    fn bottom_z(&self) -> f64 {
        self.pos_m.z - l::BLOCK_HALF_M
    }

    fn top_z(&self) -> f64 {
        self.pos_m.z + l::BLOCK_HALF_M
    }

    pub fn yaw_rad(&self) -> f64 {
        tcp_yaw(&self.rotation)
    }

    /// Whether (x, y) lies in the block's footprint grown by `margin`.
    fn footprint_contains(&self, x: f64, y: f64, margin: f64) -> bool {
        let (s, c) = self.yaw_rad().sin_cos();
        let (dx, dy) = (x - self.pos_m.x, y - self.pos_m.y);
        let (u, v) = (c * dx + s * dy, -s * dx + c * dy);
        let h = l::BLOCK_HALF_M + margin;
        u.abs() <= h && v.abs() <= h
    }

    pub fn pose(&self) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(self.pos_m), self.rotation)
    }
}

/// What the gripper holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Grasp {
    Block(usize),
    DrawerHandle,
    SliderHandle,
}

impl Grasp {
    pub fn name(&self) -> &'static str {
        match self {
            Grasp::Block(i) => l::BLOCKS[*i],
            Grasp::DrawerHandle => l::DRAWER_HANDLE,
            Grasp::SliderHandle => l::SLIDER_HANDLE,
        }
    }

    fn from_name(name: &str) -> Option<Self> {
        match name {
            l::DRAWER_HANDLE => Some(Grasp::DrawerHandle),
            l::SLIDER_HANDLE => Some(Grasp::SliderHandle),
            _ => l::BLOCKS.iter().position(|b| *b == name).map(Grasp::Block),
        }
    }

    fn width_m(&self) -> f64 {
        match self {
            Grasp::Block(_) => l::BLOCK_SIZE_M,
            Grasp::DrawerHandle | Grasp::SliderHandle => l::HANDLE_THICKNESS_M,
        }
    }
}

/// What a block stands on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Surface {
    Table,
    DrawerTop,
    DrawerInside,
    SliderFloor,
    Container,
    Block(usize),
}

impl Surface {
    pub fn name(&self) -> String {
        match self {
            Surface::Table => "table".into(),
            Surface::DrawerTop => "drawer_top".into(),
            Surface::DrawerInside => "drawer_inside".into(),
            Surface::SliderFloor => "slider".into(),
            Surface::Container => "container".into(),
            Surface::Block(i) => l::BLOCKS[*i].into(),
        }
    }
}

/// Why a `SceneState` cannot be restored.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RestoreError {
    #[error("scene state is missing {kind} {name:?}")]
    Missing {
        kind: &'static str,
        name: &'static str,
    },
    #[error("scene state has {0} arm joints; expected 7")]
    ArmJoints(usize),
    #[error("scene state field {field} is invalid: {reason}")]
    Invalid { field: String, reason: String },
}

/// The play table and the robot, stepped together.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    robot: SimRobot,
    blocks: [Block; 3],
    drawer_m: f64,
    slider_m: f64,
    button_depth_m: [f64; 3],
    lights_on: [bool; 3],
    grasp: Option<Grasp>,
    seq: u64,
}

impl Default for Scene {
    fn default() -> Self {
        Self::new(ArmLimits::default())
    }
}

/// Yaw of a TCP orientation: the heading of its x axis in the table plane.
pub fn tcp_yaw(rotation: &UnitQuaternion<f64>) -> f64 {
    let x = rotation * Vector3::x();
    x.y.atan2(x.x)
}

/// Heading of the finger axis (the TCP's y axis) in the table plane.
fn finger_axis_yaw(rotation: &UnitQuaternion<f64>) -> f64 {
    let y = rotation * Vector3::y();
    y.y.atan2(y.x)
}

/// `angle` wrapped into (−period/2, period/2].
pub fn wrap(angle: f64, period: f64) -> f64 {
    let a = angle.rem_euclid(period);
    if a > period / 2.0 { a - period } else { a }
}

fn points_down(rotation: &UnitQuaternion<f64>) -> bool {
    (rotation * Vector3::z()).z < -(30f64.to_radians().cos())
}

impl Scene {
    /// The table as a session starts: drawer and door closed, lights off, blocks at
    /// [`l::BLOCK_START`], the robot at its neutral posture.
    pub fn new(limits: ArmLimits) -> Self {
        let blocks = l::BLOCK_START.map(|p| Block {
            pos_m: Vector3::new(p[0], p[1], p[2]),
            rotation: UnitQuaternion::identity(),
        });
        Self {
            robot: SimRobot::new(limits),
            blocks,
            drawer_m: 0.0,
            slider_m: 0.0,
            button_depth_m: [0.0; 3],
            lights_on: [false; 3],
            grasp: None,
            seq: 0,
        }
    }

    pub fn robot(&self) -> &SimRobot {
        &self.robot
    }

    pub fn blocks(&self) -> &[Block; 3] {
        &self.blocks
    }

    pub fn drawer_m(&self) -> f64 {
        self.drawer_m
    }

    pub fn slider_m(&self) -> f64 {
        self.slider_m
    }

    pub fn button_depth_m(&self) -> &[f64; 3] {
        &self.button_depth_m
    }

    pub fn lights_on(&self) -> &[bool; 3] {
        &self.lights_on
    }

    pub fn grasp(&self) -> Option<Grasp> {
        self.grasp
    }

    pub fn sim_time_ns(&self) -> u64 {
        self.robot.sim_time_ns()
    }

    pub fn base_from_tcp(&self) -> &Isometry3<f64> {
        self.robot.arm().base_from_tcp()
    }

    /// Places block `i` (for tests and scripted setups); it then settles under gravity.
    pub fn set_block(&mut self, i: usize, pos_m: [f64; 3], yaw_rad: f64) {
        if let Some(b) = self.blocks.get_mut(i) {
            b.pos_m = Vector3::from(pos_m);
            b.rotation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad);
        }
        self.apply_gravity(Some(i));
    }

    /// Sets the drawer and door positions (clamped to their travel); what is in the drawer
    /// moves with it.
    pub fn set_joints(&mut self, drawer_m: f64, slider_m: f64) {
        let drawer_before = self.drawer_m;
        if drawer_m.is_finite() {
            self.drawer_m = drawer_m.clamp(0.0, l::DRAWER_TRAVEL_M);
        }
        if slider_m.is_finite() {
            self.slider_m = slider_m.clamp(0.0, l::SLIDER_TRAVEL_M);
        }
        self.move_drawer_contents(drawer_before);
        self.apply_gravity(None);
    }

    /// Hands a `robot/cmd` to the arm: rejected or clamped and counted there.
    pub fn command(&mut self, cmd: &EeCommand) -> Result<(), CommandRejected> {
        self.robot.command(cmd)
    }

    /// Hands a target that already passed the robot node's guard to the arm.
    pub fn command_guarded(&mut self, command: &taco_robot::GuardedCommand) {
        self.robot.set_target(command);
    }

    /// What the robot reports on `robot/state`.
    pub fn robot_state(&mut self, stamp_ns: u64) -> RobotState {
        self.robot.state(stamp_ns)
    }

    /// Advances the robot and the rules by `dt_ns`.
    pub fn step(&mut self, dt_ns: u64) {
        let before = *self.base_from_tcp();
        let closing = self.robot.arm().gripper_action() > 0;
        let candidate = if self.grasp.is_none() && closing {
            self.between_fingers(&before)
        } else {
            None
        };
        let closed_width_m = match self.grasp.or(candidate) {
            Some(g) => g.width_m(),
            None => 0.0,
        };
        self.robot.step(dt_ns, closed_width_m);
        let after = *self.base_from_tcp();
        let drawer_before = self.drawer_m;

        let mut released = None;
        if let Some(g) = self.grasp
            && !closing
        {
            if let Grasp::Block(i) = g {
                released = Some(i);
            }
            self.grasp = None;
        }
        match self.grasp {
            Some(Grasp::Block(i)) => self.carry_block(i, &before, &after),
            Some(Grasp::DrawerHandle) => {
                let dx = after.translation.x - before.translation.x;
                self.drawer_m = (self.drawer_m - dx).clamp(0.0, l::DRAWER_TRAVEL_M);
                let along = [0.0, l::DRAWER_HANDLE_LENGTH_M / 2.0, 0.0];
                if distance_to_bar(&after, l::drawer_handle(self.drawer_m), along) > HANDLE_SLIP_M {
                    self.grasp = None;
                }
            }
            Some(Grasp::SliderHandle) => {
                let dy = after.translation.y - before.translation.y;
                self.slider_m = (self.slider_m + dy).clamp(0.0, l::SLIDER_TRAVEL_M);
                let along = [l::SLIDER_HANDLE_LENGTH_M / 2.0, 0.0, 0.0];
                if distance_to_bar(&after, l::slider_handle(self.slider_m), along) > HANDLE_SLIP_M {
                    self.grasp = None;
                }
            }
            None => {
                if let Some(g) = candidate
                    && self.robot.arm().gripper_width_m() <= g.width_m() + 1e-9
                {
                    self.grasp = Some(g);
                }
            }
        }
        if self.grasp.is_none() && self.robot.arm().gripper_width_m() < PUSH_MAX_WIDTH_M {
            self.push(&before, &after);
        }
        self.move_drawer_contents(drawer_before);
        self.apply_gravity(released);
        self.press_buttons(&before, &after);
    }

    /// The object a closing gripper at `tcp` would grasp, if any (rule 1).
    fn between_fingers(&self, tcp: &Isometry3<f64>) -> Option<Grasp> {
        if !points_down(&tcp.rotation) {
            return None;
        }
        let width = self.robot.arm().gripper_width_m();
        let p = tcp.translation.vector;
        let yaw = tcp_yaw(&tcp.rotation);
        if width > l::BLOCK_SIZE_M + 1e-9 {
            let found = self.blocks.iter().position(|b| {
                let dxy = ((b.pos_m.x - p.x).powi(2) + (b.pos_m.y - p.y).powi(2)).sqrt();
                dxy < 0.02
                    && p.z > b.bottom_z() + 0.005
                    && p.z < b.top_z() - 0.005
                    && wrap(yaw - b.yaw_rad(), std::f64::consts::FRAC_PI_2).abs()
                        < 25f64.to_radians()
            });
            if let Some(i) = found {
                return Some(Grasp::Block(i));
            }
        }
        if width <= l::HANDLE_THICKNESS_M + 1e-9 {
            return None;
        }
        let finger = finger_axis_yaw(&tcp.rotation);
        let h = l::drawer_handle(self.drawer_m);
        if (p.x - h[0]).abs() < 0.02
            && (p.y - h[1]).abs() < l::DRAWER_HANDLE_LENGTH_M / 2.0
            && (p.z - h[2]).abs() < 0.02
            && wrap(finger, std::f64::consts::PI).abs() < 30f64.to_radians()
        {
            return Some(Grasp::DrawerHandle);
        }
        let h = l::slider_handle(self.slider_m);
        if (p.x - h[0]).abs() < l::SLIDER_HANDLE_LENGTH_M / 2.0
            && (p.y - h[1]).abs() < 0.015
            && (p.z - h[2]).abs() < 0.025
            && wrap(finger - std::f64::consts::FRAC_PI_2, std::f64::consts::PI).abs()
                < 30f64.to_radians()
        {
            return Some(Grasp::SliderHandle);
        }
        None
    }

    /// Rule 3 for a block: keep the offset in the TCP's yaw frame, turn with its yaw.
    fn carry_block(&mut self, i: usize, before: &Isometry3<f64>, after: &Isometry3<f64>) {
        let yaw0 = tcp_yaw(&before.rotation);
        let yaw1 = tcp_yaw(&after.rotation);
        let b = &mut self.blocks[i];
        let offset = b.pos_m - before.translation.vector;
        let local = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -yaw0) * offset;
        let world = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw1) * local;
        b.pos_m = after.translation.vector + world;
        b.rotation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw1 - yaw0) * b.rotation;
    }

    /// Rule 4.
    fn push(&mut self, before: &Isometry3<f64>, after: &Isometry3<f64>) {
        let p = after.translation.vector;
        let d = after.translation.vector - before.translation.vector;
        if d.x == 0.0 && d.y == 0.0 {
            return;
        }
        for b in &mut self.blocks {
            if b.footprint_contains(p.x, p.y, PUSH_MARGIN_M)
                && p.z >= b.bottom_z()
                && p.z <= b.top_z() - 0.005
            {
                b.pos_m.x += d.x;
                b.pos_m.y += d.y;
            }
        }
    }

    /// Rule 5: blocks inside the drawer (and stacked on them) move with it.
    fn move_drawer_contents(&mut self, drawer_before: f64) {
        let dx = -(self.drawer_m - drawer_before);
        if dx == 0.0 {
            return;
        }
        let riders: Vec<usize> = (0..self.blocks.len())
            .filter(|&i| self.rides_drawer(i, drawer_before, 0))
            .collect();
        for i in riders {
            self.blocks[i].pos_m.x += dx;
        }
    }

    fn rides_drawer(&self, i: usize, drawer_m: f64, depth: usize) -> bool {
        if depth > self.blocks.len() {
            return false;
        }
        match self.support_at(i, drawer_m) {
            Some(Surface::DrawerInside) => true,
            Some(Surface::Block(j)) => self.rides_drawer(j, drawer_m, depth + 1),
            _ => false,
        }
    }

    /// Rule 6, lowest blocks first so stacks settle in one pass. Only a block released this
    /// step may land on a surface slightly above its bottom (fingers let go of a block a
    /// little sunk into its support); every other block only falls.
    fn apply_gravity(&mut self, released: Option<usize>) {
        let mut order: Vec<usize> = (0..self.blocks.len())
            .filter(|&i| self.grasp != Some(Grasp::Block(i)))
            .collect();
        order.sort_by(|&a, &b| self.blocks[a].pos_m.z.total_cmp(&self.blocks[b].pos_m.z));
        for i in order {
            let tolerance = if released == Some(i) {
                LAND_TOLERANCE_M
            } else {
                REST_TOLERANCE_M
            };
            let top = self.landing_height(i, tolerance);
            self.blocks[i].pos_m.z = top + l::BLOCK_HALF_M;
        }
    }

    /// The fixed surfaces as (surface, region, top z) at the current drawer position.
    fn fixed_surfaces(drawer_m: f64) -> [(Surface, Rect, f64); 5] {
        [
            (Surface::Table, l::TABLE, 0.0),
            (Surface::DrawerTop, l::CABINET, l::CABINET_TOP_Z_M),
            (
                Surface::DrawerInside,
                l::drawer_inner(drawer_m),
                l::DRAWER_FLOOR_Z_M,
            ),
            (Surface::SliderFloor, l::SLIDER_BASE, l::SLIDER_FLOOR_Z_M),
            (
                Surface::Container,
                l::CONTAINER_RECT.shrink(l::CONTAINER_WALL_M),
                l::CONTAINER_FLOOR_Z_M,
            ),
        ]
    }

    /// Every surface under block `i`'s centre with its top z.
    fn surfaces_under(&self, i: usize, drawer_m: f64) -> Vec<(Surface, f64)> {
        let b = &self.blocks[i];
        let (x, y) = (b.pos_m.x, b.pos_m.y);
        let mut out: Vec<(Surface, f64)> = Self::fixed_surfaces(drawer_m)
            .into_iter()
            .filter(|(_, r, _)| r.contains(x, y))
            .map(|(s, _, z)| (s, z))
            .collect();
        for (j, o) in self.blocks.iter().enumerate() {
            if j != i && self.grasp != Some(Grasp::Block(j)) && o.footprint_contains(x, y, 0.0) {
                out.push((Surface::Block(j), o.top_z()));
            }
        }
        out
    }

    /// Top of the highest surface under block `i` not above its bottom (plus `tolerance`).
    fn landing_height(&self, i: usize, tolerance: f64) -> f64 {
        let bottom = self.blocks[i].bottom_z();
        self.surfaces_under(i, self.drawer_m)
            .into_iter()
            .map(|(_, z)| z)
            .filter(|&z| z <= bottom + tolerance)
            .fold(0.0, f64::max)
    }

    fn support_at(&self, i: usize, drawer_m: f64) -> Option<Surface> {
        if self.grasp == Some(Grasp::Block(i)) {
            return None;
        }
        let bottom = self.blocks[i].bottom_z();
        self.surfaces_under(i, drawer_m)
            .into_iter()
            .filter(|(_, z)| (z - bottom).abs() <= REST_TOLERANCE_M)
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(s, _)| s)
    }

    /// What block `i` stands on; `None` while it is in the gripper.
    pub fn support(&self, i: usize) -> Option<Surface> {
        if i >= self.blocks.len() {
            return None;
        }
        self.support_at(i, self.drawer_m)
    }

    /// Rule 7. Only a press from above counts: the TCP must have been over the cap before
    /// the step too, so sliding in sideways under a cap does not toggle it.
    fn press_buttons(&mut self, before: &Isometry3<f64>, tcp: &Isometry3<f64>) {
        let p = tcp.translation.vector;
        let b = before.translation.vector;
        let reach = l::BUTTON_SIDE_M / 2.0 + 0.005;
        for (k, c) in l::BUTTON_XY_M.iter().enumerate() {
            let over = (p.x - c[0]).abs() <= reach && (p.y - c[1]).abs() <= reach;
            let was_over = (b.x - c[0]).abs() <= reach && (b.y - c[1]).abs() <= reach;
            let depth = if over {
                (l::BUTTON_REST_TOP_Z_M - p.z).clamp(0.0, l::BUTTON_TRAVEL_M)
            } else {
                0.0
            };
            if was_over
                && self.button_depth_m[k] < l::BUTTON_TRIGGER_M
                && depth >= l::BUTTON_TRIGGER_M
            {
                self.lights_on[k] = !self.lights_on[k];
            }
            self.button_depth_m[k] = depth;
        }
    }
}

/// Distance from the TCP to a handle bar centred at `centre` with half-length vector `half`.
fn distance_to_bar(tcp: &Isometry3<f64>, centre: [f64; 3], half: [f64; 3]) -> f64 {
    let d = tcp.translation.vector - Vector3::from(centre);
    let h = Vector3::from(half);
    let len = h.norm();
    if len == 0.0 {
        return d.norm();
    }
    let axis = h / len;
    let along = d.dot(&axis).clamp(-len, len);
    (d - axis * along).norm()
}

/// A TCP orientation pointing straight down with the given yaw: `Rz(yaw)·Rx(π)`.
pub fn down_with_yaw(yaw_rad: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
}
