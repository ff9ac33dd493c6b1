//! The play table's geometry: where everything is, in the robot base frame (metres, z up,
//! x forward away from the robot, y left; the table top is z = 0).
//!
//! One place for every dimension, so the interaction rules ([`crate::scene`]), the renderer's
//! boxes ([`crate::cameras`]), the oracle's surfaces and the operator's plans agree. Modelled on
//! the seed paper's real play table: a desk with a drawer and three LED buttons on top, a wooden
//! base with a sliding door, three coloured blocks and a plastic container.
//!
//! ```text
//!              y (left)
//!              ^
//!   0.40  +----------+      drawer cabinet  x 0.52–0.78, y 0.10–0.40, top z 0.12
//!         | buttons  |      (drawer opens toward the robot, −x, 0–0.2 m)
//!   0.10  +----------+
//!     table area x 0.28–0.50, y −0.16–0.06
//!   0.00  +----------+      slider base     x 0.55–0.78, y −0.45–0.00, floor z 0.03
//!         |  door ↔  |      (door slides along +y, 0–0.3 m)
//!  −0.45  +----------+
//!   robot ──────────────────> x
//!      container x 0.28–0.42, y −0.37–−0.23
//! ```

/// Edge length of the three cubic blocks.
pub const BLOCK_SIZE_M: f64 = 0.05;
pub const BLOCK_HALF_M: f64 = BLOCK_SIZE_M / 2.0;
/// Block names, in `SceneState.objects` order (the container follows them).
pub const BLOCKS: [&str; 3] = ["block_red", "block_green", "block_blue"];
pub const CONTAINER: &str = "container";
/// Buttons and their LEDs, in `SceneState` order.
pub const BUTTONS: [&str; 3] = ["button_red", "button_green", "button_blue"];
pub const LIGHTS: [&str; 3] = ["red", "green", "blue"];
pub const DRAWER_JOINT: &str = "drawer";
pub const SLIDER_JOINT: &str = "slider";
pub const DRAWER_HANDLE: &str = "drawer_handle";
pub const SLIDER_HANDLE: &str = "slider_handle";

/// Travel of the drawer (toward the robot, −x) and of the sliding door (+y).
pub const DRAWER_TRAVEL_M: f64 = 0.2;
pub const SLIDER_TRAVEL_M: f64 = 0.3;

/// An axis-aligned rectangle in the xy plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    pub min_m: [f64; 2],
    pub max_m: [f64; 2],
}

impl Rect {
    pub const fn new(x0: f64, y0: f64, x1: f64, y1: f64) -> Self {
        Self {
            min_m: [x0, y0],
            max_m: [x1, y1],
        }
    }

    pub fn contains(&self, x: f64, y: f64) -> bool {
        x >= self.min_m[0] && x <= self.max_m[0] && y >= self.min_m[1] && y <= self.max_m[1]
    }

    /// The rectangle shrunk by `margin` on every side.
    pub fn shrink(&self, margin: f64) -> Rect {
        Rect::new(
            self.min_m[0] + margin,
            self.min_m[1] + margin,
            self.max_m[0] - margin,
            self.max_m[1] - margin,
        )
    }

    pub fn center(&self) -> [f64; 2] {
        [
            (self.min_m[0] + self.max_m[0]) / 2.0,
            (self.min_m[1] + self.max_m[1]) / 2.0,
        ]
    }
}

/// The table top.
pub const TABLE: Rect = Rect::new(0.05, -0.75, 1.0, 0.75);
/// Where the operator puts blocks on the table: clear of the open drawer and the container.
pub const TABLE_PLAY_AREA: Rect = Rect::new(0.28, -0.16, 0.50, 0.06);

/// Drawer cabinet (the desk whose top holds the buttons).
pub const CABINET: Rect = Rect::new(0.52, 0.10, 0.78, 0.40);
pub const CABINET_TOP_Z_M: f64 = 0.12;
pub const CABINET_PLATE_M: f64 = 0.02;
/// Where blocks go on the drawer top: in front of the buttons.
pub const DRAWER_TOP_PLAY_AREA: Rect = Rect::new(0.55, 0.14, 0.63, 0.36);

