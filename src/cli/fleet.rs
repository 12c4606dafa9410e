//! `etcnet fleet` and `etcnet fleet-sweep`: many loops on one shared medium (`sim::fleet`).

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
use proto::medium::{Overflow, Protocol};
use proto::{Clock, Override};
use sim::fleet::summary::{FleetSummary, peak_rss_mib};
use sim::fleet::{self, Vary};
use sim::link_sweep::Scheme;

use crate::cli::common::{Failure, bar, interrupted, link_for, write_json};

/// The loops: how many, of which scenario, how they differ.
#[derive(Args)]
struct LoopArgs {
    /// Loops on the medium, each its own plant, observer and controller.
    #[arg(long, default_value_t = 1)]
    loops: usize,
    /// Override a scenario key for every loop, e.g. steps=1000 or medium.capacity=20.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<Override>,
    /// Spread a scenario key over the loops: KEY=uniform(A,B), KEY=linspace(A,B) or
    /// KEY=list(V1,V2,...) (docs/FLEET.md), e.g. plant.x0.0=uniform(-0.3,0.3); repeatable.
    #[arg(long = "vary", value_name = "KEY=SPEC")]
    vary: Vec<Vary>,
    /// The seed of the uniform(A,B) draws.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

#[derive(Args)]
pub struct FleetArgs {
    /// A shipped scenario's name or a path to a .toml file; its [medium] is the fleet's.
    #[arg(long, default_value = "paper_watch")]
    scenario: String,
    #[command(flatten)]
    loops: LoopArgs,
    /// Print the summary as JSON instead of the table.
    #[arg(long)]
    json: bool,
    /// Write the summary here (JSON, every loop's figures included).
    #[arg(long, value_name = "FILE.json")]
    summary: Option<PathBuf>,
}

/// The fleet's loops, their scenarios checked for lock-step.
fn loops(name: &str, loops: &LoopArgs) -> Result<fleet::Loops, Failure> {
    let made =
        fleet::loops(name, &loops.set, &loops.vary, loops.loops, loops.seed).map_err(Failure::input)?;
    link_for(&made.scenarios[0], Clock::Lockstep)?;
    Ok(made)
}

pub fn fleet(args: FleetArgs) -> Result<(), Failure> {
    let fleet::Loops { scenarios, loop_bytes } = loops(&args.scenario, &args.loops)?;
    let medium = scenarios[0].medium.clone();
    let progress = bar(scenarios.iter().map(|s| s.steps).sum(), "loop-steps");
    let start = Instant::now();
    let results = fleet::run(&scenarios, &medium, false, |n| progress.inc(n), launch::stop::flag());
    let seconds = start.elapsed().as_secs_f64();
    progress.finish_and_clear();
    let Some(results) = results else {
        return Err(interrupted(format!("after {} loop-steps", progress.position())));
    };
    let mut summary = FleetSummary::of(&results).described(
        &scenarios[0].name,
        Clock::Lockstep,
        &medium,
        args.loops.seed,
        &args.loops.vary,
        seconds,
    );
    summary.peak_rss_mib = peak_rss_mib();
    summary.estimated_kib_a_loop = Some(loop_bytes as f64 / 1024.0);
    if let Some(path) = &args.summary {
        write_json(path, &summary)?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary).map_err(|e| Failure::failed(e.into()))?);
    } else {
        print!("{}", summary.table());
    }
    match summary.diverged {
        0 => Ok(()),
        n => Err(Failure::failed(anyhow::anyhow!("{} of {} loops diverged", n, summary.loops))),
    }
}

#[derive(Args)]
pub struct FleetSweepArgs {
    #[command(flatten)]
    loops: LoopArgs,
    /// A scheme to compare: [LABEL=]SCENARIO[,KEY=VALUE...], repeatable [default: the
    /// time-triggered loop (paper_watch, trigger.mode=time), paper_kmax, paper_watch, and
    /// paper_watch with trigger.ack=true].
    #[arg(long = "scheme", value_name = "SCHEME")]
    schemes: Vec<Scheme>,
    /// The medium capacities to sweep, event frames per step (medium.capacity).
    #[arg(long, value_delimiter = ',', value_name = "C1,C2,...", required = true)]
    capacity: Vec<u64>,
    /// The protocols to sweep [default: round_robin and priority].
    #[arg(long, value_delimiter = ',', value_name = "P1,P2")]
    protocol: Vec<ProtocolArg>,
    /// What becomes of a frame that does not fit: drop or delay (medium.overflow).
    #[arg(long, default_value = "drop")]
    overflow: OverflowArg,
    /// Directory for fleet.csv, fleet.png and fleet.svg (created if missing).
    #[arg(long, value_name = "DIR", default_value = "fleet-sweep")]
    out: PathBuf,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum ProtocolArg {
    RoundRobin,
    Priority,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum OverflowArg {
    Drop,
    Delay,
}

pub fn fleet_sweep(args: FleetSweepArgs) -> Result<(), Failure> {
    use sim::fleet::sweep;
    let schemes = if args.schemes.is_empty() { sweep::default_schemes() } else { args.schemes };
    let protocols = match args.protocol.is_empty() {
        true => vec![Protocol::RoundRobin, Protocol::Priority],
        false => args
            .protocol
            .iter()
            .map(|p| match p {
                ProtocolArg::RoundRobin => Protocol::RoundRobin,
                ProtocolArg::Priority => Protocol::Priority,
            })
            .collect(),
    };
    let overflow = match args.overflow {
        OverflowArg::Drop => Overflow::Drop,
        OverflowArg::Delay => Overflow::Delay,
    };
    let l = &args.loops;
    let grid = sweep::MediumGrid { capacities: args.capacity, protocols, overflow };
    let plan = sweep::plan(schemes, &l.set, &l.vary, l.loops, l.seed, grid).map_err(Failure::input)?;
    for (_, s) in &plan.schemes {
        link_for(&s[0], Clock::Lockstep)?;
    }
    crate::cli::common::output_dir(&args.out)?;
    let progress = bar(sweep::fleets(&plan), "fleets");
    let rows = sweep::evaluate(&plan, || progress.inc(1), launch::stop::flag());
    progress.finish_and_clear();
    let Some(rows) = rows else {
        return Err(interrupted(format!("in fleet {} of {}", progress.position() + 1, sweep::fleets(&plan))));
    };
    let csv = args.out.join("fleet.csv");
    sweep::write_csv(&rows, &csv)?;
    let files = plot::fleet_sweep(&rows, &plan, &args.out)?;
    print!("{}", sweep::markdown(&rows, &plan));
    for f in std::iter::once(&csv).chain(&files) {
        println!("wrote {}", f.display());
    }
    Ok(())
}
