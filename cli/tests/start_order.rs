//! Any start order of the five services a lab runs on one host — `taco sim --operator`,
//! `taco teleop`, `taco collect`, `taco web` and `taco serve` — each a flag-less process on
//! the one-host topology (an endpoint of the test's own). 120 orders would take half an hour;
//! these ten put every service in every position and every pair in both relative orders (the
//! five rotations of one order and of its reverse). In each: the operator calibrates and
//! starts an episode, the collector records it (stopped first, it finalizes it, complete,
//! every stream at its rate from the start); the dashboard shows the robot live (teleop's and
//! the collector's status, a camera frame); the policy server answers its handshake and an
//! act request built from the robot's own state and scene; every service then stops cleanly
//! on SIGINT.
//! (`tests/tests/start_order.rs` runs all six orders of the first three in one process.)

#![allow(clippy::unwrap_used)] // a test fails loudly by design

mod common;
// The command's own dashboard client (a browser's GET, no other dependency).
#[allow(dead_code)]
#[path = "../src/http.rs"]
mod http;

use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use taco_bus::{Bus, BusArgs, Delivery};
use taco_dataset::sidecar::Sidecar;
use taco_proto::{
    ActReply, ActRequest, EpisodeEvent, EpisodeEventKind, Observation, RobotState, SceneState,
};

#[derive(Debug, Clone, Copy, PartialEq)]
enum Service {
    Sim,
    Teleop,
    Collector,
    Web,
    Policy,
}

const BASE: [Service; 5] = [
    Service::Sim,
    Service::Teleop,
    Service::Collector,
    Service::Web,
    Service::Policy,
];

fn orders() -> Vec<Vec<Service>> {
    let mut reversed = BASE;
    reversed.reverse();
    [BASE, reversed]
        .iter()
        .flat_map(|o| {
            (0..o.len()).map(move |k| {
                let mut v = o.to_vec();
                v.rotate_left(k);
                v
            })
        })
        .collect()
}

/// A service process, killed if the test fails before stopping it.
struct Running(Child);

