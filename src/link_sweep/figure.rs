//! The figure of a link sweep: MSTE (log scale) and the event link's frames against the swept
//! setting, one colour per scheme; a point where a run diverged is drawn on the MSTE panel's top
//! line, so that it shows as diverged rather than missing.

use plotters::prelude::SeriesLabelPosition;

use super::LinkSweep;
use crate::plot::{Figure, Panel, Series, Style};

/// The figure `name` of `sweep`.
pub fn figure(sweep: &LinkSweep, name: &str) -> Figure {
    let xs: Vec<f64> = sweep.values.iter().map(|(_, x)| *x).collect();
    let cells: Vec<Vec<super::Cell>> = (0..sweep.schemes.len()).map(|i| (0..xs.len()).map(|j| sweep.cell(i, j)).collect()).collect();
    let finite = cells.iter().flatten().map(|c| c.mste).filter(|m| m.is_finite() && *m > 0.0);
    let top = finite.fold(f64::NAN, f64::max) * 3.0;
    let top = if top.is_finite() { top } else { 1.0 };
    let seeds = sweep.rows.iter().map(|r| r.seed).collect::<std::collections::BTreeSet<_>>().len() as u64;
    let mut mste = Panel::new(
        format!("MSTE, mean over {} (networked{})", crate::summary::count(seeds, "seed"), if sweep.processes { ", three processes" } else { "" }),
        sweep.key.clone(),
        "MSTE",
    )
    .legend_at(SeriesLabelPosition::UpperLeft);
    mste.y_log = true;
    let mut frames = Panel::new("event-link frames: sent (solid), received by the controller (dashed)", sweep.key.clone(), "frames")
        .legend_at(SeriesLabelPosition::LowerLeft);
    let mut any_diverged = false;
    for (i, label) in sweep.schemes.iter().enumerate() {
        let colour = crate::plot::colour(i);
        let row = &cells[i];
        let ok: Vec<(f64, f64)> = xs.iter().zip(row).filter(|(_, c)| c.diverged < c.runs).map(|(&x, c)| (x, c.mste)).collect();
        let diverged: Vec<(f64, f64)> = xs.iter().zip(row).filter(|(_, c)| c.diverged > 0).map(|(&x, _)| (x, top)).collect();
        any_diverged |= !diverged.is_empty();
        mste = mste
            .with(Series::new(label.clone(), ok.clone(), Style::Line, colour))
            .with(Series::new("", ok, Style::Points(4), colour))
            .with(Series::new("", diverged, Style::Points(7), colour));
        let sent = xs.iter().zip(row).map(|(&x, c)| (x, c.sent)).collect();
        let received = xs.iter().zip(row).map(|(&x, c)| (x, c.received)).collect();
        frames = frames.with(Series::new(label.clone(), sent, Style::Line, colour)).with(Series::new("", received, Style::Dashed, colour));
    }
    if any_diverged {
        mste = mste.note(format!("large dots on the top line ({}): a run diverged there", crate::plot::tick(top)));
    }
    Figure {
        name: name.to_string(),
        title: format!("{} against {}", sweep.schemes.join(", "), sweep.key),
        panels: vec![mste, frames],
    }
}
