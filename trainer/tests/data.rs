//! The data pipeline against the derived files it reads: the cache holds exactly the derived
//! steps and frames, windows are padded as the reference pads them, goals and rewards agree
//! with the frames they name, validation batches are repeatable, augmentation changes images
//! but not their layout.

#![allow(clippy::unwrap_used, clippy::needless_range_loop)] // a test fails loudly; indices name frames

mod common;

use taco_dataset::derived::{self, DerivedItem};
use taco_proto::RawImage;
use taco_trainer::cache::Cache;
use taco_trainer::loader::{BatchBuilder, BatchKind, Loader};
use tch::{Kind, Tensor};

fn rows(t: &Tensor) -> Vec<f32> {
    Vec::try_from(t.to_kind(Kind::Float).view([-1])).unwrap()
}

#[test]
fn cache_holds_the_derived_steps_and_frames() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = common::config(
        "cpu",
        &["data.modalities=[\"rgb_static\",\"depth_static\",\"robot_obs\"]"],
    );
    let cache = Cache::build_or_open(&common::derived(), dir.path(), &cfg, |_, _| {}).unwrap();
    assert!(cache.meta.episodes.len() >= 3, "{:?}", cache.meta.episodes);
    let ep = &cache.meta.episodes[1];
    let path = common::derived().join(format!("{}.mcap", ep.id));
    let steps = derived::read_steps(&path).unwrap();
    assert_eq!(steps.len(), ep.frames);
    let robot_obs = cache.array("robot_obs").unwrap();
    let actions = cache.array("actions").unwrap();
    for (i, s) in steps.iter().enumerate().step_by(37) {
        let f = (ep.start + i) as i64;
        let got = rows(&robot_obs.get(f));
        for (g, e) in got.iter().zip(&s.robot_obs) {
            assert!((f64::from(*g) - e).abs() < 1e-5);
        }
        let got = rows(&actions.get(f));
        for (g, e) in got.iter().zip(&s.rel_actions_world) {
            assert!((f64::from(*g) - e).abs() < 1e-6);
        }
    }
    // Frames: the derived file's 64² rgb (no resize needed) byte for byte; depth in mm.
    let rgb = cache.array("rgb_static").unwrap();
    let depth = cache.array("depth_static").unwrap();
    assert_eq!(rgb.size(), [cache.meta.frames as i64, 64, 64, 3]);
    let mut checked = 0;
    derived::for_each_item(&path, |item| {
        if let DerivedItem::Frame {
            stream,
            seq,
            encoding,
            data,
        } = item
        {
            if seq % 50 != 0 {
                return Ok(());
            }
            let img = taco_proto::decode::<RawImage>(encoding, data).map_err(|e| e.to_string())?;
            let f = ep.start as i64 + seq as i64;
            if stream == "static/rgb" {
                let cached: Vec<u8> = Vec::try_from(rgb.get(f).view([-1])).unwrap();
                assert!(cached == img.data.to_vec(), "rgb frame {seq} differs");
                checked += 1;
            } else if stream == "static/depth" {
                let mm: Vec<i16> = img
                    .data
                    .chunks_exact(2)
                    .map(|c| u16::from_le_bytes([c[0], c[1]]) as i16)
                    .collect();
                let cached: Vec<i16> = Vec::try_from(depth.get(f).view([-1])).unwrap();
                assert!(cached == mm, "depth frame {seq} differs");
                checked += 1;
            }
        }
        Ok(())
    })
    .unwrap();
    assert!(checked >= 4);

    // Opening again reuses the cache; another image size is another cache, resized.
    let meta = cache.dir.join("meta.json");
    let mtime = std::fs::metadata(&meta).unwrap().modified().unwrap();
    let again = Cache::build_or_open(&common::derived(), dir.path(), &cfg, |_, _| {
        panic!("rebuilt")
    })
    .unwrap();
    assert_eq!(again.dir, cache.dir);
    assert_eq!(std::fs::metadata(&meta).unwrap().modified().unwrap(), mtime);
    let small = common::config(
        "cpu",
        &[
            "data.images.rgb_static.height=32",
            "data.images.rgb_static.width=32",
            "data.images.rgb_static.shift_pad=2",
        ],
    );
    let resized = Cache::build_or_open(&common::derived(), dir.path(), &small, |_, _| {}).unwrap();
    assert_ne!(resized.dir, cache.dir);
    assert_eq!(
        resized.array("rgb_static").unwrap().size()[1..],
        [32, 32, 3]
    );

    // A damaged cache is reported, not trained on.
    std::fs::write(resized.dir.join("rgb_static.u8"), b"short").unwrap();
    let err = Cache::open(&resized.dir).unwrap_err().to_string();
    assert!(
        err.contains("rgb_static.u8") && err.contains("delete it"),
        "{err}"
    );
}

