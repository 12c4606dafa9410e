//! The command line: one module per subcommand, [`common`] for what they share; this module
//! only parses and dispatches. Exit code 0 on success, 1 when a run fails (diverges, a node
//! fails), 2 on bad input (arguments, scenario files).

use std::process::ExitCode;

use clap::{Parser, Subcommand};

pub mod arbiter;
pub mod bench;
pub mod certs;
pub mod common;
pub mod fleet;
pub mod link_sweep;
pub mod node;
pub mod pace;
pub mod plot;
pub mod record;
pub mod run;
pub mod scenario;
pub mod sim;
pub mod sweep;
pub mod topic;
pub mod view;

#[derive(Parser)]
#[command(
    name = "etcnet",
    version,
    about = "Event-triggered output-feedback optimal tracking control (Wang & Wang, IJNDI 2024)"
)]
struct Cli {
    /// Without a subcommand: `run` on its defaults.
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Run the scheme as three processes (plant, observer, controller) over iceoryx2 or Zenoh.
    Run(run::RunArgs),
    /// Run the scheme in one process and compare it with its time-triggered baseline.
    Sim(sim::SimArgs),
    /// Draw the paper's Figures 2-7 of a trace (and 8-9 against a second trace) as PNG and SVG.
    Plot(plot::PlotArgs),
    /// Run the in-process sim over a grid of scenario values; mark the trigger-rate/MSTE Pareto front.
    Sweep(sweep::SweepArgs),
    /// The networked loop's MSTE and event-link frames against one link setting (loss, delay),
    /// for several schemes, over several seeds (docs/NETWORK.md).
    LinkSweep(link_sweep::LinkSweepArgs),
    /// Many loops (each its own plant, observer, controller) whose event links share one medium
    /// of limited capacity (medium.*, docs/FLEET.md), in one process, lock-step.
    Fleet(fleet::FleetArgs),
    /// Loops carried against the medium's capacity, per scheme and protocol (docs/FLEET.md).
    FleetSweep(fleet::FleetSweepArgs),
    /// List the shipped scenarios, or show one resolved (every default written out).
    Scenario(scenario::ScenarioCmd),
    /// Measure the transport against its limit: raw ping-pong, the lock-step loop, real-time jitter.
    Bench(bench::BenchArgs),
    /// One node of a run as its own process: what `run` starts, and how to start the three by
    /// hand (same --run-id, --scenario, --set and --clock for all three).
    Node(node::NodeCmd),
    /// Feed one node's recorded inputs to its state machine and check its outputs bit for bit.
    Replay(record::ReplayArgs),
    /// What a recording holds: channels, counts, bytes, rates, steps, latencies, the scenario.
    Inspect(record::InspectArgs),
    /// One channel of a live run, attached read-only: its frames decoded (echo) or their rate (hz).
    Topic(topic::TopicCmd),
    /// The table of `run` from the .report files of nodes started by hand with --out DIR.
    Report(record::ReportArgs),
    /// Merge the logs of nodes started by hand with --record-dir DIR into one MCAP file.
    Merge(record::MergeArgs),
    /// Make a certificate authority and each node's certificate, for mutual TLS over Zenoh.
    Certs(certs::CertsArgs),
    /// A recording on a page of its own (play, pause, seek), or a run started elsewhere, attached
    /// read-only and served live (Foxglove WebSocket protocol and the page; docs/LIVE.md).
    View(view::ViewArgs),
    /// The medium's arbiter of a fleet whose nodes are started by hand (`etcnet node --medium
    /// --medium-connect`), over Zenoh, lock-step (docs/FLEET.md).
    Arbiter(arbiter::ArbiterArgs),
}

pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        None => run::run(run::RunArgs::parse_from(["etcnet run"])),
        Some(Command::Run(args)) => run::run(args),
        Some(Command::Node(cmd)) => return node::main(cmd),
        Some(Command::Sim(args)) => sim::main(args),
        Some(Command::Plot(args)) => plot::main(args),
        Some(Command::Sweep(args)) => sweep::main(args),
        Some(Command::Bench(args)) => bench::main(args),
        Some(Command::Scenario(cmd)) => scenario::main(cmd),
        Some(Command::Replay(args)) => record::replay(args),
        Some(Command::Inspect(args)) => record::inspect(args),
        Some(Command::Topic(cmd)) => topic::main(cmd),
        Some(Command::Report(args)) => record::report(args),
        Some(Command::Merge(args)) => record::merge(args),
        Some(Command::LinkSweep(args)) => link_sweep::main(args),
        Some(Command::Certs(args)) => certs::main(args),
        Some(Command::View(args)) => view::main(args),
        Some(Command::Fleet(args)) => fleet::fleet(args),
        Some(Command::FleetSweep(args)) => fleet::fleet_sweep(args),
        Some(Command::Arbiter(args)) => arbiter::main(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            eprintln!("error: {:#}", f.error);
            ExitCode::from(f.code)
        }
    }
}
