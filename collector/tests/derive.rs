//! `taco derive` driven directly: relative actions against hand-computed values, and synthetic
//! raw episodes (known commands, a dropped and a late camera frame) resampled to 15 Hz, with
//! resizing, stats and the incremental rules (unchanged, excluded, new, discarded).

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::f64::consts::PI;

use taco_collector::derive::{
    self, DeriveConfig, Outcome, Target, action_scale, parse_resize, relative_actions,
};
use taco_dataset::derived::{self, DerivedStats};
use taco_dataset::episode::EpisodeWriter;
use taco_dataset::{DatasetLayout, EpisodeId, Sidecar};
use taco_proto::conventions::quat_from_euler_xyz;
use taco_proto::{EeCommand, Pose, RawImage, RobotState, Timestamp, WireMessage, examples};

const PERIOD_NS: u64 = 1_000_000_000 / 30;
const T0: u64 = 1_797_206_400_000_000_000;

fn down(yaw: f64) -> [f64; 4] {
    quat_from_euler_xyz([PI, 0.0, yaw])
}

fn target(pos: [f64; 3], yaw: f64, gripper: f64) -> Target {
    Target {
        pos_m: pos,
        quat_xyzw: down(yaw),
        gripper,
    }
}

fn close(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-9)
}

#[test]
fn relative_actions_match_hand_computed_values() {
    // 15 Hz: 0.04 m and 0.1 rad per step.
    let scale = action_scale(15);
    assert!(close(&[scale.0, scale.1], &[0.04, 0.1]));
    assert!(close(&[action_scale(30).0], &[0.02]));
    let prev = target([0.4, 0.0, 0.3], 0.0, -1.0);
    // +1 cm in x, −2 cm in y, yaw +0.05 rad, gripper closing.
    let cur = target([0.41, -0.02, 0.3], 0.05, 1.0);
    let rel = relative_actions(&prev, &cur, scale);
    // World: Δp / 0.04, ΔR = Rz(0.05) → yaw 0.05 / 0.1.
    assert!(
        close(&rel.world, &[0.25, -0.5, 0.0, 0.0, 0.0, 0.5, 1.0]),
        "{:?}",
        rel.world
    );
    // TCP frame of a gripper pointing down (Rx(π)): y and z flip, and a turn about world z
    // is a turn about the tool's −z.
    assert!(
        close(&rel.gripper_frame, &[0.25, 0.5, 0.0, 0.0, 0.0, -0.5, 1.0]),
        "{:?}",
        rel.gripper_frame
    );
    assert_eq!(rel.clipped_world, [false; 6]);
    // 10 cm in one step is 2.5× the scale: clipped to 1 and counted.
    let far = target([0.5, 0.0, 0.3], 0.0, -1.0);
    let rel = relative_actions(&prev, &far, scale);
    assert_eq!(rel.world[0], 1.0);
    assert_eq!(rel.clipped_world, [true, false, false, false, false, false]);
    assert!(rel.clipped_gripper_frame[0]);
}

#[test]
fn resize_flags_are_parsed_and_checked() {
    assert_eq!(
        parse_resize("static=128x96").unwrap(),
        ("static".to_owned(), (128, 96))
    );
    for bad in [
        "static",
        "static=128",
        "static=0x10",
        "a/b=1x1",
        "static=12x99999",
    ] {
        assert!(parse_resize(bad).is_err(), "{bad}");
    }
    let bad_rate = DeriveConfig {
        rate_hz: 60,
        ..DeriveConfig::default()
    };
    assert!(bad_rate.validate().is_err());
}

#[test]
fn a_recording_with_its_own_action_bounds_sets_the_scale() {
    let paper = DeriveConfig {
        rate_hz: 20,
        ..DeriveConfig::default()
    };
    assert!(close(&[paper.scale().0, paper.scale().1], &[0.03, 0.075]));
    let own = DeriveConfig {
        action_scale: Some((0.1, 0.6)),
        ..paper.clone()
    };
    own.validate().unwrap();
    assert_eq!(own.scale(), (0.1, 0.6));
    // The scale is a derivation parameter: changing it derives everything again.
    assert_eq!(own.params()["rel_pos_scale_m"], 0.1);
    assert_ne!(own.params(), paper.params());
    for bad in [(0.0, 0.6), (0.1, f64::NAN), (-1.0, 1.0), (0.1, 11.0)] {
        let c = DeriveConfig {
            action_scale: Some(bad),
            ..paper.clone()
        };
        assert!(c.validate().is_err(), "{bad:?}");
    }
}

