//! Parameter sweeps: the in-process simulator over the cartesian product of a few scenario keys'
//! values, in parallel, with the trigger-rate/MSTE Pareto front marked. Diverged and deadlocked
//! points ([`Figures::deadlocked`]: one event, the loop never learns) are marked apart and kept
//! off the front.

use std::ops::ControlFlow;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail};
use proto::{Override, Pattern, Scenario};
use rayon::prelude::*;

use crate::links::LinkCount;
use crate::simulate::simulate_with;
use crate::summary::{Figures, Tally, count};

/// One `--grid KEY=V1,V2,...`: a scenario key (as for `--set`) and the values it takes.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    pub key: String,
    pub values: Vec<String>,
}

impl std::str::FromStr for Axis {
    type Err = String;
    fn from_str(raw: &str) -> Result<Self, String> {
        let (key, values) =
            raw.split_once('=').ok_or_else(|| format!("--grid `{raw}`: expected KEY=V1,V2,..."))?;
        let key = key.trim();
        if key.is_empty() {
            return Err(format!("--grid `{raw}`: empty key"));
        }
        let values: Vec<String> = split_top_level(values).into_iter().map(|v| v.trim().to_string()).collect();
        if let Some(i) = values.iter().position(String::is_empty) {
            return Err(format!("--grid `{raw}`: value {} of `{key}` is empty", i + 1));
        }
        Ok(Axis { key: key.to_string(), values })
    }
}

/// Splits `s` at the commas outside brackets and parentheses, so that `[1, 2],[3, 4]` is two
/// TOML arrays and `a (b, c),d` two labels.
pub fn split_top_level(s: &str) -> Vec<&str> {
    let mut parts = Vec::new();
    let (mut depth, mut start) = (0i32, 0);
    for (i, c) in s.char_indices() {
        match c {
            '[' | '(' | '{' => depth += 1,
            ']' | ')' | '}' => depth -= 1,
            ',' if depth == 0 => {
                parts.push(&s[start..i]);
                start = i + 1;
            }
            _ => {}
        }
    }
    parts.push(&s[start..]);
    parts
}

/// One point of the grid: the value of each axis and the scenario they make.
#[derive(Debug, Clone)]
pub struct Point {
    pub values: Vec<String>,
    pub scenario: Scenario,
}

/// Every point of the grid over `scenario` with `set` applied, first axis slowest. Each point is
/// loaded and validated here, so that a bad key or value fails before anything runs; the error
/// names the point and the key.
pub fn points(scenario: &str, set: &[Override], grid: &[Axis]) -> Result<Vec<Point>> {
    if grid.is_empty() {
        bail!("no --grid given: nothing to sweep");
    }
    for (i, a) in grid.iter().enumerate() {
        if grid[..i].iter().any(|b| b.key == a.key) {
            bail!("--grid `{}` is given twice", a.key);
        }
    }
    let mut combos: Vec<Vec<String>> = vec![Vec::new()];
    for a in grid {
        combos = combos
            .into_iter()
            .flat_map(|c| a.values.iter().map(move |v| [c.clone(), vec![v.clone()]].concat()))
            .collect();
    }
    combos
        .into_iter()
        .map(|values| {
            let here = describe(grid, &values);
            let mut overrides = set.to_vec();
            for (a, v) in grid.iter().zip(&values) {
                let o: Override = format!("{}={v}", a.key)
                    .parse()
                    .map_err(|e: String| anyhow::anyhow!("grid point {here}: {e}"))?;
                overrides.push(o);
            }
            let scenario =
                Scenario::load(scenario, &overrides).with_context(|| format!("grid point {here}"))?;
            Ok(Point { values, scenario })
        })
        .collect()
}

fn describe(grid: &[Axis], values: &[String]) -> String {
    grid.iter().zip(values).map(|(a, v)| format!("{}={v}", a.key)).collect::<Vec<_>>().join(", ")
}

/// One row of `sweep.csv`.
#[derive(Debug, Clone)]
pub struct Row {
    pub values: Vec<String>,
    pub figures: Figures,
    pub pareto: bool,
}

impl Row {
    pub fn diverged(&self) -> bool {
        self.figures.diverged.is_some()
    }

    pub fn deadlocked(&self) -> bool {
        self.figures.deadlocked()
    }
}

/// A finished sweep.
#[derive(Debug, Clone)]
pub struct Sweep {
    pub scenario: String,
    pub pattern: Pattern,
    pub keys: Vec<String>,
    pub rows: Vec<Row>,
}

/// A point of the trigger-rate/MSTE plane, for [`pareto_front`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    pub rate: f64,
    pub mste: f64,
    pub diverged: bool,
    /// One event in the whole run ([`Figures::deadlocked`]): its trigger rate is the lowest
    /// there is, for a loop that never learned.
    pub deadlocked: bool,
}

