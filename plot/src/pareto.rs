//! A sweep's points in the trigger-rate/MSTE plane, its Pareto front highlighted and every point
//! on it named, its deadlocked points apart, with the paper's Table 1 beside them.

use std::path::{Path, PathBuf};

use anyhow::Result;
use plotters::prelude::SeriesLabelPosition;

use super::chart::{BLUE, Figure, GREY, INK, PURPLE, Panel, Series, Style, VERMILLION};
use sim::summary::count;

/// One non-diverged point of a sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct ParetoPoint {
    /// Trigger rate in `[0, 1]`.
    pub rate: f64,
    pub mste: f64,
    pub front: bool,
    /// Fired only the event at `k = 0` ([`sim::summary::Figures::deadlocked`]): drawn apart,
    /// never on the front.
    pub deadlocked: bool,
    /// Names the point when it is on the front, e.g. `gamma=0.5 kmax=3`: beside it, or by a
    /// number beside it and a numbered entry in the key at the bottom left where the plot has
    /// no room.
    pub label: String,
}

/// The paper's Table 1: (what, trigger rate, MSTE).
pub const PAPER_TABLE1: [(&str, f64, f64); 2] =
    [("paper (this scheme): 51.2 %, 0.0022", 0.512, 0.0022), ("paper [44]: 60.4 %, 0.0028", 0.604, 0.0028)];

/// The figure: the dominated points grey, the deadlocked ones purple, the front in vermillion with
/// every point of it named (beside it, or by a number and a numbered entry in the key at the
/// bottom left, which no point of a front can be below and to the left of), the named runs of
/// `marks` (e.g. a shipped scenario) in blue and labelled, the paper's two rows.
pub fn pareto_figure(points: &[ParetoPoint], marks: &[ParetoPoint], diverged: usize, title: &str) -> Figure {
    let pct = |p: &ParetoPoint| (100.0 * p.rate, p.mste);
    let mut front: Vec<&ParetoPoint> = points.iter().filter(|p| p.front).collect();
    front.sort_by(|a, b| a.rate.total_cmp(&b.rate));
    let rest: Vec<(f64, f64)> = points.iter().filter(|p| !p.front && !p.deadlocked).map(pct).collect();
    let deadlocked: Vec<(f64, f64)> = points.iter().filter(|p| p.deadlocked).map(pct).collect();
    let front_line = Series::new("", front.iter().map(|p| pct(p)).collect(), Style::Dashed, VERMILLION);
    let mut front_pts = Series::new(
        format!("Pareto front ({})", count(front.len() as u64, "point")),
        front.iter().map(|p| pct(p)).collect(),
        Style::Points(7),
        VERMILLION,
    );
    let names = front_names(&front);
    front_pts.point_labels = names.beside;
    // The numbers, below their points (the names beside are above theirs); no legend entry.
    let mut numbers = Series::new("", Vec::new(), Style::Points(7), VERMILLION);
    for (p, n) in front.iter().zip(names.number) {
        if !n.is_empty() {
            numbers.points.push(pct(p));
            numbers.point_labels.push(n);
        }
    }
    numbers.labels_below = true;
    let mut paper = Series::new(
        "paper, Table 1 (quoted)",
        PAPER_TABLE1.iter().map(|&(_, r, m)| (100.0 * r, m)).collect(),
        Style::Points(8),
        INK,
    );
    paper.point_labels = PAPER_TABLE1.iter().map(|&(l, _, _)| l.to_string()).collect();
    paper.labels_below = true;
    let mut marked =
        Series::new("named runs (measured)", marks.iter().map(pct).collect(), Style::Points(8), BLUE);
    marked.point_labels = marks.iter().map(|m| m.label.clone()).collect();
    marked.labels_below = true;
    let mut panel =
        Panel::new("trigger rate against mean square tracking error", "trigger rate (%)", "MSTE (log scale)")
            .legend_at(SeriesLabelPosition::UpperRight)
            .with(Series::new(format!("sweep point ({})", rest.len()), rest, Style::Points(5), GREY))
            .with(Series::new(
                format!("deadlocked: only the event at k = 0 ({})", deadlocked.len()),
                deadlocked,
                Style::Points(5),
                PURPLE,
            ))
            .with(front_line)
            .with(front_pts)
            .with(numbers)
            .with(paper);
    panel.notes = names.key;
    if !marks.is_empty() {
        panel = panel.with(marked);
    }
    panel.y_log = true;
    panel.x_pad = true;
    panel.notes_below = true;
    if diverged > 0 {
        panel = panel.note(format!("{} not shown", count(diverged as u64, "diverged point")));
    }
    Figure { name: "pareto".into(), title: title.to_string(), panels: vec![panel] }
}

