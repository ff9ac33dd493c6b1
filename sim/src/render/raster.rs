//! The rasterizer's internals: cuboid faces clipped in camera space, projected, and filled
//! as triangles with integer fixed-point coverage (top-left rule), flat-shaded, z-buffered.

use nalgebra::{Isometry3, Vector3};

use super::{AMBIENT, Cuboid, DIFFUSE, GUARD_BAND_PX, Intrinsics, SUBPIXEL_BITS, SUBPIXEL_SCALE};

/// A camera-space polygon being clipped: a quad gains at most one vertex per
/// clip plane, and there are 5 planes, so 9 is the true bound.
#[derive(Clone, Copy)]
pub(super) struct Polygon {
    pub(super) vertices: [Vector3<f64>; 9],
    pub(super) len: usize,
}

impl Polygon {
    pub(super) fn push(&mut self, vertex: Vector3<f64>) {
        // The bound above makes overflow impossible; dropping instead of
        // indexing out of range keeps that a non-panicking invariant.
        if let Some(slot) = self.vertices.get_mut(self.len) {
            *slot = vertex;
            self.len += 1;
        }
    }
}

/// Clip planes in the optical frame as `(n, d)`: a point `p` is kept when
/// `n·p + d >= 0`. The near plane is first so every later plane may assume
/// z > 0; the other four are the guard band, written without dividing by z.
pub(super) struct ClipPlanes {
    pub(super) planes: [(Vector3<f64>, f64); 5],
}

impl ClipPlanes {
    pub(super) fn new(intrinsics: &Intrinsics, near_m: f64) -> Self {
        let Intrinsics {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
        } = *intrinsics;
        let u_min = -GUARD_BAND_PX;
        let u_max = f64::from(width) + GUARD_BAND_PX;
        let v_min = -GUARD_BAND_PX;
        let v_max = f64::from(height) + GUARD_BAND_PX;
        Self {
            planes: [
                // z >= near
                (Vector3::new(0.0, 0.0, 1.0), -near_m),
                // u >= u_min  <=>  fx·x + (cx - u_min)·z >= 0
                (Vector3::new(fx, 0.0, cx - u_min), 0.0),
                // u <= u_max  <=>  -fx·x + (u_max - cx)·z >= 0
                (Vector3::new(-fx, 0.0, u_max - cx), 0.0),
                (Vector3::new(0.0, fy, cy - v_min), 0.0),
                (Vector3::new(0.0, -fy, v_max - cy), 0.0),
            ],
        }
    }

    /// Bit i set = outside plane i.
    pub(super) fn outcode(&self, p: &Vector3<f64>) -> u8 {
        self.planes.iter().enumerate().fold(0, |code, (i, (n, d))| {
            if n.dot(p) + d >= 0.0 {
                code
            } else {
                code | (1 << i)
            }
        })
    }

    /// Sutherland–Hodgman against the planes named in `mask`.
    pub(super) fn clip(&self, polygon: &Polygon, mask: u8) -> Polygon {
        let mut current = *polygon;
        for (i, (n, d)) in self.planes.iter().enumerate() {
            if mask & (1 << i) == 0 {
                continue;
            }
            let mut clipped = Polygon {
                vertices: current.vertices,
                len: 0,
            };
            let vertices = &current.vertices[..current.len];
            for (k, this) in vertices.iter().enumerate() {
                let next = &vertices[(k + 1) % vertices.len()];
                let this_dist = n.dot(this) + d;
                let next_dist = n.dot(next) + d;
                let this_in = this_dist >= 0.0;
                if this_in {
                    clipped.push(*this);
                }
                if this_in != (next_dist >= 0.0) {
                    // Always interpolate from the inside end so the two faces
                    // sharing an edge (which walk it in opposite directions)
                    // compute bit-identical crossing points: no cracks.
                    let (inside, inside_dist, outside, outside_dist) = if this_in {
                        (this, this_dist, next, next_dist)
                    } else {
                        (next, next_dist, this, this_dist)
                    };
                    let t = inside_dist / (inside_dist - outside_dist);
                    clipped.push(inside + (outside - inside) * t);
                }
            }
            current = clipped;
            if current.len < 3 {
                current.len = 0;
                break;
            }
        }
        current
    }
}

