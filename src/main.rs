//! The `etcnet` command line.

mod bench;
mod cli;
mod cli_run;

fn main() -> std::process::ExitCode {
    cli::main()
}
