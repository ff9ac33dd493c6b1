//! The policy server end to end on real Zenoh sessions (loopback): the handshake, acting for
//! LMP / TACO-RL / CQL+HER checkpoints, batched = unbatched, typed refusals, a checkpoint
//! swap announced by a trainer, a closed loop against the real simulator node that stops when
//! the simulator's state goes stale, and `taco eval`'s rollouts against the served policy.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

mod common;

use std::path::Path;
use std::time::Duration;

use common::Served;
use taco_bus::{Bus, Delivery};
use taco_policy_server::engine::{Engine, Pending};
use taco_policy_server::handle::EngineHandle;
use taco_policy_server::model::{LoadedPolicy, fresh_checkpoint};
use taco_policy_server::node::ServeArgs;
use taco_proto::{
    ActReply, ActRequest, Blob, EeCommand, ErrorCode, Goal, ImageFrame, Observation, PolicyCommand,
    PolicyControl, PolicyInfo, PolicyStatus, now_ns,
};
use taco_trainer::checkpoint::Checkpoint;
use taco_trainer::config::{Algorithm, TrainConfig};

/// The simulator's scene_obs width.
fn scene_obs_dim() -> i64 {
    let state = taco_sim::scene::Scene::default().snapshot(0);
    taco_proto::conventions::scene_obs(&state).1.len() as i64
}

fn cfg(preset: &str, sets: &[&str]) -> TrainConfig {
    let sets: Vec<String> = sets.iter().map(|s| (*s).to_owned()).collect();
    TrainConfig::resolve(preset, None, &sets).unwrap()
}

fn image_checkpoint(dir: &Path, algorithm: Algorithm, id: &str, seed: u64) -> Checkpoint {
    let seed = format!("seed={seed}");
    fresh_checkpoint(dir, id, algorithm, &cfg("cpu", &[seed.as_str()]), 0).unwrap()
}

fn state_checkpoint(dir: &Path, algorithm: Algorithm, id: &str) -> Checkpoint {
    fresh_checkpoint(dir, id, algorithm, &cfg("state", &[]), scene_obs_dim()).unwrap()
}

fn observation(info: &PolicyInfo, shade: u8, x: f32) -> Observation {
    let images = info
        .cameras
        .iter()
        .map(|c| {
            let bpp = if c.encoding == "16UC1" { 2 } else { 3 };
            // A gradient, so that images differ between rows and steps.
            let data = (0..c.width * c.height * bpp)
                .map(|i| shade.wrapping_add((i % 251) as u8))
                .collect();
            ImageFrame {
                camera: c.camera.clone(),
                encoding: c.encoding.clone(),
                width: c.width,
                height: c.height,
                data: Blob(data),
            }
        })
        .collect();
    let mut robot_obs = vec![
        0.5, 0.0, 0.3, 3.1, 0.0, 0.0, 0.04, 0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8, -1.0,
    ];
    robot_obs[0] += x;
    Observation {
        robot_obs,
        scene_obs: vec![0.1; info.scene_obs_dim as usize],
        images,
    }
}

fn request(session: &str, seq: u64, obs: Observation, goal: Option<Observation>) -> ActRequest {
    ActRequest {
        session_id: session.into(),
        stamp_ns: 1000 + seq,
        seq,
        observation: obs,
        goal,
    }
}

fn pending(r: ActRequest) -> Pending {
    Pending {
        request: r,
        received_ns: now_ns(),
    }
}