/// How the front's points (sorted by rate) are named, one entry per point in `beside` and
/// `number` (at most one of the two non-empty): coincident points are one spot, named by all
/// their labels at its first point; a spot far enough from the ones already named (in the plot's
/// own scale: linear rate, logarithmic MSTE) and of at most two points gets its names `beside`
/// it (above); every other spot gets a `number` (below it) and the entry `number: names` in the
/// `key`.
#[derive(Debug, Default)]
struct FrontNames {
    beside: Vec<String>,
    number: Vec<String>,
    key: Vec<String>,
}

fn front_names(front: &[&ParetoPoint]) -> FrontNames {
    let span = |v: &mut dyn Iterator<Item = f64>| {
        let (lo, hi) = v.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(x), b.max(x)));
        (hi - lo).max(1e-12)
    };
    let mste = |p: &ParetoPoint| p.mste.max(1e-300).log10();
    let all = || {
        front.iter().map(|p| (p.rate, mste(p))).chain(PAPER_TABLE1.iter().map(|&(_, r, m)| (r, m.log10())))
    };
    let (sx, sy) = (span(&mut all().map(|v| v.0)), span(&mut all().map(|v| v.1)));
    let mut placed: Vec<(f64, f64)> = Vec::new();
    let mut names = FrontNames::default();
    for (i, &p) in front.iter().enumerate() {
        let coincident = |q: &&&ParetoPoint| q.rate == p.rate && q.mste == p.mste;
        let (mut beside, mut number) = (String::new(), String::new());
        if !front[..i].iter().any(|q| coincident(&q)) {
            let same: Vec<&str> = front.iter().filter(coincident).map(|q| q.label.as_str()).collect();
            let here = (p.rate / sx, mste(p) / sy);
            let near = placed.iter().any(|q| (q.0 - here.0).abs() < 0.12 && (q.1 - here.1).abs() < 0.07);
            if near || same.len() > 2 {
                number = (names.key.len() + 1).to_string();
                names.key.push(format!("{number}: {}", same.join(" | ")));
            } else {
                placed.push(here);
                beside = same.join(" | ");
            }
        }
        names.beside.push(beside);
        names.number.push(number);
    }
    names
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

#[cfg(test)]
mod tests {
    use super::*;

    fn point(rate: f64, mste: f64, front: bool, deadlocked: bool, label: &str) -> ParetoPoint {
        ParetoPoint { rate, mste, front, deadlocked, label: label.to_string() }
    }

