//! The observer node's step protocol as a sans-I/O machine ([`proto::Machine`]).
//!
//! Step `k` needs `y(k)` and, for `k > 0`, `u(k-1)` and `w(k)` (the control message of `k-1`):
//! with them the observer steps (10), (13) on `y(k-1), u(k-1)`, the sensor forms `z1(k)` and
//! the trigger (67) decides; at an event `(k, xhat(k), chi(k))` goes out. In lock-step the node
//! waits for both inputs, whatever order they arrive in, and then ticks the simulation clock
//! ([`proto::Tick`]). In real time it steps when `y(k)` arrives, with the newest control message
//! it has (a deadline miss if that is not of `k-1`).
//!
//! Over a lossy or late link (`docs/NETWORK.md`): the observer always uses the newest control
//! message it has (a late one too; in lock-step a [`proto::Gap`] stands for a control message
//! not delivered at its step). In lock-step, without `y(k)` (its gap) it takes its own
//! prediction `xhat1(k)` for `y(k)`, so that the correction of (10), (13) is zero for that step;
//! in real time the steps whose outputs never came are skipped, as after a pause. Every control
//! message's acknowledgement is handed to the trigger (`trigger.ack`). The run ends when the
//! control channel's step `K-1` has arrived (lock-step); in real time after the last step, or a
//! period after `u(K-1)` if the last outputs never come.

use std::sync::Arc;

use proto::Clock;
use proto::divergence::components;
use proto::machine::{Outbox, after};
use proto::report::{NodeReport, ObserverRow, Rows};
use proto::{Channel, Control, Event, Fault, Machine, Msg, NodeId, Pace, Scenario, Status, Tick, Time};

use crate::Sensor;
use crate::sensor::Late;

/// The observer node.
#[derive(Debug)]
pub struct ObserverNode {
    sensor: Sensor,
    scenario: Arc<Scenario>,
    pace: Pace,
    /// The next step to decide.
    k: u64,
    /// The output to step on, once it has arrived: its step and `y` (lock-step: of step `k`,
    /// `None` when its gap came instead; real time: the newest, held until the shell has handed
    /// over everything queued).
    output: Option<(u64, Option<f64>)>,
    /// The newest control message taken, and (lock-step) whether the control channel's step
    /// `k-1` has come (its message or its gap) and has not been used yet.
    control: Option<Control>,
    control_pending: bool,
    /// Real time: when the held output arrived.
    output_at: Time,
    /// Real time: once the controller has acted on the last step, by when this node ends (its
    /// last outputs may never come: lost, or skipped by a plant woken late).
    ends_at: Option<Time>,
    w: f64,
    /// `y(k-1)` for the observer's step `k-1 -> k`, if it was measured (else the prediction
    /// `xhat1(k-1)` stands in).
    y_prev: Option<f64>,
    /// How many steps late the newest control message came (the model's `lag`).
    lag: u64,
    heard_plant: Time,
    heard_controller: Time,
    outbox: Outbox,
    status: Status,
    report: NodeReport,
}

impl ObserverNode {
    /// What its step reads most toward the CPU's caches ([`proto::machine::prefetch`]).
    pub fn prefetch(&self) {
        self.sensor.prefetch();
    }

    pub fn new(s: impl Into<Arc<Scenario>>, pace: Pace) -> Self {
        let s: Arc<Scenario> = s.into();
        let report = NodeReport::with_order(NodeId::Observer, s.n);
        Self {
            sensor: Sensor::with_bound(s.clone(), s.link.bound(&pace)),
            pace,
            k: 0,
            output: None,
            control: None,
            control_pending: false,
            output_at: 0,
            ends_at: None,
            w: s.initial_w(),
            y_prev: None,
            lag: 0,
            heard_plant: 0,
            heard_controller: 0,
            outbox: Outbox::default(),
            status: Status::Running,
            report,
            scenario: s,
        }
    }

    /// The trigger margin of the newest step decided ([`crate::Trigger::margin`]): how urgently
    /// this loop needs the network, for a medium's priority arbitration (`etcnet fleet`).
    pub fn margin(&self) -> f64 {
        self.sensor.margin()
    }