/// Four sessions, 20 steps (a re-plan at step 15): each in its own pass, then all four in one
/// pass. The same actions and plan ids, because each session draws its own noise.
#[test]
fn batched_and_unbatched_requests_return_the_same_actions() {
    let dir = tempfile::tempdir().unwrap();
    for (alg, id) in [
        (Algorithm::Lmp, "lmp-00000001"),
        (Algorithm::Tacorl, "tacorl-00000001"),
        (Algorithm::CqlHer, "cql-her-00000001"),
    ] {
        let ck = image_checkpoint(dir.path(), alg, id, 4);
        let info = LoadedPolicy::load(&ck, tch::Device::Cpu).unwrap().info("p");
        let run = |batched: bool| -> Vec<Vec<([f32; 7], u64)>> {
            let policy = LoadedPolicy::load(&ck, tch::Device::Cpu).unwrap();
            let mut engine = Engine::new(policy, 7);
            let mut out = vec![Vec::new(); 4];
            for step in 0..20u64 {
                let reqs: Vec<ActRequest> = (0..4)
                    .map(|s| {
                        let goal = (step == 0).then(|| observation(&info, 200 - s as u8, 0.05));
                        let obs = observation(&info, (s * 10 + step) as u8, 0.001 * step as f32);
                        request(&format!("s{s}"), step, obs, goal)
                    })
                    .collect();
                let replies: Vec<ActReply> = if batched {
                    engine
                        .act(reqs.into_iter().map(pending).collect(), now_ns)
                        .into_iter()
                        .map(Result::unwrap)
                        .collect()
                } else {
                    reqs.into_iter()
                        .map(|r| engine.act(vec![pending(r)], now_ns).remove(0).unwrap())
                        .collect()
                };
                for (s, r) in replies.into_iter().enumerate() {
                    assert_eq!(r.request_seq, step);
                    out[s].push((r.action, r.plan_id));
                }
            }
            if batched {
                assert!(
                    engine.stats.mean_batch() > 3.9,
                    "not batched: {}",
                    engine.stats.mean_batch()
                );
            }
            out
        };
        let one = run(false);
        let all = run(true);
        for s in 0..4 {
            for step in 0..20 {
                let (a, pa) = one[s][step];
                let (b, pb) = all[s][step];
                assert_eq!(pa, pb, "{id} session {s} step {step}: plan ids differ");
                for d in 0..7 {
                    assert!(
                        (a[d] - b[d]).abs() < 1e-4,
                        "{id} session {s} step {step} dim {d}: {} vs {}",
                        a[d],
                        b[d]
                    );
                }
            }
        }
        if alg != Algorithm::CqlHer {
            // Re-planned every 15 steps: plan 1 for steps 0–14, plan 2 from step 15.
            assert_eq!(one[0][14].1, 1);
            assert_eq!(one[0][15].1, 2);
        }
        // Sessions differ from each other (their inputs and noise differ).
        assert_ne!(one[0][3].0, one[1][3].0);
    }
}

/// A chain's subgoals each get their own noise stream: goal A, then B, then A again from the
/// same observations draws new noise the second time (the same session's first visit to A
/// is not replayed), while a fresh session with goal A replays its first visit exactly.
#[test]
fn each_goal_of_a_session_draws_its_own_noise() {
    let dir = tempfile::tempdir().unwrap();
    let ck = image_checkpoint(dir.path(), Algorithm::Lmp, "lmp-00000001", 4);
    let info = LoadedPolicy::load(&ck, tch::Device::Cpu).unwrap().info("p");
    let mut engine = Engine::new(LoadedPolicy::load(&ck, tch::Device::Cpu).unwrap(), 7);
    let (goal_a, goal_b) = (
        observation(&info, 200, 0.05),
        observation(&info, 100, -0.05),
    );
    let mut seq = 0;
    let mut visit = |engine: &mut Engine, session: &str, goal: &Observation| -> Vec<[f32; 7]> {
        (0..5u64)
            .map(|step| {
                seq += 1;
                let g = (step == 0).then(|| goal.clone());
                let obs = observation(&info, step as u8, 0.001 * step as f32);
                let r = request(session, seq, obs, g);
                engine
                    .act(vec![pending(r)], now_ns)
                    .remove(0)
                    .unwrap()
                    .action
            })
            .collect()
    };
    let first = visit(&mut engine, "chain", &goal_a);
    let _ = visit(&mut engine, "chain", &goal_b);
    let again = visit(&mut engine, "chain", &goal_a);
    assert_ne!(
        first, again,
        "goal A's noise was replayed on its second visit"
    );
    let mut fresh = Engine::new(LoadedPolicy::load(&ck, tch::Device::Cpu).unwrap(), 7);
    assert_eq!(
        first,
        visit(&mut fresh, "chain", &goal_a),
        "not reproducible"
    );
}

