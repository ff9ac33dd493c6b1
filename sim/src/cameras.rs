//! The two RGB-D cameras of the seed paper's hardware, and the scene as boxes for
//! [`crate::render`]: a static camera (150×200, like the Azure Kinect) looking at the table, and
//! a gripper camera (200×200, like the D435 on the hand) that moves with the end effector.
//!
//! Everything drawn is derived from the [`Scene`] alone (objects, joints, lights, TCP, gripper
//! width, arm joints), so a restored snapshot renders the same pixels. Images leave as Foxglove
//! messages: `rgb8` RawImage, `16UC1` depth in millimetres, a CameraCalibration with the
//! intrinsics, and the extrinsics as a FrameTransform (parent frame → optical frame).

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use taco_proto::camera::{Quaternion as FgQuaternion, Vector3 as FgVector3};
use taco_proto::{CameraCalibration, FrameTransform, RawImage};

use crate::ik;
use crate::layout as l;
use crate::render::{Camera, Cuboid, Intrinsics, Renderer, RgbdFrame};
use crate::scene::Scene;

pub const STATIC: &str = "static";
pub const GRIPPER: &str = "gripper";
/// The parent frames of the extrinsics.
pub use taco_proto::frames::{BASE_FRAME, TCP_FRAME, timestamp};

const BACKGROUND_RGB: [u8; 3] = [70, 72, 80];

/// Where a camera is mounted.
#[derive(Debug, Clone, PartialEq)]
pub enum Mount {
    /// Fixed in the robot base frame: `base_from_optical`.
    Base(Isometry3<f64>),
    /// On the hand: `tcp_from_optical`.
    Tcp(Isometry3<f64>),
}

/// One camera: name, intrinsics, mount.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraRig {
    pub name: &'static str,
    pub intrinsics: Intrinsics,
    pub mount: Mount,
}

impl CameraRig {
    /// The static camera: above and to the right of the robot, looking over the table at the
    /// drawer and the sliding door, whose fronts face the robot.
    pub fn static_camera() -> Self {
        let intrinsics = Intrinsics::from_vertical_fov(200, 150, 45f64.to_radians());
        let cam = Camera::look_at(
            intrinsics,
            Point3::new(0.05, -0.75, 0.85),
            Point3::new(0.52, 0.0, 0.04),
            Vector3::z(),
        );
        Self {
            name: STATIC,
            intrinsics,
            mount: Mount::Base(cam.base_from_optical),
        }
    }

    /// The gripper camera: on the hand, 8.5 cm beside and 9.5 cm above the fingertips, looking
    /// down past the fingers.
    pub fn gripper_camera() -> Self {
        let intrinsics = Intrinsics::from_vertical_fov(200, 200, 58f64.to_radians());
        // In the TCP frame z points out of the fingers (down, when the gripper points down).
        let cam = Camera::look_at(
            intrinsics,
            Point3::new(0.085, 0.0, -0.095),
            Point3::new(0.0, 0.0, 0.12),
            Vector3::x(),
        );
        Self {
            name: GRIPPER,
            intrinsics,
            mount: Mount::Tcp(cam.base_from_optical),
        }
    }

    /// Both cameras, static first.
    pub fn both() -> [CameraRig; 2] {
        [Self::static_camera(), Self::gripper_camera()]
    }

    pub fn frame_id(&self) -> String {
        format!("{}_optical", self.name)
    }

    /// The camera at the given TCP pose.
    pub fn camera(&self, base_from_tcp: &Isometry3<f64>) -> Camera {
        let base_from_optical = match &self.mount {
            Mount::Base(p) => *p,
            Mount::Tcp(p) => base_from_tcp * p,
        };
        Camera {
            intrinsics: self.intrinsics,
            base_from_optical,
            near_m: 0.01,
            far_m: 5.0,
        }
    }

    /// `foxglove.CameraCalibration`: intrinsics, no distortion (the sim's lens is ideal).
    pub fn calibration(&self, stamp_ns: u64) -> CameraCalibration {
        let i = &self.intrinsics;
        CameraCalibration {
            timestamp: Some(timestamp(stamp_ns)),
            frame_id: self.frame_id(),
            width: i.width,
            height: i.height,
            distortion_model: "plumb_bob".into(),
            d: vec![0.0; 5],
            k: i.k().to_vec(),
            r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: i.p().to_vec(),
        }
    }

