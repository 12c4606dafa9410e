//! The launcher: starts the three node processes of one run where its [`Network`] puts them,
//! supervises them (tokio), forwards Ctrl-C and SIGTERM, enforces a per-run timeout, reaps every
//! child, removes the run's shared memory, and gathers the nodes' reports (and, on namespaced
//! hosts, what each host's interface carried), joining their row streams step by step.

use std::path::{Path, PathBuf};
use std::process::{ExitStatus, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use proto::NodeId;
use proto::report::NodeReport;
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::process::{Child, Command};
use tokio::signal::unix::{SignalKind, signal};
use tokio::sync::{mpsc, watch};

use crate::network::{Network, Placement};
use crate::pace::PaceArgs;
use crate::reports::MAX_REPORT;
use sim::joined::Timings;
use sim::links::Wire;
use sim::summary::Summed;
use sim::trace::Record;

/// How to run the three processes.
#[derive(Debug, Clone)]
pub struct LaunchOptions {
    /// The program whose `node <name>` subcommand runs a node (the `etcnet` binary itself).
    pub program: PathBuf,
    /// The resolved scenario, as TOML.
    pub scenario_toml: String,
    /// The pace every node is started with (a CPU list dealt out, one CPU per node).
    pub pace: PaceArgs,
    /// The transport and where the nodes run.
    pub network: Network,
    /// Zenoh: mutual TLS with credentials made for the run (in its private directory).
    pub tls: bool,
    /// The whole run is stopped after this long.
    pub timeout: Duration,
    /// The nodes record into this directory (`etcnet node --record-dir`).
    pub record_dir: Option<PathBuf>,
    /// Write the run's iceoryx2 config and say how to attach to the run live.
    pub live: bool,
    /// The run is a loop of a fleet whose medium arbitrates its events: its nodes begin at the
    /// fleet's go and the observer consults the fleet's arbiter (`etcnet node --medium`).
    pub medium: bool,
    /// A watcher of the run (`etcnet run --live`): the nodes begin once it has attached.
    pub watch: Option<Arc<dyn crate::watch::Watch>>,
}

/// What ties a loop to the rest of its fleet (`etcnet run --loops`, [`sim::fleet::processes`]).
#[derive(Debug, Clone)]
pub struct FleetLink {
    /// The loop's index in the fleet.
    pub index: usize,
    /// The fleet's stop: the index of the first loop that failed or was stopped. Every other
    /// loop stops when it is set (SIGTERM to its nodes), and so does the arbiter.
    pub stop: Arc<watch::Sender<Option<usize>>>,
    /// Set once the fleet's arbiter has closed its ports, which live in the loop's run: the
    /// loop's files are removed only then.
    pub released: watch::Receiver<bool>,
    /// Per loop, set once all its nodes have ended: the arbiter stops waiting for that loop.
    pub ended: Arc<[AtomicBool]>,
    /// Over Zenoh: the fleet's arbiter's endpoint, which the loop's nodes connect to for the
    /// medium's channels (`etcnet node --medium-connect`).
    pub arbiter: Option<String>,
}

impl FleetLink {
    /// This loop failed or was stopped: the fleet stops with it, unless another loop was first.
    pub fn raise(&self) {
        self.stop.send_if_modified(|first| match first {
            Some(_) => false,
            None => {
                *first = Some(self.index);
                true
            }
        });
    }
}

/// How one node ended.
#[derive(Debug, Clone)]
pub struct NodeEnd {
    pub node: NodeId,
    pub status: Option<ExitStatus>,
    /// The node's own report, if it wrote one.
    pub report: Option<NodeReport>,
    /// The last line it logged at error level, if any.
    pub last_error: Option<String>,
    /// The launcher killed it (it had not ended within the grace period).
    pub killed: bool,
}

impl NodeEnd {
    pub fn ok(&self) -> bool {
        self.status.is_some_and(|s| s.success())
    }

    /// "exited with code 1: <its error>", "killed by signal 9", ...
    pub fn how(&self) -> String {
        if self.killed {
            return "stopped answering and was killed by the launcher after the grace period".to_string();
        }
        use std::os::unix::process::ExitStatusExt;
        let status = match self.status {
            None => "could not be waited for".to_string(),
            Some(s) => match (s.code(), s.signal()) {
                (Some(c), _) => format!("exited with code {c}"),
                (None, Some(sig)) => format!("was killed by signal {sig}"),
                _ => s.to_string(),
            },
        };
        match self.report.as_ref().and_then(|r| r.error.clone()).or_else(|| self.last_error.clone()) {
            Some(e) => format!("{status}: {e}"),
            None => status,
        }
    }
}

/// A finished run.
#[derive(Debug)]
pub struct Launched {
    pub run_id: String,
    pub nodes: Vec<NodeEnd>,
    /// Set when the launcher stopped the run itself (signal, timeout).
    pub stopped: Option<String>,
    /// What the run left in shared memory after cleanup (should be nothing).
    pub leftovers: Vec<PathBuf>,
    /// On namespaced hosts: what each host's interface carried during the run.
    pub wire: Option<Vec<Wire>>,
    /// The joined trace, summed (empty unless all three nodes wrote their reports).
    pub trace: Summed,
    /// The plant's per-step timings (lock-step rounds, or real-time lateness).
    pub timings: Timings,
}

impl Launched {
    /// The node whose failure caused the others': the one that diverged first, if any did; else,
    /// of the nodes that failed, the first (in the order they ended) that blames no peer (it was
    /// killed, hung, or had an error of its own); else the first that failed. A peer that only
    /// noticed the failure ("X is not answering") is never named first while X itself failed.
    pub fn failure(&self) -> Option<&NodeEnd> {
        fn blames(n: &NodeEnd) -> &[NodeId] {
            n.report.as_ref().map_or(&[], |r| &r.blames)
        }
        let failed = || self.nodes.iter().filter(|n| !n.ok());
        let blamed = |n: &NodeEnd| self.nodes.iter().any(|m| blames(m).contains(&n.node));
        let diverged = |n: &&NodeEnd| n.report.as_ref().and_then(|r| r.diverged_at);
        failed()
            .filter(|n| diverged(n).is_some())
            .min_by_key(diverged)
            .or_else(|| failed().find(|n| blames(n).is_empty() && (blamed(n) || !n.killed)))
            .or_else(|| failed().find(|n| blames(n).is_empty()))
            .or_else(|| failed().next())
    }

    pub fn report(&self, node: NodeId) -> Option<&NodeReport> {
        self.nodes.iter().find(|n| n.node == node).and_then(|n| n.report.as_ref())
    }

    /// The reports the nodes wrote, in [`NodeId::ALL`] order.
    pub fn reports(&self) -> Vec<&NodeReport> {
        NodeId::ALL.iter().filter_map(|&n| self.report(n)).collect()
    }
}

/// The step at which `node` diverged, from the report it wrote in `dir` before it exited.
fn diverged_at(dir: &Path, node: NodeId) -> Option<u64> {
    let bytes = sim::files::read_limited(&dir.join(format!("{}.report", node.name())), MAX_REPORT).ok()?;
    NodeReport::from_bytes(&bytes).ok()?.diverged_at
}

/// A run id no other run on this machine has: pid and clock, within the transport's limit.
pub fn fresh_run_id() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("r{}-{:x}", std::process::id(), nanos & 0xff_ffff)
}

