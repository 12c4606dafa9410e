//! `etcnet link-sweep`: the networked loop's MSTE and its event link's frames against one setting
//! of the link model (`docs/NETWORK.md`), for several schemes side by side, over several seeds:
//! the in-process sim in parallel, or the same points as three processes each (lock-step: the same
//! figures, bit for bit). Diverged points are kept and shown as diverged.

use std::path::Path;
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result, anyhow, bail};
use proto::{Link, Override, Pattern, Scenario};
use rayon::prelude::*;

use crate::links::LinkCount;
use crate::summary::Figures;
use crate::sweep::{Axis, figures, split_top_level};

/// One scheme of the comparison: a scenario with its own overrides, and what to call it.
#[derive(Debug, Clone, PartialEq)]
pub struct Scheme {
    pub label: String,
    pub scenario: String,
    pub set: Vec<Override>,
}

impl std::str::FromStr for Scheme {
    type Err = String;
    /// `[LABEL=]SCENARIO[,KEY=VALUE...]`, e.g. `paper_watch + ack=paper_watch,trigger.ack=true`;
    /// without a label the whole text names it.
    fn from_str(raw: &str) -> Result<Self, String> {
        let parts = split_top_level(raw);
        let (label, scenario) = match parts[0].split_once('=') {
            Some((label, scenario)) => (label.trim().to_string(), scenario.trim()),
            None => (raw.trim().to_string(), parts[0].trim()),
        };
        if label.is_empty() || scenario.is_empty() {
            return Err(format!("--scheme `{raw}`: expected [LABEL=]SCENARIO[,KEY=VALUE...]"));
        }
        let set = parts[1..]
            .iter()
            .map(|p| p.parse::<Override>().map_err(|e| format!("--scheme `{raw}`: {e}")))
            .collect::<Result<_, _>>()?;
        Ok(Scheme { label, scenario: scenario.to_string(), set })
    }
}

/// The schemes the issue compares: the time-triggered loop (of `paper`, which is `paper_kmax`'s,
/// and of `paper_watch`, whose learning is retuned), `paper_kmax`, `paper_watch`, and
/// `paper_watch` with the acknowledgement-aware trigger.
pub fn default_schemes() -> Vec<Scheme> {
    [
        "time-triggered (paper)=paper,trigger.mode=time",
        "time-triggered (paper_watch)=paper_watch,trigger.mode=time",
        "paper_kmax",
        "paper_watch",
        "paper_watch + ack=paper_watch,trigger.ack=true",
    ]
    .iter()
    .map(|s| s.parse().expect("a valid scheme"))
    .collect()
}

/// One run of the sweep: which scheme, which value of the axis, which seed, and its scenario.
#[derive(Debug, Clone)]
pub struct Point {
    pub scheme: usize,
    pub value: usize,
    pub seed: u64,
    pub scenario: Scenario,
}

/// The runs of a sweep, every scenario loaded and checked before any runs.
#[derive(Debug, Clone)]
pub struct Plan {
    pub key: String,
    /// The axis' values as given and as numbers (the x of the figure).
    pub values: Vec<(String, f64)>,
    pub schemes: Vec<Scheme>,
    pub points: Vec<Point>,
}

/// Every (scheme, value, seed) of the sweep: scheme by scheme, value by value, `link.seed` from
/// `seed_from` to `seed_from + seeds - 1`. `set` applies to every scheme before its own overrides.
pub fn plan(schemes: Vec<Scheme>, set: &[Override], axis: &Axis, seeds: u64, seed_from: u64) -> Result<Plan> {
    if schemes.is_empty() || seeds == 0 {
        bail!("nothing to sweep: {} schemes and {seeds} seeds", schemes.len());
    }
    let values = axis
        .values
        .iter()
        .map(|v| {
            v.parse::<f64>()
                .map(|x| (v.clone(), x))
                .map_err(|_| anyhow!("--axis {}: value `{v}` is not a number", axis.key))
        })
        .collect::<Result<Vec<_>>>()?;
    let mut points = Vec::new();
    for (i, scheme) in schemes.iter().enumerate() {
        for (j, (v, _)) in values.iter().enumerate() {
            for seed in seed_from..seed_from.saturating_add(seeds) {
                let here = format!("scheme `{}`, {}={v}, link.seed={seed}", scheme.label, axis.key);
                let mut o: Vec<Override> = set.to_vec();
                o.extend(scheme.set.iter().cloned());
                for extra in [format!("{}={v}", axis.key), format!("link.seed={seed}")] {
                    o.push(extra.parse().map_err(|e: String| anyhow!("{here}: {e}"))?);
                }
                let scenario = Scenario::load(&scheme.scenario, &o).with_context(|| here.clone())?;
                scenario
                    .link
                    .check_clock(proto::Clock::Lockstep)
                    .map_err(|(key, reason)| anyhow!("{here}: key `{key}`: {reason}"))?;
                points.push(Point { scheme: i, value: j, seed, scenario });
            }
        }
    }
    Ok(Plan { key: axis.key.clone(), values, schemes, points })
}

