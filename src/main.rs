//! The `etcnet` command line.

mod bench;
mod bench_zenoh;
mod cli;
mod cli_run;
mod cli_scenario;

fn main() -> std::process::ExitCode {
    cli::main()
}
