//! The play planner: what a person at the table sets out to do next (a feasible task drawn
//! by how often people pick it: drawer, sliding door, buttons, blocks picked, placed, stacked,
//! rotated, pushed), and how — the acts of reaching, grasping, carrying and releasing, with
//! via points, varied speeds, pauses, failed grasps and re-clutching. The hand that carries
//! the acts out (clutch, tremor, buttons) is the parent module's.

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Isometry3, Translation3, Vector3};

use super::{Act, Operator, OperatorEvent, TRANSIT_Z_M, YAW_LIMIT_RAD, interpolate, pose_at};
use crate::layout::{self as l, Rect};
use crate::scene::{Scene, Surface, tcp_yaw, wrap};

impl Operator {
    pub(super) fn reclutch(&mut self) -> Vec<Act> {
        let r = &mut self.rng;
        let back = Isometry3::from_parts(
            Translation3::from(
                self.rest_hand.translation.vector
                    + Vector3::new(
                        r.range(-0.05, 0.05),
                        r.range(-0.05, 0.05),
                        r.range(-0.05, 0.05),
                    ),
            ),
            self.rest_hand.rotation,
        );
        vec![
            Act::GripRelease,
            Act::Hand {
                to: back,
                duration_s: r.range(0.5, 1.0),
            },
            Act::Wait {
                duration_s: r.range(0.1, 0.3),
            },
            Act::GripPress { engage: true },
        ]
    }

    // ---------------------------------------------------------------- planning

    fn duration(&mut self, from: &Isometry3<f64>, to: &Isometry3<f64>) -> f64 {
        let d = (to.translation.vector - from.translation.vector).norm();
        let angle = (to.rotation * from.rotation.inverse()).angle();
        let v = self
            .rng
            .range(self.config.speed_m_s.0, self.config.speed_m_s.1);
        (d / v).max(angle / 1.2).max(0.35)
    }

    /// Appends a move from `*at` to `to`, updating `*at`.
    fn go(&mut self, acts: &mut Vec<Act>, at: &mut Isometry3<f64>, to: Isometry3<f64>) {
        let duration_s = self.duration(at, &to);
        acts.push(Act::Move { to, duration_s });
        *at = to;
    }

    fn wait(&mut self, acts: &mut Vec<Act>, lo: f64, hi: f64) {
        acts.push(Act::Wait {
            duration_s: self.rng.range(lo, hi),
        });
    }

    /// Travel to `to` the way a person does: up to a safe height, across (sometimes through a
    /// via point), down.
    fn travel(&mut self, acts: &mut Vec<Act>, at: &mut Isometry3<f64>, to: Isometry3<f64>) {
        let a = at.translation.vector;
        let b = to.translation.vector;
        let horizontal = ((b.x - a.x).powi(2) + (b.y - a.y).powi(2)).sqrt();
        if horizontal > 0.06 {
            let z = TRANSIT_Z_M + self.rng.range(-0.02, 0.04);
            if a.z < z - 0.03 {
                let up = Isometry3::from_parts(Translation3::new(a.x, a.y, z), at.rotation);
                self.go(acts, at, up);
            }
            if horizontal > 0.25 && self.rng.chance(0.4) {
                let mid = (a + b) / 2.0;
                let via = Isometry3::from_parts(
                    Translation3::new(
                        mid.x + self.rng.range(-0.04, 0.04),
                        mid.y + self.rng.range(-0.04, 0.04),
                        z + self.rng.range(0.0, 0.04),
                    ),
                    interpolate(at, &to, 0.5).rotation,
                );
                self.go(acts, at, via);
            }
            let above = Isometry3::from_parts(Translation3::new(b.x, b.y, z.max(b.z)), to.rotation);
            self.go(acts, at, above);
        }
        self.go(acts, at, to);
    }

    fn trigger(acts: &mut Vec<Act>, close: bool) {
        acts.push(Act::Trigger { close });
    }

    /// The yaw among `base + k·period` closest to `current`, within the wrist's range.
    fn choose_yaw(current: f64, base: f64, period: f64) -> f64 {
        let mut best = base;
        let mut best_d = f64::INFINITY;
        for k in -8..=8 {
            let y = base + f64::from(k) * period;
            let d = (y - current).abs();
            if y.abs() <= YAW_LIMIT_RAD && d < best_d {
                best = y;
                best_d = d;
            }
        }
        best
    }

