//! The launcher: starts the three node processes of one run where its [`Network`] puts them,
//! supervises them (tokio), forwards Ctrl-C and SIGTERM, enforces a per-run timeout, reaps every
//! child, removes the run's shared memory, and gathers the nodes' reports (and, on namespaced
//! hosts, what each host's interface carried).

use std::path::{Path, PathBuf};
use std::process::{ExitStatus, Stdio};
use std::time::Duration;

use anyhow::{Context, Result};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use proto::{Clock, NodeId};
use proto::report::NodeReport;
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::process::{Child, Command};
use tokio::signal::unix::{SignalKind, signal};
use tokio::sync::mpsc;

use crate::netns::Wire;
use crate::network::{Network, Placement};

/// How to run the three processes.
#[derive(Debug, Clone)]
pub struct LaunchOptions {
    /// The program whose `node <name>` subcommand runs a node (the `etcnet` binary itself).
    pub program: PathBuf,
    /// The resolved scenario, as TOML.
    pub scenario_toml: String,
    pub clock: Clock,
    pub period_ms: f64,
    /// The controller's offset inside the period, as a fraction of it.
    pub offset: f64,
    pub peer_timeout_ms: u64,
    pub busy_poll: bool,
    /// The transport and where the nodes run.
    pub network: Network,
    /// The whole run is stopped after this long.
    pub timeout: Duration,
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
}

impl NodeEnd {
    pub fn ok(&self) -> bool {
        self.status.is_some_and(|s| s.success())
    }

    /// "exited with code 1: <its error>", "killed by signal 9", ...
    pub fn how(&self) -> String {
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
}

impl Launched {
    /// The node that failed first, by the order the launcher saw them end.
    pub fn failure(&self) -> Option<&NodeEnd> {
        self.nodes.iter().find(|n| !n.ok())
    }

    pub fn report(&self, node: NodeId) -> Option<&NodeReport> {
        self.nodes.iter().find(|n| n.node == node).and_then(|n| n.report.as_ref())
    }
}

/// A run id no other run on this machine has: pid and clock, within the transport's limit.
pub fn fresh_run_id() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("r{}-{:x}", std::process::id(), nanos & 0xff_ffff)
}

fn spawn(opts: &LaunchOptions, place: &Placement, node: NodeId, run_id: &str, dir: &Path) -> Result<Child> {
    let (program, prefix) = place.program(node).split_first().expect("a program");
    let mut cmd = Command::new(program);
    cmd.args(prefix)
        .arg("node")
        .arg(node.name())
        .arg("--scenario")
        .arg(dir.join("scenario.toml"))
        .args(["--run-id", run_id])
        .args(["--clock", match opts.clock {
            Clock::Lockstep => "lockstep",
            Clock::Realtime => "realtime",
        }])
        .args(["--period-ms", &opts.period_ms.to_string()])
        .args(["--offset", &opts.offset.to_string()])
        .args(["--peer-timeout-ms", &opts.peer_timeout_ms.to_string()])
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
        cmd.pre_exec(|| {
            nix::sys::prctl::set_pdeathsig(Some(Signal::SIGTERM)).map_err(std::io::Error::from)
        });
    }
    if std::env::var_os("RUST_LOG").is_none() {
        cmd.env("RUST_LOG", "warn");
    }
    if opts.busy_poll {
        cmd.arg("--busy-poll");
    }
    cmd.spawn().with_context(|| format!("cannot start the {node} ({})", opts.program.display()))
}

fn signal_all(pids: &[Option<u32>], sig: Signal) {
    for pid in pids.iter().flatten() {
        let _ = kill(Pid::from_raw(*pid as i32), sig);
    }
}

