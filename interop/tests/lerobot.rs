//! `taco export lerobot` against LeRobot's own reader: simulated play is derived at 15 Hz,
//! curated (a note, tags, an excluded episode), exported losslessly and as H.264, and each
//! export is opened with the released `lerobot` package's `LeRobotDataset(repo_id, root=DIR)`
//! offline (`.venv-lerobot` from `make setup`, tests/python/lerobot_read.py), every frame
//! compared with the derived step it came from: state, scene and action exactly (float32),
//! pixels exactly when lossless and within H.264's error otherwise, and action chunks by
//! `delta_timestamps` as LeRobot's training reads them. Also: the selection flags,
//! and an export that fails leaves nothing behind.
#![allow(clippy::unwrap_used)]

mod support;

use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use serde_json::{Value, json};
use taco_dataset::{DatasetLayout, EpisodeId, Sidecar};
use taco_interop::lerobot::import::{ImportArgs, import};
use taco_interop::lerobot::video::VideoCodec;
use taco_interop::lerobot::{ActionField, ExportArgs, ExportError, export};

use support::{DerivedEpisode, read_derived, run_lerobot_script};

/// Two minutes of simulated play in three or four episodes, derived at 15 Hz (64² static,
/// 48² gripper camera) and curated, made once per test binary.
fn dataset() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let root = tempfile::tempdir().unwrap().keep();
        let args = taco_sim::generate::GenerateArgs {
            minutes: 1.5,
            seed: 5,
            out: root.clone(),
            dataset: "play".into(),
            robot: "r1".into(),
            start_unix_s: Some(1_765_000_000),
            episode_s: vec![20.0, 35.0],
        };
        taco_sim::generate::generate(&args, |_, _| {}).unwrap();
        let layout = DatasetLayout::new(&root, "play").unwrap();
        let config = taco_collector::derive::DeriveConfig {
            resize: [
                ("static".to_owned(), (64, 64)),
                ("gripper".to_owned(), (48, 48)),
            ]
            .into(),
            ..Default::default()
        };
        taco_collector::derive::derive_dataset(&layout, &config, |_, _, _| {}).unwrap();
        // Curation: a note on the first episode, tags on the second, the last excluded (the
        // derived file stays: exclusion is the export's business here).
        let ids = ids(&layout);
        assert!(ids.len() >= 3, "{ids:?}");
        edit(&layout, &ids[0], |s| {
            s.notes = "open the drawer, then stack the blocks\nsecond line".into();
            s.success = Some(true);
        });
        edit(&layout, &ids[1], |s| {
            s.tags = vec!["blocks".into(), "day-2".into()];
        });
        edit(&layout, ids.last().unwrap(), |s| s.excluded = true);
        root
    })
}

fn ids(layout: &DatasetLayout) -> Vec<EpisodeId> {
    let stats = taco_dataset::derived::DerivedStats::read(
        &layout
            .derived_dir(15)
            .join(taco_dataset::derived::STATS_FILE),
    )
    .unwrap()
    .unwrap();
    stats.episodes.keys().map(|k| k.parse().unwrap()).collect()
}

fn edit(layout: &DatasetLayout, id: &EpisodeId, f: impl FnOnce(&mut Sidecar)) {
    let path = layout.sidecar(id);
    let mut s = Sidecar::read(&path).unwrap().unwrap();
    f(&mut s);
    s.write(&path).unwrap();
}

fn args(out: &Path, video: VideoCodec) -> ExportArgs {
    ExportArgs {
        root: dataset().to_owned(),
        dataset: "play".into(),
        rate_hz: 15,
        out: out.to_owned(),
        action: ActionField::RelWorld,
        video,
        tag: vec![],
        success: None,
        include_excluded: false,
        robot_type: "taco-sim".into(),
        ffmpeg: "ffmpeg".into(),
    }
}

