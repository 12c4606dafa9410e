//! `etcnet node plant|observer|controller`: one node as its own process. It loads the scenario,
//! opens the node's transport (iceoryx2 on one host, or Zenoh across hosts), runs the node's state machine in the generic shell loop
//! ([`transport::endpoint::run`]), and leaves its report for the launcher: its rows stream to
//! `--out DIR/<node>.rows` as the run goes ([`crate::stream`]), so that its memory does not grow
//! with the steps, and `DIR/<node>.report` holds its counts. It logs at `info` the peers it
//! connected to, its progress every `--progress-every` steps and its final counts.

use std::cell::Cell;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::rc::Rc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use controller_node::ControllerNode;
use observer_node::ObserverNode;
use plant_node::PlantNode;
use proto::report::{NodeReport, Rows, RunInfo};
use proto::{
    Channel, Clock, Machine, MediumChannel, Msg, NodeId, Override, Pace, Scenario, ScenarioError, Status,
    Time,
};
use transport::endpoint::{self, Endpoint, Stop};
use transport::iox2::{GoWait, Iox2, Line};
use transport::link::Lossy;
use transport::medium::{AfterGo, Consulted, GoReceiver, MediumLine, Reserved};
use transport::tap::{Tap, Traced};
#[cfg(feature = "zenoh")]
use transport::zenoh::medium::MediumSession;
#[cfg(feature = "zenoh")]
use transport::zenoh::{EndPoint, Zenoh};
use transport::{RunScope, Transport, Wait};

use crate::clocks::{Clocked, Found};
use crate::pace::PaceArgs;
use crate::stream::{CHUNK, RowSink};
use record::NodeRecorder;
use record::log::{Header, Run, TimeBase};
use sim::summary::count;

/// The transport between the nodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// iceoryx2 shared memory: the three nodes on one host.
    Iceoryx2,
    /// Zenoh over TCP: each node on any host (see [`ZenohArgs`]).
    Zenoh,
}

impl Backend {
    /// Its name on the command line: `iceoryx2` or `zenoh`.
    pub fn as_str(self) -> &'static str {
        match self {
            Backend::Iceoryx2 => "iceoryx2",
            Backend::Zenoh => "zenoh",
        }
    }

    /// Refuses a backend this build leaves out, naming the cargo feature that brings it.
    pub fn check_built(self) -> Result<(), String> {
        match self {
            Backend::Zenoh if !crate::ZENOH => Err(crate::NO_ZENOH.to_string()),
            _ => Ok(()),
        }
    }
}

impl std::fmt::Display for Backend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Backend {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "iceoryx2" => Ok(Backend::Iceoryx2),
            "zenoh" => Ok(Backend::Zenoh),
            _ => Err(format!("unknown transport `{s}` (expected iceoryx2 or zenoh)")),
        }
    }
}

/// Where a Zenoh node listens and whom it connects to, and its TLS credentials. Endpoints are
/// as given (`tcp/10.0.0.2:7447`); the command line checks them ([`check_endpoint`]).
#[derive(Debug, Clone)]
pub struct ZenohArgs {
    /// Listen on these endpoints.
    pub listen: Vec<String>,
    /// Connect to these peers' endpoints; retried until the peer is there or the connect
    /// timeout passes.
    pub connect: Vec<String>,
    /// Zenoh's own json5 configuration for anything else.
    pub zenoh_config: Option<PathBuf>,
    /// Mutual TLS: the certificate authority, this node's certificate and its private key (PEM).
    pub tls: Option<Tls>,
}

/// Mutual TLS credentials of one node (`etcnet certs`).
#[derive(Debug, Clone)]
pub struct Tls {
    pub ca: PathBuf,
    pub cert: PathBuf,
    pub key: PathBuf,
}

/// A Zenoh endpoint checked as the Zenoh transport takes it; without the feature, the error
/// that names it.
pub fn check_endpoint(endpoint: &str) -> Result<String, String> {
    #[cfg(feature = "zenoh")]
    return transport::zenoh::endpoint(endpoint).map(|_| endpoint.to_string());
    #[cfg(not(feature = "zenoh"))]
    return Err(format!("`{endpoint}`: {}", crate::NO_ZENOH));
}

impl ZenohArgs {
    fn given(&self) -> bool {
        !self.listen.is_empty()
            || !self.connect.is_empty()
            || self.zenoh_config.is_some()
            || self.tls.is_some()
    }

