//! The task oracle: the 25 tasks of the seed paper's real-world results table, each a predicate
//! over (start state, current state), as CALVIN's task definitions are.
//!
//! Tasks are about *a* block, not a named one (the paper's "lift the block from the table"):
//! a block task holds when any block satisfies it. Thresholds follow CALVIN's
//! `playtable_tasks.yaml` where it has the task, with left/right along the robot's y axis:
//!
//! | task | holds when |
//! |---|---|
//! | `lift_block_<surface>` | a block that rested on `<surface>` at the start is in the gripper and ≥ 5 cm higher (3 cm from the slider, whose door limits the height) |
//! | `place_block_<surface>` | a block that did not rest on `<surface>` at the start rests on it now, released |
//! | `stack_blocks` | a block that did not stand on a block stands on one now, released |
//! | `unstack_blocks` | a block that stood on another no longer does |
//! | `rotate_block_left` / `_right` | a released block's yaw changed by ≥ +60° / ≤ −60° while it moved < 10 cm |
//! | `push_block_left` / `_right` | a block not in the gripper at either end moved ≥ 10 cm along +y / −y, on the same surface |
//! | `open_drawer` / `close_drawer` | the drawer opened / closed by ≥ 12 cm |
//! | `move_slider_left` / `_right` | the door moved ≥ 15 cm along +y / −y |
//! | `turn_on_<colour>_light` / `turn_off_…` | the light was off / on at the start and is on / off now |
//!
//! `<surface>` is `table`, `drawer_top`, `drawer` (inside), `slider` or `container`.
//!
//! Like CALVIN's, the predicates see only the two states, not the path between them: a
//! pick-and-place that ends 10 cm to the side on the same surface also counts as a push.

use crate::layout as l;
use crate::scene::{Scene, Surface, wrap};

pub const LIFT_M: f64 = 0.05;
pub const LIFT_FROM_SLIDER_M: f64 = 0.03;
pub const ROTATE_RAD: f64 = 60.0 * std::f64::consts::PI / 180.0;
pub const ROTATE_MAX_SHIFT_M: f64 = 0.10;
pub const PUSH_M: f64 = 0.10;
pub const PUSH_MAX_DZ_M: f64 = 0.01;
pub const DRAWER_M: f64 = 0.12;
pub const SLIDER_M: f64 = 0.15;

/// Where a block can be lifted from or placed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Place {
    Table,
    DrawerTop,
    Drawer,
    Slider,
    Container,
}

impl Place {
    pub const ALL: [Place; 5] = [
        Place::Table,
        Place::DrawerTop,
        Place::Drawer,
        Place::Slider,
        Place::Container,
    ];

    fn surface(self) -> Surface {
        match self {
            Place::Table => Surface::Table,
            Place::DrawerTop => Surface::DrawerTop,
            Place::Drawer => Surface::DrawerInside,
            Place::Slider => Surface::SliderFloor,
            Place::Container => Surface::Container,
        }
    }

    pub fn of(surface: Surface) -> Option<Place> {
        Place::ALL.into_iter().find(|p| p.surface() == surface)
    }

    fn key(self) -> &'static str {
        match self {
            Place::Table => "table",
            Place::DrawerTop => "drawer_top",
            Place::Drawer => "drawer",
            Place::Slider => "slider",
            Place::Container => "container",
        }
    }
}

/// Left is +y, right is −y (the robot's view).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Side {
    Left,
    Right,
}

impl Side {
    fn sign(self) -> f64 {
        match self {
            Side::Left => 1.0,
            Side::Right => -1.0,
        }
    }

    fn key(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
}

/// One of the 25 tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Task {
    Lift(Place),
    /// Placing on the table is not one of the paper's tasks.
    PlaceOn(Place),
    Stack,
    Unstack,
    Rotate(Side),
    Push(Side),
    OpenDrawer,
    CloseDrawer,
    MoveSlider(Side),
    /// Light index into [`l::LIGHTS`], and whether it is turned on.
    Light {
        light: usize,
        on: bool,
    },
}

impl Task {
    /// The 25 tasks, in the order of the paper's table.
    pub fn all() -> Vec<Task> {
        let mut t = vec![
            Task::Lift(Place::DrawerTop),
            Task::Lift(Place::Drawer),
            Task::Lift(Place::Slider),
            Task::Lift(Place::Container),
            Task::Lift(Place::Table),
            Task::PlaceOn(Place::DrawerTop),
            Task::PlaceOn(Place::Drawer),
            Task::PlaceOn(Place::Slider),
            Task::PlaceOn(Place::Container),
            Task::Stack,
            Task::Unstack,
            Task::Rotate(Side::Left),
            Task::Rotate(Side::Right),
            Task::Push(Side::Left),
            Task::Push(Side::Right),
            Task::CloseDrawer,
            Task::OpenDrawer,
            Task::MoveSlider(Side::Left),
            Task::MoveSlider(Side::Right),
        ];
        for light in 0..l::LIGHTS.len() {
            t.push(Task::Light { light, on: true });
            t.push(Task::Light { light, on: false });
        }
        t
    }

