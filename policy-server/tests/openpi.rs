//! The openpi endpoint against openpi's released client. A served TACO-RL checkpoint plays a
//! whole single-task episode of the simulator (the evaluation harness's rollout, to its time
//! limit) twice: once over Zenoh, once through `openpi_client.WebsocketClientPolicy` (the
//! `.venv-openpi` made by `make setup`; tests/python/openpi_episode.py is the robot side: it
//! gets each observation from this test and calls `infer`). Both servers start alike, so
//! every action, plan id and re-plan must be the same on both paths. Then refused messages:
//! each gets an error reply, and the server answers the next good one.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

mod common;

use std::io::{BufRead as _, BufReader, Write as _};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Duration;

use base64::Engine as _;
use taco_eval::{
    GoalCase, GoalSetConfig, InputSpec, PlayLog, RolloutBatch, goal_sets, record_play,
};
use taco_policy_server::model::{LoadedPolicy, fresh_checkpoint};
use taco_policy_server::node::ServeArgs;
use taco_proto::{ActReply, ActRequest, Observation};
use taco_trainer::config::{Algorithm, TrainConfig};

const API_KEY: &str = "openpi-test-key";

fn openpi_python() -> PathBuf {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.venv-openpi/bin/python");
    assert!(p.exists(), "{} is missing: run `make setup`", p.display());
    p
}

fn observation_json(o: &Observation) -> serde_json::Value {
    let b64 = base64::engine::general_purpose::STANDARD;
    serde_json::json!({
        "robot_obs": o.robot_obs,
        "scene_obs": o.scene_obs,
        "images": o.images.iter().map(|i| serde_json::json!({
            "camera": i.camera, "encoding": i.encoding, "width": i.width, "height": i.height,
            "data": b64.encode(&i.data.0),
        })).collect::<Vec<_>>(),
    })
}

/// One step's action and plan, from either path.
type Step = ([f32; 7], u64);

/// Three single-task episodes of held-out play, played the same way on both paths.
struct Episodes {
    log: PlayLog,
    cfg: GoalSetConfig,
    cases: Vec<GoalCase>,
}

impl Episodes {
    fn new() -> Self {
        let log = record_play(11, 3.0, 15, |_, _| {});
        let cfg = GoalSetConfig::default();
        let mut cases = goal_sets(&log, &cfg).single;
        cases.truncate(3);
        Self { log, cfg, cases }
    }

    /// Plays them one after the other (a session each, to its end: success or the time
    /// limit): `act` answers each request.
    async fn play<F, Fut>(&self, input: &InputSpec, mut act: F) -> Vec<Step>
    where
        F: FnMut(ActRequest) -> Fut,
        Fut: Future<Output = Step>,
    {
        let mut batch = RolloutBatch::new(&self.log, &self.cases, &self.cfg, input, 1, "episode");
        let mut steps = Vec::new();
        loop {
            let requests = batch.requests().unwrap();
            let Some(request) = requests.into_iter().next() else {
                break;
            };
            let step = act(request).await;
            steps.push(step);
            batch.apply(vec![Some(step.0)]);
        }
        steps
    }
}

