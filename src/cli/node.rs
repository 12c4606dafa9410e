//! The hidden `etcnet node plant|observer|controller`: one node of a run as its own process,
//! what `etcnet run` starts three of (and how to start them by hand).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use launch::node::{Backend, NodeArgs, Tls, ZenohArgs, check_endpoint};
use proto::{NodeId, Override};

use crate::cli::pace::PaceFlags;

#[derive(Args)]
pub struct NodeCmd {
    /// plant, observer or controller.
    node: NodeId,
    #[command(flatten)]
    flags: NodeFlags,
}

/// The flags every node takes. The launcher passes them all; by hand, only `--run-id` is
/// needed (and the same `--scenario`, `--set` and `--clock` for all three).
#[derive(Args, Clone)]
struct NodeFlags {
    /// A shipped scenario's name or a path to a .toml file.
    #[arg(long, default_value = "paper")]
    scenario: String,
    /// Override a scenario key, e.g. trigger.kmax=3.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<Override>,
    /// The run's id: the three nodes of one run share it, and no other run may.
    #[arg(long)]
    run_id: String,
    #[command(flatten)]
    pace: PaceFlags,
    /// How long to wait for the other nodes to come up, in milliseconds.
    #[arg(long, default_value_t = 30000)]
    connect_timeout_ms: u64,
    /// The transport between the nodes, the same for all three: iceoryx2 (shared memory, one
    /// host) or zenoh (TCP, any hosts; the cargo feature `zenoh`).
    #[arg(long, default_value_t = Backend::Iceoryx2)]
    transport: Backend,
    #[command(flatten)]
    zenoh: ZenohFlags,
    /// Write this node's report (counts) into this directory as <node>.report, and its part of
    /// the trace and its timings as <node>.rows, streamed as the run goes (without it the node
    /// keeps no rows). Made, with its parents, if missing.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Log the steps done and the frames sent every this many steps, at info (0: never).
    #[arg(long, value_name = "N", default_value_t = 1000)]
    progress_every: u64,
    /// A node of a fleet's loop (`etcnet run --loops`): it begins at the fleet's go, and the
    /// observer's event frames wait for the word of the fleet's arbiter (the scenario's
    /// `[medium]`), asked over the run's medium channels (iceoryx2), or over Zenoh on a session
    /// of their own to --medium-connect: each step's grant in lock-step, each frame's slot in
    /// real time (iceoryx2 only).
    #[arg(long)]
    medium: bool,
    /// With --medium over Zenoh: the fleet's arbiter's endpoint, e.g. tcp/10.78.0.254:7447.
    #[arg(long, value_name = "ENDPOINT", value_parser = check_endpoint, requires = "medium")]
    medium_connect: Option<String>,
    /// Begin at the go of a watcher of the run (`etcnet run --live`), iceoryx2 only: the
    /// watcher attaches to every channel first, so that it sees the first frame.
    #[arg(long, conflicts_with = "medium")]
    go: bool,
    /// Record every frame this node sends and receives, and the shell's calls into its state
    /// machine, into DIR/<node>.rec (what `etcnet run --record` merges into MCAP). Made, with
    /// its parents, if missing.
    #[arg(long, value_name = "DIR")]
    record_dir: Option<PathBuf>,
}

/// Where a Zenoh node listens and whom it connects to.
#[derive(Args, Clone)]
struct ZenohFlags {
    /// Zenoh: listen on this endpoint, e.g. tcp/10.0.0.2:7447 (repeatable).
    #[arg(long, value_name = "ENDPOINT", value_parser = check_endpoint)]
    listen: Vec<String>,
    /// Zenoh: connect to a peer's endpoint, e.g. tcp/10.0.0.1:7447 (repeatable); retried until
    /// the peer is there or the connect timeout passes.
    #[arg(long, value_name = "ENDPOINT", value_parser = check_endpoint)]
    connect: Vec<String>,
    /// Zenoh: its own json5 configuration for anything else (etcnet's defaults fill in what it
    /// leaves unset; --listen and --connect replace its endpoints).
    #[arg(long, value_name = "FILE.json5")]
    zenoh_config: Option<PathBuf>,
    /// Zenoh: mutual TLS, with this certificate authority's PEM file (see `etcnet certs`): only
    /// peers holding a certificate it signed are let in; every endpoint is then tls/.
    #[arg(long, value_name = "CA.pem", requires_all = ["tls_cert", "tls_key"])]
    tls_ca: Option<PathBuf>,
    /// Zenoh: this node's certificate (PEM; its address among the names), for --tls-ca.
    #[arg(long, value_name = "CERT.pem", requires_all = ["tls_ca", "tls_key"])]
    tls_cert: Option<PathBuf>,
    /// Zenoh: this node's private key (PEM), for --tls-ca.
    #[arg(long, value_name = "KEY.pem", requires_all = ["tls_ca", "tls_cert"])]
    tls_key: Option<PathBuf>,
}

impl From<NodeFlags> for NodeArgs {
    fn from(f: NodeFlags) -> Self {
        let z = f.zenoh;
        let tls = match (z.tls_ca, z.tls_cert, z.tls_key) {
            (Some(ca), Some(cert), Some(key)) => Some(Tls { ca, cert, key }),
            _ => None,
        };
        NodeArgs {
            scenario: f.scenario,
            set: f.set,
            run_id: f.run_id,
            pace: f.pace.args(),
            connect_timeout_ms: f.connect_timeout_ms,
            transport: f.transport,
            zenoh: ZenohArgs { listen: z.listen, connect: z.connect, zenoh_config: z.zenoh_config, tls },
            out: f.out,
            progress_every: f.progress_every,
            medium: f.medium,
            medium_connect: f.medium_connect,
            go: f.go,
            record_dir: f.record_dir,
        }
    }
}

pub fn main(cmd: NodeCmd) -> ExitCode {
    launch::node::main(cmd.node, cmd.flags.into())
}