fn spawn(
    opts: &LaunchOptions,
    place: &Placement,
    node: NodeId,
    run_id: &str,
    dir: &Path,
    arbiter: Option<&str>,
) -> Result<Child> {
    let (program, prefix) = place.program(node).split_first().expect("a program");
    let mut cmd = Command::new(program);
    cmd.args(prefix)
        .arg("node")
        .arg(node.name())
        .arg("--scenario")
        .arg(dir.join("scenario.toml"))
        .args(["--run-id", run_id])
        .args(opts.pace.node_args(node))
        .args(place.flags(node))
        .arg("--out")
        .arg(dir)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .kill_on_drop(true);
    // If the launcher itself dies (even by kill -9), its nodes get SIGTERM and stop cleanly
    // (`ip netns exec` execs the node in its place, keeping this).
    // SAFETY: prctl is async-signal-safe and touches nothing of the parent's.
    unsafe {
        cmd.pre_exec(|| nix::sys::prctl::set_pdeathsig(Some(Signal::SIGTERM)).map_err(std::io::Error::from));
    }
    if std::env::var_os("RUST_LOG").is_none() {
        cmd.env("RUST_LOG", "warn");
    }
    if opts.medium {
        cmd.arg("--medium");
        if let Some(a) = arbiter {
            cmd.args(["--medium-connect", a]);
        }
    }
    if let Some(d) = &opts.record_dir {
        cmd.arg("--record-dir").arg(d);
    }
    if opts.watch.is_some() {
        cmd.arg("--go");
    }
    cmd.spawn().with_context(|| format!("cannot start the {node} ({})", opts.program.display()))
}

