//! Argument parsing and the subcommands' top level: exit code 0 on success, 1 when a run fails
//! (diverges, a node fails), 2 on bad input (arguments, scenario files).

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use etcnet::sim::{simulate, simulate_with};
use etcnet::summary::{Figures, Summary, Tally, table};
use etcnet::trace;
use proto::{Override, Pattern, Scenario};

#[derive(Parser)]
#[command(name = "etcnet", version, about = "Event-triggered output-feedback optimal tracking control (Wang & Wang, IJNDI 2024)")]
struct Cli {
    /// Without a subcommand: `run` on its defaults.
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Run the scheme as three processes (plant, observer, controller) over iceoryx2 or Zenoh.
    Run(crate::cli_run::RunArgs),
    /// Run the scheme in one process and compare it with its time-triggered baseline.
    Sim(SimArgs),
    /// Draw the paper's Figures 2-7 of a trace (and 8-9 against a second trace) as PNG and SVG.
    Plot(PlotArgs),
    /// Run the in-process sim over a grid of scenario values; mark the trigger-rate/MSTE Pareto front.
    Sweep(SweepArgs),
    /// The networked loop's MSTE and event-link frames against one link setting (loss, delay),
    /// for several schemes, over several seeds (docs/NETWORK.md).
    LinkSweep(crate::cli_link::LinkSweepArgs),
    /// Many loops (each its own plant, observer, controller) whose event links share one medium
    /// of limited capacity (medium.*, docs/FLEET.md), in one process, lock-step.
    Fleet(crate::cli_fleet::FleetArgs),
    /// Loops carried against the medium's capacity, per scheme and protocol (docs/FLEET.md).
    FleetSweep(crate::cli_fleet::FleetSweepArgs),
    /// List the shipped scenarios, or show one resolved (every default written out).
    Scenario(crate::cli_scenario::ScenarioCmd),
    /// Measure the transport against its limit: raw ping-pong, the lock-step loop, real-time jitter.
    Bench(crate::bench::BenchArgs),
    /// One node of a run as its own process: what `run` starts, and how to start the three by
    /// hand (same --run-id, --scenario, --set and --clock for all three).
    Node(crate::cli_run::NodeCmd),
    /// Feed one node's recorded inputs to its state machine and check its outputs bit for bit.
    Replay(crate::cli_record::ReplayArgs),
    /// What a recording holds: channels, counts, bytes, rates, steps, latencies, the scenario.
    Inspect(crate::cli_record::InspectArgs),
    /// One channel of a live run, attached read-only: its frames decoded (echo) or their rate (hz).
    Topic(crate::cli_topic::TopicCmd),
    /// The table of `run` from the .report files of nodes started by hand with --out DIR.
    Report(crate::cli_record::ReportArgs),
    /// Merge the logs of nodes started by hand with --record-dir DIR into one MCAP file.
    Merge(crate::cli_record::MergeArgs),
    /// Make a certificate authority and each node's certificate, for mutual TLS over Zenoh.
    Certs(crate::cli_certs::CertsArgs),
}

/// Which scenario, with which overrides.
#[derive(Args, Clone)]
pub struct ScenarioArgs {
    /// A shipped scenario's name (the files in scenarios/: paper, paper_kmax, paper_watch,
    /// third_order, chain6, chain10) or a path to a .toml file [default: paper; for `run`: paper_kmax].
    #[arg(long)]
    scenario: Option<String>,
    /// Override a scenario key by its dotted TOML path, e.g. trigger.kmax=3 or trigger.kmax=none.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<Override>,
}

impl ScenarioArgs {
    /// The scenario's name or path, `default` if none was given.
    pub(crate) fn name<'a>(&'a self, default: &'a str) -> &'a str {
        self.scenario.as_deref().unwrap_or(default)
    }

    /// The `--set` overrides.
    pub(crate) fn set(&self) -> &[Override] {
        &self.set
    }