    fn stale(&mut self, channel: Channel) {
        *self.report.stale.entry(channel).or_default() += 1;
    }

    fn fail(&mut self, fault: Fault) {
        self.status = Status::Failed(fault);
    }

    fn lost(&self, peer: NodeId, channel: Channel, step: u64) -> Fault {
        Fault::PeerLost { peer, channel, step, waited: self.pace.peer_timeout }
    }

    /// The output of step `k` (`y`), or in lock-step its gap (`None`).
    fn on_output(&mut self, now: Time, k: u64, y: Option<f64>) {
        self.heard_plant = now;
        match self.pace.clock {
            _ if k < self.k => self.late(k, y),
            Clock::Lockstep => {
                if k == self.k && self.output.is_some() {
                    return self.stale(Channel::Output);
                }
                if k > self.k || self.k == self.scenario.steps {
                    let want = self.k;
                    return self.fail(Fault::OutOfStep {
                        peer: NodeId::Plant,
                        channel: Channel::Output,
                        want,
                        got: k,
                    });
                }
                self.output = Some((k, y));
                self.try_step();
            }
            // Held until the shell has handed over everything queued (the timeout at `now`): a
            // node that wakes late to a backlog steps once, on the newest output, and counts the
            // older ones stale instead of replaying them as if they were current.
            Clock::Realtime => {
                if self.output.as_ref().is_some_and(|held| k <= held.0) {
                    return self.stale(Channel::Output);
                }
                if self.output.replace((k, y)).is_some() {
                    self.stale(Channel::Output);
                }
                self.output_at = now;
            }
        }
    }

    /// An output of a step already passed: replayed into the observer if it is within the
    /// bound and was not measured ([`Sensor::late`]), else stale.
    fn late(&mut self, j: u64, y: Option<f64>) {
        let used = y.is_some_and(|y| self.sensor.late(j, y, self.k, &mut self.y_prev) != Late::Stale);
        if used {
            self.report.late_outputs += 1;
        } else {
            self.stale(Channel::Output);
        }
    }

    /// Real time: step on the newest output, skipping the steps whose outputs never came (the
    /// plant was paused) or came stale (this node was).
    fn step_on_newest(&mut self, now: Time) {
        let Some(&(k, _)) = self.output.as_ref() else { return };
        if k >= self.scenario.steps {
            let want = self.k;
            return self.fail(Fault::OutOfStep {
                peer: NodeId::Plant,
                channel: Channel::Output,
                want,
                got: k,
            });
        }
        self.report.skipped_steps += k - self.k;
        self.k = k;
        if self.k > 0 && self.control.as_ref().is_none_or(|c| c.k + 1 != self.k) {
            self.report.deadline_misses += 1;
            if now.saturating_sub(self.heard_controller) > self.pace.peer_timeout {
                let k = self.k;
                return self.fail(self.lost(NodeId::Controller, Channel::Control, k - 1));
            }
        }
        self.step();
    }

    /// A control message (`Some`), or in lock-step the gap of the control channel's step `k`.
    fn on_control(&mut self, now: Time, k: u64, c: Option<Control>) {
        self.heard_controller = now;
        if let Some(c) = &c {
            self.sensor.acknowledge(c.ack);
        }
        let newer = |held: &Option<Control>| held.as_ref().is_none_or(|h| h.k < k);
        if c.is_some() && newer(&self.control) {
            // Step k (k > 0) steps with the control of k - 1: a message of an older step is late.
            self.lag = self.k.min(self.scenario.steps).saturating_sub(1).saturating_sub(k);
        }
        match self.pace.clock {
            Clock::Lockstep => {
                // Step k (k > 0) needs the control channel's step k - 1; after the last, K - 1.
                let want = self.k.min(self.scenario.steps).checked_sub(1);
                let fresh = want == Some(k) && !self.control_pending;
                if !fresh && want.is_none_or(|w| k > w) {
                    let want = want.unwrap_or(0);
                    return self.fail(Fault::OutOfStep {
                        peer: NodeId::Controller,
                        channel: Channel::Control,
                        want,
                        got: k,
                    });
                }
                // Late or on time, the newest message is the one used.
                if c.is_some() && newer(&self.control) {
                    self.control = c;
                } else if !fresh {
                    return self.stale(Channel::Control);
                }
                if fresh && self.k < self.scenario.steps {
                    self.control_pending = true;
                    self.try_step();
                } else if fresh {
                    self.status = Status::Done;
                }
            }
            Clock::Realtime => {
                if c.is_none() || !newer(&self.control) {
                    return self.stale(Channel::Control);
                }
                self.control = c;
                if k + 1 >= self.scenario.steps && self.ends_at.is_none() {
                    // y(K-1) normally came before u(K-1); a period more for it at most.
                    self.ends_at = Some(after(now, self.pace.period));
                }
            }
        }
    }

