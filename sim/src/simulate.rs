//! The in-process simulator. Under the networked pattern it is the three node machines
//! ([`PlantNode`], [`ObserverNode`], [`ControllerNode`]) over the in-memory transport behind the
//! scenario's link model ([`Lossy`]), in lock-step: the same step protocol, codec, link and shell
//! as the three processes. The centralized
//! pattern is the paper's idealisation, where the sensor knows the controller's `Wa(k)` within
//! the step: no network can carry that, so it wires the state machines directly ([`Loop`]).

use std::cell::Cell;
use std::sync::Arc;

use controller_node::{Controller, ControllerNode};
use observer_node::{ObserverNode, Sensor};
use plant_node::{Plant, PlantNode};
use proto::Clock;
use proto::report::NodeReport;
use proto::{Machine, NodeId, Pace, Pattern, Scenario, Time};
use transport::Transport;
use transport::endpoint::Endpoint;
use transport::link::Lossy;
use transport::memory::Hub;

use std::ops::ControlFlow;

use crate::links::LinkCount;
use crate::trace::Record;
use crate::trajectory::{Divergence, Trajectory, find_divergence};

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
        let shared: Arc<Scenario> = s.into();
        Self {
            plant: Plant::new(s),
            sensor: Sensor::new(shared.clone()),
            controller: Controller::new(shared, pattern),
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
        let fired = event.is_some();
        let step = self.controller.act(k, event);
        let record = Record {
            k,
            y,
            yd: s.yd(k),
            z1,
            x: self.plant.state().as_slice().to_vec(),
            xhat: self.sensor.estimate().to_vec(),
            u: step.control.u,
            j: step.j,
            event: fired,
            theta: self.sensor.observer_norms().collect(),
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
pub fn simulate(s: &Scenario, pattern: Pattern) -> Trajectory {
    let mut records = Vec::with_capacity(s.step_capacity());
    let end = simulate_with(s, pattern, |r| {
        records.push(r.clone());
        ControlFlow::Continue(())
    });
    Trajectory { pattern, records, divergence: end.divergence }
}

/// How a streamed run ended.
#[derive(Debug, Clone, PartialEq)]
pub struct Ended {
    /// Records handed out.
    pub steps: u64,
    /// The divergence that ended it (its record was handed out), if one did.
    pub divergence: Option<Divergence>,
    /// `each` asked to stop.
    pub stopped: bool,
    /// Networked: each link's counts, as the nodes counted them at the transport and the link
    /// model (empty under the centralized pattern, which has no links).
    pub links: Vec<LinkCount>,
}

/// Runs `s` as [`simulate`] does, handing each step's record to `each` as soon as it is made
/// and keeping none: memory does not grow with the number of steps. `each` returns
/// `ControlFlow::Break` to stop the run early.
pub fn simulate_with(
    s: &Scenario,
    pattern: Pattern,
    mut each: impl FnMut(&Record) -> ControlFlow<()>,
) -> Ended {
    let mut ended = Ended { steps: 0, divergence: None, stopped: false, links: Vec::new() };
    let mut take = |r: &Record| {
        ended.steps += 1;
        ended.divergence = find_divergence(r);
        ended.stopped = each(r).is_break();
        if ended.divergence.is_some() || ended.stopped {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    };
    let links = match pattern {
        Pattern::Networked => networked(s, &mut take),
        Pattern::Centralized => {
            centralized(s, &mut take);
            Vec::new()
        }
    };
    ended.links = links;
    ended
}

/// The simulated clock of the in-process run: it starts at 0 and each round of the loop (every
/// node takes what is queued for it, in the order plant, observer, controller) lasts this long.
pub const ROUND_NS: Time = 1_000;

/// The pace of the in-process run: lock-step, no peer is ever lost.
pub const PACE: Pace = Pace { clock: Clock::Lockstep, period: 0, offset: 0, peer_timeout: u64::MAX };

/// The three node machines over the in-memory transport, lock-step, until every node is done or
/// one has failed and nothing moves any more, or `each` breaks. Each step's rows are joined into
/// its record as soon as all three nodes have logged it.
fn networked(s: &Scenario, each: &mut impl FnMut(&Record) -> ControlFlow<()>) -> Vec<LinkCount> {
    let hub = Hub::new();
    let endpoint =
        |node| Endpoint::new(Lossy::new(hub.attach(node, Clock::Lockstep), &s.link, node, &PACE), s.n);
    let shared: Arc<Scenario> = s.into();
    let reports = networked_over(
        (PlantNode::new(s, PACE), endpoint(NodeId::Plant)),
        (ObserverNode::new(shared.clone(), PACE), endpoint(NodeId::Observer)),
        (ControllerNode::new(shared, PACE), endpoint(NodeId::Controller)),
        &Cell::new(0),
        false,
        each,
    );
    crate::links::links(&reports.iter().collect::<Vec<_>>())
}

/// A networked run with its nodes' reports (their counts, and with `keep_rows` their rows).
#[derive(Debug)]
pub struct Networked {
    pub run: Trajectory,
    pub reports: [NodeReport; 3],
}

/// The networked run of `s`, its trace and its nodes' whole reports (rows included: memory
/// grows with the steps; [`simulate_with`] streams instead).
pub fn networked_reports(s: &Scenario) -> Networked {
    let hub = Hub::new();
    let endpoint =
        |node| Endpoint::new(Lossy::new(hub.attach(node, Clock::Lockstep), &s.link, node, &PACE), s.n);
    let mut records = Vec::new();
    let shared: Arc<Scenario> = s.into();
    let reports = networked_over(
        (PlantNode::new(s, PACE), endpoint(NodeId::Plant)),
        (ObserverNode::new(shared.clone(), PACE), endpoint(NodeId::Observer)),
        (ControllerNode::new(shared, PACE), endpoint(NodeId::Controller)),
        &Cell::new(0),
        true,
        &mut |r| {
            records.push(r.clone());
            ControlFlow::Continue(())
        },
    );
    Networked { run: crate::trajectory::as_trajectory(records), reports }
}

/// The three machines over their transports (e.g. recorded ones), lock-step on the simulated
/// `clock` ([`ROUND_NS`] per round), until every node is done or one has failed and nothing
/// moves any more, or `each` breaks. Each step's record goes to `each` as soon as all three
/// nodes have logged it; the reports keep their rows only if `keep_rows`.
pub fn networked_over<A: Transport, B: Transport, C: Transport>(
    mut plant: (impl Machine, Endpoint<A>),
    mut observer: (impl Machine, Endpoint<B>),
    mut controller: (impl Machine, Endpoint<C>),
    clock: &Cell<Time>,
    keep_rows: bool,
    each: &mut impl FnMut(&Record) -> ControlFlow<()>,
) -> [NodeReport; 3] {
    plant.0.start(clock.get());
    observer.0.start(clock.get());
    controller.0.start(clock.get());
    let mut rows = crate::joined::Joiner::default();
    let rows = (!keep_rows).then_some(&mut rows);
    settle(&mut plant, &mut observer, &mut controller, clock, rows, each, || false);
    let mut reports = [report(plant), report(observer), report(controller)];
    if keep_rows {
        let _ = crate::joined::join(&reports[0], &reports[1], &reports[2]).iter().try_for_each(&mut *each);
    } else {
        // The rows of steps that never completed (a node failed first).
        reports.iter_mut().for_each(|r| r.rows.clear());
    }
    reports
}

/// Rounds of the three started machines on the simulated `clock` ([`ROUND_NS`] per round) until
/// nothing moves any more (true) or `each` breaks (false). With `rows`, the nodes' rows are
/// joined into records and handed to `each` as they come (the reports keep only those of a step
/// not all three have logged yet, and no timings); without, the reports keep them. `idle` says
/// that no frame waits for any node (their transports' queues are empty): the round after would
/// move nothing, and is not run (its simulated time still passes, as if it had been). `etcnet fleet` settles each of its loops once a step,
/// at the medium's sync point (`crate::fleet`).
pub fn settle<A: Transport, B: Transport, C: Transport>(
    plant: &mut (impl Machine, Endpoint<A>),
    observer: &mut (impl Machine, Endpoint<B>),
    controller: &mut (impl Machine, Endpoint<C>),
    clock: &Cell<Time>,
    mut rows: Option<&mut crate::joined::Joiner>,
    each: &mut impl FnMut(&Record) -> ControlFlow<()>,
    idle: impl Fn() -> bool,
) -> bool {
    loop {
        let now = || clock.get();
        let moved = [pump(plant, now), pump(observer, now), pump(controller, now)];
        let mut stop = false;
        if let Some(rows) = rows.as_deref_mut() {
            plant.0.report().round_ns.clear();
            stop = rows.join([plant.0.report(), observer.0.report(), controller.0.report()], each);
        }
        if stop || !moved.contains(&true) {
            return !stop;
        }
        clock.set(clock.get() + ROUND_NS);
        if idle() {
            return true;
        }
    }
}

fn report<T: Transport>((mut machine, mut endpoint): (impl Machine, Endpoint<T>)) -> NodeReport {
    let node = machine.node();
    let mut report = std::mem::replace(machine.report(), NodeReport::new(node));
    endpoint.count_into(&mut report);
    endpoint.transport().count_into(&mut report);
    report
}

/// Sends what one node has to send, then feeds it what has arrived; true if anything had. A
/// round in which no node got anything is the end: nothing was sent in it either.
fn pump<T: Transport>(node: &mut (impl Machine, Endpoint<T>), now: impl Fn() -> Time) -> bool {
    let (machine, endpoint) = node;
    // The in-memory transport fails only on a channel the node does not publish: a bug.
    endpoint.flush(machine).expect("a node sends on its own channels");
    endpoint.pump(machine, now).expect("a node sends on its own channels")
}

fn centralized(s: &Scenario, each: &mut impl FnMut(&Record) -> ControlFlow<()>) {
    let mut closed = Loop::new(s, Pattern::Centralized);
    for k in 0..s.steps {
        if each(&closed.step(s, k)).is_break() {
            return;
        }
    }
}