/// What taco derived for the exported episodes, in LeRobot's frame order: `expected.json`
/// (values as float32, indices) and `<camera key>.rgb` (every frame, raw).
fn write_expected(episodes: &[String], dir: &Path) {
    let layout = DatasetLayout::new(dataset(), "play").unwrap();
    let mut frames = Vec::new();
    let mut cameras: BTreeMap<String, (u32, u32)> = BTreeMap::new();
    let mut files: BTreeMap<String, std::fs::File> = BTreeMap::new();
    let f32s = |xs: &[f64]| xs.iter().map(|v| f64::from(*v as f32)).collect::<Vec<_>>();
    for (e, id) in episodes.iter().enumerate() {
        let id: EpisodeId = id.parse().unwrap();
        let DerivedEpisode { steps, rgb, .. } = read_derived(&layout.derived(15, &id));
        for (cam, fs) in rgb {
            let key = format!("observation.images.{cam}");
            assert_eq!(fs.frames.len(), steps.len(), "{key}");
            cameras.insert(key.clone(), (fs.width, fs.height));
            let file = files
                .entry(key.clone())
                .or_insert_with(|| std::fs::File::create(dir.join(format!("{key}.rgb"))).unwrap());
            for px in fs.frames {
                file.write_all(&px).unwrap();
            }
        }
        for (i, s) in steps.iter().enumerate() {
            frames.push(json!({
                "episode_index": e,
                "frame_index": i,
                "observation.state": f32s(&s.robot_obs),
                "observation.environment_state": f32s(&s.scene_obs),
                "action": f32s(&s.rel_actions_world),
            }));
        }
    }
    let expected = json!({"frames": frames, "cameras": cameras});
    std::fs::write(dir.join("expected.json"), expected.to_string()).unwrap();
}

fn read_with_lerobot(out: &Path, expected: &Path) -> Value {
    run_lerobot_script("lerobot_read.py", &[out, expected], expected)
}

/// The checks both codecs share: episodes, frames, features, tasks, values.
fn check_common(report: &Value, episodes: usize, frames: u64) {
    assert_eq!(report["num_episodes"], episodes, "{report:#}");
    assert_eq!(report["num_frames"], frames, "{report:#}");
    assert_eq!(report["fps"], 15);
    assert_eq!(report["indices_ok"], true, "{report:#}");
    assert_eq!(report["video_backend"], "torchcodec");
    let cams = report["camera_keys"].as_array().unwrap();
    assert_eq!(cams.len(), 2, "{report:#}");
    for f in [
        "observation.state",
        "observation.environment_state",
        "action",
        "observation.images.static",
        "observation.images.gripper",
    ] {
        assert!(
            report["features"]
                .as_array()
                .unwrap()
                .iter()
                .any(|x| x == f),
            "{f}: {report:#}"
        );
    }
    // Every value exactly as taco derived it (rounded to float32 once, by the export).
    assert_eq!(report["value_mismatches"], json!({}), "{report:#}");
    // Training's view: action chunks and past frames by delta_timestamps, padded at episode
    // ends, resolve to the right frames.
    assert_eq!(report["chunks"]["mismatches"], json!([]), "{report:#}");
    assert!(
        report["chunks"]["checked"].as_u64().unwrap() >= 4,
        "{report:#}"
    );
    // LeRobot's dataset tools work on it: deleting an episode aggregates the per-episode
    // statistics into the remaining frames' own.
    let del = &report["delete_episodes"];
    let first_len = report["episode_lengths"][0].as_u64().unwrap();
    assert_eq!(del["num_episodes"], episodes - 1, "{report:#}");
    assert_eq!(del["num_frames"], frames - first_len, "{report:#}");
    assert_eq!(del["state_count"], frames - first_len, "{report:#}");
    assert!(
        del["state_mean_error"].as_f64().unwrap() < 1e-9,
        "{report:#}"
    );
    assert_eq!(del["image_mean_shape"], json!([3, 1, 1]), "{report:#}");
    for f in [
        "observation.state",
        "action",
        "observation.images.static",
        "timestamp",
    ] {
        assert!(
            del["stats_features"]
                .as_array()
                .unwrap()
                .iter()
                .any(|x| x == f),
            "{f}: {report:#}"
        );
    }
    // The first episode's task is its note's first line; the second's its tags.
    let tasks = report["tasks"].as_array().unwrap();
    assert_eq!(tasks[0], "open the drawer, then stack the blocks");
    assert_eq!(tasks[1], "blocks, day-2");
}

