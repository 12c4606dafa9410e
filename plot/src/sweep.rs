//! The figure of `etcnet sweep`: the grid's trigger rate against MSTE, its Pareto front marked.

use std::path::{Path, PathBuf};

use anyhow::Result;
use sim::summary::count;
use sim::sweep::Sweep;

use crate::pareto::{ParetoPoint, pareto};

/// Draws `dir/pareto.png` and `dir/pareto.svg`, with the named runs `marks` beside the grid.
pub fn sweep(s: &Sweep, dir: &Path, marks: &[ParetoPoint]) -> Result<Vec<PathBuf>> {
    let points: Vec<ParetoPoint> = s
        .rows
        .iter()
        .filter(|r| !r.diverged())
        .map(|r| ParetoPoint {
            rate: r.figures.trigger_rate,
            mste: r.figures.mste,
            front: r.pareto,
            deadlocked: r.deadlocked(),
            label: s.label(r),
        })
        .collect();
    let diverged = s.rows.iter().filter(|r| r.diverged()).count();
    let title = format!(
        "Sweep of {} over {} ({}, {})",
        s.scenario,
        s.keys.join(" × "),
        s.pattern,
        count(s.rows.len() as u64, "point")
    );
    pareto(&points, marks, diverged, &title, dir)
}
