//! `taco`: the one command line. `main` parses flags and hands each subcommand to its crate;
//! the logic lives in the libraries.

// The command line prints to its terminal by design; the libraries log through tracing.
#![allow(clippy::print_stdout, clippy::print_stderr)]

mod bench;
mod demo;
mod demo_franka;
#[cfg(feature = "torch")]
mod experiment;
mod franka_sim;
mod http;
#[cfg(feature = "torch")]
mod in_process;
mod interop;
mod machine;
mod robot;
#[cfg(feature = "torch")]
mod soak;
#[cfg(feature = "torch")]
mod train;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Exit code of a subcommand whose crate is not built yet.
#[cfg(not(feature = "torch"))]
const EXIT_NOT_BUILT: u8 = 3;

#[derive(Debug, Parser)]
#[command(
    name = "taco",
    version,
    about = "Record, review, learn from and deploy robot play data (TACO-RL)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Arguments of a subcommand that is not built yet: accepted so that it can say so.
#[derive(Debug, clap::Args)]
struct Pending {
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
    args: Vec<String>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Tabletop simulator node (robot, cameras, scene), optionally with the scripted operator.
    Sim(Box<SimCommand>),
    /// Real robots: drivers behind the robot seam, and the conformance check.
    Robot(Box<robot::RobotCommand>),
    /// VR controller to end-effector targets: calibration, clutch, safety filter.
    Teleop(Box<TeleopCommand>),
    /// Record episodes to crash-safe MCAP files (started and stopped by teleop's record events).
    Collect(Box<CollectCommand>),
    /// Derive fixed-rate datasets with relative actions from raw episodes (incremental).
    Derive(taco_collector::derive::DeriveArgs),
    /// Serve a dataset over Zenoh, mirror one, or list its catalog.
    Dataset(Box<DatasetCommand>),
    /// Export a derived dataset to another project's format.
    Export(Box<interop::ExportCommand>),
    /// Import another project's dataset as taco raw episodes (then `taco derive`).
    Import(Box<interop::ImportCommand>),
    /// Train LMP, TACO-RL or CQL+HER on a derived dataset (checkpoints announced on Zenoh).
    #[cfg(feature = "torch")]
    Train(Box<train::TrainArgs>),
    /// Train LMP, TACO-RL or CQL+HER (this build has no libtorch).
    #[cfg(not(feature = "torch"))]
    Train(Pending),
    /// Serve a checkpoint to robots over Zenoh: request/reply and closed loop.
    #[cfg(feature = "torch")]
    Serve(Box<taco_policy_server::ServeArgs>),
    /// Serve a checkpoint (this build has no libtorch).
    #[cfg(not(feature = "torch"))]
    Serve(Pending),
    /// Evaluate served policies in the simulator with the paper's protocols.
    Eval(Box<taco_eval::node::EvalArgs>),
    /// The paper's comparison on this machine: play → derive → train LMP, TACO-RL, CQL+HER
    /// (checkpoints selected by rollouts) → serve → evaluate → report (resumable).
    #[cfg(feature = "torch")]
    Experiment(Box<experiment::ExperimentArgs>),
    /// The paper's comparison (this build has no libtorch).
    #[cfg(not(feature = "torch"))]
    Experiment(Pending),
    /// Browser dashboard.
    Web(Box<taco_web::WebArgs>),
    /// A Zenoh router for several machines (what `zenohd` is), e.g. with
    /// configs/zenoh/router-tls-acl.json5: TLS, user/password, access control.
    Router(Box<taco_bus::BusArgs>),
    /// Live view in Foxglove: the robot's topics (cameras, transforms, states) bridged from
    /// Zenoh to a Foxglove WebSocket server.
    Foxglove(Box<FoxgloveCommand>),
    /// Run the whole pipeline on this machine, with progress, and report what it measured.
    Demo(demo::DemoArgs),
    /// The whole pipeline left running for `--minutes`, measured per service (RSS, open
    /// files, CPU, drops, flags, errors) with every episode read back independently.
    #[cfg(feature = "torch")]
    Soak(Box<soak::SoakArgs>),
    /// Run a benchmark against its baseline in the same run.
    Bench(bench::BenchArgs),
    /// Write the schema of every wire message (JSON Schema or protobuf descriptor) to a folder.
    Schemas {
        /// Output folder.
        #[arg(long, default_value = "schemas")]
        out: PathBuf,
    },
}