    /// The extrinsics as `foxglove.FrameTransform`: base (static camera) or TCP (gripper
    /// camera) from the optical frame.
    pub fn extrinsics(&self, stamp_ns: u64) -> FrameTransform {
        let (parent, pose) = match &self.mount {
            Mount::Base(p) => (BASE_FRAME, p),
            Mount::Tcp(p) => (TCP_FRAME, p),
        };
        let t = pose.translation.vector;
        let q = pose.rotation.quaternion();
        FrameTransform {
            timestamp: Some(timestamp(stamp_ns)),
            parent_frame_id: parent.into(),
            child_frame_id: self.frame_id(),
            translation: Some(FgVector3 {
                x: t.x,
                y: t.y,
                z: t.z,
            }),
            rotation: Some(FgQuaternion {
                x: q.i,
                y: q.j,
                z: q.k,
                w: q.w,
            }),
        }
    }
}

fn raw_image(
    frame: &RgbdFrame,
    frame_id: &str,
    stamp_ns: u64,
    encoding: &str,
    bytes_per_pixel: u32,
    data: Vec<u8>,
) -> RawImage {
    RawImage {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id: frame_id.into(),
        width: frame.width,
        height: frame.height,
        encoding: encoding.into(),
        step: frame.width * bytes_per_pixel,
        data: data.into(),
    }
}

/// The `rgb8` RawImage of a frame.
pub fn rgb_message(frame: &RgbdFrame, frame_id: &str, stamp_ns: u64) -> RawImage {
    raw_image(frame, frame_id, stamp_ns, "rgb8", 3, frame.rgb.clone())
}

/// The `16UC1` (little-endian, millimetres, 0 = no return) RawImage of a frame.
pub fn depth_message(frame: &RgbdFrame, frame_id: &str, stamp_ns: u64) -> RawImage {
    let mut data = Vec::with_capacity(frame.depth_mm.len() * 2);
    for d in &frame.depth_mm {
        data.extend_from_slice(&d.to_le_bytes());
    }
    raw_image(frame, frame_id, stamp_ns, "16UC1", 2, data)
}

/// Colours.
const WOOD: [u8; 3] = [196, 164, 120];
const DARK_WOOD: [u8; 3] = [140, 96, 58];
const CABINET_WHITE: [u8; 3] = [222, 222, 214];
const STEEL: [u8; 3] = [60, 60, 66];
const ROBOT_WHITE: [u8; 3] = [235, 235, 238];
const BLOCK_RGB: [[u8; 3]; 3] = [[205, 40, 40], [40, 170, 60], [40, 80, 205]];
const LED_ON: [[u8; 3]; 3] = [[255, 90, 80], [110, 255, 120], [110, 150, 255]];
const LED_OFF: [[u8; 3]; 3] = [[90, 30, 30], [30, 80, 35], [30, 40, 90]];

/// An axis-aligned box from its corners.
fn aabb(min: [f64; 3], max: [f64; 3], rgb: [u8; 3]) -> Cuboid {
    let c = Vector3::new(
        (min[0] + max[0]) / 2.0,
        (min[1] + max[1]) / 2.0,
        (min[2] + max[2]) / 2.0,
    );
    Cuboid {
        base_from_box: Isometry3::from_parts(Translation3::from(c), UnitQuaternion::identity()),
        half_extents_m: Vector3::new(
            (max[0] - min[0]).abs() / 2.0,
            (max[1] - min[1]).abs() / 2.0,
            (max[2] - min[2]).abs() / 2.0,
        ),
        rgb,
    }
}

fn oriented(pose: Isometry3<f64>, half: [f64; 3], rgb: [u8; 3]) -> Cuboid {
    Cuboid {
        base_from_box: pose,
        half_extents_m: Vector3::new(half[0], half[1], half[2]),
        rgb,
    }
}

/// A box of square section `side` from `a` to `b` (an arm link).
fn bar(a: Vector3<f64>, b: Vector3<f64>, side: f64, rgb: [u8; 3]) -> Option<Cuboid> {
    let d = b - a;
    let len = d.norm();
    if len < 1e-3 {
        return None;
    }
    let rot = UnitQuaternion::rotation_between(&Vector3::x(), &d).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI)
    });
    Some(oriented(
        Isometry3::from_parts(Translation3::from((a + b) / 2.0), rot),
        [len / 2.0, side / 2.0, side / 2.0],
        rgb,
    ))
}

