//! Figures 8 and 9 of the paper: two runs side by side.

use std::path::{Path, PathBuf};

use anyhow::Result;
use plotters::prelude::SeriesLabelPosition;

use super::Trace;
use super::chart::{BLUE, Figure, Panel, Series, Style, VERMILLION};
use sim::summary::count;
use sim::trace::Record;

/// `(k, events so far, k included)`.
pub fn cumulative_events(records: &[Record]) -> Vec<(f64, f64)> {
    let mut count = 0u64;
    records
        .iter()
        .map(|r| {
            count += u64::from(r.event);
            (r.k as f64, count as f64)
        })
        .collect()
}

fn mste(records: &[Record]) -> f64 {
    let mut tally = sim::summary::Tally::default();
    records.iter().for_each(|r| tally.add(r));
    tally.figures(None).mste
}

/// The two figures comparing runs `a` and `b`, called `labels[0]` and `labels[1]`.
pub fn comparison_figures(a: &[Record], b: &[Record], labels: [&str; 2]) -> Vec<Figure> {
    let vs = format!("{} vs {}", labels[0], labels[1]);
    let z1 = |r: &[Record]| r.iter().map(|r| (r.k as f64, r.z1)).collect::<Vec<_>>();
    let fig8 = Figure {
        name: "fig8".into(),
        title: format!("Fig. 8: tracking errors — {vs}"),
        panels: vec![
            Panel::new("tracking error z1(k)", "k (step)", "z1")
                .with(Series::new(format!("{} (MSTE {:.6})", labels[0], mste(a)), z1(a), Style::Line, BLUE))
                .with(Series::new(
                    format!("{} (MSTE {:.6})", labels[1], mste(b)),
                    z1(b),
                    Style::Dashed,
                    VERMILLION,
                )),
        ],
    };
    let (ca, cb) = (cumulative_events(a), cumulative_events(b));
    let total = |c: &[(f64, f64)]| c.last().map_or(0.0, |p| p.1);
    let fig9 = Figure {
        name: "fig9".into(),
        title: format!("Fig. 9: cumulative events — {vs}"),
        panels: vec![
            Panel::new("events up to step k (k = 0 counts)", "k (step)", "events")
                .legend_at(SeriesLabelPosition::UpperLeft)
                .with(Series::new(
                    format!(
                        "{} ({} in {})",
                        labels[0],
                        count(total(&ca) as u64, "event"),
                        count(a.len() as u64, "step")
                    ),
                    ca.clone(),
                    Style::Line,
                    BLUE,
                ))
                .with(Series::new(
                    format!(
                        "{} ({} in {})",
                        labels[1],
                        count(total(&cb) as u64, "event"),
                        count(b.len() as u64, "step")
                    ),
                    cb.clone(),
                    Style::Dashed,
                    VERMILLION,
                )),
        ],
    };
    vec![fig8, fig9]
}

/// Draws Figures 8 (tracking errors) and 9 (cumulative events) of runs `a` and `b` into `dir`.
pub fn compare<'a, 'b>(
    a: impl Into<Trace<'a>>,
    b: impl Into<Trace<'b>>,
    labels: [&str; 2],
    dir: &Path,
) -> Result<Vec<PathBuf>> {
    let (ra, _) = a.into().load()?;
    let (rb, _) = b.into().load()?;
    let mut files = Vec::new();
    for fig in comparison_figures(&ra, &rb, labels) {
        files.extend(fig.save(dir)?);
    }
    Ok(files)
}
