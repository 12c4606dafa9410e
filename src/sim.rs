//! The in-process simulator: the three nodes' state machines wired directly, in the spec's
//! order within one step, under either information pattern.

use controller_node::Controller;
use observer_node::Sensor;
use plant_node::Plant;
use proto::{Pattern, Scenario};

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

/// One run: its trace and, if it diverged, where.
#[derive(Debug, Clone)]
pub struct Run {
    pub pattern: Pattern,
    pub records: Vec<Record>,
    pub divergence: Option<Divergence>,
}

/// The three state machines wired in one process, stepped in the spec's order.
#[derive(Debug, Clone)]
pub struct Loop {
    pub plant: Plant,
    pub sensor: Sensor,
    pub controller: Controller,
    pattern: Pattern,
    /// `w(k)` of the coming step as the networked pattern has it: the controller's last word.
    w: f64,
}

impl Loop {
    pub fn new(s: &Scenario, pattern: Pattern) -> Self {
        Self {
            plant: Plant::new(s),
            sensor: Sensor::new(s),
            controller: Controller::new(s, pattern),
            pattern,
            w: s.initial_w(),
        }
    }

    /// `w` for the trigger of the coming step under the networked pattern.
    pub fn w(&self) -> f64 {
        self.w
    }

    /// Step `k` of `s`: measure, (centralized: the action weights), decide, act, then the
    /// observer and the plant step. Returns the step's record.
    pub fn step(&mut self, s: &Scenario, k: u64) -> Record {
        let y = self.plant.output();
        let z1 = self.sensor.measure(k, y);
        if self.pattern == Pattern::Centralized {
            self.w = self.controller.prepare(k, z1);
        }
        let event = self.sensor.decide(k, self.w);
        let step = self.controller.act(k, event.as_ref());
        let record = Record {
            k,
            y,
            yd: s.yd(k),
            z1,
            x: self.plant.state().as_slice().to_vec(),
            xhat: self.sensor.estimate().as_slice().to_vec(),
            u: step.control.u,
            j: step.j,
            event: event.is_some(),
            theta: self.sensor.observer_norms(),
            wc: self.controller.critic_norm(),
            wa: self.controller.action_norm(k),
        };
        self.w = step.control.w_next;
        self.sensor.learn(y, step.control.u);
        self.plant.step(step.control.u);
        record
    }
}

/// Runs `s` for `s.steps` steps, or until a signal diverges (that step's record is kept).
pub fn simulate(s: &Scenario, pattern: Pattern) -> Run {
    let mut closed = Loop::new(s, pattern);
    let mut records = Vec::with_capacity(s.step_capacity());
    for k in 0..s.steps {
        let record = closed.step(s, k);
        let divergence = find_divergence(&record);
        records.push(record);
        if divergence.is_some() {
            return Run { pattern, records, divergence };
        }
    }
    Run { pattern, records, divergence: None }
}

/// The first signal of `r` that has diverged (`proto::divergence`).
pub fn find_divergence(r: &Record) -> Option<Divergence> {
    use proto::divergence::{components, first};
    let named = components("x", &r.x)
        .chain(components("xhat", &r.xhat))
        .chain([("u".to_string(), r.u), ("J".to_string(), r.j)]);
    first(named).map(|(signal, value)| Divergence { k: r.k, signal, value })
}
