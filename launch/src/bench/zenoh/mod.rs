//! `etcnet bench`, Zenoh's part: where its time goes, side by side with iceoryx2.
//!
//! 1. One-way latency (half the round trip) between two processes, the ping on the plant's host
//!    and the pong on the observer's: raw Zenoh (a publisher and a FIFO subscriber each way, the
//!    settings of the etcnet backend: peer mode, TCP, express, blocking congestion control) and,
//!    beneath it, plain TCP (`TCP_NODELAY`, the frame and nothing else) — across two network
//!    namespaces (veth pairs and a bridge) and on loopback.
//! 2. The three-process lock-step loop over Zenoh (a real `etcnet run`) across namespaces and on
//!    loopback, with the ratio of its step to three of its own one-way hops (output, tick,
//!    control), beside the same over iceoryx2.
//!
//! Each ping and pong is its own process (`etcnet bench --zenoh-peer zenoh-ping|zenoh-pong|tcp-ping|
//! tcp-pong`, hidden), started in its namespace by `ip netns exec`; the ping prints its rows as
//! JSON on stdout.

use std::path::Path;

use anyhow::Result;
use serde::{Deserialize, Serialize};

use crate::bench::{HOPS, report::PingPong};

#[cfg(feature = "zenoh")]
pub(crate) mod measure;

/// One frame size's round trips as the ping process saw them.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PingRow {
    #[serde(flatten)]
    pub ping_pong: PingPong,
    /// Context switches of all the ping process's threads per round trip (voluntary and not,
    /// from `/proc/self/task/*/status`): how many times a thread went to sleep or was preempted.
    pub switches_per_round: f64,
    /// The ping process's threads.
    pub threads: usize,
}

/// One-way latency of one frame size over one stack between two hosts.
#[derive(Debug, Clone, Serialize)]
pub struct Hop {
    /// `zenoh` or `tcp`.
    pub stack: String,
    /// `netns` (two namespaces, veth and bridge) or `loopback`.
    pub hosts: String,
    #[serde(flatten)]
    pub row: PingRow,
}

/// What the ping's host sent on its interface per round trip of a ping-pong (its frame going
/// out, with every header and acknowledgement), over all its rounds, warm-up, start and end
/// included.
#[derive(Debug, Clone, Serialize)]
pub struct WireRound {
    /// `zenoh` or `tcp`.
    pub stack: String,
    /// The mean codec frame over the rounds, in bytes.
    pub frame_bytes: f64,
    pub bytes_per_round: f64,
    pub packets_per_round: f64,
}

/// The three-process lock-step loop over one transport.
#[derive(Debug, Clone, Serialize)]
pub struct Step {
    /// `zenoh` or `iceoryx2`.
    pub transport: String,
    /// `netns`, `loopback` or `one host` (iceoryx2).
    pub hosts: String,
    pub steps: u64,
    pub events: u64,
    /// The plant's loop per step, in microseconds.
    pub step_us: f64,
    /// The sum of the median one-way latencies of the output, tick and control frames over the
    /// same transport and hosts, in microseconds.
    pub hops_us: f64,
    /// `step_us / hops_us`.
    pub ratio: f64,
    pub round_us_p50: f64,
    pub round_us_p99: f64,
}

/// Everything the Zenoh part measured.
#[derive(Debug, Clone, Serialize)]
pub struct ZenohBench {
    pub hops: Vec<Hop>,
    /// What a round trip put on the wire, across namespaces.
    pub wire: Vec<WireRound>,
    pub lockstep: Vec<Step>,
    /// Why there are no namespace rows, if there are none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub no_netns: Option<String>,
}

/// The hidden peer processes of this part (`etcnet bench --zenoh-peer <name>`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Peer {
    ZenohPing,
    ZenohPong,
    TcpPing,
    TcpPong,
}

impl Peer {
    pub const ALL: [Peer; 4] = [Peer::ZenohPing, Peer::ZenohPong, Peer::TcpPing, Peer::TcpPong];

