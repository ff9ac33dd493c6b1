//! The several-machine deployment of docs/deployment.md, proven on loopback: a test CA and the
//! router's certificate made here, a Zenoh router loaded from
//! `configs/zenoh/router-tls-acl.json5` (TLS, user/password, access control), and every taco
//! service — the simulator with its scripted operator (the `robot` identity), teleop, the
//! collector and the dashboard (`--tls`, a token, listening on every address) — connecting
//! through it with `configs/zenoh/client-tls.json5` and an identity of its own, opened as the
//! CLI opens them (`--zenoh-config FILE --zenoh-connect ...`). Then, while the operator plays:
//! - no password, a wrong password, a client that does not trust the CA and plain TCP are all
//!   refused;
//! - an episode gets recorded through the router (VR → teleop → robot, cameras → collector);
//! - only `teleop` and `policy` reach a robot's `robot/cmd`;
//! - camera frames reach `policy` and `web`, never `teleop` or `trainer` (not even through a
//!   subscription on all of `taco/r1/**`);
//! - the dataset service answers `trainer` and `web`, never `teleop`, `policy` or `robot`, and
//!   only `web` may curate;
//! - the dashboard, through its own TLS, lists the episode and shows its camera frame and takes
//!   a curation edit with the token, and refuses them without.
#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use rustls::pki_types::pem::PemObject as _;
use rustls::pki_types::{CertificateDer, ServerName};
use taco_bus::{Bus, BusArgs, DatasetClient, Delivery, Mode, RawSubscriber};
use taco_proto::{
    CurationEdit, EeCommand, EpisodeEvent, EpisodeEventKind, Keys, RobotState, examples,
};
use taco_web::{WebArgs, tls};
use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
use tokio::sync::watch;

const TOKEN: &str = "deployment-token-42";
const USERS: [&str; 6] = ["teleop", "policy", "robot", "collector", "web", "trainer"];
const DENIED: Duration = Duration::from_secs(2);

fn password(user: &str) -> String {
    format!("pw-{user}-secret")
}

fn config_file(name: &str) -> String {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../configs/zenoh")
        .join(name);
    std::fs::read_to_string(path).unwrap()
}

/// `text` with `from` replaced by `to`; the committed file must still say `from`.
fn edit(text: &str, from: &str, to: &str) -> String {
    assert!(text.contains(from), "the config no longer has {from:?}");
    text.replace(from, to)
}

fn quoted(path: &Path) -> String {
    format!("{:?}", path.display().to_string())
}

/// A CA, and a router certificate for 127.0.0.1 and localhost signed by it (what the
/// configs README makes with OpenSSL), written as PEM files into `dir`.
fn make_pki(dir: &Path) {
    use rcgen::{
        BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer,
        KeyPair, KeyUsagePurpose,
    };
    let ca_key = KeyPair::generate().unwrap();
    let mut ca = CertificateParams::default();
    ca.distinguished_name
        .push(DnType::CommonName, "taco test CA");
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    let ca_cert = ca.self_signed(&ca_key).unwrap();
    let issuer = Issuer::new(ca, ca_key);

    let router_key = KeyPair::generate().unwrap();
    let mut router =
        CertificateParams::new(vec!["127.0.0.1".to_owned(), "localhost".to_owned()]).unwrap();
    router.distinguished_name.push(DnType::CommonName, "router");
    router.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth];
    let router_cert = router.signed_by(&router_key, &issuer).unwrap();

    std::fs::write(dir.join("ca.pem"), ca_cert.pem()).unwrap();
    std::fs::write(dir.join("router.pem"), router_cert.pem()).unwrap();
    std::fs::write(dir.join("router.key"), router_key.serialize_pem()).unwrap();
    let users: Vec<String> = USERS
        .iter()
        .map(|u| format!("{u}:{}", password(u)))
        .collect();
    std::fs::write(dir.join("users.txt"), users.join("\n")).unwrap();
}

/// The router's file as a lab would install it: its paths pointed at `dir`.
fn router_file(dir: &Path) -> PathBuf {
    let mut text = config_file("router-tls-acl.json5");
    for f in ["ca.pem", "router.key", "router.pem", "users.txt"] {
        text = edit(&text, &format!("\"{f}\""), &quoted(&dir.join(f)));
    }
    let path = dir.join("router.json5");
    std::fs::write(&path, text).unwrap();
    path
}

/// How a client's copy of `client-tls.json5` differs from the committed one.
enum Client<'a> {
    User(&'a str),
    WrongPassword,
    NoPassword,
    UntrustedCa,
}

