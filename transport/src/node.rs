//! What the three node binaries share: their arguments, logging, typed inboxes and outboxes
//! over the run's channels, peer-loss detection, and the report each leaves behind.

use std::marker::PhantomData;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, LazyLock};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use proto::codec::{self, Message};
use proto::report::{Count, NodeReport};
use proto::{Channel, Clock, Override, Scenario, ScenarioError};

use crate::{Error, Publisher, RunScope, Subscriber, Transport, Wait};

/// The arguments every node takes. The launcher passes them all; by hand, only `--run-id` is
/// needed (and the same `--scenario` and `--set` for all three).
#[derive(clap::Args, Debug, Clone)]
pub struct NodeArgs {
    /// A shipped scenario's name or a path to a .toml file.
    #[arg(long, default_value = "paper")]
    pub scenario: String,
    /// Override a scenario key, e.g. trigger.kmax=3.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<Override>,
    /// The run's id: the three nodes of one run share it, and no other run may.
    #[arg(long)]
    pub run_id: String,
    /// lockstep (deterministic) or realtime (the plant samples on the wall clock).
    #[arg(long, default_value = "lockstep")]
    pub clock: Clock,
    /// The sampling period in real-time mode, in milliseconds.
    #[arg(long, default_value_t = 10.0)]
    pub period_ms: f64,
    /// A peer silent for this long is taken as lost, in milliseconds.
    #[arg(long, default_value_t = 1000)]
    pub peer_timeout_ms: u64,
    /// How long to wait for the other nodes to come up, in milliseconds.
    #[arg(long, default_value_t = 30000)]
    pub connect_timeout_ms: u64,
    /// Busy-poll for messages instead of sleeping on a wake-up event.
    #[arg(long)]
    pub busy_poll: bool,
    /// Write this node's report (counts, timings, its part of the trace) into this directory.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

impl NodeArgs {
    pub fn peer_timeout(&self) -> Duration {
        Duration::from_millis(self.peer_timeout_ms)
    }
    pub fn connect_timeout(&self) -> Duration {
        Duration::from_millis(self.connect_timeout_ms)
    }
    pub fn period(&self) -> Duration {
        Duration::from_secs_f64(self.period_ms / 1000.0)
    }
    fn wait(&self) -> Wait {
        if self.busy_poll { Wait::BusyPoll } else { Wait::Blocking }
    }
}

/// Why a node stopped early.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("bad argument: {0}")]
    Argument(String),
    #[error(transparent)]
    Transport(#[from] Error),
    #[error("{peer} is not answering: no {channel} message for step {step} within {waited:.1?}")]
    PeerLost { peer: &'static str, channel: &'static str, step: u64, waited: Duration },
    #[error("{peer} is out of step: expected its {channel} message for step {want}, got step {got}")]
    OutOfStep { peer: &'static str, channel: &'static str, want: u64, got: u64 },
    #[error("diverged at step {k}: {signal} = {value}")]
    Diverged { k: u64, signal: String, value: f64 },
    #[error("cannot write the report: {0}")]
    Report(std::io::Error),
    #[error("stopped by a signal at step {step}")]
    Stopped { step: u64 },
}

impl NodeError {
    /// 2 for bad input, 1 for everything else.
    pub fn exit_code(&self) -> u8 {
        match self {
            NodeError::Scenario(_) | NodeError::Argument(_) => 2,
            _ => 1,
        }
    }
}

/// Set by SIGTERM or SIGINT (see [`init_logging`]): the node ends at its next wait, cleanly.
static STOP: LazyLock<Arc<AtomicBool>> = LazyLock::new(|| Arc::new(AtomicBool::new(false)));

/// How long a wait runs before it looks at the stop flag again.
const STOP_POLL: Duration = Duration::from_millis(50);

/// Fails with [`NodeError::Stopped`] once a stop signal has arrived.
pub fn check_stop(step: u64) -> Result<(), NodeError> {
    if STOP.load(Ordering::Relaxed) { Err(NodeError::Stopped { step }) } else { Ok(()) }
}

/// Retries `wait` in slices of [`STOP_POLL`] until it succeeds, `timeout` passes (its last
/// error) or a stop signal arrives.
fn until_stopped(
    timeout: Duration,
    mut wait: impl FnMut(Duration) -> Result<(), Error>,
) -> Result<(), NodeError> {
    let until = Instant::now() + timeout;
    loop {
        check_stop(0)?;
        let remaining = until.saturating_duration_since(Instant::now());
        match wait(remaining.min(STOP_POLL)) {
            Ok(()) => return Ok(()),
            Err(Error::PeersMissing { .. }) if !remaining.is_zero() => {}
            Err(e) => return Err(e.into()),
        }
    }
}

/// Fails with [`NodeError::Diverged`] on the first non-finite or too large value.
pub fn check_finite(k: u64, named: impl IntoIterator<Item = (String, f64)>) -> Result<(), NodeError> {
    match proto::divergence::first(named) {
        Some((signal, value)) => Err(NodeError::Diverged { k, signal, value }),
        None => Ok(()),
    }
}

/// A node's open transport and scenario.
pub struct Node {
    pub name: &'static str,
    pub args: NodeArgs,
    pub scenario: Scenario,
    transport: Transport,
}

impl Node {
    /// Loads the scenario and joins the run.
    pub fn open(name: &'static str, args: NodeArgs) -> Result<Self, NodeError> {
        let scenario = Scenario::load(&args.scenario, &args.set)?;
        if !(args.period_ms > 0.0 && args.period_ms.is_finite()) {
            return Err(NodeError::Argument(format!("--period-ms must be > 0, got {}", args.period_ms)));
        }
        if args.clock == Clock::Realtime && args.period() >= args.peer_timeout() {
            return Err(NodeError::Argument(format!(
                "--period-ms {} must be shorter than --peer-timeout-ms {}",
                args.period_ms, args.peer_timeout_ms
            )));
        }
        let scope = RunScope::new(&args.run_id)?;
        let transport = Transport::open(&scope, &format!("{name}-node"))?;
        Ok(Self { name, args, scenario, transport })
    }

