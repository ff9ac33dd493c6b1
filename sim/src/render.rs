//! CPU RGB-D rendering of box-only scenes for the simulated cameras.
//!
//! This module owns the flat-shaded z-buffer rasterizer that produces the
//! static camera's and the gripper camera's RGB-D images. The scenes are made
//! only of oriented boxes ([`Cuboid`]), so a tiny software rasterizer is enough
//! and keeps the simulator free of GPU, windowing and driver dependencies.
//!
//! Conventions, chosen to match what ROS / Foxglove consumers assume:
//! - Optical frame: z forward, x right, y down.
//! - Pixel coordinates follow OpenCV / ROS: the *centre* of pixel `(col, row)`
//!   is at image coordinates `(col, row)`, so the principal point of a centred
//!   camera is `((w - 1) / 2, (h - 1) / 2)`. A point projected with `K`
//!   ([`Intrinsics::k`]) lands in the pixel whose index is the rounded `(u, v)`.
//! - Depth is the optical-frame z (not the ray length) in millimetres, 0 meaning
//!   "no return".
//! - Lighting: one fixed directional light in the base frame; the unit vector
//!   *toward* the light is `normalize(0.3, 0.2, 1.0)` ([`TOWARD_LIGHT_BASE`]),
//!   i.e. from above and slightly in front (+x) and to the left (+y) of a robot
//!   facing +x. Faces get `rgb · (0.35 + 0.65 · max(0, n·l))`, with no distance
//!   term, so a face has exactly one colour.
//!
//! Determinism: no randomness, no threads, no time-dependence, and the
//! coverage decision is made in integer fixed point, so the same inputs give
//! the same bytes on every run.
//!
//! Robustness: invalid cuboids (non-finite pose or extents) are skipped, an
//! invalid camera or an empty image only clears the frame, and geometry behind
//! or around the camera is clipped in camera space before the perspective
//! divide, so nothing here panics.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};

mod raster;

use raster::{ClipPlanes, Target, draw_cuboid, isometry_is_finite, shade};

/// Unit vector pointing *toward* the light, in the base frame
/// (`normalize(0.3, 0.2, 1.0)`): light from above, slightly in front.
pub const TOWARD_LIGHT_BASE: [f64; 3] = [
    0.3 / 1.063_014_581_273_464_9,
    0.2 / 1.063_014_581_273_464_9,
    1.0 / 1.063_014_581_273_464_9,
];
/// Share of a face's colour that it keeps even when facing away from the light.
pub const AMBIENT: f64 = 0.35;
/// Share of a face's colour that scales with `max(0, n·l)`.
pub const DIFFUSE: f64 = 0.65;

/// Images wider or taller than this are not rasterized: keeping coordinates
/// small is what lets the edge functions run exactly in `i64` fixed point.
pub const MAX_IMAGE_SIDE_PX: u32 = 1 << 16;

/// Sub-pixel precision of the snapped vertex coordinates (1/256 px). Exact
/// integer edge functions are what make shared edges watertight.
const SUBPIXEL_BITS: u32 = 8;
const SUBPIXEL_SCALE: f64 = (1u32 << SUBPIXEL_BITS) as f64;
/// Geometry is also clipped to this many pixels beyond each image border, so
/// that nothing that reaches fixed point can overflow, whatever the scene.
const GUARD_BAND_PX: f64 = 8192.0;

/// An oriented box: centre pose in the world ("base") frame, half extents along its local axes, flat colour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cuboid {
    /// Pose of the box centre; the box's local axes are its edges' directions.
    pub base_from_box: Isometry3<f64>,
    /// Half the edge lengths along local x, y, z, metres (sign is ignored).
    pub half_extents_m: Vector3<f64>,
    /// Unlit colour; shading only ever darkens it.
    pub rgb: [u8; 3],
}

/// Pinhole intrinsics, pixels. Optical frame: z forward, x right, y down (ROS / Foxglove convention).
///
/// Pixel-centre convention: the centre of pixel `(col, row)` is at `(col, row)`
/// (OpenCV / ROS), i.e. `u = fx·x/z + cx` rounded is the column index.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Horizontal focal length, pixels.
    pub fx: f64,
    /// Vertical focal length, pixels.
    pub fy: f64,
    /// Principal point column, pixels (pixel centres at integers).
    pub cx: f64,
    /// Principal point row, pixels (pixel centres at integers).
    pub cy: f64,
}

