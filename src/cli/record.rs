//! `etcnet replay`, `etcnet inspect` and `etcnet report`: reading back what runs leave, and
//! saving a run's recording.

use std::path::{Path, PathBuf};

use anyhow::anyhow;
use clap::Args;
use proto::{NodeId, Override};
use record::log::Item;
use record::{Parts, command_line, inspect, merge_dir, read_file, replay, write_file};

use crate::cli::common::{Failure, interrupted, write_json};

/// Merges the nodes' logs in `parts` into the MCAP file `path`.
pub fn save(path: &Path, parts: &Parts) -> Result<(), Failure> {
    merge_into(parts.path(), path).map_err(Failure::failed)
}

fn merge_into(dir: &Path, path: &Path) -> anyhow::Result<()> {
    let (rec, warnings) = merge_dir(dir, command_line()).map_err(anyhow::Error::msg)?;
    for w in warnings {
        eprintln!("warning: {w}");
    }
    write_file(path, &rec)?;
    let frames = rec.nodes.iter().flat_map(|l| &l.items).filter(|i| matches!(i, Item::Sent { .. })).count();
    eprintln!("recorded {frames} frames of run {} into {}", rec.run.run_id, path.display());
    Ok(())
}

#[derive(Args)]
pub struct MergeArgs {
    /// The `--record-dir` of nodes started by hand (`etcnet node ... --record-dir DIR`).
    #[arg(value_name = "DIR")]
    dir: PathBuf,
    /// The MCAP file to write.
    #[arg(long, value_name = "FILE.mcap")]
    out: PathBuf,
}

pub fn merge(args: MergeArgs) -> Result<(), Failure> {
    if !args.dir.is_dir() {
        return Err(Failure::input(anyhow!("{}: not a directory", args.dir.display())));
    }
    merge_into(&args.dir, &args.out).map_err(Failure::input)
}

#[derive(Args)]
pub struct ReplayArgs {
    /// A recording (`etcnet run --record`, `etcnet sim --record`).
    #[arg(value_name = "FILE.mcap")]
    file: PathBuf,
    /// The node to replay: plant, observer or controller.
    #[arg(long)]
    node: NodeId,
    /// Replay with a changed scenario key (e.g. critic.gamma_a=0.5): then say how the outputs
    /// diverge instead of failing.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<Override>,
}

pub fn replay(args: ReplayArgs) -> Result<(), Failure> {
    let stop = launch::stop::flag();
    let input = |e: String| Failure::input(anyhow!(e));
    let contents = read_file(&args.file).map_err(input)?;
    let rec = contents.recording().map_err(|e| input(format!("{}: {e}", args.file.display())))?;
    let r = replay::replay(&rec, args.node, &args.set, stop)
        .map_err(|e| input(format!("{}: {e}", args.file.display())))?
        .ok_or_else(|| interrupted(format!("replaying the {}", args.node.name())))?;
    println!(
        "replayed the {} of run {} ({} inputs): {} frames recorded, {} replayed",
        args.node.name(),
        rec.run.run_id,
        r.inputs,
        r.recorded.len(),
        r.replayed.len()
    );
    if !args.set.is_empty() {
        let set: Vec<String> = args.set.iter().map(ToString::to_string).collect();
        println!("with {}:", set.join(" "));
        for d in r.divergence() {
            println!("  {d}");
        }
        return Ok(());
    }
    match r.first_difference() {
        None => {
            println!("identical: {} frames", r.recorded.len());
            Ok(())
        }
        Some(d) => {
            Err(Failure::failed(anyhow!("the {}'s replay differs from the recording: {d}", args.node.name())))
        }
    }
}

#[derive(Args)]
pub struct InspectArgs {
    #[arg(value_name = "FILE.mcap")]
    file: PathBuf,
    /// Print JSON instead of the table.
    #[arg(long)]
    json: bool,
}

pub fn inspect(args: InspectArgs) -> Result<(), Failure> {
    let input = |e: String| Failure::input(anyhow!(e));
    let contents = read_file(&args.file).map_err(input)?;
    let i = inspect::inspect(&contents).map_err(|e| input(format!("{}: {e}", args.file.display())))?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&i).map_err(|e| Failure::failed(e.into()))?);
    } else {
        print!("{}", inspect::table(&i));
    }
    Ok(())
}

#[derive(Args)]
pub struct ReportArgs {
    /// The `--out` directory of nodes started by hand (`etcnet node ... --out DIR`).
    #[arg(value_name = "DIR")]
    dir: PathBuf,
    /// Write the summary here (JSON), as `etcnet run --summary` does.
    #[arg(long, value_name = "FILE.json")]
    summary: Option<PathBuf>,
}

pub fn report(args: ReportArgs) -> Result<(), Failure> {
    let input = |e: String| Failure::input(anyhow!(e));
    let summary = launch::reports::summary(&args.dir).map_err(input)?;
    if let Some(path) = &args.summary {
        write_json(path, &summary)?;
    }
    print!("{}", sim::joined::table(&summary));
    match &summary.error {
        Some(e) => Err(Failure::failed(anyhow!("run {} failed: {e}", summary.run_id))),
        None => Ok(()),
    }
}

/// `etcnet sim --record`: the networked run, recorded into `path`.
pub fn record_sim(
    s: &proto::Scenario,
    pattern: proto::Pattern,
    path: &Path,
) -> Result<sim::trajectory::Trajectory, Failure> {
    if pattern != proto::Pattern::Networked {
        return Err(Failure::input(anyhow!(
            "--record needs --pattern networked: the {pattern} pattern sends no frames"
        )));
    }
    let (networked, rec) = record::sim::record(s, command_line());
    write_file(path, &rec)?;
    Ok(networked.run)
}