/// A fresh TACO-RL checkpoint served as `name`, with the WebSocket endpoint on `websocket`.
async fn server(name: &str, websocket: Option<u16>) -> (common::Served, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = TrainConfig::resolve("cpu", None, &[]).unwrap();
    let ck = fresh_checkpoint(dir.path(), "tacorl-00000007", Algorithm::Tacorl, &cfg, 0).unwrap();
    let policy = LoadedPolicy::load(&ck, tch::Device::Cpu).unwrap();
    let mut args = ServeArgs::in_process(dir.path().join("cache"));
    args.threads = Some(1);
    args.websocket = websocket.map(|p| std::net::SocketAddr::from(([127, 0, 0, 1], p)));
    args.websocket_api_key = websocket.map(|_| API_KEY.to_owned());
    (common::serve(policy, name, args).await, dir)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn openpi_s_client_plays_an_episode_as_the_zenoh_path_does() {
    let python = openpi_python();
    let episodes = Episodes::new();
    // Over Zenoh.
    let (served, _dir) = server("tacorl", None).await;
    let info = served.info.clone();
    let input = InputSpec::from_info(&info).unwrap();
    let bus = served.client.clone();
    let key = bus.keys().policy_act("tacorl").unwrap();
    let zenoh = episodes
        .play(&input, |req| {
            let (bus, key) = (bus.clone(), key.clone());
            async move {
                let reply: ActReply = bus
                    .get_one::<ActRequest, ActReply>(&key, Some(&req), Duration::from_secs(10))
                    .await
                    .unwrap()
                    .unwrap();
                (reply.action, reply.plan_id)
            }
        })
        .await;
    served.stop.send(()).unwrap();
    served.task.await.unwrap();
    bus.close().await.unwrap();

    // Through openpi's client, on a server started the same way.
    let port = common::free_port();
    let (served, _dir) = server("tacorl", Some(port)).await;
    let script =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/python/openpi_episode.py");
    let mut child = Command::new(python)
        .arg(script)
        .arg(format!("ws://127.0.0.1:{port}"))
        .arg(API_KEY)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut to_py = child.stdin.take().unwrap();
    let mut from_py = BufReader::new(child.stdout.take().unwrap());
    let mut infer_ms = Vec::new();
    let via_openpi = episodes
        .play(&input, |req| {
            let line = serde_json::json!({
                "session_id": req.session_id,
                "observation": observation_json(&req.observation),
                "goal": req.goal.as_ref().map(observation_json),
            });
            writeln!(to_py, "{line}").unwrap();
            let mut answer = String::new();
            from_py.read_line(&mut answer).unwrap();
            let v: serde_json::Value =
                serde_json::from_str(&answer).unwrap_or_else(|e| panic!("{e}: {answer:?}"));
            infer_ms.push(v["infer_ms"].as_f64().unwrap());
            let a: Vec<f32> = v["actions"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap() as f32)
                .collect();
            let step = (
                <[f32; 7]>::try_from(a).unwrap(),
                v["plan_id"].as_u64().unwrap(),
            );
            async move { step }
        })
        .await;
    writeln!(to_py, "{}", serde_json::json!({"end": true})).unwrap();
    let mut last = String::new();
    from_py.read_line(&mut last).unwrap();
    assert!(child.wait().unwrap().success());
    let report: serde_json::Value = serde_json::from_str(&last).unwrap();

    // The whole episode, step for step the same as over Zenoh.
    let steps = zenoh.len();
    assert!(
        steps > 2 * info.plan_duration_steps as usize,
        "{steps} steps: the episodes should re-plan several times"
    );
    assert_eq!(report["steps"].as_u64().unwrap() as usize, steps);
    assert_eq!(via_openpi, zenoh, "the two paths acted differently");
    let replans = zenoh.windows(2).filter(|w| w[0].1 != w[1].1).count();
    assert!(replans > 2, "{replans} re-plans");
    assert!(infer_ms.iter().all(|t| *t > 0.0 && t.is_finite()));

    // The server's metadata on connect.
    let meta = &report["metadata"];
    assert_eq!(meta["model"], "tacorl");
    assert_eq!(meta["checkpoint_id"], "tacorl-00000007");
    assert_eq!(meta["action_horizon"], 1);
    assert_eq!(
        meta["cameras"].as_array().unwrap().len(),
        info.cameras.len()
    );

    // Refusals come back as errors, and the server goes on.
    let errors = &report["errors"];
    let text = |k: &str| errors[k].as_str().unwrap_or_default().to_owned();
    assert!(
        text("not_msgpack").starts_with("bad_request: not msgpack"),
        "{errors}"
    );
    assert!(
        text("no_state").contains("missing observation/state"),
        "{errors}"
    );
    // openpi's client raises the text it got, after its own "Error in inference server:".
    assert!(
        text("wrong_image").contains("wrong_shape: observation/images/"),
        "{errors}"
    );
    assert_eq!(report["after_errors"].as_array().unwrap().len(), 7);

    // Without the key, the handshake is refused.
    match tokio_tungstenite::connect_async(format!("ws://127.0.0.1:{port}")).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => assert_eq!(r.status(), 401),
        other => panic!("a client without the key got {other:?}"),
    }

    served.stop.send(()).unwrap();
    let served_report = served.task.await.unwrap();
    // The episodes and the good request after the refusals (those never reach the engine).
    assert_eq!(
        served_report.requests as usize,
        steps + 1,
        "{served_report:?}"
    );
    served.client.close().await.unwrap();
}

#[test]
fn another_address_needs_an_api_key() {
    let any = std::net::SocketAddr::from(([0, 0, 0, 0], 8000));
    let e = taco_policy_server::openpi::check(any, None).unwrap_err();
    assert!(e.contains("--websocket-api-key"), "{e}");
    assert!(taco_policy_server::openpi::check(any, Some("short")).is_err());
    assert!(taco_policy_server::openpi::check(any, Some(API_KEY)).is_ok());
    let lo = std::net::SocketAddr::from(([127, 0, 0, 1], 8000));
    assert!(taco_policy_server::openpi::check(lo, None).is_ok());
}
