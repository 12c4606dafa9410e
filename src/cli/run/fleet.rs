//! `etcnet run --loops M`: the fleet as `3 M` processes (`launch::fleet`), over
//! iceoryx2 or Zenoh (on loopback, or on `--host-count` namespaced hosts shared by the loops),
//! summed up as `etcnet fleet` sums up its loops, with a row per loop; on namespaced hosts, what
//! each host's `eth0` carried. `--record FILE` and `--trace FILE` write `FILE-l<i>` per loop.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::anyhow;
use launch::fleet::{self as processes, MAX_LOOPS, Medium};
use launch::launcher::{LaunchOptions, Launched};
use launch::netns;
use launch::node::Backend;
use proto::medium::{MediumCount, Protocol};
use proto::report::NodeReport;
use proto::{Channel, Clock, NodeId};
use sim::fleet::summary::FleetSummary;
use sim::fleet::{self as fleets, LoopResult};
use sim::joined::host_table;
use sim::links::Wire;
use sim::trace::{self, Record};

use super::{DEFAULT_SCENARIO, Outcome, RunArgs, launch_options, network, timeout};
use crate::cli::common::{Failure, link_for, write_json};

/// How long the arbiter waits for the loops' observers to come up: the nodes' default
/// `--connect-timeout-ms`.
const CONNECT: Duration = Duration::from_secs(30);

/// `FILE-l<i>.EXT`: loop `i`'s trace beside `path`.
fn loop_path(path: &Path, i: usize) -> PathBuf {
    let stem = path.file_stem().map_or_else(|| "trace".into(), |s| s.to_string_lossy().into_owned());
    let name = match path.extension() {
        Some(ext) => format!("{stem}-l{i}.{}", ext.to_string_lossy()),
        None => format!("{stem}-l{i}"),
    };
    path.with_file_name(name)
}

/// What the medium did with a loop's event frames, from its observer's report; without an
/// arbiter (real time, no `[medium]`) the medium is unlimited: every frame offered went through.
fn medium_count(observer: &NodeReport) -> MediumCount {
    observer.medium.unwrap_or_else(|| {
        let sent = observer.sent.get(&Channel::Event).map_or(0, |c| c.messages);
        MediumCount { offered: sent, delivered: sent, ..MediumCount::default() }
    })
}

/// What the loops' event links carried against a frame every step (the time-triggered loop on
/// an unlimited medium).
fn event_links(summary: &FleetSummary) -> String {
    let (sent, steps) = (summary.medium.delivered, summary.steps);
    let saved = 100.0 * (1.0 - sent as f64 / steps.max(1) as f64);
    format!("event links: {sent} frames in {steps} loop-steps, {saved:.1} % fewer than a frame every step\n")
}

/// What each host's `eth0` carried, every loop's links together (the medium's frames ride on
/// `med0`, not counted here), and which nodes it holds.
fn on_the_wire(wire: &[Wire]) -> String {
    let holds: Vec<String> = wire.iter().map(|w| format!("{}: {}", w.host, w.holds.join(", "))).collect();
    format!(
        "{}(every loop's links together; the medium's frames ride on med0, not counted)\nnodes held: {}\n",
        host_table(wire),
        holds.join("; ")
    )
}

/// Where loop `i`'s nodes run, on namespaced hosts: `; plant on host h0 (10.77.0.1), ...`.
fn placed(hosts: Option<&netns::Hosts>, i: usize) -> String {
    let Some(hosts) = hosts else { return String::new() };
    let on: Vec<String> = NodeId::ALL
        .iter()
        .zip(hosts.of_loop(i))
        .map(|(n, j)| format!("{} on host {} ({})", n.name(), hosts.name(j), netns::host_address(j)))
        .collect();
    format!("; {}", on.join(", "))
}