/// Runs the three nodes to their end.
pub async fn launch(opts: &LaunchOptions) -> Result<Launched> {
    let run_id = fresh_run_id();
    let scope = transport::RunScope::new(&run_id)?;
    let place = opts.network.place(&opts.program, &run_id)?;
    let before = opts.network.hosts().map(|h| h.snapshot()).transpose()?;
    let dir = std::env::temp_dir().join(format!("etcnet-{run_id}"));
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    std::fs::write(dir.join("scenario.toml"), &opts.scenario_toml)?;
    tracing::info!(run_id, "starting plant, observer and controller nodes");

    let (tx, mut rx) = mpsc::unbounded_channel::<(usize, Option<ExitStatus>, Option<String>)>();
    let mut pids = Vec::new();
    for (i, &node) in NodeId::ALL.iter().enumerate() {
        let mut child = match spawn(opts, &place, node, &run_id, &dir) {
            Ok(c) => c,
            Err(e) => {
                signal_all(&pids, Signal::SIGKILL);
                return Err(e);
            }
        };
        pids.push(child.id());
        let stderr = child.stderr.take().expect("stderr is piped");
        let tx = tx.clone();
        tokio::spawn(async move {
            let mut lines = BufReader::new(stderr).lines();
            let mut last_error = None;
            while let Ok(Some(line)) = lines.next_line().await {
                if line.contains("ERROR") {
                    last_error = Some(line.clone());
                }
                eprintln!("[{}] {line}", NodeId::ALL[i].name());
            }
            let status = child.wait().await.ok();
            let _ = tx.send((i, status, last_error));
        });
    }
    drop(tx);

    let mut sigint = signal(SignalKind::interrupt())?;
    let mut sigterm = signal(SignalKind::terminate())?;
    let deadline = tokio::time::sleep(opts.timeout);
    tokio::pin!(deadline);
    // After the first failure or a stop, the others get this long to notice and end on their own.
    let grace = Duration::from_millis(opts.peer_timeout_ms) + Duration::from_secs(2);
    let mut escalate: Option<std::pin::Pin<Box<tokio::time::Sleep>>> = None;
    let mut ends: Vec<(usize, Option<ExitStatus>, Option<String>)> = Vec::new();
    let mut stopped = None;
    while ends.len() < NodeId::ALL.len() {
        tokio::select! {
            end = rx.recv() => match end {
                Some(end) => {
                    let failed = !end.1.is_some_and(|s| s.success());
                    pids[end.0] = None;
                    ends.push(end);
                    if failed && escalate.is_none() {
                        escalate = Some(Box::pin(tokio::time::sleep(grace)));
                    }
                }
                None => break,
            },
            _ = sigint.recv() => {
                stopped.get_or_insert_with(|| "interrupted (SIGINT)".to_string());
                signal_all(&pids, Signal::SIGTERM);
                escalate.get_or_insert_with(|| Box::pin(tokio::time::sleep(grace)));
            }
            _ = sigterm.recv() => {
                stopped.get_or_insert_with(|| "terminated (SIGTERM)".to_string());
                signal_all(&pids, Signal::SIGTERM);
                escalate.get_or_insert_with(|| Box::pin(tokio::time::sleep(grace)));
            }
            _ = &mut deadline, if stopped.is_none() => {
                stopped = Some(format!("timed out after {:.0?}", opts.timeout));
                signal_all(&pids, Signal::SIGTERM);
                escalate.get_or_insert_with(|| Box::pin(tokio::time::sleep(grace)));
            }
            _ = async { escalate.as_mut().expect("guarded").await }, if escalate.is_some() => {
                tracing::warn!("nodes still running after the grace period: killing them");
                signal_all(&pids, Signal::SIGKILL);
                escalate = None;
            }
        }
    }

    let wire = opts.network.hosts().zip(before).and_then(|(hosts, before)| match hosts.snapshot() {
        Ok(after) => Some(hosts.wire(&before, &after)),
        Err(e) => {
            tracing::warn!("run {run_id}: {e}");
            None
        }
    });
    let cleanup = scope.cleanup();
    let leftovers = scope.leftovers();
    if let Err(e) = cleanup {
        tracing::warn!("cleaning up run {run_id}: {e}");
    }
    let nodes = ends
        .into_iter()
        .map(|(i, status, last_error)| NodeEnd {
            node: NodeId::ALL[i],
            status,
            report: std::fs::read(dir.join(format!("{}.report", NodeId::ALL[i].name())))
                .ok()
                .and_then(|b| NodeReport::from_bytes(&b).ok()),
            last_error,
        })
        .collect();
    let _ = std::fs::remove_dir_all(&dir);
    Ok(Launched { run_id, nodes, stopped, leftovers, wire })
}