fn client_file(dir: &Path, client: &Client<'_>) -> PathBuf {
    const CREDENTIALS: &str = "user: \"teleop\", password: \"change-me\"";
    let text = config_file("client-tls.json5");
    let trusted = edit(&text, "\"ca.pem\"", &quoted(&dir.join("ca.pem")));
    let as_user = |base: &str, user: &str, pw: &str| {
        edit(
            base,
            CREDENTIALS,
            &format!("user: \"{user}\", password: \"{pw}\""),
        )
    };
    let (name, text) = match client {
        Client::User(u) => (*u, as_user(&trusted, u, &password(u))),
        Client::WrongPassword => ("wrong", as_user(&trusted, "teleop", "guessed")),
        Client::NoPassword => {
            let auth = format!("auth: {{ usrpwd: {{ {CREDENTIALS} }} }},");
            ("anonymous", edit(&trusted, &auth, ""))
        }
        Client::UntrustedCa => {
            let untrusted = edit(&text, "root_ca_certificate: \"ca.pem\"", "");
            ("no-ca", as_user(&untrusted, "teleop", &password("teleop")))
        }
    };
    let path = dir.join(format!("client-{name}.json5"));
    std::fs::write(&path, text).unwrap();
    path
}

/// `--zenoh-config FILE --zenoh-connect tls/127.0.0.1:PORT`, as each service's CLI takes it.
fn bus_args(file: PathBuf, port: u16) -> BusArgs {
    BusArgs {
        config_file: Some(file),
        connect: vec![format!("tls/127.0.0.1:{port}")],
        ..BusArgs::default()
    }
}

async fn open_as(dir: &Path, port: u16, user: &str) -> Bus {
    Bus::open(&bus_args(client_file(dir, &Client::User(user)), port))
        .await
        .unwrap_or_else(|e| panic!("{user} could not connect: {e}"))
}

/// Runs `f` as a service task that ends when `stop` turns true.
fn service<T: Send + 'static, F: Future<Output = T> + Send + 'static>(
    stop: &watch::Receiver<bool>,
    f: impl FnOnce(std::pin::Pin<Box<dyn Future<Output = ()> + Send>>) -> F,
) -> tokio::task::JoinHandle<T> {
    let mut stop = stop.clone();
    let shutdown = Box::pin(async move {
        let _ = stop.wait_for(|s| *s).await;
    });
    tokio::spawn(f(shutdown))
}

/// Whether a message on `sub` arrives within `timeout`.
async fn gets_one(sub: &mut RawSubscriber, timeout: Duration) -> bool {
    tokio::time::timeout(timeout, sub.recv()).await.is_ok()
}

/// Puts a marked command on robot r2's `robot/cmd` as `bus`, then a state on an allowed key
/// over the same link, and says whether the command reached r2's robot.
async fn command_reaches(bus: &Bus, robot: &Bus, seq: u64) -> bool {
    let keys = Keys::new("taco", "r2").unwrap();
    let mut cmds = robot
        .subscriber::<EeCommand>(&keys.robot_cmd(), Delivery::Queue(64))
        .await
        .unwrap();
    let mut states = robot
        .subscriber::<RobotState>(&keys.robot_state(), Delivery::Queue(64))
        .await
        .unwrap();
    let cmd_pub = bus.publisher::<EeCommand>(&keys.robot_cmd()).await.unwrap();
    let state_pub = bus
        .publisher::<RobotState>(&keys.robot_state())
        .await
        .unwrap();
    assert!(
        state_pub
            .wait_for_subscribers(Duration::from_secs(10))
            .await
            .unwrap()
    );
    let mut cmd = examples::ee_command();
    cmd.seq = seq;
    cmd_pub.put(&cmd).await.unwrap();
    state_pub.put(&examples::robot_state()).await.unwrap();
    tokio::time::timeout(Duration::from_secs(10), states.recv())
        .await
        .expect("the allowed state never came")
        .unwrap();
    // Whatever the router let through on this link came before the state.
    std::iter::from_fn(|| cmds.try_recv()).any(|c| c.msg.seq == seq)
}

/// Counts camera frames and robot states `bus` receives on all of `taco/r1/**` until it has
/// seen `states` states.
async fn frames_beside_states(bus: &Bus, states: usize) -> usize {
    let mut all = bus
        .raw_subscriber("taco/r1/**", Delivery::Queue(4096))
        .await
        .unwrap();
    let (mut seen, mut frames) = (0, 0);
    while seen < states {
        let s = tokio::time::timeout(Duration::from_secs(10), all.recv())
            .await
            .expect("no robot state through the router")
            .unwrap();
        if s.key.contains("/camera/") {
            frames += 1;
        } else if s.key.ends_with("/robot/state") {
            seen += 1;
        }
    }
    frames
}