pub(super) fn run(args: &RunArgs, loops: usize) -> Result<(), Failure> {
    if !(1..=MAX_LOOPS).contains(&loops) {
        return Err(Failure::input(anyhow!(
            "--loops must be in [1, {MAX_LOOPS}] (three processes a loop), got {loops}"
        )));
    }
    if args.out.plots.is_some() {
        return Err(Failure::input(anyhow!(
            "--plots is not built for --loops (one trace per loop with --trace)"
        )));
    }
    let seed = args.seed.unwrap_or(0);
    let name = args.scenario.name(DEFAULT_SCENARIO);
    let scenarios =
        fleets::loops(name, &args.scenario.set, &args.vary, loops, seed).map_err(Failure::input)?.scenarios;
    let medium = scenarios[0].medium.clone();
    if args.pace.clock == Clock::Realtime && medium.protocol == Protocol::Priority {
        return Err(Failure::input(anyhow!(
            "medium.protocol = \"priority\" is for --clock lockstep: in real time the medium serves the frames in the order they come (there is no step at which the loops' frames stand side by side to be ordered)"
        )));
    }
    if args.pace.clock == Clock::Realtime && !medium.is_default() && args.transport == Backend::Zenoh {
        return Err(Failure::input(anyhow!(
            "--clock realtime with a [medium] over --transport zenoh is not built: the real-time arbiter waits on the loops' iceoryx2 lines at once; use --transport iceoryx2, or --clock lockstep"
        )));
    }
    link_for(&scenarios[0], args.pace.clock)?;
    let timeout = timeout(args, scenarios.iter().map(|s| s.steps).max().unwrap_or(0))?;
    // In real time an unlimited medium needs no arbiter: the loops are independent.
    let arbitrated = args.pace.clock == Clock::Lockstep || !medium.is_default();
    let network = network(args)?;
    // Each loop records into a directory of its own, merged into FILE-l<i>.mcap at the end.
    let parts = (0..loops)
        .map(|_| args.record.as_ref().map(|_| record::Parts::create()).transpose())
        .collect::<anyhow::Result<Vec<_>>>()?;
    let opts = scenarios
        .iter()
        .zip(&parts)
        .enumerate()
        .map(|(i, (s, part))| {
            let dir = part.as_ref().map(record::Parts::path);
            Ok(LaunchOptions {
                live: false,
                medium: arbitrated,
                watch: None,
                ..launch_options(args, s, &network.for_loop(i), timeout, dir)?
            })
        })
        .collect::<Result<Vec<_>, Failure>>()?;
    let arbiter = arbitrated.then(|| Medium {
        config: medium.clone(),
        clock: args.pace.clock,
        steps: scenarios.iter().map(|s| s.steps).collect(),
    });
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| Failure::failed(e.into()))?;
    let start = Instant::now();
    let fleet = runtime.block_on(processes::launch(opts, arbiter, CONNECT, args.out.trace.is_some()))?;
    let seconds = start.elapsed().as_secs_f64();
    let (launched, traces): (Vec<Launched>, Vec<Vec<Record>>) = fleet.loops.into_iter().unzip();
    let outcomes: Vec<Outcome> =
        launched.into_iter().zip(&scenarios).map(|(l, s)| Outcome::of(l, s, args.pace.clock)).collect();
    for o in outcomes.iter().filter(|o| !o.launched.leftovers.is_empty()) {
        tracing::warn!("run {} left {:?}", o.launched.run_id, o.launched.leftovers);
    }
    if let Some(path) = &args.out.trace {
        for (i, (records, s)) in traces.iter().zip(&scenarios).enumerate() {
            trace::write_file(&loop_path(path, i), s.n, records)?;
        }
    }
    if let Some(path) = &args.record {
        for (i, part) in parts.iter().enumerate().filter_map(|(i, p)| Some((i, p.as_ref()?))) {
            crate::cli::record::save(&loop_path(path, i), part)?;
        }
    }
    let results: Vec<LoopResult> = outcomes
        .iter()
        .map(|o| LoopResult {
            figures: o.figures.clone(),
            medium: o.launched.report(NodeId::Observer).map(medium_count).unwrap_or_default(),
            records: Vec::new(),
        })
        .collect();
    let mut summary = FleetSummary::of(&results).described(
        &scenarios[0].name,
        args.pace.clock,
        &medium,
        seed,
        &args.vary,
        seconds,
    );
    for (line, o) in summary.per_loop.iter_mut().zip(&outcomes) {
        line.failed.clone_from(&o.error);
    }
    summary.hosts.clone_from(&fleet.wire);
    if let Some(path) = &args.out.summary {
        write_json(path, &summary)?;
    }
    println!(
        "fleet {} of {} processes, loop i's run {}",
        fleet.fleet_id,
        3 * loops,
        processes::loop_run_id(&fleet.fleet_id, 0).replace("-l0", "-l<i>")
    );
    print!("{}{}{}", summary.loop_table(), summary.table(), event_links(&summary));
    if let Some(wire) = &fleet.wire {
        print!("{}", on_the_wire(wire));
    }
    let failed = |i: &usize| outcomes[*i].error.is_some();
    // A loop that failed only for want of the arbiter's grant, or was stopped with the fleet,
    // followed another's failure (a cut host's loop stalls the arbiter for every loop).
    let followed = |i: &usize| {
        outcomes[*i]
            .error
            .as_deref()
            .is_some_and(|e| e.contains("from the fleet's arbiter") || e.contains("stopped with its fleet"))
    };
    let led = |i: &usize| failed(i) && !followed(i);
    let culprit = fleet
        .first
        .filter(led)
        .or_else(|| (0..outcomes.len()).find(led))
        .or_else(|| fleet.first.filter(failed))
        .or_else(|| (0..outcomes.len()).find(failed));
    let error = |i: usize| {
        let (o, on) = (&outcomes[i], placed(network.hosts(), i));
        format!("loop {i} (run {}{on}): {}", o.launched.run_id, o.error.as_deref().unwrap_or_default())
    };
    // A node that refused its input (exit 2: a clock beyond --clock-budget-ms) makes the fleet's.
    let refused =
        |i: usize| outcomes[i].launched.failure().and_then(|n| n.status).and_then(|s| s.code()) == Some(2);
    match (fleet.arbiter, culprit) {
        (Some(e), _) => Err(Failure::failed(anyhow!("the fleet's arbiter: {e}"))),
        (None, Some(i)) if refused(i) => Err(Failure::input(anyhow!(error(i)))),
        (None, Some(i)) => Err(Failure::failed(anyhow!(error(i)))),
        (None, None) => Ok(()),
    }
}