async fn start(ck: &Checkpoint, name: &str, model: Option<&str>, cache: &Path) -> Served {
    let policy = LoadedPolicy::load(ck, tch::Device::Cpu).unwrap();
    let mut args = ServeArgs::in_process(cache.to_owned());
    args.model = model.map(str::to_owned);
    args.no_follow = model.is_none();
    args.threads = Some(1);
    common::serve(policy, name, args).await
}

async fn act(bus: &Bus, name: &str, req: &ActRequest) -> Result<ActReply, taco_bus::QueryError> {
    let key = bus.keys().policy_act(name).unwrap();
    bus.get_one::<ActRequest, ActReply>(&key, Some(req), Duration::from_secs(10))
        .await
        .unwrap()
}

fn remote_code(e: &taco_bus::QueryError) -> ErrorCode {
    match e {
        taco_bus::QueryError::Remote(r) => r.code,
        other => panic!("not a typed refusal: {other}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn acts_over_zenoh_and_refuses_bad_requests_with_typed_errors() {
    let dir = tempfile::tempdir().unwrap();
    let ck = image_checkpoint(dir.path(), Algorithm::Tacorl, "tacorl-00000001", 1);
    let s = start(&ck, "pi", None, dir.path()).await;
    let bus = &s.client;
    let key = bus.keys().policy_info("pi").unwrap();
    let info: PolicyInfo = bus
        .get_one::<ActRequest, PolicyInfo>(&key, None, Duration::from_secs(5))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(info, s.info);
    assert_eq!(info.model, "tacorl");
    assert_eq!(info.checkpoint_id, "tacorl-00000001");
    assert_eq!(info.cameras.len(), 1);
    assert_eq!((info.cameras[0].width, info.cameras[0].height), (64, 64));
    assert_eq!(info.plan_duration_steps, 15);
    assert_eq!(info.rate_hz, 15.0);

    let goal = observation(&info, 50, 0.1);
    let first = act(
        bus,
        "pi",
        &request("a", 0, observation(&info, 1, 0.0), Some(goal.clone())),
    )
    .await
    .unwrap();
    assert_eq!(first.request_stamp_ns, 1000);
    assert_eq!(first.checkpoint_id, "tacorl-00000001");
    assert_eq!(first.plan_id, 1);
    assert!(first.timing.inference_ns > 0);
    assert!(first.action.iter().all(|v| v.is_finite() && v.abs() <= 1.0));
    // The session keeps its plan without the goal; a new goal resets it.
    let second = act(
        bus,
        "pi",
        &request("a", 1, observation(&info, 2, 0.0), None),
    )
    .await
    .unwrap();
    assert_eq!(second.plan_id, 1);
    let mut other_goal = goal.clone();
    other_goal.robot_obs[1] += 0.1;
    let third = act(
        bus,
        "pi",
        &request("a", 2, observation(&info, 3, 0.0), Some(other_goal)),
    )
    .await
    .unwrap();
    assert_eq!(third.plan_id, 2);

    // A new session without a goal.
    let e = act(
        bus,
        "pi",
        &request("b", 0, observation(&info, 1, 0.0), None),
    )
    .await
    .unwrap_err();
    assert_eq!(remote_code(&e), ErrorCode::BadRequest);
    // Any image size is resized as the training data was (one whose bytes do not fill its
    // header does not pass the wire's validation); a camera the model does not read is the
    // wrong shape.
    let mut resized = observation(&info, 1, 0.0);
    resized.images[0].width = 32;
    resized.images[0].data = Blob(vec![0; 32 * 64 * 3]);
    act(bus, "pi", &request("a", 4, resized, None))
        .await
        .unwrap();
    let mut other = observation(&info, 1, 0.0);
    other.images[0].camera = "no_such_camera".into();
    let e = act(bus, "pi", &request("a", 5, other, None))
        .await
        .unwrap_err();
    assert_eq!(remote_code(&e), ErrorCode::WrongShape);
    let mut no_image = observation(&info, 1, 0.0);
    no_image.images.clear();
    let e = act(bus, "pi", &request("a", 6, no_image, None))
        .await
        .unwrap_err();
    assert_eq!(remote_code(&e), ErrorCode::WrongShape);
    // Bytes that are not an ActRequest, and no payload at all.
    let replies = bus
        .session()
        .get(bus.keys().policy_act("pi").unwrap())
        .payload(vec![0xffu8, 0, 1, 2])
        .encoding(taco_bus::zenoh::bytes::Encoding::from(
            <ActRequest as taco_proto::WireMessage>::ENCODING,
        ))
        .timeout(Duration::from_secs(5))
        .await
        .unwrap();
    let reply = replies.recv_async().await.unwrap();
    let err = reply.result().unwrap_err();
    let decoded: taco_proto::ErrorReply =
        taco_proto::decode(&err.encoding().to_string(), &err.payload().to_bytes()).unwrap();
    assert_eq!(decoded.code, ErrorCode::BadRequest);
    let e = bus
        .get_one::<ActRequest, ActReply>(
            &bus.keys().policy_act("pi").unwrap(),
            None,
            Duration::from_secs(5),
        )
        .await
        .unwrap()
        .unwrap_err();
    assert_eq!(remote_code(&e), ErrorCode::BadRequest);
    // The server is still serving.
    act(
        bus,
        "pi",
        &request("a", 5, observation(&info, 4, 0.0), None),
    )
    .await
    .unwrap();

    // Status and liveliness for the dashboard.
    let mut status = bus
        .subscriber::<PolicyStatus>(&bus.keys().policy_status("pi").unwrap(), Delivery::Queue(8))
        .await
        .unwrap();
    let st = tokio::time::timeout(Duration::from_secs(5), status.recv())
        .await
        .unwrap()
        .unwrap()
        .msg;
    assert_eq!(st.checkpoint_id, "tacorl-00000001");
    assert!(st.requests >= 7, "{st:?}");
    assert!(st.errors >= 3, "{st:?}");
    assert!(st.latency_p50_ms > 0.0 && st.latency_p99_ms >= st.latency_p50_ms);
    let alive = bus.alive_tokens(Duration::from_secs(2)).await.unwrap();
    assert!(
        alive.iter().any(|t| t.ends_with("alive/policy/pi")),
        "{alive:?}"
    );

    s.stop.send(()).unwrap();
    let report = s.task.await.unwrap();
    assert!(report.requests >= 7);
}

/// Requests queued before a swap are answered by the old checkpoint, later ones by the new.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_swap_is_ordered_behind_the_queued_requests() {
    let dir = tempfile::tempdir().unwrap();
    let old = image_checkpoint(dir.path(), Algorithm::Lmp, "lmp-00000001", 1);
    let new = image_checkpoint(dir.path(), Algorithm::Lmp, "lmp-00000002", 2);
    let policy = LoadedPolicy::load(&old, tch::Device::Cpu).unwrap();
    let info = policy.info("p");
    let (handle, _join) = EngineHandle::spawn(Engine::new(policy, 0), "p", Some(1)).unwrap();
    let goal = observation(&info, 9, 0.0);
    let r = |seq| {
        pending(request(
            "s",
            seq,
            observation(&info, seq as u8, 0.0),
            Some(goal.clone()),
        ))
    };
    let next = LoadedPolicy::load(&new, tch::Device::Cpu).unwrap();
    let (a, swapped, b) = tokio::join!(handle.act(r(0)), handle.swap(next), handle.act(r(1)));
    assert_eq!(a.unwrap().checkpoint_id, "lmp-00000001");
    assert_eq!(swapped.unwrap().checkpoint_id, "lmp-00000002");
    let b = b.unwrap();
    assert_eq!(b.checkpoint_id, "lmp-00000002");
    // The session re-planned on the new network.
    assert_eq!(b.plan_id, 2);
}

/// A trainer announces a new checkpoint on `taco/models/<name>/checkpoint`; the server
/// fetches it over the bus, verifies it, and serves it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn follows_a_checkpoint_announced_by_a_trainer() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run/checkpoints");
    let first = image_checkpoint(&run, Algorithm::Lmp, "lmp-00000010", 1);
    let s = start(&first, "follow", Some("follow"), &dir.path().join("cache")).await;
    // The trainer side: serve the run's checkpoint files, then announce the next one.
    let trainer_bus = s.client.clone();
    let latest = taco_trainer::node::Latest::default();
    let second = image_checkpoint(&run, Algorithm::Lmp, "lmp-00000020", 2);
    let (tstop, tstopped) = tokio::sync::oneshot::channel::<()>();
    let serve_dir = run.clone();
    let latest2 = latest.clone();
    let files = tokio::spawn(async move {
        taco_trainer::node::serve(&trainer_bus, "follow", serve_dir, latest2, async {
            let _ = tstopped.await;
        })
        .await
        .unwrap()
    });
    tokio::time::sleep(Duration::from_millis(300)).await;
    let ann = taco_trainer::node::announcement("follow", &second, 1).unwrap();
    taco_trainer::node::announce(&s.client, &ann, &latest)
        .await
        .unwrap();
    let info_key = s.client.keys().policy_info("follow").unwrap();
    let mut swapped = false;
    for _ in 0..100 {
        let info: PolicyInfo = s
            .client
            .get_one::<ActRequest, PolicyInfo>(&info_key, None, Duration::from_secs(2))
            .await
            .unwrap()
            .unwrap();
        if info.checkpoint_id == "lmp-00000020" {
            swapped = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(swapped, "the announced checkpoint was not swapped in");
    let goal = observation(&s.info, 3, 0.0);
    let reply = act(
        &s.client,
        "follow",
        &request("x", 0, observation(&s.info, 1, 0.0), Some(goal)),
    )
    .await
    .unwrap();
    assert_eq!(reply.checkpoint_id, "lmp-00000020");
    assert!(
        dir.path()
            .join("cache/follow/lmp-00000020.safetensors")
            .is_file()
    );
    tstop.send(()).unwrap();
    files.await.unwrap();
    s.stop.send(()).unwrap();
    assert_eq!(s.task.await.unwrap().swaps, 1);
}

/// Waits `settle_ms` for the loop to notice, drops what was sent meanwhile, and checks that
/// nothing more arrives within `quiet_ms`.
async fn assert_commands_end(
    cmds: &mut taco_bus::Subscriber<EeCommand>,
    settle_ms: u64,
    quiet_ms: u64,
    after: &str,
) {
    tokio::time::sleep(Duration::from_millis(settle_ms)).await;
    while cmds.try_recv().is_some() {}
    tokio::time::sleep(Duration::from_millis(quiet_ms)).await;
    assert!(
        cmds.try_recv().is_none(),
        "commands kept coming after {after}"
    );
}

/// A closed loop against the real simulator node: the server subscribes to the robot's state
/// and scene, sends `robot/cmd` targets at 15 Hz, stops on `stop`, on another policy's start
/// for the robot and on its timeout, and stops by itself when the simulator goes away (its
/// inputs older than 200 ms).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_closed_loop_drives_the_simulator_and_stops_on_stale_sensors() {
    let dir = tempfile::tempdir().unwrap();
    let ck = state_checkpoint(dir.path(), Algorithm::Tacorl, "tacorl-00000001");
    let s = start(&ck, "loop", None, dir.path()).await;
    let bus = s.client.clone();
    // The simulator on the client's side of the loopback pair.
    let (sim_stop, sim_stopped) = tokio::sync::oneshot::channel::<()>();
    let sim_bus = bus.clone();
    let sim = tokio::spawn(async move {
        let args = taco_sim::node::SimArgs::default();
        taco_sim::node::run(&sim_bus, &args, async {
            let _ = sim_stopped.await;
        })
        .await
        .unwrap()
    });
    let mut cmds = bus
        .subscriber::<EeCommand>(&bus.keys().robot_cmd(), Delivery::Queue(256))
        .await
        .unwrap();
    let mut scene = bus
        .subscriber::<taco_proto::SceneState>(&bus.keys().sim_scene(), Delivery::Latest)
        .await
        .unwrap();
    let goal_scene = tokio::time::timeout(Duration::from_secs(10), scene.recv())
        .await
        .unwrap()
        .unwrap()
        .msg;
    let control = PolicyControl {
        stamp_ns: now_ns(),
        seq: 1,
        command: PolicyCommand::Start {
            policy: "loop".into(),
            goal: Goal::Scene {
                scene: Box::new(goal_scene),
            },
            timeout_s: Some(30.0),
        },
    };
    bus.put(&bus.keys().policy_control(), &control)
        .await
        .unwrap();
    let mut got = Vec::new();
    let t0 = std::time::Instant::now();
    while got.len() < 15 && t0.elapsed() < Duration::from_secs(15) {
        if let Ok(Ok(c)) = tokio::time::timeout(Duration::from_secs(1), cmds.recv()).await {
            got.push(c.msg);
        }
    }
    assert!(got.len() >= 15, "only {} commands in 15 s", got.len());
    assert!(
        got.iter()
            .all(|c| c.source == taco_proto::CommandSource::Policy)
    );
    assert!(got.windows(2).all(|w| w[1].seq == w[0].seq + 1));
    // About 15 Hz.
    let span_s = (got.last().unwrap().stamp_ns - got[0].stamp_ns) as f64 / 1e9;
    let rate = (got.len() - 1) as f64 / span_s;
    assert!((10.0..20.0).contains(&rate), "closed loop at {rate:.1} Hz");
    let mut status = bus
        .subscriber::<PolicyStatus>(
            &bus.keys().policy_status("loop").unwrap(),
            Delivery::Queue(8),
        )
        .await
        .unwrap();
    let st = tokio::time::timeout(Duration::from_secs(5), status.recv())
        .await
        .unwrap()
        .unwrap()
        .msg;
    assert_eq!(st.closed_loop_robots, vec!["r1".to_owned()]);

    // Stop: the commands end; start again: they resume with a fresh controller.
    let stop = PolicyControl {
        stamp_ns: now_ns(),
        seq: 2,
        command: PolicyCommand::Stop,
    };
    bus.put(&bus.keys().policy_control(), &stop).await.unwrap();
    assert_commands_end(&mut cmds, 400, 500, "stop").await;
    let restart = PolicyControl {
        seq: 3,
        ..control.clone()
    };
    bus.put(&bus.keys().policy_control(), &restart)
        .await
        .unwrap();
    let again = tokio::time::timeout(Duration::from_secs(5), cmds.recv())
        .await
        .unwrap()
        .unwrap()
        .msg;
    assert_eq!(
        again.seq, 1,
        "a restarted loop starts a new command sequence"
    );

    // Another policy takes the robot: ours lets go.
    let other = PolicyControl {
        stamp_ns: now_ns(),
        seq: 4,
        command: PolicyCommand::Start {
            policy: "someone-else".into(),
            goal: Goal::Scene {
                scene: Box::new(taco_sim::scene::Scene::default().snapshot(0)),
            },
            timeout_s: None,
        },
    };
    bus.put(&bus.keys().policy_control(), &other).await.unwrap();
    assert_commands_end(&mut cmds, 400, 500, "another policy took the robot").await;

    // A loop with a 1 s timeout ends by itself.
    let mut timed = control.clone();
    timed.seq = 5;
    if let PolicyCommand::Start { timeout_s, .. } = &mut timed.command {
        *timeout_s = Some(1.0);
    }
    bus.put(&bus.keys().policy_control(), &timed).await.unwrap();
    tokio::time::timeout(Duration::from_secs(5), cmds.recv())
        .await
        .unwrap()
        .unwrap();
    assert_commands_end(&mut cmds, 1600, 500, "the timeout").await;
    let mut last = control.clone();
    last.seq = 6;
    bus.put(&bus.keys().policy_control(), &last).await.unwrap();
    tokio::time::timeout(Duration::from_secs(5), cmds.recv())
        .await
        .unwrap()
        .unwrap();

    // The simulator stops: no state arrives, the loop must stop within ~200 ms + a tick.
    sim_stop.send(()).unwrap();
    let report = sim.await.unwrap();
    assert!(report.commands_accepted > 0, "{report:?}");
    assert_commands_end(&mut cmds, 600, 700, "the sensors went stale").await;
    let mut stopped = false;
    for _ in 0..5 {
        let st = tokio::time::timeout(Duration::from_secs(3), status.recv())
            .await
            .unwrap()
            .unwrap()
            .msg;
        if st.closed_loop_robots.is_empty() {
            stopped = true;
            break;
        }
    }
    assert!(stopped, "the closed loop is still listed");
    s.stop.send(()).unwrap();
    assert_eq!(s.task.await.unwrap().closed_loops, 4);
}

/// `taco eval`'s rollouts against the served policy, over the bus: every case is scored,
/// and the parallel rollouts share forward passes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn eval_rollouts_run_against_the_served_policy() {
    use taco_eval::{GoalSetConfig, Protocol, goal_sets, record_play};
    let dir = tempfile::tempdir().unwrap();
    let ck = image_checkpoint(dir.path(), Algorithm::Tacorl, "tacorl-00000001", 3);
    let s = start(&ck, "ev", None, dir.path()).await;
    let log = record_play(11, 3.0, 15, |_, _| {});
    let cfg = GoalSetConfig {
        per_task: 1,
        single_s: 1.0,
        ..GoalSetConfig::default()
    };
    let sets = goal_sets(&log, &cfg);
    let cases: Vec<_> = sets.get(Protocol::Single).iter().take(6).cloned().collect();
    assert!(cases.len() >= 4, "too few goal cases: {}", cases.len());
    let info = taco_eval::node::handshake(&s.client, "ev", Duration::from_secs(5))
        .await
        .unwrap();
    let spec = taco_eval::InputSpec::from_info(&info).unwrap();
    let results = taco_eval::node::run_policy(
        &s.client,
        "ev",
        &spec,
        &log,
        &cases,
        &cfg,
        4,
        Duration::from_secs(10),
        |_, _| {},
    )
    .await
    .unwrap();
    assert_eq!(results.len(), cases.len());
    for (r, c) in results.iter().zip(&cases) {
        assert_eq!(r.start, c.start);
        assert!(r.steps >= 1 && r.steps <= 15, "{r:?}");
    }
    let mut status = s
        .client
        .subscriber::<PolicyStatus>(
            &s.client.keys().policy_status("ev").unwrap(),
            Delivery::Queue(8),
        )
        .await
        .unwrap();
    let st = tokio::time::timeout(Duration::from_secs(5), status.recv())
        .await
        .unwrap()
        .unwrap()
        .msg;
    assert!(
        st.mean_batch > 1.5,
        "parallel rollouts were not batched: {st:?}"
    );
    s.stop.send(()).unwrap();
    s.task.await.unwrap();
}

