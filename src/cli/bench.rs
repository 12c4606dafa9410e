//! `etcnet bench`: the transport against its physical limit ([`launch::bench`] measures; this
//! module parses the flags, runs the hidden peer processes it starts, and writes the table and
//! the JSON).

use std::path::PathBuf;

use clap::{Args, ValueEnum};
use launch::bench::{self, BenchOptions};
use transport::Wait;

use crate::cli::common::{Failure, write_json};

#[derive(Args)]
pub struct BenchArgs {
    /// Steps of each three-process run (lock-step and real-time); at least 3000 for the record.
    #[arg(long, default_value_t = 3000)]
    steps: u64,
    /// Ping-pong round trips per frame size and wait mode (after 10 % more for warm-up).
    #[arg(long, default_value_t = 20000)]
    rounds: usize,
    /// Measure each row this many times, interleaved, and keep the best (the least disturbed).
    #[arg(long, default_value_t = 3)]
    repeat: usize,
    /// The scenario of the three-process runs (`paper`: events are rare, so a step is the 3 hops).
    #[arg(long, default_value = "paper")]
    scenario: String,
    /// Skip the real-time runs (3000 steps at 10 ms take 30 s, and as long again for the
    /// sleep-only baseline).
    #[arg(long)]
    no_realtime: bool,
    /// Skip the Zenoh rows (ping-pong and lock-step across namespaces and on loopback).
    #[arg(long)]
    no_zenoh: bool,
    /// Zenoh's own json5 configuration for the raw Zenoh ping-pong (to compare its settings; the
    /// lock-step runs keep etcnet's).
    #[arg(long, value_name = "FILE.json5")]
    zenoh_config: Option<PathBuf>,
    /// Also write the table as JSON here.
    #[arg(long, value_name = "F.json")]
    json: Option<PathBuf>,
    /// Subscribers of the raw ring's control frame: 2 as in the real system (plant and
    /// observer); 1 (plant only) shows what the second costs.
    #[arg(long, default_value_t = 2, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=2))]
    ring_fanout: usize,
    /// Internal: be this peer of a raw measurement (`pong`: echo every frame until `stop`;
    /// `observer`, `controller`: the raw three-process ring).
    #[arg(long, hide = true, value_enum, requires = "run_id")]
    peer: Option<Peer>,
    /// Internal: be this peer of a Zenoh or TCP measurement.
    #[arg(long, hide = true, value_enum, requires = "run_id")]
    zenoh_peer: Option<ZenohPeer>,
    /// Internal: the peer's run id.
    #[arg(long, hide = true)]
    run_id: Option<String>,
    /// Internal: the Zenoh or TCP peer's endpoint to listen on.
    #[arg(long, hide = true)]
    listen: Option<String>,
    /// Internal: the Zenoh or TCP peer's endpoint to connect to.
    #[arg(long, hide = true)]
    connect: Option<String>,
    /// Internal: the peer's wait mode.
    #[arg(long, hide = true, default_value_t = Wait::Blocking)]
    wait: Wait,
}

/// `--peer`: [`bench::Peer`]'s values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Peer {
    Pong,
    Observer,
    Controller,
}

impl From<Peer> for bench::Peer {
    fn from(p: Peer) -> Self {
        match p {
            Peer::Pong => bench::Peer::Pong,
            Peer::Observer => bench::Peer::Observer,
            Peer::Controller => bench::Peer::Controller,
        }
    }
}

/// `--zenoh-peer`: [`bench::zenoh::Peer`]'s values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum ZenohPeer {
    ZenohPing,
    ZenohPong,
    TcpPing,
    TcpPong,
}

impl From<ZenohPeer> for bench::zenoh::Peer {
    fn from(p: ZenohPeer) -> Self {
        match p {
            ZenohPeer::ZenohPing => bench::zenoh::Peer::ZenohPing,
            ZenohPeer::ZenohPong => bench::zenoh::Peer::ZenohPong,
            ZenohPeer::TcpPing => bench::zenoh::Peer::TcpPing,
            ZenohPeer::TcpPong => bench::zenoh::Peer::TcpPong,
        }
    }
}

impl BenchArgs {
    fn options(&self) -> BenchOptions {
        BenchOptions {
            steps: self.steps,
            rounds: self.rounds,
            repeat: self.repeat,
            scenario: self.scenario.clone(),
            no_realtime: self.no_realtime,
            no_zenoh: self.no_zenoh,
            zenoh_config: self.zenoh_config.clone(),
            ring_fanout: self.ring_fanout,
        }
    }
}

pub fn main(args: BenchArgs) -> Result<(), Failure> {
    if let Some(peer) = args.zenoh_peer {
        let a = bench::zenoh::PeerOptions {
            id: args.run_id.as_deref().expect("clap requires --run-id with --zenoh-peer"),
            listen: args.listen.as_deref(),
            connect: args.connect.as_deref(),
            rounds: args.rounds,
            config: args.zenoh_config.as_deref(),
        };
        return bench::zenoh::peer(peer.into(), &a).map_err(Failure::failed);
    }
    if let Some(peer) = args.peer {
        let id = args.run_id.as_deref().expect("clap requires --run-id with --peer");
        return bench::peer(peer.into(), id, args.wait, args.ring_fanout).map_err(Failure::failed);
    }
    launch::log::init("warn");
    let report = bench::measure(&args.options()).map_err(Failure::failed)?;
    if let Some(path) = &args.json {
        write_json(path, &report)?;
    }
    print!("{}", bench::table(&report));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The library starts its peers as `bench --peer <as_str>` and `bench --zenoh-peer
    /// <as_str>`: each name parses, on this command line, to the same peer, and every value of
    /// the flags is one of the library's.
    #[test]
    fn the_peer_names_are_the_flags_values() {
        for p in bench::Peer::ALL {
            assert_eq!(bench::Peer::from(Peer::from_str(p.as_str(), false).unwrap()), p);
        }
        assert_eq!(Peer::value_variants().len(), bench::Peer::ALL.len());
        for p in bench::zenoh::Peer::ALL {
            assert_eq!(bench::zenoh::Peer::from(ZenohPeer::from_str(p.as_str(), false).unwrap()), p);
        }
        assert_eq!(ZenohPeer::value_variants().len(), bench::zenoh::Peer::ALL.len());
    }
}
