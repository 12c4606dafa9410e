//! `etcnet run` and the hidden `etcnet node`: the three-process system from the command line.

use std::sync::Arc;
use std::time::Duration;

use anyhow::anyhow;
use clap::Parser;
use launch::launcher::{LaunchOptions, Launched, fresh_run_id, launch};
use launch::netns::tbf::{LinkRate, MIN_BURST, parse_link_rate};
use launch::network::Network;
use launch::node::Backend;
use proto::report::NodeReport;
use proto::{Clock, NodeId, Pattern, Scenario};
use sim::joined::{
    Baseline, RunSummary, Savings, Timing, WireSavings, clocks, late_outputs, pacing, table, timing,
};
use sim::links::{event_link, links};
use sim::summary::{Figures, tracking_warning};
use sim::trace::{self, Record};

use crate::cli::common::{Failure, OutputArgs, ScenarioArgs, write_json};
use crate::cli::pace::PaceFlags;

mod fleet;

/// The scenario `etcnet run` uses by default: one that tracks under the networked pattern.
pub const DEFAULT_SCENARIO: &str = "paper_kmax";

#[derive(Parser)]
pub struct RunArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    #[command(flatten)]
    pace: PaceFlags,
    /// Stop each run (the event-triggered one, then its baseline) after this many seconds
    /// (default: generous for the scenario and clock).
    #[arg(long)]
    timeout_s: Option<f64>,
    /// Skip the time-triggered baseline run (then no savings are measured).
    #[arg(long)]
    no_baseline: bool,
    /// `external`: start only the observer and controller, and wait for a plant node started
    /// by someone else (`etcnet node plant`, or a plant written in Python: `etcnet.serve_plant`,
    /// docs/PYTHON.md), told on stderr the run's id and directory to join with. No baseline.
    #[arg(long, value_enum, default_value_t = PlantArg::Builtin, conflicts_with_all = ["loops", "record"])]
    plant: PlantArg,
    /// Record every frame of the (event-triggered) run, with its send and receive times, into
    /// this MCAP file (see `etcnet replay` and `etcnet inspect`).
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<std::path::PathBuf>,
    /// The transport between the nodes: iceoryx2 (shared memory) or zenoh (TCP; the cargo
    /// feature `zenoh`).
    #[arg(long, default_value_t = Backend::Iceoryx2)]
    transport: Backend,
    /// Where the nodes run: all on this host (zenoh: over loopback), or, with zenoh, each in its
    /// own network namespace made for the run (root only; both runs on the same hosts).
    #[arg(long, value_enum, default_value_t = Hosts::Local)]
    hosts: Hosts,
    /// With --hosts netns: limit what each host sends to RATE, e.g. 2mbit or 500kbit (a token
    /// bucket on its interface, `tc ... tbf`); HOST=RATE limits that host's only (repeatable;
    /// docs/NETWORK.md).
    #[arg(long, value_name = "[HOST=]RATE", value_parser = parse_link_rate)]
    link_rate: Vec<LinkRate>,
    /// With --link-rate: the bucket's burst in bytes [default: 10 ms at the rate, at least 3028].
    #[arg(long, value_name = "BYTES")]
    link_burst: Option<u64>,
    /// Zenoh: mutual TLS between the nodes, with an authority and certificates made for the run
    /// (see `etcnet certs` for nodes started by hand).
    #[arg(long)]
    tls: bool,
    #[command(flatten)]
    out: OutputArgs,
    #[command(flatten)]
    live: crate::cli::view::LiveFlags,
    /// Run this many loops, three processes each, whose event links share the scenario's
    /// [medium] (frames per step in lock-step, per second in real time; iceoryx2, or zenoh in
    /// lock-step, with --hosts netns the loops share --host-count hosts; the arbiter runs in
    /// this process; docs/FLEET.md): prints each loop and what `etcnet fleet` prints; --trace
    /// FILE and --record FILE write FILE-l<i> per loop.
    #[arg(long, value_name = "M")]
    loops: Option<usize>,
    /// With --loops: spread a scenario key over the loops, as `etcnet fleet --vary` does.
    #[arg(long = "vary", value_name = "KEY=SPEC", requires = "loops")]
    vary: Vec<sim::fleet::Vary>,
    /// With --loops: the seed of the --vary uniform(A,B) draws [default: 0].
    #[arg(long, requires = "loops")]
    seed: Option<u64>,
    /// With --loops and --hosts netns: spread the loops' nodes over this many namespaced hosts,
    /// 1 to 3M [default: 3]: loop i's plant, observer and controller on hosts 3i, 3i+1, 3i+2
    /// (mod H), so that with H >= 3 each loop's links cross hosts (docs/FLEET.md).
    #[arg(long, value_name = "H", requires = "loops")]
    host_count: Option<usize>,
}