/// The scene as boxes, appended to `out` (cleared first).
pub fn scene_cuboids(scene: &Scene, out: &mut Vec<Cuboid>) {
    out.clear();
    // Floor and table.
    out.push(aabb(
        [-1.5, -3.0, -0.80],
        [3.0, 3.0, -0.76],
        [110, 110, 116],
    ));
    let t = l::TABLE;
    out.push(aabb(
        [t.min_m[0], t.min_m[1], -0.04],
        [t.max_m[0], t.max_m[1], 0.0],
        WOOD,
    ));

    // Drawer cabinet: top, sides, back, bottom.
    let c = l::CABINET;
    let p = l::CABINET_PLATE_M;
    let top = l::CABINET_TOP_Z_M;
    out.push(aabb(
        [c.min_m[0], c.min_m[1], top - p],
        [c.max_m[0], c.max_m[1], top],
        CABINET_WHITE,
    ));
    out.push(aabb(
        [c.min_m[0], c.min_m[1], 0.0],
        [c.max_m[0], c.min_m[1] + p, top - p],
        CABINET_WHITE,
    ));
    out.push(aabb(
        [c.min_m[0], c.max_m[1] - p, 0.0],
        [c.max_m[0], c.max_m[1], top - p],
        CABINET_WHITE,
    ));
    out.push(aabb(
        [c.max_m[0] - p, c.min_m[1], 0.0],
        [c.max_m[0], c.max_m[1], top - p],
        CABINET_WHITE,
    ));
    out.push(aabb(
        [c.min_m[0], c.min_m[1], 0.0],
        [c.max_m[0], c.max_m[1], 0.015],
        CABINET_WHITE,
    ));

    // Drawer, moved toward the robot by its joint.
    let d = scene.drawer_m();
    let dc = l::DRAWER_CLOSED;
    let (x0, x1) = (dc.min_m[0] - d, dc.max_m[0] - d);
    let (y0, y1) = (dc.min_m[1], dc.max_m[1]);
    let floor = l::DRAWER_FLOOR_Z_M;
    let wall_top = l::DRAWER_WALL_TOP_Z_M;
    out.push(aabb([x0, y0, floor - 0.01], [x1, y1, floor], WOOD));
    out.push(aabb([x0, y0, floor], [x1, y0 + 0.01, wall_top], WOOD));
    out.push(aabb([x0, y1 - 0.01, floor], [x1, y1, wall_top], WOOD));
    out.push(aabb([x1 - 0.01, y0, floor], [x1, y1, wall_top], WOOD));
    let front = l::DRAWER_FRONT_X_M - d;
    out.push(aabb(
        [front, c.min_m[1] + 0.005, 0.017],
        [front + 0.012, c.max_m[1] - 0.005, l::DRAWER_FRONT_TOP_Z_M],
        WOOD,
    ));
    let h = l::drawer_handle(d);
    out.push(oriented(
        Isometry3::translation(h[0], h[1], h[2]),
        [
            l::HANDLE_THICKNESS_M / 2.0,
            l::DRAWER_HANDLE_LENGTH_M / 2.0,
            l::HANDLE_THICKNESS_M / 2.0,
        ],
        STEEL,
    ));
    out.push(aabb(
        [h[0], h[1] - 0.04, h[2] - 0.005],
        [front, h[1] - 0.03, h[2] + 0.005],
        STEEL,
    ));
    out.push(aabb(
        [h[0], h[1] + 0.03, h[2] - 0.005],
        [front, h[1] + 0.04, h[2] + 0.005],
        STEEL,
    ));

    // Buttons (caps sink by their depression) and their LEDs.
    for k in 0..3 {
        let [bx, by] = l::BUTTON_XY_M[k];
        let s = l::BUTTON_SIDE_M / 2.0;
        let cap_top = l::BUTTON_REST_TOP_Z_M - scene.button_depth_m()[k];
        out.push(aabb(
            [bx - s, by - s, top],
            [bx + s, by + s, cap_top],
            BLOCK_RGB[k],
        ));
        let led = if scene.lights_on()[k] {
            LED_ON[k]
        } else {
            LED_OFF[k]
        };
        out.push(aabb(
            [bx + 0.03, by - 0.01, top],
            [bx + 0.05, by + 0.01, top + 0.008],
            led,
        ));
    }

    // Slider: floor, back panel, side posts, rail, door and its handle.
    let sb = l::SLIDER_BASE;
    let back_top = l::SLIDER_BACK_TOP_Z_M;
    let sf = l::SLIDER_FLOOR_Z_M;
    out.push(aabb(
        [sb.min_m[0], sb.min_m[1], 0.0],
        [sb.max_m[0], sb.max_m[1], sf],
        DARK_WOOD,
    ));
    out.push(aabb(
        [sb.max_m[0] - 0.02, sb.min_m[1], sf],
        [sb.max_m[0], sb.max_m[1], back_top],
        DARK_WOOD,
    ));
    out.push(aabb(
        [sb.min_m[0], sb.min_m[1], sf],
        [sb.max_m[0], sb.min_m[1] + 0.02, back_top],
        DARK_WOOD,
    ));
    out.push(aabb(
        [sb.min_m[0], sb.max_m[1] - 0.02, sf],
        [sb.max_m[0], sb.max_m[1], back_top],
        DARK_WOOD,
    ));
    out.push(aabb(
        [sb.min_m[0], sb.min_m[1], back_top - 0.02],
        [sb.min_m[0] + 0.04, sb.max_m[1], back_top],
        DARK_WOOD,
    ));
    let door_y = l::slider_door_y(scene.slider_m());
    let [dx0, dx1] = l::SLIDER_DOOR_X_M;
    let w = l::SLIDER_DOOR_WIDTH_M / 2.0;
    out.push(aabb(
        [dx0, door_y - w, sf],
        [dx1, door_y + w, l::SLIDER_DOOR_TOP_Z_M],
        WOOD,
    ));
    let sh = l::slider_handle(scene.slider_m());
    out.push(oriented(
        Isometry3::translation(sh[0], sh[1], sh[2]),
        [
            l::SLIDER_HANDLE_LENGTH_M / 2.0,
            l::HANDLE_THICKNESS_M / 2.0,
            0.015,
        ],
        STEEL,
    ));

    // Container: floor and four walls.
    let cr = l::CONTAINER_RECT;
    let cw = l::CONTAINER_WALL_M;
    let ct = l::CONTAINER_WALL_TOP_Z_M;
    let blue_grey = [120, 160, 200];
    out.push(aabb(
        [cr.min_m[0], cr.min_m[1], 0.0],
        [cr.max_m[0], cr.max_m[1], l::CONTAINER_FLOOR_Z_M],
        blue_grey,
    ));
    out.push(aabb(
        [cr.min_m[0], cr.min_m[1], 0.0],
        [cr.min_m[0] + cw, cr.max_m[1], ct],
        blue_grey,
    ));
    out.push(aabb(
        [cr.max_m[0] - cw, cr.min_m[1], 0.0],
        [cr.max_m[0], cr.max_m[1], ct],
        blue_grey,
    ));
    out.push(aabb(
        [cr.min_m[0], cr.min_m[1], 0.0],
        [cr.max_m[0], cr.min_m[1] + cw, ct],
        blue_grey,
    ));
    out.push(aabb(
        [cr.min_m[0], cr.max_m[1] - cw, 0.0],
        [cr.max_m[0], cr.max_m[1], ct],
        blue_grey,
    ));

    // Blocks, each with a pale mark on top off-centre so that its yaw shows in the images.
    for (k, b) in scene.blocks().iter().enumerate() {
        let pose = b.pose();
        out.push(oriented(pose, [l::BLOCK_HALF_M; 3], BLOCK_RGB[k]));
        out.push(oriented(
            pose * Isometry3::translation(0.01, 0.0, l::BLOCK_HALF_M + 0.001),
            [0.007, 0.016, 0.0015],
            [240, 240, 235],
        ));
    }

    // Arm: a pedestal and a bar between successive joint frames.
    out.push(aabb([-0.09, -0.09, 0.0], [0.09, 0.09, 0.12], ROBOT_WHITE));
    let frames = ik::link_frames(scene.robot().joints_rad());
    let mut prev = Vector3::new(0.0, 0.0, 0.12);
    for (i, f) in frames.iter().enumerate() {
        let o = f.translation.vector;
        let side = if i < 4 { 0.10 } else { 0.08 };
        if let Some(c) = bar(prev, o, side, ROBOT_WHITE) {
            out.push(c);
        }
        prev = o;
    }

    // Hand and fingers, in the TCP frame (z out of the fingers, fingers open along y).
    let tcp = *scene.base_from_tcp();
    let half_width = scene.robot().arm().gripper_width_m() / 2.0;
    out.push(oriented(
        tcp * Isometry3::translation(0.0, 0.0, -0.075),
        [0.025, 0.10, 0.03],
        ROBOT_WHITE,
    ));
    for side in [-1.0, 1.0] {
        out.push(oriented(
            tcp * Isometry3::translation(0.0, side * (half_width + 0.006), -0.0225),
            [0.01, 0.006, 0.0225],
            STEEL,
        ));
    }
}

