//! `taco foxglove` against Foxglove's own client: the simulator publishes on loopback Zenoh,
//! the bridge serves it, and @foxglove/ws-protocol's `FoxgloveClient` (Node, over the `ws`
//! package; tests/browser/foxglove.mjs) subscribes to a camera, the TCP transform and the
//! robot state, decodes them with the schemas the bridge advertised (protobufjs from the
//! FileDescriptorSet), and sends three messages the bridge must refuse with a status while the
//! data keeps coming. Then the connection rules: the subprotocol, loopback host names, tokens.
#![allow(clippy::unwrap_used)]

mod common;

use std::process::Command;
use std::time::Duration;

use taco_bus::Bus;
use taco_proto::{RobotState, WireMessage};
use taco_web::foxglove::{self, FoxgloveArgs};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;

const TOKEN: &str = "fox-token-123";

/// Starts the bridge on `bus` with `args` (port 0); returns its address and its task.
async fn bridge(
    bus: &Bus,
    args: FoxgloveArgs,
    stop: tokio::sync::watch::Receiver<bool>,
) -> (
    std::net::SocketAddr,
    tokio::task::JoinHandle<Result<foxglove::FoxgloveReport, foxglove::FoxgloveError>>,
) {
    let (addr_tx, addr_rx) = tokio::sync::oneshot::channel();
    let bus = bus.clone();
    let task = tokio::spawn(async move {
        let mut stop = stop;
        let shutdown = async move {
            let _ = stop.wait_for(|s| *s).await;
        };
        foxglove::run(&bus, &args, shutdown, |a| {
            let _ = addr_tx.send(a);
        })
        .await
    });
    (addr_rx.await.unwrap(), task)
}