    /// Stable snake_case name, e.g. `lift_block_drawer_top`, `turn_on_green_light`.
    pub fn name(&self) -> String {
        match self {
            Task::Lift(p) => format!("lift_block_{}", p.key()),
            Task::PlaceOn(p) => format!("place_block_{}", p.key()),
            Task::Stack => "stack_blocks".into(),
            Task::Unstack => "unstack_blocks".into(),
            Task::Rotate(s) => format!("rotate_block_{}", s.key()),
            Task::Push(s) => format!("push_block_{}", s.key()),
            Task::OpenDrawer => "open_drawer".into(),
            Task::CloseDrawer => "close_drawer".into(),
            Task::MoveSlider(s) => format!("move_slider_{}", s.key()),
            Task::Light { light, on } => format!(
                "turn_{}_{}_light",
                if *on { "on" } else { "off" },
                l::LIGHTS.get(*light).copied().unwrap_or("unknown")
            ),
        }
    }

    pub fn from_name(name: &str) -> Option<Task> {
        Task::all().into_iter().find(|t| t.name() == name)
    }
}

/// What the oracle looks at in one state.
#[derive(Debug, Clone, PartialEq)]
pub struct Facts {
    pub blocks: Vec<BlockFacts>,
    pub drawer_m: f64,
    pub slider_m: f64,
    pub lights_on: [bool; 3],
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlockFacts {
    pub pos_m: [f64; 3],
    pub yaw_rad: f64,
    pub grasped: bool,
    /// What it rests on; `None` while in the gripper (or in mid-air).
    pub support: Option<Surface>,
}

impl Facts {
    pub fn of(scene: &Scene) -> Self {
        let blocks = scene
            .blocks()
            .iter()
            .enumerate()
            .map(|(i, b)| BlockFacts {
                pos_m: [b.pos_m.x, b.pos_m.y, b.pos_m.z],
                yaw_rad: b.yaw_rad(),
                grasped: scene.grasp() == Some(crate::scene::Grasp::Block(i)),
                support: scene.support(i),
            })
            .collect();
        Self {
            blocks,
            drawer_m: scene.drawer_m(),
            slider_m: scene.slider_m(),
            lights_on: *scene.lights_on(),
        }
    }
}

fn stands_on_block(s: Option<Surface>) -> bool {
    matches!(s, Some(Surface::Block(_)))
}

/// Whether `task` holds between `start` and `now`.
pub fn holds(task: Task, start: &Facts, now: &Facts) -> bool {
    let pairs = || start.blocks.iter().zip(&now.blocks);
    match task {
        Task::Lift(place) => {
            let lift = if place == Place::Slider {
                LIFT_FROM_SLIDER_M
            } else {
                LIFT_M
            };
            pairs().any(|(a, b)| {
                a.support == Some(place.surface()) && b.grasped && b.pos_m[2] - a.pos_m[2] >= lift
            })
        }
        Task::PlaceOn(place) => pairs()
            .any(|(a, b)| a.support != Some(place.surface()) && b.support == Some(place.surface())),
        Task::Stack => {
            pairs().any(|(a, b)| !stands_on_block(a.support) && stands_on_block(b.support))
        }
        Task::Unstack => pairs().any(|(a, b)| match a.support {
            Some(Surface::Block(j)) => b.support != Some(Surface::Block(j)),
            _ => false,
        }),
        Task::Rotate(side) => pairs().any(|(a, b)| {
            let dyaw = wrap(b.yaw_rad - a.yaw_rad, std::f64::consts::TAU);
            let shift =
                ((b.pos_m[0] - a.pos_m[0]).powi(2) + (b.pos_m[1] - a.pos_m[1]).powi(2)).sqrt();
            !b.grasped
                && b.support.is_some()
                && side.sign() * dyaw >= ROTATE_RAD
                && shift < ROTATE_MAX_SHIFT_M
        }),
        Task::Push(side) => pairs().any(|(a, b)| {
            !a.grasped
                && !b.grasped
                && a.support.is_some()
                && a.support == b.support
                && (b.pos_m[2] - a.pos_m[2]).abs() < PUSH_MAX_DZ_M
                && side.sign() * (b.pos_m[1] - a.pos_m[1]) >= PUSH_M
        }),
        Task::OpenDrawer => now.drawer_m - start.drawer_m >= DRAWER_M,
        Task::CloseDrawer => start.drawer_m - now.drawer_m >= DRAWER_M,
        Task::MoveSlider(side) => side.sign() * (now.slider_m - start.slider_m) >= SLIDER_M,
        Task::Light { light, on } => match (start.lights_on.get(light), now.lights_on.get(light)) {
            (Some(&a), Some(&b)) => a != on && b == on,
            _ => false,
        },
    }
}

/// Every task that holds between `start` and `now`, in [`Task::all`] order.
pub fn completed(start: &Facts, now: &Facts) -> Vec<Task> {
    Task::all()
        .into_iter()
        .filter(|&t| holds(t, start, now))
        .collect()
}