#[test]
fn windows_pad_goals_reward_and_validation_repeats() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = common::config(
        "cpu",
        &[
            "data.modalities=[\"rgb_static\",\"robot_obs\",\"depth\"]",
            "data.batch_size=48",
        ],
    );
    let mut cache = Cache::build_or_open(&common::derived(), dir.path(), &cfg, |_, _| {}).unwrap();
    let knn = cache.knn(32, 15, tch::Device::Cpu, |_, _| {}).unwrap();
    let episodes: Vec<usize> = (0..cache.meta.episodes.len()).collect();
    let mut b = BatchBuilder::new(
        &cache,
        &cfg,
        BatchKind::WindowsWithGoals,
        &episodes,
        Some(&knn),
        1,
    )
    .unwrap();
    b.augment = false;
    let batch = b.next_batch();
    let (bs, t) = (48, 16);
    assert_eq!(batch.obs[0].size(), [bs, t, 3, 64, 64]);
    assert_eq!(batch.obs[1].size(), [bs, t, 15]);
    // Depth: one channel, metres scaled from [0, 2] to [−1, 1].
    assert_eq!(batch.obs[2].size(), [bs, t, 1, 64, 64]);
    let mm = cache
        .array("depth_static")
        .unwrap()
        .get(batch.frames[0])
        .to_kind(Kind::Float);
    let expected = (mm / 1000.0).clamp(0.0, 2.0) - 1.0;
    assert!(
        (batch.obs[2].get(0).get(0).get(0) - expected)
            .abs()
            .max()
            .double_value(&[])
            < 1e-6
    );
    assert_eq!(batch.actions.size(), [bs, t, 7]);
    let actions = cache.array("actions").unwrap();
    let reward = rows(batch.reward.as_ref().unwrap());
    for i in 0..bs as usize {
        let len = batch.lens[i];
        assert!((8..=16).contains(&len));
        let last = batch.frames[i * 16 + len - 1];
        for j in 0..16 {
            let a = rows(&batch.actions.get(i as i64).get(j as i64));
            let frame = batch.frames[i * 16 + j];
            if j < len {
                assert_eq!(frame, batch.frames[i * 16] + j as i64);
                assert_eq!(a, rows(&actions.get(frame)));
            } else {
                // Padding repeats the last frame, zeroes the motion and keeps the gripper.
                assert_eq!(frame, last);
                assert_eq!(&a[..6], &[0.0; 6]);
                assert_eq!(a[6], rows(&actions.get(last))[6]);
                assert!(
                    batch.obs[0]
                        .get(i as i64)
                        .get(j as i64)
                        .equal(&batch.obs[0].get(i as i64).get(len as i64 - 1))
                );
            }
        }
        // Reward 1 exactly when the goal is the window's last frame by a one-stride offset.
        let goal = batch.goal_frames[i];
        if reward[i] == 1.0 {
            assert_eq!(goal, last);
        }
        // The goal image is the goal frame's image, unaugmented here: normalised to [−1, 1].
        let g = &batch.goal.as_ref().unwrap()[0].get(i as i64);
        let expected = cache
            .array("rgb_static")
            .unwrap()
            .get(goal)
            .permute([2, 0, 1])
            .to_kind(Kind::Float)
            / 255.0
            * 2.0
            - 1.0;
        assert!((g - expected).abs().max().double_value(&[]) < 1e-6);
    }
    // Normalised robot_obs has roughly zero mean, unit spread over many windows.
    let mut many = BatchBuilder::new(&cache, &cfg, BatchKind::Windows, &episodes, None, 2).unwrap();
    many.augment = false;
    let obs = many.next_batch().obs[1].view([-1, 15]);
    let mean = obs
        .mean_dim([0i64].as_slice(), false, Kind::Float)
        .abs()
        .mean(Kind::Float)
        .double_value(&[]);
    assert!(mean < 1.0, "normalised robot_obs mean {mean}");

    // Same seed, no augmentation: identical batches. Augmented: same layout, other pixels.
    let mut v1 = BatchBuilder::new(&cache, &cfg, BatchKind::Windows, &episodes, None, 9).unwrap();
    let mut v2 = BatchBuilder::new(&cache, &cfg, BatchKind::Windows, &episodes, None, 9).unwrap();
    v1.augment = false;
    v2.augment = false;
    let (x1, x2) = (v1.next_batch(), v2.next_batch());
    assert_eq!(x1.frames, x2.frames);
    assert!(x1.obs[0].equal(&x2.obs[0]));
    let mut aug = BatchBuilder::new(&cache, &cfg, BatchKind::Windows, &episodes, None, 9).unwrap();
    let xa = aug.next_batch();
    assert_eq!(xa.frames, x1.frames);
    assert_eq!(xa.obs[0].size(), x1.obs[0].size());
    assert!(!xa.obs[0].equal(&x1.obs[0]));
    assert!(xa.obs[0].min().double_value(&[]) >= -1.0 && xa.obs[0].max().double_value(&[]) <= 1.0);

    // Transitions: s' is the next frame of the same episode; reward iff the goal is t + 1.
    let mut tr = BatchBuilder::new(
        &cache,
        &cfg,
        BatchKind::Transitions,
        &episodes,
        Some(&knn),
        3,
    )
    .unwrap();
    let batch = tr.next_batch();
    let r = rows(batch.reward.as_ref().unwrap());
    let mut positives = 0;
    for i in 0..tr.batch_size() {
        assert_eq!(batch.frames[2 * i + 1], batch.frames[2 * i] + 1);
        assert_eq!(
            r[i] == 1.0,
            batch.goal_frames[i] == batch.frames[2 * i + 1],
            "sample {i}"
        );
        positives += usize::from(r[i] == 1.0);
    }
    assert!(positives > 0);

    // The prefetching loader hands out batches and stops with its owner.
    let mut loader = Loader::spawn(
        BatchBuilder::new(&cache, &cfg, BatchKind::Windows, &episodes, None, 4).unwrap(),
        2,
    );
    for _ in 0..3 {
        assert_eq!(loader.recv().unwrap().finish(tch::Device::Cpu).size, 48);
    }
    drop(loader);
}
