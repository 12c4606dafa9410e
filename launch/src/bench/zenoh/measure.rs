//! The Zenoh part's measurements: the ping and pong processes (raw Zenoh and plain TCP) and
//! the lock-step loop over Zenoh, across namespaces and on loopback.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use proto::{Channel, NodeId, Scenario};
use transport::zenoh::{EndPoint, Options};
use zenoh::Wait;

use super::{Hop, Peer, PeerOptions, PingRow, Step, WireRound, ZenohBench};
use crate::bench::raw::{frames, summarise};
use crate::bench::report::{PingPong, ratio};
use crate::bench::runs::{LockstepRun, lockstep_run};
use crate::bench::{HOPS, interrupted};
use crate::launcher::fresh_run_id;
use crate::netns::Hosts;
use crate::network::{Network, Placement};

/// How long a peer waits for its other side to come up, or for the next frame.
const PATIENCE: Duration = Duration::from_secs(10);
/// What a ping sends to end its pong (shorter than any codec frame).
const STOP: &[u8] = b"stop";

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
                .filter(|l| {
                    l.starts_with("voluntary_ctxt_switches") || l.starts_with("nonvoluntary_ctxt_switches")
                })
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

fn key(id: &str, what: &str) -> String {
    format!("etcnet/{id}/bench/{what}")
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
) -> Result<(
    zenoh::pubsub::Publisher<'a>,
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
)> {
    let sub = session.declare_subscriber(key(id, recv)).wait().map_err(|e| anyhow!("{e}"))?;
    let publisher = session
        .declare_publisher(key(id, send))
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| anyhow!("{e}"))?;
    Ok((publisher, sub))
}

fn zenoh_ping(a: &PeerOptions, listen: &str) -> Result<Vec<PingRow>> {
    let session = session(listen, a.connect, a.config)?;
    let (tx, rx) = ends(&session, a.id, "ping", "pong")?;
    matched(&tx)?;
    let out = ping_rows(a.rounds, |name, frame| {
        tx.put(frame).wait().map_err(|e| anyhow!("{e}"))?;
        let back = rx
            .recv_timeout(PATIENCE)
            .map_err(|e| anyhow!("{e}"))?
            .ok_or_else(|| anyhow!("the pong went silent"))?;
        if back.payload().to_bytes() != frame {
            bail!("the pong echoed something else for {name}");
        }
        Ok(())
    })?;
    tx.put(STOP).wait().map_err(|e| anyhow!("{e}"))?;
    Ok(out)
}