    pub(super) fn plan(&mut self, scene: &Scene) -> Vec<Act> {
        let mut acts = Vec::new();
        // A person glances at the clock between tasks: stop once most of the planned length is
        // used, rather than start a task that would run long.
        if self.t_s >= self.episode_end_s - 0.15 * self.episode_length_s {
            self.end_episode(&mut acts);
            return acts;
        }
        if !self.is_engaged() {
            acts.push(Act::GripPress { engage: true });
        }
        let mut at = self.target;
        let options = self.feasible(scene);
        let weights: Vec<f64> = options.iter().map(Choice::weight).collect();
        match self
            .rng
            .weighted(&weights)
            .and_then(|i| options.get(i).cloned())
        {
            Some(choice) => {
                acts.push(Act::Mark(OperatorEvent::TaskStarted {
                    intent: choice.describe(),
                }));
                self.execute(&choice, scene, &mut acts, &mut at);
                acts.push(Act::Mark(OperatorEvent::TaskEnded));
            }
            None => self.wait(&mut acts, 0.5, 1.0),
        }
        self.wait(&mut acts, 0.3, 2.5);
        if self.rng.chance(self.config.reclutch_probability) {
            acts.extend(self.reclutch());
        }
        acts.push(Act::Plan);
        acts
    }

    fn end_episode(&mut self, acts: &mut Vec<Act>) {
        let r = &mut self.rng;
        let rest = r.range(self.config.rest_s.0, self.config.rest_s.1);
        let discard = r.chance(self.config.discard_probability);
        acts.push(Act::GripRelease);
        self.wait(acts, 0.4, 1.0);
        acts.push(Act::Menu { duration_s: 0.2 });
        acts.push(Act::Mark(OperatorEvent::RecordStop));
        if discard {
            acts.push(Act::Wait { duration_s: 0.5 });
            acts.push(Act::Menu { duration_s: 2.3 });
            acts.push(Act::Mark(OperatorEvent::DiscardLast));
        }
        acts.push(Act::Hand {
            to: self.rest_hand,
            duration_s: 1.0,
        });
        acts.push(Act::Wait { duration_s: rest });
        acts.push(Act::StartEpisode);
    }

    /// Every task that can be done from this scene.
    fn feasible(&mut self, scene: &Scene) -> Vec<Choice> {
        let mut out = Vec::new();
        let d = scene.drawer_m();
        if d < 0.06 {
            out.push(Choice::Drawer {
                to_m: self.rng.range(0.15, l::DRAWER_TRAVEL_M),
            });
        } else if d > 0.13 {
            out.push(Choice::Drawer {
                to_m: self.rng.range(0.0, 0.01),
            });
        }
        let s = scene.slider_m();
        if s < 0.13 {
            out.push(Choice::Slider {
                to_m: self.rng.range(s + 0.16, l::SLIDER_TRAVEL_M),
            });
        }
        if s > 0.17 {
            out.push(Choice::Slider {
                to_m: self.rng.range(0.0, s - 0.16),
            });
        }
        for k in 0..l::BUTTONS.len() {
            out.push(Choice::Button(k));
        }
        for i in 0..l::BLOCKS.len() {
            if !self.reachable(scene, i) {
                continue;
            }
            let from = scene.support(i);
            for dest in [
                Surface::Table,
                Surface::DrawerTop,
                Surface::DrawerInside,
                Surface::SliderFloor,
                Surface::Container,
            ] {
                if Some(dest) == from && dest != Surface::Table {
                    continue;
                }
                if let Some(xy) = self.free_spot(scene, dest, i) {
                    out.push(Choice::PickPlace {
                        block: i,
                        to: dest,
                        xy,
                    });
                }
            }
            for j in 0..l::BLOCKS.len() {
                if j != i && self.reachable(scene, j) && from != Some(Surface::Block(j)) {
                    out.push(Choice::Stack { block: i, on: j });
                }
            }
            let left = if self.rng.chance(0.5) { 1.0 } else { -1.0 };
            let mut by_rad = left * self.rng.range(1.25, 1.9);
            // The same grasp yaw `pick` will choose: turn the way the wrist can go.
            let grasp_yaw = Self::choose_yaw(
                tcp_yaw(&self.target.rotation),
                scene.blocks()[i].yaw_rad(),
                FRAC_PI_2,
            );
            if (grasp_yaw + by_rad).abs() > YAW_LIMIT_RAD {
                by_rad = -by_rad;
            }
            out.push(Choice::Rotate { block: i, by_rad });
            if from == Some(Surface::Table) {
                for side in [1.0, -1.0] {
                    let dist = self.rng.range(0.14, 0.18);
                    let b = scene.blocks()[i].pos_m;
                    let end = [b.x, b.y + side * (dist - 0.025)];
                    if l::TABLE_PLAY_AREA.shrink(-0.03).contains(end[0], end[1])
                        && self.clear_of_blocks(scene, end, i, 0.07)
                        && self.clear_path(scene, i, side)
                    {
                        out.push(Choice::Push {
                            block: i,
                            dy_m: side * dist,
                        });
                    }
                }
            }
        }
        out
    }