/// The event link's frames in one run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EventLink {
    pub sent: u64,
    pub dropped: u64,
    pub delayed: u64,
    pub received: u64,
}

impl EventLink {
    pub fn of(links: &[LinkCount]) -> Self {
        links
            .iter()
            .find(|l| (l.from, l.to, l.channel) == (Link::EVENT.from, Link::EVENT.to, Link::EVENT.channel))
            .map_or_else(Self::default, |l| Self {
                sent: l.sent.messages,
                dropped: l.dropped,
                delayed: l.delayed,
                received: l.received.messages,
            })
    }
}

/// One finished run.
#[derive(Debug, Clone)]
pub struct Row {
    pub scheme: usize,
    pub value: usize,
    pub seed: u64,
    pub figures: Figures,
    pub event: EventLink,
}

/// A finished sweep.
#[derive(Debug, Clone)]
pub struct LinkSweep {
    pub key: String,
    pub values: Vec<(String, f64)>,
    pub schemes: Vec<String>,
    pub rows: Vec<Row>,
    /// Three processes per point (`false`: the in-process sim).
    pub processes: bool,
}

/// A cell whose mean MSTE is more than this many times the first row's (the axis' first value,
/// the perfect link in the shipped sweeps) is marked with the ratio: it tracks less well than
/// the goal of `docs/DELAY.md` asks, or not at all, without having diverged.
pub const TRACKS: f64 = 2.0;

/// One point's runs over the seeds, summed up.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Cell {
    pub runs: u64,
    /// Runs that diverged.
    pub diverged: u64,
    /// Mean, least and greatest MSTE of the runs that did not diverge (NaN if none).
    pub mste: f64,
    pub mste_min: f64,
    pub mste_max: f64,
    /// Mean event-link frames over all runs.
    pub sent: f64,
    pub received: f64,
    /// The earliest step a run diverged at, if one did.
    pub diverged_at: Option<u64>,
}

fn finish(plan: Plan, rows: Vec<Row>, processes: bool) -> LinkSweep {
    LinkSweep {
        key: plan.key,
        values: plan.values,
        schemes: plan.schemes.into_iter().map(|s| s.label).collect(),
        rows,
        processes,
    }
}

/// Runs every point with the in-process sim (networked, lock-step), in parallel. `None` if
/// `stop` was set: every run ends at the step it was set in.
pub fn run_sim(plan: Plan, stop: &AtomicBool) -> Option<LinkSweep> {
    let rows = plan
        .points
        .par_iter()
        .map(|p| {
            let (figures, links) = figures(&p.scenario, Pattern::Networked, stop)?;
            Some(Row {
                scheme: p.scheme,
                value: p.value,
                seed: p.seed,
                figures,
                event: EventLink::of(&links),
            })
        })
        .collect::<Option<_>>()?;
    Some(finish(plan, rows, false))
}

/// Runs every point as three processes (lock-step), one after the other, with `launch`: a run's
/// figures and links (`etcnet run`'s, without its baseline). The rows are the sim's, bit for bit,
/// but for the frame counts of a run that diverged: those are the frames sent until each node
/// stopped, and the sim stops all three at the step that diverged, the processes each on its own
/// (a step later at most).
pub fn run_processes(
    plan: Plan,
    mut launch: impl FnMut(&Scenario) -> Result<(Figures, Vec<LinkCount>)>,
) -> Result<LinkSweep> {
    let mut rows = Vec::with_capacity(plan.points.len());
    for p in &plan.points {
        let (figures, links) = launch(&p.scenario).with_context(|| {
            format!(
                "scheme `{}`, {}={}, link.seed={}",
                plan.schemes[p.scheme].label, plan.key, plan.values[p.value].0, p.seed
            )
        })?;
        rows.push(Row {
            scheme: p.scheme,
            value: p.value,
            seed: p.seed,
            figures,
            event: EventLink::of(&links),
        });
    }
    Ok(finish(plan, rows, true))
}