/// The loop that stopped the fleet, once one has; never without a fleet.
async fn first_stop(stop: Option<&mut watch::Receiver<Option<usize>>>) -> usize {
    match stop {
        Some(rx) => match rx.wait_for(Option::is_some).await {
            Ok(first) => first.unwrap_or_default(),
            Err(_) => std::future::pending().await,
        },
        None => std::future::pending().await,
    }
}

/// The next SIGINT or SIGTERM, as the run's stop reason says it.
async fn signalled(
    sigint: &mut tokio::signal::unix::Signal,
    sigterm: &mut tokio::signal::unix::Signal,
) -> &'static str {
    tokio::select! {
        _ = sigint.recv() => "interrupted (SIGINT)",
        _ = sigterm.recv() => "terminated (SIGTERM)",
    }
}

fn signal_all(pids: &[Option<u32>], sig: Signal) {
    for pid in pids.iter().flatten() {
        let _ = kill(Pid::from_raw(*pid as i32), sig);
    }
}

/// The file in a run's files directory that names the launcher ([`process_mark`]).
const LAUNCHER: &str = "launcher.pid";
/// The file in a run's files directory that names the nodes the launcher started, a line each.
const NODES: &str = "nodes.pid";

/// `pid start`: process `pid`'s id and its start time in clock ticks since boot
/// (`/proc/<pid>/stat` field 22), which tell it from a later process given the same id.
fn process_mark(pid: u32) -> Option<String> {
    transport::process::stat(pid).map(|s| format!("{pid} {}", s.start))
}

/// Whether the process that `mark` ([`process_mark`]) names still exists (a zombie not yet
/// reaped does); false if it names none.
fn exists(mark: &str) -> bool {
    let Some(pid) = mark.split_whitespace().next().and_then(|p| p.parse::<u32>().ok()) else {
        return false;
    };
    process_mark(pid).is_some_and(|now| now == mark.trim())
}

/// The process marks in file `name` of `dir`, a line each (none if it cannot be read).
fn marks(dir: &Path, name: &str) -> Vec<String> {
    let bytes = sim::files::read_limited(&dir.join(name), 4096).unwrap_or_default();
    String::from_utf8_lossy(&bytes).lines().map(str::to_string).collect()
}

/// Removes what runs whose launcher was killed (`kill -9`: no clean-up) left in the user's
/// runtime directory: a run's files directory whose [`LAUNCHER`] names a process that no longer
/// exists (none of that id, or one started at another time: ids are reused), once none of the
/// nodes it started ([`NODES`]) exists either (a node still ending writes its report there) and
/// none of the run's iceoryx2 nodes is alive; then the run's iceoryx2 files. Runs of nodes
/// started by hand have no launcher file and are never touched.
fn remove_stale_runs() {
    let Ok(runtime) = transport::iox2::runtime_dir() else { return };
    let Ok(entries) = std::fs::read_dir(&runtime) else { return };
    for dir in entries.flatten().map(|e| e.path()) {
        let Some(run_id) = dir.file_name().and_then(|n| n.to_str()).and_then(|n| n.strip_suffix(".run"))
        else {
            continue;
        };
        let launcher = marks(&dir, LAUNCHER);
        if launcher.is_empty()
            || launcher.iter().any(|m| exists(m))
            || marks(&dir, NODES).iter().any(|m| exists(m))
        {
            continue;
        }
        let Ok(scope) = transport::RunScope::new(run_id) else { continue };
        if scope.live_nodes() > 0 {
            continue;
        }
        tracing::info!("removing the files of run {run_id}, whose launcher is gone");
        let _ = scope.cleanup();
        let _ = std::fs::remove_dir_all(&dir);
    }
}

