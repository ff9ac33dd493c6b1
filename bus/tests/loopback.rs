//! Real Zenoh sessions on 127.0.0.1 with explicit ports, multicast off, the multi-thread
//! runtime and a bound on every wait.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::time::Duration;

use taco_bus::{Bus, BusArgs, Delivery, QueryError, WireMessage};
use taco_proto::{ActReply, ActRequest, ErrorCode, RobotState, ServerTiming, examples};
use tokio::time::timeout;

const LIMIT: Duration = Duration::from_secs(20);

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

async fn pair() -> (Bus, Bus) {
    let port = free_port();
    let a = Bus::open(&BusArgs::loopback(Some(port), &[]))
        .await
        .unwrap();
    let b = Bus::open(&BusArgs::loopback(None, &[port])).await.unwrap();
    (a, b)
}

#[tokio::test(flavor = "multi_thread")]
async fn typed_pub_sub_skips_malformed_samples() {
    timeout(LIMIT, async {
        let (a, b) = pair().await;
        let key = a.keys().robot_state();
        let mut sub = b
            .subscriber::<RobotState>(&key, Delivery::Queue(64))
            .await
            .unwrap();
        let publ = a.publisher::<RobotState>(&key).await.unwrap();
        assert!(
            publ.wait_for_subscribers(LIMIT).await.unwrap(),
            "subscriber never matched"
        );

        // Garbage under the right encoding, a NaN the encoder would have refused, a valid
        // message under a wrong encoding: all three are counted and skipped. They go at the
        // publisher's priority so that they arrive before the valid messages.
        let enc = zenoh::bytes::Encoding::from(RobotState::ENCODING);
        let nan = String::from_utf8(examples::robot_state().encode().unwrap())
            .unwrap()
            .replacen("0.45", "NaN", 1)
            .into_bytes();
        let bad = [
            (vec![0xde, 0xad], enc.clone()),
            (nan, enc),
            (
                examples::robot_state().encode().unwrap(),
                zenoh::bytes::Encoding::TEXT_PLAIN,
            ),
        ];
        for (payload, encoding) in bad {
            a.session()
                .put(&key, payload)
                .encoding(encoding)
                .priority(zenoh::qos::Priority::InteractiveHigh)
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .express(true)
                .await
                .unwrap();
        }

        for seq in 0..20 {
            let mut msg = examples::robot_state();
            msg.seq = seq;
            publ.put(&msg).await.unwrap();
        }
        // robot/state is put drop-when-congested (a late state is worthless), and a loaded
        // `make test` once lost one of the 20: read until the last or a quiet 2 s, in order.
        let mut seqs = Vec::new();
        while let Ok(got) = timeout(Duration::from_secs(2), sub.recv()).await {
            let got = got.unwrap();
            assert_eq!(got.raw.key, key);
            assert_eq!(got.raw.encoding, RobotState::ENCODING);
            assert!(got.raw.received_ns > 0);
            seqs.push(got.msg.seq);
            if got.msg.seq == 19 {
                break;
            }
        }
        assert!(seqs.windows(2).all(|w| w[0] < w[1]), "{seqs:?}");
        assert!(seqs.len() >= 18, "{seqs:?}");
        let stats = sub.stats();
        assert_eq!(stats.malformed, 3);
        assert_eq!(stats.received, 3 + seqs.len() as u64);
        assert_eq!(stats.overflowed, 0);

        // The publisher refuses what would not decode.
        let mut bad = examples::robot_state();
        bad.gripper_width_m = f64::NAN;
        assert!(publ.put(&bad).await.is_err());
        a.close().await.unwrap();
        b.close().await.unwrap();
    })
    .await
    .expect("test timed out");
}