/// `etcnet run --plant`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PlantArg {
    /// The scenario's built-in plant model, as a node process of its own.
    Builtin,
    /// A plant node started by someone else, which the run waits for.
    External,
}

/// `etcnet run --hosts`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Hosts {
    Local,
    Netns,
}

/// The launcher's [`Network`] for the flags; namespaces are made here (exit 2 if they cannot be).
fn network(args: &RunArgs) -> Result<Network, Failure> {
    args.transport.check_built().map_err(|e| Failure::input(anyhow!(e)))?;
    check_wire(args)?;
    if let (Some(_), Some(cpus)) = (args.pace.rt_priority, &args.pace.cpus) {
        let mut distinct = cpus.0.clone();
        distinct.sort_unstable();
        distinct.dedup();
        if distinct.len() < NodeId::ALL.len() {
            return Err(Failure::input(anyhow!(
                "--rt-priority with --cpus {cpus} puts two nodes on one CPU: SCHED_FIFO nodes that share a CPU can starve each other (seen here: three on one vCPU hung so that not even SIGKILL got through); give --cpus three CPUs, or leave out --rt-priority"
            )));
        }
    }
    match (args.transport, args.hosts) {
        (Backend::Zenoh, _) if args.pace.wait.is_some_and(|w| w != transport::Wait::Blocking) => {
            Err(Failure::input(anyhow!("--wait is for --transport iceoryx2")))
        }
        (Backend::Iceoryx2, Hosts::Netns) => {
            Err(Failure::input(anyhow!("--hosts netns needs --transport zenoh")))
        }
        (Backend::Iceoryx2, _) if args.tls => Err(Failure::input(anyhow!("--tls needs --transport zenoh"))),
        (Backend::Iceoryx2, Hosts::Local) => Ok(Network::Iceoryx2),
        (Backend::Zenoh, Hosts::Local) => Ok(Network::ZenohLoopback),
        (Backend::Zenoh, Hosts::Netns) => {
            // A fleet's loops share the hosts, and its arbiter has a network of its own to them.
            let id = fresh_run_id();
            let hosts = match args.loops {
                Some(loops) => launch::netns::Hosts::fleet(&id, host_count(args, loops)?),
                None => launch::netns::Hosts::create(&id),
            };
            let mut hosts = hosts.map_err(|e| Failure::input(e.into()))?;
            hosts.limit(&args.link_rate, args.link_burst).map_err(|e| Failure::input(e.into()))?;
            Ok(Network::ZenohNetns(Arc::new(hosts)))
        }
    }
}

/// A fleet's `--host-count`: 1 to its `3 loops` nodes, 3 if not given.
fn host_count(args: &RunArgs, loops: usize) -> Result<usize, Failure> {
    match args.host_count.unwrap_or(3) {
        h if (1..=3 * loops).contains(&h) => Ok(h),
        h => Err(Failure::input(anyhow!(
            "--host-count must be in [1, {}] (the fleet's nodes, three a loop), got {h}",
            3 * loops
        ))),
    }
}

/// `--link-rate`, `--link-burst` and `--host-count`: for namespaced hosts only, a burst a full
/// frame fits in.
fn check_wire(args: &RunArgs) -> Result<(), Failure> {
    let refuse = |why: String| Err(Failure::input(anyhow!(why)));
    if args.host_count.is_some() && args.hosts != Hosts::Netns {
        return refuse("--host-count needs --hosts netns (the fleet's namespaced hosts)".into());
    }
    if !args.link_rate.is_empty() && args.hosts != Hosts::Netns {
        return refuse(
            "--link-rate needs --hosts netns (a token bucket on each namespaced host's interface)".into(),
        );
    }
    if args.loops.is_some() && args.link_rate.iter().any(|r| r.host.is_some()) {
        return refuse(
            "--link-rate HOST=RATE names a single run's host (one node each); a fleet's hosts take one --link-rate RATE for all".into(),
        );
    }
    match args.link_burst {
        Some(_) if args.link_rate.is_empty() => refuse("--link-burst needs --link-rate".into()),
        Some(b) if !(MIN_BURST..=1 << 30).contains(&b) => {
            refuse(format!("--link-burst must be in [{MIN_BURST}, {}] bytes, got {b}", 1u64 << 30))
        }
        _ => Ok(()),
    }
}

/// What one launched run adds up to.
struct Outcome {
    launched: Launched,
    figures: Figures,
    links: Vec<sim::links::LinkCount>,
    /// Why it failed, if it did.
    error: Option<String>,
}