    /// This node's publisher on `channel`, waiting until its subscribers are there.
    pub fn outbox<M: Message>(&self, channel: Channel) -> Result<Outbox<M>, NodeError> {
        let publisher = self.transport.publisher(channel.service(), codec::MAX_FRAME)?;
        Ok(Outbox { channel, publisher, kind: PhantomData })
    }

    /// This node's subscriber on `channel`, whose publisher is `peer`.
    pub fn inbox<M: Message>(&self, channel: Channel, peer: &'static str) -> Result<Inbox<M>, NodeError> {
        let subscriber = self.transport.subscriber(channel.service(), codec::MAX_FRAME, self.args.wait())?;
        Ok(Inbox { channel, peer, n: self.scenario.n, subscriber, rejected: 0, kind: PhantomData })
    }
}

/// Typed sending end of a channel.
pub struct Outbox<M> {
    channel: Channel,
    publisher: Publisher,
    kind: PhantomData<M>,
}

impl<M: Message> Outbox<M> {
    pub fn send(&mut self, m: &M) -> Result<(), NodeError> {
        let reached = self.publisher.send(&codec::encode(m))?;
        let want = self.channel.subscribers();
        if reached < want {
            tracing::warn!(channel = self.channel.service(), "a frame reached {reached} of {want} subscribers");
        }
        Ok(())
    }

    /// Waits until the channel's subscribers are connected.
    pub fn connect(&mut self, timeout: Duration) -> Result<(), NodeError> {
        let want = self.channel.subscribers();
        until_stopped(timeout, |slice| self.publisher.wait_for_subscribers(want, slice))
    }

