//! The data pipeline against the derived files it reads: the cache holds exactly the derived
//! steps and frames, windows are padded as the reference pads them, goals and rewards agree
//! with the frames they name, validation batches are repeatable, augmentation changes images
//! but not their layout.

#![allow(clippy::unwrap_used, clippy::needless_range_loop)] // a test fails loudly; indices name frames

mod common;

use taco_dataset::derived::{self, DerivedItem};
use taco_proto::RawImage;
use taco_trainer::cache::Cache;
use taco_trainer::config::KnnVariant;
use taco_trainer::knn::{self, KnnSpec};
use taco_trainer::loader::{BatchBuilder, BatchKind, FinishOn, Loaded, Loader, split_episodes};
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
            let img = taco_proto::decode::<RawImage>(encoding, data)?;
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
            "data.images.rgb_static.height=40",
            "data.images.rgb_static.width=40",
            "data.images.rgb_static.shift_pad=2",
        ],
    );
    let resized = Cache::build_or_open(&common::derived(), dir.path(), &small, |_, _| {}).unwrap();
    assert_ne!(resized.dir, cache.dir);
    assert_eq!(
        resized.array("rgb_static").unwrap().size()[1..],
        [40, 40, 3]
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
    let episodes: Vec<usize> = (0..cache.meta.episodes.len()).collect();
    let spec = KnnSpec::of(&cfg.rl);
    let knn = cache
        .knn(&spec, "all", &episodes, tch::Device::Cpu, |_, _| {})
        .unwrap();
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

    // The prefetching loader hands out batches and stops with its owner. Finished on its own
    // thread or gathered there and finished here, the batches are those the same builder
    // finishes on the trainer's, value for value.
    for finish in [FinishOn::LoaderThread, FinishOn::Trainer] {
        let builder = || BatchBuilder::new(&cache, &cfg, BatchKind::Windows, &episodes, None, 4);
        let mut loader = Loader::spawn(builder().unwrap(), 2, finish);
        let mut same = builder().unwrap();
        for _ in 0..3 {
            let loaded = loader.recv().unwrap();
            assert_eq!(
                matches!(loaded, Loaded::Finished(_)),
                finish == FinishOn::LoaderThread
            );
            let b = loaded.finish(tch::Device::Cpu);
            assert_eq!(b.size, 48);
            let here = same.next_batch();
            assert_eq!(b.frames, here.frames);
            for (x, y) in b.obs.iter().zip(&here.obs) {
                assert!(x.equal(y), "{finish:?}: the loader's batch differs");
            }
            assert!(b.actions.equal(&here.actions));
        }
        drop(loader);
    }
}

/// The cache frames of `episodes`.
fn frames_of(cache: &Cache, episodes: &[usize]) -> std::collections::BTreeSet<usize> {
    cache.spans.frames(episodes).into_iter().collect()
}