/// The drawer's box when closed; it moves by −`drawer` along x.
pub const DRAWER_CLOSED: Rect = Rect::new(0.53, 0.12, 0.77, 0.38);
pub const DRAWER_FLOOR_Z_M: f64 = 0.03;
pub const DRAWER_WALL_TOP_Z_M: f64 = 0.085;
/// The front panel's outer face when closed (flush with the cabinet front).
pub const DRAWER_FRONT_X_M: f64 = 0.52;
pub const DRAWER_FRONT_TOP_Z_M: f64 = 0.095;
/// Drawer handle: a bar along y in front of the panel, at `x = front − drawer − 0.025`.
pub const DRAWER_HANDLE_OFFSET_X_M: f64 = 0.025;
pub const DRAWER_HANDLE_Y_M: f64 = 0.25;
pub const DRAWER_HANDLE_Z_M: f64 = 0.06;
pub const DRAWER_HANDLE_LENGTH_M: f64 = 0.10;
pub const HANDLE_THICKNESS_M: f64 = 0.016;

/// Buttons on the cabinet top: centres, cap side, rest height of the cap's top and travel.
pub const BUTTON_XY_M: [[f64; 2]; 3] = [[0.71, 0.16], [0.71, 0.25], [0.71, 0.34]];
pub const BUTTON_SIDE_M: f64 = 0.04;
pub const BUTTON_REST_TOP_Z_M: f64 = CABINET_TOP_Z_M + 0.015;
pub const BUTTON_TRAVEL_M: f64 = 0.012;
/// Depression at which a press toggles the light (the press edge).
pub const BUTTON_TRIGGER_M: f64 = 0.008;

/// Wooden base of the sliding door: a floor blocks can be put on, a back panel and side posts,
/// and the door panel in a rail along its front edge.
pub const SLIDER_BASE: Rect = Rect::new(0.55, -0.45, 0.78, 0.0);
pub const SLIDER_FLOOR_Z_M: f64 = 0.03;
pub const SLIDER_BACK_TOP_Z_M: f64 = 0.20;
pub const SLIDER_DOOR_X_M: [f64; 2] = [0.55, 0.57];
pub const SLIDER_DOOR_WIDTH_M: f64 = 0.15;
pub const SLIDER_DOOR_TOP_Z_M: f64 = 0.16;
/// Door centre y at `slider = 0`; it moves by +`slider`.
pub const SLIDER_DOOR_Y0_M: f64 = -0.375;
/// Slider handle: a fin in front of the door, thin along y.
pub const SLIDER_HANDLE_X_M: f64 = 0.525;
pub const SLIDER_HANDLE_Z_M: f64 = 0.10;
pub const SLIDER_HANDLE_LENGTH_M: f64 = 0.05;
/// Where blocks can stand on the slider floor: behind the door's rail, inside the posts.
pub const SLIDER_PLAY_AREA: Rect = Rect::new(0.60, -0.42, 0.74, -0.03);

/// The plastic container: an open box, fixed on the table.
pub const CONTAINER_RECT: Rect = Rect::new(0.28, -0.37, 0.42, -0.23);
pub const CONTAINER_FLOOR_Z_M: f64 = 0.005;
pub const CONTAINER_WALL_TOP_Z_M: f64 = 0.055;
pub const CONTAINER_WALL_M: f64 = 0.006;

/// The open drawer's inner floor, at drawer position `drawer_m`.
pub fn drawer_inner(drawer_m: f64) -> Rect {
    let wall = 0.01;
    Rect::new(
        DRAWER_CLOSED.min_m[0] - drawer_m + wall,
        DRAWER_CLOSED.min_m[1] + wall,
        DRAWER_CLOSED.max_m[0] - drawer_m - wall,
        DRAWER_CLOSED.max_m[1] - wall,
    )
}

/// Centre of the drawer handle at drawer position `drawer_m`.
pub fn drawer_handle(drawer_m: f64) -> [f64; 3] {
    [
        DRAWER_FRONT_X_M - drawer_m - DRAWER_HANDLE_OFFSET_X_M,
        DRAWER_HANDLE_Y_M,
        DRAWER_HANDLE_Z_M,
    ]
}

/// Door centre y at slider position `slider_m`.
pub fn slider_door_y(slider_m: f64) -> f64 {
    SLIDER_DOOR_Y0_M + slider_m
}

/// Centre of the slider handle at slider position `slider_m`.
pub fn slider_handle(slider_m: f64) -> [f64; 3] {
    [
        SLIDER_HANDLE_X_M,
        slider_door_y(slider_m),
        SLIDER_HANDLE_Z_M,
    ]
}

/// Where the blocks start in a fresh scene: two on the table, one on the drawer top.
pub const BLOCK_START: [[f64; 3]; 3] = [
    [0.34, -0.08, BLOCK_HALF_M],
    [0.44, 0.0, BLOCK_HALF_M],
    [0.59, 0.30, CABINET_TOP_Z_M + BLOCK_HALF_M],
];