impl Intrinsics {
    /// Square pixels, principal point at the image centre, given the VERTICAL
    /// field of view in radians.
    ///
    /// With pixel centres at integer coordinates the centre of the image is
    /// `((w - 1) / 2, (h - 1) / 2)`, and the field of view spans the outer
    /// edges of the first and last rows: `fy = (h / 2) / tan(fov_y / 2)`.
    pub fn from_vertical_fov(width: u32, height: u32, fov_y_rad: f64) -> Self {
        let f_px = 0.5 * f64::from(height) / (0.5 * fov_y_rad).tan();
        Self {
            width,
            height,
            fx: f_px,
            fy: f_px,
            cx: 0.5 * (f64::from(width) - 1.0),
            cy: 0.5 * (f64::from(height) - 1.0),
        }
    }

    /// Row-major 3x3 K, as foxglove CameraCalibration.k wants.
    pub fn k(&self) -> [f64; 9] {
        [
            self.fx, 0.0, self.cx, //
            0.0, self.fy, self.cy, //
            0.0, 0.0, 1.0,
        ]
    }

    /// Row-major 3x4 P = [K | 0].
    pub fn p(&self) -> [f64; 12] {
        [
            self.fx, 0.0, self.cx, 0.0, //
            0.0, self.fy, self.cy, 0.0, //
            0.0, 0.0, 1.0, 0.0,
        ]
    }

    /// Image coordinates `[u, v]` of a point given in the optical frame, or
    /// `None` when it is not in front of the camera. Same maths the rasterizer
    /// uses, so rounding the result gives the pixel the point is drawn in.
    pub fn project(&self, point_optical: &Point3<f64>) -> Option<[f64; 2]> {
        let z_m = point_optical.z;
        if z_m.is_nan() || z_m <= 0.0 {
            return None;
        }
        let uv = [
            self.fx * point_optical.x / z_m + self.cx,
            self.fy * point_optical.y / z_m + self.cy,
        ];
        uv.iter().all(|c| c.is_finite()).then_some(uv)
    }

    /// Only positive, finite focal lengths and a finite principal point give a
    /// projection the rasterizer can trust.
    fn is_valid(&self) -> bool {
        self.fx.is_finite()
            && self.fy.is_finite()
            && self.fx > 0.0
            && self.fy > 0.0
            && self.cx.is_finite()
            && self.cy.is_finite()
            // Principal points absurdly far outside the image would push the
            // guard band, and so the fixed-point range, without bound.
            && self.cx.abs() <= 4.0 * f64::from(MAX_IMAGE_SIDE_PX)
            && self.cy.abs() <= 4.0 * f64::from(MAX_IMAGE_SIDE_PX)
    }
}

/// A camera: intrinsics plus its optical frame in the base frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Projection and image size.
    pub intrinsics: Intrinsics,
    /// Pose of the optical frame (z forward, x right, y down).
    pub base_from_optical: Isometry3<f64>,
    /// Near clip plane distance along optical z, metres; must be > 0.
    pub near_m: f64,
    /// Far clip plane distance along optical z, metres; surfaces beyond it are
    /// not drawn at all (background colour, depth 0), like a depth sensor's
    /// maximum range, so RGB and depth always agree on what was hit.
    pub far_m: f64,
}

impl Camera {
    /// Default near plane: close enough for a gripper camera a few cm from objects.
    pub const DEFAULT_NEAR_M: f64 = 0.01;
    /// Default far plane: beyond the robot's workspace.
    pub const DEFAULT_FAR_M: f64 = 5.0;

    /// Optical frame of a camera at `eye` looking at `target`, with `up` (world) roughly up in the image (image y down = -up).
    /// Near 0.01 m, far 5 m.
    ///
    /// Degenerate inputs never panic: if `target == eye` the camera looks
    /// along base +x, and if `up` is parallel to the view direction another
    /// base axis is used as up.
    pub fn look_at(
        intrinsics: Intrinsics,
        eye: Point3<f64>,
        target: Point3<f64>,
        up: Vector3<f64>,
    ) -> Self {
        let finite = |v: &Vector3<f64>| v.iter().all(|c| c.is_finite());
        let z_axis = (target - eye)
            .try_normalize(1e-12)
            .filter(finite)
            .unwrap_or_else(Vector3::x);
        // Optical x = z × up points right when up is up in the image; try the
        // given up first, then base axes, so a valid frame always comes out.
        let x_axis = [up, Vector3::z(), Vector3::y(), Vector3::x()]
            .iter()
            .find_map(|candidate_up| {
                z_axis
                    .cross(candidate_up)
                    .try_normalize(1e-9)
                    .filter(finite)
            })
            .unwrap_or_else(Vector3::y);
        let y_axis = z_axis.cross(&x_axis);
        let rotation =
            Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x_axis, y_axis, z_axis]));
        Self {
            intrinsics,
            base_from_optical: Isometry3::from_parts(
                eye.coords.into(),
                UnitQuaternion::from_rotation_matrix(&rotation),
            ),
            near_m: Self::DEFAULT_NEAR_M,
            far_m: Self::DEFAULT_FAR_M,
        }
    }
}

