//! The in-process simulator: the three nodes' state machines wired directly, in the spec's
//! order within one step, under either information pattern.

use controller_node::Controller;
use observer_node::Sensor;
use plant_node::Plant;
use proto::{Pattern, Scenario};

use crate::trace::Record;

/// Beyond this magnitude a signal counts as diverged.
pub const DIVERGENCE_BOUND: f64 = 1e6;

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

/// One run: its trace and, if it diverged, where.
#[derive(Debug, Clone)]
pub struct Run {
    pub pattern: Pattern,
    pub records: Vec<Record>,
    pub divergence: Option<Divergence>,
}

/// Runs `s` for `s.steps` steps, or until a signal diverges (that step's record is kept).
pub fn simulate(s: &Scenario, pattern: Pattern) -> Run {
    let mut plant = Plant::new(s);
    let mut sensor = Sensor::new(s);
    let mut controller = Controller::new(s, pattern);
    let mut w = s.initial_w();
    let mut records = Vec::with_capacity(s.step_capacity());
    for k in 0..s.steps {
        let y = plant.output();
        let z1 = sensor.measure(k, y);
        if pattern == Pattern::Centralized {
            w = controller.prepare(k, z1);
        }
        let event = sensor.decide(k, w);
        let step = controller.act(k, event.as_ref());
        let record = Record {
            k,
            y,
            yd: s.yd(k),
            z1,
            x: plant.state().as_slice().to_vec(),
            xhat: sensor.estimate().as_slice().to_vec(),
            u: step.control.u,
            j: step.j,
            event: event.is_some(),
            theta: sensor.observer_norms(),
            wc: controller.critic_norm(),
            wa: controller.action_norm(k),
        };
        let divergence = find_divergence(&record);
        records.push(record);
        if let Some(d) = divergence {
            return Run { pattern, records, divergence: Some(d) };
        }
        w = step.control.w_next;
        sensor.learn(y, step.control.u);
        plant.step(step.control.u);
    }
    Run { pattern, records, divergence: None }
}

/// The first signal of `r` that is not finite or exceeds [`DIVERGENCE_BOUND`].
pub fn find_divergence(r: &Record) -> Option<Divergence> {
    let named = r
        .x
        .iter()
        .enumerate()
        .map(|(i, v)| (format!("x{}", i + 1), *v))
        .chain(r.xhat.iter().enumerate().map(|(i, v)| (format!("xhat{}", i + 1), *v)))
        .chain([("u".to_string(), r.u), ("J".to_string(), r.j)]);
    named
        .into_iter()
        .find(|(_, v)| !v.is_finite() || v.abs() > DIVERGENCE_BOUND)
        .map(|(signal, value)| Divergence { k: r.k, signal, value })
}