#[tokio::test(flavor = "multi_thread")]
async fn latest_delivery_keeps_only_the_newest() {
    timeout(LIMIT, async {
        let (a, b) = pair().await;
        let key = a.keys().robot_state();
        let mut sub = b
            .subscriber::<RobotState>(&key, Delivery::Latest)
            .await
            .unwrap();
        let publ = a.publisher::<RobotState>(&key).await.unwrap();
        assert!(publ.wait_for_subscribers(LIMIT).await.unwrap());
        // robot/state goes out drop-when-congested, so on a loaded machine any one put may be
        // lost: the marker and the last message are put again until one arrives.
        let wait = Duration::from_millis(200);
        // Send a marker and wait for it, so that everything after it is in flight together.
        let mut msg = examples::robot_state();
        msg.seq = 1000;
        loop {
            publ.put(&msg).await.unwrap();
            if let Ok(r) = timeout(wait, sub.recv()).await {
                assert_eq!(r.unwrap().msg.seq, 1000);
                break;
            }
        }
        for seq in 0..50 {
            msg.seq = seq;
            publ.put(&msg).await.unwrap();
        }
        // Drain until the last one arrives; far fewer than 50 reads are needed.
        let mut reads = 0;
        loop {
            match timeout(wait, sub.recv()).await {
                Ok(r) => {
                    reads += 1;
                    if r.unwrap().msg.seq == 49 {
                        break;
                    }
                }
                Err(_) => publ.put(&msg).await.unwrap(),
            }
        }
        assert!(reads <= 50);
        assert!(sub.try_recv().is_none());
    })
    .await
    .expect("test timed out");
}