/// Renders both cameras of a scene, reusing its buffers between ticks.
#[derive(Debug)]
pub struct Cameras {
    rigs: [CameraRig; 2],
    renderer: Renderer,
    cuboids: Vec<Cuboid>,
    frames: [RgbdFrame; 2],
}

impl Default for Cameras {
    fn default() -> Self {
        Self::new()
    }
}

impl Cameras {
    pub fn new() -> Self {
        let rigs = CameraRig::both();
        let frames = [
            RgbdFrame::new(rigs[0].intrinsics.width, rigs[0].intrinsics.height),
            RgbdFrame::new(rigs[1].intrinsics.width, rigs[1].intrinsics.height),
        ];
        Self {
            rigs,
            renderer: Renderer::new(),
            cuboids: Vec::with_capacity(64),
            frames,
        }
    }

    pub fn rigs(&self) -> &[CameraRig; 2] {
        &self.rigs
    }

    /// Builds the boxes of `scene` once; then [`Cameras::render_one`] draws each camera.
    pub fn prepare(&mut self, scene: &Scene) {
        scene_cuboids(scene, &mut self.cuboids);
    }

    /// Draws camera `index` (0 static, 1 gripper) of the prepared scene.
    pub fn render_one(&mut self, index: usize, scene: &Scene) -> &RgbdFrame {
        let index = index.min(1);
        let camera = self.rigs[index].camera(scene.base_from_tcp());
        self.renderer.render(
            &camera,
            &self.cuboids,
            BACKGROUND_RGB,
            &mut self.frames[index],
        );
        &self.frames[index]
    }