    /// Lock-step: step once both inputs are there.
    fn try_step(&mut self) {
        if self.output.is_some() && (self.k == 0 || self.control_pending) {
            self.step();
        }
    }

    /// Step `k` with its output (or, without it, the prediction `xhat1(k)`) and the control
    /// message held.
    fn step(&mut self) {
        let Some((_, measured)) = self.output.take() else { return };
        let k = self.k;
        if k > 0 {
            let (u, w) = self.control.as_ref().map_or((0.0, self.w), |c| (c.u, c.w_next));
            self.w = w;
            self.sensor.learn_at(k - 1, self.y_prev, u);
            self.control_pending = false;
        }
        let y = measured.unwrap_or_else(|| self.sensor.estimate()[0]);
        let z1 = self.sensor.measure(k, y);
        if measured.is_some() {
            self.sensor.measured(k, z1);
        }
        let fired = match self.sensor.decide(k, self.w) {
            Some(e) => {
                let mut sent = self.outbox.event();
                Event::clone_from(&mut sent, e);
                if let Some(m) = &mut sent.model {
                    m.lag = self.lag;
                }
                self.outbox.push(Msg::Event(sent));
                true
            }
            None => false,
        };
        if self.pace.clock == Clock::Lockstep {
            self.outbox.push(Msg::Tick(Tick { k, events: u32::from(fired) }));
        }
        let xhat = self.sensor.estimate();
        let diverged = proto::divergence::first(components("xhat", xhat));
        if let Rows::Observer(rows) = &mut self.report.rows {
            let values = xhat.iter().copied().chain(self.sensor.observer_norms());
            rows.push(ObserverRow { k, yd: self.scenario.yd(k), z1, event: fired }, values);
        }
        self.y_prev = measured;
        self.k += 1;
        self.report.steps = self.k;
        if let Some((signal, value)) = diverged {
            self.fail(Fault::Diverged { k, signal, value });
        } else if self.k == self.scenario.steps && self.pace.clock == Clock::Realtime {
            // The controller keeps its own clock, and u(K-1) is of no use here.
            self.status = Status::Done;
        }
    }

    /// The peer this node is waiting for now, by when it must be heard from, and what it owes.
    fn awaited(&self) -> (Time, Fault) {
        let steps = self.scenario.steps;
        let waiting_for_control = self.pace.clock == Clock::Lockstep
            && (self.k == steps || (self.k > 0 && !self.control_pending && self.output.is_some()));
        if waiting_for_control {
            let step = self.k.min(steps) - 1;
            (
                after(self.heard_controller, self.pace.peer_timeout),
                self.lost(NodeId::Controller, Channel::Control, step),
            )
        } else {
            (
                after(self.heard_plant, self.pace.peer_timeout),
                self.lost(NodeId::Plant, Channel::Output, self.k),
            )
        }
    }
}

impl Machine for ObserverNode {
    fn node(&self) -> NodeId {
        NodeId::Observer
    }

    fn start(&mut self, now: Time) {
        self.heard_plant = now;
        self.heard_controller = now;
    }