#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
struct SimCommand {
    #[command(subcommand)]
    action: Option<SimAction>,
    #[command(flatten)]
    bus: taco_bus::BusArgs,
    #[command(flatten)]
    sim: taco_sim::node::SimArgs,
}

#[derive(Debug, clap::Args)]
struct FoxgloveCommand {
    #[command(flatten)]
    bus: taco_bus::BusArgs,
    #[command(flatten)]
    foxglove: taco_web::foxglove::FoxgloveArgs,
}

#[derive(Debug, clap::Args)]
struct TeleopCommand {
    #[command(flatten)]
    bus: taco_bus::BusArgs,
    #[command(flatten)]
    teleop: taco_teleop::node::TeleopArgs,
}

#[derive(Debug, clap::Args)]
struct CollectCommand {
    #[command(flatten)]
    bus: taco_bus::BusArgs,
    #[command(flatten)]
    collect: taco_collector::CollectArgs,
}

#[derive(Debug, clap::Args)]
struct DatasetCommand {
    #[command(subcommand)]
    action: taco_collector::dataset_node::DatasetAction,
}

#[derive(Debug, Subcommand)]
enum SimAction {
    /// Generate play episodes faster than real time (sim + scripted operator on a simulated
    /// clock) and write them as raw MCAP files.
    Generate(taco_sim::generate::GenerateArgs),
    /// The scripted operator alone, in front of whatever robot the bus has (a real arm behind
    /// `taco robot`, through `taco teleop`): vr/controller at 90 Hz.
    Operator(Box<OperatorCommand>),
}

#[derive(Debug, Clone, clap::Args)]
struct OperatorCommand {
    #[command(flatten)]
    bus: taco_bus::BusArgs,
    #[command(flatten)]
    operator: taco_sim::operator_node::OperatorArgs,
}

fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    use std::io::IsTerminal as _;
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
}

fn run_async<F: Future<Output = anyhow::Result<()>>>(f: impl FnOnce() -> F) -> anyhow::Result<()> {
    run_async_value(f)
}