/// Which outcomes are on the Pareto front of minimising both trigger rate and MSTE, over the
/// outcomes that neither diverged nor deadlocked (and have finite figures). An outcome is on the
/// front when no other such outcome is at least as good in both and strictly better in one;
/// equal outcomes do not dominate each other, so ties are all on the front.
pub fn pareto_front(outcomes: &[Outcome]) -> Vec<bool> {
    let eligible = |o: &Outcome| !o.diverged && !o.deadlocked && o.rate.is_finite() && o.mste.is_finite();
    outcomes
        .iter()
        .map(|p| {
            eligible(p)
                && !outcomes.iter().any(|q| {
                    eligible(q)
                        && q.rate <= p.rate
                        && q.mste <= p.mste
                        && (q.rate < p.rate || q.mste < p.mste)
                })
        })
        .collect()
}

/// Runs every point under `pattern` in parallel, calling `tick` once a point is done (a
/// progress bar's step), and marks the Pareto front. `None` if `stop` was set: every run ends at
/// the step it was set in.
pub fn evaluate(
    scenario: &str,
    pattern: Pattern,
    grid: &[Axis],
    points: Vec<Point>,
    tick: impl Fn() + Sync,
    stop: &AtomicBool,
) -> Option<Sweep> {
    let mut rows: Vec<Row> = points
        .into_par_iter()
        .map(|p| {
            let (figures, _) = figures(&p.scenario, pattern, stop)?;
            tick();
            Some(Row { values: p.values, figures, pareto: false })
        })
        .collect::<Option<_>>()?;
    mark_front(&mut rows);
    Some(Sweep {
        scenario: scenario.to_string(),
        pattern,
        keys: grid.iter().map(|a| a.key.clone()).collect(),
        rows,
    })
}

/// Marks the rows on the Pareto front of trigger rate against MSTE ([`pareto_front`]).
pub fn mark_front(rows: &mut [Row]) {
    let outcomes: Vec<Outcome> = rows
        .iter()
        .map(|r| Outcome {
            rate: r.figures.trigger_rate,
            mste: r.figures.mste,
            diverged: r.diverged(),
            deadlocked: r.deadlocked(),
        })
        .collect();
    for (r, on) in rows.iter_mut().zip(pareto_front(&outcomes)) {
        r.pareto = on;
    }
}