#[test]
fn lerobot_opens_a_lossless_export_and_every_frame_equals_taco_s() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("lossless");
    let report = export(&args(&out, VideoCodec::Lossless), |_, _| {}).unwrap();
    let layout = DatasetLayout::new(dataset(), "play").unwrap();
    let all = ids(&layout);
    // The excluded episode is left out.
    assert_eq!(report.episodes.len(), all.len() - 1);
    assert!(!report.episodes.contains(&all.last().unwrap().to_string()));
    assert_eq!(
        report.left_out,
        ["gripper/depth", "static/depth"].map(String::from)
    );
    let expected = dir.path().join("expected");
    std::fs::create_dir_all(&expected).unwrap();
    write_expected(&report.episodes, &expected);
    let r = read_with_lerobot(&out, &expected);
    eprintln!("lossless: {r:#}");
    check_common(&r, report.episodes.len(), report.frames);
    for cam in ["observation.images.static", "observation.images.gripper"] {
        assert_eq!(r["images"][cam]["frames"], report.frames, "{r:#}");
        assert_eq!(r["images"][cam]["max_abs_diff"], 0, "{cam}: {r:#}");
    }
}

#[test]
fn lerobot_opens_an_h264_export_within_the_codec_s_error() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("h264");
    let report = export(&args(&out, VideoCodec::H264), |_, _| {}).unwrap();
    let expected = dir.path().join("expected");
    std::fs::create_dir_all(&expected).unwrap();
    write_expected(&report.episodes, &expected);
    let r = read_with_lerobot(&out, &expected);
    eprintln!("h264: {r:#}");
    check_common(&r, report.episodes.len(), report.frames);
    for cam in ["observation.images.static", "observation.images.gripper"] {
        let img = &r["images"][cam];
        assert_eq!(img["frames"], report.frames, "{r:#}");
        // CRF 18 with 4:2:0 chroma: on 48² and 64² frames the halved chroma resolution blurs
        // every coloured edge (measured: mean 2.9–3.0 levels, max ~100 at edges, PSNR ≥ 29.9
        // dB), and no frame is a different picture.
        assert!(img["mean_abs_diff"].as_f64().unwrap() < 5.0, "{cam}: {r:#}");
        assert!(img["min_psnr_db"].as_f64().unwrap() > 25.0, "{cam}: {r:#}");
    }
}

