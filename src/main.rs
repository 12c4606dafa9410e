//! The `etcnet` command line.

mod bench;
mod cli;
mod cli_link;
mod cli_run;
mod cli_scenario;

fn main() -> std::process::ExitCode {
    cli::main()
}