    /// Whether block `i` can be picked: nothing on top, and its place open to the gripper.
    fn reachable(&self, scene: &Scene, i: usize) -> bool {
        let b = scene.blocks()[i].pos_m;
        let covered =
            (0..l::BLOCKS.len()).any(|j| j != i && scene.support(j) == Some(Surface::Block(i)));
        if covered {
            return false;
        }
        let mut base = scene.support(i);
        let mut hops = 0;
        while let Some(Surface::Block(j)) = base {
            base = scene.support(j);
            hops += 1;
            if hops > 3 {
                return false;
            }
        }
        match base {
            Some(Surface::DrawerInside) => {
                scene.drawer_m() >= 0.14 && b.x <= l::CABINET.min_m[0] - l::BLOCK_HALF_M - 0.01
            }
            Some(Surface::SliderFloor) => {
                (b.y - l::slider_door_y(scene.slider_m())).abs()
                    > l::SLIDER_DOOR_WIDTH_M / 2.0 + l::BLOCK_HALF_M + 0.01
            }
            Some(_) => true,
            None => false,
        }
    }

    fn clear_of_blocks(&self, scene: &Scene, xy: [f64; 2], except: usize, min_m: f64) -> bool {
        scene.blocks().iter().enumerate().all(|(j, b)| {
            j == except
                || ((b.pos_m.x - xy[0]).powi(2) + (b.pos_m.y - xy[1]).powi(2)).sqrt() >= min_m
        })
    }

    /// No other block in the strip a push of block `i` along `side`·y sweeps.
    fn clear_path(&self, scene: &Scene, i: usize, side: f64) -> bool {
        let b = scene.blocks()[i].pos_m;
        scene.blocks().iter().enumerate().all(|(j, o)| {
            let dy = side * (o.pos_m.y - b.y);
            j == i || (o.pos_m.x - b.x).abs() > 0.07 || !(-0.07..=0.26).contains(&dy)
        })
    }

    /// A free spot for block `i` on `surface`, if the operator can find one.
    fn free_spot(&mut self, scene: &Scene, surface: Surface, i: usize) -> Option<[f64; 2]> {
        let area: Rect = match surface {
            Surface::Table => l::TABLE_PLAY_AREA,
            Surface::DrawerTop => l::DRAWER_TOP_PLAY_AREA,
            Surface::DrawerInside => {
                if scene.drawer_m() < 0.14 {
                    return None;
                }
                let inner = l::drawer_inner(scene.drawer_m()).shrink(l::BLOCK_HALF_M + 0.01);
                Rect::new(
                    inner.min_m[0],
                    inner.min_m[1],
                    inner.max_m[0].min(l::CABINET.min_m[0] - l::BLOCK_HALF_M - 0.015),
                    inner.max_m[1],
                )
            }
            Surface::SliderFloor => l::SLIDER_PLAY_AREA,
            Surface::Container => {
                l::CONTAINER_RECT.shrink(l::CONTAINER_WALL_M + l::BLOCK_HALF_M + 0.01)
            }
            Surface::Block(_) => return None,
        };
        if area.min_m[0] >= area.max_m[0] || area.min_m[1] >= area.max_m[1] {
            return None;
        }
        let door_y = l::slider_door_y(scene.slider_m());
        for _ in 0..30 {
            let xy = [
                self.rng.range(area.min_m[0], area.max_m[0]),
                self.rng.range(area.min_m[1], area.max_m[1]),
            ];
            if surface == Surface::SliderFloor
                && (xy[1] - door_y).abs() <= l::SLIDER_DOOR_WIDTH_M / 2.0 + l::BLOCK_HALF_M + 0.015
            {
                continue;
            }
            if self.clear_of_blocks(scene, xy, i, 0.075) {
                return Some(xy);
            }
        }
        None
    }

    fn surface_top(scene: &Scene, surface: Surface) -> f64 {
        match surface {
            Surface::Table => 0.0,
            Surface::DrawerTop => l::CABINET_TOP_Z_M,
            Surface::DrawerInside => l::DRAWER_FLOOR_Z_M,
            Surface::SliderFloor => l::SLIDER_FLOOR_Z_M,
            Surface::Container => l::CONTAINER_FLOOR_Z_M,
            Surface::Block(j) => scene.blocks()[j].pos_m.z + l::BLOCK_HALF_M,
        }
    }