#[test]
fn selection_flags_choose_episodes_and_a_failed_export_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let layout = DatasetLayout::new(dataset(), "play").unwrap();
    let all = ids(&layout);

    let tagged = dir.path().join("tagged");
    let mut a = args(&tagged, VideoCodec::H264);
    a.tag = vec!["blocks".into()];
    let r = export(&a, |_, _| {}).unwrap();
    assert_eq!(r.episodes, [all[1].to_string()]);
    assert_eq!(r.tasks, ["blocks, day-2"]);

    let mut a = args(&dir.path().join("succeeded"), VideoCodec::H264);
    a.success = Some(taco_interop::lerobot::SuccessFilter::Yes);
    a.action = ActionField::Absolute;
    let r = export(&a, |_, _| {}).unwrap();
    assert_eq!(r.episodes, [all[0].to_string()]);
    let info: Value = serde_json::from_slice(
        &std::fs::read(dir.path().join("succeeded/meta/info.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(info["features"]["action"]["names"][0], "x_m");
    assert_eq!(info["taco"]["action"], "actions");

    let mut a = args(&dir.path().join("with-excluded"), VideoCodec::H264);
    a.include_excluded = true;
    a.tag = vec!["nobody-has-this".into()];
    assert!(matches!(
        export(&a, |_, _| {}),
        Err(ExportError::NothingSelected(_))
    ));

    // An existing directory is never written over.
    assert!(matches!(
        export(&args(&tagged, VideoCodec::H264), |_, _| {}),
        Err(ExportError::OutExists(_))
    ));

    // No ffmpeg: a clear error, and neither the directory nor its partial remains.
    let broken = dir.path().join("broken");
    let mut a = args(&broken, VideoCodec::H264);
    a.ffmpeg = dir.path().join("no-such-ffmpeg");
    let err = export(&a, |_, _| {}).unwrap_err();
    assert!(err.to_string().contains("install ffmpeg"), "{err}");
    assert!(!broken.exists());
    assert!(!dir.path().join("broken.partial").exists());

    // A rate that was never derived says how to derive it.
    let mut a = args(&dir.path().join("30hz"), VideoCodec::H264);
    a.rate_hz = 30;
    let err = export(&a, |_, _| {}).unwrap_err();
    assert!(err.to_string().contains("taco derive --rate 30"), "{err}");
}

#[test]
fn export_then_import_then_export_gives_back_the_same_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let first = dir.path().join("first");
    let exported = export(&args(&first, VideoCodec::Lossless), |_, _| {}).unwrap();

    let root = dir.path().join("taco");
    let imported = import(
        &ImportArgs {
            from: first.clone(),
            root: root.clone(),
            dataset: "back".into(),
            robot: "r1".into(),
            action: None,
            pos_scale_m: None,
            rot_scale_rad: None,
            start_unix_s: Some(1_766_000_000),
            ffmpeg: "ffmpeg".into(),
        },
        |_, _| {},
    )
    .unwrap();
    assert_eq!(imported.episodes.len(), exported.episodes.len());
    assert_eq!(imported.frames, exported.frames);
    assert_eq!(imported.fps, 15);
    assert_eq!(imported.cameras, ["gripper", "static"]);
    assert!(imported.left_out.is_empty(), "{:?}", imported.left_out);
    // Each imported episode says where it came from, and carries its task as its note.
    let layout = DatasetLayout::new(&root, "back").unwrap();
    let id: EpisodeId = imported.episodes[0].parse().unwrap();
    let sidecar = Sidecar::read(&layout.sidecar(&id)).unwrap().unwrap();
    assert_eq!(sidecar.source, "lerobot-import");
    assert_eq!(sidecar.notes, "open the drawer, then stack the blocks");

    taco_collector::derive::derive_dataset(
        &layout,
        &taco_collector::derive::DeriveConfig::default(),
        |_, _, _| {},
    )
    .unwrap();
    let second = dir.path().join("second");
    let mut again = args(&second, VideoCodec::Lossless);
    again.root = root;
    again.dataset = "back".into();
    let re_exported = export(&again, |_, _| {}).unwrap();
    assert_eq!(re_exported.frames, exported.frames);
    assert_eq!(re_exported.tasks, exported.tasks);

    let r = run_lerobot_script("lerobot_compare.py", &[&first, &second], dir.path());
    eprintln!("round trip: {r:#}");
    assert_eq!(r["num_frames"][0], r["num_frames"][1], "{r:#}");
    assert_eq!(r["num_episodes"][0], r["num_episodes"][1], "{r:#}");
    assert_eq!(r["features"][0], r["features"][1], "{r:#}");
    assert_eq!(r["indices_equal"], true, "{r:#}");
    assert_eq!(r["tasks_equal"], true, "{r:#}");
    let diff = |k: &str| r["max_diff"][k].as_f64().unwrap_or(f64::INFINITY);
    // Pixels and timestamps exactly; values to float32 rounding (state: euler → quaternion →
    // euler; actions: integrated back to targets and differenced again).
    for k in [
        "observation.images.static",
        "observation.images.gripper",
        "timestamp",
    ] {
        assert_eq!(diff(k), 0.0, "{k}: {r:#}");
    }
    assert!(diff("observation.state") <= 1e-6, "{r:#}");
    assert!(diff("observation.environment_state") <= 1e-6, "{r:#}");
    assert!(diff("action") <= 1e-5, "{r:#}");
}