#[test]
fn knn_tables_are_per_split_and_variant() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = common::config("state", &[]);
    let mut cache = Cache::build_or_open(&common::derived(), dir.path(), &cfg, |_, _| {}).unwrap();
    let (train, val) = split_episodes(cache.meta.episodes.len(), cfg.data.val_fraction);
    assert!(!val.is_empty());
    let (train_frames, val_frames) = (frames_of(&cache, &train), frames_of(&cache, &val));
    let mut names = std::collections::BTreeSet::new();
    for variant in [KnnVariant::Reference, KnnVariant::OutsideWindow] {
        let spec = KnnSpec {
            variant,
            ..KnnSpec::of(&cfg.rl)
        };
        let cpu = tch::Device::Cpu;
        let t = knn::rows(&cache.knn(&spec, "train", &train, cpu, |_, _| {}).unwrap());
        let v = knn::rows(
            &cache
                .knn(&spec, "validation", &val, cpu, |_, _| {})
                .unwrap(),
        );
        for f in 0..cache.meta.frames {
            let (own, other, frames) = if train_frames.contains(&f) {
                (&t[f], &v[f], &train_frames)
            } else {
                (&v[f], &t[f], &val_frames)
            };
            assert!(
                other.is_empty(),
                "{variant:?}: frame {f} is listed by the other split"
            );
            assert!(
                own.iter().all(|j| frames.contains(j)),
                "{variant:?}: {f} → {own:?}"
            );
            // The reference's 32 nearest less the ±15 window (31 frames) never come out empty.
            assert!(!own.is_empty(), "{variant:?}: frame {f} has no neighbours");
            if variant == KnnVariant::OutsideWindow {
                assert_eq!(own.len(), spec.k);
            }
        }
        // Stored under names that tell the variant and the split apart.
        for name in cache.meta.arrays.keys().filter(|n| n.starts_with("knn_")) {
            names.insert(name.clone());
        }
    }
    assert_eq!(names.len(), 4, "{names:?}");
    assert!(
        names
            .iter()
            .any(|n| n.contains("reference") && n.contains("_train_"))
    );
    assert!(
        names
            .iter()
            .any(|n| n.contains("outside_window") && n.contains("_validation_"))
    );
    // Reopened, the tables are read back rather than rebuilt.
    let mut again = Cache::open(&cache.dir).unwrap();
    let spec = KnnSpec::of(&cfg.rl);
    let table = again
        .knn(&spec, "train", &train, tch::Device::Cpu, |_, _| {
            panic!("rebuilt")
        })
        .unwrap();
    assert_eq!(table.size(), [cache.meta.frames as i64, spec.k as i64]);
}

#[test]
fn knn_goals_key_on_the_right_frame_and_fall_back_within_the_split() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = common::config("state", &["rl.knn_prob=1.0", "data.batch_size=64"]);
    let cache = Cache::build_or_open(&common::derived(), dir.path(), &cfg, |_, _| {}).unwrap();
    let (train, val) = split_episodes(cache.meta.episodes.len(), cfg.data.val_fraction);
    let n = cache.meta.frames as i64;
    // Every frame's only neighbour is itself: the goal names the key frame.
    let own = Tensor::cat(
        &[
            Tensor::arange(n, (Kind::Int64, tch::Device::Cpu)).view([n, 1]),
            Tensor::full([n, 1], -1, (Kind::Int64, tch::Device::Cpu)),
        ],
        1,
    );
    let mut w = BatchBuilder::new(
        &cache,
        &cfg,
        BatchKind::WindowsWithGoals,
        &train,
        Some(&own),
        1,
    )
    .unwrap();
    let batch = w.next_batch();
    let t = cfg.data.max_window;
    for i in 0..batch.size {
        // TACO-RL: the window's last real frame (the reference's seq_start + ws − 1).
        let last = batch.frames[i * t + batch.lens[i] - 1];
        assert_eq!(batch.goal_frames[i], last, "window {i}");
    }
    let mut tr =
        BatchBuilder::new(&cache, &cfg, BatchKind::Transitions, &train, Some(&own), 2).unwrap();
    let batch = tr.next_batch();
    for i in 0..batch.size {
        // CQL+HER: s, the transition's first frame, not s'.
        assert_eq!(batch.goal_frames[i], batch.frames[2 * i], "transition {i}");
        assert_eq!(rows(batch.reward.as_ref().unwrap())[i], 0.0);
    }

    // No neighbour anywhere: the random fallback stays within the builder's split.
    let none = Tensor::full([n, 4], -1, (Kind::Int64, tch::Device::Cpu));
    for (episodes, other) in [(&train, &val), (&val, &train)] {
        let (own_frames, other_frames) = (frames_of(&cache, episodes), frames_of(&cache, other));
        for kind in [BatchKind::WindowsWithGoals, BatchKind::Transitions] {
            let mut b = BatchBuilder::new(&cache, &cfg, kind, episodes, Some(&none), 3).unwrap();
            for _ in 0..8 {
                for g in b.next_batch().goal_frames {
                    let g = g as usize;
                    assert!(
                        own_frames.contains(&g),
                        "{kind:?}: fallback {g} outside the split"
                    );
                    assert!(!other_frames.contains(&g));
                }
            }
        }
    }
}