    pub(crate) fn load(&self, default: &str) -> Result<Scenario, Failure> {
        Scenario::load(self.name(default), &self.set).map_err(|e| Failure::input(e.into()))
    }
}

#[derive(Args)]
struct SimArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Information pattern: centralized (the paper's idealisation) or networked.
    #[arg(long, default_value = "centralized")]
    pattern: Pattern,
    #[command(flatten)]
    out: OutputArgs,
    /// Record every frame of the (event-triggered, networked) run into this MCAP file; its times
    /// are the simulator's clock (1 us per round of its loop, from 0).
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
}

/// What a run writes besides its table.
#[derive(Args)]
pub(crate) struct OutputArgs {
    /// Write the (event-triggered) run's per-step trace here (CSV).
    #[arg(long, value_name = "FILE.csv")]
    pub(crate) trace: Option<PathBuf>,
    /// Write the summary here (JSON).
    #[arg(long, value_name = "FILE.json")]
    pub(crate) summary: Option<PathBuf>,
    /// Draw the (event-triggered) run's Figures 2-7 into this directory (PNG and SVG).
    #[arg(long, value_name = "DIR")]
    pub(crate) plots: Option<PathBuf>,
}

/// An error with the exit code it deserves.
pub(crate) struct Failure {
    code: u8,
    error: anyhow::Error,
}

impl Failure {
    pub(crate) fn input(error: anyhow::Error) -> Self {
        Self { code: 2, error }
    }
    pub(crate) fn run(error: anyhow::Error) -> Self {
        Self { code: 1, error }
    }
}

impl From<anyhow::Error> for Failure {
    fn from(error: anyhow::Error) -> Self {
        Self::run(error)
    }
}

pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        None => crate::cli_run::run(crate::cli_run::RunArgs::parse_from(["etcnet run"])),
        Some(Command::Run(args)) => crate::cli_run::run(args),
        Some(Command::Node(cmd)) => return crate::cli_run::node(cmd),
        Some(Command::Sim(args)) => sim(args),
        Some(Command::Plot(args)) => plot(args),
        Some(Command::Sweep(args)) => sweep(args),
        Some(Command::Bench(args)) => crate::bench::main(args),
        Some(Command::Scenario(cmd)) => crate::cli_scenario::main(cmd),
        Some(Command::Replay(args)) => crate::cli_record::replay(args),
        Some(Command::Inspect(args)) => crate::cli_record::inspect(args),
        Some(Command::Topic(cmd)) => crate::cli_topic::main(cmd),
        Some(Command::Report(args)) => crate::cli_record::report(args),
        Some(Command::Merge(args)) => crate::cli_record::merge(args),
        Some(Command::LinkSweep(args)) => crate::cli_link::main(args),
        Some(Command::Certs(args)) => crate::cli_certs::main(args),
        Some(Command::Fleet(args)) => crate::cli_fleet::fleet(args),
        Some(Command::FleetSweep(args)) => crate::cli_fleet::fleet_sweep(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            eprintln!("error: {:#}", f.error);
            ExitCode::from(f.code)
        }
    }
}

/// Writes `value` as pretty JSON to `path`, whole or not at all.
pub(crate) fn write_json(path: &std::path::Path, value: &impl serde::Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    etcnet::files::write_atomic(path, |w| Ok(w.write_all((text + "\n").as_bytes())?))
}

/// The link model's settings that only real time takes are refused in lock-step (`sim`, `sweep`,
/// and `run --clock lockstep`), naming the key.
pub(crate) fn link_for(s: &Scenario, clock: proto::Clock) -> Result<(), Failure> {
    s.link
        .check_clock(clock)
        .map_err(|(key, reason)| Failure::input(anyhow::anyhow!("scenario `{}`: key `{key}`: {reason}", s.name)))
}

fn lockstep_link(s: &Scenario) -> Result<(), Failure> {
    link_for(s, proto::Clock::Lockstep)
}