fn zenoh_pong(a: &PeerOptions, listen: &str) -> Result<()> {
    let session = session(listen, a.connect, a.config)?;
    let (tx, rx) = ends(&session, a.id, "pong", "ping")?;
    let mut first = true;
    loop {
        let frame = rx
            .recv_timeout(PATIENCE)
            .map_err(|e| anyhow!("{e}"))?
            .ok_or_else(|| anyhow!("no ping for {PATIENCE:?}"))?;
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
    endpoint
        .strip_prefix("tcp/")
        .and_then(|a| a.parse().ok())
        .ok_or_else(|| anyhow!("not tcp/<ip>:<port>: {endpoint}"))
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
pub(crate) fn peer(peer: Peer, a: &PeerOptions) -> Result<()> {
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
    let pong = if stack == Peer::ZenohPing { Peer::ZenohPong } else { Peer::TcpPong };
    let id = fresh_run_id();
    let start = |node: NodeId, peer: Peer| -> Result<std::process::Child> {
        let e = place.endpoints(node).expect("Zenoh endpoints");
        let (program, prefix) = place.program(node).split_first().expect("a program");
        let mut cmd = Command::new(program);
        cmd.args(prefix).args([
            "bench",
            "--zenoh-peer",
            peer.as_str(),
            "--run-id",
            &id,
            "--listen",
            &e.listen,
        ]);
        cmd.args(["--rounds", &rounds.to_string()]);
        if let Some(c) = config {
            cmd.arg("--zenoh-config").arg(c);
        }
        match (peer, e.connect.first()) {
            // The TCP ping connects to the pong's listening address.
            (Peer::TcpPing, _) => {
                cmd.args(["--connect", &place.endpoints(NodeId::Observer).expect("endpoints").listen])
            }
            (_, Some(c)) => cmd.args(["--connect", c]),
            _ => &mut cmd,
        };
        cmd.stdin(Stdio::null())
            .stdout(Stdio::piped())
            .spawn()
            .with_context(|| format!("cannot start the {peer:?} process"))
    };
    let mut pong = start(NodeId::Observer, pong)?;
    let ping = start(NodeId::Plant, stack);
    let out = ping.and_then(until_done);
    let pong_status = match &out {
        Ok(o) if o.status.success() => ended(&mut pong)?,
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

/// How often a wait for a ping process looks at the stop flag.
const LOOK: Duration = Duration::from_millis(10);

/// `child`'s end; if a signal asks the bench to stop first ([`interrupted`]), it is killed and
/// reaped, and that is the error.
fn ended(child: &mut std::process::Child) -> Result<std::process::ExitStatus> {
    loop {
        if let Some(status) = child.try_wait()? {
            return Ok(status);
        }
        if let Err(e) = interrupted() {
            let _ = child.kill();
            child.wait()?;
            return Err(e);
        }
        std::thread::sleep(LOOK);
    }
}

/// `child`'s output once it has [`ended`].
fn until_done(mut child: std::process::Child) -> Result<std::process::Output> {
    let mut stdout = child.stdout.take().expect("stdout is piped");
    let reader = std::thread::spawn(move || {
        let mut bytes = Vec::new();
        stdout.read_to_end(&mut bytes).map(|_| bytes)
    });
    let status = ended(&mut child)?;
    let stdout = reader.join().map_err(|_| anyhow!("the reader of the ping's output panicked"))??;
    Ok(std::process::Output { status, stdout, stderr: Vec::new() })
}

/// The median one-way latency of `channel`'s frame in `rows`.
fn hop(rows: &[PingPong], channel: Channel) -> f64 {
    rows.iter()
        .find(|p| p.frame == channel.service())
        .map(|p| p.one_way_us_p50)
        .expect("every channel's frame was measured")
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
pub(crate) fn measure(
    s: &Scenario,
    rounds: usize,
    repeat: usize,
    config: Option<&Path>,
    iox2: (LockstepRun, &[PingPong]),
) -> Result<ZenohBench> {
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
            interrupted()?;
            eprintln!("bench: zenoh {where_} {i}/{repeat}: Zenoh and TCP ping-pong, lock-step");
            let place = network.place(&program, &fresh_run_id(), crate::netns::PORT)?;
            for (b, stack) in best.iter_mut().zip([Peer::ZenohPing, Peer::TcpPing]) {
                interrupted()?;
                let before = network.hosts().map(|h| h.counters(NodeId::Plant)).transpose()?;
                let rows = ping_pong(&place, stack, rounds, config)?;
                if let (Some(h), Some(before), true) = (network.hosts(), before, i == repeat) {
                    let sent = h.counters(NodeId::Plant)?.since(before);
                    let all = (rounds + rounds / 10) * rows.len();
                    let frame =
                        rows.iter().map(|r| r.ping_pong.bytes).sum::<usize>() as f64 / rows.len() as f64;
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
            interrupted()?;
            let run = lockstep_run(s, transport::Wait::Blocking, network.clone())?;
            if step.is_none_or(|b| run.step_us < b.step_us) {
                step = Some(run);
            }
        }
        let [zenoh, tcp] = best.map(|b| b.expect("repeat >= 1"));
        lockstep.push(step_row("zenoh", where_, s, step.expect("repeat >= 1"), &pp(&zenoh)));
        for (stack, rows) in [("zenoh", zenoh), ("tcp", tcp)] {
            hops.extend(rows.into_iter().map(|row| Hop {
                stack: stack.into(),
                hosts: where_.to_string(),
                row,
            }));
        }
    }
    lockstep.push(step_row("iceoryx2", "one host", s, iox2.0, iox2.1));
    Ok(ZenohBench { hops, wire, lockstep, no_netns })
}
