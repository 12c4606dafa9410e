//! What `etcnet fleet` reports: per loop its events, MSTE and what the medium did with its event
//! frames; over the loops the median, 90th percentile and worst of each; the medium's totals;
//! and the run's pace (loop-steps per second) and peak memory.

use serde::Serialize;

use proto::Clock;
use proto::medium::MediumConfig;

use super::{LoopResult, MediumCount, Vary};
use crate::summary::count;

/// Median, 90th percentile (nearest rank) and worst (largest) over the loops.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Spread {
    pub median: f64,
    pub p90: f64,
    pub worst: f64,
}

impl Spread {
    pub fn of(values: impl Iterator<Item = f64>) -> Self {
        let mut v: Vec<f64> = values.collect();
        v.sort_by(f64::total_cmp);
        let at = |q: f64| {
            v.get(((q * v.len() as f64).ceil() as usize).clamp(1, v.len().max(1)) - 1)
                .copied()
                .unwrap_or(f64::NAN)
        };
        Spread { median: at(0.5), p90: at(0.9), worst: v.last().copied().unwrap_or(f64::NAN) }
    }
}

/// One loop in the JSON.
#[derive(Debug, Clone, Serialize)]
pub struct LoopLine {
    pub events: u64,
    pub mste: f64,
    pub medium: MediumCount,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub diverged: Option<String>,
    /// As processes (`etcnet run --loops`): why the loop's run ended early (its figures are of
    /// the steps it logged).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub failed: Option<String>,
}

/// The summary of a fleet run (`--json`, `--summary FILE`).
#[derive(Debug, Clone, Serialize)]
pub struct FleetSummary {
    pub scenario: String,
    pub loops: usize,
    pub steps: u64,
    /// The loops' clock: lock-step, or real time (`etcnet run --loops --clock realtime`).
    pub clock: Clock,
    /// `medium.capacity`, frames per step (lock-step) or per second (real time); none: unlimited.
    pub capacity: Option<u64>,
    /// `medium.protocol`; in real time `first_come`, the one order there is.
    pub protocol: String,
    pub overflow: String,
    pub seed: u64,
    pub vary: Vec<String>,
    pub events: Spread,
    pub mste: Spread,
    pub dropped: Spread,
    pub delayed: Spread,
    /// Loops that diverged.
    pub diverged: usize,
    /// Over every loop.
    pub medium: MediumCount,
    pub seconds: f64,
    pub loop_steps_per_second: f64,
    /// The process's peak resident memory (`VmHWM`), where the system tells it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub peak_rss_mib: Option<f64>,
    /// What a loop holds, as estimated up front to check the memory (`sim::fleet::Loops::loop_bytes`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub estimated_kib_a_loop: Option<f64>,
    /// As processes on namespaced hosts: what each host's `eth0` carried, every loop's links
    /// together.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hosts: Option<Vec<crate::links::Wire>>,
    pub per_loop: Vec<LoopLine>,
}

impl FleetSummary {
    /// Everything but the run's description, from its loops' results.
    pub fn of(results: &[LoopResult]) -> Self {
        let spread = |f: fn(&LoopResult) -> f64| Spread::of(results.iter().map(f));
        let mut medium = MediumCount::default();
        for r in results {
            let m = &r.medium;
            medium.offered += m.offered;
            medium.delivered += m.delivered;
            medium.dropped += m.dropped;
            medium.delayed += m.delayed;
            medium.held += m.held;
        }
        FleetSummary {
            scenario: String::new(),
            loops: results.len(),
            steps: results.iter().map(|r| r.figures.steps).sum(),
            clock: Clock::Lockstep,
            capacity: None,
            protocol: String::new(),
            overflow: String::new(),
            seed: 0,
            vary: Vec::new(),
            events: spread(|r| r.figures.events as f64),
            mste: spread(|r| r.figures.mste),
            dropped: spread(|r| r.medium.dropped as f64),
            delayed: spread(|r| r.medium.delayed as f64),
            diverged: results.iter().filter(|r| r.figures.diverged.is_some()).count(),
            medium,
            seconds: 0.0,
            loop_steps_per_second: 0.0,
            peak_rss_mib: None,
            estimated_kib_a_loop: None,
            hosts: None,
            per_loop: results
                .iter()
                .map(|r| LoopLine {
                    events: r.figures.events,
                    mste: r.figures.mste,
                    medium: r.medium,
                    diverged: r.figures.diverged.clone(),
                    failed: None,
                })
                .collect(),
        }
    }

