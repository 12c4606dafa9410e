//! What the subcommands share: the scenario and output arguments, the error with its exit code
//! (0 on success, 1 when a run fails, 2 on bad input), JSON output, the lock-step link check.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use proto::{Override, Scenario};

/// Which scenario, with which overrides.
#[derive(Args, Clone)]
pub struct ScenarioArgs {
    /// A shipped scenario's name (the files in scenarios/: paper, paper_kmax, paper_watch,
    /// third_order, chain6, chain10) or a path to a .toml file [default: paper; for `run`: paper_kmax].
    #[arg(long)]
    pub(crate) scenario: Option<String>,
    /// Override a scenario key by its dotted TOML path, e.g. trigger.kmax=3 or trigger.kmax=none.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub(crate) set: Vec<Override>,
}

impl ScenarioArgs {
    /// The scenario's name or path, `default` if none was given.
    pub(crate) fn name<'a>(&'a self, default: &'a str) -> &'a str {
        self.scenario.as_deref().unwrap_or(default)
    }

    pub(crate) fn load(&self, default: &str) -> Result<Scenario, Failure> {
        Scenario::load(self.name(default), &self.set).map_err(|e| Failure::input(e.into()))
    }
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

impl OutputArgs {
    /// Makes the --plots directory now, so that a path in the way fails before the run.
    pub(crate) fn make_dirs(&self) -> Result<(), Failure> {
        self.plots.as_deref().map_or(Ok(()), output_dir)
    }
}

/// Makes an output directory and its parents if missing; a path in the way is bad input.
pub(crate) fn output_dir(dir: &std::path::Path) -> Result<(), Failure> {
    sim::files::output_dir(dir).map_err(|e| Failure::input(anyhow::anyhow!(e)))
}

/// An error with the exit code it deserves.
pub(crate) struct Failure {
    pub(crate) code: u8,
    pub(crate) error: anyhow::Error,
}

impl Failure {
    pub(crate) fn input(error: anyhow::Error) -> Self {
        Self { code: 2, error }
    }
    pub(crate) fn failed(error: anyhow::Error) -> Self {
        Self { code: 1, error }
    }
}

impl From<anyhow::Error> for Failure {
    fn from(error: anyhow::Error) -> Self {
        Self::failed(error)
    }
}

/// A command stopped by SIGINT or SIGTERM (`launch::stop`) before it wrote anything: its files
/// are written whole at the end, so none is.
pub(crate) fn interrupted(when: String) -> Failure {
    Failure::failed(anyhow::anyhow!("interrupted by a signal {when}; nothing written"))
}

/// Writes `value` as pretty JSON to `path`, whole or not at all.
pub(crate) fn write_json(path: &std::path::Path, value: &impl serde::Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    sim::files::write_atomic(path, |w| Ok(w.write_all((text + "\n").as_bytes())?))
}

/// The link model's settings that only real time takes are refused in lock-step (`sim`, `sweep`,
/// and `run --clock lockstep`), naming the key.
pub(crate) fn link_for(s: &Scenario, clock: proto::Clock) -> Result<(), Failure> {
    s.link.check_clock(clock).map_err(|(key, reason)| {
        Failure::input(anyhow::anyhow!("scenario `{}`: key `{key}`: {reason}", s.name))
    })
}

pub(crate) fn lockstep_link(s: &Scenario) -> Result<(), Failure> {
    link_for(s, proto::Clock::Lockstep)
}

/// A progress bar on stderr, drawn only if stderr is a terminal.
pub(crate) fn bar(len: u64, what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len);
    let template = format!("{what} {{bar:40}} {{pos}}/{{len}}, {{elapsed}} elapsed, eta {{eta}}");
    bar.set_style(indicatif::ProgressStyle::with_template(&template).expect("a valid template"));
    bar
}