    fn handle_message(&mut self, now: Time, msg: &Msg) {
        if !self.status.is_running() {
            return;
        }
        match msg {
            Msg::Output(o) => self.on_output(now, o.k, Some(o.y)),
            Msg::Gap(Channel::Output, g) if self.pace.clock == Clock::Lockstep => {
                self.on_output(now, g.k, None)
            }
            Msg::Control(c) => self.on_control(now, c.k, Some(c.clone())),
            Msg::Gap(Channel::Control, g) if self.pace.clock == Clock::Lockstep => {
                self.on_control(now, g.k, None)
            }
            _ => {}
        }
    }

    fn handle_timeout(&mut self, now: Time) {
        if !self.status.is_running() {
            return;
        }
        if self.pace.clock == Clock::Realtime && self.output.is_some() {
            return self.step_on_newest(now);
        }
        if self.ends_at.is_some_and(|t| now >= t) {
            self.status = Status::Done;
            return;
        }
        let (deadline, fault) = self.awaited();
        if now >= deadline {
            // Real time: the last output may never come, and neither may u(K-2) (a plant or a
            // controller woken too late for its last step skips it, then ends): the last step is
            // skipped, not a fault. A plant that died there is its own exit's to tell.
            let last = self.pace.clock == Clock::Realtime && self.k + 1 == self.scenario.steps;
            if last && matches!(fault, Fault::PeerLost { peer: NodeId::Plant, .. }) {
                self.report.skipped_steps += 1;
                self.status = Status::Done;
                return;
            }
            self.fail(fault);
        }
    }

    #[inline]
    fn poll_transmit(&mut self) -> Option<&Msg> {
        self.outbox.pop()
    }

    fn poll_timeout(&self) -> Option<Time> {
        let held = self.pace.clock == Clock::Realtime && self.output.is_some();
        let next =
            if held { self.output_at } else { self.ends_at.unwrap_or(Time::MAX).min(self.awaited().0) };
        self.status.is_running().then_some(next)
    }

    #[inline]
    fn status(&self) -> &Status {
        &self.status
    }