/// Runs the three nodes to their end. Each record of the joined trace goes to `each` as it is
/// read from the nodes' row streams (none is kept).
pub async fn launch(opts: &LaunchOptions, each: &mut dyn FnMut(&Record)) -> Result<Launched> {
    launch_run(opts, &fresh_run_id(), None, each).await
}

/// Runs the three nodes of run `run_id` to their end, `each` given every record of the joined
/// trace; as a loop of a fleet, stopped with it.
pub async fn launch_run(
    opts: &LaunchOptions,
    run_id: &str,
    fleet: Option<&FleetLink>,
    each: &mut dyn FnMut(&Record),
) -> Result<Launched> {
    launch_nodes(opts, run_id, fleet, false, each).await
}

/// Runs the observer and controller of a run whose plant node is started by someone else
/// (`etcnet run --plant external`: `etcnet node plant` by hand, or a plant written in Python,
/// `etcnet.serve_plant`), told on stderr how to join; the plant's report, which it writes into
/// the run's directory (`--out`), is waited for as its end.
pub async fn launch_external_plant(opts: &LaunchOptions, each: &mut dyn FnMut(&Record)) -> Result<Launched> {
    launch_nodes(opts, &fresh_run_id(), None, true, each).await
}

/// The plant of `etcnet run --plant external`: how long after its peers have ended its report
/// is waited for, beyond the peer timeout.
const EXTERNAL_GRACE: Duration = Duration::from_secs(5);