fn sim(args: SimArgs) -> Result<(), Failure> {
    use std::ops::ControlFlow::{Break, Continue};
    let s = args.scenario.load("paper")?;
    lockstep_link(&s)?;
    etcnet::stop::flag();
    // The trace streams to its file and the figures are running sums: memory does not grow with
    // the steps, unless --plots asks for the whole trace.
    let file = args.out.trace.as_deref().map(etcnet::files::AtomicFile::create).transpose()?;
    let mut writer = file.map(|f| trace::Writer::new(f, s.n)).transpose()?;
    let mut kept = args.out.plots.as_ref().map(|_| Vec::new());
    let (mut tally, mut failed) = (Tally::default(), None);
    let mut sink = |r: &etcnet::trace::Record| {
        tally.add(r);
        if let Some(e) = writer.as_mut().and_then(|w| w.record(r).err()) {
            failed = Some(e);
            return Break(());
        }
        if let Some(k) = &mut kept {
            k.push(r.clone());
        }
        if etcnet::stop::requested() { Break(()) } else { Continue(()) }
    };
    let end = match &args.record {
        None => simulate_with(&s, args.pattern, &mut sink),
        // A recorded run keeps its frames (and so its trace) until it is written out.
        Some(path) => {
            let run = crate::cli_record::record_sim(&s, args.pattern, path)?;
            let mut end = etcnet::sim::Ended { steps: 0, divergence: run.divergence.clone(), stopped: false, links: Vec::new() };
            for r in &run.records {
                end.steps += 1;
                if sink(r).is_break() {
                    end.stopped = etcnet::stop::requested();
                    break;
                }
            }
            end
        }
    };
    if let Some(e) = failed {
        return Err(Failure::run(e.context(format!("writing trace {}", args.out.trace.as_ref().map_or(String::new(), |p| p.display().to_string())))));
    }
    if let Some(w) = writer {
        w.finish()?.commit()?;
    }
    if end.stopped {
        return Err(Failure::run(anyhow::anyhow!("interrupted by a signal at step {}; the trace up to there is written", end.steps)));
    }
    if let (Some(dir), Some(records)) = (&args.out.plots, &kept) {
        let title = format!("scenario {}, {}", s.name, args.pattern);
        etcnet::plot::figures(etcnet::plot::Trace::records(records).titled(title), dir)?;
    }
    let mut baseline = Tally::default();
    let tt = simulate_with(&s.time_triggered(), args.pattern, |r| {
        baseline.add(r);
        if etcnet::stop::requested() { Break(()) } else { Continue(()) }
    });
    if tt.stopped {
        return Err(Failure::run(anyhow::anyhow!("interrupted by a signal in the time-triggered baseline at step {}", tt.steps)));
    }
    let figures = tally.figures(end.divergence.as_ref().map(|d| d.to_string()));
    let time_triggered = baseline.figures(tt.divergence.as_ref().map(|d| d.to_string()));
    let summary = Summary {
        scenario: s.name.clone(),
        pattern: args.pattern.to_string(),
        warning: etcnet::summary::tracking_warning(&figures, &time_triggered),
        figures,
        time_triggered,
        links: end.links,
    };
    if let Some(path) = &args.out.summary {
        write_json(path, &summary)?;
    }
    print!("{}", table(&summary));
    match end.divergence {
        Some(d) => Err(Failure::run(anyhow::anyhow!("the event-triggered run {d}"))),
        None => Ok(()),
    }
}

