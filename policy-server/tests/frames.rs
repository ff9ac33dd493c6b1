//! The golden test of the one frame pipeline: a camera message becomes byte-identical model
//! input through training's path (`taco derive`'s resize to the dataset's size, then the
//! training cache's to the model's) and through serving's (the live wire frame decoded by the
//! closed loop, resized by the loaded checkpoint's preprocessing) — colour with row padding
//! in bgr8, and depth.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use taco_policy_server::goals::fit_wire_image;
use taco_policy_server::model::{LoadedPolicy, fresh_checkpoint};
use taco_proto::{CameraSpec, Observation, RawImage, Timestamp, WireMessage};
use taco_trainer::checkpoint::DatasetRef;
use taco_trainer::config::{Algorithm, TrainConfig};

fn camera_message(encoding: &str, width: u32, height: u32) -> Vec<u8> {
    let bpp = if encoding == "16UC1" { 2 } else { 3 };
    let step = width * bpp + 8; // padded rows
    let data: Vec<u8> = (0..step * height)
        .map(|i| {
            let (x, y) = ((i % step) / bpp, i / step);
            ((x * 7 + y * 13 + i % bpp * 61) % 256) as u8
        })
        .collect();
    RawImage {
        timestamp: Some(Timestamp::new(1_800_000_000, 0)),
        frame_id: "static_camera".into(),
        width,
        height,
        encoding: encoding.into(),
        step,
        data: data.into(),
    }
    .encode()
    .unwrap()
}

#[test]
fn a_camera_frame_is_the_same_model_input_in_training_and_in_serving() {
    let dir = tempfile::tempdir().unwrap();
    let sets = vec![
        "data.modalities=[\"rgb_static\",\"depth_static\"]".to_owned(),
        "seed=3".to_owned(),
    ];
    let cfg = TrainConfig::resolve("cpu", None, &sets).unwrap();
    let mut ck = fresh_checkpoint(dir.path(), "lmp-00000001", Algorithm::Lmp, &cfg, 0).unwrap();
    // The dataset was derived at 128×96 (`taco derive --resize static=128x96`).
    ck.meta.dataset = Some(DatasetRef {
        name: "play".into(),
        stats_sha256: "0".repeat(64),
        rate_hz: 15,
        episodes: 1,
        frames: 1,
        derive_params: serde_json::json!({"resize": {"static": [128, 96]}}),
    });
    std::fs::write(&ck.meta_path, serde_json::to_vec_pretty(&ck.meta).unwrap()).unwrap();
    let policy = LoadedPolicy::load(&ck, tch::Device::Cpu).unwrap();
    let cams = policy.cameras();
    let (rgb_spec, depth_spec): (&CameraSpec, &CameraSpec) = (
        cams.iter().find(|c| c.encoding == "rgb8").unwrap(),
        cams.iter().find(|c| c.encoding == "16UC1").unwrap(),
    );
    let (w, h) = (rgb_spec.width, rgb_spec.height);

    let raw_rgb = camera_message("bgr8", 320, 240);
    let raw_depth = camera_message("16UC1", 320, 240);
    // Training: derive to the dataset's size, then the cache to the model's.
    let trained = |raw: &[u8], depth: bool| {
        let derived =
            taco_collector::derive::resize_image(RawImage::ENCODING, raw, (128, 96)).unwrap();
        taco_trainer::cache::decode_frame(RawImage::ENCODING, &derived, depth, w, h).unwrap()
    };
    let train_rgb = trained(&raw_rgb, false);
    let train_depth = trained(&raw_depth, true);

    // Serving: the live message as the closed loop decodes it, preprocessed by the policy.
    let obs = Observation {
        robot_obs: vec![0.0; 15],
        scene_obs: Vec::new(),
        images: vec![
            fit_wire_image(RawImage::ENCODING, &raw_rgb, rgb_spec).unwrap(),
            fit_wire_image(RawImage::ENCODING, &raw_depth, depth_spec).unwrap(),
        ],
    };
    let served = policy.preprocess(&obs).unwrap();
    // The model's tensors from the training bytes, by the same normalisation.
    let rgb_from_train = tch::Tensor::from_slice(&train_rgb)
        .view([i64::from(h), i64::from(w), 3])
        .permute([2, 0, 1])
        .to_kind(tch::Kind::Float)
        * (2.0 / 255.0)
        - 1.0;
    let served_rgb = served.iter().find(|t| t.size()[0] == 3).unwrap();
    assert!(
        served_rgb.equal(&rgb_from_train),
        "colour: serving's input differs from training's"
    );
    let mm: Vec<i16> = train_depth
        .chunks_exact(2)
        .map(|c| i16::from_le_bytes([c[0], c[1]]))
        .collect();
    let served_depth = served.iter().find(|t| t.size()[0] == 1).unwrap();
    let (near, far) = (cfg.data.depth_near_m, cfg.data.depth_far_m);
    let depth_from_train = (tch::Tensor::from_slice(&mm)
        .view([1, i64::from(h), i64::from(w)])
        .to_kind(tch::Kind::Float)
        / 1000.0)
        .clamp(near, far);
    let depth_from_train = (depth_from_train - near) / ((far - near) / 2.0) - 1.0;
    assert!(
        served_depth.equal(&depth_from_train),
        "depth: serving's input differs from training's"
    );
}

#[test]
fn a_camera_named_by_config_is_announced_and_read_by_its_name() {
    let dir = tempfile::tempdir().unwrap();
    let sets = vec![
        "data.modalities=[\"rgb:wrist\",\"robot_obs\"]".to_owned(),
        "data.images.\"rgb:wrist\"={height=48, width=40, shift_pad=2}".to_owned(),
    ];
    let cfg = TrainConfig::resolve("cpu", None, &sets).unwrap();
    let ck = fresh_checkpoint(dir.path(), "tacorl-00000001", Algorithm::Tacorl, &cfg, 0).unwrap();
    let policy = LoadedPolicy::load(&ck, tch::Device::Cpu).unwrap();
    let info = policy.info("p");
    assert_eq!(
        info.cameras,
        [CameraSpec {
            camera: "wrist".into(),
            encoding: "rgb8".into(),
            width: 40,
            height: 48,
        }]
    );
    let frame = |camera: &str| {
        let mut img = fit_wire_image(
            RawImage::ENCODING,
            &camera_message("rgb8", 64, 64),
            &info.cameras[0],
        )
        .unwrap();
        camera.clone_into(&mut img.camera);
        img
    };
    let obs = |camera: &str| Observation {
        robot_obs: vec![0.0; 15],
        scene_obs: Vec::new(),
        images: vec![frame(camera)],
    };
    let inputs = policy.preprocess(&obs("wrist")).unwrap();
    assert_eq!(inputs[0].size(), [3, 48, 40]);
    let err = policy.preprocess(&obs("gripper")).unwrap_err();
    assert!(err.0.contains("\"wrist\""), "{err}");
}