/// How the external plant ended, from the report it wrote into `dir` (waited for until
/// `deadline`): a code 0 or 1 as a node process's, or none if it wrote no report.
async fn external_end(dir: &Path, deadline: tokio::time::Instant) -> (Option<ExitStatus>, Option<String>) {
    use std::os::unix::process::ExitStatusExt;
    let path = dir.join(format!("{}.report", NodeId::Plant.name()));
    loop {
        let report =
            sim::files::read_limited(&path, MAX_REPORT).ok().and_then(|b| NodeReport::from_bytes(&b).ok());
        if let Some(r) = report {
            return (Some(ExitStatus::from_raw(if r.error.is_some() { 1 << 8 } else { 0 })), None);
        }
        if tokio::time::Instant::now() >= deadline {
            return (None, Some(format!("the external plant wrote no report into {}", dir.display())));
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

async fn launch_nodes(
    opts: &LaunchOptions,
    run_id: &str,
    fleet: Option<&FleetLink>,
    external_plant: bool,
    each: &mut dyn FnMut(&Record),
) -> Result<Launched> {
    let run_id = run_id.to_string();
    let scope = transport::RunScope::new(&run_id)?;
    // A fleet's loops share the hosts: each listens on a port of its own, and the fleet counts
    // the wire as a whole.
    let port = crate::netns::PORT + fleet.map_or(0, |f| f.index as u16);
    let mut place = opts.network.place(&opts.program, &run_id, port)?;
    let hosts = opts.network.hosts().filter(|_| fleet.is_none());
    let before = hosts.map(|h| h.snapshot()).transpose()?;
    // The run's files sit in its own directory inside the user's private runtime directory.
    remove_stale_runs();
    let dir = scope.files_dir()?;
    let me = process_mark(std::process::id()).context("reading this process's /proc/self/stat")?;
    std::fs::write(dir.join(LAUNCHER), me)?;
    if opts.tls {
        place.use_tls(&dir.join("tls"))?;
    }
    std::fs::write(dir.join("scenario.toml"), &opts.scenario_toml)?;
    if opts.live {
        crate::live::write_iceoryx2_config(&scope, &dir)?;
        eprintln!("{}", crate::live::hint(&run_id, opts.pace.clock, &dir));
        if let Some(eps) = &place.zenoh {
            let listen: Vec<String> = eps.iter().map(|e| e.listen.clone()).collect();
            eprintln!("{}", crate::live::zenoh_hint(&run_id, &listen));
        }
    }
    tracing::info!(run_id, "starting plant, observer and controller nodes");

    let (tx, mut rx) = mpsc::unbounded_channel::<(usize, Option<ExitStatus>, Option<String>)>();
    let mut pids = Vec::new();
    for (i, &node) in NodeId::ALL.iter().enumerate() {
        if external_plant && node == NodeId::Plant {
            pids.push(None);
            let (scenario, pace) = (dir.join("scenario.toml"), opts.pace.node_args(node).join(" "));
            eprintln!(
                "waiting for the plant of run {run_id}: start it with\n  etcnet node plant --scenario {} --run-id {run_id} {pace} --out {}\nor from Python\n  etcnet.serve_plant(plant, {:?}, run_id={run_id:?}, out={:?}, ...)",
                scenario.display(),
                dir.display(),
                scenario.display().to_string(),
                dir.display().to_string(),
            );
            continue;
        }
        let mut child =
            match spawn(opts, &place, node, &run_id, &dir, fleet.and_then(|f| f.arbiter.as_deref())) {
                Ok(c) => c,
                Err(e) => {
                    signal_all(&pids, Signal::SIGKILL);
                    return Err(e);
                }
            };
        pids.push(child.id());
        let stderr = child.stderr.take().expect("stderr is piped");
        let tx = tx.clone();
        let tag = fleet.map_or_else(|| node.name().to_string(), |f| format!("l{} {}", f.index, node.name()));
        tokio::spawn(async move {
            let mut lines = BufReader::new(stderr).lines();
            let mut last_error = None;
            while let Ok(Some(line)) = lines.next_line().await {
                if line.contains("ERROR") {
                    last_error = Some(line.clone());
                }
                eprintln!("[{tag}] {line}");
            }
            let status = child.wait().await.ok();
            let _ = tx.send((i, status, last_error));
        });
    }
    drop(tx);
    let nodes: Vec<String> = pids.iter().flatten().filter_map(|&p| process_mark(p)).collect();
    if let Err(e) = std::fs::write(dir.join(NODES), nodes.join("\n")) {
        signal_all(&pids, Signal::SIGKILL);
        return Err(anyhow::Error::from(e).context("writing the run's node list"));
    }
    // A watched run: the watcher attaches while the nodes wait for its go.
    let mut attached = opts.watch.clone().map(|w| {
        let (id, timeout) = (run_id.clone(), Duration::from_millis(opts.pace.peer_timeout_ms.max(10_000)));
        tokio::task::spawn_blocking(move || w.attach(&id, timeout))
    });

    let mut sigint = signal(SignalKind::interrupt())?;
    let mut sigterm = signal(SignalKind::terminate())?;
    let deadline = tokio::time::sleep(opts.timeout);
    tokio::pin!(deadline);
    // After the first failure or a stop, the others get this long to notice and end on their own.
    let grace = Duration::from_millis(opts.pace.peer_timeout_ms) + Duration::from_secs(2);
    let mut escalate: Option<std::pin::Pin<Box<tokio::time::Sleep>>> = None;
    let mut ends: Vec<(usize, Option<ExitStatus>, Option<String>)> = Vec::new();
    let mut killed: Vec<bool> = vec![false; NodeId::ALL.len()];
    let mut stopped = None;
    let mut signals = 0;
    let mut fleet_stop = fleet.map(|f| f.stop.subscribe());
    // A loop of a fleet that diverged ends alone: a divergence is the scheme's outcome, not a
    // fault of the fleet, so the other loops go on (as in `etcnet fleet`).
    let mut diverged = false;
    let raise = |diverged: bool| {
        if let Some(f) = fleet.filter(|_| !diverged) {
            f.raise();
        }
    };
    let spawned = NodeId::ALL.len() - usize::from(external_plant);
    while ends.len() < spawned {
        tokio::select! {
            end = rx.recv() => match end {
                Some(end) => {
                    let failed = !end.1.is_some_and(|s| s.success());
                    pids[end.0] = None;
                    if failed && fleet.is_some() && !diverged && diverged_at(&dir, NodeId::ALL[end.0]).is_some() {
                        diverged = true;
                        signal_all(&pids, Signal::SIGTERM);
                    }
                    ends.push(end);
                    // The one rule of the run's end: a connected node ends by itself once a
                    // peer has ended (it sees the peer's process go, or its last word), so at
                    // the first failure only the nodes still connecting, which may wait for a
                    // peer that will never come, are told to stop (SIGUSR1 stops nothing else).
                    if failed && escalate.is_none() {
                        signal_all(&pids, Signal::SIGUSR1);
                        escalate = Some(Box::pin(tokio::time::sleep(grace)));
                    }
                }
                None => break,
            },
            first = first_stop(fleet_stop.as_mut()), if stopped.is_none() && escalate.is_none() => {
                stopped = Some(format!("was stopped with its fleet (loop {first} failed or was stopped)"));
                signal_all(&pids, Signal::SIGTERM);
                escalate = Some(Box::pin(tokio::time::sleep(grace)));
            }
            why = signalled(&mut sigint, &mut sigterm) => {
                signals += 1;
                // A fleet's loops each hear the signal: the first loop says it for all.
                let say = fleet.is_none_or(|f| f.index == 0);
                if signals == 1 {
                    if say {
                        eprintln!("run {run_id} {why}: stopping its nodes (a second signal kills them at once)");
                    }
                    stopped.get_or_insert_with(|| why.to_string());
                    raise(false);
                    signal_all(&pids, Signal::SIGTERM);
                    escalate.get_or_insert_with(|| Box::pin(tokio::time::sleep(grace)));
                } else if signals == 2 {
                    if say {
                        eprintln!("run {run_id}: a second signal: killing the nodes still running");
                    }
                    stopped = stopped.map(|s| format!("{s}; a second signal killed the nodes still running"));
                    signal_all(&pids, Signal::SIGKILL);
                    escalate = None;
                }
            }
            _ = &mut deadline, if stopped.is_none() => {
                stopped = Some(format!("timed out after {:.0?}", opts.timeout));
                raise(false);
                signal_all(&pids, Signal::SIGTERM);
                escalate.get_or_insert_with(|| Box::pin(tokio::time::sleep(grace)));
            }
            r = async { attached.as_mut().expect("guarded").await }, if attached.is_some() => {
                attached = None;
                if let Err(e) = r.map_err(anyhow::Error::from).and_then(|r| r) {
                    stopped.get_or_insert_with(|| format!("could not be watched: {e:#}"));
                    signal_all(&pids, Signal::SIGTERM);
                    escalate.get_or_insert_with(|| Box::pin(tokio::time::sleep(grace)));
                }
            }
            _ = async { escalate.as_mut().expect("guarded").await }, if escalate.is_some() => {
                tracing::warn!("nodes still running after the grace period: killing them");
                for (i, pid) in pids.iter().enumerate() {
                    killed[i] |= pid.is_some();
                }
                signal_all(&pids, Signal::SIGKILL);
                escalate = None;
            }
        }
    }

    // A failed loop stops its fleet unless it diverged, which is known once all its nodes have
    // ended: the node that diverged may end after the peers its last word ended.
    if ends.iter().any(|e| !e.1.is_some_and(|s| s.success())) {
        raise(diverged);
    }
    if external_plant {
        let deadline =
            tokio::time::Instant::now() + Duration::from_millis(opts.pace.peer_timeout_ms) + EXTERNAL_GRACE;
        let (status, last_error) = external_end(&dir, deadline).await;
        ends.insert(0, (0, status, last_error));
    }
    let wire = hosts.zip(before).and_then(|(hosts, before)| match hosts.snapshot() {
        Ok(after) => Some(hosts.wire(&before, &after)),
        Err(e) => {
            tracing::warn!("run {run_id}: {e}");
            None
        }
    });
    if let Some(f) = fleet {
        f.ended[f.index].store(true, Ordering::Release);
        // A closed channel means the arbiter is gone too.
        let _ = f.released.clone().wait_for(|&released| released).await;
    }
    if let Some(w) = &opts.watch {
        w.detach();
    }
    let cleanup = scope.cleanup();
    let leftovers = scope.leftovers();
    if let Err(e) = cleanup {
        tracing::warn!("cleaning up run {run_id}: {e}");
    }
    let nodes: Vec<NodeEnd> = ends
        .into_iter()
        .map(|(i, status, last_error)| NodeEnd {
            node: NodeId::ALL[i],
            status,
            report: sim::files::read_limited(
                &dir.join(format!("{}.report", NodeId::ALL[i].name())),
                MAX_REPORT,
            )
            .ok()
            .and_then(|b| NodeReport::from_bytes(&b).ok()),
            last_error,
            killed: killed[i],
        })
        .collect();
    let (trace, timings) = join_streams(&dir, &nodes, each);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(Launched { run_id, nodes, stopped, leftovers, wire, trace, timings })
}

/// The nodes' row streams in `dir`, joined into `each` and summed, once all three nodes wrote
/// their reports (a node that did not has no complete stream), with the plant's timings.
fn join_streams(dir: &Path, nodes: &[NodeEnd], each: &mut dyn FnMut(&Record)) -> (Summed, Timings) {
    let mut summed = Summed::default();
    if nodes.iter().filter(|n| n.report.is_some()).count() < NodeId::ALL.len() {
        return (summed, Timings::default());
    }
    let mut streams = match crate::stream::Streams::open(dir) {
        Ok(s) => s,
        Err(e) => {
            tracing::warn!("{e}");
            return (summed, Timings::default());
        }
    };
    for r in streams.by_ref() {
        summed.add(&r);
        each(&r);
    }
    let (timings, broken) = streams.timings();
    if let Some(e) = broken {
        tracing::warn!("{e}");
    }
    (summed, timings)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_process_mark_ends_with_its_process_and_is_not_a_later_one_of_the_same_id() {
        let me = process_mark(std::process::id()).unwrap();
        assert!(exists(&me));
        // The same id, another start time: a later process given this one's id.
        let pid = me.split_whitespace().next().unwrap();
        assert!(!exists(&format!("{pid} 1")));
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let mark = process_mark(child.id()).unwrap();
        child.wait().unwrap();
        assert!(!exists(&mark));
        assert!(!exists("not a process"));
    }

    #[test]
    fn a_killed_launchers_files_wait_for_the_nodes_it_started_to_end() {
        let dead = {
            let mut child = std::process::Command::new("true").spawn().unwrap();
            let mark = process_mark(child.id()).unwrap();
            child.wait().unwrap();
            mark
        };
        let run_id = format!("r{}-5a1e00", std::process::id());
        let dir = transport::RunScope::new(&run_id).unwrap().files_dir().unwrap();
        std::fs::write(dir.join(LAUNCHER), &dead).unwrap();
        // A node still ending (this process stands in for it).
        std::fs::write(dir.join(NODES), format!("{dead}\n{}", process_mark(std::process::id()).unwrap()))
            .unwrap();
        remove_stale_runs();
        assert!(dir.join(LAUNCHER).exists(), "removed while a node of the run was still there");
        std::fs::write(dir.join(NODES), &dead).unwrap();
        remove_stale_runs();
        assert!(!dir.exists(), "{} outlived its launcher and nodes", dir.display());
    }
}
