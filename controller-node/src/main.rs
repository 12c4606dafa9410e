//! `controller-node`: the controller as its own process (see `controller_node::shell`).

use clap::Parser;
use transport::node::NodeArgs;

#[derive(Parser)]
#[command(name = "controller-node", version, about = "etcnet controller node: critic and action NNs")]
struct Cli {
    #[command(flatten)]
    args: NodeArgs,
}

fn main() -> std::process::ExitCode {
    controller_node::shell::main(Cli::parse().args)
}