/// The in-process rollout check behind checkpoint selection: every case of its fixed goal set
/// rolled out through the serving engine, the same score for the same checkpoint, per-task
/// counts that add up, and a checkpoint of another rate refused.
#[test]
fn the_rollout_check_judges_a_checkpoint_through_the_serving_engine() {
    use taco_policy_server::select::{CheckError, CheckSpec, RolloutCheck};
    let dir = tempfile::tempdir().unwrap();
    let ck = state_checkpoint(dir.path(), Algorithm::Lmp, "lmp-00000001");
    let spec = CheckSpec {
        seed: 2_000_003,
        minutes: 3.0,
        per_task: 1,
        parallel: 8,
        rate_hz: 15,
    };
    let check = RolloutCheck::new(spec.clone()).unwrap();
    assert!(check.cases() >= 5, "cases: {}", check.cases());
    let a = check.judge(&ck).unwrap();
    assert_eq!(a.rollouts, check.cases());
    assert_eq!(
        a.per_task.values().map(|(_, n)| n).sum::<usize>(),
        a.rollouts
    );
    assert!((0.0..=1.0).contains(&a.success), "{a:?}");
    assert_eq!(
        a,
        check.judge(&ck).unwrap(),
        "the same checkpoint judged twice"
    );
    let other = RolloutCheck::new(CheckSpec {
        rate_hz: 10,
        ..spec
    })
    .unwrap();
    assert!(matches!(other.judge(&ck), Err(CheckError::Rate { .. })));
}
