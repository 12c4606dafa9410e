//! `etcnet run --loops M`: the fleet as processes. Each loop is an ordinary run of three nodes
//! with a run id of its own (`<fleet id>-l<i>`, so its own iceoryx2 prefix and Zenoh keys),
//! launched and supervised by [`crate::launcher::launch_run`], all `M` at once in the launcher's
//! runtime. With a medium (lock-step), each observer's gate asks the fleet's arbiter for every
//! step's grant (`transport::medium::Consulted`), and the arbiter, [`serve`], a thread of the
//! launcher, decides with the same [`Arbiter`] as `etcnet fleet`, over the loops' medium lines
//! (their own channels, `proto::MediumChannel`: over iceoryx2 in each loop's run; over Zenoh on
//! sessions of their own to the arbiter's, [`open_ends`]): the loops' traces are the in-process
//! fleet's. On namespaced hosts the loops share the fleet's hosts (`--host-count`; which node
//! goes where: [`netns::Hosts::of_loop`]), and the fleet counts what each host's `eth0` carried,
//! all loops together.
//! In real time with a `[medium]`, the observer asks for a slot for each event frame
//! (`transport::medium::Reserved`), and the arbiter, [`serve_bus`], answers from its model of
//! the bus (`transport::medium::Bus`), over iceoryx2.
//!
//! A loop whose node fails (killed, lost) or that is stopped stops the fleet: every other loop's
//! nodes get SIGTERM, the arbiter ends, and every loop's files are removed once the arbiter has
//! closed its ports. A loop that diverges ends alone: its nodes are stopped, the arbiter counts
//! it as ended once they all have, and the other loops go on.

use std::net::{Ipv4Addr, TcpListener};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow};
use proto::codec::{decode, encode_into};
use proto::medium::{Go, Grant, MediumConfig, Request, Slot};
use proto::{Clock, MediumChannel, NodeId};
use tokio::sync::watch;
use transport::RunScope;
use transport::iox2::{GoSend, Line, Switchboard};
use transport::medium::{Arbiter, Bus, Claim, GoSender, MediumLine};
#[cfg(feature = "zenoh")]
use transport::zenoh::medium::MediumSession;

use crate::launcher::{FleetLink, LaunchOptions, Launched, fresh_run_id, launch_run};
use crate::netns;
use crate::network::Network;
use sim::links::Wire;
use sim::trace::Record;

/// How long the real-time arbiter waits for a request at a time (it looks whether the loops
/// have ended more often, between slices of its wait).
const LOOK: Duration = Duration::from_millis(20);

/// The most loops `etcnet run --loops` starts (three processes each; every loop's run id must
/// fit the transport's limit).
pub const MAX_LOOPS: usize = 64;

/// The medium a fleet's arbiter runs: its configuration and every loop's steps.
#[derive(Debug, Clone)]
pub struct Medium {
    pub config: MediumConfig,
    /// Lock-step: the arbiter decides each step ([`serve`]); real time: each frame ([`serve_bus`]).
    pub clock: Clock,
    pub steps: Vec<u64>,
}

/// A finished fleet.
#[derive(Debug)]
pub struct FleetLaunched {
    pub fleet_id: String,
    /// Per loop, in order: the run, and its joined trace if it was asked to be kept.
    pub loops: Vec<(Launched, Vec<Record>)>,
    /// The loop that stopped the fleet (failed or was stopped first), if one did.
    pub first: Option<usize>,
    /// Why the arbiter failed, if it did.
    pub arbiter: Option<String>,
    /// On namespaced hosts: what each host's `eth0` carried, every loop's links together.
    pub wire: Option<Vec<Wire>>,
}

/// The arbiter's ends of each loop's medium channels: its line and its go.
pub type Ends = Vec<(Box<dyn MediumLine>, Box<dyn GoSender>)>;

/// The arbiter's ends over iceoryx2, in each loop's run.
fn iox2_ends(run_ids: &[String]) -> Result<Vec<(Line, GoSend)>, String> {
    let at = |i: usize| move |e: transport::Error| format!("loop {i} (run {}): {e}", run_ids[i]);
    let open = |id: &String| -> Result<(Line, GoSend), transport::Error> {
        let scope = RunScope::new(id)?;
        Ok((
            Line::open(&scope, "medium", MediumChannel::Grant, MediumChannel::Request)?,
            GoSend::open(&scope, "medium-go")?,
        ))
    };
    run_ids.iter().enumerate().map(|(i, id)| open(id).map_err(at(i))).collect()
}

