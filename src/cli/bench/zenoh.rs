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

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use launch::launcher::fresh_run_id;
use launch::netns::Hosts;
use launch::network::{Network, Placement};
use proto::{Channel, NodeId, Scenario};
use serde::{Deserialize, Serialize};
use transport::zenoh::{EndPoint, Options};
use zenoh::Wait;

use crate::cli::bench::{HOPS, LockstepRun, PingPong, frames, lockstep_run, ratio, summarise};

/// How long a peer waits for its other side to come up, or for the next frame.
const PATIENCE: Duration = Duration::from_secs(10);
/// What a ping sends to end its pong (shorter than any codec frame).
const STOP: &[u8] = b"stop";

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

/// This process's threads and the context switches they have made so far.
fn switches() -> (usize, u64) {
    let tasks: Vec<u64> = std::fs::read_dir("/proc/self/task")
        .into_iter()
        .flatten()
        .flatten()
        .map(|t| {
            let status = std::fs::read_to_string(t.path().join("status")).unwrap_or_default();
            status
                .lines()
                .filter(|l| l.starts_with("voluntary_ctxt_switches") || l.starts_with("nonvoluntary_ctxt_switches"))
                .filter_map(|l| l.split_whitespace().nth(1).and_then(|n| n.parse::<u64>().ok()))
                .sum()
        })
        .collect();
    (tasks.len(), tasks.iter().sum())
}

/// Times `rounds` round trips (after a tenth more for warm-up) of each real frame by `round`.
fn ping_rows(rounds: usize, mut round: impl FnMut(&str, &[u8]) -> Result<()>) -> Result<Vec<PingRow>> {
    let mut out = Vec::new();
    for (name, frame) in frames(2) {
        let mut one_way = Vec::with_capacity(rounds);
        let mut before = switches();
        for i in 0..rounds + rounds / 10 {
            if i == rounds / 10 {
                before = switches();
            }
            let start = Instant::now();
            round(&name, &frame)?;
            let rtt = start.elapsed();
            if i >= rounds / 10 {
                one_way.push(rtt.as_nanos() as u64 / 2);
            }
        }
        let (threads, after) = switches();
        out.push(PingRow {
            ping_pong: summarise(name, frame.len(), transport::Wait::Blocking, one_way),
            switches_per_round: (after - before.1) as f64 / rounds as f64,
            threads,
        });
    }
    Ok(out)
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

/// The hidden peer processes of this part.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Peer {
    ZenohPing,
    ZenohPong,
    TcpPing,
    TcpPong,
}

fn key(id: &str, what: &str) -> String {
    format!("etcnet/{id}/bench/{what}")
}

/// What a Zenoh or TCP peer process is told.
pub struct PeerArgs<'a> {
    pub id: &'a str,
    pub listen: Option<&'a str>,
    pub connect: Option<&'a str>,
    pub rounds: usize,
    /// Zenoh's own configuration, the base of the session's.
    pub config: Option<&'a Path>,
}

fn session(listen: &str, connect: Option<&str>, config: Option<&Path>) -> Result<zenoh::Session> {
    let endpoint = |s: &str| transport::zenoh::endpoint(s).map_err(|e| anyhow!(e));
    let options = Options {
        listen: vec![endpoint(listen)?],
        connect: connect.map(endpoint).transpose()?.into_iter().collect::<Vec<EndPoint>>(),
        config: config.map(Path::to_path_buf),
        tls: None,
    };
    let config = transport::zenoh::config(&options, PATIENCE)?;
    zenoh::open(config).wait().map_err(|e| anyhow!("opening a Zenoh session: {e}"))
}

/// Waits until `publisher` has a subscriber.
fn matched(publisher: &zenoh::pubsub::Publisher<'_>) -> Result<()> {
    let listener = publisher.matching_listener().wait().map_err(|e| anyhow!("{e}"))?;
    let until = Instant::now() + PATIENCE;
    while !publisher.matching_status().wait().map_err(|e| anyhow!("{e}"))?.matching() {
        let left = until.saturating_duration_since(Instant::now());
        if left.is_zero() {
            bail!("no subscriber of {} within {PATIENCE:?}", publisher.key_expr());
        }
        listener.recv_timeout(left).map_err(|e| anyhow!("{e}"))?;
    }
    Ok(())
}