/// An HTTPS client of the dashboard that trusts exactly its generated certificate.
async fn https(tls_dir: &Path, port: u16, request: &str) -> (u16, Vec<u8>) {
    let mut roots = rustls::RootCertStore::empty();
    roots
        .add(CertificateDer::from_pem_file(tls_dir.join(tls::CERT_FILE)).unwrap())
        .unwrap();
    #[expect(deprecated, reason = "the server's provider: ring, no aws-lc-rs build")]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let config = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_root_certificates(roots)
        .with_no_client_auth();
    let tcp = tokio::net::TcpStream::connect(("127.0.0.1", port))
        .await
        .unwrap();
    let name = ServerName::try_from("localhost").unwrap();
    let mut s = tokio_rustls::TlsConnector::from(Arc::new(config))
        .connect(name, tcp)
        .await
        .unwrap();
    s.write_all(request.as_bytes()).await.unwrap();
    let mut answer = Vec::new();
    // A peer that closes without close_notify still gave a whole answer.
    let _ = tokio::time::timeout(Duration::from_secs(20), s.read_to_end(&mut answer)).await;
    let split = answer
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("no HTTP answer");
    let head = String::from_utf8_lossy(&answer[..split]).into_owned();
    let status = head
        .split(' ')
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("{head}"));
    (status, answer[split + 4..].to_vec())
}