/// One RGB-D image: rgb8 row-major (3 bytes/pixel), depth 16-bit millimetres of the optical-frame z (NOT ray length), 0 = no return (nothing hit, or beyond far_m, or the depth is over 65535 mm).
#[derive(Debug, Clone, PartialEq)]
pub struct RgbdFrame {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// `width · height · 3` bytes, row-major, R G B.
    pub rgb: Vec<u8>,
    /// `width · height` values, row-major, millimetres of optical z; 0 = no return.
    pub depth_mm: Vec<u16>,
}

impl RgbdFrame {
    /// A black frame with no returns.
    ///
    /// # Panics
    /// Like any `Vec`, if the buffers cannot be allocated.
    pub fn new(width: u32, height: u32) -> Self {
        let pixel_count = (width as usize).saturating_mul(height as usize);
        Self {
            width,
            height,
            rgb: vec![0; pixel_count.saturating_mul(3)],
            depth_mm: vec![0; pixel_count],
        }
    }
}

/// Reusable scratch buffers (z-buffer as f32 or f64) so a render allocates nothing after the first call.
#[derive(Debug, Default)]
pub struct Renderer {
    /// Optical z of the nearest surface drawn so far per pixel, metres;
    /// +inf = nothing yet. f32 is plenty for millimetre output below 65 m.
    z_buffer_m: Vec<f32>,
}

impl Renderer {
    /// Empty scratch buffers; they grow on the first render.
    pub fn new() -> Self {
        Self::default()
    }

    /// Clears to `background_rgb` / depth 0, then draws every cuboid. Resizes `frame` if its size differs from the camera's.
    ///
    /// Nothing is drawn (the frame is only cleared) when the camera is
    /// unusable: non-finite pose or intrinsics, non-positive focal lengths,
    /// `near_m <= 0` or `far_m <= near_m`. A camera with a side over
    /// [`MAX_IMAGE_SIDE_PX`] yields an empty 0×0 frame instead of an
    /// allocation that could not succeed.
    pub fn render(
        &mut self,
        camera: &Camera,
        cuboids: &[Cuboid],
        background_rgb: [u8; 3],
        frame: &mut RgbdFrame,
    ) {
        let intrinsics = &camera.intrinsics;
        // Refusing oversized images before allocating keeps the size
        // arithmetic below from overflowing, even on 32-bit targets.
        let fits = intrinsics.width <= MAX_IMAGE_SIDE_PX && intrinsics.height <= MAX_IMAGE_SIDE_PX;
        let pixel_count = (intrinsics.width as usize)
            .checked_mul(intrinsics.height as usize)
            .filter(|count| fits && count.checked_mul(3).is_some());
        let pixel_count = match pixel_count {
            Some(count) => {
                (frame.width, frame.height) = (intrinsics.width, intrinsics.height);
                count
            }
            None => {
                (frame.width, frame.height) = (0, 0);
                0
            }
        };
        // clear() + resize() reuses the allocation whenever it is big enough.
        frame.rgb.clear();
        frame.rgb.resize(pixel_count * 3, 0);
        for pixel in frame.rgb.chunks_exact_mut(3) {
            pixel.copy_from_slice(&background_rgb);
        }
        frame.depth_mm.clear();
        frame.depth_mm.resize(pixel_count, 0);
        self.z_buffer_m.clear();
        self.z_buffer_m.resize(pixel_count, f32::INFINITY);

        let camera_ok = pixel_count > 0
            && intrinsics.is_valid()
            && isometry_is_finite(&camera.base_from_optical)
            && camera.near_m.is_finite()
            && camera.near_m > 0.0
            && camera.far_m > camera.near_m;
        if !camera_ok {
            return;
        }

        let clip_planes = ClipPlanes::new(intrinsics, camera.near_m);
        let optical_from_base = camera.base_from_optical.inverse();
        let toward_light = Vector3::from(TOWARD_LIGHT_BASE);
        let mut target = Target {
            width: intrinsics.width as usize,
            height: intrinsics.height as usize,
            far_m: camera.far_m,
            rgb: &mut frame.rgb,
            z_buffer_m: &mut self.z_buffer_m,
        };

        for cuboid in cuboids {
            if !isometry_is_finite(&cuboid.base_from_box)
                || !cuboid.half_extents_m.iter().all(|h| h.is_finite())
            {
                continue;
            }
            draw_cuboid(
                cuboid,
                &optical_from_base,
                intrinsics,
                &clip_planes,
                &toward_light,
                &mut target,
            );
        }

        for (depth_mm, z_m) in frame.depth_mm.iter_mut().zip(&self.z_buffer_m) {
            // z > 0 here, so adding 0.5 and truncating is round-to-nearest
            // without a libm call per pixel. Untouched pixels hold +inf and
            // fail the range test, so they read 0 ("no return"), as do
            // surfaces beyond 65.535 m.
            let mm_plus_half = f64::from(*z_m) * 1000.0 + 0.5;
            *depth_mm = if mm_plus_half < f64::from(u16::MAX) + 1.0 {
                mm_plus_half as u16
            } else {
                0
            };
        }
    }
}

