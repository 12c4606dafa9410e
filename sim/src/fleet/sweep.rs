//! `etcnet fleet-sweep`: loops carried against the medium's capacity. For each scheme, a fleet of
//! `M` loops (the same `--vary` rules and seed for every scheme) runs once on an unlimited medium,
//! each loop's MSTE there being the loop's alone on a perfect link (the loops do not interact
//! through an unlimited medium); then once per protocol and capacity. A loop is *carried* when it
//! did not diverge and its MSTE is at most [`CARRIED`] times its MSTE alone.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::Result;
use proto::medium::{MAX_CAPACITY, MediumConfig, Overflow, Protocol};
use proto::{Override, Scenario};

use super::{LoopResult, Vary};
use crate::link_sweep::Scheme;

/// A loop is carried while its MSTE is at most this many times its MSTE alone.
pub const CARRIED: f64 = 2.0;

/// The schemes the issue compares: the time-triggered loop, `paper_kmax`, `paper_watch`, and
/// `paper_watch` with the acknowledgement-aware trigger.
pub fn default_schemes() -> Vec<Scheme> {
    [
        "time-triggered=paper_watch,trigger.mode=time",
        "paper_kmax",
        "paper_watch",
        "paper_watch + ack=paper_watch,trigger.ack=true",
    ]
    .iter()
    .map(|s| s.parse().expect("a valid scheme"))
    .collect()
}

/// Every fleet of the sweep, its scenarios loaded and checked before any runs.
#[derive(Debug, Clone)]
pub struct Plan {
    pub schemes: Vec<(Scheme, Vec<Arc<Scenario>>)>,
    pub capacities: Vec<u64>,
    pub protocols: Vec<Protocol>,
    pub overflow: Overflow,
    pub loops: usize,
}

/// The media a fleet sweep tries: every capacity under every protocol, with one overflow.
#[derive(Debug, Clone)]
pub struct MediumGrid {
    pub capacities: Vec<u64>,
    pub protocols: Vec<Protocol>,
    pub overflow: Overflow,
}

/// The plan: each scheme's `loops` scenarios (`set`, the scheme's own overrides, then `vary`
/// under `seed`) on each medium of `grid`; every capacity at least 1.
pub fn plan(
    schemes: Vec<Scheme>,
    set: &[Override],
    vary: &[Vary],
    loops: usize,
    seed: u64,
    grid: MediumGrid,
) -> Result<Plan> {
    let MediumGrid { capacities, protocols, overflow } = grid;
    if capacities.is_empty() || capacities.iter().any(|c| !(1..=MAX_CAPACITY).contains(c)) {
        anyhow::bail!(
            "--capacity {capacities:?}: give capacities in [1, {MAX_CAPACITY}] frames per step (medium.capacity)"
        );
    }
    let schemes = schemes
        .into_iter()
        .map(|scheme| {
            let mut o = set.to_vec();
            o.extend(scheme.set.iter().cloned());
            let scenarios = super::loops(&scheme.scenario, &o, vary, loops, seed)
                .map_err(|e| e.context(format!("scheme `{}`", scheme.label)))?
                .scenarios;
            Ok((scheme, scenarios))
        })
        .collect::<Result<_>>()?;
    Ok(Plan { schemes, capacities, protocols, overflow, loops })
}

/// One fleet of the sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub scheme: String,
    pub protocol: Protocol,
    pub capacity: u64,
    pub loops: usize,
    pub carried: usize,
    pub diverged: usize,
    /// Event frames offered to and delivered by the medium, over all loops.
    pub offered: u64,
    pub delivered: u64,
    /// The median MSTE over the loops.
    pub mste: f64,
    /// The median MSTE alone, over the loops.
    pub mste_alone: f64,
    /// Event frames per step the loops offered alone (their events), over all loops.
    pub demand: f64,
}

/// The loops of `results` carried against their MSTE `alone`.
pub fn carried(results: &[LoopResult], alone: &[LoopResult]) -> usize {
    results
        .iter()
        .zip(alone)
        .filter(|(r, a)| {
            r.figures.diverged.is_none()
                && a.figures.diverged.is_none()
                && r.figures.mste <= CARRIED * a.figures.mste
        })
        .count()
}