/// A sending and a receiving key of `session`, the backend's way.
fn ends<'a>(
    session: &'a zenoh::Session,
    id: &str,
    send: &str,
    recv: &str,
) -> Result<(zenoh::pubsub::Publisher<'a>, zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>)> {
    let sub = session.declare_subscriber(key(id, recv)).wait().map_err(|e| anyhow!("{e}"))?;
    let publisher = session
        .declare_publisher(key(id, send))
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| anyhow!("{e}"))?;
    Ok((publisher, sub))
}

fn zenoh_ping(a: &PeerArgs, listen: &str) -> Result<Vec<PingRow>> {
    let session = session(listen, a.connect, a.config)?;
    let (tx, rx) = ends(&session, a.id, "ping", "pong")?;
    matched(&tx)?;
    let out = ping_rows(a.rounds, |name, frame| {
        tx.put(frame).wait().map_err(|e| anyhow!("{e}"))?;
        let back = rx.recv_timeout(PATIENCE).map_err(|e| anyhow!("{e}"))?.ok_or_else(|| anyhow!("the pong went silent"))?;
        if back.payload().to_bytes() != frame {
            bail!("the pong echoed something else for {name}");
        }
        Ok(())
    })?;
    tx.put(STOP).wait().map_err(|e| anyhow!("{e}"))?;
    Ok(out)
}

fn zenoh_pong(a: &PeerArgs, listen: &str) -> Result<()> {
    let session = session(listen, a.connect, a.config)?;
    let (tx, rx) = ends(&session, a.id, "pong", "ping")?;
    let mut first = true;
    loop {
        let frame = rx.recv_timeout(PATIENCE).map_err(|e| anyhow!("{e}"))?.ok_or_else(|| anyhow!("no ping for {PATIENCE:?}"))?;
        let frame = frame.payload().to_bytes();
        if *frame == *STOP {
            return Ok(());
        }
        if first {
            matched(&tx)?;
            first = false;
        }
        tx.put(&*frame).wait().map_err(|e| anyhow!("{e}"))?;
    }
}

/// The socket address of a `tcp/<ip>:<port>` endpoint.
fn socket(endpoint: &str) -> Result<SocketAddr> {
    endpoint.strip_prefix("tcp/").and_then(|a| a.parse().ok()).ok_or_else(|| anyhow!("not tcp/<ip>:<port>: {endpoint}"))
}

/// Reads one codec frame (its header says its length), or `None` at the end of the stream.
fn read_frame(s: &mut TcpStream, buf: &mut Vec<u8>) -> Result<bool> {
    buf.resize(8, 0);
    match s.read_exact(&mut buf[..8]) {
        Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(false),
        other => other?,
    }
    let len = u32::from_le_bytes(buf[4..8].try_into().expect("4 bytes")) as usize;
    buf.resize(8 + len, 0);
    s.read_exact(&mut buf[8..])?;
    Ok(true)
}

fn tcp_ping(pong_at: &str, rounds: usize) -> Result<Vec<PingRow>> {
    let addr = socket(pong_at)?;
    let until = Instant::now() + PATIENCE;
    // The pong may not listen yet: retried until it does, within the patience.
    let mut s = loop {
        match TcpStream::connect(addr) {
            Ok(s) => break s,
            Err(e) if Instant::now() >= until => return Err(e).context(format!("no TCP pong at {addr}")),
            Err(_) => std::thread::sleep(Duration::from_millis(5)),
        }
    };
    s.set_nodelay(true)?;
    let mut back = Vec::new();
    ping_rows(rounds, |name, frame| {
        s.write_all(frame)?;
        if !read_frame(&mut s, &mut back)? {
            bail!("the TCP pong hung up");
        }
        if back != frame {
            bail!("the TCP pong echoed something else for {name}");
        }
        Ok(())
    })
}

