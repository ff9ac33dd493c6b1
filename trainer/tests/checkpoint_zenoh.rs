//! Checkpoints over real Zenoh sessions on loopback: the announcement reaches a subscriber,
//! a fetch downloads the weights in ranges (a checkpoint larger than one range), verifies
//! them and reloads them bit-exactly, and bad requests get typed errors.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::sync::{Arc, Mutex};
use std::time::Duration;

use taco_bus::{Bus, Delivery};
use taco_proto::{CheckpointAnnouncement, FileRange};
use taco_trainer::checkpoint::{Checkpoint, CheckpointMeta};
use taco_trainer::node;
use tch::nn::{self, VarStore};

fn network(p: &nn::Path<'_>) {
    // 2.5 M floats = 10 MB: three 4 MiB ranges.
    let _ = p.var(
        "big",
        &[2500, 1000],
        nn::Init::Randn {
            mean: 0.0,
            stdev: 1.0,
        },
    );
    let _ = nn::linear(p / "head", 8, 3, Default::default());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn announce_fetch_and_refuse() {
    let dir = tempfile::tempdir().unwrap();
    let vs = VarStore::new(tch::Device::Cpu);
    network(&vs.root());
    let meta = CheckpointMeta {
        id: "lmp-00000100".into(),
        model: "lmp".into(),
        step: 100,
        config: serde_json::json!({"k": 1}),
        metrics: serde_json::json!({"loss": 1.5}),
        saved_ns: 1,
        dataset: None,
        observation: None,
        action: None,
        init_from: None,
        selection: None,
    };
    let ck = Checkpoint::save(dir.path(), &vs, meta).unwrap();

    let (trainer, client) = Bus::loopback_pair().await.unwrap();
    let latest: node::Latest = Arc::new(Mutex::new(None));
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = {
        let (bus, dir, latest) = (trainer.clone(), dir.path().to_owned(), latest.clone());
        tokio::spawn(async move {
            node::serve(&bus, "m1", dir, latest, async {
                let _ = stop_rx.await;
            })
            .await
        })
    };
    let key = client.keys().model_checkpoint("m1").unwrap();
    let mut sub = client
        .subscriber::<CheckpointAnnouncement>(&key, Delivery::Queue(4))
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;

    // Before any announcement the latest is "not ready".
    let t = Duration::from_secs(5);
    let early = client
        .get_one::<FileRange, CheckpointAnnouncement>(&key, None, t)
        .await
        .unwrap();
    assert!(early.unwrap_err().to_string().contains("no checkpoint yet"));

    let ann = node::announcement("m1", &ck, 0).unwrap();
    node::announce(&trainer, &ann, &latest).await.unwrap();
    let got = tokio::time::timeout(t, sub.recv()).await.unwrap().unwrap();
    assert_eq!(got.msg, ann);
    assert_eq!(
        ann.size_bytes,
        std::fs::metadata(&ck.weights).unwrap().len()
    );
    assert!(ann.size_bytes > 8 << 20);

    // Fetch the latest into another directory: same bytes, same network.
    let dest = tempfile::tempdir().unwrap();
    let fetched = node::fetch(&client, "m1", None, dest.path(), t)
        .await
        .unwrap();
    assert_eq!(fetched.meta, ck.meta);
    assert_eq!(
        std::fs::read(&fetched.weights).unwrap(),
        std::fs::read(&ck.weights).unwrap()
    );
    let mut copy = VarStore::new(tch::Device::Cpu);
    network(&copy.root());
    fetched.load_into(&mut copy).unwrap();
    let (a, b) = (vs.variables(), copy.variables());
    for (name, t) in &a {
        assert!(b[name].equal(t), "{name}");
    }
    // By id, again: the identical local copy is kept.
    let again = node::fetch(&client, "m1", Some("lmp-00000100"), dest.path(), t)
        .await
        .unwrap();
    assert_eq!(again.meta.id, "lmp-00000100");

    // Typed refusals.
    for (selector, expected) in [
        (format!("{key}?id=nope"), "NotFound"),
        (format!("{key}?id=../etc"), "BadRequest"),
        (format!("{key}?id=lmp-00000100;file=weights"), "BadRequest"),
        (
            format!("{key}?id=lmp-00000100;file=weights;offset=0;len=99999999"),
            "BadRequest",
        ),
        (format!("{key}?id=lmp-00000100;file=secrets"), "BadRequest"),
    ] {
        let r = client
            .get_bytes::<FileRange>(&selector, None, t)
            .await
            .unwrap();
        let e = r.unwrap_err().to_string();
        assert!(e.contains(expected), "{selector}: {e}");
    }
    assert!(
        node::fetch(&client, "m1", Some("nope"), dest.path(), t)
            .await
            .is_err()
    );

    let _ = stop_tx.send(());
    let answered = server.await.unwrap().unwrap();
    assert!(answered >= 8, "{answered}");
    trainer.close().await.unwrap();
    client.close().await.unwrap();
}
