//! Any start order on one host: the simulator with its scripted operator, teleop and the
//! collector, each opening the bus as a flag-less `taco` command does (the one-host topology on
//! an endpoint of the test's own), started one after the other in every one of the six orders.
//! In each, the operator calibrates through teleop and starts an episode, which the collector
//! records (stopped first, it finalizes it) complete and with every stream at its rate (no
//! cadence flag).

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::time::Duration;

use taco_bus::{Bus, BusArgs, Delivery};
use taco_dataset::sidecar::Sidecar;
use taco_proto::{EpisodeEvent, EpisodeEventKind, RobotState};
use tokio::sync::watch;

#[derive(Debug, Clone, Copy)]
enum Service {
    Sim,
    Teleop,
    Collector,
}

const ORDERS: [[Service; 3]; 6] = {
    use Service::{Collector as C, Sim as S, Teleop as T};
    [
        [S, T, C],
        [S, C, T],
        [T, S, C],
        [T, C, S],
        [C, S, T],
        [C, T, S],
    ]
};

async fn start(
    service: Service,
    args: &BusArgs,
    dir: &std::path::Path,
    stop: &watch::Receiver<bool>,
) -> tokio::task::JoinHandle<Option<taco_collector::CollectReport>> {
    let bus = Bus::open(args).await.unwrap();
    let mut stop = stop.clone();
    let shutdown = async move {
        let _ = stop.wait_for(|s| *s).await;
    };
    let dir = dir.to_owned();
    tokio::spawn(async move {
        let report = match service {
            Service::Sim => {
                let args = taco_sim::node::SimArgs {
                    operator: true,
                    ..taco_sim::node::SimArgs::default()
                };
                taco_sim::node::run(&bus, &args, shutdown).await.unwrap();
                None
            }
            Service::Teleop => {
                let args = taco_teleop::node::TeleopArgs {
                    calibration_dir: dir.join("calibration"),
                    recalibrate: true,
                    ..taco_teleop::node::TeleopArgs::default()
                };
                taco_teleop::node::run(&bus, &args, shutdown).await.unwrap();
                None
            }
            Service::Collector => {
                let args = taco_collector::CollectArgs {
                    root: dir.join("data"),
                    dataset: "play".into(),
                    ..taco_collector::CollectArgs::default()
                };
                Some(
                    taco_collector::node::run(&bus, &args, shutdown)
                        .await
                        .unwrap(),
                )
            }
        };
        bus.close().await.unwrap();
        report
    })
}

#[tokio::test(flavor = "multi_thread")]
async fn every_start_order_records_an_episode() {
    for order in ORDERS {
        let dir = tempfile::tempdir().unwrap();
        let args = BusArgs {
            auto_endpoint: format!("tcp/127.0.0.1:{}", taco_bus::free_loopback_port().unwrap()),
            ..BusArgs::default()
        };
        let (stop_tx, stop) = watch::channel(false);
        let (stop_collector, collector_stop) = watch::channel(false);
        let mut tasks = Vec::new();
        let mut collector = None;
        let mut observer = None;
        for (i, service) in order.into_iter().enumerate() {
            if let Service::Collector = service {
                collector = Some(start(service, &args, dir.path(), &collector_stop).await);
            } else {
                tasks.push(start(service, &args, dir.path(), &stop).await);
            }
            if i == 0 {
                // Joins after the first node, like any later one.
                let bus = Bus::open(&args).await.unwrap();
                let keys = bus.keys().clone();
                let events = bus
                    .subscriber::<EpisodeEvent>(&keys.collector_episode(), Delivery::Queue(64))
                    .await
                    .unwrap();
                let states = bus
                    .subscriber::<RobotState>(&keys.robot_state(), Delivery::Queue(4096))
                    .await
                    .unwrap();
                observer = Some((bus, events, states));
            }
            // A moment between starts, so that the order is the order.
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
        let (bus, mut events, mut states) = observer.unwrap();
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
        // A second and a half of recording, counted in the robot's own states.
        while states.try_recv().is_some() {}
        for _ in 0..45 {
            states.recv().await.unwrap();
        }
        stop_collector.send(true).unwrap();
        let report = collector.unwrap().await.unwrap().unwrap();
        stop_tx.send(true).unwrap();
        for t in tasks {
            t.await.unwrap();
        }
        bus.close().await.unwrap();
        assert_eq!(report.finalized, vec![id.clone()], "{order:?}: {report:?}");
        let sidecar = Sidecar::read(&dir.path().join(format!("data/play/meta/{id}.json")))
            .unwrap()
            .unwrap();
        assert!(report.failed.is_empty(), "{order:?}: {report:?}");
        assert!(!sidecar.incomplete, "{order:?}");
        assert!(sidecar.flags.is_empty(), "{order:?}: {:?}", sidecar.flags);
        eprintln!("{order:?}: {id}, {:.1} s, no flags", sidecar.duration_s);
    }
}