fn request(method: &str, path: &str, port: u16, token: Option<&str>, body: &str) -> String {
    let auth = token.map_or(String::new(), |t| format!("Authorization: Bearer {t}\r\n"));
    format!(
        "{method} {path} HTTP/1.1\r\nHost: localhost:{port}\r\n{auth}Content-Type: \
         application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )
}

#[tokio::test(flavor = "multi_thread")]
async fn every_service_through_a_tls_router_with_access_control() {
    tokio::time::timeout(Duration::from_secs(240), deployment())
        .await
        .expect("test timed out");
}

async fn deployment() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    make_pki(dir);
    let port = taco_bus::free_loopback_port().unwrap();
    let router = Bus::open(&BusArgs {
        config_file: Some(router_file(dir)),
        listen: vec![format!("tls/127.0.0.1:{port}")],
        ..BusArgs::default()
    })
    .await
    .unwrap();

    // Refused: no password, a wrong one, a CA not trusted, no TLS at all.
    for bad in [
        Client::NoPassword,
        Client::WrongPassword,
        Client::UntrustedCa,
    ] {
        let file = client_file(dir, &bad);
        let opened = Bus::open(&bus_args(file.clone(), port)).await;
        assert!(opened.is_err(), "{} got in", file.display());
    }
    let plain = BusArgs {
        mode: Some(Mode::Client),
        ..BusArgs::loopback(None, &[port])
    };
    assert!(Bus::open(&plain).await.is_err(), "plain TCP got in");

    let (stop_tx, stop) = watch::channel(false);
    let robot = open_as(dir, port, "robot").await;
    let teleop = open_as(dir, port, "teleop").await;
    let collector = open_as(dir, port, "collector").await;
    let web = open_as(dir, port, "web").await;
    let policy = open_as(dir, port, "policy").await;
    let trainer = open_as(dir, port, "trainer").await;
    let keys = Keys::default();
    let mut episodes = web
        .subscriber::<EpisodeEvent>(&keys.collector_episode(), Delivery::Queue(64))
        .await
        .unwrap();

    let collect_args = taco_collector::CollectArgs {
        root: dir.join("data"),
        dataset: "play".into(),
        ..taco_collector::CollectArgs::default()
    };
    let collector_task = service(&stop, |shutdown| {
        let bus = collector.clone();
        async move { taco_collector::node::run(&bus, &collect_args, shutdown).await }
    });
    let teleop_args = taco_teleop::node::TeleopArgs {
        calibration_dir: dir.join("calibration"),
        recalibrate: true,
        ..taco_teleop::node::TeleopArgs::default()
    };
    let teleop_task = service(&stop, |shutdown| {
        let bus = teleop.clone();
        async move { taco_teleop::node::run(&bus, &teleop_args, shutdown).await }
    });
    let sim_args = taco_sim::node::SimArgs {
        operator: true,
        seed: 5,
        episode_s: vec![3.0, 4.0],
        ..taco_sim::node::SimArgs::default()
    };
    let sim_task = service(&stop, |shutdown| {
        let bus = robot.clone();
        async move { taco_sim::node::run(&bus, &sim_args, shutdown).await }
    });
    let tls_dir = dir.join("web-tls");
    let web_args = WebArgs {
        remote: true,
        datasets: vec!["play".into()],
        listen: "0.0.0.0:0".parse().unwrap(),
        token: Some(TOKEN.into()),
        tls: true,
        tls_dir: tls_dir.clone(),
        ..WebArgs::local(dir.join("unused"), vec![], vec![], 0)
    };
    let dashboard = taco_web::node::start(web.clone(), &web_args).await.unwrap();
    let web_port = dashboard.addr.port();

    // Commands: only teleop's and policy's reach a robot. Each identity puts from a session of
    // its own with nothing else to send (a busy session may drop a droppable command), to a
    // robot session of its own (a session's own puts reach its subscribers without the router).
    let r2 = open_as(dir, port, "robot").await;
    for (who, allowed) in [
        ("robot", false),
        ("collector", false),
        ("web", false),
        ("trainer", false),
        ("teleop", true),
        ("policy", true),
    ] {
        let sender = open_as(dir, port, who).await;
        assert_eq!(
            command_reaches(&sender, &r2, 9_000).await,
            allowed,
            "{who}'s command"
        );
        sender.close().await.unwrap();
    }

    // Cameras: policy and web get frames; teleop and trainer none, even on `taco/r1/**`.
    let frame_key = keys.camera_rgb("static").unwrap();
    for (who, bus) in [("policy", &policy), ("web", &web)] {
        let mut frames = bus
            .raw_subscriber(&frame_key, Delivery::Latest)
            .await
            .unwrap();
        assert!(
            gets_one(&mut frames, Duration::from_secs(10)).await,
            "{who} got no frame"
        );
    }
    let mut direct = trainer
        .raw_subscriber(&frame_key, Delivery::Latest)
        .await
        .unwrap();
    assert_eq!(
        frames_beside_states(&teleop, 60).await,
        0,
        "teleop saw frames"
    );
    assert_eq!(
        frames_beside_states(&trainer, 30).await,
        0,
        "trainer saw frames"
    );
    assert!(direct.try_recv().is_none(), "trainer saw a frame");

    // An episode recorded through the router: the operator's menu press, through teleop, to
    // the collector, with the robot's cameras.
    let id = loop {
        let e = tokio::time::timeout(Duration::from_secs(120), episodes.recv())
            .await
            .expect("no episode was recorded through the router")
            .unwrap()
            .msg;
        if e.kind == EpisodeEventKind::Finalized {
            break e.episode_id;
        }
    };

    // Episodes: the trainer pulls, teleop, policy and robot get nothing.
    let pull = DatasetClient::new(trainer.clone(), "play", Duration::from_secs(10)).unwrap();
    let catalog = pull.catalog().await.unwrap();
    assert!(catalog.episodes.iter().any(|e| e.episode_id == id));
    assert!(pull.sidecar(&id).await.unwrap().is_some());
    for (who, bus) in [("teleop", &teleop), ("policy", &policy), ("robot", &robot)] {
        let c = DatasetClient::new(bus.clone(), "play", DENIED).unwrap();
        assert!(c.catalog().await.is_err(), "{who} read the catalog");
        assert!(c.sidecar(&id).await.is_err(), "{who} read a sidecar");
    }
    // Curation: the trainer may not edit; the dashboard may (below).
    let edit = CurationEdit {
        episode_id: id.clone(),
        add_tags: vec!["from-trainer".into()],
        ..CurationEdit::default()
    };
    let c = DatasetClient::new(trainer.clone(), "play", DENIED).unwrap();
    assert!(c.curate(&edit).await.is_err(), "the trainer curated");

    // The dashboard over its own TLS, from an address that needs the token.
    let list = request("GET", "/api/episodes", web_port, Some(TOKEN), "");
    let (status, body) = https(&tls_dir, web_port, &list).await;
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
    assert!(String::from_utf8_lossy(&body).contains(&id));
    let frame = format!("/api/episodes/play/{id}/frame?stream=static/rgb&t_s=1");
    let (status, jpeg) = https(
        &tls_dir,
        web_port,
        &request("GET", &frame, web_port, Some(TOKEN), ""),
    )
    .await;
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&jpeg));
    assert_eq!(&jpeg[..2], [0xFF, 0xD8], "not a JPEG");
    let curate = format!("/api/episodes/play/{id}/curation");
    let tags = r#"{"add_tags":["reviewed"]}"#;
    let (status, _) = https(
        &tls_dir,
        web_port,
        &request("PATCH", &curate, web_port, Some(TOKEN), tags),
    )
    .await;
    assert_eq!(status, 200);
    let sidecar = pull.sidecar(&id).await.unwrap().unwrap();
    assert!(String::from_utf8_lossy(&sidecar).contains("reviewed"));
    for (method, path, body) in [
        ("GET", "/api/episodes", ""),
        ("GET", frame.as_str(), ""),
        ("PATCH", curate.as_str(), tags),
    ] {
        let (status, _) = https(
            &tls_dir,
            web_port,
            &request(method, path, web_port, None, body),
        )
        .await;
        assert_eq!(status, 401, "{method} {path} without the token");
    }

    stop_tx.send(true).unwrap();
    dashboard.stop().await.unwrap();
    sim_task.await.unwrap().unwrap();
    teleop_task.await.unwrap().unwrap();
    let recorded = collector_task.await.unwrap().unwrap();
    assert!(recorded.finalized.contains(&id), "{recorded:?}");
    assert!(recorded.failed.is_empty(), "{recorded:?}");
    for bus in [robot, r2, teleop, collector, web, policy, trainer, router] {
        bus.close().await.unwrap();
    }
}