    fn execute(
        &mut self,
        choice: &Choice,
        scene: &Scene,
        acts: &mut Vec<Act>,
        at: &mut Isometry3<f64>,
    ) {
        match *choice {
            Choice::Drawer { to_m } => {
                let h = l::drawer_handle(scene.drawer_m());
                let yaw = Self::choose_yaw(tcp_yaw(&at.rotation), FRAC_PI_2, PI);
                self.handle_move(acts, at, h, yaw, [-(to_m - scene.drawer_m()), 0.0]);
            }
            Choice::Slider { to_m } => {
                let h = l::slider_handle(scene.slider_m());
                let yaw = Self::choose_yaw(tcp_yaw(&at.rotation), 0.0, PI);
                self.handle_move(acts, at, h, yaw, [0.0, to_m - scene.slider_m()]);
            }
            Choice::Button(k) => {
                let [x, y] = l::BUTTON_XY_M[k];
                let yaw = tcp_yaw(&at.rotation).clamp(-YAW_LIMIT_RAD, YAW_LIMIT_RAD);
                Self::trigger(acts, true);
                let z = l::BUTTON_REST_TOP_Z_M;
                self.travel(acts, at, pose_at([x, y, z + 0.07], yaw));
                let depth = self.rng.range(0.0095, 0.012);
                self.go(acts, at, pose_at([x, y, z - depth], yaw));
                self.wait(acts, 0.05, 0.3);
                self.go(acts, at, pose_at([x, y, z + 0.07], yaw));
                Self::trigger(acts, false);
            }
            Choice::PickPlace { block, to, xy } => {
                let yaw = self.pick(scene, block, acts, at);
                let top = Self::surface_top(scene, to);
                self.place(acts, at, [xy[0], xy[1], top], yaw);
            }
            Choice::Stack { block, on } => {
                let yaw = self.pick(scene, block, acts, at);
                let o = scene.blocks()[on];
                let top = Self::surface_top(scene, Surface::Block(on));
                // Align with the lower block's faces so the stack looks deliberate.
                let yaw = yaw + wrap(o.yaw_rad() - yaw, FRAC_PI_2);
                self.place(acts, at, [o.pos_m.x, o.pos_m.y, top], yaw);
            }
            Choice::Rotate { block, by_rad } => {
                let yaw = self.pick(scene, block, acts, at);
                let by = if (yaw + by_rad).abs() > YAW_LIMIT_RAD {
                    -by_rad
                } else {
                    by_rad
                };
                let b = scene.blocks()[block].pos_m;
                let p = at.translation.vector;
                self.go(acts, at, pose_at([p.x, p.y, p.z], yaw + by));
                let top = b.z - l::BLOCK_HALF_M;
                self.place(acts, at, [b.x, b.y, top], yaw + by);
            }
            Choice::Push { block, dy_m } => {
                let b = scene.blocks()[block].pos_m;
                let side = dy_m.signum();
                let yaw = tcp_yaw(&at.rotation).clamp(-YAW_LIMIT_RAD, YAW_LIMIT_RAD);
                let start_y = b.y - side * 0.06;
                let low = b.z - l::BLOCK_HALF_M + 0.012;
                Self::trigger(acts, true);
                self.travel(acts, at, pose_at([b.x, start_y, b.z + 0.08], yaw));
                self.go(acts, at, pose_at([b.x, start_y, low], yaw));
                self.wait(acts, 0.1, 0.4);
                self.go(acts, at, pose_at([b.x, start_y + dy_m, low], yaw));
                self.go(acts, at, pose_at([b.x, start_y + dy_m, b.z + 0.08], yaw));
                Self::trigger(acts, false);
            }
        }
    }

    /// Grasp a handle at `h`, move it by `delta` (x, y), let go, back off.
    fn handle_move(
        &mut self,
        acts: &mut Vec<Act>,
        at: &mut Isometry3<f64>,
        h: [f64; 3],
        yaw: f64,
        delta: [f64; 2],
    ) {
        self.travel(acts, at, pose_at([h[0], h[1], h[2] + 0.08], yaw));
        self.go(acts, at, pose_at(h, yaw));
        self.wait(acts, 0.1, 0.3);
        Self::trigger(acts, true);
        self.wait(acts, 0.6, 0.9);
        let end = [h[0] + delta[0], h[1] + delta[1], h[2]];
        self.go(acts, at, pose_at(end, yaw));
        self.wait(acts, 0.1, 0.3);
        Self::trigger(acts, false);
        self.wait(acts, 0.5, 0.8);
        self.go(acts, at, pose_at([end[0], end[1], end[2] + 0.08], yaw));
    }