    /// The Zenoh options of these flags (`etcnet topic --connect` takes them too).
    #[cfg(feature = "zenoh")]
    pub fn options(&self) -> Result<transport::zenoh::Options, NodeError> {
        let endpoints = |list: &[String]| -> Result<Vec<EndPoint>, NodeError> {
            list.iter().map(|e| transport::zenoh::endpoint(e).map_err(NodeError::Argument)).collect()
        };
        let tls = self.tls.as_ref().map(|t| transport::zenoh::Tls {
            ca: t.ca.clone(),
            cert: t.cert.clone(),
            key: t.key.clone(),
        });
        Ok(transport::zenoh::Options {
            listen: endpoints(&self.listen)?,
            connect: endpoints(&self.connect)?,
            config: self.zenoh_config.clone(),
            tls,
        })
    }
}

/// What a node is started with. The launcher gives them all; by hand, only `run_id` is needed
/// (and the same scenario, overrides and clock for all three).
#[derive(Debug, Clone)]
pub struct NodeArgs {
    /// A shipped scenario's name or a path to a .toml file.
    pub scenario: String,
    /// Overrides of scenario keys.
    pub set: Vec<Override>,
    /// The run's id: the three nodes of one run share it, and no other run may.
    pub run_id: String,
    pub pace: PaceArgs,
    /// How long to wait for the other nodes to come up, in milliseconds.
    pub connect_timeout_ms: u64,
    /// The transport between the nodes: the same for all three.
    pub transport: Backend,
    pub zenoh: ZenohArgs,
    /// Write this node's report into this directory as <node>.report, and its part of the trace
    /// and its timings as <node>.rows, streamed as the run goes (made if missing).
    pub out: Option<PathBuf>,
    /// Log the steps done and the frames sent every this many steps, at info (0: never).
    pub progress_every: u64,
    /// A node of a fleet's loop (`etcnet run --loops`): it begins at the fleet's go, and the
    /// observer's event frames wait for the word of the fleet's arbiter.
    pub medium: bool,
    /// With `medium` over Zenoh: the fleet's arbiter's endpoint.
    pub medium_connect: Option<String>,
    /// Begin at the go of a watcher of the run (`etcnet run --live`, iceoryx2 only).
    pub go: bool,
    /// Record every frame this node sends and receives, and the shell's calls into its state
    /// machine, into DIR/<node>.rec (made if missing).
    pub record_dir: Option<PathBuf>,
}

