//! `observer-node`: the sensor side as its own process (see `observer_node::shell`).

use clap::Parser;
use transport::node::NodeArgs;

#[derive(Parser)]
#[command(name = "observer-node", version, about = "etcnet observer node: NN state observer and event trigger")]
struct Cli {
    #[command(flatten)]
    args: NodeArgs,
}

fn main() -> std::process::ExitCode {
    observer_node::shell::main(Cli::parse().args)
}