/// Opens the arbiter's ends for the loops of `run_ids` on `network`: over iceoryx2 in each
/// loop's run; over Zenoh on one session, listening on loopback at a free port, or on
/// namespaced hosts in the switch at [`netns::ARBITER`] (the calling thread enters the switch,
/// and so do the threads of Zenoh's runtime that its session starts: the launcher opens no other
/// Zenoh session); with the endpoint the nodes connect to (Zenoh). A send that cannot be queued
/// for `timeout` ends the session with that node.
pub fn open_ends(
    run_ids: &[String],
    network: &Network,
    timeout: Duration,
) -> Result<(Ends, Option<String>), String> {
    let endpoint = match network {
        Network::Iceoryx2 => {
            let boxed = |(line, go): (Line, GoSend)| {
                (Box::new(line) as Box<dyn MediumLine>, Box::new(go) as Box<dyn GoSender>)
            };
            return Ok((iox2_ends(run_ids)?.into_iter().map(boxed).collect(), None));
        }
        Network::ZenohLoopback => {
            let free = TcpListener::bind((Ipv4Addr::LOCALHOST, 0)).and_then(|l| l.local_addr());
            format!("tcp/{}", free.map_err(|e| format!("no free loopback port for the arbiter: {e}"))?)
        }
        Network::ZenohNetns(hosts) | Network::ZenohFleetLoop { hosts, .. } => {
            hosts.enter_switch().map_err(|e| e.to_string())?;
            netns::ARBITER.to_string()
        }
    };
    zenoh_ends(run_ids, endpoint, timeout)
}

/// The arbiter's ends over one Zenoh session listening at `endpoint`.
#[cfg(feature = "zenoh")]
fn zenoh_ends(
    run_ids: &[String],
    endpoint: String,
    timeout: Duration,
) -> Result<(Ends, Option<String>), String> {
    let at = |i: usize| move |e: transport::Error| format!("loop {i} (run {}): {e}", run_ids[i]);
    let session =
        MediumSession::listen(transport::zenoh::endpoint(&endpoint)?, timeout).map_err(|e| e.to_string())?;
    let mut ends: Ends = Vec::with_capacity(run_ids.len());
    for (i, id) in run_ids.iter().enumerate() {
        let line = session.line(id, MediumChannel::Grant, MediumChannel::Request).map_err(at(i))?;
        ends.push((Box::new(line), Box::new(session.go_send(id).map_err(at(i))?)));
    }
    Ok((ends, Some(endpoint)))
}

#[cfg(not(feature = "zenoh"))]
fn zenoh_ends(_: &[String], _: String, _: Duration) -> Result<(Ends, Option<String>), String> {
    Err(crate::NO_ZENOH.into())
}

/// The arbiter of a fleet whose nodes were started by hand (`etcnet arbiter`, lock-step): one
/// Zenoh session listening at `endpoint`, the loops of `run_ids` on `medium`; it waits at most
/// `connect` for every loop's nodes, and `timeout` for each request (it cannot see a loop's
/// processes end). Ends after every loop's last step, or once `stop` says so.
pub fn serve_by_hand(
    run_ids: &[String],
    medium: &Medium,
    endpoint: String,
    connect: Duration,
    timeout: Duration,
    stop: &dyn Fn() -> bool,
) -> Result<(), String> {
    let (mut ends, _) = zenoh_ends(run_ids, endpoint, timeout)?;
    serve(run_ids, &mut ends, medium, connect, timeout, stop, &|_| false)
}

/// Loop `i`'s run id in fleet `fleet_id`.
pub fn loop_run_id(fleet_id: &str, i: usize) -> String {
    format!("{fleet_id}-l{i}")
}

