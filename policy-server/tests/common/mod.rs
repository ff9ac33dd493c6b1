//! What the server's tests share: a policy served in process on a loopback bus pair.
#![allow(dead_code, clippy::unwrap_used)] // each test binary uses part of it; tests fail loudly

use std::time::Duration;

use taco_bus::Bus;
use taco_policy_server::model::LoadedPolicy;
use taco_policy_server::node::{ServeArgs, serve_policy};
use taco_proto::PolicyInfo;

/// A policy being served, and the client side of its bus.
pub struct Served {
    pub client: Bus,
    pub stop: tokio::sync::oneshot::Sender<()>,
    pub task: tokio::task::JoinHandle<taco_policy_server::ServeReport>,
    pub info: PolicyInfo,
}

/// Serves `policy` as `name` with `args` and waits until its handshake answers.
pub async fn serve(policy: LoadedPolicy, name: &str, args: ServeArgs) -> Served {
    let (server_bus, client) = Bus::loopback_pair().await.unwrap();
    let info = policy.info(name);
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let served = name.to_owned();
    let task = tokio::spawn(async move {
        serve_policy(&server_bus, policy, &served, &args, async {
            let _ = stopped.await;
        })
        .await
        .unwrap()
    });
    taco_eval::node::handshake(&client, name, Duration::from_secs(10))
        .await
        .unwrap();
    Served {
        client,
        stop,
        task,
        info,
    }
}

/// A TCP port on 127.0.0.1 that was free a moment ago.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap()
}