    /// Waits (up to `timeout`) until every subscriber has left, so that the last message is
    /// not lost with this publisher's memory.
    pub fn linger(&self, timeout: Duration) {
        let until = Instant::now() + timeout;
        while self.publisher.subscribers() > 0 && Instant::now() < until {
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    pub fn count(&self, report: &mut NodeReport) {
        let c = self.publisher.counters();
        report.sent.insert(self.channel, Count { messages: c.messages, bytes: c.bytes });
    }
}

/// Typed receiving end of a channel: frames that fail to decode are counted and skipped.
pub struct Inbox<M> {
    channel: Channel,
    peer: &'static str,
    n: usize,
    subscriber: Subscriber,
    rejected: u64,
    kind: PhantomData<M>,
}

impl<M: Message> Inbox<M> {
    /// Waits until the publisher is connected.
    pub fn connect(&mut self, timeout: Duration) -> Result<(), NodeError> {
        until_stopped(timeout, |slice| self.subscriber.wait_for_publisher(slice))
    }

    fn decode(&mut self, frame: Vec<u8>) -> Option<M> {
        match codec::decode::<M>(&frame, self.n) {
            Ok(m) => Some(m),
            Err(e) => {
                self.rejected += 1;
                tracing::warn!(channel = self.channel.service(), "rejected a frame: {e}");
                None
            }
        }
    }

    /// The next well-formed message, waiting up to `timeout` for it; `step` names the step it
    /// is for in the error if the peer stays silent.
    pub fn recv(&mut self, timeout: Duration, step: u64) -> Result<M, NodeError> {
        let until = Instant::now() + timeout;
        loop {
            check_stop(step)?;
            let remaining = until.saturating_duration_since(Instant::now());
            match self.subscriber.recv_timeout(remaining.min(STOP_POLL))? {
                Some(frame) => {
                    if let Some(m) = self.decode(frame) {
                        return Ok(m);
                    }
                }
                None if !remaining.is_zero() => {}
                None => {
                    return Err(NodeError::PeerLost {
                        peer: self.peer,
                        channel: self.channel.service(),
                        step,
                        waited: timeout,
                    });
                }
            }
        }
    }

    /// The next well-formed message if one is queued.
    pub fn try_recv(&mut self) -> Result<Option<M>, NodeError> {
        while let Some(frame) = self.subscriber.try_recv()? {
            if let Some(m) = self.decode(frame) {
                return Ok(Some(m));
            }
        }
        Ok(None)
    }

    /// Fails unless `got` is `want`.
    pub fn expect_step(&self, want: u64, got: u64) -> Result<(), NodeError> {
        if want == got {
            Ok(())
        } else {
            Err(NodeError::OutOfStep { peer: self.peer, channel: self.channel.service(), want, got })
        }
    }

    pub fn count(&self, report: &mut NodeReport) {
        let c = self.subscriber.counters();
        report.received.insert(self.channel, Count { messages: c.messages, bytes: c.bytes });
        report.rejected.insert(self.channel, self.rejected);
    }
}

/// Logs to stderr, filtered by `RUST_LOG` (default `info`), and turns SIGTERM and SIGINT into
/// a clean stop: the node ends at its next wait with [`NodeError::Stopped`], writes its report
/// and, if it is the last of its run, removes the run's files. A second signal terminates at once.
fn init_logging() {
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        // The first signal sets the flag; a second one terminates at once.
        let installed = signal_hook::flag::register_conditional_default(sig, Arc::clone(&STOP))
            .and_then(|_| signal_hook::flag::register(sig, Arc::clone(&STOP)));
        if let Err(e) = installed {
            eprintln!("cannot install the handler of signal {sig}: {e}");
        }
    }
    crate::quiet_iceoryx_logs();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    use std::io::IsTerminal;
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_target(false)
        // The launcher reads the logs through a pipe; if it is gone, a node must still end
        // cleanly rather than panic on "failed printing to stderr".
        .log_internal_errors(false)
        .init();
}

/// A node process from start to end: logging and signals, `run` (which fills `report`), then the
/// error if any, the report in `--out`, the run's cleanup if this node is its last, and the
/// exit code.
pub fn main(
    args: NodeArgs,
    mut report: NodeReport,
    run: impl FnOnce(&NodeArgs, &mut NodeReport) -> Result<(), NodeError>,
) -> ExitCode {
    init_logging();
    let result = run(&args, &mut report);
    finish(&args, report, result)
}

/// Ends a node: records the error, writes the report to `--out`, and returns the exit code.
fn finish(args: &NodeArgs, mut report: NodeReport, result: Result<(), NodeError>) -> ExitCode {
    let code = match &result {
        Ok(()) => 0,
        Err(e) => {
            tracing::error!("{} node: {e}", report.node);
            report.error = Some(e.to_string());
            e.exit_code()
        }
    };
    clean_if_last(args);
    if let Some(dir) = &args.out {
        let path = dir.join(format!("{}.report", report.node));
        if let Err(e) = std::fs::write(&path, report.to_bytes()) {
            tracing::error!("cannot write {}: {}", path.display(), NodeError::Report(e));
            return ExitCode::from(1);
        }
    }
    ExitCode::from(code)
}

/// Without a launcher (nodes started by hand) nobody else removes the run's files: the node that
/// ends last does, once no other node of the run is alive (waiting at most the peer timeout).
fn clean_if_last(args: &NodeArgs) {
    let Ok(scope) = RunScope::new(&args.run_id) else { return };
    let until = Instant::now() + args.peer_timeout();
    while scope.live_nodes() > 0 && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(2));
    }
    let alive = scope.live_nodes();
    tracing::debug!(alive, "nodes of run {} still alive at exit", args.run_id);
    if alive > 0 {
        return;
    }
    if let Err(e) = scope.cleanup() {
        tracing::warn!("cleaning up run {}: {e}", args.run_id);
    }
}