fn stamp(ns: u64) -> Option<Timestamp> {
    Some(Timestamp::new(
        (ns / 1_000_000_000) as u32,
        (ns % 1_000_000_000) as u32,
    ))
}

/// A 30 Hz raw episode of `ticks` ticks: states, commands moving +1 mm in x per tick after
/// tick 10, a 20×10 rgb and depth camera; frame 7 dropped, frame 12 late by 5 ms.
fn write_raw(layout: &DatasetLayout, counter: u32, ticks: u64) -> EpisodeId {
    write_raw_with(layout, counter, ticks, 0)
}

/// [`write_raw`] with the commands' producer on a clock `cmd_behind_ns` behind the robot's
/// and the recorder's (received when sent, stamped that much earlier).
fn write_raw_with(
    layout: &DatasetLayout,
    counter: u32,
    ticks: u64,
    cmd_behind_ns: u64,
) -> EpisodeId {
    let id = EpisodeId::new(T0 + u64::from(counter) * 1_000_000_000_000, "r1", counter).unwrap();
    let mut w = EpisodeWriter::create(layout, &id).unwrap();
    let base = T0 + u64::from(counter) * 1_000_000_000_000;
    for i in 0..ticks {
        let t = base + i * PERIOD_NS;
        if i >= 10 {
            let sent = t - PERIOD_NS / 3;
            let c = EeCommand {
                stamp_ns: sent - cmd_behind_ns,
                seq: i,
                base_from_tcp: Pose {
                    pos_m: [0.4 + 0.001 * (i - 10) as f64, 0.0, 0.3],
                    quat_xyzw: down(0.0),
                },
                gripper_action: if i >= 20 { 1 } else { -1 },
                ..examples::ee_command()
            };
            let bytes = c.encode().unwrap();
            w.write(
                "taco/r1/robot/cmd",
                EeCommand::ENCODING,
                sent,
                c.stamp_ns,
                i,
                &bytes,
            )
            .unwrap();
        }
        let s = RobotState {
            stamp_ns: t,
            seq: i,
            base_from_tcp: Pose {
                pos_m: [0.4, 0.0, 0.3],
                quat_xyzw: down(0.0),
            },
            ..examples::robot_state()
        };
        let bytes = s.encode().unwrap();
        w.write("taco/r1/robot/state", RobotState::ENCODING, t, t, i, &bytes)
            .unwrap();
        if i != 7 {
            let t_img = if i == 12 { t + 5_000_000 } else { t };
            let mut rgb = examples::raw_rgb(20, 10);
            rgb.timestamp = stamp(t_img);
            let mut depth = examples::raw_depth(20, 10);
            depth.timestamp = stamp(t_img);
            for (kind, img) in [("rgb", rgb), ("depth", depth)] {
                let bytes = img.encode().unwrap();
                let topic = format!("taco/r1/camera/static/{kind}");
                w.write(&topic, RawImage::ENCODING, t_img, t_img, 0, &bytes)
                    .unwrap();
            }
        }
    }
    w.finish(Default::default()).unwrap();
    id
}