    /// Approach, (perhaps miss first,) grasp and lift block `i`; returns the grasp yaw.
    fn pick(
        &mut self,
        scene: &Scene,
        i: usize,
        acts: &mut Vec<Act>,
        at: &mut Isometry3<f64>,
    ) -> f64 {
        let b = scene.blocks()[i];
        let p = b.pos_m;
        let yaw = Self::choose_yaw(tcp_yaw(&at.rotation), b.yaw_rad(), FRAC_PI_2);
        self.travel(acts, at, pose_at([p.x, p.y, p.z + 0.09], yaw));
        if self.rng.chance(self.config.failed_grasp_probability) {
            let dir = self.rng.range(0.0, 2.0 * PI);
            let off = self.rng.range(0.025, 0.035);
            let miss = [p.x + off * dir.cos(), p.y + off * dir.sin(), p.z + 0.004];
            self.go(acts, at, pose_at(miss, yaw));
            Self::trigger(acts, true);
            self.wait(acts, 0.6, 1.0);
            Self::trigger(acts, false);
            self.wait(acts, 0.6, 0.9);
            self.go(acts, at, pose_at([p.x, p.y, p.z + 0.06], yaw));
        }
        self.go(acts, at, pose_at([p.x, p.y, p.z + 0.002], yaw));
        self.wait(acts, 0.1, 0.4);
        Self::trigger(acts, true);
        self.wait(acts, 0.4, 0.7);
        let lift = self.rng.range(0.07, 0.12);
        self.go(acts, at, pose_at([p.x, p.y, p.z + lift], yaw));
        yaw
    }

    /// Carry the held block over `(x, y)`, lower it onto the surface at `top_z`, let go.
    fn place(&mut self, acts: &mut Vec<Act>, at: &mut Isometry3<f64>, spot: [f64; 3], yaw: f64) {
        let [x, y, top] = spot;
        let z = top + l::BLOCK_HALF_M + 0.005;
        self.travel(acts, at, pose_at([x, y, z + 0.07], yaw));
        self.go(acts, at, pose_at([x, y, z], yaw));
        self.wait(acts, 0.1, 0.4);
        Self::trigger(acts, false);
        self.wait(acts, 0.5, 0.8);
        self.go(acts, at, pose_at([x, y, z + 0.08], yaw));
    }
}

/// A task the operator can set out to do.
#[derive(Debug, Clone, PartialEq)]
enum Choice {
    Drawer {
        to_m: f64,
    },
    Slider {
        to_m: f64,
    },
    Button(usize),
    PickPlace {
        block: usize,
        to: Surface,
        xy: [f64; 2],
    },
    Stack {
        block: usize,
        on: usize,
    },
    Rotate {
        block: usize,
        by_rad: f64,
    },
    Push {
        block: usize,
        dy_m: f64,
    },
}

impl Choice {
    /// How often a person picks this kind of task: manipulation of blocks dominates play.
    fn weight(&self) -> f64 {
        match self {
            Choice::Drawer { .. } | Choice::Slider { .. } => 2.0,
            Choice::Button(_) => 0.8,
            Choice::PickPlace { .. } => 0.5,
            Choice::Stack { .. } => 0.5,
            Choice::Rotate { .. } => 0.5,
            Choice::Push { .. } => 1.0,
        }
    }

    fn describe(&self) -> String {
        match self {
            Choice::Drawer { to_m } => format!("move the drawer to {to_m:.2} m"),
            Choice::Slider { to_m } => format!("move the sliding door to {to_m:.2} m"),
            Choice::Button(k) => format!("press {}", l::BUTTONS[*k]),
            Choice::PickPlace { block, to, .. } => {
                format!("pick {} and place it on {}", l::BLOCKS[*block], to.name())
            }
            Choice::Stack { block, on } => {
                format!("stack {} on {}", l::BLOCKS[*block], l::BLOCKS[*on])
            }
            Choice::Rotate { block, by_rad } => {
                format!(
                    "rotate {} by {:.0}°",
                    l::BLOCKS[*block],
                    by_rad.to_degrees()
                )
            }
            Choice::Push { block, dy_m } => {
                format!("push {} by {dy_m:+.2} m along y", l::BLOCKS[*block])
            }
        }
    }
}
