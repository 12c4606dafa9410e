//! The figure of a link sweep: MSTE (log scale) and the event link's frames against the swept
//! setting, one colour per scheme. Where a run diverged, a large dot of the scheme's colour sits
//! in a row of its own above the MSTE curves (so that it shows as diverged rather than missing),
//! and on the frames panel (a diverged run's frames are those sent until it stopped).

use plotters::prelude::SeriesLabelPosition;

use std::path::{Path, PathBuf};

use anyhow::Result;
use sim::link_sweep::{Cell, LinkSweep};

use crate::{Figure, Panel, Series, Style};

/// How much room above the highest frame count the frames panel leaves for its key.
const KEY_ROOM: f64 = 1.9;

/// Draws `dir/name.png` and `dir/name.svg` (two panels: MSTE, event-link frames).
pub fn link_sweep(sweep: &LinkSweep, dir: &Path, name: &str) -> Result<Vec<PathBuf>> {
    figure(sweep, name).save(dir)
}

/// The figure `name` of `sweep`.
fn figure(sweep: &LinkSweep, name: &str) -> Figure {
    let xs: Vec<f64> = sweep.values.iter().map(|(_, x)| *x).collect();
    let cells: Vec<Vec<Cell>> =
        (0..sweep.schemes.len()).map(|i| (0..xs.len()).map(|j| sweep.cell(i, j)).collect()).collect();
    let highest =
        cells.iter().flatten().map(|c| c.mste).filter(|m| m.is_finite() && *m > 0.0).fold(f64::NAN, f64::max);
    let top = if highest.is_finite() { highest * 3.0 } else { 1.0 };
    let seeds = sweep.rows.iter().map(|r| r.seed).collect::<std::collections::BTreeSet<_>>().len() as u64;
    let mut mste = Panel::new(
        format!(
            "MSTE, mean over {}{}; large dots above the curves: a run diverged",
            sim::summary::count(seeds, "seed"),
            if sweep.processes { ", three processes per run" } else { "" }
        ),
        sweep.key.clone(),
        "MSTE",
    );
    mste.y_log = true;
    let mut frames = Panel::new(
        "event-link frames: sent (solid), received by the controller (dashed)",
        sweep.key.clone(),
        "frames",
    )
    .legend_at(SeriesLabelPosition::UpperRight);
    let mut most = 0.0f64;
    for (i, label) in sweep.schemes.iter().enumerate() {
        let colour = crate::colour(i);
        let row = &cells[i];
        let at = |keep: fn(&Cell) -> bool, y: &dyn Fn(&Cell) -> f64| -> Vec<(f64, f64)> {
            xs.iter().zip(row).filter(|(_, c)| keep(c)).map(|(&x, c)| (x, y(c))).collect()
        };
        let ok = at(|c| c.diverged < c.runs, &|c| c.mste);
        let diverged = at(|c| c.diverged > 0, &|_| top * 1.6f64.powi(i as i32));
        mste = mste
            .with(Series::new("", ok.clone(), Style::Line, colour))
            .with(Series::new("", ok, Style::Points(4), colour))
            .with(Series::new("", diverged, Style::Points(7), colour));
        most = most.max(row.iter().map(|c| c.sent).fold(0.0, f64::max));
        frames = frames
            .with(Series::new(label.clone(), at(|_| true, &|c| c.sent), Style::Line, colour))
            .with(Series::new("", at(|_| true, &|c| c.received), Style::Dashed, colour))
            .with(Series::new("", at(|c| c.diverged > 0, &|c| c.sent), Style::Points(7), colour));
    }
    // An invisible one-point line: room above the curves for the key.
    if let Some(&x) = xs.first() {
        frames = frames.with(Series::new("", vec![(x, most * KEY_ROOM)], Style::Line, crate::colour(0)));
    }
    Figure {
        name: name.to_string(),
        title: format!("Over a lossy or late event link: {}", sweep.key),
        panels: vec![mste, frames],
    }
}