#[test]
fn episodes_are_resampled_with_actions_frames_stats_and_incremental_reruns() {
    let dir = tempfile::tempdir().unwrap();
    let layout = DatasetLayout::new(dir.path(), "play").unwrap();
    let first = write_raw(&layout, 1, 40);
    let config = DeriveConfig {
        resize: [("static".to_owned(), (8, 4))].into(),
        ..DeriveConfig::default()
    };
    let report = derive::derive_dataset(&layout, &config, |_, _, _| {}).unwrap();
    let Outcome::Derived(d) = &report.outcomes[&first.to_string()] else {
        panic!("{:?}", report.outcomes);
    };
    // 40 ticks over 39 periods: grid points at ticks 0, 2, …, 38.
    assert_eq!(d.entry.steps, 20);
    assert_eq!(d.unreadable, 0);
    let steps = derived::read_steps(&d.path).unwrap();
    assert_eq!(steps.len(), 20);
    let base = T0 + 1_000_000_000_000;
    for (k, s) in steps.iter().enumerate() {
        let tick = 2 * k as u64;
        assert_eq!(s.seq, k as u64);
        assert_eq!(s.robot_state_stamp_ns, base + tick * PERIOD_NS);
        // The target tracked until the next step: the last command stamped before it, which
        // is the one that leads to tick + 2's state (the last step: the episode's last command).
        let cmd = (tick + 2).min(39);
        let expect_x = if cmd >= 10 {
            0.4 + 0.001 * (cmd - 10) as f64
        } else {
            0.4 // no command yet: the measured pose is held
        };
        assert!(
            (s.actions[0] - expect_x).abs() < 1e-12,
            "step {k}: {:?}",
            s.actions
        );
        assert_eq!(s.command_stamp_ns.is_some(), tick + 2 >= 10, "step {k}");
        assert_eq!(s.actions[6], if tick + 2 >= 20 { 1.0 } else { -1.0 });
        assert_eq!(s.scene_obs, Vec::<f64>::new());
        // Moving 2 mm per 15 Hz step once the commands run: 0.002 / 0.04 = 0.05 (the last
        // step, cut by the end of the episode, 1 mm).
        if (6..19).contains(&k) {
            assert!((s.rel_actions_world[0] - 0.05).abs() < 1e-9, "step {k}");
            assert!((s.rel_actions_gripper[0] - 0.05).abs() < 1e-9, "step {k}");
        }
        assert_eq!(s.rel_actions_world[6], s.actions[6]);
    }
    // Frame 7 (no step lands on it) and frame 12 (5 ms late at step 6).
    // (The 15 Hz grid and the 30 Hz ticks differ by nanoseconds of rounding.)
    assert!((steps[6].camera_alignment_ms["static/rgb"] - 5.0).abs() < 1e-3);
    assert!(steps[5].camera_alignment_ms["static/depth"] < 1e-3);

    // Resized frames of the right size, one per step per stream, at the step's time.
    let bytes = std::fs::read(&d.path).unwrap();
    let mut frames = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic.starts_with("camera/static/") {
            let img = RawImage::decode(&m.data).unwrap();
            assert_eq!((img.width, img.height), (8, 4));
            let expect = if m.channel.topic.ends_with("depth") {
                "16UC1"
            } else {
                "rgb8"
            };
            assert_eq!(img.encoding, expect);
            assert_eq!(m.log_time, steps[m.sequence as usize].stamp_ns);
            frames += 1;
        }
    }
    assert_eq!(frames, 40);

    // stats.json: every field, and the record of what was derived.
    let stats_path = layout.derived_dir(15).join("stats.json");
    let stats = DerivedStats::read(&stats_path).unwrap().unwrap();
    assert_eq!(stats.steps, 20);
    assert_eq!(stats.episodes[&first.to_string()].steps, 20);
    let x = &stats.fields["actions"];
    assert_eq!(x.dims, 7);
    assert!((x.min[0] - 0.4).abs() < 1e-12 && (x.max[0] - 0.429).abs() < 1e-12);
    let mean_x: f64 = steps.iter().map(|s| s.actions[0]).sum::<f64>() / 20.0;
    assert!((x.mean[0] - mean_x).abs() < 1e-12);
    assert!(!stats.fields.contains_key("scene_obs"));
    assert_eq!(stats.clip_counts["rel_actions_world"], vec![0; 6]);
    assert!((stats.camera_alignment["static/rgb"].max_ms - 5.0).abs() < 1e-3);

    // Rerun: nothing changed, nothing derived.
    let again = derive::derive_dataset(&layout, &config, |_, _, _| {}).unwrap();
    assert_eq!(again.outcomes[&first.to_string()], Outcome::Unchanged);
    assert_eq!(again.stats.steps, 20);

    // A new episode: only it is derived. Excluding the first removes its derived file.
    let second = write_raw(&layout, 2, 31);
    let sidecar = Sidecar {
        excluded: true,
        episode_id: first.to_string(),
        ..Sidecar::default()
    };
    sidecar.write(&layout.sidecar(&first)).unwrap();
    let third = derive::derive_dataset(&layout, &config, |_, _, _| {}).unwrap();
    assert_eq!(third.outcomes[&first.to_string()], Outcome::Excluded);
    assert!(matches!(
        third.outcomes[&second.to_string()],
        Outcome::Derived(_)
    ));
    assert_eq!(third.removed, [first.to_string()]);
    assert!(!layout.derived(15, &first).exists());
    assert_eq!(third.stats.steps, 16);
    assert_eq!(
        third.stats.episodes.keys().collect::<Vec<_>>(),
        [&second.to_string()]
    );

    // Other settings derive everything again.
    let bigger = DeriveConfig {
        resize: [("static".to_owned(), (10, 5))].into(),
        ..DeriveConfig::default()
    };
    let fourth = derive::derive_dataset(&layout, &bigger, |_, _, _| {}).unwrap();
    assert!(matches!(
        fourth.outcomes[&second.to_string()],
        Outcome::Derived(_)
    ));
}