/// Corner `i` of a box has local coordinate signs from bits 0, 1, 2 (x, y, z).
/// Each face: local axis, outward sign, and its corners as a cycle.
pub(super) const FACES: [(usize, f64, [usize; 4]); 6] = [
    (0, 1.0, [1, 3, 7, 5]),
    (0, -1.0, [0, 4, 6, 2]),
    (1, 1.0, [2, 6, 7, 3]),
    (1, -1.0, [0, 1, 5, 4]),
    (2, 1.0, [4, 5, 7, 6]),
    (2, -1.0, [0, 2, 3, 1]),
];

/// A vertex ready for rasterization: snapped image position (1/256 px) and 1/z.
#[derive(Clone, Copy)]
pub(super) struct ScreenVertex {
    pub(super) x_fx: i64,
    pub(super) y_fx: i64,
    pub(super) inv_z_per_m: f64,
}

/// What stays fixed while one frame is drawn.
pub(super) struct Target<'a> {
    pub(super) width: usize,
    pub(super) height: usize,
    pub(super) far_m: f64,
    pub(super) rgb: &'a mut [u8],
    pub(super) z_buffer_m: &'a mut [f32],
}

pub(super) fn isometry_is_finite(isometry: &Isometry3<f64>) -> bool {
    isometry.translation.vector.iter().all(|c| c.is_finite())
        && isometry.rotation.coords.iter().all(|c| c.is_finite())
}

pub(super) fn draw_cuboid(
    cuboid: &Cuboid,
    optical_from_base: &Isometry3<f64>,
    intrinsics: &Intrinsics,
    clip_planes: &ClipPlanes,
    toward_light: &Vector3<f64>,
    target: &mut Target<'_>,
) {
    let optical_from_box = optical_from_base * cuboid.base_from_box;
    let rotation_optical = optical_from_box.rotation.to_rotation_matrix();
    let rotation_base = cuboid.base_from_box.rotation.to_rotation_matrix();
    let centre_optical = optical_from_box.translation.vector;
    let half_m = cuboid.half_extents_m.abs();
    let axes_optical = [
        rotation_optical.matrix().column(0) * half_m.x,
        rotation_optical.matrix().column(1) * half_m.y,
        rotation_optical.matrix().column(2) * half_m.z,
    ];

    // Corners are computed once per box and shared by its faces, so the
    // faces' common edges are bit-identical (watertight after clipping).
    let mut corners = [Vector3::zeros(); 8];
    let mut outcodes = [0u8; 8];
    for (i, corner) in corners.iter_mut().enumerate() {
        let sign = |bit: usize| if i & (1 << bit) != 0 { 1.0 } else { -1.0 };
        *corner = centre_optical
            + axes_optical[0] * sign(0)
            + axes_optical[1] * sign(1)
            + axes_optical[2] * sign(2);
        if !corner.iter().all(|c| c.is_finite()) {
            // Finite but astronomically large inputs can still overflow.
            return;
        }
        outcodes[i] = clip_planes.outcode(corner);
    }

    for (axis, sign, corner_ids) in FACES {
        let normal_optical = rotation_optical.matrix().column(axis) * sign;
        // The camera is at the optical origin: the face is seen from its
        // outside only if the view ray to it runs against the normal. A box
        // around the camera therefore shows nothing rather than its inside.
        if normal_optical.dot(&corners[corner_ids[0]]) >= 0.0 {
            continue;
        }
        let outside_all = corner_ids.iter().fold(0xff, |acc, &i| acc & outcodes[i]);
        if outside_all != 0 {
            continue;
        }
        if corner_ids.iter().all(|&i| corners[i].z > target.far_m) {
            continue;
        }
        let normal_base = rotation_base.matrix().column(axis) * sign;
        let rgb = shade(cuboid.rgb, normal_base.dot(toward_light));

        let mut polygon = Polygon {
            vertices: [Vector3::zeros(); 9],
            len: 0,
        };
        for &i in &corner_ids {
            polygon.push(corners[i]);
        }
        let needs_clip = corner_ids.iter().fold(0, |acc, &i| acc | outcodes[i]);
        if needs_clip != 0 {
            polygon = clip_planes.clip(&polygon, needs_clip);
        }
        draw_polygon(&polygon, intrinsics, rgb, target);
    }
}

/// Flat Lambert-plus-ambient shading, rounded and saturated to u8.
pub(super) fn shade(rgb: [u8; 3], normal_dot_light: f64) -> [u8; 3] {
    let intensity = AMBIENT + DIFFUSE * normal_dot_light.max(0.0);
    rgb.map(|channel| (f64::from(channel) * intensity).round().clamp(0.0, 255.0) as u8)
}