impl Drop for Running {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

struct Setup {
    dir: tempfile::TempDir,
    endpoint: String,
    web: std::net::SocketAddr,
    checkpoint: String,
}

fn start(s: Service, setup: &Setup) -> Running {
    let d = |p: &str| setup.dir.path().join(p).display().to_string();
    let args: Vec<String> = match s {
        Service::Sim => [
            "sim",
            "--operator",
            "--seed",
            "4",
            "--episode-s",
            "40",
            "40",
        ]
        .map(String::from)
        .to_vec(),
        Service::Teleop => vec![
            "teleop".into(),
            "--calibration-dir".into(),
            d("calibration"),
            "--recalibrate".into(),
        ],
        Service::Collector => vec!["collect".into(), "--root".into(), d("data")],
        Service::Web => vec![
            "web".into(),
            "--root".into(),
            d("data"),
            "--listen".into(),
            setup.web.to_string(),
        ],
        Service::Policy => vec![
            "serve".into(),
            "--checkpoint".into(),
            setup.checkpoint.clone(),
            "--name".into(),
            "order".into(),
            "--no-follow".into(),
            "--device".into(),
            "cpu".into(),
            "--cache".into(),
            d("checkpoint-cache"),
        ],
    };
    Running(
        common::taco()
            .args(&args)
            .args(["--zenoh-auto-endpoint", &setup.endpoint])
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap(),
    )
}

/// The dashboard shows the robot live: teleop's and the collector's status (recording), a
/// camera frame.
fn dashboard_shows_the_robot(addr: std::net::SocketAddr, order: &[Service]) {
    let deadline = Instant::now() + Duration::from_secs(15);
    let mut last = String::new();
    while Instant::now() < deadline {
        if let Ok(mut c) = http::Client::connect(addr) {
            let live = c.get("/api/live").map(|r| r.body).unwrap_or_default();
            let v: serde_json::Value = serde_json::from_slice(&live).unwrap_or_default();
            let r1 = v["robots"]
                .as_array()
                .into_iter()
                .flatten()
                .find(|r| r["robot"] == "r1")
                .cloned()
                .unwrap_or_default();
            let fresh = |age: &serde_json::Value| age.as_f64().is_some_and(|a| a < 2.0);
            if fresh(&r1["teleop_age_s"])
                && fresh(&r1["collector_age_s"])
                && r1["collector"]["recording"] == true
            {
                let frame = c.get("/api/live/r1/camera?stream=static/rgb").unwrap();
                if frame.status == 200 && frame.header("content-type") == Some("image/jpeg") {
                    return;
                }
            }
            last = String::from_utf8_lossy(&live).chars().take(600).collect();
        }
        std::thread::sleep(Duration::from_millis(250));
    }
    panic!("{order:?}: the dashboard does not show r1 live: {last}");
}

/// The policy server answers its handshake and an act request from the robot's own state.
async fn policy_answers(bus: &Bus, order: &[Service]) {
    let info = taco_eval::node::handshake(bus, "order", Duration::from_secs(30))
        .await
        .unwrap_or_else(|e| panic!("{order:?}: {e}"));
    let mut states = bus
        .subscriber::<RobotState>(&bus.keys().robot_state(), Delivery::Latest)
        .await
        .unwrap();
    let mut scenes = bus
        .subscriber::<SceneState>(&bus.keys().sim_scene(), Delivery::Latest)
        .await
        .unwrap();
    let state = tokio::time::timeout(Duration::from_secs(10), states.recv())
        .await
        .unwrap()
        .unwrap()
        .msg;
    let scene = tokio::time::timeout(Duration::from_secs(10), scenes.recv())
        .await
        .unwrap()
        .unwrap()
        .msg;
    let observation = Observation {
        robot_obs: taco_proto::conventions::robot_obs(&state)
            .map(|v| v as f32)
            .to_vec(),
        scene_obs: taco_proto::conventions::scene_obs(&scene)
            .1
            .iter()
            .map(|v| *v as f32)
            .collect(),
        images: Vec::new(),
    };
    let req = ActRequest {
        session_id: "start-order".into(),
        stamp_ns: taco_proto::now_ns(),
        seq: 1,
        goal: Some(observation.clone()),
        observation,
    };
    let key = bus.keys().policy_act("order").unwrap();
    let reply = bus
        .get_one::<ActRequest, ActReply>(&key, Some(&req), Duration::from_secs(10))
        .await
        .unwrap()
        .unwrap_or_else(|e| panic!("{order:?}: act refused: {e}"));
    assert_eq!(info.action.dim, 7, "{order:?}");
    assert!(reply.action.iter().all(|a| a.is_finite()), "{order:?}");
}

#[tokio::test(flavor = "multi_thread")]
async fn every_service_in_every_position_records_shows_and_serves() {
    let shared = tempfile::tempdir().unwrap();
    let cfg = taco_trainer::TrainConfig::resolve("state", None, &[]).unwrap();
    let scene = taco_sim::scene::Scene::default().snapshot(0);
    let scene_obs_dim = taco_proto::conventions::scene_obs(&scene).1.len() as i64;
    let checkpoint = taco_policy_server::model::fresh_checkpoint(
        shared.path(),
        "start-order",
        taco_trainer::Algorithm::Tacorl,
        &cfg,
        scene_obs_dim,
    )
    .unwrap()
    .meta_path
    .display()
    .to_string();
    for order in orders() {
        let t0 = Instant::now();
        let setup = Setup {
            dir: tempfile::tempdir().unwrap(),
            endpoint: format!("tcp/127.0.0.1:{}", common::free_port()),
            web: format!("127.0.0.1:{}", common::free_port())
                .parse()
                .unwrap(),
            checkpoint: checkpoint.clone(),
        };
        let mut children: Vec<(Service, Running)> = Vec::new();
        let mut observer = None;
        for s in &order {
            children.push((*s, start(*s, &setup)));
            if observer.is_none() {
                // Joins after the first process, as any later node does.
                tokio::time::sleep(Duration::from_millis(500)).await;
                let bus = Bus::open(&BusArgs {
                    auto_endpoint: setup.endpoint.clone(),
                    ..BusArgs::default()
                })
                .await
                .unwrap();
                let events = bus
                    .subscriber::<EpisodeEvent>(
                        &bus.keys().collector_episode(),
                        Delivery::Queue(64),
                    )
                    .await
                    .unwrap();
                observer = Some((bus, events));
            }
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
        let (bus, mut events) = observer.unwrap();
        let id = tokio::time::timeout(Duration::from_secs(60), async {
            loop {
                let e = events.recv().await.unwrap().msg;
                if e.kind == EpisodeEventKind::Started {
                    break e.episode_id;
                }
            }
        })
        .await
        .unwrap_or_else(|_| panic!("{order:?}: no episode started"));
        let started = tokio::time::Instant::now();
        let web = setup.web;
        let o = order.clone();
        tokio::task::spawn_blocking(move || dashboard_shows_the_robot(web, &o))
            .await
            .unwrap();
        policy_answers(&bus, &order).await;
        // Three seconds of recording at least.
        tokio::time::sleep_until(started + Duration::from_secs(3)).await;

        // The collector first: it finalizes the episode it records.
        let (_, collector) = children
            .iter_mut()
            .find(|(s, _)| *s == Service::Collector)
            .unwrap();
        common::interrupt(&collector.0);
        common::wait_ok(&mut collector.0, Duration::from_secs(20), "the collector");
        for (s, c) in children
            .iter_mut()
            .filter(|(s, _)| *s != Service::Collector)
        {
            common::interrupt(&c.0);
            common::wait_ok(
                &mut c.0,
                Duration::from_secs(20),
                &format!("{order:?}: {s:?}"),
            );
        }
        bus.close().await.unwrap();
        let sidecar = Sidecar::read(&setup.dir.path().join(format!("data/play/meta/{id}.json")))
            .unwrap()
            .unwrap_or_else(|| panic!("{order:?}: {id} was not finalized"));
        assert!(!sidecar.incomplete, "{order:?}");
        // Every stream recorded from the episode's start at its rate. (A loaded machine may
        // delay a frame past two periods, which the cadence flags; a stream joined late or
        // missing shows as a low rate or a gap of seconds.)
        let cadence = sidecar.cadence.as_ref().unwrap();
        for (topic, ch) in &cadence.channels {
            if ch.target_hz.is_some() {
                assert!(ch.worst_gap_ms < 500.0, "{order:?}: {topic}: {ch:?}");
                assert!(
                    !ch.flags.iter().any(|f| f.starts_with("low rate")),
                    "{order:?}: {topic}: {ch:?}"
                );
            }
        }
        for topic in [
            "robot/state",
            "camera/static/rgb",
            "camera/gripper/depth",
            "teleop/status",
        ] {
            let key = format!("taco/r1/{topic}");
            assert!(
                cadence.channels.get(&key).is_some_and(|c| c.messages > 10),
                "{order:?}: {key}"
            );
        }
        eprintln!(
            "{order:?}: {id}, {:.1} s recorded, flags {:?}, {:.1} s in all",
            sidecar.duration_s,
            sidecar.flags,
            t0.elapsed().as_secs_f64()
        );
    }
}