impl Outcome {
    fn of(launched: Launched, scenario: &Scenario, clock: Clock) -> Self {
        let figures = launched.trace.figures();
        let links = links(&launched.reports());
        let error = failure(&launched, scenario, clock);
        Self { launched, figures, links, error }
    }
}

fn failure(l: &Launched, scenario: &Scenario, clock: Clock) -> Option<String> {
    if let Some(why) = &l.stopped {
        return Some(format!("run {} {why}", l.run_id));
    }
    if let Some(failed) = l.failure() {
        let others: Vec<String> = l
            .nodes
            .iter()
            .filter(|n| n.node != failed.node)
            .map(|n| format!("{} {}", n.node, n.how()))
            .collect();
        return Some(format!("{} failed: it {}\n(then {})", failed.node, failed.how(), others.join("; ")));
    }
    // In real time a node woken too late for a step skips it (counted): the trace then has no
    // record of that step. In lock-step every step is logged by all three.
    let records = l.trace.records();
    if clock == Clock::Lockstep && records != scenario.steps {
        return Some(format!("the nodes logged {records} of {} steps", scenario.steps));
    }
    let steps = |n: NodeId| l.report(n).map_or(0, |r| r.steps);
    launch::reports::nothing_measured(records, steps(NodeId::Observer), steps(NodeId::Plant))
}

pub fn run(args: RunArgs) -> Result<(), Failure> {
    launch::log::init("warn");
    if let Some(loops) = args.loops {
        if args.live.live.is_some() {
            return Err(Failure::input(anyhow!("--live watches one loop: leave out --loops")));
        }
        return fleet::run(&args, loops);
    }
    let external = args.plant == PlantArg::External;
    if external && args.hosts != Hosts::Local {
        return Err(Failure::input(anyhow!("--plant external is for --hosts local")));
    }
    let scenario = args.scenario.load(DEFAULT_SCENARIO)?;
    crate::cli::common::link_for(&scenario, args.pace.clock)?;
    if let Ok(pace) = args.pace.args().pace() {
        scenario.link.check_bound(&pace).map_err(|(key, reason)| {
            Failure::input(anyhow::anyhow!("scenario `{}`: key `{key}`: {reason}", scenario.name))
        })?;
    }
    args.out.make_dirs()?;
    let timeout = timeout(&args, scenario.steps)?;
    let network = network(&args)?;
    let parts = args.record.as_ref().map(|_| record::Parts::create()).transpose()?;
    let view = crate::cli::view::RunView::start(
        &args.live,
        &scenario,
        args.pace.clock,
        args.transport == Backend::Iceoryx2,
    )?;
    let opts = |s: &Scenario, record_dir: Option<&std::path::Path>, watched: bool| {
        let mut o = launch_options(&args, s, &network, timeout, record_dir)?;
        o.watch = view.as_ref().filter(|_| watched).map(|v| v.watch());
        Ok::<_, Failure>(o)
    };
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| Failure::failed(e.into()))?;
    let launch_one = |s: &Scenario,
                      record_dir: Option<&std::path::Path>,
                      watched: bool,
                      each: &mut dyn FnMut(&Record)|
     -> Result<Outcome, Failure> {
        let launched = match external {
            true => runtime
                .block_on(launch::launcher::launch_external_plant(&opts(s, record_dir, watched)?, each))?,
            false => runtime.block_on(launch(&opts(s, record_dir, watched)?, each))?,
        };
        if !launched.leftovers.is_empty() {
            tracing::warn!("run {} left {:?}", launched.run_id, launched.leftovers);
        }
        Ok(Outcome::of(launched, s, args.pace.clock))
    };
    // The trace streams to its file as the nodes' rows are joined: memory does not grow with the
    // steps, unless --plots asks for the whole trace.
    let file = args.out.trace.as_deref().map(sim::files::AtomicFile::create).transpose()?;
    let mut writer = file.map(|f| trace::Writer::new(f, scenario.n)).transpose()?;
    let mut kept = args.out.plots.as_ref().map(|_| Vec::new());
    let mut failed = None;
    let et = launch_one(&scenario, parts.as_ref().map(|p| p.path()), true, &mut |r| {
        if let Some(w) = writer.as_mut().filter(|_| failed.is_none()) {
            failed = w.record(r).err();
        }
        if let Some(k) = &mut kept {
            k.push(r.clone());
        }
    })?;
    if let (Some(path), Some(parts)) = (&args.record, &parts) {
        crate::cli::record::save(path, parts)?;
    }
    if let Some(e) = failed {
        let path = args.out.trace.as_ref().map_or(String::new(), |p| p.display().to_string());
        return Err(Failure::failed(e.context(format!("writing trace {path}"))));
    }
    if let Some(w) = writer {
        w.finish()?.commit()?;
    }
    if let (Some(dir), Some(records)) = (&args.out.plots, &kept) {
        let title = format!("scenario {}, three processes ({})", scenario.name, Pattern::Networked);
        plot::figures(plot::Trace::records(records).titled(title), dir)?;
    }
    // The baseline is the same experiment with the trigger off: only worth running (and only
    // comparable) when this run completed.
    let tt = if args.no_baseline || external || et.error.is_some() {
        None
    } else {
        Some(launch_one(&scenario.time_triggered(), None, false, &mut |_| {})?)
    };
    if let Some(e) = tt.as_ref().and_then(|b| b.error.as_ref()) {
        return Err(Failure::failed(anyhow!("the time-triggered baseline failed: {e}")));
    }
    let reports: Vec<&NodeReport> = NodeId::ALL.iter().filter_map(|&n| et.launched.report(n)).collect();
    let realtime = |l: &Launched| {
        (args.pace.clock == Clock::Realtime).then(|| Timing {
            skipped_steps: scenario.steps.saturating_sub(l.trace.records()),
            ..timing(&l.reports(), &l.timings, args.pace.period_ms)
        })
    };
    let decided = et.launched.report(NodeId::Observer).map_or(0, |r| r.steps);
    let summary = RunSummary {
        scenario: scenario.name.clone(),
        pattern: Pattern::Networked.to_string(),
        clock: args.pace.clock,
        run_id: et.launched.run_id.clone(),
        error: et.error.clone(),
        decided_steps: decided,
        late_outputs: late_outputs(&reports),
        pacing: pacing(&reports, args.pace.clock),
        event_link_savings: tt.as_ref().map(|b| Savings::of(event_link(&et.links), event_link(&b.links))),
        observer_host_savings: tt.as_ref().and_then(|b| {
            WireSavings::of(NodeId::Observer, et.launched.wire.as_deref(), b.launched.wire.as_deref())
        }),
        hosts: et.launched.wire.clone(),
        warning: tt.as_ref().and_then(|b| tracking_warning(&et.figures, &b.figures)),
        realtime: realtime(&et.launched),
        clocks: clocks(&reports),
        time_triggered: tt.map(|b| Baseline {
            run_id: b.launched.run_id.clone(),
            realtime: realtime(&b.launched),
            figures: b.figures,
            links: b.links,
            hosts: b.launched.wire.clone(),
        }),
        figures: et.figures.clone(),
        links: et.links.clone(),
        knobs: reports
            .iter()
            .filter(|r| !r.knobs.is_empty())
            .map(|r| (r.node.name().to_string(), r.knobs.clone()))
            .collect(),
    };
    if let Some(path) = &args.out.summary {
        write_json(path, &summary)?;
    }
    print!("{}", table(&summary));
    if let Some(v) = &view {
        v.finish(&summary);
    }
    // A node that refused its input (exit 2: a clock beyond --clock-budget-ms) makes the run's.
    let refused = et.launched.failure().and_then(|n| n.status).and_then(|s| s.code()) == Some(2);
    match et.error {
        Some(e) if refused => Err(Failure::input(anyhow!(e))),
        Some(e) => Err(Failure::failed(anyhow!(e))),
        None => Ok(()),
    }
}

