//! The cameras on known scenes: where things land in the image, their colour and depth, that a
//! restored snapshot renders the same pixels, and that the messages are valid Foxglove data.

use nalgebra::Point3;
use taco_proto::{CameraCalibration, FrameTransform, RawImage, SceneState, WireMessage};
use taco_sim::arm::ArmLimits;
use taco_sim::cameras::{CameraRig, Cameras, Mount, depth_message, rgb_message};
use taco_sim::layout as l;
use taco_sim::render::{AMBIENT, DIFFUSE, RgbdFrame, TOWARD_LIGHT_BASE};
use taco_sim::scene::Scene;

fn pixel_of(rig: &CameraRig, scene: &Scene, p: [f64; 3]) -> (usize, usize, f64) {
    let cam = rig.camera(scene.base_from_tcp());
    let p_opt = cam.base_from_optical.inverse() * Point3::new(p[0], p[1], p[2]);
    let [u, v] = rig
        .intrinsics
        .project(&p_opt)
        .expect("in front of the camera");
    (u.round() as usize, v.round() as usize, p_opt.z)
}

fn rgb_at(f: &RgbdFrame, u: usize, v: usize) -> [u8; 3] {
    let i = (v * f.width as usize + u) * 3;
    [f.rgb[i], f.rgb[i + 1], f.rgb[i + 2]]
}

fn depth_at(f: &RgbdFrame, u: usize, v: usize) -> u16 {
    f.depth_mm[v * f.width as usize + u]
}

fn top_face_shade(rgb: [u8; 3]) -> [u8; 3] {
    let [x, y, z] = TOWARD_LIGHT_BASE;
    let n_dot_l = z / (x * x + y * y + z * z).sqrt();
    rgb.map(|c| {
        (f64::from(c) * (AMBIENT + DIFFUSE * n_dot_l))
            .round()
            .min(255.0) as u8
    })
}

#[test]
fn block_tops_appear_where_they_project_with_their_colour_and_depth() {
    let scene = Scene::default();
    let mut cams = Cameras::new();
    cams.render(&scene);
    let rig = &cams.rigs()[0].clone();
    let frame = &cams.frames()[0];
    assert_eq!((frame.width, frame.height), (200, 150));
    let colours = [[205, 40, 40], [40, 170, 60], [40, 80, 205]];
    for (i, b) in scene.blocks().iter().enumerate() {
        // A point on the top face away from the yaw mark.
        let p = [b.pos_m.x - 0.012, b.pos_m.y, b.pos_m.z + l::BLOCK_HALF_M];
        let (u, v, z) = pixel_of(rig, &scene, p);
        assert_eq!(
            rgb_at(frame, u, v),
            top_face_shade(colours[i]),
            "block {i} at ({u}, {v})"
        );
        let d = f64::from(depth_at(frame, u, v));
        assert!(
            (d - z * 1000.0).abs() < 6.0,
            "block {i}: depth {d} mm, expected {} mm",
            z * 1000.0
        );
    }
    // Every pixel sees something (table, floor, furniture) at a plausible depth.
    let valid: Vec<u16> = frame.depth_mm.iter().copied().filter(|d| *d > 0).collect();
    assert!(valid.len() as f64 > 0.9 * frame.depth_mm.len() as f64);
    let (lo, hi) = (valid.iter().min().unwrap(), valid.iter().max().unwrap());
    assert!(*lo > 300 && *hi < 5000, "depth spans {lo}..{hi} mm");
}

#[test]
fn lights_the_drawer_and_the_gripper_change_the_images() {
    let mut scene = Scene::default();
    let mut cams = Cameras::new();
    let before = cams.render(&scene).clone();
    let rig = cams.rigs()[0].clone();
    let [bx, by] = l::BUTTON_XY_M[1];
    let led = [bx + 0.04, by, l::CABINET_TOP_Z_M + 0.008];
    let (u, v, _) = pixel_of(&rig, &scene, led);
    let dark = rgb_at(&before[0], u, v);

    // Press the green button with the robot, open the drawer by hand.
    scene.set_joints(0.2, 0.3);
    let home = *scene.base_from_tcp();
    let after = cams.render(&scene).clone();
    assert_eq!(*scene.base_from_tcp(), home);
    let changed = before[0]
        .rgb
        .chunks(3)
        .zip(after[0].rgb.chunks(3))
        .filter(|(a, b)| a != b)
        .count();
    assert!(
        changed > 500,
        "opening the drawer and the door changed only {changed} pixels"
    );
    assert_eq!(rgb_at(&after[0], u, v), dark, "the LED is still off");

    let q = taco_sim::scene::down_with_yaw(0.0);
    let press = taco_proto::EeCommand {
        stamp_ns: 0,
        seq: 1,
        base_from_tcp: taco_proto::Pose {
            pos_m: [bx, by, l::BUTTON_REST_TOP_Z_M - 0.01],
            quat_xyzw: [q.i, q.j, q.k, q.w],
        },
        gripper_action: 1,
        source: taco_proto::CommandSource::Script,
    };
    scene.command(&press).unwrap();
    for _ in 0..90 {
        scene.step(33_333_333);
    }
    assert!(scene.lights_on()[1]);
    // Out of the static camera's line of sight to the LED.
    let mut away = press.clone();
    away.base_from_tcp.pos_m = [0.6, 0.25, 0.2];
    scene.command(&away).unwrap();
    for _ in 0..60 {
        scene.step(33_333_333);
    }
    assert!(scene.lights_on()[1]);
    let lit = cams.render(&scene).clone();
    let on = rgb_at(&lit[0], u, v);
    assert!(
        on[1] > dark[1] + 60,
        "LED pixel {on:?} is not brighter than {dark:?}"
    );
    // The gripper camera now looks down at the cabinet from close by: nearer than before.
    let median = |f: &RgbdFrame| {
        let mut d: Vec<u16> = f.depth_mm.iter().copied().filter(|d| *d > 0).collect();
        d.sort_unstable();
        d[d.len() / 2]
    };
    assert!(median(&lit[1]) + 150 < median(&before[1]));
}

