//! `taco export` and `taco import`: other projects' dataset formats (`taco-interop`), one
//! subcommand per format, with a progress bar over episodes and a summary line.

use anyhow::Context as _;
use clap::Subcommand;

use crate::progress_bar;

#[derive(Debug, clap::Args)]
pub struct ExportCommand {
    #[command(subcommand)]
    format: ExportFormat,
}

#[derive(Debug, Subcommand)]
enum ExportFormat {
    /// A LeRobotDataset v3 directory (parquet + MP4) that LeRobot's `LeRobotDataset` opens.
    Lerobot(taco_interop::lerobot::ExportArgs),
}

#[derive(Debug, clap::Args)]
pub struct ImportCommand {
    #[command(subcommand)]
    format: ImportFormat,
}

#[derive(Debug, Subcommand)]
enum ImportFormat {
    /// A LeRobotDataset v3 directory, as raw episodes of `--root/--dataset`.
    Lerobot(taco_interop::lerobot::import::ImportArgs),
}

pub fn export(cmd: ExportCommand) -> anyhow::Result<()> {
    match cmd.format {
        ExportFormat::Lerobot(args) => export_lerobot(&args),
    }
}

pub fn import(cmd: ImportCommand) -> anyhow::Result<()> {
    match cmd.format {
        ImportFormat::Lerobot(args) => import_lerobot(&args),
    }
}

/// `progress(done, total)` over episodes, onto the bar.
fn episodes_done(pb: &indicatif::ProgressBar) -> impl FnMut(usize, usize) + '_ {
    |done, total| {
        pb.set_length(total as u64);
        pb.set_position(done as u64);
    }
}

fn export_lerobot(args: &taco_interop::lerobot::ExportArgs) -> anyhow::Result<()> {
    let pb = progress_bar("export", "{pos}/{len} episodes");
    let report = taco_interop::lerobot::export(args, episodes_done(&pb))
        .with_context(|| format!("exporting {} to {}", args.dataset, args.out.display()))?;
    pb.finish_and_clear();
    println!(
        "{} episodes, {} frames at {} Hz, {} tasks, cameras [{}] in {} ({:.1} s)",
        report.episodes.len(),
        report.frames,
        args.rate_hz,
        report.tasks.len(),
        report.cameras.join(", "),
        report.out.display(),
        report.wall_s
    );
    if !report.left_out.is_empty() {
        println!(
            "left out (no LeRobot feature): {}",
            report.left_out.join(", ")
        );
    }
    Ok(())
}

fn import_lerobot(args: &taco_interop::lerobot::import::ImportArgs) -> anyhow::Result<()> {
    let pb = progress_bar("import", "{pos}/{len} episodes");
    let report = taco_interop::lerobot::import::import(args, episodes_done(&pb))
        .with_context(|| format!("importing {}", args.from.display()))?;
    pb.finish_and_clear();
    println!(
        "{} episodes, {} frames at {} Hz, cameras [{}] into {}/{}/raw ({:.1} s); next: taco derive --root {} --dataset {} --rate {}",
        report.episodes.len(),
        report.frames,
        report.fps,
        report.cameras.join(", "),
        args.root.display(),
        args.dataset,
        report.wall_s,
        args.root.display(),
        args.dataset,
        report.fps,
    );
    for what in &report.left_out {
        println!("left out: {what}");
    }
    Ok(())
}
