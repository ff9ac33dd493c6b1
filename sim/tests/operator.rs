//! The scripted operator over simulated minutes: it plays (the oracle sees at least 15
//! distinct tasks in 10 minutes), it is deterministic per seed, and its VR stream maps back
//! to its targets through teleop's clutch mapping.

use std::collections::BTreeSet;

use nalgebra::Isometry3;
use taco_proto::WireMessage;
use taco_sim::operator::{Operator, OperatorConfig, OperatorEvent, VR_PERIOD_NS};
use taco_sim::oracle::{Facts, completed};
use taco_sim::scene::Scene;

const TICK_NS: u64 = 3 * VR_PERIOD_NS;

struct Run {
    tasks: BTreeSet<String>,
    intents: usize,
    events: Vec<OperatorEvent>,
    vr_bytes_hash: u64,
    max_map_error_m: f64,
    max_map_error_rad: f64,
    engaged_samples: usize,
}

fn fnv(hash: &mut u64, bytes: &[u8]) {
    for b in bytes {
        *hash ^= u64::from(*b);
        *hash = hash.wrapping_mul(0x100_0000_01b3);
    }
}

fn run(seed: u64, minutes: f64) -> Run {
    let mut scene = Scene::default();
    let mut op = Operator::new(
        OperatorConfig {
            seed,
            ..OperatorConfig::default()
        },
        &scene,
    );
    let tracking_from_base = *op.tracking_from_base();
    let r_bt = tracking_from_base.rotation.inverse();
    let ticks = (minutes * 60.0 * 1e9 / TICK_NS as f64) as u64;
    let mut out = Run {
        tasks: BTreeSet::new(),
        intents: 0,
        events: Vec::new(),
        vr_bytes_hash: 0xcbf2_9ce4_8422_2325,
        max_map_error_m: 0.0,
        max_map_error_rad: 0.0,
        engaged_samples: 0,
    };
    let mut task_start: Option<Facts> = None;
    let mut latch: Option<(Isometry3<f64>, Isometry3<f64>)> = None;
    let mut grip_was = false;
    for tick in 0..ticks {
        for k in 0..3 {
            let stamp = (tick * 3 + k) * VR_PERIOD_NS;
            let sample = op.step(stamp, &scene);
            fnv(
                &mut out.vr_bytes_hash,
                &sample.vr.encode().expect("valid sample"),
            );
            // Teleop's mapping, from the VR stream alone plus the measured TCP at each press.
            let hand = taco_proto::na::isometry(&sample.vr.tracking_from_controller);
            if sample.vr.grip && !grip_was {
                latch = Some((hand, *scene.base_from_tcp()));
            }
            grip_was = sample.vr.grip;
            if let (Some(cmd), Some((hand0, tcp0))) = (&sample.command, latch) {
                let p = tcp0.translation.vector
                    + r_bt * (hand.translation.vector - hand0.translation.vector);
                let r = r_bt
                    * (hand.rotation * hand0.rotation.inverse())
                    * tracking_from_base.rotation
                    * tcp0.rotation;
                let target = taco_proto::na::isometry(&cmd.base_from_tcp);
                let e = (target.translation.vector - p).norm();
                out.max_map_error_m = out.max_map_error_m.max(e);
                out.max_map_error_rad = out.max_map_error_rad.max(target.rotation.angle_to(&r));
                out.engaged_samples += 1;
            }
            for e in &sample.events {
                match e {
                    OperatorEvent::TaskStarted { .. } => {
                        out.intents += 1;
                        task_start = Some(Facts::of(&scene));
                    }
                    OperatorEvent::TaskEnded => task_start = None,
                    _ => {}
                }
                out.events.push(e.clone());
            }
            if let Some(cmd) = sample.command {
                scene
                    .command(&cmd)
                    .expect("the operator sends valid commands");
            }
        }
        scene.step(TICK_NS);
        if let Some(start) = &task_start {
            for t in completed(start, &Facts::of(&scene)) {
                out.tasks.insert(t.name());
            }
        }
    }
    out
}

#[test]
fn ten_minutes_of_play_complete_at_least_15_distinct_tasks_and_repeat_per_seed() {
    let a = run(11, 10.0);
    assert!(
        a.tasks.len() >= 15,
        "only {} distinct tasks in 10 minutes ({} attempted): {:?}",
        a.tasks.len(),
        a.intents,
        a.tasks
    );
    // The session has the paper's structure: calibration, then menu-delimited episodes.
    assert_eq!(a.events.first(), Some(&OperatorEvent::CalibrationGesture));
    let starts = a
        .events
        .iter()
        .filter(|e| **e == OperatorEvent::RecordStart)
        .count();
    let stops = a
        .events
        .iter()
        .filter(|e| **e == OperatorEvent::RecordStop)
        .count();
    assert!(starts >= 3, "{starts} episodes in 10 minutes");
    assert!(stops + 1 >= starts && stops <= starts);
    // The VR stream turns back into the operator's targets through the clutch mapping.
    assert!(a.engaged_samples > 10_000);
    assert!(a.max_map_error_m < 1e-9, "{} m", a.max_map_error_m);
    assert!(a.max_map_error_rad < 1e-6, "{} rad", a.max_map_error_rad);

    eprintln!(
        "{} distinct tasks from {} attempts: {:?}",
        a.tasks.len(),
        a.intents,
        a.tasks
    );
    let b = run(11, 10.0);
    assert_eq!(
        a.vr_bytes_hash, b.vr_bytes_hash,
        "same seed, same VR stream"
    );
    assert_eq!(a.tasks, b.tasks);
    let c = run(12, 1.0);
    assert_ne!(a.vr_bytes_hash, c.vr_bytes_hash);
}
