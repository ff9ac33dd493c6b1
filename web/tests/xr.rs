//! The WebXR link's socket (web/XR.md) through the real server and a real WebSocket client
//! (tokio-tungstenite): the handshake's checks, samples validated and published on the bus
//! with the bridge's seq and host-clock stamps, every kind of bad frame refused, counted and
//! never published, one headset per robot with explicit takeover, and a closed socket ending
//! the session. The browser side (IWER in chromium) is `xr_browser.rs`.
#![allow(clippy::unwrap_used)]

use std::time::{Duration, Instant};

use futures_util::{SinkExt as _, StreamExt as _};
use serde_json::{Value, json};
use taco_bus::{Bus, Delivery};
use taco_proto::{VrControllerState, now_ns};
use taco_web::WebArgs;
use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
use tokio_tungstenite::tungstenite::client::IntoClientRequest as _;
use tokio_tungstenite::tungstenite::{self, Message};

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

const TOKEN: &str = "xr-test-token-1234";

struct Fixture {
    dashboard: taco_web::Dashboard,
    peer: Bus,
    start: Instant,
}

async fn fixture() -> Fixture {
    let (bus, peer) = Bus::loopback_pair().await.unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut args = WebArgs::local(dir.path().to_owned(), vec![], vec![], 0);
    args.token = Some(TOKEN.into());
    let dashboard = taco_web::node::start(bus, &args).await.unwrap();
    Fixture {
        dashboard,
        peer,
        start: Instant::now(),
    }
}

impl Fixture {
    /// The page's clock: ms since the fixture started.
    fn t_ms(&self) -> f64 {
        self.start.elapsed().as_secs_f64() * 1e3
    }

    async fn connect(
        &self,
        robot: &str,
        auth: Option<&str>,
        origin: Option<&str>,
    ) -> Result<Ws, tungstenite::Error> {
        let url = format!("ws://{}/api/xr/ws?robot={robot}", self.dashboard.addr);
        let mut req = url.into_client_request().unwrap();
        if let Some(a) = auth {
            req.headers_mut().insert("cookie", a.parse().unwrap());
        }
        if let Some(o) = origin {
            req.headers_mut().insert("origin", o.parse().unwrap());
        }
        tokio_tungstenite::connect_async(req)
            .await
            .map(|(ws, _)| ws)
    }

    /// Connected, hello sent, welcome read.
    async fn session(&self, robot: &str, takeover: bool) -> (Ws, Value) {
        let cookie = format!("taco_token={TOKEN}");
        let origin = format!("http://{}", self.dashboard.addr);
        let mut ws = self
            .connect(robot, Some(&cookie), Some(&origin))
            .await
            .unwrap();
        send(&mut ws, &hello(takeover)).await;
        let first = next_json(&mut ws).await.unwrap();
        (ws, first)
    }

    async fn xr_status(&self) -> Value {
        let mut s = tokio::net::TcpStream::connect(self.dashboard.addr)
            .await
            .unwrap();
        let req = format!(
            "GET /api/xr HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {TOKEN}\r\nConnection: close\r\n\r\n"
        );
        s.write_all(req.as_bytes()).await.unwrap();
        let mut out = String::new();
        s.read_to_string(&mut out).await.unwrap();
        let body = out.split("\r\n\r\n").nth(1).unwrap();
        serde_json::from_str(body).unwrap()
    }

    async fn robot_xr(&self, robot: &str) -> Value {
        let s = self.xr_status().await;
        s["robots"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["robot"] == json!(robot))
            .cloned()
            .unwrap_or(Value::Null)
    }
}

fn hello(takeover: bool) -> Value {
    json!({"type": "hello", "takeover": takeover, "hand": "right", "mode": "immersive-vr", "agent": "test"})
}

fn sample(seq: u64, t_ms: f64, x: f64) -> Value {
    json!({"type": "sample", "seq": seq, "t_ms": t_ms, "p": [x, 1.2, -0.3], "q": [0.0, 0.0, 0.0, 1.0],
           "valid": true, "grip": false, "trigger": 0.25, "menu": false, "stick": [0.0, 0.5],
           "stick_pressed": false})
}

async fn send(ws: &mut Ws, v: &Value) {
    ws.send(Message::text(v.to_string())).await.unwrap();
}