fn run_async_value<T, F: Future<Output = anyhow::Result<T>>>(
    f: impl FnOnce() -> F,
) -> anyhow::Result<T> {
    // Zenoh needs the multi-thread runtime.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    rt.block_on(f())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging();
    let result = match cli.command {
        Command::Sim(cmd) => match &cmd.action {
            Some(SimAction::Generate(args)) => sim_generate(args),
            Some(SimAction::Operator(op)) => run_async(|| sim_operator((**op).clone())),
            None => run_async(|| sim(*cmd)),
        },
        Command::Robot(cmd) => match robot::run(*cmd) {
            Ok(code) => return code,
            Err(e) => Err(e),
        },
        Command::Teleop(cmd) => run_async(|| teleop(*cmd)),
        Command::Collect(cmd) => run_async(|| collect(*cmd)),
        Command::Derive(args) => derive(&args),
        Command::Export(cmd) => interop::export(*cmd),
        Command::Import(cmd) => interop::import(*cmd),
        Command::Dataset(cmd) => run_async(|| dataset(*cmd)),
        #[cfg(feature = "torch")]
        Command::Train(args) => run_async(|| train::run(*args)),
        #[cfg(not(feature = "torch"))]
        Command::Train(_) => {
            eprintln!(
                "taco train: this build has no libtorch; rebuild with the default `torch` feature"
            );
            return ExitCode::from(EXIT_NOT_BUILT);
        }
        #[cfg(feature = "torch")]
        Command::Serve(args) => run_async(|| serve(*args)),
        #[cfg(not(feature = "torch"))]
        Command::Serve(_) => {
            eprintln!(
                "taco serve: this build has no libtorch; rebuild with the default `torch` feature"
            );
            return ExitCode::from(EXIT_NOT_BUILT);
        }
        Command::Eval(args) => run_async(|| eval(*args)),
        #[cfg(feature = "torch")]
        Command::Experiment(args) => run_async(|| experiment::run(*args)),
        #[cfg(not(feature = "torch"))]
        Command::Experiment(_) => {
            eprintln!("taco experiment needs libtorch: build with the default `torch` feature");
            return ExitCode::from(EXIT_NOT_BUILT);
        }
        Command::Web(args) => run_async(|| web(*args)),
        Command::Router(bus) => run_async(|| router(*bus)),
        Command::Foxglove(cmd) => run_async(|| foxglove(*cmd)),
        Command::Demo(args) => run_async(|| demo::run(args)),
        #[cfg(feature = "torch")]
        Command::Soak(args) => run_async(|| soak::run(*args)),
        Command::Bench(args) => run_async(|| bench::run(args)),
        Command::Schemas { out } => write_schemas(&out),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("taco: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// A progress bar `<prefix> [====>   ] <tail>` (indicatif hides it when not on a terminal).
fn progress_bar(prefix: &'static str, tail: &str) -> indicatif::ProgressBar {
    let pb = indicatif::ProgressBar::new(0);
    pb.set_style(
        indicatif::ProgressStyle::with_template(&format!("{{prefix:>10}} [{{bar:40}}] {tail}"))
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    pb.set_prefix(prefix);
    pb
}

fn sim_generate(args: &taco_sim::generate::GenerateArgs) -> anyhow::Result<()> {
    let pb = progress_bar("generate", "{percent}% of simulated time, eta {eta}");
    let report = taco_sim::generate::generate(args, |done, total| {
        if done % 30 == 0 || done == total {
            pb.set_length(total);
            pb.set_position(done);
        }
    })?;
    pb.finish_and_clear();
    for e in &report.episodes {
        println!(
            "{}  {} messages, {:.1} MB",
            e.path.display(),
            e.messages,
            e.bytes as f64 / 1e6
        );
    }
    for p in &report.discarded {
        println!("{}  (discarded by the operator)", p.display());
    }
    println!(
        "{} episodes, {:.0} s simulated in {:.1} s ({:.1}× real time), {} tasks attempted",
        report.episodes.len(),
        report.sim_s,
        report.wall_s,
        report.sim_s / report.wall_s.max(1e-9),
        report.tasks_started
    );
    Ok(())
}

async fn sim_operator(cmd: OperatorCommand) -> anyhow::Result<()> {
    let (config, duration) = cmd.operator.config()?;
    let bus = open_bus(&cmd.bus).await?;
    let r = taco_sim::operator_node::operate(&bus, config, duration, cmd.operator.episodes).await?;
    bus.close().await?;
    println!(
        "operator: {} controller samples, {} episodes started, {} stopped, {} calibrations redone; \
         the robot's TCP moved up to {:.3} m ({} states seen)",
        r.samples,
        r.episodes_started,
        r.episodes_stopped,
        r.calibrations_retried,
        r.tcp_travel_m,
        r.robot_states
    );
    Ok(())
}

/// `taco derive`'s work on `layout` with `config`, the episodes as a progress bar (shared by
/// the command, the demo and the experiments).
fn derive_with_progress(
    layout: &taco_dataset::DatasetLayout,
    config: &taco_collector::derive::DeriveConfig,
) -> anyhow::Result<taco_collector::derive::DeriveReport> {
    let pb = progress_bar("derive", "{pos}/{len} {msg}");
    let report = taco_collector::derive::derive_dataset(layout, config, |done, total, id| {
        pb.set_length(total as u64);
        pb.set_position(done as u64);
        pb.set_message(id.to_owned());
    })?;
    pb.finish_and_clear();
    Ok(report)
}

fn derive(args: &taco_collector::derive::DeriveArgs) -> anyhow::Result<()> {
    use taco_collector::derive::Outcome;
    let layout = args.layout()?;
    let report = derive_with_progress(&layout, &args.config())?;
    for (id, outcome) in &report.outcomes {
        match outcome {
            Outcome::Derived(d) => println!(
                "{id}  derived: {} steps, {:.1} MB",
                d.entry.steps,
                d.entry.derived_bytes as f64 / 1e6
            ),
            Outcome::Unchanged => println!("{id}  unchanged"),
            Outcome::Excluded => println!("{id}  excluded (skipped)"),
            Outcome::Failed(e) => println!("{id}  FAILED: {e}"),
        }
    }
    for id in &report.removed {
        println!("{id}  derived file removed (excluded or discarded)");
    }
    let derived = report.count(|o| matches!(o, Outcome::Derived(_)));
    let failed = report.count(|o| matches!(o, Outcome::Failed(_)));
    println!(
        "{derived} derived, {} unchanged, {} excluded, {failed} failed; {} steps at {} Hz in {}; \
         {:.1} MB of raw read in {:.1} s",
        report.count(|o| matches!(o, Outcome::Unchanged)),
        report.count(|o| matches!(o, Outcome::Excluded)),
        report.stats.steps,
        args.rate_hz,
        layout.derived_dir(args.rate_hz).display(),
        report.raw_bytes_read as f64 / 1e6,
        report.wall_s
    );
    for (field, clipped) in &report.stats.clip_counts {
        println!(
            "clipped {field}: {clipped:?} of {} steps",
            report.stats.steps
        );
    }
    anyhow::ensure!(failed == 0, "{failed} episodes could not be derived");
    Ok(())
}

/// The session of a service node.
async fn open_bus(args: &taco_bus::BusArgs) -> anyhow::Result<taco_bus::Bus> {
    use anyhow::Context as _;
    taco_bus::Bus::open(args)
        .await
        .context("opening the Zenoh session")
}

/// Routes for the others until Ctrl-C: the mode is router whatever the config file says.
async fn router(mut bus: taco_bus::BusArgs) -> anyhow::Result<()> {
    bus.mode = Some(taco_bus::Mode::Router);
    let session = open_bus(&bus).await?;
    tracing::info!(zid = %session.session().zid(), "router running (Ctrl-C stops it)");
    ctrl_c().await;
    Ok(session.close().await?)
}

/// Resolves on Ctrl-C (never, if the signal cannot be watched).
async fn ctrl_c() {
    if tokio::signal::ctrl_c().await.is_err() {
        std::future::pending::<()>().await;
    }
}

async fn teleop(cmd: TeleopCommand) -> anyhow::Result<()> {
    cmd.teleop.config(&cmd.bus.robot)?;
    let bus = open_bus(&cmd.bus).await?;
    taco_teleop::node::run(&bus, &cmd.teleop, ctrl_c()).await?;
    bus.close().await?;
    Ok(())
}

async fn foxglove(cmd: FoxgloveCommand) -> anyhow::Result<()> {
    taco_web::foxglove::check(&cmd.foxglove)?;
    let bus = open_bus(&cmd.bus).await?;
    taco_web::foxglove::run(&bus, &cmd.foxglove, ctrl_c(), |addr| {
        eprintln!("foxglove: open ws://{addr}/ in Foxglove (Open connection → Foxglove WebSocket)");
    })
    .await?;
    bus.close().await?;
    Ok(())
}

async fn collect(cmd: CollectCommand) -> anyhow::Result<()> {
    cmd.collect.validate()?;
    let bus = open_bus(&cmd.bus).await?;
    let report = taco_collector::node::run(&bus, &cmd.collect, ctrl_c()).await?;
    for id in &report.salvaged {
        println!("salvaged {id}");
    }
    for id in &report.finalized {
        println!("finalized {id}");
    }
    bus.close().await?;
    Ok(())
}

async fn dataset(cmd: DatasetCommand) -> anyhow::Result<()> {
    use anyhow::Context as _;
    use taco_collector::dataset_node::{self, DatasetAction, ZenohRemote};
    use taco_collector::dataset_service::DatasetFiles;
    match cmd.action {
        DatasetAction::Serve(args) => {
            taco_bus::node::check_duration_s(args.duration_s)?;
            let layout = taco_dataset::DatasetLayout::new(&args.root, &args.dataset)?;
            let bus = open_bus(&args.bus).await?;
            let files = std::sync::Arc::new(DatasetFiles::new(layout));
            let report = dataset_node::serve(
                &bus,
                files,
                taco_bus::node::until(ctrl_c(), args.duration_s),
            )
            .await?;
            println!(
                "answered {} requests ({} refused), sent {:.1} MB",
                report.answered,
                report.refused,
                report.bytes_sent as f64 / 1e6
            );
            bus.close().await?;
        }
        DatasetAction::Catalog(args) => {
            let timeout = args.timeout()?;
            let bus = open_bus(&args.bus).await?;
            let remote = ZenohRemote::new(bus.clone(), &args.dataset, timeout)?;
            let catalog = remote.catalog().await.context("asking for the catalog")?;
            println!("{}", serde_json::to_string_pretty(&catalog)?);
            bus.close().await?;
        }
        DatasetAction::Pull(args) => {
            let timeout = args.remote.timeout()?;
            let layout = taco_dataset::DatasetLayout::new(&args.to, &args.remote.dataset)?;
            let bus = open_bus(&args.remote.bus).await?;
            let report = pull_into(&bus, &layout, timeout).await?;
            println!(
                "{} files: {} fetched, {} unchanged; {:.1} MB fetched, {:.1} MB resumed, \
                 {} fetched again after a bad checksum; {} local files not on the remote; \
                 mirror in {}",
                report.files,
                report.fetched,
                report.unchanged,
                report.bytes_fetched as f64 / 1e6,
                report.bytes_resumed as f64 / 1e6,
                report.refetched,
                report.local_only,
                layout.dir().display()
            );
            bus.close().await?;
        }
    }
    Ok(())
}

/// Mirrors `layout`'s dataset from the dataset service on `bus`, with a progress bar.
async fn pull_into(
    bus: &taco_bus::Bus,
    layout: &taco_dataset::DatasetLayout,
    timeout: std::time::Duration,
) -> anyhow::Result<taco_collector::pull::PullReport> {
    use anyhow::Context as _;
    let dataset = layout.name().to_owned();
    let mut remote =
        taco_collector::dataset_node::ZenohRemote::new(bus.clone(), &dataset, timeout)?;
    let pb = progress_bar("pull", "{bytes}/{total_bytes} {bytes_per_sec} {msg}");
    let report = taco_collector::pull::pull(&mut remote, layout, |p| {
        pb.set_length(p.bytes_total);
        pb.set_position(p.bytes_done);
        pb.set_message(p.file.to_owned());
    })
    .await
    .with_context(|| format!("pulling {dataset} (rerun to resume)"))?;
    pb.finish_and_clear();
    Ok(report)
}

#[cfg(feature = "torch")]
async fn serve(args: taco_policy_server::ServeArgs) -> anyhow::Result<()> {
    let report = taco_policy_server::node::run(args, ctrl_c()).await?;
    eprintln!(
        "serve: {} requests ({} refused), {} checkpoint swaps, {} closed loops",
        report.requests, report.errors, report.swaps, report.closed_loops
    );
    Ok(())
}

async fn web(args: taco_web::WebArgs) -> anyhow::Result<()> {
    taco_web::node::run(args, ctrl_c(), |d| {
        println!("dashboard: {} (Ctrl-C stops)", d.url());
        if let Some(tls) = &d.tls {
            let made = if tls.generated { "new" } else { "reused" };
            println!("certificate: {} ({made})", tls.cert_path.display());
            println!("certificate SHA-256: {}", tls.fingerprint_sha256);
            println!("certificate names: {}", tls.names.join(", "));
        }
    })
    .await?;
    Ok(())
}

async fn eval(args: taco_eval::node::EvalArgs) -> anyhow::Result<()> {
    let bar = progress_bar("eval", "{pos}/{len} {msg}");
    let report = taco_eval::node::run(args, |what, done, total| {
        bar.set_length(total);
        bar.set_position(done);
        bar.set_message(what.to_owned());
    })
    .await?;
    bar.finish_and_clear();
    println!("{}", report.markdown);
    Ok(())
}

async fn sim(cmd: SimCommand) -> anyhow::Result<()> {
    cmd.sim.validate()?;
    let bus = open_bus(&cmd.bus).await?;
    let report = taco_sim::node::run(&bus, &cmd.sim, ctrl_c()).await?;
    for path in &report.snapshots {
        println!("wrote {}", path.display());
    }
    bus.close().await?;
    Ok(())
}

/// Writes every schema as `<out>/<name>.json` (JSON Schema) or `<out>/<name>.fds`
/// (a protobuf FileDescriptorSet) and returns how many were written.
pub(crate) fn write_schemas_to(out: &std::path::Path) -> anyhow::Result<usize> {
    use anyhow::Context as _;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let schemas = taco_proto::all_schemas();
    for (_, schema) in &schemas {
        let ext = if schema.encoding == "protobuf" {
            "fds"
        } else {
            "json"
        };
        let path = out.join(format!("{}.{ext}", schema.name));
        std::fs::write(&path, &schema.data)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(schemas.len())
}

fn write_schemas(out: &std::path::Path) -> anyhow::Result<()> {
    let n = write_schemas_to(out)?;
    tracing::info!(count = n, out = %out.display(), "wrote schemas");
    Ok(())
}
