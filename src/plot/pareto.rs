//! A sweep's points in the trigger-rate/MSTE plane, its Pareto front highlighted, with the
//! paper's Table 1 beside them.

use std::path::{Path, PathBuf};

use anyhow::Result;
use plotters::prelude::SeriesLabelPosition;

use super::chart::{BLUE, Figure, GREY, INK, Panel, Series, Style, VERMILLION};

/// One non-diverged point of a sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct ParetoPoint {
    /// Trigger rate in `[0, 1]`.
    pub rate: f64,
    pub mste: f64,
    pub front: bool,
    /// Written beside the point when it is on the front, e.g. `gamma=0.5 kmax=3`.
    pub label: String,
}

/// The paper's Table 1: (what, trigger rate, MSTE).
pub const PAPER_TABLE1: [(&str, f64, f64); 2] = [
    ("paper (this scheme): 51.2 %, 0.0022", 0.512, 0.0022),
    ("paper [44]: 60.4 %, 0.0028", 0.604, 0.0028),
];

/// The figure: every point grey, the front in vermillion and labelled, the named runs of
/// `marks` (e.g. a shipped scenario) in blue and labelled, the paper's two rows.
pub fn pareto_figure(
    points: &[ParetoPoint],
    marks: &[ParetoPoint],
    diverged: usize,
    title: &str,
) -> Figure {
    let pct = |p: &ParetoPoint| (100.0 * p.rate, p.mste);
    let mut front: Vec<&ParetoPoint> = points.iter().filter(|p| p.front).collect();
    front.sort_by(|a, b| a.rate.total_cmp(&b.rate));
    let rest: Vec<(f64, f64)> = points.iter().filter(|p| !p.front).map(pct).collect();
    let front_line = Series::new(
        "",
        front.iter().map(|p| pct(p)).collect(),
        Style::Dashed,
        VERMILLION,
    );
    let mut front_pts = Series::new(
        format!("Pareto front ({} points)", front.len()),
        front.iter().map(|p| pct(p)).collect(),
        Style::Points(7),
        VERMILLION,
    );
    front_pts.point_labels = thin_labels(&front);
    let mut paper = Series::new(
        "paper, Table 1 (quoted)",
        PAPER_TABLE1
            .iter()
            .map(|&(_, r, m)| (100.0 * r, m))
            .collect(),
        Style::Points(8),
        INK,
    );
    paper.point_labels = PAPER_TABLE1
        .iter()
        .map(|&(l, _, _)| l.to_string())
        .collect();
    paper.labels_below = true;
    let mut marked = Series::new(
        "named runs (measured)",
        marks.iter().map(pct).collect(),
        Style::Points(8),
        BLUE,
    );
    marked.point_labels = marks.iter().map(|m| m.label.clone()).collect();
    marked.labels_below = true;
    let mut panel = Panel::new(
        "trigger rate against mean square tracking error",
        "trigger rate (%)",
        "MSTE (log scale)",
    )
    .legend_at(SeriesLabelPosition::UpperRight)
    .with(Series::new(
        format!("sweep point ({})", rest.len()),
        rest,
        Style::Points(5),
        GREY,
    ))
    .with(front_line)
    .with(front_pts)
    .with(paper);
    if !marks.is_empty() {
        panel = panel.with(marked);
    }
    panel.y_log = true;
    panel.x_pad = true;
    panel.notes_below = true;
    if diverged > 0 {
        panel = panel.note(format!("{diverged} diverged point(s) not shown"));
    }
    Figure {
        name: "pareto".into(),
        title: title.to_string(),
        panels: vec![panel],
    }
}

/// The labels of the front's points (sorted by rate), thinned so that they stay legible:
/// coincident points share one label, and a point close to an already labelled one (in the
/// plot's own scale: linear rate, logarithmic MSTE) goes unlabelled.
fn thin_labels(front: &[&ParetoPoint]) -> Vec<String> {
    let span = |v: &mut dyn Iterator<Item = f64>| {
        let (lo, hi) = v.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
        (hi - lo).max(1e-12)
    };
    let mste = |p: &ParetoPoint| p.mste.max(1e-300).log10();
    let all = || {
        front
            .iter()
            .map(|p| (p.rate, mste(p)))
            .chain(PAPER_TABLE1.iter().map(|&(_, r, m)| (r, m.log10())))
    };
    let (sx, sy) = (span(&mut all().map(|v| v.0)), span(&mut all().map(|v| v.1)));
    let mut placed: Vec<(f64, f64)> = Vec::new();
    front
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let here = (p.rate / sx, mste(p) / sy);
            let near = placed
                .iter()
                .any(|q| (q.0 - here.0).abs() < 0.12 && (q.1 - here.1).abs() < 0.07);
            let same: Vec<&str> = front
                .iter()
                .filter(|q| q.rate == p.rate && q.mste == p.mste)
                .map(|q| q.label.as_str())
                .collect();
            if near
                || front[..i]
                    .iter()
                    .any(|q| q.rate == p.rate && q.mste == p.mste)
            {
                return String::new();
            }
            placed.push(here);
            match same.len() {
                1 => same[0].to_string(),
                2 => same.join(" | "),
                n => format!("{} (and {} more)", same[0], n - 1),
            }
        })
        .collect()
}

/// Draws `dir/pareto.png` and `dir/pareto.svg`.
pub fn pareto(
    points: &[ParetoPoint],
    marks: &[ParetoPoint],
    diverged: usize,
    title: &str,
    dir: &Path,
) -> Result<Vec<PathBuf>> {
    pareto_figure(points, marks, diverged, title).save(dir)
}