/// Retries a query until the queryable's declaration has reached the asking session.
async fn ask(b: &Bus, key: &str, req: &ActRequest) -> Result<ActReply, QueryError> {
    loop {
        match b
            .get_one::<ActRequest, ActReply>(key, Some(req), Duration::from_millis(500))
            .await
        {
            Ok(reply) => return reply,
            Err(taco_bus::BusError::NoReply { .. }) => continue,
            Err(e) => panic!("get failed: {e}"),
        }
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn query_round_trip_with_typed_errors() {
    timeout(LIMIT, async {
        let (a, b) = pair().await;
        let key = a.keys().policy_act("echo").unwrap();
        let queryable = a.queryable::<ActRequest>(&key).await.unwrap();
        let server = tokio::spawn(async move {
            while let Ok(req) = queryable.recv().await {
                let Some(r) = req.payload.clone() else {
                    req.reply_err(ErrorCode::BadRequest, "an ActRequest payload is required")
                        .await
                        .unwrap();
                    continue;
                };
                if r.observation.robot_obs.len() != 15 {
                    req.reply_err(ErrorCode::WrongShape, "robot_obs must have 15 values")
                        .await
                        .unwrap();
                    continue;
                }
                let reply = ActReply {
                    session_id: r.session_id,
                    request_stamp_ns: r.stamp_ns,
                    request_seq: r.seq,
                    action: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0],
                    plan_id: 1,
                    checkpoint_id: "none".into(),
                    timing: ServerTiming::default(),
                };
                req.reply(&reply).await.unwrap();
            }
            queryable.malformed()
        });

        let req = examples::act_request();
        let reply = ask(&b, &key, &req).await.unwrap();
        assert_eq!(reply.request_stamp_ns, req.stamp_ns);
        assert_eq!(reply.session_id, req.session_id);

        let mut short = req.clone();
        short.observation.robot_obs.truncate(3);
        match ask(&b, &key, &short).await {
            Err(QueryError::Remote(e)) => assert_eq!(e.code, ErrorCode::WrongShape),
            other => panic!("expected WrongShape, got {other:?}"),
        }

        // Garbage payload: the bus answers BadRequest without bothering the service.
        let replies = b
            .session()
            .get(&key)
            .payload(vec![1u8, 2, 3])
            .encoding(zenoh::bytes::Encoding::from(ActRequest::ENCODING))
            .timeout(Duration::from_secs(5))
            .await
            .unwrap();
        let reply = replies.recv_async().await.unwrap();
        let err = reply.result().expect_err("garbage got an Ok reply");
        let e: taco_proto::ErrorReply =
            taco_proto::decode(&err.encoding().to_string(), &err.payload().to_bytes()).unwrap();
        assert_eq!(e.code, ErrorCode::BadRequest);

        // Nothing answers on another key: a bounded NoReply.
        let other = a.keys().policy_act("nobody").unwrap();
        assert!(matches!(
            b.get_one::<ActRequest, ActReply>(&other, Some(&req), Duration::from_millis(300))
                .await,
            Err(taco_bus::BusError::NoReply { .. })
        ));

        a.close().await.unwrap();
        assert_eq!(server.await.unwrap(), 1);
        b.close().await.unwrap();
    })
    .await
    .expect("test timed out");
}

#[tokio::test(flavor = "multi_thread")]
async fn liveliness_tokens_are_listed_and_withdrawn() {
    timeout(LIMIT, async {
        let (a, b) = pair().await;
        let token = a.alive("collector", "r1").await.unwrap();
        let expected = "taco/alive/collector/r1".to_owned();
        loop {
            if b.alive_tokens(Duration::from_millis(500))
                .await
                .unwrap()
                .contains(&expected)
            {
                break;
            }
        }
        token.undeclare().await.unwrap();
        loop {
            if !b
                .alive_tokens(Duration::from_millis(500))
                .await
                .unwrap()
                .contains(&expected)
            {
                break;
            }
        }
        assert!(a.alive("bad/service", "x").await.is_err());
    })
    .await
    .expect("test timed out");
}

#[tokio::test(flavor = "multi_thread")]
async fn auto_mode_makes_a_one_host_topology() {
    timeout(LIMIT, async {
        let args = BusArgs {
            auto_endpoint: format!("tcp/127.0.0.1:{}", free_port()),
            ..BusArgs::default()
        };
        // The first node listens; the next two find the port taken and join it as peers.
        let first = Bus::open(&args).await.unwrap();
        let second = Bus::open(&args).await.unwrap();
        let third = Bus::open(&args).await.unwrap();
        let key = first.keys().robot_state();
        let mut sub = third
            .subscriber::<RobotState>(&key, Delivery::Queue(8))
            .await
            .unwrap();
        let publ = second.publisher::<RobotState>(&key).await.unwrap();
        assert!(publ.wait_for_subscribers(LIMIT).await.unwrap());
        publ.put(&examples::robot_state()).await.unwrap();
        assert_eq!(sub.recv().await.unwrap().msg, examples::robot_state());
        for bus in [third, second, first] {
            bus.close().await.unwrap();
        }
    })
    .await
    .expect("test timed out");
}

/// The node holding the one-host endpoint stops: the others keep talking (gossip linked them
/// to each other), and a node started later takes the endpoint and reaches them.
#[tokio::test(flavor = "multi_thread")]
async fn the_one_host_topology_outlives_the_node_holding_the_endpoint() {
    timeout(LIMIT, async {
        let args = BusArgs {
            auto_endpoint: format!("tcp/127.0.0.1:{}", free_port()),
            ..BusArgs::default()
        };
        let hub = Bus::open(&args).await.unwrap();
        let sender = Bus::open(&args).await.unwrap();
        let receiver = Bus::open(&args).await.unwrap();
        let key = hub.keys().robot_state();
        let mut sub = receiver
            .subscriber::<RobotState>(&key, Delivery::Queue(64))
            .await
            .unwrap();
        let publ = sender.publisher::<RobotState>(&key).await.unwrap();
        let mut state = examples::robot_state();
        // Until the two peers are linked directly (the hub introduces them).
        loop {
            state.seq += 1;
            publ.put(&state).await.unwrap();
            if timeout(Duration::from_millis(200), sub.recv())
                .await
                .is_ok()
                && direct_links(&sender) >= 2
            {
                break;
            }
        }
        hub.close().await.unwrap();
        state.seq = 1_000;
        publ.put(&state).await.unwrap();
        let got = timeout(Duration::from_secs(5), async {
            loop {
                let r = sub.recv().await.unwrap();
                if r.msg.seq == 1_000 {
                    break r;
                }
            }
        })
        .await
        .expect("the peers lost each other with the hub");
        assert_eq!(got.msg.seq, 1_000);

        // A node started now takes the endpoint, and the others reconnect to it.
        let late = Bus::open(&args).await.unwrap();
        let late_pub = late.publisher::<RobotState>(&key).await.unwrap();
        assert!(late_pub.wait_for_subscribers(LIMIT).await.unwrap());
        state.seq = 2_000;
        late_pub.put(&state).await.unwrap();
        loop {
            if sub.recv().await.unwrap().msg.seq == 2_000 {
                break;
            }
        }
        for bus in [late, receiver, sender] {
            bus.close().await.unwrap();
        }
    })
    .await
    .expect("test timed out");
}

/// How many sessions `bus` has a transport to.
fn direct_links(bus: &Bus) -> usize {
    use zenoh::Wait as _;
    bus.session().info().peers_zid().wait().count()
}

#[test]
fn config_flags_reach_zenoh() {
    let args = BusArgs {
        listen: vec!["tcp/127.0.0.1:17999".into()],
        connect: vec!["tcp/127.0.0.1:17998".into()],
        ..BusArgs::default()
    };
    let config = args.zenoh_config().unwrap();
    let text = format!("{config}");
    assert!(text.contains("17999") && text.contains("17998"), "{text}");
    let bad = BusArgs {
        listen: vec!["not an endpoint".into()],
        ..BusArgs::default()
    };
    assert!(bad.zenoh_config().is_err());
    let dir = std::env::temp_dir().join(format!("taco-bus-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("z.json5");
    std::fs::write(
        &file,
        r#"{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:17997"] } }"#,
    )
    .unwrap();
    let from_file = BusArgs {
        config_file: Some(file.clone()),
        ..BusArgs::default()
    };
    // The file's mode and endpoint survive when no flag overrides them…
    let text = format!("{}", from_file.zenoh_config().unwrap());
    assert!(
        text.contains("17997") && text.contains(r#""mode":"client""#),
        "{text}"
    );
    // …and a flag wins over the file.
    let peer = BusArgs {
        mode: Some(taco_bus::Mode::Peer),
        ..from_file.clone()
    };
    assert!(format!("{}", peer.zenoh_config().unwrap()).contains(r#""mode":"peer""#));
    std::fs::write(&file, "{ this is not json5").unwrap();
    assert!(from_file.zenoh_config().is_err());
    std::fs::remove_dir_all(dir).unwrap();
    assert!(
        BusArgs {
            robot: "r/1".into(),
            ..BusArgs::default()
        }
        .keys()
        .is_err()
    );
}

/// A query that ends without its reply (what zenoh over TLS sometimes does under load) is asked
/// again by the dataset client; one that never gets a reply still fails, after a bounded number
/// of tries.
#[tokio::test(flavor = "multi_thread")]
async fn the_dataset_client_asks_again_when_a_reply_is_lost() {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicU32, Ordering};
    use taco_bus::{BusError, DatasetClient, DatasetError, EMPTY_RETRIES};
    use taco_proto::DatasetCatalog;
    timeout(LIMIT, async {
        let (a, b) = pair().await;
        let asked = Arc::new(AtomicU32::new(0));
        let queryable = a
            .session()
            .declare_queryable("taco/datasets/play/**")
            .await
            .unwrap();
        let count = asked.clone();
        tokio::spawn(async move {
            while let Ok(query) = queryable.recv_async().await {
                let key = query.key_expr().clone();
                if key.as_str().ends_with("/manifest") {
                    // Never answered: dropping a query sends only its final message.
                    continue;
                }
                if key.as_str().ends_with("/sidecar/ready") {
                    query.reply_err("not found").await.unwrap();
                    continue;
                }
                // The catalog: the first two replies are "lost".
                if count.fetch_add(1, Ordering::SeqCst) < 2 {
                    continue;
                }
                let catalog = DatasetCatalog {
                    dataset: "play".into(),
                    episodes: vec![],
                };
                query
                    .reply(key, catalog.encode().unwrap())
                    .encoding(DatasetCatalog::ENCODING)
                    .await
                    .unwrap();
            }
        });
        let client = DatasetClient::new(b.clone(), "play", Duration::from_secs(10)).unwrap();
        // Until the queryable's declaration has reached the asker.
        while matches!(client.sidecar("ready").await, Err(DatasetError::Bus(_))) {}
        let catalog = client.catalog().await.unwrap();
        assert_eq!(catalog.dataset, "play");
        assert_eq!(asked.load(Ordering::SeqCst), 3);
        let started = std::time::Instant::now();
        let never = client.manifest().await;
        assert!(
            matches!(never, Err(DatasetError::Bus(BusError::NoReply { .. }))),
            "{never:?}"
        );
        // 25 + 50 + 100 + 200 ms between the tries, far below the timeout.
        assert!(
            started.elapsed() < Duration::from_secs(5),
            "{:?}",
            started.elapsed()
        );
        assert_eq!(EMPTY_RETRIES, 4);
    })
    .await
    .expect("test timed out");
}