/// Runs `s` under `pattern`, summed up as it goes: its figures and links, or `None` if `stop`
/// was set (the run ends at that step).
pub(crate) fn figures(
    s: &Scenario,
    pattern: Pattern,
    stop: &AtomicBool,
) -> Option<(Figures, Vec<LinkCount>)> {
    let mut tally = Tally::default();
    let end = simulate_with(s, pattern, |r| {
        tally.add(r);
        if stop.load(Ordering::Relaxed) { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
    });
    (!end.stopped).then(|| (tally.figures(end.divergence.as_ref().map(|d| d.to_string())), end.links))
}

impl Sweep {
    /// The CSV header: one column per grid key, then the figures, then 0/1 flags: `diverged`,
    /// `deadlocked` (one event: [`Figures::deadlocked`]) and `pareto` (on the front).
    pub fn header(&self) -> Vec<String> {
        let mut h = self.keys.clone();
        h.extend(["events", "trigger_rate", "mste", "diverged", "deadlocked", "pareto"].map(String::from));
        h
    }

    pub fn write_csv(&self, path: &Path) -> Result<()> {
        crate::files::write_atomic(path, |out| self.write_rows(out))
    }

    fn write_rows(&self, out: impl std::io::Write) -> Result<()> {
        let mut w = csv::Writer::from_writer(out);
        w.write_record(self.header())?;
        for r in &self.rows {
            let mut row = r.values.clone();
            row.extend([
                r.figures.events.to_string(),
                r.figures.trigger_rate.to_string(),
                r.figures.mste.to_string(),
                u8::from(r.diverged()).to_string(),
                u8::from(r.deadlocked()).to_string(),
                u8::from(r.pareto).to_string(),
            ]);
            w.write_record(&row)?;
        }
        w.flush()?;
        Ok(())
    }

    /// A short label of a row: each key's last part and its value.
    pub fn label(&self, r: &Row) -> String {
        self.keys
            .iter()
            .zip(&r.values)
            .map(|(k, v)| format!("{}={v}", k.rsplit('.').next().unwrap_or(k)))
            .collect::<Vec<_>>()
            .join(" ")
    }

    /// The front's rows, by trigger rate, as a text table.
    pub fn front_table(&self) -> String {
        let mut front: Vec<&Row> = self.rows.iter().filter(|r| r.pareto).collect();
        front.sort_by(|a, b| a.figures.trigger_rate.total_cmp(&b.figures.trigger_rate));
        let diverged = self.rows.iter().filter(|r| r.diverged()).count();
        let deadlocked = self.rows.iter().filter(|r| r.deadlocked()).count();
        let mut out = format!(
            "sweep of {} ({}): {}, {diverged} diverged, {deadlocked} deadlocked (one event), {} on the Pareto front\n",
            self.scenario,
            self.pattern,
            count(self.rows.len() as u64, "point"),
            front.len()
        );
        let width = self.keys.iter().map(|k| k.len().max(8) + 2).collect::<Vec<_>>();
        for (k, w) in self.keys.iter().zip(&width) {
            out += &format!("{k:<w$}");
        }
        out += &format!("{:>8}{:>14}{:>12}\n", "events", "trigger rate", "MSTE");
        for r in front {
            for (v, w) in r.values.iter().zip(&width) {
                out += &format!("{v:<w$}");
            }
            out += &format!(
                "{:>8}{:>14}{:>12.6}\n",
                r.figures.events,
                format!("{:.1} %", 100.0 * r.figures.trigger_rate),
                r.figures.mste
            );
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn o(rate: f64, mste: f64) -> Outcome {
        Outcome { rate, mste, diverged: false, deadlocked: false }
    }

    #[test]
    fn the_front_keeps_ties_drops_dominated_diverged_and_deadlocked_points() {
        let set = [
            o(0.2, 0.010),                                   // 0 front: lowest rate
            o(0.5, 0.003),                                   // 1 front
            o(0.5, 0.003),                                   // 2 front: tie with 1
            o(0.5, 0.004),                                   // 3 dominated by 1 (same rate, worse MSTE)
            o(0.6, 0.003),                                   // 4 dominated by 1 (same MSTE, higher rate)
            o(0.9, 0.020),                                   // 5 dominated by 0 in both
            Outcome { diverged: true, ..o(0.1, 0.001) },     // 6 diverged: excluded, dominates nothing
            o(1.0, 0.001),                                   // 7 front: lowest MSTE among the rest
            o(0.3, f64::NAN),                                // 8 not finite: excluded
            Outcome { deadlocked: true, ..o(0.0004, 0.47) }, // 9 deadlocked: excluded although its rate is the lowest
            Outcome { deadlocked: true, ..o(0.1, 0.0001) }, // 10 deadlocked: excluded, dominates nothing (it would dominate 0 and 7)
        ];
        assert_eq!(
            pareto_front(&set),
            [true, true, true, false, false, false, false, true, false, false, false]
        );
        assert_eq!(pareto_front(&[]), Vec::<bool>::new());
        assert_eq!(pareto_front(&[Outcome { diverged: true, ..o(0.1, 0.1) }]), [false]);
    }

    #[test]
    fn grid_values_split_at_top_level_commas_only() {
        let a: Axis = "observer.kappa=[-0.6, -0.2],[-0.5, -0.1]".parse().unwrap();
        assert_eq!(a.values, ["[-0.6, -0.2]", "[-0.5, -0.1]"]);
        let a: Axis = " trigger.kmax = 2, 3 ,none".parse().unwrap();
        assert_eq!(
            (a.key.as_str(), a.values.as_slice()),
            ("trigger.kmax", &["2", "3", "none"].map(String::from)[..])
        );
        assert!("trigger.gamma".parse::<Axis>().is_err());
        assert!("trigger.gamma=1,,2".parse::<Axis>().is_err());
        assert!("=1".parse::<Axis>().is_err());
    }

    #[test]
    fn points_are_the_cartesian_product_first_axis_slowest() {
        let grid: Vec<Axis> =
            ["trigger.gamma=0,1", "trigger.kmax=2,none,5"].iter().map(|s| s.parse().unwrap()).collect();
        let ps = points("paper", &["steps=10".parse().unwrap()], &grid).unwrap();
        let got: Vec<(f64, Option<u64>)> =
            ps.iter().map(|p| (p.scenario.trigger.gamma, p.scenario.trigger.kmax)).collect();
        assert_eq!(
            got,
            [(0.0, Some(2)), (0.0, None), (0.0, Some(5)), (1.0, Some(2)), (1.0, None), (1.0, Some(5))]
        );
        assert!(ps.iter().all(|p| p.scenario.steps == 10));
    }

    #[test]
    fn a_bad_grid_point_is_named() {
        let grid: Vec<Axis> =
            ["trigger.gamma=0,-1", "trigger.kmax=2"].iter().map(|s| s.parse().unwrap()).collect();
        let e = format!("{:#}", points("paper", &[], &grid).unwrap_err());
        assert!(
            e.contains("grid point trigger.gamma=-1, trigger.kmax=2") && e.contains("`trigger.gamma`"),
            "{e}"
        );
        let dup: Vec<Axis> = ["trigger.a=1", "trigger.a=2"].iter().map(|s| s.parse().unwrap()).collect();
        assert!(points("paper", &[], &dup).unwrap_err().to_string().contains("twice"));
    }
}
