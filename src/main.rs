//! The `etcnet` command line.

mod bench;
mod bench_zenoh;
mod cli;
mod cli_certs;
mod cli_fleet;
mod cli_record;
mod cli_link;
mod cli_run;
mod cli_scenario;
mod cli_topic;

fn main() -> std::process::ExitCode {
    cli::main()
}
