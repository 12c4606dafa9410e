//! Figures 2–7 of the paper, for one run.

use plotters::prelude::SeriesLabelPosition;

use super::chart::{BLUE, Figure, GREEN, Panel, Series, Style, VERMILLION, colour};
use sim::summary::count;
use sim::trace::Record;

const K: &str = "k (step)";

fn series(records: &[Record], f: impl Fn(&Record) -> f64) -> Vec<(f64, f64)> {
    records.iter().map(|r| (r.k as f64, f(r))).collect()
}

/// A panel of one line against k: `(title, y label, the line's name)`, its points, its colour.
fn line_panel(
    (title, y, name): (&str, &str, &str),
    points: Vec<(f64, f64)>,
    colour: plotters::style::RGBColor,
) -> Panel {
    Panel::new(title, K, y).with(Series::new(name, points, Style::Line, colour))
}

fn titled(what: &str, run: &str) -> String {
    if run.is_empty() { what.to_string() } else { format!("{what} — {run}") }
}

/// The instants of the events and, for each event after the first, the interval since the
/// previous one: `(k_s, k_s - k_{s-1})`.
pub fn intervals(records: &[Record]) -> Vec<(u64, u64)> {
    let events: Vec<u64> = records.iter().filter(|r| r.event).map(|r| r.k).collect();
    events.windows(2).map(|w| (w[1], w[1] - w[0])).collect()
}

/// Figures 2 to 7 of `records`; `run` names the run in the titles.
pub fn paper_figures(records: &[Record], run: &str) -> Vec<Figure> {
    let n = records.first().map_or(0, |r| r.x.len());
    let events = records.iter().filter(|r| r.event).count();
    let steps = records.len();
    let mste = records.iter().map(|r| r.z1 * r.z1).sum::<f64>() / steps.max(1) as f64;

    let fig2 = Figure {
        name: "fig2".into(),
        title: titled("Fig. 2: output, reference and tracking error", run),
        panels: vec![
            Panel::new("output y(k) and reference yd(k)", K, "y, yd")
                .with(Series::new("y(k)", series(records, |r| r.y), Style::Line, BLUE))
                .with(Series::new("yd(k)", series(records, |r| r.yd), Style::Dashed, VERMILLION)),
            line_panel(
                ("tracking error z1(k) = y(k) - yd(k)", "z1", "z1(k)"),
                series(records, |r| r.z1),
                GREEN,
            )
            .note(format!("MSTE = {mste:.6}")),
        ],
    };

    let fig3 = Figure {
        name: "fig3".into(),
        title: titled("Fig. 3: plant states and observer estimates", run),
        panels: (0..n)
            .map(|i| {
                Panel::new(format!("x{0}(k) and its estimate xhat{0}(k)", i + 1), K, format!("x{}", i + 1))
                    .with(Series::new(
                        format!("x{}(k)", i + 1),
                        series(records, |r| r.x[i]),
                        Style::Line,
                        BLUE,
                    ))
                    .with(Series::new(
                        format!("xhat{}(k)", i + 1),
                        series(records, |r| r.xhat[i]),
                        Style::Dashed,
                        VERMILLION,
                    ))
            })
            .collect(),
    };

    let iv = intervals(records);
    let stats = match iv.iter().map(|v| v.1).max() {
        Some(max) => {
            let mean = iv.iter().map(|v| v.1 as f64).sum::<f64>() / iv.len() as f64;
            format!("interval: mean {mean:.1}, max {}", count(max, "step"))
        }
        None => "fewer than two events: no interval to show".to_string(),
    };
    // The figures go in the caption: a note box would hide the points at the top.
    let caption = format!(
        "{} in {} (trigger rate {:.1} %); {stats}",
        count(events as u64, "event"),
        count(steps as u64, "step"),
        100.0 * events as f64 / steps.max(1) as f64
    );
    let mut p4 = Panel::new(caption, "event instant k_s", "interval k_s - k_(s-1) (steps)")
        // Stems while they stay apart; beyond a few hundred they would merge into a block.
        .with(Series::new(
            "",
            iv.iter().map(|&(k, d)| (k as f64, d as f64)).collect(),
            if iv.len() <= 300 { Style::Stems } else { Style::Points(3) },
            BLUE,
        ));
    p4.x_range = Some((0.0, records.last().map_or(1.0, |r| r.k as f64 + 1.0)));
    let fig4 = Figure {
        name: "fig4".into(),
        title: titled("Fig. 4: intervals between consecutive events", run),
        panels: vec![p4],
    };

    let fig5 = Figure {
        name: "fig5".into(),
        title: titled("Fig. 5: control input and long-term performance estimate", run),
        panels: vec![
            line_panel(("control input u(k)", "u", "u(k)"), series(records, |r| r.u), BLUE),
            line_panel(("critic estimate J(k)", "J", "J(k)"), series(records, |r| r.j), VERMILLION),
        ],
    };

    let mut p6 = Panel::new("norms of the observer weights", K, "|Theta_i|")
        .legend_at(SeriesLabelPosition::LowerRight);
    for i in 0..n {
        p6 = p6.with(Series::new(
            format!("|Theta_{}(k)|", i + 1),
            series(records, |r| r.theta[i]),
            Style::Line,
            colour(i),
        ));
    }
    let fig6 = Figure {
        name: "fig6".into(),
        title: titled("Fig. 6: observer NN weight norms", run),
        panels: vec![p6],
    };

    let fig7 = Figure {
        name: "fig7".into(),
        title: titled("Fig. 7: critic and action NN weight norms", run),
        panels: vec![
            line_panel(("critic weights", "|Wc|", "|Wc(k)|"), series(records, |r| r.wc), BLUE),
            line_panel(("action weights", "|Wa|", "|Wa(k)|"), series(records, |r| r.wa), VERMILLION),
        ],
    };

    vec![fig2, fig3, fig4, fig5, fig6, fig7]
}