/// Runs one loop per entry of `opts` (each with its own scenario), on `medium` if given, to
/// the end of every loop.
pub async fn launch(
    opts: Vec<LaunchOptions>,
    medium: Option<Medium>,
    connect: Duration,
    keep: bool,
) -> Result<FleetLaunched> {
    let fleet_id = fresh_run_id();
    let ids: Vec<String> = (0..opts.len()).map(|i| loop_run_id(&fleet_id, i)).collect();
    for id in &ids {
        RunScope::new(id)?;
    }
    let stop = Arc::new(watch::channel(None).0);
    let (released_tx, released) = watch::channel(medium.is_none());
    let ended: Arc<[AtomicBool]> = ids.iter().map(|_| AtomicBool::new(false)).collect();
    let network = opts.first().map(|o| o.network.clone()).unwrap_or_default();
    let (ready_tx, ready) = std::sync::mpsc::channel();
    let arbiter = medium.map(|m| {
        let (ids, stop, ended, network) =
            (ids.clone(), stop.subscribe(), Arc::clone(&ended), network.clone());
        let timeout = opts.iter().map(|o| o.timeout).max().unwrap_or_default();
        let peer_timeout =
            Duration::from_millis(opts.iter().map(|o| o.pace.peer_timeout_ms).max().unwrap_or_default());
        std::thread::spawn(move || {
            let stopped = || stop.borrow().is_some();
            let ended = |i: usize| ended[i].load(Ordering::Acquire);
            // The ends are dropped (their ports closed) before the loops' files may be removed.
            let served = match m.clock {
                Clock::Lockstep => match open_ends(&ids, &network, peer_timeout) {
                    Ok((mut ends, endpoint)) => {
                        let _ = ready_tx.send(Ok(endpoint));
                        serve(&ids, &mut ends, &m, connect, timeout, &stopped, &ended)
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e.clone()));
                        Err(e)
                    }
                },
                Clock::Realtime => {
                    let _ = ready_tx.send(Ok(None));
                    serve_bus(&ids, &m, connect, &stopped, &ended)
                }
            };
            released_tx.send_replace(true);
            served
        })
    });
    let endpoint = match &arbiter {
        Some(_) => {
            let up = ready.recv().map_err(|_| anyhow!("the fleet's arbiter ended before it was up"))?;
            up.map_err(|e| anyhow!("the fleet's arbiter: {e}"))?
        }
        None => None,
    };
    let before = network.hosts().map(netns::Hosts::snapshot).transpose()?;
    let local = tokio::task::LocalSet::new();
    let runs: Vec<_> = opts
        .into_iter()
        .zip(&ids)
        .enumerate()
        .map(|(index, (o, id))| {
            let link = FleetLink {
                index,
                stop: Arc::clone(&stop),
                released: released.clone(),
                ended: Arc::clone(&ended),
                arbiter: endpoint.clone(),
            };
            let id = id.clone();
            local.spawn_local(async move {
                let mut records = Vec::new();
                let launched = launch_run(&o, &id, Some(&link), &mut |r: &Record| {
                    if keep {
                        records.push(r.clone());
                    }
                })
                .await;
                if launched.is_err() {
                    link.raise();
                }
                launched.map(|l| (l, records))
            })
        })
        .collect();
    let loops = local
        .run_until(async {
            let mut loops = Vec::with_capacity(runs.len());
            for run in runs {
                loops.push(run.await?);
            }
            anyhow::Ok(loops)
        })
        .await;
    let arbiter = match arbiter.map(std::thread::JoinHandle::join) {
        None | Some(Ok(Ok(()))) => None,
        Some(Ok(Err(e))) => Some(e),
        Some(Err(_)) => Some("the arbiter's thread panicked".to_string()),
    };
    let loops = loops?.into_iter().collect::<Result<Vec<_>>>()?;
    let first = *stop.borrow();
    let wire = match (network.hosts(), before) {
        (Some(hosts), Some(before)) => Some(hosts.fleet_wire(&before, &hosts.snapshot()?, loops.len())),
        _ => None,
    };
    Ok(FleetLaunched { fleet_id, loops, first, arbiter, wire })
}

/// The fleet's arbiter over the loops of `run_ids` and their `ends` (loop `i` takes
/// `medium.steps[i]` steps):
/// once every loop's observer is on its line and its three nodes wait for the go, the go to all;
/// then every step, one [`Request`] from each loop still running (in loop order), one decision of
/// [`Arbiter::arbitrate`] over all of them (a loop that has ended claims nothing, as in
/// `etcnet fleet`), and one [`Grant`] back to each. Ends after the last step, or once `stop`
/// says so; waits for a request at most `timeout`.
pub fn serve(
    run_ids: &[String],
    ends: &mut Ends,
    medium: &Medium,
    connect: Duration,
    timeout: Duration,
    stop: &dyn Fn() -> bool,
    ended: &dyn Fn(usize) -> bool,
) -> Result<(), String> {
    let at = |i: usize| move |e: transport::Error| format!("loop {i} (run {}): {e}", run_ids[i]);
    if !give_go(run_ids, ends, connect, stop)? {
        return Ok(());
    }
    let mut frame = Vec::new();
    let mut arbiter = Arbiter::new(medium.config.protocol, medium.config.capacity);
    let (mut claims, mut grants) = (Vec::with_capacity(ends.len()), Vec::new());
    // A loop's last step: its scenario's, or the one it was at when its nodes ended (it diverged).
    let mut last_steps = medium.steps.clone();
    let last = last_steps.iter().copied().max().unwrap_or(0);
    for k in 0..last {
        claims.clear();
        for (i, (line, _)) in ends.iter_mut().enumerate() {
            if k >= last_steps[i] {
                claims.push(Claim { waiting: 0, margin: f64::NEG_INFINITY });
                continue;
            }
            let Some(request) = request(line.as_mut(), timeout, stop, &|| ended(i)).map_err(at(i))? else {
                if stop() {
                    return Ok(());
                }
                if !ended(i) {
                    return Err(format!(
                        "loop {i} (run {}): no request for step {k} within {timeout:?}",
                        run_ids[i]
                    ));
                }
                last_steps[i] = k;
                claims.push(Claim { waiting: 0, margin: f64::NEG_INFINITY });
                continue;
            };
            let request: Request =
                decode(&request, 0).map_err(|e| format!("loop {i}: a request that does not decode: {e}"))?;
            if request.k != k {
                return Err(format!("loop {i}: a request for step {} at step {k}", request.k));
            }
            claims.push(Claim { waiting: request.waiting as usize, margin: request.margin });
        }
        arbiter.arbitrate(&claims, &mut grants);
        for (i, (line, _)) in ends.iter_mut().enumerate().filter(|(i, _)| k < last_steps[*i]) {
            encode_into(&Grant { k, frames: grants[i] as u32 }, &mut frame);
            line.send(&frame).map_err(at(i))?;
        }
    }
    Ok(())
}

