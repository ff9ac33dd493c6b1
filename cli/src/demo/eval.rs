//! The serve-and-evaluate stage: both checkpoints served over Zenoh and evaluated in the
//! simulator with the paper's protocols, small goal sets.

#[cfg(feature = "torch")]
use anyhow::ensure;
#[cfg(feature = "torch")]
use taco_bus::Bus;

#[cfg(feature = "torch")]
use crate::in_process::{Servers, evaluate};

/// What the serve-and-evaluate stage measured.
pub(super) struct EvalStage {
    pub(super) lines: Vec<String>,
    pub(super) markdown: String,
}

/// Serves the demo's LMP and TACO-RL checkpoints over Zenoh (loopback) with the policy
/// server, and runs a short evaluation in the simulator against both — the same code as
/// `taco serve` and `taco eval --compare demo-lmp,demo-tacorl --oracle`, small goal sets.
#[cfg(feature = "torch")]
pub(super) async fn eval_stage(out: &std::path::Path) -> anyhow::Result<EvalStage> {
    let (server_bus, client) = Bus::loopback_pair().await?;
    let cpu = taco_trainer::select_device(taco_trainer::DevicePreference::Cpu)?;
    let mut servers = Servers::new(server_bus, out.join("checkpoint-cache"));
    let mut lines = Vec::new();
    for name in ["demo-lmp", "demo-tacorl"] {
        let (id, algorithm) = servers.serve(&out.join("runs").join(name), name, cpu)?;
        lines.push(format!(
            "serving {id} ({}) as taco/policies/{name}",
            algorithm.name()
        ));
    }
    let eval_args = taco_eval::node::EvalArgs {
        policy: Vec::new(),
        compare: vec!["demo-lmp".into(), "demo-tacorl".into()],
        oracle: true,
        protocols: vec!["single".into(), "two".into(), "chain".into()],
        seed: 1_000_003,
        minutes: 4.0,
        max_minutes: Some(8.0),
        per_task: 2,
        two_tasks: 8,
        chains: 2,
        keep_idle_solvable: false,
        parallel: 8,
        rate_hz: 15,
        out: Some(out.join("eval")),
        timeout_s: 10.0,
        bus: taco_bus::BusArgs::loopback(None, &[]),
    };
    let report = evaluate(&client, &eval_args).await?;
    let served = servers.stop().await?;
    ensure!(served > 0, "the policy server answered no request");
    let oracle = report
        .scores
        .iter()
        .find(|(m, _)| m == "oracle")
        .and_then(|(_, s)| s.get(&taco_eval::Protocol::Single))
        .map_or(0.0, |s| s.in_a_row[0]);
    ensure!(
        oracle >= 0.8,
        "the harness's oracle solved only {:.0}% of its single-task goals",
        oracle * 100.0
    );
    lines.push(format!(
        "{served} act requests answered over Zenoh; goal sets {}; tables in {}",
        report.json["goal_sets"],
        out.join("eval/eval.md").display()
    ));
    client.close().await?;
    Ok(EvalStage {
        lines,
        markdown: report.markdown,
    })
}

#[cfg(not(feature = "torch"))]
pub(super) async fn eval_stage(_: &std::path::Path) -> anyhow::Result<EvalStage> {
    Ok(EvalStage {
        lines: vec!["skipped: built without the `torch` feature".into()],
        markdown: String::new(),
    })
}