    /// With the run's description: the scenario, the clock and the medium, the `--vary` rules
    /// and their seed, and how long the loops took.
    pub fn described(
        mut self,
        scenario: &str,
        clock: Clock,
        medium: &MediumConfig,
        seed: u64,
        vary: &[Vary],
        seconds: f64,
    ) -> Self {
        self.scenario = scenario.to_string();
        self.clock = clock;
        self.capacity = medium.capacity;
        self.protocol = match clock {
            Clock::Lockstep => medium.protocol.to_string(),
            Clock::Realtime => "first_come".to_string(),
        };
        self.overflow = medium.overflow.to_string();
        self.seed = seed;
        self.vary = vary.iter().map(Vary::to_string).collect();
        self.seconds = seconds;
        self.loop_steps_per_second = self.steps as f64 / seconds.max(1e-9);
        self
    }

    /// A row per loop: its events, MSTE, and the frames the medium dropped and delayed.
    pub fn loop_table(&self) -> String {
        let mut out =
            format!("{:<6}{:>10}{:>16}{:>10}{:>10}\n", "loop", "events", "MSTE", "dropped", "delayed");
        for (i, l) in self.per_loop.iter().enumerate() {
            let cut = if l.failed.is_some() { "  ended early" } else { "" };
            out += &format!(
                "{i:<6}{:>10}{:>16.9}{:>10}{:>10}{cut}\n",
                l.events, l.mste, l.medium.dropped, l.medium.delayed
            );
        }
        out
    }

    /// The table `etcnet fleet` prints.
    pub fn table(&self) -> String {
        let unit = match self.clock {
            Clock::Lockstep => "frames/step",
            Clock::Realtime => "frames/s",
        };
        let capacity = self.capacity.map_or("unlimited".to_string(), |c| format!("capacity {c} {unit}"));
        let mut out = format!(
            "fleet of {} of {}, medium {capacity}, {}, overflow {}\n{:<10}{:>14}{:>14}{:>14}\n",
            count(self.loops as u64, "loop"),
            self.scenario,
            self.protocol,
            self.overflow,
            "per loop",
            "median",
            "p90",
            "worst"
        );
        let int = |x: f64| format!("{x:.0}");
        let real = |x: f64| if x.abs() < 1e5 { format!("{x:.6}") } else { format!("{x:.4e}") };
        for (name, s, f) in [
            ("events", &self.events, &int as &dyn Fn(f64) -> String),
            ("MSTE", &self.mste, &real),
            ("dropped", &self.dropped, &int),
            ("delayed", &self.delayed, &int),
        ] {
            out += &format!("{name:<10}{:>14}{:>14}{:>14}\n", f(s.median), f(s.p90), f(s.worst));
        }
        let m = &self.medium;
        out += &format!(
            "medium: {} offered, {} delivered, {} dropped, {} delayed, {} still held at the end\n",
            count(m.offered, "frame"),
            m.delivered,
            m.dropped,
            m.delayed,
            m.held
        );
        if self.diverged > 0 {
            out += &format!("{} diverged\n", count(self.diverged as u64, "loop"));
        }
        out += &format!(
            "{} loop-steps in {:.2} s: {:.0} loop-steps/s",
            self.steps, self.seconds, self.loop_steps_per_second
        );
        if let Some(mib) = self.peak_rss_mib {
            out += &format!(", peak RSS {mib:.1} MiB");
        }
        if let Some(kib) = self.estimated_kib_a_loop {
            out += &format!(" (estimated up front: {kib:.1} KiB a loop)");
        }
        out + "\n"
    }
}

/// The process's peak resident set (`VmHWM` of `/proc/self/status`), in MiB, if the system has it.
pub fn peak_rss_mib() -> Option<f64> {
    let [kib] = crate::files::proc_kb("/proc/self/status", ["VmHWM:"]);
    kib.map(|kib| kib as f64 / 1024.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_spread_is_median_p90_and_worst_by_nearest_rank() {
        let s = Spread::of((1..=10).rev().map(f64::from));
        assert_eq!(s, Spread { median: 5.0, p90: 9.0, worst: 10.0 });
        let one = Spread::of([0.25].into_iter());
        assert_eq!(one, Spread { median: 0.25, p90: 0.25, worst: 0.25 });
        assert!(Spread::of(std::iter::empty()).median.is_nan());
    }
}
