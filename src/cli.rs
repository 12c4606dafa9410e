//! Argument parsing and the subcommands' top level: exit code 0 on success, 1 when a run fails
//! (diverges, a node fails), 2 on bad input (arguments, scenario files).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use etcnet::sim::simulate;
use etcnet::summary::{Figures, Summary, table};
use etcnet::trace;
use proto::{Override, Pattern, Scenario};

#[derive(Parser)]
#[command(name = "etcnet", version, about = "Event-triggered output-feedback optimal tracking control (Wang & Wang, IJNDI 2024)")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the scheme in one process and compare it with its time-triggered baseline.
    Sim(SimArgs),
}

/// Which scenario, with which overrides.
#[derive(Args, Clone)]
pub struct ScenarioArgs {
    /// A shipped scenario's name (paper, third_order) or a path to a .toml file.
    #[arg(long, default_value = "paper")]
    scenario: String,
    /// Override a scenario key by its dotted TOML path, e.g. trigger.kmax=3 or trigger.kmax=none.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<Override>,
}

impl ScenarioArgs {
    fn load(&self) -> Result<Scenario, Failure> {
        Scenario::load(&self.scenario, &self.set).map_err(|e| Failure::input(e.into()))
    }
}

#[derive(Args)]
struct SimArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Information pattern: centralized (the paper's idealisation) or networked.
    #[arg(long, default_value = "centralized")]
    pattern: Pattern,
    /// Write the event-triggered run's per-step trace here (CSV).
    #[arg(long, value_name = "FILE.csv")]
    trace: Option<PathBuf>,
    /// Write the summary here (JSON).
    #[arg(long, value_name = "FILE.json")]
    summary: Option<PathBuf>,
}

/// An error with the exit code it deserves.
struct Failure {
    code: u8,
    error: anyhow::Error,
}

impl Failure {
    fn input(error: anyhow::Error) -> Self {
        Self { code: 2, error }
    }
    fn run(error: anyhow::Error) -> Self {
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
        Command::Sim(args) => sim(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            eprintln!("error: {:#}", f.error);
            ExitCode::from(f.code)
        }
    }
}

fn write_json(path: &std::path::Path, value: &impl serde::Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text + "\n").with_context(|| format!("cannot write {}", path.display()))
}

fn sim(args: SimArgs) -> Result<(), Failure> {
    let s = args.scenario.load()?;
    let run = simulate(&s, args.pattern);
    let baseline = simulate(&s.time_triggered(), args.pattern);
    if let Some(path) = &args.trace {
        trace::write_file(path, s.n, &run.records)?;
    }
    let summary = Summary {
        scenario: s.name.clone(),
        pattern: args.pattern.to_string(),
        figures: Figures::of(&run),
        time_triggered: Figures::of(&baseline),
    };
    if let Some(path) = &args.summary {
        write_json(path, &summary)?;
    }
    print!("{}", table(&summary));
    match run.divergence {
        Some(d) => Err(Failure::run(anyhow::anyhow!("the event-triggered run {d}"))),
        None => Ok(()),
    }
}