    fn series<'a>(f: &'a Figure, starts: &str) -> Vec<&'a Series> {
        f.panels[0].series.iter().filter(|s| s.label.starts_with(starts)).collect()
    }

    #[test]
    fn every_front_point_is_named_beside_it_or_by_a_numbered_entry_in_the_key() {
        // Twelve front points crowded together, three coincident ones, one far off, a dominated
        // point and a deadlocked one.
        let mut points: Vec<ParetoPoint> = (0..12)
            .map(|i| {
                let r = 0.30 + 0.01 * i as f64;
                point(r, 0.005 - 0.0001 * i as f64, true, false, &format!("crowd={i}"))
            })
            .collect();
        for t in ["tie=a", "tie=b", "tie=c"] {
            points.push(point(0.6, 0.002, true, false, t));
        }
        points.push(point(0.95, 0.0009, true, false, "far=1"));
        points.push(point(0.7, 0.01, false, false, "dominated=1"));
        points.push(point(0.0004, 0.47, false, true, "stuck=1"));
        let f = pareto_figure(&points, &[], 0, "t");
        let front = series(&f, "Pareto front (16 points)");
        assert_eq!(front.len(), 1);
        let front = front[0];
        let numbered: Vec<(&str, &str)> = f.panels[0]
            .notes
            .iter()
            .filter_map(|l| l.split_once(": "))
            .filter(|(n, _)| n.parse::<usize>().is_ok())
            .collect();
        // The numbers' series: no legend entry, one number below each numbered point.
        let numbers = f.panels[0].series.iter().find(|s| s.label.is_empty() && s.labels_below).unwrap();
        let (mut beside, mut by_number) = (0, 0);
        for p in points.iter().filter(|p| p.front) {
            let at = (100.0 * p.rate, p.mste);
            let first = front.points.iter().position(|&q| q == at);
            let text = &front.point_labels[first.expect("every front point is drawn")];
            if text.split(" | ").any(|l| l == p.label) {
                beside += 1;
                continue;
            }
            let n = numbers.points.iter().position(|&q| q == at);
            let text = &numbers.point_labels[n.unwrap_or_else(|| panic!("`{}` is not named", p.label))];
            let entry = numbered.iter().find(|(n, _)| n == text);
            let (_, names) = entry.unwrap_or_else(|| panic!("`{}` is not named: `{text}`", p.label));
            assert!(names.split(" | ").any(|l| l == p.label), "{}: {names}", p.label);
            by_number += 1;
        }
        assert!(beside > 0 && by_number > 0, "{beside} beside, {by_number} numbered");
        // Numbers run 1, 2, ..., one key entry each.
        let numbers: Vec<usize> = numbered.iter().map(|(n, _)| n.parse().unwrap()).collect();
        assert_eq!(numbers, (1..=numbers.len()).collect::<Vec<_>>());
        // The three coincident points are one spot with one number, naming all three.
        assert!(numbered.iter().any(|(_, names)| *names == "tie=a | tie=b | tie=c"), "{numbered:?}");
        assert_eq!(f.panels[0].notes.len(), numbers.len(), "the key holds only the numbered entries");
        // Nobody else's label is written anywhere.
        let all: String = f.panels[0]
            .series
            .iter()
            .flat_map(|s| s.point_labels.iter().chain([&s.label]))
            .chain(&f.panels[0].notes)
            .cloned()
            .collect();
        assert!(!all.contains("dominated=1") && !all.contains("stuck=1"));
    }

    #[test]
    fn deadlocked_points_are_drawn_apart_from_the_dominated_ones() {
        let points = [
            point(0.0004, 0.47, false, true, "a"),
            point(0.0004, 0.48, false, true, "b"),
            point(0.5, 0.01, false, false, "c"),
            point(0.4, 0.005, true, false, "d"),
        ];
        let f = pareto_figure(&points, &[], 2, "t");
        let stuck = series(&f, "deadlocked");
        assert_eq!(stuck.len(), 1);
        assert_eq!(stuck[0].label, "deadlocked: only the event at k = 0 (2)");
        assert_eq!(stuck[0].points, [(100.0 * 0.0004, 0.47), (100.0 * 0.0004, 0.48)]);
        assert_eq!(series(&f, "sweep point")[0].points, [(50.0, 0.01)]);
        assert_eq!(f.panels[0].notes, ["2 diverged points not shown"]);
        let f = pareto_figure(&points, &[], 1, "t");
        assert_eq!(f.panels[0].notes, ["1 diverged point not shown"]);
    }
}