impl LinkSweep {
    /// The runs of scheme `i` at value `j`, summed up.
    pub fn cell(&self, i: usize, j: usize) -> Cell {
        let runs: Vec<&Row> = self.rows.iter().filter(|r| r.scheme == i && r.value == j).collect();
        let ok: Vec<f64> =
            runs.iter().filter(|r| r.figures.diverged.is_none()).map(|r| r.figures.mste).collect();
        let n = runs.len().max(1) as f64;
        let mean = |v: &[f64]| if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 };
        Cell {
            runs: runs.len() as u64,
            diverged: (runs.len() - ok.len()) as u64,
            mste: mean(&ok),
            mste_min: ok.iter().copied().fold(f64::NAN, f64::min),
            mste_max: ok.iter().copied().fold(f64::NAN, f64::max),
            sent: runs.iter().map(|r| r.event.sent as f64).sum::<f64>() / n,
            received: runs.iter().map(|r| r.event.received as f64).sum::<f64>() / n,
            // A diverged run's last step is the one it diverged at.
            diverged_at: runs
                .iter()
                .filter(|r| r.figures.diverged.is_some())
                .map(|r| r.figures.steps.saturating_sub(1))
                .min(),
        }
    }

    /// One CSV row per run: scheme, the axis value, seed, the run's figures and its event link.
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        crate::files::write_atomic(path, |out| {
            let mut w = csv::Writer::from_writer(out);
            w.write_record([
                "scheme",
                &self.key,
                "seed",
                "steps",
                "events",
                "trigger_rate",
                "mste",
                "diverged",
                "event_sent",
                "event_dropped",
                "event_delayed",
                "event_received",
            ])?;
            for r in &self.rows {
                let f = &r.figures;
                w.write_record([
                    self.schemes[r.scheme].clone(),
                    self.values[r.value].0.clone(),
                    r.seed.to_string(),
                    f.steps.to_string(),
                    f.events.to_string(),
                    f.trigger_rate.to_string(),
                    f.mste.to_string(),
                    f.diverged.clone().unwrap_or_default(),
                    r.event.sent.to_string(),
                    r.event.dropped.to_string(),
                    r.event.delayed.to_string(),
                    r.event.received.to_string(),
                ])?;
            }
            w.flush()?;
            Ok(())
        })
    }

    /// A Markdown table: one row per value of the axis, one column per scheme, each cell the mean
    /// MSTE over the seeds that did not diverge and the event link's frames sent and received.
    pub fn markdown(&self) -> String {
        let seeds = self.rows.iter().map(|r| r.seed).collect::<std::collections::BTreeSet<_>>().len();
        let mut out = format!(
            "Each cell: MSTE (mean over {}{}) · event-link frames sent → received{}.\n\n| `{}` |",
            crate::summary::count(seeds as u64, "seed"),
            if seeds > 1 { " that did not diverge, with its range" } else { "" },
            if self.processes { "; three processes per run" } else { "" },
            self.key
        );
        for s in &self.schemes {
            out += &format!(" {s} |");
        }
        out += &format!("\n|---|{}\n", "---|".repeat(self.schemes.len()));
        for (j, (v, _)) in self.values.iter().enumerate() {
            out += &format!("| {v} |");
            for i in 0..self.schemes.len() {
                out += &format!(" {} |", self.cell_text(i, j));
            }
            out += "\n";
        }
        out
    }

    fn cell_text(&self, i: usize, j: usize) -> String {
        let c = self.cell(i, j);
        let frames = format!("{:.0} → {:.0}", c.sent, c.received);
        let at = c.diverged_at.map_or(String::new(), |k| format!(" at step {k}"));
        if c.diverged == c.runs {
            let all = if c.runs > 1 { format!(", all {}, first", c.runs) } else { String::new() };
            return format!("**diverged**{all}{at} · {frames}");
        }
        let mut mste = format!("{:.6}", c.mste);
        if c.runs > 1 {
            mste += &format!(" [{:.6}, {:.6}]", c.mste_min, c.mste_max);
        }
        if c.diverged > 0 {
            mste += &format!(" (**{} of {} diverged**, first{at})", c.diverged, c.runs);
        }
        // A run that neither diverged nor tracks as well as at the axis' first value says so.
        let first = self.cell(i, 0).mste;
        if j > 0 && c.mste > TRACKS * first {
            mste += &format!(" (**{:.1}x** the first row's)", c.mste / first);
        }
        format!("{mste} · {frames}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scheme_is_a_label_a_scenario_and_overrides() {
        let s: Scheme =
            "watch + ack=paper_watch,trigger.ack=true,observer.kappa=[-0.6, -0.2]".parse().unwrap();
        assert_eq!((s.label.as_str(), s.scenario.as_str(), s.set.len()), ("watch + ack", "paper_watch", 2));
        let s: Scheme = "paper_kmax".parse().unwrap();
        assert_eq!((s.label.as_str(), s.scenario.as_str(), s.set.len()), ("paper_kmax", "paper_kmax", 0));
        assert!("=paper".parse::<Scheme>().is_err());
        assert!("x=paper,novalue".parse::<Scheme>().is_err());
        assert_eq!(default_schemes().len(), 5);
    }

    #[test]
    fn a_plan_has_every_scheme_value_and_seed_and_names_a_bad_one() {
        let axis: Axis = "link.event.loss=0,0.5".parse().unwrap();
        let p = plan(default_schemes(), &["steps=10".parse().unwrap()], &axis, 2, 7).unwrap();
        assert_eq!(p.points.len(), 5 * 2 * 2);
        let last = p.points.last().unwrap();
        assert_eq!((last.scheme, last.value, last.seed), (4, 1, 8));
        assert!(last.scenario.trigger.ack && last.scenario.link.seed == 8 && last.scenario.steps == 10);
        assert_eq!(last.scenario.link.event.as_ref().unwrap().loss, 0.5);
        let bad: Axis = "link.event.loss=0,1.5".parse().unwrap();
        let e = format!("{:#}", plan(default_schemes(), &[], &bad, 1, 1).unwrap_err());
        assert!(e.contains("link.event.loss=1.5") && e.contains("`link.event.loss`"), "{e}");
        let words: Axis = "trigger.mode=time,event".parse().unwrap();
        assert!(plan(default_schemes(), &[], &words, 1, 1).unwrap_err().to_string().contains("not a number"));
        let ms: Axis = "link.event.delay_ms=1".parse().unwrap();
        assert!(
            format!("{:#}", plan(default_schemes(), &[], &ms, 1, 1).unwrap_err()).contains("real time only")
        );
    }

    #[test]
    fn cells_keep_diverged_runs_apart_and_count_them() {
        let axis: Axis = "link.event.delay=0".parse().unwrap();
        let sweep = LinkSweep {
            key: axis.key,
            values: vec![("0".into(), 0.0)],
            schemes: vec!["a".into()],
            rows: [(0.5, None), (1.5, None), (9.0, Some("diverged at step 3: u = inf".to_string()))]
                .into_iter()
                .enumerate()
                .map(|(seed, (mste, diverged))| Row {
                    scheme: 0,
                    value: 0,
                    seed: seed as u64,
                    figures: Figures {
                        mste,
                        steps: if diverged.is_some() { 4 } else { 100 },
                        diverged,
                        ..Figures::default()
                    },
                    event: EventLink { sent: 10, dropped: 2, delayed: 0, received: 8 },
                })
                .collect(),
            processes: false,
        };
        let mut worse = sweep.clone();
        worse.values.push(("1".into(), 1.0));
        for (seed, mste) in [(0, 2.0), (1, 2.2)] {
            let figures = Figures { mste, steps: 100, ..Figures::default() };
            worse.rows.push(Row { value: 1, seed, figures, ..worse.rows[0].clone() });
        }
        let table = worse.markdown();
        assert!(
            table.contains("| 1 | 2.100000 [2.000000, 2.200000] (**2.1x** the first row's) ·"),
            "{table}"
        );
        let c = sweep.cell(0, 0);
        assert_eq!(
            (c.runs, c.diverged, c.mste, c.mste_min, c.mste_max, c.sent, c.received),
            (3, 1, 1.0, 0.5, 1.5, 10.0, 8.0)
        );
        assert_eq!(c.diverged_at, Some(3));
        let table = sweep.markdown();
        assert!(
            table.contains(
                "| 0 | 1.000000 [0.500000, 1.500000] (**1 of 3 diverged**, first at step 3) · 10 → 8 |"
            ),
            "{table}"
        );
    }
}
