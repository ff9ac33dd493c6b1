//! Closed-loop goals as model inputs: a frame of a recorded (derived) episode, a simulator
//! state, an observation with frames of other sizes and encodings (a 16-bit PNG depth among
//! them) — each decoded to the raw frames the model's preprocessing resizes (by the steps its
//! training data took, `policy-server/tests/frames.rs`), or refused with a reason.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::io::Cursor;

use taco_policy_server::goals::{fit_observation, resolve};
use taco_policy_server::model::is_depth_frame;
use taco_proto::{Blob, CameraSpec, Goal, ImageFrame, Observation};

fn spec(camera: &str, encoding: &str, side: u32) -> CameraSpec {
    CameraSpec {
        camera: camera.into(),
        encoding: encoding.into(),
        width: side,
        height: side,
    }
}

#[test]
fn an_episode_frame_goal_reads_the_derived_step_and_its_frames() {
    let root = tempfile::tempdir().unwrap();
    let args = taco_sim::generate::GenerateArgs {
        minutes: 0.3,
        seed: 12,
        out: root.path().to_owned(),
        dataset: "play".into(),
        robot: "r1".into(),
        start_unix_s: Some(1_797_206_400),
        episode_s: vec![8.0, 10.0],
    };
    let report = taco_sim::generate::generate(&args, |_, _| {}).unwrap();
    let layout = taco_dataset::layout::DatasetLayout::new(root.path(), "play").unwrap();
    taco_collector::derive::derive_dataset(
        &layout,
        &taco_collector::derive::DeriveConfig::default(),
        |_, _, _| {},
    )
    .unwrap();
    let episode = report.episodes[0].id.to_string();
    let cams = [spec("static", "rgb8", 64), spec("gripper", "16UC1", 32)];
    let goal = Goal::EpisodeFrame {
        dataset: "play".into(),
        episode_id: episode.clone(),
        frame_index: 20,
    };
    let obs = resolve(&goal, &cams, Some(root.path()), 15).unwrap();
    assert_eq!(obs.robot_obs.len(), 15);
    assert!(!obs.scene_obs.is_empty(), "the simulator's scene_obs");
    assert_eq!(obs.images.len(), 2);
    // The derived frames as they are (not resized: that is the model's preprocessing).
    let (c, d) = (&obs.images[0], &obs.images[1]);
    assert_eq!((c.camera.as_str(), c.encoding.as_str()), ("static", "rgb8"));
    assert_eq!(c.data.0.len() as u32, c.width * c.height * 3);
    assert!(c.width > 64, "{}", c.width);
    assert_eq!(
        (d.camera.as_str(), d.encoding.as_str()),
        ("gripper", "16UC1")
    );
    assert_eq!(d.data.0.len() as u32, d.width * d.height * 2);
    // The derived step itself.
    let path = root
        .path()
        .join(format!("play/derived/15hz/{episode}.mcap"));
    let steps = taco_dataset::derived::read_steps(&path).unwrap();
    let want: Vec<f32> = steps[20].robot_obs.iter().map(|&v| v as f32).collect();
    assert_eq!(obs.robot_obs, want);

    // Refusals with reasons.
    let past = Goal::EpisodeFrame {
        dataset: "play".into(),
        episode_id: episode.clone(),
        frame_index: 1_000_000,
    };
    let e = resolve(&past, &cams, Some(root.path()), 15).unwrap_err();
    assert!(e.to_string().contains("no step"), "{e}");
    let e = resolve(&goal, &cams, None, 15).unwrap_err();
    assert!(e.to_string().contains("--datasets"), "{e}");
    let traversal = Goal::EpisodeFrame {
        dataset: "../etc".into(),
        episode_id: episode,
        frame_index: 0,
    };
    assert!(resolve(&traversal, &cams, Some(root.path()), 15).is_err());
    let scene = Goal::Scene {
        scene: Box::new(taco_sim::scene::Scene::default().snapshot(0)),
    };
    let e = resolve(&scene, &cams, None, 15).unwrap_err();
    assert!(e.to_string().contains("observation goal"), "{e}");
    let state_goal = resolve(&scene, &[], None, 15).unwrap();
    assert_eq!(state_goal.robot_obs.len(), 15);
    assert!(!state_goal.scene_obs.is_empty());
}

#[test]
fn observation_goals_are_decoded_and_png_depth_is_told_from_colour() {
    let depth = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(40, 40, |x, y| {
        image::Luma([(500 + 10 * x + y) as u16])
    });
    let mut png16 = Vec::new();
    depth
        .write_to(&mut Cursor::new(&mut png16), image::ImageFormat::Png)
        .unwrap();
    let colour = image::RgbImage::from_fn(40, 40, |x, y| image::Rgb([x as u8, y as u8, 7]));
    let mut png8 = Vec::new();
    colour
        .write_to(&mut Cursor::new(&mut png8), image::ImageFormat::Png)
        .unwrap();
    let frame = |encoding: &str, data: Vec<u8>| ImageFrame {
        camera: "static".into(),
        encoding: encoding.into(),
        width: 40,
        height: 40,
        data: Blob(data),
    };
    let d = frame("png", png16);
    let c = frame("png", png8);
    assert_eq!(is_depth_frame(&d), Some(true));
    assert_eq!(is_depth_frame(&c), Some(false));
    assert_eq!(is_depth_frame(&frame("bgr8", Vec::new())), None);
    let obs = Observation {
        robot_obs: vec![0.0; 15],
        scene_obs: Vec::new(),
        // Depth first: the colour input must still find the colour PNG.
        images: vec![d, c],
    };
    let cams = [spec("static", "rgb8", 20), spec("static", "16UC1", 20)];
    let fitted = fit_observation(&obs, &cams).unwrap();
    assert_eq!(fitted.images[0].encoding, "rgb8");
    assert_eq!(fitted.images[0].data.0.len(), 40 * 40 * 3);
    assert_eq!(&fitted.images[0].data.0[..6], &[0, 0, 7, 1, 0, 7]);
    assert_eq!(fitted.images[1].encoding, "16UC1");
    // The PNG's 16-bit millimetres, as they were.
    let mm = u16::from_le_bytes([fitted.images[1].data.0[2], fitted.images[1].data.0[3]]);
    assert_eq!(mm, 510);
    let missing = [spec("gripper", "rgb8", 20)];
    assert!(
        fit_observation(&obs, &missing)
            .unwrap_err()
            .to_string()
            .contains("gripper")
    );
}