pub(super) fn draw_polygon(
    polygon: &Polygon,
    intrinsics: &Intrinsics,
    rgb: [u8; 3],
    target: &mut Target<'_>,
) {
    if polygon.len < 3 {
        return;
    }
    // Clipping bounds the projection to the guard band; clamping only
    // absorbs rounding at the clip planes so fixed point can never overflow.
    let u_limit_px = (
        -GUARD_BAND_PX - 1.0,
        f64::from(intrinsics.width) + GUARD_BAND_PX + 1.0,
    );
    let v_limit_px = (
        -GUARD_BAND_PX - 1.0,
        f64::from(intrinsics.height) + GUARD_BAND_PX + 1.0,
    );
    let mut screen = [ScreenVertex {
        x_fx: 0,
        y_fx: 0,
        inv_z_per_m: 0.0,
    }; 9];
    for (out, p) in screen.iter_mut().zip(&polygon.vertices[..polygon.len]) {
        let inv_z_per_m = 1.0 / p.z;
        let u_px = intrinsics.fx * p.x * inv_z_per_m + intrinsics.cx;
        let v_px = intrinsics.fy * p.y * inv_z_per_m + intrinsics.cy;
        if !(u_px.is_finite() && v_px.is_finite() && inv_z_per_m.is_finite()) {
            return;
        }
        let u_px = clamp_ordered(u_px, u_limit_px.0, u_limit_px.1);
        let v_px = clamp_ordered(v_px, v_limit_px.0, v_limit_px.1);
        *out = ScreenVertex {
            x_fx: (u_px * SUBPIXEL_SCALE).round() as i64,
            y_fx: (v_px * SUBPIXEL_SCALE).round() as i64,
            inv_z_per_m,
        };
    }
    // The clipped face is convex, so a fan covers it exactly.
    for k in 1..polygon.len - 1 {
        draw_triangle(screen[0], screen[k], screen[k + 1], rgb, target);
    }
}

/// Edge function of edge a→b at p, in (1/256 px)². Positive on the inside of a
/// triangle whose `edge(a, b, c)` is positive.
pub(super) fn edge(a: &ScreenVertex, b: &ScreenVertex, p_x_fx: i64, p_y_fx: i64) -> i64 {
    (b.x_fx - a.x_fx) * (p_y_fx - a.y_fx) - (b.y_fx - a.y_fx) * (p_x_fx - a.x_fx)
}

/// Top-left rule (for the orientation where `edge(a, b, c) > 0` in y-down
/// image coordinates): pixels exactly on a top or left edge belong to this
/// triangle, those on other edges to its neighbour, so shared edges are drawn
/// exactly once.
pub(super) fn is_top_left(a: &ScreenVertex, b: &ScreenVertex) -> bool {
    let dy = b.y_fx - a.y_fx;
    dy < 0 || (dy == 0 && b.x_fx > a.x_fx)
}