    fn report(&mut self) -> &mut NodeReport {
        &mut self.report
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::report::ObserverRow;
    use proto::{Event, Output};

    const MS: u64 = 1_000_000;

    fn scenario(steps: u64) -> Scenario {
        let set: Vec<proto::Override> =
            [format!("steps={steps}"), "trigger.kmax=2".into()].iter().map(|s| s.parse().unwrap()).collect();
        Scenario::load("paper", &set).unwrap()
    }

    fn output(k: u64, y: f64) -> Msg {
        Msg::Output(Output { k, y })
    }

    fn control(k: u64, u: f64, w_next: f64) -> Msg {
        Msg::Control(Control { k, u, w_next, ack: None })
    }

    fn drain(m: &mut ObserverNode) -> Vec<Msg> {
        std::iter::from_fn(|| m.poll_transmit().cloned()).collect()
    }

    /// What the sensor alone gives for the same inputs, in the spec's order.
    fn by_hand(s: &Scenario, ys: &[f64], us: &[(f64, f64)]) -> Vec<Option<Event>> {
        let mut sensor = Sensor::new(s);
        let mut w = s.initial_w();
        let mut out = Vec::new();
        for (k, &y) in ys.iter().enumerate() {
            if k > 0 {
                sensor.learn(ys[k - 1], us[k - 1].0);
                w = us[k - 1].1;
            }
            sensor.measure(k as u64, y);
            out.push(sensor.decide(k as u64, w).cloned());
        }
        out
    }

    #[test]
    fn lockstep_steps_on_both_inputs_in_either_order_and_ticks_each_step() {
        let s = scenario(3);
        let ys = [0.3, 0.1, -0.2];
        let us = [(0.05, 0.2), (-0.1, 0.3), (0.0, 0.0)];
        let want = by_hand(&s, &ys, &us);
        let mut m = ObserverNode::new(&s, Pace::lockstep(MS));
        m.start(0);
        m.handle_message(1, &output(0, ys[0]));
        let tick = |k: u64, e: &Option<Event>| Msg::Tick(Tick { k, events: u32::from(e.is_some()) });
        let mut step0: Vec<Msg> = want[0].iter().cloned().map(|e| Msg::Event(Box::new(e))).collect();
        step0.push(tick(0, &want[0]));
        assert_eq!(drain(&mut m), step0);
        // Control first, then output.
        m.handle_message(2, &control(0, us[0].0, us[0].1));
        assert!(drain(&mut m).is_empty(), "step 1 also needs y(1)");
        m.handle_message(3, &output(1, ys[1]));
        assert_eq!(drain(&mut m).last(), Some(&tick(1, &want[1])));
        // Output first, then control.
        m.handle_message(4, &output(2, ys[2]));
        assert!(drain(&mut m).is_empty(), "step 2 also needs u(1)");
        m.handle_message(5, &control(1, us[1].0, us[1].1));
        let sent = drain(&mut m);
        assert_eq!(sent.last(), Some(&tick(2, &want[2])));
        assert_eq!(sent.len(), 1 + usize::from(want[2].is_some()));
        if let Some(e) = &want[2] {
            assert_eq!(sent[0], Msg::Event(Box::new(e.clone())));
        }
        assert_eq!(m.status(), &Status::Running, "the run ends on u(K-1)");
        m.handle_message(6, &control(2, 0.0, 0.0));
        assert_eq!(m.status(), &Status::Done);
        assert_eq!(m.report().steps, 3);
    }

    #[test]
    fn real_time_steps_on_the_output_with_the_newest_control_and_counts_misses() {
        let s = scenario(3);
        let pace = Pace { clock: Clock::Realtime, period: 2 * MS, offset: MS, peer_timeout: 100 * MS };
        let mut m = ObserverNode::new(&s, pace);
        m.start(0);
        m.handle_message(1, &output(0, 0.3));
        assert_eq!(m.poll_timeout(), Some(1), "an output is stepped on once everything queued is in");
        m.handle_timeout(1);
        assert!(drain(&mut m).iter().all(|f| !matches!(f, Msg::Tick(_))), "no clock tick in real time");
        // y(1) before u(0): a miss, stepped with what it has.
        m.handle_message(2, &output(1, 0.1));
        m.handle_timeout(2);
        assert_eq!(m.report().deadline_misses, 1);
        m.handle_message(3, &control(0, 0.1, 0.2));
        m.handle_message(4, &control(1, 0.2, 0.2));
        m.handle_message(5, &control(0, 0.1, 0.2));
        assert_eq!(m.report().stale[&Channel::Control], 1, "an older control message is stale");
        m.handle_message(6, &output(2, 0.0));
        m.handle_timeout(6);
        assert_eq!(m.report().deadline_misses, 1);
        m.handle_message(7, &control(2, 0.0, 0.0));
        assert_eq!(m.status(), &Status::Done);

        // u(K-1) before y(K-1): the controller keeps its own clock, so the run ends on the output.
        let mut m = ObserverNode::new(&s, pace);
        m.start(0);
        for k in 0..3 {
            m.handle_message(k, &control(k, 0.0, 0.0));
            m.handle_message(k, &output(k, 0.1));
            m.handle_timeout(k);
        }
        assert_eq!(m.status(), &Status::Done);
    }

    #[test]
    fn real_time_a_backlog_is_stepped_once_on_the_newest_output() {
        let s = scenario(10);
        let pace = Pace { clock: Clock::Realtime, period: 2 * MS, offset: MS, peer_timeout: 100 * MS };
        let mut m = ObserverNode::new(&s, pace);
        m.start(0);
        m.handle_message(1, &output(0, 0.3));
        m.handle_timeout(1);
        drain(&mut m);
        // Woken late: outputs 1 to 4 queued. Only y(4) counts; 1 to 3 are stale, and skipped.
        for k in 1..5 {
            m.handle_message(50, &output(k, 0.1 * k as f64));
        }
        m.handle_timeout(50);
        assert_eq!(m.report().stale[&Channel::Output], 3);
        assert_eq!(m.report().skipped_steps, 3);
        assert_eq!(m.report().steps, 5, "the next step is 5");
        let Rows::Observer(rows) = &m.report().rows else { panic!() };
        let rows: Vec<&ObserverRow> = rows.rows().map(|(r, _)| r).collect();
        assert_eq!(rows.iter().map(|r| r.k).collect::<Vec<_>>(), [0, 4]);
        assert_eq!(rows[1].z1, 0.4 - s.yd(4));
    }

    #[test]
    fn a_silent_plant_or_controller_is_named_after_the_peer_timeout() {
        let s = scenario(3);
        let mut m = ObserverNode::new(&s, Pace::lockstep(10 * MS));
        m.start(0);
        m.handle_timeout(10 * MS - 1);
        assert_eq!(m.status(), &Status::Running);
        m.handle_timeout(10 * MS);
        assert!(matches!(m.status(), Status::Failed(Fault::PeerLost { peer: NodeId::Plant, step: 0, .. })));

        let mut m = ObserverNode::new(&s, Pace::lockstep(10 * MS));
        m.start(0);
        m.handle_message(5, &output(0, 0.3));
        m.handle_message(6, &output(1, 0.3));
        assert_eq!(m.poll_timeout(), Some(10 * MS), "waiting for u(0) since the start");
        m.handle_timeout(10 * MS);
        assert!(matches!(
            m.status(),
            Status::Failed(Fault::PeerLost { peer: NodeId::Controller, step: 0, .. })
        ));
    }

    fn gap(channel: Channel, k: u64) -> Msg {
        Msg::Gap(channel, proto::Gap { k })
    }

    /// The observer's rows: `(k, z1, event)`.
    fn rows(m: &mut ObserverNode) -> Vec<(u64, f64, bool)> {
        match &m.report().rows {
            Rows::Observer(r) => r.rows().map(|(r, _)| (r.k, r.z1, r.event)).collect(),
            _ => unreachable!(),
        }
    }

    #[test]
    fn lockstep_without_y_the_observer_takes_its_prediction_and_steps_with_the_newest_u() {
        let s = scenario(4);
        let mut m = ObserverNode::new(&s, Pace::lockstep(MS));
        let mut sensor = Sensor::new(&s);
        m.start(0);
        m.handle_message(1, &output(0, 0.3));
        sensor.measure(0, 0.3);
        sensor.decide(0, s.initial_w());
        m.handle_message(2, &control(0, 0.05, 0.2));
        // y(1) lost: xhat1(1) stands in for it.
        m.handle_message(3, &gap(Channel::Output, 1));
        sensor.learn(0.3, 0.05);
        let y1 = sensor.estimate()[0];
        let z1 = sensor.measure(1, y1);
        sensor.decide(1, 0.2);
        assert_eq!(rows(&mut m)[1].1, z1);
        assert_eq!(z1, y1 - s.yd(1));
        // u(1) lost, then u(0) again late (stale) : step 2 uses u(0), the newest held.
        m.handle_message(4, &gap(Channel::Control, 1));
        m.handle_message(5, &control(0, 9.0, 9.0));
        assert_eq!(m.report().stale[&Channel::Control], 1);
        m.handle_message(6, &output(2, 0.1));
        // The correction of step 1 was zero: the observer learned from y(1) = xhat1(1).
        sensor.learn(y1, 0.05);
        let z2 = sensor.measure(2, 0.1);
        assert_eq!(rows(&mut m)[2].1, z2);
        assert_eq!(m.report().steps, 3);
        // A late control message newer than the held is held for the next step.
        m.handle_message(7, &control(1, 0.07, 0.3));
        m.handle_message(8, &gap(Channel::Control, 2));
        m.handle_message(9, &output(3, 0.0));
        sensor.learn(0.1, 0.07);
        assert_eq!(rows(&mut m)[3].1, sensor.measure(3, 0.0));
        m.handle_message(10, &gap(Channel::Control, 3));
        assert_eq!(m.status(), &Status::Done);
    }

    #[test]
    fn real_time_steps_whose_outputs_never_came_are_skipped_and_the_run_ends_after_the_last() {
        let s = scenario(5);
        let pace = Pace { clock: Clock::Realtime, period: 2 * MS, offset: MS, peer_timeout: 100 * MS };
        let mut m = ObserverNode::new(&s, pace);
        m.start(0);
        m.handle_message(1, &output(0, 0.3));
        m.handle_timeout(1);
        m.handle_message(2, &control(0, 0.0, 0.0));
        // y(1) and y(2) lost: y(3) arrives, and steps 1 and 2 are skipped, as after a pause.
        m.handle_message(3, &output(3, 0.2));
        m.handle_timeout(3);
        assert_eq!(rows(&mut m).iter().map(|r| r.0).collect::<Vec<_>>(), [0, 3]);
        assert_eq!(m.report().skipped_steps, 2);
        m.handle_message(4, &gap(Channel::Output, 4));
        m.handle_timeout(4);
        assert_eq!(m.report().steps, 4, "no gaps in real time");
        m.handle_message(5, &output(4, 0.1));
        m.handle_timeout(5);
        assert_eq!(m.status(), &Status::Done, "real time ends after the last step, without u(K-1)");

        // The last output lost: the node ends a period after u(K-1), not on a peer timeout.
        let mut m = ObserverNode::new(&s, pace);
        m.start(0);
        m.handle_message(1, &output(3, 0.2));
        m.handle_timeout(1);
        m.handle_message(10, &control(4, 0.0, 0.0));
        assert_eq!(m.poll_timeout(), Some(10 + 2 * MS));
        m.handle_timeout(10 + 2 * MS - 1);
        assert_eq!(m.status(), &Status::Running);
        m.handle_timeout(10 + 2 * MS);
        assert_eq!(m.status(), &Status::Done);
        assert_eq!(m.report().steps, 4);
        // Neither the last output nor u(K-2) comes (plant and controller skipped their last
        // step): after a peer timeout the last step is skipped, not a fault; an earlier one is.
        for (last, done) in [(3, true), (2, false)] {
            let mut m = ObserverNode::new(&s, pace);
            m.start(0);
            m.handle_message(1, &output(last, 0.2));
            m.handle_timeout(1);
            m.handle_timeout(1 + 100 * MS);
            assert_eq!(m.status() == &Status::Done, done, "last output {last}: {:?}", m.status());
            assert_eq!(m.report().skipped_steps, last + u64::from(done), "last output {last}");
        }
    }

    #[test]
    fn every_control_message_s_acknowledgement_reaches_the_trigger() {
        // trigger.ack with only the watch's change: z1(0) = 0.2, z1(1) about 0.19. Measured from
        // the held z1 = 0 (event 0 not acknowledged) that is a change of 0.19 > 0.1: an event;
        // from the acknowledged z1(0) a change of 0.01: none.
        let set: Vec<proto::Override> =
            ["steps=3", "trigger.ack=true", "trigger.delta_test=false", "trigger.track.change=0.1"]
                .iter()
                .map(|s| s.parse().unwrap())
                .collect();
        let s = Scenario::load("paper", &set).unwrap();
        let fired_at_1 = |ack: Option<u64>| {
            let mut m = ObserverNode::new(&s, Pace::lockstep(MS));
            m.start(0);
            m.handle_message(1, &output(0, 0.5));
            m.handle_message(2, &Msg::Control(Control { k: 0, u: 0.0, w_next: 0.0, ack }));
            m.handle_message(3, &output(1, 0.5));
            rows(&mut m)[1].2
        };
        assert!(fired_at_1(None));
        assert!(!fired_at_1(Some(0)));
    }

    #[test]
    fn an_output_from_the_future_is_out_of_step() {
        let mut m = ObserverNode::new(scenario(5), Pace::lockstep(MS));
        m.start(0);
        m.handle_message(1, &output(3, 0.0));
        assert!(matches!(m.status(), Status::Failed(Fault::OutOfStep { want: 0, got: 3, .. })));
    }
}
