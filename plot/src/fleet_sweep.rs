//! The figure of `etcnet fleet-sweep`: loops carried against the medium's capacity.

use std::path::{Path, PathBuf};

use anyhow::Result;
use sim::fleet::sweep::{CARRIED, Plan, Row};

use crate::{Figure, Panel, Series, Style};

/// Draws `dir/fleet.png` and `dir/fleet.svg`: loops carried against capacity, a panel per
/// protocol, a colour per scheme.
pub fn fleet_sweep(rows: &[Row], plan: &Plan, dir: &Path) -> Result<Vec<PathBuf>> {
    let mut panels = Vec::new();
    for &protocol in &plan.protocols {
        let mut panel = Panel::new(
            format!(
                "{protocol}: loops carried (MSTE within {CARRIED}x of the loop alone), {} loops, overflow {}",
                plan.loops, plan.overflow
            ),
            "medium capacity, event frames per step",
            "loops carried",
        )
        .legend_at(plotters::prelude::SeriesLabelPosition::UpperLeft);
        for (i, (scheme, _)) in plan.schemes.iter().enumerate() {
            let points: Vec<(f64, f64)> = rows
                .iter()
                .filter(|r| r.scheme == scheme.label && r.protocol == protocol)
                .map(|r| (r.capacity as f64, r.carried as f64))
                .collect();
            let colour = crate::colour(i);
            panel = panel
                .with(Series::new(scheme.label.clone(), points.clone(), Style::Line, colour))
                .with(Series::new("", points, Style::Points(4), colour));
        }
        panels.push(panel);
    }
    Figure {
        name: "fleet".into(),
        title: "Many loops, one medium: loops carried against capacity".into(),
        panels,
    }
    .save(dir)
}