/// The next text message as JSON (pings answered by the caller), or `None` when closed.
async fn next_json(ws: &mut Ws) -> Option<Value> {
    loop {
        match tokio::time::timeout(Duration::from_secs(5), ws.next())
            .await
            .unwrap()
        {
            Some(Ok(Message::Text(t))) => return Some(serde_json::from_str(t.as_str()).unwrap()),
            Some(Ok(Message::Close(_))) | None | Some(Err(_)) => return None,
            Some(Ok(_)) => {}
        }
    }
}

/// Reads until a message of `kind`, answering pings with the fixture's clock.
async fn until(f: &Fixture, ws: &mut Ws, kind: &str) -> Option<Value> {
    loop {
        let m = next_json(ws).await?;
        if m["type"] == json!("ping") && kind != "ping" {
            send(
                ws,
                &json!({"type": "pong", "id": m["id"], "t_ms": f.t_ms()}),
            )
            .await;
            continue;
        }
        if m["type"] == json!(kind) {
            return Some(m);
        }
    }
}

fn close_code(ws_result: Option<Result<Message, tungstenite::Error>>) -> Option<u16> {
    match ws_result {
        Some(Ok(Message::Close(Some(f)))) => Some(f.code.into()),
        _ => None,
    }
}

/// The next close frame's code, skipping text.
async fn closed_with(ws: &mut Ws) -> Option<u16> {
    loop {
        let m = tokio::time::timeout(Duration::from_secs(5), ws.next())
            .await
            .unwrap();
        match m {
            Some(Ok(Message::Text(_) | Message::Ping(_) | Message::Pong(_))) => {}
            other => return close_code(other),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_socket_needs_the_token_from_this_origin_for_a_valid_robot() {
    let f = fixture().await;
    let status = |r: Result<Ws, tungstenite::Error>| match r {
        Err(tungstenite::Error::Http(resp)) => resp.status().as_u16(),
        Ok(_) => 101,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(status(f.connect("r1", None, None).await), 401);
    assert_eq!(
        status(
            f.connect("r1", Some("taco_token=wrong-token-00"), None)
                .await
        ),
        401
    );
    let cookie = format!("taco_token={TOKEN}");
    assert_eq!(
        status(
            f.connect("r1", Some(&cookie), Some("http://evil.example"))
                .await
        ),
        403
    );
    assert_eq!(status(f.connect("r%2F1", Some(&cookie), None).await), 400);
    assert_eq!(status(f.connect("r1", Some(&cookie), None).await), 101);
    // Anything before hello is refused and counted; no hello in time closes (not waited here).
    let mut ws = f.connect("r9", Some(&cookie), None).await.unwrap();
    send(&mut ws, &sample(1, 1.0, 0.1)).await;
    let r = next_json(&mut ws).await.unwrap();
    assert_eq!(r["type"], json!("refused"));
    assert_eq!(r["reason"], json!("malformed"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn samples_reach_the_bus_validated_with_the_bridges_seq_and_host_stamps() {
    let f = fixture().await;
    let keys = f.peer.keys().for_robot("r1").unwrap();
    let mut sub = f
        .peer
        .subscriber::<VrControllerState>(&keys.vr_controller(), Delivery::Queue(256))
        .await
        .unwrap();
    let (mut ws, welcome) = f.session("r1", false).await;
    assert_eq!(welcome["type"], json!("welcome"));
    assert_eq!(welcome["robot"], json!("r1"));
    assert_eq!(welcome["took_over"], json!(false));
    // The clock: answer three pings at once, as the page does (one every 500 ms).
    for _ in 0..3 {
        let ping = until(&f, &mut ws, "ping").await.unwrap();
        send(
            &mut ws,
            &json!({"type": "pong", "id": ping["id"], "t_ms": f.t_ms()}),
        )
        .await;
    }
    // Each sample read 30 ms before it is sent: the stamp must say so (a receive-time stamp
    // could not).
    let mut sent = Vec::new();
    for i in 0..30u64 {
        let t_ms = f.t_ms() - 30.0;
        sent.push((now_ns(), t_ms));
        send(&mut ws, &sample(100 + i, t_ms, 0.1 + i as f64 * 1e-3)).await;
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let mut got = Vec::new();
    while got.len() < 30 {
        let r = tokio::time::timeout(Duration::from_secs(5), sub.recv())
            .await
            .unwrap()
            .unwrap();
        got.push((r.msg, r.raw.received_ns));
    }
    for (i, (m, recv_ns)) in got.iter().enumerate() {
        assert_eq!(m.seq, i as u64 + 1, "the bridge's own seq, from 1");
        assert!((m.tracking_from_controller.pos_m[0] - (0.1 + i as f64 * 1e-3)).abs() < 1e-12);
        assert!(m.tracking_valid && !m.grip && (m.trigger - 0.25).abs() < 1e-12);
        assert_eq!(m.trackpad, [0.0, 0.5]);
        // Stamped on the host clock when it was read (the page's clock is this process's, so
        // the offset's error is at most half the best loopback round trip).
        let (sent_ns, _) = sent[i];
        let read_ns = sent_ns - 30_000_000;
        assert!(
            m.stamp_ns.abs_diff(read_ns) < 5_000_000 && m.stamp_ns <= *recv_ns,
            "stamp {} read {read_ns} received {recv_ns}",
            m.stamp_ns
        );
    }
    // Statuses already queued may predate the last samples: read until one counts them all.
    let st = loop {
        let st = until(&f, &mut ws, "status").await.unwrap();
        if st["link"]["published"] == json!(30) {
            break st;
        }
    };
    assert_eq!(st["link"]["clock_measured"], json!(true));
    assert!(st["link"]["rtt_ms"].as_f64().unwrap() < 50.0);
    let r1 = f.robot_xr("r1").await;
    assert_eq!(r1["session"]["agent"], json!("test"));
    assert_eq!(r1["session"]["link"]["published"], json!(30));
    assert_eq!(r1["session"]["link"]["refused"], json!({}));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_frames_are_refused_counted_and_never_published() {
    let f = fixture().await;
    let keys = f.peer.keys().for_robot("r1").unwrap();
    let mut sub = f
        .peer
        .subscriber::<VrControllerState>(&keys.vr_controller(), Delivery::Queue(1024))
        .await
        .unwrap();
    let (mut ws, _) = f.session("r1", false).await;
    let mut t = f.t_ms();
    let mut next_t = || {
        t += 10.0;
        t
    };
    send(&mut ws, &sample(1, next_t(), 0.1)).await;
    // Malformed: not JSON, a NaN literal, a wrong type, a binary frame.
    ws.send(Message::text("{not json")).await.unwrap();
    let nan = sample(2, next_t(), 0.1).to_string().replace("0.25", "NaN");
    ws.send(Message::text(nan)).await.unwrap();
    let mut wrong = sample(3, next_t(), 0.1);
    wrong["grip"] = json!("yes");
    send(&mut ws, &wrong).await;
    ws.send(Message::binary(vec![1u8, 2, 3])).await.unwrap();
    // Oversize.
    let mut big = sample(4, next_t(), 0.1);
    big["pad"] = json!("x".repeat(5000));
    send(&mut ws, &big).await;
    // Invalid: a non-unit quaternion, a trigger past 1, a stick past 1.
    let mut q = sample(5, next_t(), 7.0);
    q["q"] = json!([0.0, 0.0, 0.0, 2.0]);
    send(&mut ws, &q).await;
    let mut tr = sample(6, next_t(), 7.0);
    tr["trigger"] = json!(1.5);
    send(&mut ws, &tr).await;
    let mut st = sample(7, next_t(), 7.0);
    st["stick"] = json!([0.0, -3.0]);
    send(&mut ws, &st).await;
    // Out of order: a frame time before the last accepted one.
    send(&mut ws, &sample(8, 0.5, 7.0)).await;
    // A flood: 500 at once (the frame times advance, so only the rate refuses them).
    tokio::time::sleep(Duration::from_millis(100)).await;
    for i in 0..500u64 {
        send(&mut ws, &sample(100 + i, next_t(), 0.2)).await;
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    send(&mut ws, &sample(1000, next_t(), 0.3)).await;
    tokio::time::sleep(Duration::from_millis(300)).await;

    let r1 = f.robot_xr("r1").await;
    let link = &r1["session"]["link"];
    let refused = &link["refused"];
    assert_eq!(refused["malformed"], json!(4), "{link}");
    assert_eq!(refused["oversize"], json!(1), "{link}");
    assert_eq!(refused["invalid"], json!(3), "{link}");
    assert_eq!(refused["out_of_order"], json!(1), "{link}");
    let flood = refused["flood"].as_u64().unwrap();
    // The budget refills at 150/s while the 500 are read, more slowly on a loaded machine.
    assert!(flood >= 250, "{link}");
    let published = link["published"].as_u64().unwrap();
    assert_eq!(published, 2 + (500 - flood), "{link}");
    // The page was told, but not 500 times.
    // Everything the server sent so far (statuses keep coming: read for a fixed time).
    let mut told = 0;
    let until_ = tokio::time::Instant::now() + Duration::from_millis(500);
    while let Ok(Some(Ok(m))) = tokio::time::timeout_at(until_, ws.next()).await {
        if let Message::Text(t) = m
            && t.as_str().contains(r#""type":"refused""#)
        {
            told += 1;
        }
    }
    assert!((1..=25).contains(&told), "{told}");
    // The bus saw exactly the published ones, none of the bad ones.
    let mut seen = 0;
    while let Ok(r) = tokio::time::timeout(Duration::from_millis(300), sub.recv()).await {
        let m = r.unwrap().msg;
        assert!(
            m.tracking_from_controller.pos_m[0] < 1.0,
            "a refused sample was published"
        );
        seen += 1;
    }
    // Controller samples are put drop-when-congested (a late one is worthless to the arm), so a
    // loaded machine loses some of a burst on the way (12 of 16 arrived once under a full
    // `make test`); the server's count is the truth, and the bus never sees more than it, nor a
    // refused one (checked above).
    assert!(
        seen <= published,
        "the bus saw {seen}, the server published {published}"
    );
    assert!(
        seen * 2 >= published,
        "the bus saw {seen} of {published} published"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_headset_per_robot_unless_it_takes_over() {
    let f = fixture().await;
    let (mut a, welcome) = f.session("r1", false).await;
    assert_eq!(welcome["type"], json!("welcome"));
    let (mut b, busy) = f.session("r1", false).await;
    assert_eq!(busy["type"], json!("busy"));
    assert_eq!(busy["agent"], json!("test"));
    assert_eq!(closed_with(&mut b).await, Some(4409));
    let (mut c, welcome) = f.session("r1", true).await;
    assert_eq!(welcome["type"], json!("welcome"));
    assert_eq!(welcome["took_over"], json!(true));
    let told = until(&f, &mut a, "taken_over").await.unwrap();
    assert_eq!(told["by"], json!("test"));
    assert_eq!(closed_with(&mut a).await, Some(4408));
    let r1 = f.robot_xr("r1").await;
    assert_eq!(r1["takeovers"], json!(1));
    assert_eq!(r1["refused_sessions"], json!(1));
    assert_eq!(r1["session"]["session"], welcome["session"]);
    // Closing ends the session: the robot is free.
    c.close(None).await.unwrap();
    let deadline = Instant::now() + Duration::from_secs(3);
    while !f.robot_xr("r1").await["session"].is_null() {
        assert!(Instant::now() < deadline, "the session outlived its socket");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let (_d, welcome) = f.session("r1", false).await;
    assert_eq!(welcome["type"], json!("welcome"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_message_past_the_sockets_limit_closes_it() {
    let f = fixture().await;
    let (mut ws, _) = f.session("r1", false).await;
    let _ = ws.send(Message::text("x".repeat(70 * 1024))).await;
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        match tokio::time::timeout(Duration::from_secs(5), ws.next()).await {
            Ok(Some(Ok(Message::Close(_))) | None | Some(Err(_))) => break,
            Ok(Some(Ok(_))) => assert!(Instant::now() < deadline),
            Err(_) => panic!("still open"),
        }
    }
    let deadline = Instant::now() + Duration::from_secs(3);
    loop {
        let r1 = f.robot_xr("r1").await;
        if r1["session"].is_null() {
            assert_eq!(r1["totals"]["refused"]["oversize"], json!(1), "{r1}");
            break;
        }
        assert!(Instant::now() < deadline, "{r1}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}