/// Runs the plan, fleet by fleet (each fleet in parallel); `tick` after each fleet. `None` if
/// `stop` was set: the sweep ends at the step of the fleet it was set in.
pub fn evaluate(plan: &Plan, tick: impl Fn(), stop: &AtomicBool) -> Option<Vec<Row>> {
    let median = |rs: &[LoopResult]| super::summary::Spread::of(rs.iter().map(|r| r.figures.mste)).median;
    let mut rows = Vec::new();
    for (scheme, scenarios) in &plan.schemes {
        let alone = super::run(scenarios, &MediumConfig::default(), false, |_| {}, stop)?;
        tick();
        let steps = scenarios.first().map_or(1, |s| s.steps.max(1));
        let demand = alone.iter().map(|r| r.medium.offered).sum::<u64>() as f64 / steps as f64;
        for &protocol in &plan.protocols {
            for &capacity in &plan.capacities {
                let medium = MediumConfig { capacity: Some(capacity), protocol, overflow: plan.overflow };
                let results = super::run(scenarios, &medium, false, |_| {}, stop)?;
                tick();
                rows.push(Row {
                    scheme: scheme.label.clone(),
                    protocol,
                    capacity,
                    loops: results.len(),
                    carried: carried(&results, &alone),
                    diverged: results.iter().filter(|r| r.figures.diverged.is_some()).count(),
                    offered: results.iter().map(|r| r.medium.offered).sum(),
                    delivered: results.iter().map(|r| r.medium.delivered).sum(),
                    mste: median(&results),
                    mste_alone: median(&alone),
                    demand,
                });
            }
        }
    }
    Some(rows)
}

/// Fleets run by [`run`] for `plan`: one alone and one per protocol and capacity, per scheme.
pub fn fleets(plan: &Plan) -> u64 {
    (plan.schemes.len() * (1 + plan.protocols.len() * plan.capacities.len())) as u64
}

/// Writes the rows as CSV.
pub fn write_csv(rows: &[Row], path: &Path) -> Result<()> {
    crate::files::write_atomic(path, |w| {
        let mut csv = csv::Writer::from_writer(w);
        csv.write_record([
            "scheme",
            "protocol",
            "capacity",
            "loops",
            "carried",
            "diverged",
            "offered",
            "delivered",
            "median_mste",
            "median_mste_alone",
            "demand_per_step",
        ])?;
        for r in rows {
            csv.write_record([
                r.scheme.clone(),
                r.protocol.to_string(),
                r.capacity.to_string(),
                r.loops.to_string(),
                r.carried.to_string(),
                r.diverged.to_string(),
                r.offered.to_string(),
                r.delivered.to_string(),
                format!("{:.6e}", r.mste),
                format!("{:.6e}", r.mste_alone),
                format!("{:.3}", r.demand),
            ])?;
        }
        csv.flush()?;
        Ok(())
    })
}

/// The smallest capacity of the sweep from which on every loop of `scheme` is carried under
/// `protocol`: at it and at every larger capacity swept.
pub fn capacity_for_all(rows: &[Row], scheme: &str, protocol: Protocol) -> Option<u64> {
    let mut mine: Vec<&Row> = rows.iter().filter(|r| r.scheme == scheme && r.protocol == protocol).collect();
    mine.sort_by_key(|r| std::cmp::Reverse(r.capacity));
    mine.iter().take_while(|r| r.carried == r.loops).last().map(|r| r.capacity)
}

/// The Markdown table: loops carried per scheme (rows) and capacity (columns), per protocol.
pub fn markdown(rows: &[Row], plan: &Plan) -> String {
    let mut out = String::new();
    for &protocol in &plan.protocols {
        out += &format!(
            "\n{protocol}, {} loops, overflow {}: loops carried (MSTE within {CARRIED}x alone)\n\n| scheme | events/step alone |",
            plan.loops, plan.overflow
        );
        for c in &plan.capacities {
            out += &format!(" {c} |");
        }
        out += " all carried from on |\n|---|---|";
        out += &"---|".repeat(plan.capacities.len() + 1);
        out += "\n";
        for (scheme, _) in &plan.schemes {
            let mine: Vec<&Row> =
                rows.iter().filter(|r| r.scheme == scheme.label && r.protocol == protocol).collect();
            let demand = mine.first().map_or(0.0, |r| r.demand);
            out += &format!("| {} | {demand:.1} |", scheme.label);
            for r in &mine {
                out += &format!(" {} |", r.carried);
            }
            let all =
                capacity_for_all(rows, &scheme.label, protocol).map_or("-".to_string(), |c| c.to_string());
            out += &format!(" {all} |\n");
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(capacity: u64, carried: usize) -> Row {
        Row {
            scheme: "s".into(),
            protocol: Protocol::RoundRobin,
            capacity,
            loops: 10,
            carried,
            diverged: 0,
            offered: 0,
            delivered: 0,
            mste: 0.0,
            mste_alone: 0.0,
            demand: 0.0,
        }
    }

    #[test]
    fn every_loop_is_carried_from_the_capacity_on_which_no_larger_one_loses_a_loop() {
        let rows = [row(10, 10), row(20, 9), row(30, 10), row(40, 10)];
        assert_eq!(capacity_for_all(&rows, "s", Protocol::RoundRobin), Some(30));
        assert_eq!(capacity_for_all(&rows, "s", Protocol::Priority), None);
        assert_eq!(capacity_for_all(&[row(10, 10), row(40, 3)], "s", Protocol::RoundRobin), None);
    }
}
