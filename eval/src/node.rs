//! `taco eval`: the evaluation harness against policies served over Zenoh. It plays held-out
//! play, picks the goal sets ([`crate::goals`], [`crate::rollout`]), and for every policy asks the server's
//! `info` for what the model reads, then drives `--parallel` rollouts in lock step: each
//! policy step renders their observations, sends one `act` query per rollout at once (so the
//! server batches them), and applies the replies. The simulator waits for the policy, so the
//! score does not depend on the machine's speed. The only link to the policy is the bus.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

use taco_bus::{Bus, BusArgs, BusError};
use taco_proto::{ActReply, ActRequest, PolicyInfo, now_ns};

use crate::batch::RolloutBatch;
use crate::goals::{GoalCase, GoalSetConfig, Protocol, play_goal_sets};
use crate::play::{PlayLog, PlayRecorder};
use crate::rollout::{InputSpec, Rollout, RolloutResult};
use crate::score::{ProtocolScore, markdown, score, score_json};

/// Flags of `taco eval`.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalArgs {
    /// Served policies to evaluate (`taco/policies/<name>`), comma-separated.
    #[arg(long, value_delimiter = ',')]
    pub policy: Vec<String>,
    /// Several served policies on the same goal sets, side by side: `lmp,tacorl,cql-her`.
    #[arg(long, value_delimiter = ',')]
    pub compare: Vec<String>,
    /// Also score the oracle: the recorded commands replayed from each start state.
    #[arg(long)]
    pub oracle: bool,
    /// Protocols: single, two, chain.
    #[arg(long, value_delimiter = ',', default_value = "single,two,chain")]
    pub protocols: Vec<String>,
    /// Seed of the held-out play (never a training seed).
    #[arg(long, default_value_t = 1_000_003)]
    pub seed: u64,
    /// Simulated minutes of held-out play the goals are chosen from, at least.
    #[arg(long, default_value_t = 30.0)]
    pub minutes: f64,
    /// Play on, `--minutes` at a time, until every requested count is met or this many
    /// minutes are played (what is still short is reported) [default: 4 × --minutes].
    #[arg(long)]
    pub max_minutes: Option<f64>,
    /// Single-task rollouts per task, at most (the paper: 50).
    #[arg(long, default_value_t = 50)]
    pub per_task: usize,
    /// Two-task rollouts, at most (the paper: 1000).
    #[arg(long, default_value_t = 1000)]
    pub two_tasks: usize,
    /// Chains of five goals, at most (the paper: 500).
    #[arg(long, default_value_t = 500)]
    pub chains: usize,
    /// Keep goal cases an idle robot solves (a block already falling into place), as the
    /// reference does; by default they are dropped.
    #[arg(long)]
    pub keep_idle_solvable: bool,
    /// Rollouts driven at once (the server batches their requests).
    #[arg(long, default_value_t = 8)]
    pub parallel: usize,
    /// Policy rate for oracle-only runs [default: the policies' own].
    #[arg(long, default_value_t = 15)]
    pub rate_hz: u32,
    /// Write `eval.json` and `eval.md` here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Seconds to wait for each reply of the policy server.
    #[arg(long, default_value_t = 10.0)]
    pub timeout_s: f64,
    #[command(flatten)]
    pub bus: BusArgs,
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Key(#[from] taco_proto::KeyError),
    #[error("policy {policy}: {message}")]
    Policy { policy: String, message: String },
    /// The policy server answered with an error, or with a reply that did not decode.
    #[error("policy {policy}: {source}")]
    Refused {
        policy: String,
        #[source]
        source: taco_bus::QueryError,
    },
    #[error("policy {policy}: no handshake on {key}: {source}")]
    NoHandshake {
        policy: String,
        key: String,
        #[source]
        source: BusError,
    },
    /// A query task of the policy's rollouts panicked or was cancelled.
    #[error("policy {policy}: {source}")]
    Join {
        policy: String,
        #[source]
        source: tokio::task::JoinError,
    },
    #[error("policy {policy}: {source}")]
    Spec {
        policy: String,
        #[source]
        source: crate::rollout::UnknownFrame,
    },
    #[error("{0}")]
    Usage(String),
    #[error("goal state does not restore: {0}")]
    Restore(#[from] taco_sim::scene::RestoreError),
    #[error("{path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// What an evaluation produced.
#[derive(Debug, Clone)]
pub struct EvalReport {
    pub json: serde_json::Value,
    pub markdown: String,
    pub scores: Vec<(String, BTreeMap<Protocol, ProtocolScore>)>,
}

fn policy_err(policy: &str, message: impl std::fmt::Display) -> EvalError {
    EvalError::Policy {
        policy: policy.to_owned(),
        message: message.to_string(),
    }
}

/// The server's handshake, retried until `timeout` (a queryable takes a moment to be known
/// after connecting).
pub async fn handshake(
    bus: &Bus,
    policy: &str,
    timeout: Duration,
) -> Result<PolicyInfo, EvalError> {
    let key = bus.keys().policy_info(policy)?;
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        match bus
            .get_one::<ActRequest, PolicyInfo>(&key, None, Duration::from_secs(2))
            .await
        {
            Ok(Ok(info)) => return Ok(info),
            Ok(Err(source)) => {
                return Err(EvalError::Refused {
                    policy: policy.to_owned(),
                    source,
                });
            }
            Err(source) if tokio::time::Instant::now() >= deadline => {
                return Err(EvalError::NoHandshake {
                    policy: policy.to_owned(),
                    key,
                    source,
                });
            }
            Err(_) => tokio::time::sleep(Duration::from_millis(200)).await,
        }
    }
}

/// Drives `cases` with served policy `policy`, `parallel` rollouts at a time.
#[allow(clippy::too_many_arguments)]
pub async fn run_policy(
    bus: &Bus,
    policy: &str,
    spec: &InputSpec,
    log: &PlayLog,
    cases: &[GoalCase],
    cfg: &GoalSetConfig,
    parallel: usize,
    timeout: Duration,
    mut progress: impl FnMut(usize, usize),
) -> Result<Vec<RolloutResult>, EvalError> {
    let key = bus.keys().policy_act(policy)?;
    let prefix = format!("eval-{}", now_ns());
    let mut batch = RolloutBatch::new(log, cases, cfg, spec, parallel, prefix);
    let mut checkpoint: Option<String> = None;
    loop {
        // Every observation first, then all queries at once, so that they arrive together
        // and share the server's forward pass.
        let requests = batch.requests()?;
        if requests.is_empty() {
            break;
        }
        let mut set = tokio::task::JoinSet::new();
        let n = requests.len();
        for (slot, req) in requests.into_iter().enumerate() {
            let (bus, key) = (bus.clone(), key.clone());
            set.spawn(async move {
                let r = bus
                    .get_one::<ActRequest, ActReply>(&key, Some(&req), timeout)
                    .await;
                (slot, r)
            });
        }
        let mut actions = vec![None; n];
        while let Some(joined) = set.join_next().await {
            let (slot, r) = joined.map_err(|source| EvalError::Join {
                policy: policy.to_owned(),
                source,
            })?;
            let reply = r?.map_err(|source| EvalError::Refused {
                policy: policy.to_owned(),
                source,
            })?;
            // Scores of a mixture of checkpoints would be labelled with one of them.
            match &checkpoint {
                None => checkpoint = Some(reply.checkpoint_id.clone()),
                Some(c) if *c != reply.checkpoint_id => {
                    return Err(policy_err(
                        policy,
                        format!(
                            "the served checkpoint changed during the evaluation ({c} → {}); \
                             serve it with --no-follow",
                            reply.checkpoint_id
                        ),
                    ));
                }
                Some(_) => {}
            }
            actions[slot] = Some(reply.action);
        }
        if batch.apply(actions) > 0 {
            progress(batch.finished(), batch.total());
        }
    }
    Ok(batch.into_results())
}

/// The oracle on `cases`: the recorded commands replayed from each start.
pub fn run_oracle(
    log: &PlayLog,
    cases: &[GoalCase],
    cfg: &GoalSetConfig,
) -> Result<Vec<RolloutResult>, EvalError> {
    cases
        .iter()
        .map(|case| {
            let mut r = Rollout::new(case, log, cfg)?;
            while !r.is_done() {
                r.step_recorded(log);
            }
            Ok(r.result())
        })
        .collect()
}

fn protocols(args: &EvalArgs) -> Result<Vec<Protocol>, EvalError> {
    let mut out = Vec::new();
    for p in &args.protocols {
        let p = Protocol::parse(p).ok_or_else(|| {
            EvalError::Usage(format!("unknown protocol {p:?}; use single, two, chain"))
        })?;
        if !out.contains(&p) {
            out.push(p);
        }
    }
    Ok(out)
}

/// Runs `taco eval` on its own bus session. `progress(what, done, total)` reports each stage.
pub async fn run(
    args: EvalArgs,
    progress: impl FnMut(&str, u64, u64),
) -> Result<EvalReport, EvalError> {
    let bus = match args.policy.is_empty() && args.compare.is_empty() {
        true => None,
        false => Some(Bus::open(&args.bus).await?),
    };
    let report = run_on(bus.as_ref(), &args, progress).await;
    if let Some(bus) = bus {
        bus.close().await?;
    }
    report
}

/// [`run`] on an open bus session (`None` for oracle-only runs); `args.bus` is not used.
pub async fn run_on(
    bus: Option<&Bus>,
    args: &EvalArgs,
    mut progress: impl FnMut(&str, u64, u64),
) -> Result<EvalReport, EvalError> {
    let mut names: Vec<String> = args.policy.clone();
    for c in &args.compare {
        if !names.contains(c) {
            names.push(c.clone());
        }
    }
    if names.is_empty() && !args.oracle {
        return Err(EvalError::Usage(
            "nothing to evaluate: give --policy NAME, --compare A,B,… or --oracle".into(),
        ));
    }
    let protocols = protocols(args)?;
    let timeout = Duration::from_secs_f64(args.timeout_s.max(0.1));
    let bus = if names.is_empty() { None } else { bus };
    if !names.is_empty() && bus.is_none() {
        return Err(EvalError::Usage(
            "policies to evaluate but no bus session".into(),
        ));
    }
    let mut infos = Vec::new();
    if let Some(bus) = bus {
        for n in &names {
            let info = handshake(bus, n, timeout.max(Duration::from_secs(20))).await?;
            infos.push(info);
        }
    }
    let rate_hz = infos
        .first()
        .map_or(args.rate_hz, |i| i.rate_hz.round() as u32);
    if let Some(other) = infos.iter().find(|i| i.rate_hz.round() as u32 != rate_hz) {
        return Err(EvalError::Usage(format!(
            "policies run at different rates ({} Hz and {} Hz); evaluate them separately",
            rate_hz, other.rate_hz
        )));
    }
    let cfg = GoalSetConfig {
        per_task: args.per_task,
        two_tasks: args.two_tasks,
        chains: args.chains,
        keep_idle_solvable: args.keep_idle_solvable,
        ..GoalSetConfig::default()
    };
    let max_minutes = args.max_minutes.unwrap_or(4.0 * args.minutes);
    let mut recorder = PlayRecorder::new(args.seed, rate_hz);
    let search = play_goal_sets(
        &mut recorder,
        &cfg,
        &protocols,
        args.minutes,
        max_minutes,
        |played, cap| {
            progress(
                "held-out play (minutes)",
                played.round() as u64,
                cap.round() as u64,
            );
        },
    );
    let log = recorder.into_log();
    let sets = &search.sets;
    tracing::info!(
        single = sets.single.len(),
        two_tasks = sets.two_tasks.len(),
        chains = sets.chains.len(),
        minutes = search.minutes,
        states = log.states.len(),
        "goal sets chosen"
    );
    if !search.shortfall.is_empty() {
        let short: Vec<String> = search.shortfall.iter().map(ToString::to_string).collect();
        tracing::warn!(
            minutes = search.minutes,
            short = %short.join(", "),
            "held-out play ended at --max-minutes with counts still short"
        );
    }
    let mut scores: Vec<(String, BTreeMap<Protocol, ProtocolScore>)> = Vec::new();
    let mut methods_json = serde_json::Map::new();
    if args.oracle {
        let mut s = BTreeMap::new();
        let mut pj = serde_json::Map::new();
        for &p in &protocols {
            let r = run_oracle(&log, sets.get(p), &cfg)?;
            let sc = score(p, &r);
            pj.insert(p.name().into(), score_json(&sc));
            s.insert(p, sc);
        }
        methods_json.insert(
            "oracle".into(),
            serde_json::json!({"model": "oracle (recorded commands replayed)", "protocols": pj}),
        );
        scores.push(("oracle".into(), s));
    }
    if let Some(bus) = bus {
        for (name, info) in names.iter().zip(&infos) {
            let spec = InputSpec::from_info(info).map_err(|source| EvalError::Spec {
                policy: name.clone(),
                source,
            })?;
            let mut s = BTreeMap::new();
            let mut pj = serde_json::Map::new();
            for &p in &protocols {
                let cases = sets.get(p);
                let what = format!("{name} {}", p.name());
                let r = run_policy(
                    bus,
                    name,
                    &spec,
                    &log,
                    cases,
                    &cfg,
                    args.parallel,
                    timeout,
                    |d, t| {
                        progress(&what, d as u64, t as u64);
                    },
                )
                .await?;
                let sc = score(p, &r);
                pj.insert(p.name().into(), score_json(&sc));
                s.insert(p, sc);
            }
            methods_json.insert(
                name.clone(),
                serde_json::json!({"model": info.model, "checkpoint_id": info.checkpoint_id, "protocols": pj}),
            );
            scores.push((name.clone(), s));
        }
    }
    let seeds = format!(
        "held-out play seed {} ({} simulated minutes, {} Hz)",
        args.seed, search.minutes, rate_hz
    );
    let mut md = markdown(&scores, &seeds);
    if !search.shortfall.is_empty() {
        let short: Vec<String> = search.shortfall.iter().map(ToString::to_string).collect();
        md.push_str(&format!(
            "\nFewer cases than requested in {} minutes of held-out play (--max-minutes): {}.\n",
            search.minutes,
            short.join(", ")
        ));
    }
    let json = serde_json::json!({
        "seed": args.seed,
        "minutes": search.minutes,
        "shortfall": search.shortfall.iter().map(|f| serde_json::json!({"what": f.what, "found": f.found, "wanted": f.wanted})).collect::<Vec<_>>(),
        "rate_hz": rate_hz,
        "goal_sets": {
            "single": sets.single.len(),
            "two_tasks": sets.two_tasks.len(),
            "chains": sets.chains.len(),
            "idle_solvable_dropped": sets.idle_solvable,
        },
        "limits_s": {"single": cfg.single_s, "two_tasks": cfg.two_tasks_s, "subgoal": cfg.subgoal_s},
        "methods": methods_json,
    });
    if let Some(dir) = &args.out {
        let write = |name: &str, bytes: &[u8]| {
            let path = dir.join(name);
            std::fs::create_dir_all(dir)
                .and_then(|()| std::fs::write(&path, bytes))
                .map_err(|source| EvalError::Write { path, source })
        };
        write(
            "eval.json",
            serde_json::to_string_pretty(&json)
                .unwrap_or_default()
                .as_bytes(),
        )?;
        write("eval.md", md.as_bytes())?;
    }
    Ok(EvalReport {
        json,
        markdown: md,
        scores,
    })
}