    /// The name on the command line (`--zenoh-peer <name>`).
    pub fn as_str(self) -> &'static str {
        match self {
            Peer::ZenohPing => "zenoh-ping",
            Peer::ZenohPong => "zenoh-pong",
            Peer::TcpPing => "tcp-ping",
            Peer::TcpPong => "tcp-pong",
        }
    }
}

/// What a Zenoh or TCP peer process is told.
#[derive(Debug, Clone, Copy)]
pub struct PeerOptions<'a> {
    /// The measurement's run id (its key expressions).
    pub id: &'a str,
    /// The endpoint to listen on (`--listen`).
    pub listen: Option<&'a str>,
    /// The endpoint to connect to (`--connect`).
    pub connect: Option<&'a str>,
    pub rounds: usize,
    /// Zenoh's own configuration, the base of the session's.
    pub config: Option<&'a Path>,
}

/// Runs the hidden peer `peer`; a ping prints its rows on stdout as JSON. Without the cargo
/// feature `zenoh`, fails with [`crate::NO_ZENOH`].
#[cfg(feature = "zenoh")]
pub fn peer(peer: Peer, a: &PeerOptions) -> Result<()> {
    measure::peer(peer, a)
}

/// Runs the hidden peer `peer`; a ping prints its rows on stdout as JSON. Without the cargo
/// feature `zenoh`, fails with [`crate::NO_ZENOH`].
#[cfg(not(feature = "zenoh"))]
pub fn peer(_: Peer, _: &PeerOptions) -> Result<()> {
    anyhow::bail!(crate::NO_ZENOH)
}

/// The printed table.
pub fn table(z: &ZenohBench) -> String {
    let mut out = String::new();
    if let Some(why) = &z.no_netns {
        out += &format!("\n(no namespace rows: {why})\n");
    }
    if let Some(h) = z.hops.first() {
        out += &format!(
            "\nraw Zenoh and plain TCP ping-pong, plant's host to observer's, one-way = RTT/2, {} rounds per row (us)\n",
            h.row.ping_pong.rounds
        );
    }
    out += &format!(
        "{:<7}{:<10}{:<16}{:>6}{:>9}{:>9}{:>9}{:>16}{:>9}\n",
        "stack", "hosts", "frame", "bytes", "p50", "p99", "mean", "switches/round", "threads"
    );
    for h in &z.hops {
        let p = &h.row.ping_pong;
        out += &format!(
            "{:<7}{:<10}{:<16}{:>6}{:>9.2}{:>9.2}{:>9.2}{:>16.2}{:>9}\n",
            h.stack,
            h.hosts,
            p.frame,
            p.bytes,
            p.one_way_us_p50,
            p.one_way_us_p99,
            p.one_way_us_mean,
            h.row.switches_per_round,
            h.row.threads
        );
    }
    if !z.hops.is_empty() {
        out += "switches/round: context switches of all the ping process's threads per round trip\n";
    }
    for w in &z.wire {
        out += &format!(
            "{} across namespaces, per round trip the ping's host sent {:.1} bytes in {:.2} packets for a {:.2}-byte frame (all headers and ACKs)\n",
            w.stack, w.bytes_per_round, w.packets_per_round, w.frame_bytes
        );
    }
    if let Some(l) = z.lockstep.first() {
        out += &format!("\nthree-process lock-step loop, {} steps, per step (us), blocking waits\n", l.steps);
    }
    out += &format!(
        "{:<10}{:<10}{:>7}{:>9}{:>11}{:>9}{:>12}{:>12}\n",
        "transport", "hosts", "events", "step", "3 x 1-way", "ratio", "round p50", "round p99"
    );
    for l in &z.lockstep {
        out += &format!(
            "{:<10}{:<10}{:>7}{:>9.2}{:>11.2}{:>8.2}x{:>12.2}{:>12.2}\n",
            l.transport, l.hosts, l.events, l.step_us, l.hops_us, l.ratio, l.round_us_p50, l.round_us_p99
        );
    }
    out + &format!(
        "3 x 1-way: the median one-way latencies of the output, tick and control frames over the same transport and hosts; ratio = step / ({HOPS} x 1-way)\n"
    )
}