/// The pace flags checked, and the timeout of a run of `steps` steps: `--timeout-s`, or generous
/// for the scenario and clock.
fn timeout(args: &RunArgs, steps: u64) -> Result<Duration, Failure> {
    args.pace.args().pace().map_err(|e| Failure::input(anyhow!(e)))?;
    match args.timeout_s {
        Some(t) if t > 0.0 && t <= 1e9 => Ok(Duration::from_secs_f64(t)),
        Some(t) => Err(Failure::input(anyhow!("--timeout-s must be in (0, 1e9], got {t}"))),
        None => {
            let paced = match args.pace.clock {
                Clock::Lockstep => 0.0,
                Clock::Realtime => steps as f64 * args.pace.period_ms / 1000.0,
            };
            Ok(Duration::from_secs_f64((60.0 + 2.0 * paced + steps as f64 * 1e-3).min(1e9)))
        }
    }
}

/// How the launcher runs scenario `s`'s three nodes, as the flags say.
fn launch_options(
    args: &RunArgs,
    s: &Scenario,
    network: &Network,
    timeout: Duration,
    record_dir: Option<&std::path::Path>,
) -> Result<LaunchOptions, Failure> {
    Ok(LaunchOptions {
        program: std::env::current_exe().map_err(|e| Failure::failed(e.into()))?,
        scenario_toml: s.to_toml(),
        pace: args.pace.args(),
        network: network.clone(),
        tls: args.tls,
        timeout,
        record_dir: record_dir.map(Into::into),
        live: true,
        medium: false,
        watch: None,
    })
}