/// Why a node could not run or stopped early.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("bad argument: {0}")]
    Argument(String),
    #[error("scenario key `{0}`: {1}")]
    Link(String, String),
    #[error(transparent)]
    Transport(#[from] transport::Error),
    #[error(transparent)]
    Run(#[from] Stop),
    #[error("{0}")]
    Recording(String),
    #[error("{0}")]
    Rows(String),
    /// SIGUSR1 before every peer was there: the launcher's word that another node of the run
    /// has ended, so that the peers this node waits for may never come.
    #[error("told to stop while connecting: another node of the run has ended")]
    StoppedConnecting,
}

impl NodeError {
    /// The peers this error says are lost.
    fn blames(&self) -> Vec<NodeId> {
        match self {
            NodeError::Run(Stop::Fault(proto::Fault::PeerLost { peer, .. }))
            | NodeError::Run(Stop::Transport(transport::Error::PeerEnded { peer, .. })) => vec![*peer],
            _ => Vec::new(),
        }
    }

    /// 2 for bad input, 1 for everything else.
    fn exit_code(&self) -> u8 {
        match self {
            NodeError::Scenario(_)
            | NodeError::Argument(_)
            | NodeError::Link(..)
            | NodeError::Transport(transport::Error::BadRunId { .. })
            | NodeError::Run(Stop::Transport(transport::Error::Clock { refused: true, .. })) => 2,
            #[cfg(feature = "zenoh")]
            NodeError::Transport(transport::Error::Zenoh(transport::zenoh::ZenohError::Config {
                ..
            })) => 2,
            _ => 1,
        }
    }
}

impl NodeArgs {
    /// The run's pace, checked.
    pub fn pace(&self) -> Result<Pace, NodeError> {
        self.pace.pace().map_err(NodeError::Argument)
    }

    /// `node`'s transport as the flags say, its clock shifted as `--clock-offset-ms` says; in real time with the
    /// clock checks against the plant's (the plant answers them), and what they found, each
    /// round recorded in `recorder` if given.
    fn open_clocked(
        &self,
        node: NodeId,
        pace: &Pace,
        recorder: Option<&NodeRecorder>,
    ) -> Result<(Box<dyn Transport>, Option<Found>), NodeError> {
        let (budget, shift) = self.pace.clock(node).map_err(NodeError::Argument)?;
        endpoint::shift_clock(shift);
        let transport = self.open(node)?;
        if pace.clock != Clock::Realtime {
            return Ok((transport, None));
        }
        let (clocked, found) = Clocked::new(transport, node, budget);
        let clocked = match recorder.cloned() {
            Some(r) => clocked.with_rounds(Box::new(move |at, sample, start| r.clock(at, sample, start))),
            None => clocked,
        };
        Ok((Box::new(clocked), Some(found)))
    }

    fn open(&self, node: NodeId) -> Result<Box<dyn Transport>, NodeError> {
        let scope = RunScope::new(&self.run_id)?;
        let (clock, wait) = (self.pace.clock, self.pace.wait);
        match self.transport {
            Backend::Iceoryx2 if self.zenoh.given() => Err(NodeError::Argument(
                "--listen, --connect, --zenoh-config and --tls-* need --transport zenoh".into(),
            )),
            Backend::Iceoryx2 => {
                Ok(Box::new(Iox2::open(&scope, node, clock, wait.unwrap_or(Wait::DEFAULT))?))
            }
            Backend::Zenoh if wait.is_some_and(|w| w != Wait::Blocking) => {
                Err(NodeError::Argument("--wait is for --transport iceoryx2".into()))
            }
            #[cfg(feature = "zenoh")]
            Backend::Zenoh => {
                let peer_timeout = Duration::from_millis(self.pace.peer_timeout_ms);
                let zenoh = Zenoh::open(&scope, node, clock, &self.zenoh.options()?, peer_timeout)?;
                wake_on_signal(zenoh.waker());
                Ok(Box::new(zenoh))
            }
            #[cfg(not(feature = "zenoh"))]
            Backend::Zenoh => Err(NodeError::Argument(crate::NO_ZENOH.into())),
        }
    }

    /// The node's ends of the medium: over iceoryx2 in the run's own channels, over Zenoh on a
    /// session of their own to the arbiter (`--medium-connect`).
    fn medium_ends(&self, node: NodeId) -> Result<MediumEnds, NodeError> {
        let observer = node == NodeId::Observer;
        let (request, grant) = (MediumChannel::Request, MediumChannel::Grant);
        Ok(match &self.medium_connect {
            None => {
                let scope = RunScope::new(&self.run_id)?;
                let go = GoWait::open(&scope, &format!("{}-go", node.process()))?;
                let line: Option<Box<dyn MediumLine>> = if observer {
                    Some(Box::new(Line::open(&scope, "observer-medium", request, grant)?))
                } else {
                    None
                };
                (Box::new(go), line)
            }
            #[cfg(feature = "zenoh")]
            Some(arbiter) => {
                let arbiter = transport::zenoh::endpoint(arbiter).map_err(NodeError::Argument)?;
                let session =
                    MediumSession::connect(arbiter, Duration::from_millis(self.pace.peer_timeout_ms))?;
                let line: Option<Box<dyn MediumLine>> =
                    if observer { Some(Box::new(session.line(&self.run_id, request, grant)?)) } else { None };
                (Box::new(session.go_wait(&self.run_id, node)), line)
            }
            #[cfg(not(feature = "zenoh"))]
            Some(_) => return Err(NodeError::Argument(crate::NO_ZENOH.into())),
        })
    }
}

/// Where a node of a watched run waits for the watcher's go (`etcnet node --go`), on the run's
/// own go channel, as a fleet loop's node waits for the fleet's.
fn watcher_go(run_id: &str, node: NodeId) -> Result<MediumEnds, NodeError> {
    let scope = RunScope::new(run_id)?;
    Ok((Box::new(GoWait::open(&scope, &format!("{}-go", node.process()))?), None))
}

/// A fleet loop's node's ends of the medium: where it waits for the go, and (the observer's) its
/// line to the arbiter.
type MediumEnds = (Box<dyn GoReceiver>, Option<Box<dyn MediumLine>>);

#[cfg(feature = "zenoh")]
/// A signal wakes a Zenoh node from its wait (iceoryx2's waits are interrupted by signals
/// themselves), so that it sees the stop flag ([`crate::stop::flag`]) at once.
fn wake_on_signal(waker: transport::zenoh::Waker) {
    use signal_hook::consts::{SIGINT, SIGTERM, SIGUSR1};
    match signal_hook::iterator::Signals::new([SIGTERM, SIGINT, SIGUSR1]) {
        Ok(mut signals) => drop(std::thread::spawn(move || signals.forever().for_each(|_| waker.wake()))),
        Err(e) => tracing::warn!("a signal will be seen at the next frame or timeout only: {e}"),
    }
}

/// Set once every peer is there (`SIGUSR1` no longer stops the node: it notices a peer's end
/// itself).
static CONNECTED: AtomicBool = AtomicBool::new(false);
/// Set by a `SIGUSR1` that stopped the node while it was connecting.
static TOLD: AtomicBool = AtomicBool::new(false);

/// Logs to stderr, filtered by `RUST_LOG` (default `info`), and turns SIGTERM and SIGINT into
/// a clean stop: the node ends at its next wait, writes its report and, if it is the last of
/// its run, removes the run's files. A second signal terminates at once. `SIGUSR1` is the
/// launcher's word that another node of the run has ended: it stops a node still connecting
/// (whose peers may never come), and nothing else.
fn init() {
    let stop = crate::stop::flag();
    // SAFETY: the action only loads and stores atomics, which is async-signal-safe.
    let installed = unsafe {
        signal_hook::low_level::register(signal_hook::consts::SIGUSR1, move || {
            if !CONNECTED.load(Ordering::Relaxed) {
                TOLD.store(true, Ordering::Relaxed);
                stop.store(true, Ordering::Relaxed);
            }
        })
    };
    if let Err(e) = installed {
        eprintln!("cannot install the handler of SIGUSR1: {e}");
    }
    crate::log::init("info");
}

/// A node process from start to end; returns its exit code.
pub fn main(node: NodeId, args: NodeArgs) -> ExitCode {
    init();
    // The output directories first: a report has nowhere to go if --out is not one.
    for dir in [&args.out, &args.record_dir].into_iter().flatten() {
        if let Err(e) = sim::files::output_dir(dir) {
            tracing::error!("{node}: {}", NodeError::Argument(e));
            return ExitCode::from(2);
        }
    }
    let mut report = NodeReport::new(node);
    let result = run(node, &args, &mut report);
    ExitCode::from(finish(node, &args, &mut report, &result))
}

/// After a node's run: its error into its report, the run's files removed if it is the last of
/// its run, the report written to `--out DIR`; the exit code.
fn finish(node: NodeId, args: &NodeArgs, report: &mut NodeReport, result: &Result<(), NodeError>) -> u8 {
    let code = match result {
        Ok(()) => 0,
        Err(e) => {
            tracing::error!("{node}: {e}");
            report.error = Some(e.to_string());
            report.blames = e.blames();
            if let NodeError::Run(Stop::Fault(proto::Fault::Diverged { k, .. })) = e {
                report.diverged_at = Some(*k);
            }
            e.exit_code()
        }
    };
    // A node that lost a peer does not wait for it to end: a killed peer is gone, a hung one
    // may never end (and the nodes still waiting on this one would notice a peer timeout later).
    // A fleet loop's nodes do not wait at all: the fleet's arbiter has ports in the loop's run
    // until every loop has ended, and the launcher removes the loop's files once it has closed
    // them.
    if !args.medium {
        let lost_peer = result.as_ref().err().is_some_and(|e| !e.blames().is_empty());
        clean_if_last(
            args,
            if lost_peer { Duration::ZERO } else { Duration::from_millis(args.pace.peer_timeout_ms) },
        );
    }
    [report.peak_rss_kb, report.anon_rss_kb] =
        sim::files::proc_kb("/proc/self/status", ["VmHWM:", "RssAnon:"]).map(|kb| kb.unwrap_or(0));
    if let Some(dir) = &args.out {
        // Whole or not at all: a full disk leaves no report rather than a cut one.
        let path = dir.join(format!("{}.report", node.name()));
        let bytes = report.to_bytes();
        if let Err(e) = sim::files::write_atomic(&path, |w| Ok(w.write_all(&bytes)?)) {
            tracing::error!("cannot write the report {}: {e:#}", path.display());
            return 1;
        }
    }
    code
}

/// The plant node with a machine of the caller's ([`plant_node::PlantNode::with_plant`] around
/// a plant model outside this crate: `etcnet.serve_plant`, a plant written in Python), in this
/// process, as `etcnet node plant` runs the built-in one: the same transport, codec, counts, row
/// stream and report (written to `--out DIR`), and the run's files removed if it ends last. It
/// installs no logger and no signal handler: it stops when `stop` is set. Not for a fleet's loop
/// or a recorded run. Returns the node's report and its exit code (0, 1, or 2 for bad input).
pub fn serve_plant<M: Machine>(
    args: &NodeArgs,
    machine: impl FnOnce(&Scenario, Pace) -> M,
    stop: &AtomicBool,
) -> (NodeReport, Result<(), NodeError>, u8) {
    transport::quiet_iceoryx_logs();
    let node = NodeId::Plant;
    let mut report = NodeReport::new(node);
    let result = serve(args, machine, stop, &mut report);
    let code = finish(node, args, &mut report, &result);
    (report, result, code)
}

fn serve<M: Machine>(
    args: &NodeArgs,
    machine: impl FnOnce(&Scenario, Pace) -> M,
    stop: &AtomicBool,
    report: &mut NodeReport,
) -> Result<(), NodeError> {
    if let Some(dir) = &args.out {
        sim::files::output_dir(dir).map_err(NodeError::Argument)?;
    }
    if args.medium || args.record_dir.is_some() {
        return Err(NodeError::Argument(
            "a plant of the caller's is not for a fleet's loop or a recorded run".into(),
        ));
    }
    RunScope::new(&args.run_id)?;
    let scenario = Scenario::load(&args.scenario, &args.set)?;
    let pace = args.pace()?;
    scenario.link.check_clock(args.pace.clock).map_err(|(key, reason)| NodeError::Link(key, reason))?;
    scenario.link.check_bound(&pace).map_err(|(key, reason)| NodeError::Link(key, reason))?;
    let (transport, _) = args.open_clocked(NodeId::Plant, &pace, None)?;
    let transport = Lossy::new(transport, &scenario.link, NodeId::Plant, &pace);
    let result = drive_until(machine(&scenario, pace), transport, &scenario, None, args, report, stop);
    report.run = Some(run_info(args, &scenario, &pace));
    result
}

/// What a node's report says of its run.
fn run_info(args: &NodeArgs, scenario: &Scenario, pace: &Pace) -> RunInfo {
    RunInfo {
        run_id: args.run_id.clone(),
        scenario: scenario.name.clone(),
        steps: scenario.steps,
        clock: pace.clock,
        period: pace.period,
    }
}

fn run(node: NodeId, args: &NodeArgs, report: &mut NodeReport) -> Result<(), NodeError> {
    // The run id first: it names files and shared memory, and a bad one is bad input.
    RunScope::new(&args.run_id)?;
    let scenario = Scenario::load(&args.scenario, &args.set)?;
    let pace = args.pace()?;
    scenario.link.check_clock(args.pace.clock).map_err(|(key, reason)| NodeError::Link(key, reason))?;
    if args.go && args.transport != Backend::Iceoryx2 {
        return Err(NodeError::Argument("--go is for --transport iceoryx2".into()));
    }
    scenario.link.check_bound(&pace).map_err(|(key, reason)| NodeError::Link(key, reason))?;
    match (args.medium, args.transport, &args.medium_connect) {
        (true, Backend::Zenoh, None) => {
            return Err(NodeError::Argument(
                "--medium over --transport zenoh needs --medium-connect (the fleet's arbiter's endpoint)"
                    .into(),
            ));
        }
        (true, Backend::Zenoh, Some(_)) if args.pace.clock == Clock::Realtime => {
            return Err(NodeError::Argument("--medium in real time is for --transport iceoryx2".into()));
        }
        (_, Backend::Iceoryx2, Some(_)) => {
            return Err(NodeError::Argument("--medium-connect is for --transport zenoh".into()));
        }
        _ => {}
    }
    let recorder = match &args.record_dir {
        Some(dir) => {
            let run = Run {
                run_id: args.run_id.clone(),
                scenario: scenario.to_toml(),
                clock: pace.clock,
                period: pace.period,
                offset: pace.offset,
                peer_timeout: pace.peer_timeout,
                time: TimeBase::RealTime,
            };
            Some(NodeRecorder::create(dir, &Header { node, run }).map_err(NodeError::Argument)?)
        }
        None => None,
    };
    let (transport, clocks) = args.open_clocked(node, &pace, recorder.as_ref())?;
    tracing::info!(run_id = %args.run_id, "{} node open, waiting for its peers", node.name());
    let transport = Lossy::new(transport, &scenario.link, node, &pace);
    let (s, r) = (&scenario, recorder.as_ref());
    let medium = if args.medium {
        Some(args.medium_ends(node)?)
    } else if args.go {
        Some(watcher_go(&args.run_id, node)?)
    } else {
        None
    };
    let medium_timeout = Duration::from_millis(args.pace.peer_timeout_ms);
    let result = match (node, medium) {
        (NodeId::Plant, Some((go, _))) => {
            drive(PlantNode::new(s, pace), AfterGo::new(transport, go), s, r, args, report)
        }
        (NodeId::Plant, None) => drive(PlantNode::new(s, pace), transport, s, r, args, report),
        (NodeId::Observer, Some((go, Some(line)))) if args.pace.clock == Clock::Realtime => {
            let transport = Reserved::new(transport, line, medium_timeout, crate::stop::requested);
            drive(ObserverNode::new(s, pace), AfterGo::new(transport, go), s, r, args, report)
        }
        (NodeId::Observer, Some((go, Some(line)))) => {
            let margin = Rc::new(Cell::new(f64::INFINITY));
            let transport = Consulted::new(
                transport,
                line,
                Rc::clone(&margin),
                s.medium.overflow,
                medium_timeout,
                crate::stop::requested,
            );
            drive(
                Margined { inner: ObserverNode::new(s, pace), margin },
                AfterGo::new(transport, go),
                s,
                r,
                args,
                report,
            )
        }
        (NodeId::Observer, Some((go, None))) => {
            drive(ObserverNode::new(s, pace), AfterGo::new(transport, go), s, r, args, report)
        }
        (NodeId::Observer, None) => drive(ObserverNode::new(s, pace), transport, s, r, args, report),
        (NodeId::Controller, Some((go, _))) => {
            drive(ControllerNode::new(s, pace), AfterGo::new(transport, go), s, r, args, report)
        }
        (NodeId::Controller, None) => drive(ControllerNode::new(s, pace), transport, s, r, args, report),
    };
    report.clock = clocks.and_then(|c| c.borrow().clone());
    report.run = Some(run_info(args, &scenario, &pace));
    let recorded = recorder.map_or(Ok(()), |r| r.finish().map_err(NodeError::Recording));
    result.and(recorded)
}

/// The observer, its trigger margin handed to the medium ([`Consulted`]) whenever it has a
/// message to send: the margin of the step it has just decided.
struct Margined {
    inner: ObserverNode,
    margin: Rc<Cell<f64>>,
}

impl Machine for Margined {
    fn node(&self) -> NodeId {
        self.inner.node()
    }
    fn start(&mut self, now: Time) {
        self.inner.start(now);
    }
    fn handle_message(&mut self, now: Time, msg: &Msg) {
        self.inner.handle_message(now, msg);
    }
    fn handle_timeout(&mut self, now: Time) {
        self.inner.handle_timeout(now);
    }
    fn poll_transmit(&mut self) -> Option<&Msg> {
        self.margin.set(self.inner.margin());
        self.inner.poll_transmit()
    }
    fn poll_timeout(&self) -> Option<Time> {
        self.inner.poll_timeout()
    }
    fn status(&self) -> &Status {
        self.inner.status()
    }
    fn report(&mut self) -> &mut NodeReport {
        self.inner.report()
    }
}

/// Runs `machine` over `transport`, through a tap and traced when recording, its rows streamed
/// ([`Watched`]). The machine's report is given room for a chunk of rows and timings first,
/// drained whenever it is full, so that its steps allocate nothing whatever the run's length.
fn drive(
    machine: impl Machine,
    transport: impl Transport,
    s: &Scenario,
    recorder: Option<&NodeRecorder>,
    args: &NodeArgs,
    report: &mut NodeReport,
) -> Result<(), NodeError> {
    drive_until(machine, transport, s, recorder, args, report, crate::stop::flag())
}

/// [`drive`], stopped when `stop` is set.
fn drive_until(
    mut machine: impl Machine,
    transport: impl Transport,
    s: &Scenario,
    recorder: Option<&NodeRecorder>,
    args: &NodeArgs,
    report: &mut NodeReport,
    stop: &AtomicBool,
) -> Result<(), NodeError> {
    machine.report().reserve(2 * CHUNK, args.pace.clock);
    let rows = match &args.out {
        Some(dir) => RowSink::create(dir, machine.report()).map_err(NodeError::Rows)?,
        None => RowSink::none(),
    };
    let progress = Progress::new(s, machine.node(), args.pace.clock, args.progress_every);
    let (n, steps) = (s.n, s.steps);
    match recorder {
        None => {
            let endpoint = Endpoint::new(transport, n).with_horizon(steps);
            shell(Watched { machine, rows, progress }, endpoint, args, report, stop)
        }
        Some(r) => {
            let transport = Tap::new(transport, r.log(), endpoint::now);
            let machine = Traced::new(machine, r.log());
            let endpoint = Endpoint::new(transport, n).with_horizon(steps);
            shell(Watched { machine, rows, progress }, endpoint, args, report, stop)
        }
    }
}

fn shell(
    mut machine: Watched<impl Machine>,
    mut endpoint: Endpoint<impl Transport>,
    args: &NodeArgs,
    report: &mut NodeReport,
    stop: &AtomicBool,
) -> Result<(), NodeError> {
    let node = machine.node();
    let connect = Duration::from_millis(args.connect_timeout_ms);
    let mut knobs = Vec::new();
    let result = endpoint::run(&mut machine, &mut endpoint, connect, stop, || {
        let peers: Vec<&str> = NodeId::ALL.iter().filter(|&&p| p != node).map(|p| p.name()).collect();
        CONNECTED.store(true, Ordering::Relaxed);
        tracing::info!(scenario = %args.scenario, run_id = %args.run_id, "{} node connected to {}", node.name(), peers.join(" and "));
        knobs = crate::rt::apply(&args.pace.knobs).iter().map(ToString::to_string).collect();
    });
    let rows = machine.rows.finish(machine.machine.report());
    *report = std::mem::replace(machine.report(), NodeReport::new(node));
    report.knobs = knobs;
    endpoint.count_into(report);
    endpoint.transport().count_into(report);
    tracing::info!("{}", machine.progress.ended(report));
    let result = match result {
        Err(Stop::Signal { step: 0 }) if TOLD.load(Ordering::Relaxed) => Err(NodeError::StoppedConnecting),
        other => other.map_err(NodeError::from),
    };
    // The node's last word to its peers: ended normally, or failed and why (a peer that takes
    // the latter ends at once).
    let why = result.as_ref().err().map(ToString::to_string);
    let mut frame = Vec::new();
    proto::codec::encode_into(&proto::message::Bye::new(node, why.as_deref()), &mut frame);
    endpoint.transport().bye(&frame);
    // Leave the peers' channels first, so that each side's linger ends. Only a clean end
    // lingers: after a fault no peer is waiting for this node's last frames, and a dead peer
    // would hold the linger for the whole peer timeout.
    endpoint.transport().close_inputs();
    if result.is_ok() {
        endpoint.transport().linger(Duration::from_millis(args.pace.peer_timeout_ms));
    }
    result?;
    rows.map_err(NodeError::Rows)
}

/// A node's machine as its process's shell drives it: after each input, the rows the machine
/// logged go to the row stream once a chunk of them is there, and progress is logged every
/// `--progress-every` steps. What it sends is counted on the way out.
struct Watched<M> {
    machine: M,
    rows: RowSink,
    progress: Progress,
}

impl<M: Machine> Watched<M> {
    fn after_input(&mut self) {
        let report = self.machine.report();
        self.progress.observe(report);
        if report.pending() >= CHUNK {
            self.rows.drain(report);
            self.progress.drained();
        }
    }
}

impl<M: Machine> Machine for Watched<M> {
    fn node(&self) -> NodeId {
        self.machine.node()
    }

    fn start(&mut self, now: Time) {
        self.machine.start(now);
        self.after_input();
    }

    fn handle_message(&mut self, now: Time, msg: &Msg) {
        self.machine.handle_message(now, msg);
        self.after_input();
    }

    fn handle_timeout(&mut self, now: Time) {
        self.machine.handle_timeout(now);
        self.after_input();
    }

    fn poll_transmit(&mut self) -> Option<&Msg> {
        let msg = self.machine.poll_transmit();
        if let Some(m) = &msg {
            self.progress.sent(m.channel());
        }
        msg
    }

    fn poll_timeout(&self) -> Option<Time> {
        self.machine.poll_timeout()
    }

    fn status(&self) -> &Status {
        self.machine.status()
    }

    fn report(&mut self) -> &mut NodeReport {
        self.machine.report()
    }
}

/// What a node has done so far, for its `info` lines.
struct Progress {
    node: NodeId,
    clock: Clock,
    /// Log every this many steps (0: never), next at `next`.
    every: u64,
    next: u64,
    /// `K`.
    steps: u64,
    /// Frames handed to the transport, per channel (in [`Channel::ALL`] order).
    sent: [u64; Channel::ALL.len()],
    /// Plant: `sum z1(k)^2` over its rows so far, `z1 = y - yd`, and the rows summed.
    sum: f64,
    summed: u64,
    /// Plant: the rows of its report already summed (they stay there until drained).
    seen: usize,
    /// The scenario, for `yd(k)`.
    scenario: Scenario,
}

impl Progress {
    fn new(s: &Scenario, node: NodeId, clock: Clock, every: u64) -> Self {
        Self {
            node,
            clock,
            every,
            next: every,
            steps: s.steps,
            sent: [0; Channel::ALL.len()],
            sum: 0.0,
            summed: 0,
            seen: 0,
            scenario: s.clone(),
        }
    }

    fn sent(&mut self, channel: Channel) {
        if let Some(i) = Channel::ALL.iter().position(|&c| c == channel) {
            self.sent[i] += 1;
        }
    }

    /// Sums the plant's new rows and logs a line if a multiple of `every` steps is done.
    fn observe(&mut self, report: &NodeReport) {
        if let Rows::Plant(t) = &report.rows {
            for r in &t.heads()[self.seen..] {
                let z1 = r.y - self.scenario.yd(r.k);
                self.sum += z1 * z1;
                self.summed += 1;
            }
            self.seen = t.len();
        }
        if self.every > 0 && report.steps >= self.next {
            self.next = (report.steps / self.every + 1) * self.every;
            tracing::info!(
                "{} node: step {} of {}; sent {}{}",
                self.node.name(),
                report.steps,
                self.steps,
                self.frames(),
                self.mste("MSTE so far")
            );
        }
    }

    /// The report's rows were drained.
    fn drained(&mut self) {
        self.seen = 0;
    }

    /// `12 frames on output, 1 frame on start`: the frames sent on each channel the node publishes.
    fn frames(&self) -> String {
        let on = self.node.publishes(self.clock).map(|c| {
            let i = Channel::ALL.iter().position(|&a| a == c).unwrap_or(0);
            format!("{} on {c}", count(self.sent[i], "frame"))
        });
        on.collect::<Vec<_>>().join(", ")
    }

    /// Plant: `; MSTE so far 0.0123`, `(1/k) sum z1(k)^2` over its steps so far.
    fn mste(&self, label: &str) -> String {
        match self.node {
            NodeId::Plant if self.summed > 0 => format!("; {label} {:.6}", self.sum / self.summed as f64),
            _ => String::new(),
        }
    }

    /// The final line: steps, events (observer), and frames sent and received per channel.
    fn ended(&self, report: &NodeReport) -> String {
        let list = |counts: &std::collections::BTreeMap<Channel, proto::report::Count>| {
            let each: Vec<String> = counts
                .iter()
                .map(|(c, n)| format!("{} ({} bytes) on {c}", count(n.messages, "frame"), n.bytes))
                .collect();
            if each.is_empty() { "nothing".to_string() } else { each.join(", ") }
        };
        let events = match report.node {
            NodeId::Observer => {
                format!(", {}", count(report.sent.get(&Channel::Event).map_or(0, |c| c.messages), "event"))
            }
            _ => String::new(),
        };
        format!(
            "{} node ended after {} of {}{events}{}; sent {}; received {}",
            report.node.name(),
            count(report.steps, "step"),
            self.steps,
            self.mste("MSTE"),
            list(&report.sent),
            list(&report.received)
        )
    }
}

/// Without a launcher (nodes started by hand) nobody else removes the run's files: the node that
/// ends last does, once no other node of the run is alive (waiting at most `patience`).
fn clean_if_last(args: &NodeArgs, patience: Duration) {
    let Ok(scope) = RunScope::new(&args.run_id) else { return };
    let until = Instant::now() + patience;
    while scope.live_nodes() > 0 && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(2));
    }
    if scope.live_nodes() > 0 {
        return;
    }
    if let Err(e) = scope.cleanup() {
        tracing::warn!("cleaning up run {}: {e}", args.run_id);
    }
}