/// What a plain WebSocket handshake gets: the HTTP status of the refusal, or 101.
async fn handshake(url: &str, protocol: Option<&str>, host: Option<&str>) -> u16 {
    let mut req = url.into_client_request().unwrap();
    if let Some(p) = protocol {
        req.headers_mut()
            .insert("sec-websocket-protocol", HeaderValue::from_str(p).unwrap());
    }
    if let Some(h) = host {
        req.headers_mut()
            .insert("host", HeaderValue::from_str(h).unwrap());
    }
    match tokio_tungstenite::connect_async(req).await {
        Ok((mut ws, resp)) => {
            let _ = ws.close(None).await;
            resp.status().as_u16()
        }
        Err(tokio_tungstenite::tungstenite::Error::Http(resp)) => resp.status().as_u16(),
        Err(e) => panic!("{url}: {e}"),
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn foxglove_s_client_subscribes_decodes_and_is_told_what_is_refused() {
    let (_, here) = common::browser_setup("@foxglove/ws-protocol");
    let (sim_bus, bridge_bus) = Bus::loopback_pair().await.unwrap();
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let sim = {
        let bus = sim_bus.clone();
        let mut stop = stop_rx.clone();
        tokio::spawn(async move {
            let shutdown = async move {
                let _ = stop.wait_for(|s| *s).await;
            };
            taco_sim::node::run(&bus, &taco_sim::node::SimArgs::default(), shutdown).await
        })
    };
    let args = FoxgloveArgs {
        listen: "127.0.0.1:0".parse().unwrap(),
        ..FoxgloveArgs::default()
    };
    let (addr, task) = bridge(&bridge_bus, args, stop_rx.clone()).await;

    let topics = [
        "taco/r1/camera/static/rgb",
        "taco/r1/tf/tcp",
        "taco/r1/robot/state",
    ];
    let script = here.join("tests/browser/foxglove.mjs");
    let url = format!("ws://{addr}/");
    let out = tokio::task::spawn_blocking(move || {
        Command::new("node")
            .arg(&script)
            .arg(&url)
            .arg("5")
            .args(topics)
            .output()
            .unwrap()
    })
    .await
    .unwrap();
    assert!(
        out.status.success(),
        "node: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stdout)));
    assert!(r["error"].is_null(), "{r}");
    // The client parsed every server message (a frame it cannot parse is an `error` event).
    assert!(r["errors"].is_null(), "{}", r["errors"]);
    assert_eq!(r["serverInfo"]["metadata"]["robot"], "r1", "{r}");

    // Advertised with the schemas proto holds.
    let ch = &r["channels"];
    assert_eq!(
        ch["taco/r1/camera/static/rgb"]["schemaName"],
        "foxglove.RawImage"
    );
    assert_eq!(ch["taco/r1/camera/static/rgb"]["encoding"], "protobuf");
    assert_eq!(
        ch["taco/r1/tf/tcp"]["schemaName"],
        "foxglove.FrameTransform"
    );
    assert_eq!(ch["taco/r1/robot/state"]["encoding"], "json");
    assert_eq!(ch["taco/r1/robot/state"]["schemaEncoding"], "jsonschema");
    assert_eq!(ch["taco/r1/robot/state"]["schemaName"], RobotState::NAME);

    // Decoded by protobufjs from the advertised descriptors (it names fields in camelCase).
    for m in r["messages"]["taco/r1/camera/static/rgb"]
        .as_array()
        .unwrap()
    {
        let msg = &m["message"];
        assert_eq!(msg["encoding"], "rgb8", "{msg}");
        let (w, h) = (
            msg["width"].as_u64().unwrap(),
            msg["height"].as_u64().unwrap(),
        );
        assert!(w >= 64 && h >= 48, "{msg}");
        assert_eq!(msg["data_bytes"].as_u64().unwrap(), w * h * 3);
        assert_eq!(msg["step"].as_u64().unwrap(), w * 3);
        assert!(msg["frameId"].as_str().unwrap().starts_with("static"));
    }
    let tcp = r["messages"]["taco/r1/tf/tcp"].as_array().unwrap();
    assert_eq!(tcp.len(), 5);
    for m in tcp {
        let msg = &m["message"];
        assert_eq!(
            (msg["parentFrameId"].as_str(), msg["childFrameId"].as_str()),
            (Some("base"), Some("tcp")),
            "{msg}"
        );
        let z = msg["translation"]["z"].as_f64().unwrap();
        assert!(z.is_finite() && z > 0.0, "{msg}");
        let q = &msg["rotation"];
        let norm: f64 = ["x", "y", "z", "w"]
            .iter()
            .map(|k| q[k].as_f64().unwrap_or(0.0).powi(2))
            .sum();
        assert!((norm - 1.0).abs() < 1e-6, "{msg}");
        let log_time: u64 = m["log_time_ns"].as_str().unwrap().parse().unwrap();
        assert!(log_time > 1_700_000_000_000_000_000);
    }
    for m in r["messages"]["taco/r1/robot/state"].as_array().unwrap() {
        let state: RobotState = serde_json::from_value(m["message"].clone()).unwrap();
        assert!(state.gripper_width_m >= 0.0);
    }

    // Each refused message got an error status, and the data kept coming.
    let statuses = r["statuses"].as_array().unwrap();
    let errors: Vec<&str> = statuses
        .iter()
        .filter(|s| s["level"] == 2)
        .map(|s| s["message"].as_str().unwrap())
        .collect();
    assert!(errors.iter().any(|m| m.contains("not JSON")), "{errors:?}");
    assert!(errors.iter().any(|m| m.contains("advertise")), "{errors:?}");
    assert!(errors.iter().any(|m| m.contains("99999")), "{errors:?}");
    assert!(r["after_refusals"].as_u64().unwrap() > 0, "{r}");

    // The handshake's rules.
    let url = format!("ws://{addr}/");
    let proto = Some(foxglove::protocol::SUBPROTOCOL);
    assert_eq!(handshake(&url, proto, None).await, 101);
    assert_eq!(handshake(&url, None, None).await, 400, "no subprotocol");
    assert_eq!(
        handshake(&url, proto, Some("evil.example:8765")).await,
        403,
        "a rebound host name"
    );

    let _ = stop_tx.send(true);
    let report = task.await.unwrap().unwrap();
    assert!(report.channels >= 3 && report.samples > 0, "{report:?}");
    assert!(report.sessions >= 2, "{report:?}");
    sim.await.unwrap().unwrap();
    sim_bus.close().await.unwrap();
    bridge_bus.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn another_address_needs_a_token_and_a_client_must_present_it() {
    let open = FoxgloveArgs {
        listen: "0.0.0.0:0".parse().unwrap(),
        ..FoxgloveArgs::default()
    };
    let e = foxglove::check(&open).unwrap_err().to_string();
    assert!(e.contains("--token"), "{e}");
    let short = FoxgloveArgs {
        token: Some("short".into()),
        ..FoxgloveArgs::default()
    };
    assert!(foxglove::check(&short).is_err());

    let (bus, _other) = Bus::loopback_pair().await.unwrap();
    let args = FoxgloveArgs {
        listen: "127.0.0.1:0".parse().unwrap(),
        token: Some(TOKEN.into()),
        duration_s: Some(30.0),
        ..FoxgloveArgs::default()
    };
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let (addr, task) = bridge(&bus, args, stop_rx).await;
    let proto = Some(foxglove::protocol::SUBPROTOCOL);
    let base = format!("ws://{addr}/");
    assert_eq!(handshake(&base, proto, None).await, 401);
    assert_eq!(
        handshake(&format!("{base}?token=wrong-token"), proto, None).await,
        401
    );
    assert_eq!(
        handshake(&format!("{base}?token={TOKEN}"), proto, None).await,
        101
    );
    let _ = stop_tx.send(true);
    tokio::time::timeout(Duration::from_secs(10), task)
        .await
        .unwrap()
        .unwrap()
        .unwrap();
}