fn tcp_pong(listen: &str) -> Result<()> {
    let listener = TcpListener::bind(socket(listen)?)?;
    let (mut s, _) = listener.accept()?;
    s.set_nodelay(true)?;
    s.set_read_timeout(Some(PATIENCE))?;
    let mut frame = Vec::new();
    while read_frame(&mut s, &mut frame)? {
        s.write_all(&frame)?;
    }
    Ok(())
}

/// Runs the hidden peer `peer`; a ping prints its rows on stdout.
pub fn peer(peer: Peer, a: &PeerArgs) -> Result<()> {
    let listen = a.listen.ok_or_else(|| anyhow!("--listen is needed"))?;
    let rows = match peer {
        Peer::ZenohPing => zenoh_ping(a, listen)?,
        Peer::TcpPing => tcp_ping(a.connect.ok_or_else(|| anyhow!("--connect is needed"))?, a.rounds)?,
        Peer::ZenohPong => return zenoh_pong(a, listen),
        Peer::TcpPong => return tcp_pong(listen),
    };
    println!("{}", serde_json::to_string(&rows)?);
    Ok(())
}

/// A ping on the plant's host and a pong on the observer's, over `stack`; the ping's rows.
fn ping_pong(place: &Placement, stack: Peer, rounds: usize, config: Option<&Path>) -> Result<Vec<PingRow>> {
    let name = |p: Peer| clap::ValueEnum::to_possible_value(&p).expect("no skipped variants").get_name().to_string();
    let pong = if stack == Peer::ZenohPing { Peer::ZenohPong } else { Peer::TcpPong };
    let id = fresh_run_id();
    let start = |node: NodeId, peer: Peer| -> Result<std::process::Child> {
        let e = place.endpoints(node).expect("Zenoh endpoints");
        let (program, prefix) = place.program(node).split_first().expect("a program");
        let mut cmd = Command::new(program);
        cmd.args(prefix).args(["bench", "--zenoh-peer", &name(peer), "--run-id", &id, "--listen", &e.listen]);
        cmd.args(["--rounds", &rounds.to_string()]);
        if let Some(c) = config {
            cmd.arg("--zenoh-config").arg(c);
        }
        match (peer, e.connect.first()) {
            // The TCP ping connects to the pong's listening address.
            (Peer::TcpPing, _) => cmd.args(["--connect", &place.endpoints(NodeId::Observer).expect("endpoints").listen]),
            (_, Some(c)) => cmd.args(["--connect", c]),
            _ => &mut cmd,
        };
        cmd.stdin(Stdio::null()).stdout(Stdio::piped()).spawn().with_context(|| format!("cannot start the {peer:?} process"))
    };
    let mut pong = start(NodeId::Observer, pong)?;
    let ping = start(NodeId::Plant, stack);
    let out = ping.and_then(|p| Ok(p.wait_with_output()?));
    let pong_status = match &out {
        Ok(o) if o.status.success() => pong.wait()?,
        _ => {
            let _ = pong.kill();
            pong.wait()?
        }
    };
    let out = out?;
    if !out.status.success() {
        bail!("the {stack:?} process {}", out.status);
    }
    if !pong_status.success() {
        bail!("the {pong:?} process {pong_status}");
    }
    Ok(serde_json::from_slice(&out.stdout)?)
}

/// The median one-way latency of `channel`'s frame in `rows`.
fn hop(rows: &[PingPong], channel: Channel) -> f64 {
    rows.iter().find(|p| p.frame == channel.service()).map(|p| p.one_way_us_p50).expect("every channel's frame was measured")
}

fn pp(rows: &[PingRow]) -> Vec<PingPong> {
    rows.iter().map(|r| r.ping_pong.clone()).collect()
}

/// The lock-step hops' sum of `rows`.
fn limit(rows: &[PingPong]) -> f64 {
    [Channel::Output, Channel::SimClock, Channel::Control].map(|c| hop(rows, c)).iter().sum()
}

