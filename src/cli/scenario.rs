//! `etcnet scenario list` and `etcnet scenario show NAME|PATH [--set KEY=VALUE ...]`: the shipped
//! scenarios, and any scenario as a run would use it.

use clap::{Args, Subcommand};
use proto::scenario::BUILTIN;
use proto::{Override, Scenario};

use crate::cli::common::Failure;

#[derive(Args)]
pub struct ScenarioCmd {
    #[command(subcommand)]
    action: Action,
}

#[derive(Subcommand)]
enum Action {
    /// The shipped scenarios (the files in scenarios/, compiled in): name, order n, description.
    List,
    /// A scenario resolved: its TOML with the overrides applied and every default written out,
    /// which loads back to the same scenario (save it and pass the file to --scenario).
    Show(ShowArgs),
}

#[derive(Args)]
struct ShowArgs {
    /// A shipped scenario's name (see `etcnet scenario list`) or a path to a .toml file.
    #[arg(value_name = "NAME|PATH")]
    scenario: String,
    /// Override a scenario key by its dotted TOML path, e.g. trigger.kmax=3 or trigger.kmax=none.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<Override>,
}

pub fn main(cmd: ScenarioCmd) -> Result<(), Failure> {
    match cmd.action {
        Action::List => {
            print!("{}", list()?);
            Ok(())
        }
        Action::Show(args) => {
            let s = Scenario::load(&args.scenario, &args.set).map_err(|e| Failure::input(e.into()))?;
            print!("{}", show(&s, &args.scenario, &args.set));
            Ok(())
        }
    }
}

/// One line per shipped scenario: name, `n`, description.
fn list() -> Result<String, Failure> {
    let shipped: Vec<Scenario> = BUILTIN
        .iter()
        .map(|(name, _)| Scenario::load(name, &[]))
        .collect::<Result<_, _>>()
        .map_err(|e| Failure::failed(e.into()))?;
    let width = shipped.iter().map(|s| s.name.len()).max().unwrap_or(0).max("scenario".len()) + 2;
    let mut out = format!("{:<width$}{:>3}  description\n", "scenario", "n");
    for s in &shipped {
        out += &format!("{:<width$}{:>3}  {}\n", s.name, s.n, s.description);
    }
    Ok(out)
}

/// The resolved TOML of `s`, loaded from `origin` with `set`, under a comment saying so and
/// naming the options that are off.
fn show(s: &Scenario, origin: &str, set: &[Override]) -> String {
    let sets: String = set.iter().map(|o| format!(" --set {o}")).collect();
    let mut out =
        format!("# etcnet scenario show {origin}{sets}: every key at its value, defaults written out\n");
    let absent = s.absent_options();
    if !absent.is_empty() {
        out += &format!("# off (absent, no value to write): {}\n", absent.join(", "));
    }
    out + &s.to_toml_resolved()
}
