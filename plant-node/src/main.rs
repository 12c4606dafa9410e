//! `plant-node`: the plant as its own process (see `plant_node::shell`).

use clap::Parser;
use transport::node::NodeArgs;

#[derive(Parser)]
#[command(name = "plant-node", version, about = "etcnet plant node")]
struct Cli {
    #[command(flatten)]
    args: NodeArgs,
}

fn main() -> std::process::ExitCode {
    plant_node::shell::main(Cli::parse().args)
}