fn step_row(transport: &str, hosts: &str, s: &Scenario, run: LockstepRun, rows: &[PingPong]) -> Step {
    let hops: [f64; HOPS] = [Channel::Output, Channel::SimClock, Channel::Control].map(|c| hop(rows, c));
    Step {
        transport: transport.into(),
        hosts: hosts.into(),
        steps: s.steps,
        events: run.events,
        step_us: run.step_us,
        hops_us: hops.iter().sum(),
        ratio: ratio(run.step_us, &hops),
        round_us_p50: run.round_us_p50,
        round_us_p99: run.round_us_p99,
    }
}

/// Measures each row `repeat` times, interleaved, keeping the best; `iox2` is the iceoryx2
/// lock-step run and ping-pong rows (blocking) of the same bench, for the side-by-side row.
/// `config` (Zenoh's json5) is given to the raw Zenoh ping and pong.
pub fn measure(s: &Scenario, rounds: usize, repeat: usize, config: Option<&Path>, iox2: (LockstepRun, &[PingPong])) -> Result<ZenohBench> {
    let (hosts, no_netns) = match Hosts::create(&fresh_run_id()) {
        Ok(h) => (Some(Arc::new(h)), None),
        Err(e) => {
            eprintln!("bench: no namespace rows: {e}");
            (None, Some(e.to_string()))
        }
    };
    let mut networks = vec![("loopback", Network::ZenohLoopback)];
    if let Some(h) = &hosts {
        networks.insert(0, ("netns", Network::ZenohNetns(Arc::clone(h))));
    }
    let program = std::env::current_exe()?;
    let (mut hops, mut lockstep, mut wire) = (Vec::new(), Vec::new(), Vec::new());
    for (where_, network) in &networks {
        let mut best: [Option<Vec<PingRow>>; 2] = [None, None];
        let mut step: Option<LockstepRun> = None;
        for i in 1..=repeat {
            eprintln!("bench: zenoh {where_} {i}/{repeat}: Zenoh and TCP ping-pong, lock-step");
            let place = network.place(&program, &fresh_run_id(), launch::netns::PORT)?;
            for (b, stack) in best.iter_mut().zip([Peer::ZenohPing, Peer::TcpPing]) {
                let before = network.hosts().map(|h| h.counters(NodeId::Plant)).transpose()?;
                let rows = ping_pong(&place, stack, rounds, config)?;
                if let (Some(h), Some(before), true) = (network.hosts(), before, i == repeat) {
                    let sent = h.counters(NodeId::Plant)?.since(before);
                    let all = (rounds + rounds / 10) * rows.len();
                    let frame = rows.iter().map(|r| r.ping_pong.bytes).sum::<usize>() as f64 / rows.len() as f64;
                    wire.push(WireRound {
                        stack: if stack == Peer::ZenohPing { "zenoh" } else { "tcp" }.into(),
                        frame_bytes: frame,
                        bytes_per_round: sent.tx_bytes as f64 / all as f64,
                        packets_per_round: sent.tx_packets as f64 / all as f64,
                    });
                }
                if b.as_deref().is_none_or(|b| limit(&pp(&rows)) < limit(&pp(b))) {
                    *b = Some(rows);
                }
            }
            let run = lockstep_run(s, transport::Wait::Blocking, network.clone())?;
            if step.is_none_or(|b| run.step_us < b.step_us) {
                step = Some(run);
            }
        }
        let [zenoh, tcp] = best.map(|b| b.expect("repeat >= 1"));
        lockstep.push(step_row("zenoh", where_, s, step.expect("repeat >= 1"), &pp(&zenoh)));
        for (stack, rows) in [("zenoh", zenoh), ("tcp", tcp)] {
            hops.extend(rows.into_iter().map(|row| Hop { stack: stack.into(), hosts: where_.to_string(), row }));
        }
    }
    lockstep.push(step_row("iceoryx2", "one host", s, iox2.0, iox2.1));
    Ok(ZenohBench { hops, wire, lockstep, no_netns })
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
            h.stack, h.hosts, p.frame, p.bytes, p.one_way_us_p50, p.one_way_us_p99, p.one_way_us_mean, h.row.switches_per_round, h.row.threads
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