/// Zenoh's own defect, reproduced without taco's services (why `DatasetClient` asks again):
/// through a router over TLS, while frames of 150 kB stream past at 30 Hz, a query sometimes
/// ends at once with its final message and without the queryable's reply (the router never
/// routes the reply; measured 2026-12-21 with zenoh 1.10.2: 28 of 200 queries over TLS, 0 of
/// 200 over TCP with the same load; with the frames at a lower priority 110 of 200). Ignored
/// because it fails until zenoh is fixed: `cargo test -p taco-web --test secure_deployment --
/// --ignored` (`PROTO=tcp` for the comparison). When it passes, the retry can go.
#[tokio::test(flavor = "multi_thread")]
#[ignore = "reproduces an upstream zenoh defect; fails until it is fixed"]
async fn tls_replies_lost_under_load() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    make_pki(dir);
    let proto = std::env::var("PROTO").unwrap_or_else(|_| "tls".into());
    let port = taco_bus::free_loopback_port().unwrap();
    let text = std::fs::read_to_string(router_file(dir)).unwrap();
    let plain = dir.join("router-no-acl.json5");
    std::fs::write(&plain, edit(&text, "enabled: true", "enabled: false")).unwrap();
    let endpoint = format!("{proto}/127.0.0.1:{port}");
    let _router = Bus::open(&BusArgs {
        config_file: Some(plain),
        listen: vec![endpoint.clone()],
        ..BusArgs::default()
    })
    .await
    .unwrap();
    let open = |user: &str| {
        let args = BusArgs {
            connect: vec![endpoint.clone()],
            ..bus_args(client_file(dir, &Client::User(user)), port)
        };
        async move { Bus::open(&args).await.unwrap() }
    };
    let (service, asker, camera) = (
        open("collector").await,
        open("web").await,
        open("robot").await,
    );
    let queryable = service.session().declare_queryable("d/**").await.unwrap();
    tokio::spawn(async move {
        while let Ok(query) = queryable.recv_async().await {
            let key = query.key_expr().clone();
            let len = if key.as_str().ends_with("big") {
                300_000
            } else {
                100
            };
            query.reply(key, vec![7u8; len]).await.unwrap();
        }
    });
    for bus in [&service, &asker] {
        let frames = bus.session().declare_subscriber("cam/**").await.unwrap();
        tokio::spawn(async move { while frames.recv_async().await.is_ok() {} });
    }
    tokio::spawn(async move {
        loop {
            for c in ["a", "b", "c", "d"] {
                camera
                    .session()
                    .put(format!("cam/{c}"), vec![1u8; 150_000])
                    .await
                    .unwrap();
            }
            tokio::time::sleep(Duration::from_millis(33)).await;
        }
    });
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut lost = Vec::new();
    for i in 0..200 {
        let key = format!("d/{i}/{}", if i % 3 == 0 { "small" } else { "big" });
        let replies = asker
            .session()
            .get(&key)
            .timeout(Duration::from_secs(5))
            .await
            .unwrap();
        let mut n = 0;
        while replies.recv_async().await.is_ok() {
            n += 1;
        }
        if n != 1 {
            lost.push(key);
        }
    }
    assert!(
        lost.is_empty(),
        "over {proto}: {} of 200 queries without their reply: {lost:?}",
        lost.len()
    );
}