/// The slow reference: casts one ray per pixel centre against every box (slab test) and shades
/// the nearest hit like [`Renderer::render`]. It shares no code with the rasterizer beyond the
/// shading formula, which is what makes it useful to check the rasterizer (they must agree on
/// all but edge pixels) and as the benchmark's baseline.
pub fn raycast_reference(
    camera: &Camera,
    cuboids: &[Cuboid],
    background_rgb: [u8; 3],
    frame: &mut RgbdFrame,
) {
    let i = &camera.intrinsics;
    if frame.width != i.width || frame.height != i.height {
        *frame = RgbdFrame::new(i.width, i.height);
    }
    let light = Vector3::from(TOWARD_LIGHT_BASE);
    let origin = camera.base_from_optical.translation.vector;
    let boxes: Vec<(Isometry3<f64>, &Cuboid)> = cuboids
        .iter()
        .filter(|c| {
            isometry_is_finite(&c.base_from_box) && c.half_extents_m.iter().all(|h| h.is_finite())
        })
        .map(|c| (c.base_from_box.inverse(), c))
        .collect();
    for row in 0..i.height {
        for col in 0..i.width {
            let dir_optical = Vector3::new(
                (f64::from(col) - i.cx) / i.fx,
                (f64::from(row) - i.cy) / i.fy,
                1.0,
            );
            let dir = camera.base_from_optical.rotation * dir_optical;
            let mut best: Option<(f64, Vector3<f64>, [u8; 3])> = None;
            for (box_from_base, c) in &boxes {
                let o = box_from_base * Point3::from(origin);
                let d = box_from_base.rotation * dir;
                let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
                let mut axis = 0;
                let mut sign = 1.0;
                let mut hit = true;
                for a in 0..3 {
                    let h = c.half_extents_m[a];
                    if d[a].abs() < 1e-15 {
                        if o[a].abs() > h {
                            hit = false;
                            break;
                        }
                        continue;
                    }
                    let (mut ta, mut tb) = ((-h - o[a]) / d[a], (h - o[a]) / d[a]);
                    let mut s = -1.0;
                    if ta > tb {
                        std::mem::swap(&mut ta, &mut tb);
                        s = 1.0;
                    }
                    if ta > t0 {
                        t0 = ta;
                        axis = a;
                        sign = s;
                    }
                    t1 = t1.min(tb);
                }
                // Rays starting inside a box see nothing of it (its faces are back faces).
                if !hit || t0 > t1 || t0 <= 0.0 {
                    continue;
                }
                let z = t0; // dir_optical.z == 1, so t is the optical z.
                if z < camera.near_m || z > camera.far_m {
                    continue;
                }
                if best.is_none_or(|(bz, _, _)| z < bz) {
                    let mut n = Vector3::zeros();
                    n[axis] = sign;
                    best = Some((z, c.base_from_box.rotation * n, c.rgb));
                }
            }
            let p = (row * i.width + col) as usize;
            match best {
                Some((z, n, rgb)) => {
                    let shaded = shade(rgb, n.dot(&light));
                    frame.rgb[p * 3..p * 3 + 3].copy_from_slice(&shaded);
                    let mm = (z * 1000.0).round();
                    frame.depth_mm[p] = if mm <= f64::from(u16::MAX) {
                        mm as u16
                    } else {
                        0
                    };
                }
                None => {
                    frame.rgb[p * 3..p * 3 + 3].copy_from_slice(&background_rgb);
                    frame.depth_mm[p] = 0;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::raster::{ScreenVertex, draw_triangle};
    use super::*;
    use std::f64::consts::FRAC_PI_3;

    const BACKGROUND: [u8; 3] = [10, 20, 30];

    fn cube_at(centre: [f64; 3], half_m: [f64; 3], rgb: [u8; 3]) -> Cuboid {
        Cuboid {
            base_from_box: Isometry3::translation(centre[0], centre[1], centre[2]),
            half_extents_m: Vector3::from(half_m),
            rgb,
        }
    }

    /// Camera at the origin looking along base +x, base z up.
    fn forward_camera(width: u32, height: u32) -> Camera {
        Camera::look_at(
            Intrinsics::from_vertical_fov(width, height, FRAC_PI_3),
            Point3::origin(),
            Point3::new(1.0, 0.0, 0.0),
            Vector3::z(),
        )
    }

    fn render(camera: &Camera, cuboids: &[Cuboid]) -> RgbdFrame {
        let mut frame = RgbdFrame::new(0, 0);
        Renderer::new().render(camera, cuboids, BACKGROUND, &mut frame);
        frame
    }

    fn pixel_rgb(frame: &RgbdFrame, col: u32, row: u32) -> [u8; 3] {
        let i = (row * frame.width + col) as usize * 3;
        [frame.rgb[i], frame.rgb[i + 1], frame.rgb[i + 2]]
    }

    fn pixel_depth_mm(frame: &RgbdFrame, col: u32, row: u32) -> u16 {
        frame.depth_mm[(row * frame.width + col) as usize]
    }

    fn brightness(rgb: [u8; 3]) -> u32 {
        rgb.iter().map(|&c| u32::from(c)).sum()
    }

    #[test]
    fn cube_front_face_area_depth_and_background() {
        let camera = forward_camera(200, 200);
        let rgb = [200, 100, 50];
        let frame = render(&camera, &[cube_at([2.0, 0.0, 0.0], [0.5; 3], rgb)]);
        // Front face normal is base -x, away from the light: ambient only.
        let face_rgb = shade(rgb, -TOWARD_LIGHT_BASE[0]);
        let k = camera.intrinsics;
        let half_side_px = k.fx * 0.5 / 1.5;
        let expected_area_px = (2.0 * half_side_px).powi(2);
        let mut count = 0usize;
        for row in 0..frame.height {
            for col in 0..frame.width {
                let colour = pixel_rgb(&frame, col, row);
                if colour == face_rgb {
                    count += 1;
                }
                let outside = (f64::from(col) - k.cx).abs() > half_side_px + 1.0
                    || (f64::from(row) - k.cy).abs() > half_side_px + 1.0;
                if outside {
                    assert_eq!(colour, BACKGROUND, "pixel ({col}, {row})");
                    assert_eq!(pixel_depth_mm(&frame, col, row), 0);
                }
            }
        }
        let relative_error = (count as f64 - expected_area_px).abs() / expected_area_px;
        assert!(
            relative_error < 0.02,
            "{count} px vs {expected_area_px} expected"
        );
        let centre_mm = pixel_depth_mm(&frame, 100, 100);
        assert!(centre_mm.abs_diff(1500) <= 1, "centre depth {centre_mm}");
    }

    #[test]
    fn nearer_box_occludes_farther_box() {
        let camera = forward_camera(200, 200);
        let near_rgb = [250, 0, 0];
        let far_rgb = [0, 0, 250];
        let near_box = cube_at([1.5, 0.0, 0.0], [0.25; 3], near_rgb);
        let far_box = cube_at([3.5, 0.0, 0.0], [0.5, 1.0, 1.0], far_rgb);
        let near_face = shade(near_rgb, -TOWARD_LIGHT_BASE[0]);
        let far_face = shade(far_rgb, -TOWARD_LIGHT_BASE[0]);
        // Both draw orders must give the same picture.
        for scene in [[near_box, far_box], [far_box, near_box]] {
            let frame = render(&camera, &scene);
            assert_eq!(pixel_rgb(&frame, 100, 100), near_face);
            assert!(pixel_depth_mm(&frame, 100, 100).abs_diff(1250) <= 1);
            // Left of the near box (±35 px) but on the far one (±58 px).
            assert_eq!(pixel_rgb(&frame, 50, 100), far_face);
            assert!(pixel_depth_mm(&frame, 50, 100).abs_diff(3000) <= 1);
        }
    }

    #[test]
    fn floor_behind_camera_is_clipped_and_depth_grows_toward_horizon() {
        let camera = Camera::look_at(
            Intrinsics::from_vertical_fov(160, 120, FRAC_PI_3),
            Point3::new(0.0, 0.0, 1.0),
            Point3::new(2.0, 0.0, 0.0),
            Vector3::z(),
        );
        let floor = cube_at([0.0, 0.0, -0.05], [10.0, 10.0, 0.05], [90, 160, 90]);
        let frame = render(&camera, &[floor]);
        for col in 0..frame.width {
            let mut previous_mm = 0u16;
            let mut left_floor = false;
            for row in (0..frame.height).rev() {
                let depth_mm = pixel_depth_mm(&frame, col, row);
                if row >= frame.height / 2 {
                    assert_ne!(depth_mm, 0, "lower half uncovered at ({col}, {row})");
                }
                if depth_mm == 0 {
                    left_floor = true;
                    assert_eq!(pixel_rgb(&frame, col, row), BACKGROUND);
                } else {
                    assert!(!left_floor, "floor resumes above a gap at ({col}, {row})");
                    assert!(depth_mm >= previous_mm, "depth decreased at ({col}, {row})");
                    assert!(depth_mm <= 5000);
                    previous_mm = depth_mm;
                }
            }
            // The far plane (5 m) ends the floor below the top row.
            assert!(left_floor, "column {col} never reached background");
        }
    }

    #[test]
    fn box_beside_and_behind_gripper_camera_is_clipped_at_near_plane() {
        let camera = forward_camera(150, 200);
        // Spans x from -1 m to 0.05 m, 1 cm to the camera's side: only the
        // strip between the near plane and 5 cm ahead is visible.
        let close_box = cube_at([-0.475, 0.11, 0.0], [0.525, 0.1, 0.2], [255, 255, 0]);
        let depths_drawn = |camera: &Camera| -> Vec<u16> {
            let frame = render(camera, &[close_box]);
            frame.depth_mm.into_iter().filter(|&d| d != 0).collect()
        };
        let drawn = depths_drawn(&camera);
        assert!(drawn.len() > 100, "only {} px drawn", drawn.len());
        assert!(drawn.iter().all(|&d| (10..=50).contains(&d)), "{drawn:?}");
        // The strip 1 cm aside is on screen from about 23 mm on, so a near
        // plane at 30 mm must visibly cut it.
        let mut far_near_plane = camera.clone();
        far_near_plane.near_m = 0.03;
        let cut = depths_drawn(&far_near_plane);
        assert!(!cut.is_empty() && cut.len() < drawn.len());
        assert!(cut.iter().all(|&d| (30..=50).contains(&d)), "{cut:?}");
    }

    #[test]
    fn box_around_camera_shows_nothing() {
        let camera = forward_camera(64, 48);
        let frame = render(&camera, &[cube_at([0.0, 0.0, 0.0], [1.0; 3], [1, 2, 3])]);
        assert!(frame.depth_mm.iter().all(|&d| d == 0));
        assert!(frame.rgb.chunks(3).all(|p| p == BACKGROUND));
    }

    #[test]
    fn huge_wall_fills_every_pixel_without_cracks() {
        // Far larger than the guard band, so the side planes clip it too.
        let camera = forward_camera(150, 200);
        let wall = cube_at([1.5, 0.0, 0.0], [0.5, 1.0e4, 1.0e4], [0, 200, 0]);
        let frame = render(&camera, &[wall]);
        let wall_rgb = shade([0, 200, 0], -TOWARD_LIGHT_BASE[0]);
        assert!(frame.rgb.chunks(3).all(|p| p == wall_rgb));
        // Optical z of a plane facing the camera is the same everywhere.
        assert!(frame.depth_mm.iter().all(|&d| d == 1000));
    }

    #[test]
    fn fill_rule_covers_shared_edges_exactly_once() {
        // A 10x10 px square whose edges and diagonal all run through pixel
        // centres: the worst case for ties. Top-left ownership must give each
        // centre to exactly one triangle, and exactly 100 centres in all.
        let corner = |col: i64, row: i64| ScreenVertex {
            x_fx: col << SUBPIXEL_BITS,
            y_fx: row << SUBPIXEL_BITS,
            inv_z_per_m: 1.0,
        };
        let (a, b, c, d) = (corner(2, 2), corner(12, 2), corner(12, 12), corner(2, 12));
        let coverage = |triangles: &[[ScreenVertex; 3]]| {
            let mut rgb = vec![0u8; 16 * 16 * 3];
            let mut z_buffer_m = vec![f32::INFINITY; 16 * 16];
            let mut target = Target {
                width: 16,
                height: 16,
                far_m: 5.0,
                rgb: &mut rgb,
                z_buffer_m: &mut z_buffer_m,
            };
            for [p, q, r] in triangles {
                draw_triangle(*p, *q, *r, [255; 3], &mut target);
            }
            z_buffer_m.iter().filter(|z| z.is_finite()).count()
        };
        let upper = [a, b, c];
        // Opposite winding on purpose: orientation must not matter.
        let lower = [a, d, c];
        let upper_px = coverage(&[upper]);
        let lower_px = coverage(&[lower]);
        assert_eq!(upper_px + lower_px, 100, "{upper_px} + {lower_px}");
        assert_eq!(coverage(&[upper, lower]), 100);
    }

    #[test]
    fn top_face_is_brighter_than_side_faces() {
        let camera = Camera::look_at(
            Intrinsics::from_vertical_fov(200, 200, FRAC_PI_3),
            Point3::new(-1.5, -1.2, 1.5),
            Point3::origin(),
            Vector3::z(),
        );
        let rgb = [180, 180, 180];
        let frame = render(&camera, &[cube_at([0.0; 3], [0.3; 3], rgb)]);
        let optical_from_base = camera.base_from_optical.inverse();
        let colour_at = |face_centre_base: Point3<f64>| {
            let uv = camera
                .intrinsics
                .project(&(optical_from_base * face_centre_base));
            let Some([u, v]) = uv else {
                panic!("face centre behind the camera");
            };
            pixel_rgb(&frame, u.round() as u32, v.round() as u32)
        };
        let top = colour_at(Point3::new(0.0, 0.0, 0.3));
        let side_minus_x = colour_at(Point3::new(-0.3, 0.0, 0.0));
        let side_minus_y = colour_at(Point3::new(0.0, -0.3, 0.0));
        for colour in [top, side_minus_x, side_minus_y] {
            assert_ne!(colour, BACKGROUND);
        }
        assert!(brightness(top) > brightness(side_minus_x));
        assert!(brightness(top) > brightness(side_minus_y));
        // Exact values from the documented light.
        assert_eq!(top, shade(rgb, TOWARD_LIGHT_BASE[2]));
        assert_eq!(side_minus_x, shade(rgb, -TOWARD_LIGHT_BASE[0]));
    }

    #[test]
    fn rendering_is_deterministic_and_skips_invalid_cuboids() {
        let camera = Camera::look_at(
            Intrinsics::from_vertical_fov(150, 200, 1.0),
            Point3::new(-1.0, 0.3, 1.2),
            Point3::new(0.3, 0.0, 0.4),
            Vector3::z(),
        );
        let mut scene: Vec<Cuboid> = (0..12)
            .map(|i| {
                let t = f64::from(i);
                Cuboid {
                    base_from_box: Isometry3::new(
                        Vector3::new(0.1 * t - 0.3, 0.07 * t - 0.4, 0.4),
                        Vector3::new(0.1 * t, 0.2, 0.3 * t),
                    ),
                    half_extents_m: Vector3::new(0.05, 0.08, 0.04 + 0.01 * t),
                    rgb: [20 * i as u8, 200 - 10 * i as u8, 128],
                }
            })
            .collect();
        let reference = render(&camera, &scene);

        // Same renderer reused, over a frame of the wrong size full of junk.
        let mut renderer = Renderer::new();
        let mut frame = RgbdFrame::new(7, 3);
        frame.rgb.fill(99);
        for _ in 0..2 {
            renderer.render(&camera, &scene, BACKGROUND, &mut frame);
            assert_eq!(frame, reference);
        }

        let mut nan_pose = scene[0];
        nan_pose.base_from_box.translation.vector.x = f64::NAN;
        let mut inf_extent = scene[1];
        inf_extent.half_extents_m.y = f64::INFINITY;
        scene.insert(3, nan_pose);
        scene.push(inf_extent);
        renderer.render(&camera, &scene, BACKGROUND, &mut frame);
        assert_eq!(frame, reference);
        assert!(frame.depth_mm.iter().any(|&d| d != 0));
    }

    #[test]
    fn invalid_camera_or_empty_image_only_clears() {
        let cube = cube_at([2.0, 0.0, 0.0], [0.5; 3], [200, 0, 0]);
        let mut empty = forward_camera(0, 10);
        let frame = render(&empty, &[cube]);
        assert_eq!((frame.width, frame.height, frame.rgb.len()), (0, 10, 0));
        empty.intrinsics.width = 10;
        empty.intrinsics.height = 0;
        assert!(render(&empty, &[cube]).depth_mm.is_empty());

        let mut bad = forward_camera(20, 10);
        bad.near_m = 0.0;
        let frame = render(&bad, &[cube]);
        assert!(frame.rgb.chunks(3).all(|p| p == BACKGROUND));
        bad.near_m = 0.01;
        bad.base_from_optical.translation.vector.y = f64::NAN;
        assert!(render(&bad, &[cube]).depth_mm.iter().all(|&d| d == 0));

        let oversized = forward_camera(u32::MAX, 1 << 20);
        let frame = render(&oversized, &[cube]);
        assert_eq!((frame.width, frame.height, frame.rgb.len()), (0, 0, 0));
    }

    #[test]
    fn small_box_lands_where_intrinsics_project_its_centre() {
        let camera = Camera::look_at(
            Intrinsics::from_vertical_fov(150, 200, 1.1),
            Point3::new(-0.8, 0.4, 0.9),
            Point3::new(0.2, -0.1, 0.2),
            Vector3::z(),
        );
        let k = camera.intrinsics.k();
        let optical_from_base = camera.base_from_optical.inverse();
        let mut scene = Vec::new();
        let mut expected = Vec::new();
        for (i, centre) in [[0.3, 0.1, 0.25], [0.0, -0.3, 0.1], [0.5, -0.4, 0.5]]
            .into_iter()
            .enumerate()
        {
            let rgb = [255, 60 * i as u8, 0];
            scene.push(cube_at(centre, [0.01; 3], rgb));
            let p = optical_from_base * Point3::from(centre);
            let u = k[0] * p.x / p.z + k[2];
            let v = k[4] * p.y / p.z + k[5];
            expected.push((rgb, u, v));
        }
        let frame = render(&camera, &scene);
        for (rgb, u, v) in expected {
            // Any shade of this box's colour counts; its faces differ in light.
            let mut sum = (0.0, 0.0, 0usize);
            for row in 0..frame.height {
                for col in 0..frame.width {
                    let p = pixel_rgb(&frame, col, row);
                    let hue_matches = p[2] == 0 && p[0] > 0 && {
                        let ratio = f64::from(p[1]) / f64::from(p[0]);
                        (ratio - f64::from(rgb[1]) / 255.0).abs() < 0.02
                    };
                    if hue_matches {
                        sum = (sum.0 + f64::from(col), sum.1 + f64::from(row), sum.2 + 1);
                    }
                }
            }
            assert!(sum.2 > 0, "box {rgb:?} not drawn");
            let (mean_u, mean_v) = (sum.0 / sum.2 as f64, sum.1 / sum.2 as f64);
            assert!((mean_u - u).abs() <= 1.0, "u {mean_u} vs {u}");
            assert!((mean_v - v).abs() <= 1.0, "v {mean_v} vs {v}");
        }
    }

    #[test]
    fn look_at_puts_up_at_the_top_and_left_on_the_left() {
        let camera = forward_camera(100, 80);
        let optical_from_base = camera.base_from_optical.inverse();
        let project = |p: Point3<f64>| camera.intrinsics.project(&(optical_from_base * p));
        let Some([u_up, v_up]) = project(Point3::new(2.0, 0.0, 0.5)) else {
            panic!("point behind camera");
        };
        assert!(v_up < camera.intrinsics.cy && (u_up - camera.intrinsics.cx).abs() < 1e-9);
        // Looking along +x with z up, base +y is on the image's left.
        let Some([u_left, _]) = project(Point3::new(2.0, 0.5, 0.0)) else {
            panic!("point behind camera");
        };
        assert!(u_left < camera.intrinsics.cx);
        assert!(project(Point3::new(-1.0, 0.0, 0.0)).is_none());
        // Degenerate inputs still give a proper rotation.
        let odd = Camera::look_at(
            camera.intrinsics,
            Point3::origin(),
            Point3::new(0.0, 0.0, 3.0),
            Vector3::z(),
        );
        let z_axis = odd.base_from_optical.rotation * Vector3::z();
        assert!((z_axis - Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn k_and_p_are_row_major_with_centred_principal_point() {
        let k = Intrinsics::from_vertical_fov(150, 200, FRAC_PI_3);
        let f_px = 100.0 / (FRAC_PI_3 / 2.0).tan();
        assert!((k.fx - f_px).abs() < 1e-9 && k.fx == k.fy);
        assert_eq!(k.k(), [k.fx, 0.0, 74.5, 0.0, k.fy, 99.5, 0.0, 0.0, 1.0]);
        assert_eq!(
            k.p(),
            [
                k.fx, 0.0, 74.5, 0.0, 0.0, k.fy, 99.5, 0.0, 0.0, 0.0, 1.0, 0.0
            ]
        );
    }
}