pub(super) fn draw_triangle(
    a: ScreenVertex,
    b: ScreenVertex,
    c: ScreenVertex,
    rgb: [u8; 3],
    target: &mut Target<'_>,
) {
    // Culling already happened in 3D; here only a consistent winding is
    // needed for the fill rule, so flip instead of rejecting.
    let (b, c) = if edge(&a, &b, c.x_fx, c.y_fx) < 0 {
        (c, b)
    } else {
        (b, c)
    };
    let area2_fx = edge(&a, &b, c.x_fx, c.y_fx);
    if area2_fx <= 0 {
        return;
    }

    // Pixel centres sit on integer coordinates; the box is clamped to the image.
    let scale = 1i64 << SUBPIXEL_BITS;
    let min_x_fx = a.x_fx.min(b.x_fx).min(c.x_fx);
    let max_x_fx = a.x_fx.max(b.x_fx).max(c.x_fx);
    let min_y_fx = a.y_fx.min(b.y_fx).min(c.y_fx);
    let max_y_fx = a.y_fx.max(b.y_fx).max(c.y_fx);
    let col_start = ceil_div(min_x_fx, scale).max(0);
    let col_end = max_x_fx.div_euclid(scale).min(target.width as i64 - 1);
    let row_start = ceil_div(min_y_fx, scale).max(0);
    let row_end = max_y_fx.div_euclid(scale).min(target.height as i64 - 1);
    if col_start > col_end || row_start > row_end {
        return;
    }

    // Edge k is opposite vertex k; biasing non-top-left edges by -1 turns the
    // tie-breaking rule into a plain `>= 0` test.
    let edges = [(&b, &c), (&c, &a), (&a, &b)];
    let mut row_edge = [0i64; 3];
    let mut step_x = [0i64; 3];
    let mut step_y = [0i64; 3];
    for (k, (p, q)) in edges.iter().enumerate() {
        let bias = if is_top_left(p, q) { 0 } else { -1 };
        row_edge[k] = edge(p, q, col_start * scale, row_start * scale) + bias;
        step_x[k] = -(q.y_fx - p.y_fx) * scale;
        step_y[k] = (q.x_fx - p.x_fx) * scale;
    }

    // 1/z is affine in image space; its plane is set up from the snapped
    // vertices so the interpolation matches the coverage test exactly.
    let to_px = |v: i64| v as f64 / SUBPIXEL_SCALE;
    let (ax, ay) = (to_px(a.x_fx), to_px(a.y_fx));
    let (bx, by) = (to_px(b.x_fx) - ax, to_px(b.y_fx) - ay);
    let (cx, cy) = (to_px(c.x_fx) - ax, to_px(c.y_fx) - ay);
    let det = bx * cy - cx * by;
    let d_inv_z_b = b.inv_z_per_m - a.inv_z_per_m;
    let d_inv_z_c = c.inv_z_per_m - a.inv_z_per_m;
    let grad_x = (d_inv_z_b * cy - d_inv_z_c * by) / det;
    let grad_y = (d_inv_z_c * bx - d_inv_z_b * cx) / det;
    // Snapping can put a covered pixel centre a hair outside the true
    // triangle; clamping keeps its depth within the face's own range.
    let inv_z_min = a.inv_z_per_m.min(b.inv_z_per_m).min(c.inv_z_per_m);
    let inv_z_max = a.inv_z_per_m.max(b.inv_z_per_m).max(c.inv_z_per_m);

    let far_m = target.far_m;
    let width = target.width;
    let last_offset = col_end - col_start;
    for row in row_start..=row_end {
        // The covered columns of a row are where all three edge functions are
        // non-negative; solving for them exactly in integers gives the same
        // pixels as testing each one, without walking the empty part of the box.
        let mut first = 0i64;
        let mut last = last_offset;
        for k in 0..3 {
            let (e, step) = (row_edge[k], step_x[k]);
            if step > 0 {
                first = first.max(ceil_div(-e, step));
            } else if step < 0 {
                last = last.min(e.div_euclid(-step));
            } else if e < 0 {
                last = -1;
            }
        }
        row_edge[0] += step_y[0];
        row_edge[1] += step_y[1];
        row_edge[2] += step_y[2];
        if first > last {
            continue;
        }
        let first_col = (col_start + first) as usize;
        let last_col = (col_start + last) as usize;
        let row_offset = row as usize * width;
        let (Some(z_row), Some(rgb_row)) = (
            target
                .z_buffer_m
                .get_mut(row_offset + first_col..=row_offset + last_col),
            target
                .rgb
                .get_mut((row_offset + first_col) * 3..(row_offset + last_col + 1) * 3),
        ) else {
            continue;
        };
        let row_inv_z =
            a.inv_z_per_m + grad_y * (row as f64 - ay) + grad_x * (first_col as f64 - ax);
        for (i, (z_slot, out)) in z_row
            .iter_mut()
            .zip(rgb_row.chunks_exact_mut(3))
            .enumerate()
        {
            let inv_z = clamp_ordered(row_inv_z + grad_x * i as f64, inv_z_min, inv_z_max);
            let z_m = 1.0 / inv_z;
            if z_m <= far_m && (z_m as f32) < *z_slot {
                *z_slot = z_m as f32;
                out.copy_from_slice(&rgb);
            }
        }
    }
}

/// Clamp for bounds known to be ordered: unlike `f64::clamp` it has no
/// panicking bound check, and unlike `max`/`min` no NaN handling, so it
/// compiles to a bare max/min pair in the inner loop.
pub(super) fn clamp_ordered(value: f64, low: f64, high: f64) -> f64 {
    let at_least_low = if value < low { low } else { value };
    if at_least_low > high {
        high
    } else {
        at_least_low
    }
}

pub(super) fn ceil_div(numerator: i64, denominator: i64) -> i64 {
    -((-numerator).div_euclid(denominator))
}