/// The next request on `line`, at most `timeout` after the call; `None` when it did not come:
/// `timeout` passed, `stop` said so, or the loop has `ended`.
fn request(
    line: &mut dyn MediumLine,
    timeout: Duration,
    stop: &dyn Fn() -> bool,
    ended: &dyn Fn() -> bool,
) -> Result<Option<Vec<u8>>, transport::Error> {
    match line.recv(timeout, &|| stop() || ended()) {
        Err(transport::Error::Stopped) => Ok(None),
        received => received,
    }
}

/// The fleet's arbiter in real time ([`Bus`]): after the go, every event frame's [`Request`],
/// from whichever loop, is answered at once with its [`Slot`]. Ends once every loop has `ended`
/// (all its nodes), or once `stop` says so.
pub fn serve_bus(
    run_ids: &[String],
    medium: &Medium,
    connect: Duration,
    stop: &dyn Fn() -> bool,
    ended: &dyn Fn(usize) -> bool,
) -> Result<(), String> {
    let at = |i: usize| move |e: transport::Error| format!("loop {i} (run {}): {e}", run_ids[i]);
    let mut ends = iox2_ends(run_ids)?;
    if !give_go(run_ids, &mut ends, connect, stop)? {
        return Ok(());
    }
    // The go's publishers stay until the end: a node still in its clock check when the go was
    // given subscribes to it afterwards, and a publisher gone takes its go with it.
    let (lines, _go): (Vec<Line>, Vec<GoSend>) = ends.into_iter().unzip();
    let mut lines = Switchboard::new(lines);
    let capacity = medium.config.capacity.unwrap_or(proto::medium::MAX_CAPACITY);
    let mut bus = Bus::new(capacity, medium.config.overflow);
    let mut frame = Vec::new();
    let done = || stop() || (0..run_ids.len()).all(ended);
    loop {
        let (i, request) = match lines.recv(LOOK, &done) {
            Err(transport::Error::Stopped) => return Ok(()),
            Ok(None) => continue,
            Ok(Some(got)) => got,
            Err(e) => return Err(format!("the medium's lines: {e}")),
        };
        let request: Request =
            decode(&request, 0).map_err(|e| format!("loop {i}: a request that does not decode: {e}"))?;
        let wait_ns = bus.offer(Instant::now()).map(|w| u64::try_from(w.as_nanos()).unwrap_or(u64::MAX));
        encode_into(&Slot { k: request.k, wait_ns }, &mut frame);
        lines.send(i, &frame).map_err(at(i))?;
    }
}

/// Waits until every loop's observer is on its line and its three nodes wait for the go, and
/// gives the go; false once `stop` says so.
fn give_go<L: MediumLine, G: GoSender>(
    run_ids: &[String],
    ends: &mut [(L, G)],
    connect: Duration,
    stop: &dyn Fn() -> bool,
) -> Result<bool, String> {
    let at = |i: usize| move |e: transport::Error| format!("loop {i} (run {}): {e}", run_ids[i]);
    let mut frame = Vec::new();
    encode_into(&Go { loops: run_ids.len() as u32 }, &mut frame);
    for (i, (line, go)) in ends.iter_mut().enumerate() {
        let connected =
            line.connect(connect, stop).and_then(|()| go.connect(NodeId::ALL.len(), connect, stop));
        match connected {
            Err(transport::Error::Stopped) => return Ok(false),
            connected => connected.map_err(at(i))?,
        }
    }
    for (i, (_, go)) in ends.iter_mut().enumerate() {
        go.send(&frame).map_err(at(i))?;
    }
    Ok(true)
}