#[test]
fn commands_stamped_on_a_clock_an_hour_behind_are_found_in_one_time() {
    let dir = tempfile::tempdir().unwrap();
    let layout = DatasetLayout::new(dir.path(), "play").unwrap();
    let hour = 3_600_000_000_000;
    let ids = [
        write_raw(&layout, 1, 40),
        write_raw_with(&layout, 2, 40, hour),
    ];
    let report = derive::derive_dataset(&layout, &DeriveConfig::default(), |_, _, _| {}).unwrap();
    let steps: Vec<Vec<taco_proto::DerivedStep>> = ids
        .iter()
        .map(|id| {
            let Outcome::Derived(d) = &report.outcomes[&id.to_string()] else {
                panic!("{:?}", report.outcomes);
            };
            derived::read_steps(&d.path).unwrap()
        })
        .collect();
    // The same targets and relative actions as when the clocks agree (taken an hour apart,
    // every step's command in effect was the episode's last: x = 0.429).
    assert_eq!(steps[0].len(), steps[1].len());
    for (a, b) in steps[0].iter().zip(&steps[1]) {
        assert_eq!(a.actions, b.actions, "step {}", a.seq);
        assert_eq!(a.rel_actions_world, b.rel_actions_world, "step {}", a.seq);
        // The commands keep their producer's stamps.
        assert_eq!(
            b.command_stamp_ns.map(|c| c + hour - 1_000_000_000_000),
            a.command_stamp_ns,
            "step {}",
            a.seq
        );
    }
    // The file says which offsets it mapped; agreeing clocks are not mapped.
    let meta = |id: &EpisodeId| {
        let path = layout.derived(15, id);
        taco_dataset::reader::metadata_records(&path).unwrap()[derived::DERIVED_RECORD].clone()
    };
    assert!(!meta(&ids[0]).contains_key("clock_offsets_ms"));
    let offsets: serde_json::Value =
        serde_json::from_str(&meta(&ids[1])["clock_offsets_ms"]).unwrap();
    assert_eq!(offsets["robot/cmd"], serde_json::json!([3_600_000.0]));
    assert_eq!(offsets["robot/state"], serde_json::json!([0.0]));
}

#[test]
fn an_episode_without_robot_state_fails_alone() {
    let dir = tempfile::tempdir().unwrap();
    let layout = DatasetLayout::new(dir.path(), "play").unwrap();
    let good = write_raw(&layout, 1, 12);
    let empty = EpisodeId::new(T0 + 5_000_000_000_000, "r1", 5).unwrap();
    EpisodeWriter::create(&layout, &empty)
        .unwrap()
        .finish(Default::default())
        .unwrap();
    let report = derive::derive_dataset(&layout, &DeriveConfig::default(), |_, _, _| {}).unwrap();
    assert!(matches!(
        report.outcomes[&good.to_string()],
        Outcome::Derived(_)
    ));
    let Outcome::Failed(e) = &report.outcomes[&empty.to_string()] else {
        panic!("{:?}", report.outcomes);
    };
    assert!(e.contains("no robot state"), "{e}");
}

#[test]
fn parallel_derivation_writes_what_one_thread_writes() {
    let dir = tempfile::tempdir().unwrap();
    let layout = DatasetLayout::new(dir.path(), "play").unwrap();
    for counter in 1..=4 {
        write_raw(&layout, counter, 30 + u64::from(counter));
    }
    let read_all = || {
        let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(layout.derived_dir(15))
            .unwrap()
            .map(|e| {
                let e = e.unwrap();
                (
                    e.file_name().into_string().unwrap(),
                    std::fs::read(e.path()).unwrap(),
                )
            })
            .collect();
        files.sort();
        files
    };
    let one = DeriveConfig {
        jobs: 1,
        force: true,
        ..DeriveConfig::default()
    };
    let report = derive::derive_dataset(&layout, &one, |_, _, _| {}).unwrap();
    assert_eq!(report.count(|o| matches!(o, Outcome::Derived(_))), 4);
    let sequential = read_all();
    let mut seen = Vec::new();
    let four = DeriveConfig { jobs: 4, ..one };
    let report =
        derive::derive_dataset(&layout, &four, |done, total, _| seen.push((done, total))).unwrap();
    assert_eq!(report.count(|o| matches!(o, Outcome::Derived(_))), 4);
    assert_eq!(seen.last(), Some(&(4, 4)));
    assert!(read_all() == sequential, "parallel output differs");
}
