//! `etcnet link-sweep`: the link model's sweeps from the command line (`sim::link_sweep`).

use std::path::PathBuf;
use std::time::Duration;

use clap::Args;
use launch::launcher::{LaunchOptions, launch};
use proto::{NodeId, Override, Scenario};
use sim::link_sweep::{self, Scheme};
use sim::links::links;
use sim::summary::Figures;
use sim::sweep::Axis;

use crate::cli::common::{Failure, interrupted};

#[derive(Args)]
pub struct LinkSweepArgs {
    /// The link setting to sweep and its values, e.g. link.event.loss=0,0.1,0.2 or
    /// link.event.delay=0,1,2 (numbers: they are the figure's x axis).
    #[arg(long, value_name = "KEY=V1,V2,...")]
    axis: Axis,
    /// A scheme to compare: [LABEL=]SCENARIO[,KEY=VALUE...], repeatable [default: the
    /// time-triggered loops of paper and paper_watch (trigger.mode=time), paper_kmax,
    /// paper_watch, and paper_watch with trigger.ack=true].
    #[arg(long = "scheme", value_name = "SCHEME")]
    schemes: Vec<Scheme>,
    /// Override a scenario key for every scheme, e.g. steps=1000 or link.control.loss=0.1.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<Override>,
    /// Runs per point, with link.seed = --seed-from, --seed-from + 1, ...
    #[arg(long, default_value_t = 1)]
    seeds: u64,
    #[arg(long, default_value_t = 1)]
    seed_from: u64,
    /// Run every point as three processes (etcnet run, lock-step, no baseline) instead of the
    /// in-process sim: the same figures, bit for bit, at a few seconds a run.
    #[arg(long)]
    processes: bool,
    /// Directory for NAME.csv, NAME.png and NAME.svg (created if missing).
    #[arg(long, value_name = "DIR", default_value = "link-sweep")]
    out: PathBuf,
    /// The files' name [default: the axis key, dots as underscores].
    #[arg(long)]
    name: Option<String>,
}

pub fn main(args: LinkSweepArgs) -> Result<(), Failure> {
    let schemes = if args.schemes.is_empty() { link_sweep::default_schemes() } else { args.schemes };
    let plan = link_sweep::plan(schemes, &args.set, &args.axis, args.seeds, args.seed_from)
        .map_err(Failure::input)?;
    crate::cli::common::output_dir(&args.out)?;
    launch::stop::flag();
    let sweep = if args.processes {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| Failure::failed(e.into()))?;
        let program = std::env::current_exe().map_err(|e| Failure::failed(e.into()))?;
        link_sweep::run_processes(plan, |s| three_processes(&runtime, &program, s))?
    } else {
        let points = plan.points.len();
        link_sweep::run_sim(plan, launch::stop::flag())
            .ok_or_else(|| interrupted(format!("before its {points} runs were done")))?
    };
    let name = args.name.unwrap_or_else(|| sweep.key.replace('.', "_"));
    let csv = args.out.join(format!("{name}.csv"));
    sweep.write_csv(&csv)?;
    let files = plot::link_sweep(&sweep, &args.out, &name)?;
    print!("{}", sweep.markdown());
    for f in std::iter::once(&csv).chain(&files) {
        println!("wrote {}", f.display());
    }
    Ok(())
}

/// One lock-step three-process run of `s` (what `etcnet run --no-baseline` does): its figures
/// and links. A run that diverged is a result; a run that failed otherwise is an error.
fn three_processes(
    runtime: &tokio::runtime::Runtime,
    program: &std::path::Path,
    s: &Scenario,
) -> anyhow::Result<(Figures, Vec<sim::links::LinkCount>)> {
    if launch::stop::requested() {
        anyhow::bail!("interrupted by a signal; nothing written");
    }
    let opts = LaunchOptions {
        program: program.to_path_buf(),
        scenario_toml: s.to_toml(),
        pace: launch::PaceArgs::DEFAULT,
        network: launch::network::Network::Iceoryx2,
        tls: false,
        timeout: Duration::from_secs_f64(60.0 + s.steps as f64 * 1e-3),
        record_dir: None,
        live: false,
        medium: false,
        watch: None,
    };
    let launched = runtime.block_on(launch(&opts, &mut |_| {}))?;
    let reports = launched.reports();
    if reports.len() < NodeId::ALL.len() {
        anyhow::bail!("run {}: a node left no report", launched.run_id);
    }
    let figures = launched.trace.figures();
    if figures.diverged.is_none()
        && (launched.stopped.is_some() || launched.failure().is_some() || figures.steps != s.steps)
    {
        let why = launched.failure().map_or_else(
            || launched.stopped.clone().unwrap_or_default(),
            |n| format!("{} {}", n.node, n.how()),
        );
        anyhow::bail!("run {} failed: {why}", launched.run_id);
    }
    Ok((figures, links(&reports)))
}
