//! A trajectory (a run's trace, simulated or joined from the nodes' rows) and where it left
//! the bounded range.

use proto::Pattern;

use crate::trace::Record;

/// A signal that left the finite, bounded range.
#[derive(Debug, Clone, PartialEq)]
pub struct Divergence {
    pub k: u64,
    /// Its trace column name, e.g. `x2`, `xhat1`, `u`, `J`.
    pub signal: String,
    pub value: f64,
}

impl std::fmt::Display for Divergence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "diverged at step {}: {} = {}", self.k, self.signal, self.value)
    }
}

/// A simulated or joined trajectory: its trace and, if it diverged, where.
#[derive(Debug, Clone)]
pub struct Trajectory {
    pub pattern: Pattern,
    pub records: Vec<Record>,
    pub divergence: Option<Divergence>,
}

/// The run's trace as a [`Trajectory`], with the first divergence found in it, if any.
pub fn as_trajectory(records: Vec<Record>) -> Trajectory {
    let divergence: Option<Divergence> = records.iter().find_map(find_divergence);
    Trajectory { pattern: Pattern::Networked, records, divergence }
}

/// The first signal of `r` that has diverged (`proto::divergence`).
pub fn find_divergence(r: &Record) -> Option<Divergence> {
    use proto::divergence::{components, first, scalar};
    let named =
        components("x", &r.x).chain(components("xhat", &r.xhat)).chain([scalar("u", r.u), scalar("J", r.j)]);
    first(named).map(|(signal, value)| Divergence { k: r.k, signal, value })
}
