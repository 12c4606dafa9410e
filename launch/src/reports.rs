//! The `.report` files and row streams that node processes leave in `--out DIR`, read back:
//! what `etcnet report` prints for nodes started by hand, the same summary as `etcnet run`'s.
//! The rows are joined and summed as they are read, never held.

use std::path::Path;

use proto::report::NodeReport;
use proto::{Clock, NodeId, Pattern};

use crate::stream::Streams;
use sim::joined::{RunSummary, Timing, clocks, late_outputs, pacing, timing};
use sim::links::links;
use sim::summary::Summed;

/// The largest `.report` file read (64 MiB): a node drains its rows into its stream, so its report
/// holds counts and at most [`crate::stream::CHUNK`] rows.
pub const MAX_REPORT: u64 = 64 << 20;

/// The three nodes' reports in `dir` (`plant.report`, ...), in [`NodeId::ALL`] order.
pub fn read_dir(dir: &Path) -> Result<Vec<NodeReport>, String> {
    NodeId::ALL
        .iter()
        .map(|node| {
            let path = dir.join(format!("{}.report", node.name()));
            let bytes = sim::files::read_limited(&path, MAX_REPORT)?;
            let report = NodeReport::from_bytes(&bytes)
                .map_err(|e| format!("{}: not a node report: {e}", path.display()))?;
            if report.node != *node {
                return Err(format!("{}: the report of the {}", path.display(), report.node.name()));
            }
            Ok(report)
        })
        .collect()
}

/// The node whose failure caused the others', named as the launcher names it
/// ([`crate::launcher::Launched::failure`]): the first to diverge, else one that failed blaming
/// no peer, else the first that failed.
fn first_failure<'a>(reports: &[&'a NodeReport]) -> Option<&'a NodeReport> {
    let failed = || reports.iter().copied().filter(|r| r.error.is_some());
    failed()
        .filter(|r| r.diverged_at.is_some())
        .min_by_key(|r| r.diverged_at)
        .or_else(|| failed().find(|r| r.blames.is_empty()))
        .or_else(|| failed().next())
}

/// What the reports and row streams of one run in `dir` add up to (no baseline: that is a
/// second run).
pub fn summary(dir: &Path) -> Result<RunSummary, String> {
    let reports = read_dir(dir)?;
    let mut streams = Streams::open(dir)?;
    let mut summed = Summed::default();
    streams.by_ref().for_each(|r| summed.add(&r));
    let (timings, broken) = streams.timings();
    let [plant, observer, controller] = &reports[..] else {
        return Err(format!("expected the reports of the three nodes, got {}", reports.len()));
    };
    let info = |r: &NodeReport| {
        r.run.clone().ok_or_else(|| format!("the {}'s report does not say which run it is of", r.node.name()))
    };
    let run = info(plant)?;
    for r in [observer, controller] {
        let other = info(r)?;
        if other.run_id != run.run_id {
            return Err(format!(
                "the {}'s report is of run {}, the plant's of run {}",
                r.node.name(),
                other.run_id,
                run.run_id
            ));
        }
    }
    let refs = [plant, observer, controller];
    let records = summed.records();
    let failed = first_failure(&refs)
        .and_then(|r| r.error.as_ref().map(|e| format!("the {} failed: {e}", r.node.name())));
    // A stream cut short or corrupt of nodes that say they ended well is a broken file, not a
    // failed run: bad input, naming the file.
    if let (None, Some(broken)) = (&failed, broken) {
        return Err(broken);
    }
    let error = failed
        .or_else(|| {
            // In real time a node woken too late for a step skips it: no record, no failure.
            (run.clock == Clock::Lockstep && records != run.steps)
                .then(|| format!("the nodes logged {records} of {} steps", run.steps))
        })
        .or_else(|| nothing_measured(records, observer.steps, plant.steps));
    Ok(RunSummary {
        scenario: run.scenario,
        pattern: Pattern::Networked.to_string(),
        clock: run.clock,
        run_id: run.run_id,
        figures: summed.figures(),
        error,
        time_triggered: None,
        decided_steps: observer.steps,
        links: links(&refs),
        late_outputs: late_outputs(&refs),
        pacing: pacing(&refs, run.clock),
        event_link_savings: None,
        observer_host_savings: None,
        hosts: None,
        warning: None,
        realtime: (run.clock == Clock::Realtime).then(|| Timing {
            skipped_steps: run.steps.saturating_sub(records),
            ..timing(&refs, &timings, run.period as f64 / 1e6)
        }),
        clocks: clocks(&refs),
        knobs: refs
            .iter()
            .filter(|r| !r.knobs.is_empty())
            .map(|r| (r.node.name().to_string(), r.knobs.clone()))
            .collect(),
    })
}

/// Why a run that decided no step (or logged none) failed: it measured nothing, which is not
/// perfect tracking. `None` if it decided some.
pub fn nothing_measured(records: u64, decided: u64, plant_steps: u64) -> Option<String> {
    (records == 0 || decided == 0).then(|| {
        format!(
            "nothing was measured: the observer decided {decided} steps and the nodes logged {records} \
             (the plant stepped {plant_steps} times; did its outputs reach the observer?)"
        )
    })
}