#[test]
fn a_restored_snapshot_renders_the_same_pixels() {
    let mut scene = Scene::default();
    let q = taco_sim::scene::down_with_yaw(0.4);
    let cmd = taco_proto::EeCommand {
        stamp_ns: 0,
        seq: 1,
        base_from_tcp: taco_proto::Pose {
            pos_m: [0.41, 0.05, 0.2],
            quat_xyzw: [q.i, q.j, q.k, q.w],
        },
        gripper_action: 1,
        source: taco_proto::CommandSource::Script,
    };
    scene.command(&cmd).unwrap();
    scene.set_joints(0.13, 0.21);
    for _ in 0..20 {
        scene.step(33_333_333);
    }
    let mut cams = Cameras::new();
    let original = cams.render(&scene).clone();
    let bytes = scene.snapshot(5).encode().unwrap();
    let restored =
        Scene::restore(&SceneState::decode(&bytes).unwrap(), ArmLimits::default()).unwrap();
    let mut fresh = Cameras::new();
    let again = fresh.render(&restored);
    assert_eq!(again[0], original[0], "static camera");
    assert_eq!(again[1], original[1], "gripper camera");
}

#[test]
fn images_calibration_and_extrinsics_are_valid_foxglove_messages() {
    let scene = Scene::default();
    let mut cams = Cameras::new();
    cams.render(&scene);
    for (rig, frame) in cams.rigs().iter().zip(cams.frames()) {
        let rgb = rgb_message(frame, &rig.frame_id(), 1_797_206_399_123_456_789);
        let depth = depth_message(frame, &rig.frame_id(), 1_797_206_399_123_456_789);
        for img in [&rgb, &depth] {
            let back = RawImage::decode(&img.encode().unwrap()).unwrap();
            assert_eq!(&back, img);
        }
        assert_eq!(depth.encoding, "16UC1");
        assert_eq!(depth.data.len(), frame.depth_mm.len() * 2);
        assert_eq!(
            u16::from_le_bytes([depth.data[0], depth.data[1]]),
            frame.depth_mm[0]
        );
        let cal = rig.calibration(5);
        let cal = CameraCalibration::decode(&cal.encode().unwrap()).unwrap();
        assert_eq!((cal.width, cal.height), (frame.width, frame.height));
        assert_eq!(cal.k[0], rig.intrinsics.fx);
        assert_eq!(cal.k[2], rig.intrinsics.cx);
        let ext = FrameTransform::decode(&rig.extrinsics(5).encode().unwrap()).unwrap();
        assert_eq!(ext.child_frame_id, rig.frame_id());
        let t = ext.translation.unwrap();
        let pose = match &rig.mount {
            Mount::Base(p) | Mount::Tcp(p) => p,
        };
        assert_eq!(
            [t.x, t.y, t.z],
            [pose.translation.x, pose.translation.y, pose.translation.z]
        );
    }
    assert_eq!(cams.rigs()[0].extrinsics(0).parent_frame_id, "base");
    assert_eq!(cams.rigs()[1].extrinsics(0).parent_frame_id, "tcp");
    assert_eq!(
        (cams.frames()[1].width, cams.frames()[1].height),
        (200, 200)
    );
}

#[test]
fn the_rasterizer_agrees_with_the_ray_casting_reference() {
    use taco_sim::cameras::scene_cuboids;
    use taco_sim::render::{Renderer, raycast_reference};
    let mut scene = Scene::default();
    scene.set_joints(0.15, 0.2);
    let mut boxes = Vec::new();
    scene_cuboids(&scene, &mut boxes);
    for rig in CameraRig::both() {
        let cam = rig.camera(scene.base_from_tcp());
        let mut fast = RgbdFrame::new(1, 1);
        let mut slow = RgbdFrame::new(1, 1);
        Renderer::new().render(&cam, &boxes, [0, 0, 0], &mut fast);
        raycast_reference(&cam, &boxes, [0, 0, 0], &mut slow);
        let n = fast.depth_mm.len();
        let rgb_differs = fast
            .rgb
            .chunks(3)
            .zip(slow.rgb.chunks(3))
            .filter(|(a, b)| a != b)
            .count();
        let depth_differs = fast
            .depth_mm
            .iter()
            .zip(&slow.depth_mm)
            .filter(|(a, b)| a.abs_diff(**b) > 2)
            .count();
        // Only pixels on silhouette edges may differ.
        assert!(
            rgb_differs * 100 < n * 3,
            "{}: {rgb_differs} of {n} pixels differ",
            rig.name
        );
        assert!(
            depth_differs * 100 < n * 3,
            "{}: {depth_differs} of {n} depths differ",
            rig.name
        );
    }
}