#[derive(Args)]
struct PlotArgs {
    /// A trace written by `etcnet sim --trace`.
    #[arg(value_name = "TRACE.csv")]
    trace: PathBuf,
    /// A second trace: also draw Figures 8 (tracking errors) and 9 (cumulative events) of both.
    #[arg(long, value_name = "B.csv")]
    compare: Option<PathBuf>,
    /// What to call the runs, comma-separated (commas inside parentheses stay), e.g.
    /// "this scheme,stand-in for [44] (critic off, J = 0)". Default: the file names.
    #[arg(long)]
    labels: Option<String>,
    /// Directory for fig2.png, fig2.svg, ... (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

fn plot(args: PlotArgs) -> Result<(), Failure> {
    use etcnet::plot::{Trace, compare, figures, read_trace};
    let name = |p: &std::path::Path| p.file_name().map_or(p.display().to_string(), |s| s.to_string_lossy().into_owned());
    let mut labels: Vec<String> = std::iter::once(&args.trace).chain(&args.compare).map(|p| name(p)).collect();
    if let Some(given) = &args.labels {
        let given: Vec<String> = etcnet::sweep::split_top_level(given).iter().map(|l| l.trim().to_string()).collect();
        if given.len() != labels.len() || given.iter().any(String::is_empty) {
            return Err(Failure::input(anyhow::anyhow!(
                "--labels `{}`: expected {}, one per trace",
                args.labels.as_deref().unwrap_or_default(),
                etcnet::summary::count(labels.len() as u64, "non-empty label")
            )));
        }
        labels = given;
    }
    let a = read_trace(&args.trace).map_err(Failure::input)?;
    let b = args.compare.as_deref().map(read_trace).transpose().map_err(Failure::input)?;
    let mut files = figures(Trace::records(&a).titled(labels[0].clone()), &args.out)?;
    if let Some(b) = &b {
        files.extend(compare(&a, b, [&labels[0], &labels[1]], &args.out)?);
    }
    for f in files {
        println!("{}", f.display());
    }
    Ok(())
}

#[derive(Args)]
struct SweepArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// A scenario key and its values, e.g. trigger.gamma=0,0.5,2.85 or trigger.kmax=2,3,none;
    /// repeat for a cartesian grid.
    #[arg(long = "grid", value_name = "KEY=V1,V2,...", required = true)]
    grid: Vec<etcnet::sweep::Axis>,
    /// Information pattern of every run.
    #[arg(long, default_value = "centralized")]
    pattern: Pattern,
    /// Directory for sweep.csv and pareto.png/.svg (created if missing).
    #[arg(long, value_name = "DIR", default_value = "sweep")]
    out: PathBuf,
    /// Also run this scenario (name or path, as shipped) and mark it on the plot; repeatable.
    #[arg(long, value_name = "SCENARIO")]
    mark: Vec<String>,
}

fn sweep(args: SweepArgs) -> Result<(), Failure> {
    use etcnet::sweep;
    let points = sweep::points(args.scenario.name("paper"), &args.scenario.set, &args.grid).map_err(Failure::input)?;
    for p in &points {
        lockstep_link(&p.scenario)?;
    }
    let marked: Vec<Scenario> = args
        .mark
        .iter()
        .map(|m| Scenario::load(m, &[]))
        .collect::<Result<_, _>>()
        .map_err(|e| Failure::input(e.into()))?;
    let name = points[0].scenario.name.clone();
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let result = sweep::run(&name, args.pattern, &args.grid, points, true);
    let csv = args.out.join("sweep.csv");
    result.write_csv(&csv)?;
    let marks: Vec<etcnet::plot::ParetoPoint> = marked
        .iter()
        .map(|s| {
            let f = Figures::of(&simulate(s, args.pattern));
            let label = format!("{}: {:.1} %, {:.4}", s.name, 100.0 * f.trigger_rate, f.mste);
            etcnet::plot::ParetoPoint { rate: f.trigger_rate, mste: f.mste, front: false, deadlocked: f.deadlocked(), label }
        })
        .collect();
    let plots = result.plot(&args.out, &marks)?;
    print!("{}", result.front_table());
    println!("wrote {}", csv.display());
    for p in plots {
        println!("wrote {}", p.display());
    }
    Ok(())
}
