//! The figures a run reports: steps, events, trigger rate, savings, MSTE; and [`count`], the
//! plurals of the text that shows them.

use serde::Serialize;

use crate::trace::Record;
use crate::trajectory::Trajectory;

/// The headline figures of one run.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Figures {
    /// `K`, or the steps done before a divergence.
    pub steps: u64,
    /// Events, `k = 0` included.
    pub events: u64,
    /// `events / K`.
    pub trigger_rate: f64,
    /// `1 - trigger_rate`.
    pub savings: f64,
    /// `(1/K) sum z1(k)^2`, the spec's MSTE.
    pub mste: f64,
    /// `(1/2K) sum z1(k)^2 = mste / 2`: the paper never defines MSTE, and this is the other
    /// reading its Table 1 is compared with (docs/REPORT.md). In the JSON only, not in the tables.
    pub half_mste: f64,
    /// Why the run stopped early, if it did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub diverged: Option<String>,
}

impl Figures {
    /// A run that did not diverge and fired only the event at `k = 0` in more than one step:
    /// the loop is deadlocked. The critic and action weights, updated only at an event or `n`
    /// steps after one ((56), (65)), learn from that one event at most.
    pub fn deadlocked(&self) -> bool {
        self.diverged.is_none() && self.events == 1 && self.steps > 1
    }

    pub fn of(run: &Trajectory) -> Self {
        let mut tally = Tally::default();
        run.records.iter().for_each(|r| tally.add(r));
        tally.figures(run.divergence.as_ref().map(|d| d.to_string()))
    }
}

/// The running sums behind [`Figures`], kept one record at a time: a run of any length is
/// summed without holding its trace.
#[derive(Debug, Clone, Default)]
pub struct Tally {
    steps: u64,
    events: u64,
    /// `sum z1(k)^2`.
    sum: f64,
}

impl Tally {
    pub fn add(&mut self, r: &Record) {
        self.steps += 1;
        self.events += u64::from(r.event);
        self.sum += r.z1 * r.z1;
    }

    /// The figures so far, with the divergence that ended the run, if one did.
    pub fn figures(&self, diverged: Option<String>) -> Figures {
        let (steps, events) = (self.steps, self.events);
        let k = steps.max(1) as f64;
        let mste = self.sum / k;
        Figures {
            steps,
            events,
            trigger_rate: events as f64 / k,
            savings: 1.0 - events as f64 / k,
            mste,
            half_mste: mste / 2.0,
            diverged,
        }
    }
}

/// A run's trace summed as it streams by, record by record: its [`Figures`] (as
/// [`Figures::of`] has them, the first divergence included) without holding it.
#[derive(Debug, Clone, Default)]
pub struct Summed {
    tally: Tally,
    divergence: Option<crate::trajectory::Divergence>,
}

impl Summed {
    pub fn add(&mut self, r: &Record) {
        self.tally.add(r);
        if self.divergence.is_none() {
            self.divergence = crate::trajectory::find_divergence(r);
        }
    }

    /// Records summed.
    pub fn records(&self) -> u64 {
        self.tally.steps
    }

    pub fn figures(&self) -> Figures {
        self.tally.figures(self.divergence.as_ref().map(ToString::to_string))
    }
}

/// A warning when the event-triggered loop does not track: it deadlocked (one event: the loop
/// never learned), or its MSTE is more than 3 times the time-triggered one. Savings beside such
/// a loop mean nothing.
pub fn tracking_warning(event_triggered: &Figures, time_triggered: &Figures) -> Option<String> {
    if event_triggered.deadlocked() {
        return Some(
            "the loop deadlocked: one event in the whole run, so it never learned; the savings mean nothing"
                .into(),
        );
    }
    let ratio = event_triggered.mste / time_triggered.mste;
    (ratio > 3.0).then(|| {
        format!(
            "the loop does not track: MSTE {:.6} is {ratio:.1} times the time-triggered {:.6}; the savings mean nothing",
            event_triggered.mste, time_triggered.mste
        )
    })
}

/// The JSON summary of `etcnet sim`: the event-triggered run's figures at the top level, the
/// time-triggered baseline of the same scenario beside them.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub scenario: String,
    pub pattern: String,
    #[serde(flatten)]
    pub figures: Figures,
    pub time_triggered: Figures,
    /// [`tracking_warning`], if it applies.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub warning: Option<String>,
    /// Networked: the event-triggered run's links, as the in-process nodes counted them (sent,
    /// dropped and delayed by the link model, received); none under the centralized pattern.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub links: Vec<crate::links::LinkCount>,
}

/// The table printed by `etcnet sim`.
pub fn table(s: &Summary) -> String {
    let (e, t) = (&s.figures, &s.time_triggered);
    let mut out = format!(
        "scenario {}, pattern {}, {}\n{:<14}{:>18}{:>18}\n",
        s.scenario,
        s.pattern,
        count(e.steps, "step"),
        "",
        "event-triggered",
        "time-triggered"
    );
    let rows = [
        ("events", e.events.to_string(), t.events.to_string()),
        ("trigger rate", percent(e.trigger_rate), percent(t.trigger_rate)),
        ("savings", percent(e.savings), percent(t.savings)),
        ("MSTE", format!("{:.6}", e.mste), format!("{:.6}", t.mste)),
    ];
    for (name, a, b) in rows {
        out += &format!("{name:<14}{a:>18}{b:>18}\n");
    }
    if let Some(w) = &s.warning {
        out += &format!("WARNING: {w}\n");
    }
    for (label, f) in [("event-triggered", e), ("time-triggered", t)] {
        if let Some(d) = &f.diverged {
            out += &format!("{label} run {d}\n");
        }
    }
    if !s.links.is_empty() {
        out += &format!("\nlinks of the event-triggered run:\n{}", crate::links::links_table(&s.links));
    }
    out
}

/// `n` and the noun, in the plural unless `n` is 1: `1 step`, `3000 steps`, `0 points`.
pub fn count(n: u64, noun: &str) -> String {
    match n {
        1 => format!("1 {noun}"),
        n => format!("{n} {noun}s"),
    }
}

fn percent(x: f64) -> String {
    format!("{:.1} %", 100.0 * x)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn figures(events: u64, mste: f64) -> Figures {
        Figures {
            steps: 100,
            events,
            trigger_rate: events as f64 / 100.0,
            savings: 0.0,
            mste,
            half_mste: mste / 2.0,
            diverged: None,
        }
    }

    #[test]
    fn a_deadlocked_or_untracking_loop_is_flagged_and_a_tracking_one_not() {
        let tt = figures(100, 0.01);
        assert!(tracking_warning(&figures(1, 0.011), &tt).unwrap().contains("deadlocked"));
        assert!(tracking_warning(&figures(40, 0.0301), &tt).unwrap().contains("3.0 times"));
        assert_eq!(tracking_warning(&figures(40, 0.0299), &tt), None);
    }
}