    /// Both frames of `scene`: static, gripper.
    pub fn render(&mut self, scene: &Scene) -> &[RgbdFrame; 2] {
        self.prepare(scene);
        self.render_one(0, scene);
        self.render_one(1, scene);
        &self.frames
    }

    pub fn frames(&self) -> &[RgbdFrame; 2] {
        &self.frames
    }
}

/// Why an image could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    #[error("cannot write {path}: {source}")]
    Io {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("cannot encode {path} as PNG: {source}")]
    Png {
        path: std::path::PathBuf,
        source: png::EncodingError,
    },
}

fn write_png(
    path: &std::path::Path,
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) -> Result<(), ImageError> {
    let io = |source| ImageError::Io {
        path: path.to_owned(),
        source,
    };
    let enc = |source| ImageError::Png {
        path: path.to_owned(),
        source,
    };
    let file = std::fs::File::create(path).map_err(io)?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    encoder.set_color(color);
    encoder.set_depth(depth);
    let mut writer = encoder.write_header().map_err(enc)?;
    writer.write_image_data(data).map_err(enc)?;
    writer.finish().map_err(enc)
}

/// Writes the colour image as an 8-bit RGB PNG.
pub fn write_rgb_png(path: &std::path::Path, frame: &RgbdFrame) -> Result<(), ImageError> {
    write_png(
        path,
        frame.width,
        frame.height,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &frame.rgb,
    )
}

/// Writes the depth image as a 16-bit greyscale PNG in millimetres (PNG stores big-endian).
pub fn write_depth_png(path: &std::path::Path, frame: &RgbdFrame) -> Result<(), ImageError> {
    let data: Vec<u8> = frame
        .depth_mm
        .iter()
        .flat_map(|d| d.to_be_bytes())
        .collect();
    write_png(
        path,
        frame.width,
        frame.height,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &data,
    )
}