/// The fixture's derived episodes with the gripper camera renamed `wrist`: a camera no code
/// names. Returns the copy's `derived/15hz`.
fn with_wrist_camera(root: &std::path::Path) -> std::path::PathBuf {
    use std::sync::Arc;
    let out = root.join("derived/15hz");
    std::fs::create_dir_all(&out).unwrap();
    for entry in std::fs::read_dir(common::derived()).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_owned();
        if path.extension().is_none_or(|e| e != "mcap") {
            std::fs::copy(&path, out.join(name)).unwrap();
            continue;
        }
        let bytes = std::fs::read(&path).unwrap();
        let file = std::io::BufWriter::new(std::fs::File::create(out.join(name)).unwrap());
        let mut writer = mcap::Writer::new(file).unwrap();
        let mut renamed = std::collections::BTreeMap::new();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let mut m = m.unwrap();
            if let Some(rest) = m.channel.topic.strip_prefix("camera/gripper/") {
                let channel = renamed.entry(m.channel.id).or_insert_with(|| {
                    let mut c = (*m.channel).clone();
                    c.topic = format!("camera/wrist/{rest}");
                    Arc::new(c)
                });
                m.channel = Arc::clone(channel);
            }
            writer.write(&m).unwrap();
        }
        writer.finish().unwrap();
    }
    out
}

#[test]
fn a_third_camera_is_a_modality_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let derived_dir = with_wrist_camera(dir.path());
    let cfg = common::config(
        "cpu",
        &[
            "data.modalities=[\"rgb:static\",\"rgb:wrist\",\"robot_obs\"]",
            "data.images.\"rgb:static\"={height=64, width=64, shift_pad=4}",
            "data.images.\"rgb:wrist\"={height=40, width=40, shift_pad=2}",
        ],
    );
    let cache =
        Cache::build_or_open(&derived_dir, &dir.path().join("cache"), &cfg, |_, _| {}).unwrap();
    let wrist = cache.array("rgb:wrist").unwrap();
    assert_eq!(wrist.size(), [cache.meta.frames as i64, 40, 40, 3]);
    // The renamed stream's frames are the fixture's gripper frames, resized from 48² to 40²
    // like any camera's, and not the static camera's.
    let fixture = common::config(
        "cpu",
        &[
            "data.modalities=[\"rgb_gripper\"]",
            "data.images.rgb_gripper={height=40, width=40, shift_pad=2}",
        ],
    );
    let reference = Cache::build_or_open(
        &common::derived(),
        &dir.path().join("ref"),
        &fixture,
        |_, _| {},
    )
    .unwrap();
    let gripper = reference.array("rgb_gripper").unwrap();
    assert!(wrist.equal(gripper), "wrist frames are not the gripper's");
    assert!(
        !cache
            .array("rgb:static")
            .unwrap()
            .narrow(1, 0, 40)
            .narrow(2, 0, 40)
            .equal(wrist)
    );

    // Batches carry it in config order, and a model reads it like any camera.
    let episodes: Vec<usize> = (0..cache.meta.episodes.len()).collect();
    let mut builder =
        BatchBuilder::new(&cache, &cfg, BatchKind::Windows, &episodes, None, 4).unwrap();
    let batch = builder.next_batch();
    assert_eq!(batch.obs.len(), 3);
    assert_eq!(batch.obs[1].size()[2..], [3, 40, 40]);
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let dims = taco_trainer::models::ObsDims {
        robot_obs: batch.obs[2].size()[2],
        scene_obs: 0,
    };
    let lmp = taco_trainer::models::Lmp::new(&vs.root(), &cfg, &dims);
    assert!(
        vs.variables()
            .keys()
            .any(|k| k.starts_with("perceptual.rgb:wrist."))
    );
    let loss = lmp.losses(&batch.obs, &batch.actions, &cfg, false).total;
    assert!(loss.double_value(&[]).is_finite());

    // A camera the dataset lacks is named in the error.
    let missing = common::config(
        "cpu",
        &[
            "data.modalities=[\"rgb:left\",\"robot_obs\"]",
            "data.images.\"rgb:left\"={height=40, width=40, shift_pad=2}",
        ],
    );
    let err = Cache::build_or_open(&derived_dir, &dir.path().join("cache"), &missing, |_, _| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("left"), "{err}");
}
