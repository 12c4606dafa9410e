//! The plant node's step protocol as a sans-I/O machine ([`proto::Machine`]).
//!
//! Lock-step: `y(0)` at the start, then on `u(k)` the plant steps and sends `y(k+1)`; the run
//! ends when `u(K-1)` has arrived. Real time: the plant is the sampling clock. At the start it
//! fixes `t0` (one period ahead) and sends it on [`Channel::Start`]; at `t0 + k T` it applies
//! the newest `u` that has arrived (zero-order hold, a deadline miss if `u(k-1)` has not), steps
//! and sends `y(k)`; the run ends at `t0 + K T`. Over a lossy or late link (`docs/NETWORK.md`) the
//! lock-step plant steps on the gap of a control message not delivered at its step, holding the
//! newest `u` it has (a late one too).

use proto::Clock;
use proto::divergence::components;
use proto::machine::{Outbox, after};
use proto::report::{NodeReport, PlantRow, Rows};
use proto::{Channel, Fault, Machine, Msg, NodeId, Output, Pace, Scenario, Start, Status, Time};

use crate::{Dynamics, Plant};

/// The plant node, stepping the built-in [`Plant`] or any other [`Dynamics`].
#[derive(Debug)]
pub struct PlantNode<P = Plant> {
    plant: P,
    steps: u64,
    pace: Pace,
    /// Outputs `y(0..sampled)` sent so far.
    sampled: u64,
    /// The `u` applied at the next step, and the step it is of.
    u: f64,
    u_of: Option<u64>,
    /// Last time the controller was heard from.
    heard: Time,
    sent_at: Time,
    first_send: Option<Time>,
    /// Real time: `t0`, fixed at the start.
    t0: Option<Time>,
    outbox: Outbox,
    status: Status,
    report: NodeReport,
}

impl PlantNode {
    pub fn new(s: &Scenario, pace: Pace) -> Self {
        Self::with_plant(s, pace, Plant::new(s))
    }
}

impl<P: Dynamics> PlantNode<P> {
    /// The node stepping `plant`, of `s`'s order, from its `x(0)`.
    pub fn with_plant(s: &Scenario, pace: Pace, plant: P) -> Self {
        let report = NodeReport::with_order(NodeId::Plant, s.n);
        Self {
            plant,
            steps: s.steps,
            pace,
            sampled: 0,
            u: 0.0,
            u_of: None,
            heard: 0,
            sent_at: 0,
            first_send: None,
            t0: None,
            outbox: Outbox::default(),
            status: Status::Running,
            report,
        }
    }

    /// Samples `y(k)`, `k = sampled`, logs the row and sends it; a diverged state ends the run
    /// after the step (its row and frame still go out, as the simulator keeps that step).
    fn sample(&mut self, now: Time) {
        let k = self.sampled;
        let y = match self.plant.output() {
            Ok(y) => y,
            Err(reason) => {
                self.status = Status::Failed(Fault::Plant { k, reason });
                return;
            }
        };
        let x = self.plant.state();
        let diverged = proto::divergence::first(components("x", x));
        if let Rows::Plant(rows) = &mut self.report.rows {
            rows.push(PlantRow { k, y }, x.iter().copied());
        }
        self.outbox.push(Msg::Output(Output { k, y }));
        self.sent_at = now;
        self.first_send.get_or_insert(now);
        self.sampled += 1;
        self.report.steps = self.sampled;
        if let Some((signal, value)) = diverged {
            self.status = Status::Failed(Fault::Diverged { k, signal, value });
        }
    }

    /// Steps the plant from `x(k)`, `k = sampled - 1`, under the held `u`; false (the node
    /// failed) if the model did.
    fn advance(&mut self) -> bool {
        let k = self.sampled.saturating_sub(1);
        match self.plant.step(k, self.u) {
            Ok(()) => true,
            Err(reason) => {
                self.status = Status::Failed(Fault::Plant { k, reason });
                false
            }
        }
    }

    fn finish(&mut self, now: Time) {
        if let Some(t) = self.first_send {
            self.report.loop_ns = now.saturating_sub(t);
        }
        self.status = Status::Done;
    }

    fn lost(&self) -> Fault {
        Fault::PeerLost {
            peer: NodeId::Controller,
            channel: Channel::Control,
            step: self.sampled.saturating_sub(1),
            waited: self.pace.peer_timeout,
        }
    }

    /// Real time: the instant of step `k`.
    fn instant(&self, t0: Time, k: u64) -> Time {
        after(t0, k.saturating_mul(self.pace.period))
    }

    /// The control message of step `k` (`Some(u)`), or in lock-step its gap (`None`): not
    /// delivered at its step, the plant holds the newest `u` it has (zero-order hold; 0 before any).
    fn on_control(&mut self, now: Time, k: u64, u: Option<f64>) {
        self.heard = now;
        // Lock-step: `u(k)` of the last output sent. (In real time the controller keeps its own
        // clock, and `u(0)` may come before the plant has woken for `y(0)`.)
        let want = self.sampled.checked_sub(1);
        let newer = u.is_some() && self.u_of.is_none_or(|of| k > of);
        match self.pace.clock {
            Clock::Lockstep if Some(k) == want => {
                if let (Some(u), true) = (u, newer) {
                    (self.u, self.u_of) = (u, Some(k));
                }
                self.report.round_ns.push(now - self.sent_at);
                if self.sampled == self.steps {
                    return self.finish(now);
                }
                if self.advance() {
                    self.sample(now);
                }
            }
            Clock::Lockstep if want.is_none_or(|w| k > w) => {
                self.status = Status::Failed(Fault::OutOfStep {
                    peer: NodeId::Controller,
                    channel: Channel::Control,
                    want: want.unwrap_or(0),
                    got: k,
                });
            }
            // Late (lock-step) or early (real time): the newest is held for the next step.
            _ if newer => (self.u, self.u_of) = (u.unwrap_or(self.u), Some(k)),
            _ => *self.report.stale.entry(Channel::Control).or_default() += 1,
        }
    }

    /// Real time, at the instant of step `sampled` (or of the end).
    fn on_instant(&mut self, now: Time, t0: Time, due: Time) {
        if self.sampled == self.steps {
            return self.finish(now);
        }
        // Woken after later instants have passed too (the process was paused): those samples
        // are missed. The plant itself went on under the held u (the actuator's zero-order
        // hold), so it steps through them unsampled, and sampling resumes at the current one.
        let current = ((now - t0) / self.pace.period).min(self.steps);
        while self.sampled < current {
            if self.sampled > 0 && !self.advance() {
                return;
            }
            self.sampled += 1;
            self.report.skipped_steps += 1;
        }
        self.report.steps = self.sampled;
        if self.sampled == self.steps {
            return self.finish(now);
        }
        let due = due.max(self.instant(t0, self.sampled));
        if self.sampled > 0 {
            if self.u_of != Some(self.sampled - 1) {
                self.report.deadline_misses += 1;
                if now.saturating_sub(self.heard) > self.pace.peer_timeout {
                    self.status = Status::Failed(self.lost());
                    return;
                }
            }
            self.report.lateness_ns.push(now - due);
            if !self.advance() {
                return;
            }
        }
        self.sample(now);
    }
}

impl<P: Dynamics> Machine for PlantNode<P> {
    fn node(&self) -> NodeId {
        NodeId::Plant
    }

    fn start(&mut self, now: Time) {
        self.heard = now;
        match self.pace.clock {
            Clock::Lockstep => self.sample(now),
            Clock::Realtime => {
                let t0 = after(now, self.pace.period);
                self.t0 = Some(t0);
                self.outbox.push(Msg::Start(Start { t0, period: self.pace.period }));
            }
        }
    }

    fn handle_message(&mut self, now: Time, msg: &Msg) {
        if !self.status.is_running() {
            return;
        }
        match msg {
            Msg::Control(c) => self.on_control(now, c.k, Some(c.u)),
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
        match self.t0 {
            None => {
                if now >= after(self.heard, self.pace.peer_timeout) {
                    self.status = Status::Failed(self.lost());
                }
            }
            Some(t0) => {
                let due = self.instant(t0, self.sampled);
                if now >= due {
                    self.on_instant(now, t0, due);
                }
            }
        }
    }

    #[inline]
    fn poll_transmit(&mut self) -> Option<&Msg> {
        self.outbox.pop()
    }

    fn poll_timeout(&self) -> Option<Time> {
        if !self.status.is_running() {
            return None;
        }
        Some(match self.t0 {
            None => after(self.heard, self.pace.peer_timeout),
            Some(t0) => self.instant(t0, self.sampled),
        })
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
    use proto::Control;

    const MS: u64 = 1_000_000;

    fn scenario(steps: u64) -> Scenario {
        Scenario::load("paper", &[format!("steps={steps}").parse().unwrap()]).unwrap()
    }

    fn control(k: u64, u: f64) -> Msg {
        Msg::Control(Control { k, u, w_next: 0.0, ack: None })
    }

    fn drain<P: Dynamics>(m: &mut PlantNode<P>) -> Vec<Msg> {
        std::iter::from_fn(|| m.poll_transmit().cloned()).collect()
    }

    #[test]
    fn lockstep_sends_y0_then_one_output_per_control_and_ends_on_the_last() {
        let s = scenario(3);
        let mut m = PlantNode::new(&s, Pace::lockstep(1000 * MS));
        m.start(0);
        let mut reference = Plant::new(&s);
        assert_eq!(drain(&mut m), [Msg::Output(Output { k: 0, y: reference.output() })]);
        m.handle_message(5, &control(0, 0.3));
        reference.step(0.3);
        assert_eq!(drain(&mut m), [Msg::Output(Output { k: 1, y: reference.output() })]);
        // A repeated control is stale, not a step.
        m.handle_message(6, &control(0, 9.0));
        assert!(drain(&mut m).is_empty());
        assert_eq!(m.report().stale[&Channel::Control], 1);
        m.handle_message(7, &control(1, 0.1));
        assert_eq!(drain(&mut m).len(), 1);
        assert_eq!(m.status(), &Status::Running);
        m.handle_message(9, &control(2, 0.0));
        assert_eq!(m.status(), &Status::Done);
        assert!(drain(&mut m).is_empty(), "u(K-1) ends the run without a K-th output");
        assert_eq!(m.report().round_ns, [5, 2, 2]);
        assert_eq!(m.report().steps, 3);
    }

    fn gap(k: u64) -> Msg {
        Msg::Gap(Channel::Control, proto::Gap { k })
    }

    #[test]
    fn lockstep_a_gap_steps_with_the_newest_u_held_and_a_late_u_is_held_for_the_next() {
        let s = scenario(5);
        let mut m = PlantNode::new(&s, Pace::lockstep(1000 * MS));
        m.start(0);
        let mut reference = Plant::new(&s);
        drain(&mut m);
        // u(0) lost: the plant steps on its gap with u = 0, nothing held yet.
        m.handle_message(1, &gap(0));
        reference.step(0.0);
        assert_eq!(drain(&mut m), [Msg::Output(Output { k: 1, y: reference.output() })]);
        m.handle_message(2, &control(1, 0.3));
        reference.step(0.3);
        assert_eq!(drain(&mut m), [Msg::Output(Output { k: 2, y: reference.output() })]);
        // u(2) lost: the zero-order hold of u(1).
        m.handle_message(3, &gap(2));
        reference.step(0.3);
        assert_eq!(drain(&mut m), [Msg::Output(Output { k: 3, y: reference.output() })]);
        // u(2) comes late, before the gap of step 3: held, and used for step 3.
        m.handle_message(4, &control(2, -0.2));
        assert!(drain(&mut m).is_empty(), "a late u is no step");
        m.handle_message(5, &gap(3));
        reference.step(-0.2);
        assert_eq!(drain(&mut m), [Msg::Output(Output { k: 4, y: reference.output() })]);
        // Older than the one held: stale. A gap of a step passed: stale too.
        m.handle_message(6, &control(1, 9.0));
        m.handle_message(6, &gap(1));
        assert_eq!(m.report().stale[&Channel::Control], 2);
        m.handle_message(7, &gap(4));
        assert_eq!(m.status(), &Status::Done, "the gap of step K-1 ends the run");
    }

    #[test]
    fn lockstep_a_gap_from_the_future_is_out_of_step_and_gaps_mean_nothing_in_real_time() {
        let mut m = PlantNode::new(&scenario(5), Pace::lockstep(MS));
        m.start(0);
        m.handle_message(1, &gap(1));
        assert!(matches!(m.status(), Status::Failed(Fault::OutOfStep { want: 0, got: 1, .. })));
        let pace = Pace { clock: Clock::Realtime, period: 2 * MS, offset: MS, peer_timeout: 100 * MS };
        let mut m = PlantNode::new(&scenario(5), pace);
        m.start(0);
        m.handle_message(1, &gap(0));
        assert_eq!(m.status(), &Status::Running);
        assert!(m.report().stale.is_empty());
    }

    #[test]
    fn lockstep_a_control_from_the_future_is_out_of_step() {
        let mut m = PlantNode::new(&scenario(5), Pace::lockstep(MS));
        m.start(0);
        m.handle_message(1, &control(2, 0.0));
        assert!(matches!(m.status(), Status::Failed(Fault::OutOfStep { want: 0, got: 2, .. })));
    }

    #[test]
    fn a_silent_controller_is_lost_after_the_peer_timeout_not_before() {
        let mut m = PlantNode::new(&scenario(5), Pace::lockstep(10 * MS));
        m.start(100);
        assert_eq!(m.poll_timeout(), Some(100 + 10 * MS));
        m.handle_timeout(100 + 10 * MS - 1);
        assert_eq!(m.status(), &Status::Running);
        m.handle_timeout(100 + 10 * MS);
        let Status::Failed(f) = m.status() else { panic!() };
        assert_eq!(
            f.to_string(),
            "controller-node is not answering: no control message for step 0 within 10.0ms"
        );
    }

    #[test]
    fn real_time_samples_on_the_clock_and_holds_u_through_a_miss() {
        let period = 2 * MS;
        let pace = Pace { clock: Clock::Realtime, period, offset: MS, peer_timeout: 100 * MS };
        let s = scenario(3);
        let mut m = PlantNode::new(&s, pace);
        m.start(1000);
        let t0 = 1000 + period;
        assert_eq!(drain(&mut m), [Msg::Start(Start { t0, period })]);
        assert_eq!(m.poll_timeout(), Some(t0));
        // u(0) may come before the plant has woken for y(0): it is held for step 1.
        m.handle_message(t0, &control(0, 0.25));
        m.handle_timeout(t0);
        let mut reference = Plant::new(&s);
        assert_eq!(drain(&mut m), [Msg::Output(Output { k: 0, y: reference.output() })]);
        m.handle_timeout(t0 + period + 7);
        reference.step(0.25);
        assert_eq!(drain(&mut m), [Msg::Output(Output { k: 1, y: reference.output() })]);
        // No u(1) by the next instant: a miss, and u(0) is held.
        m.handle_timeout(t0 + 2 * period);
        reference.step(0.25);
        assert_eq!(drain(&mut m), [Msg::Output(Output { k: 2, y: reference.output() })]);
        assert_eq!(m.report().deadline_misses, 1);
        assert_eq!(m.report().lateness_ns, [7, 0]);
        // A late u(1) after u(2) is stale.
        m.handle_message(t0 + 2 * period + 1, &control(2, 0.5));
        m.handle_message(t0 + 2 * period + 2, &control(1, 0.4));
        assert_eq!(m.report().stale[&Channel::Control], 1);
        m.handle_timeout(t0 + 3 * period);
        assert_eq!(m.status(), &Status::Done);
    }

    #[test]
    fn real_time_woken_late_it_skips_the_missed_samples_and_the_plant_goes_on_under_the_hold() {
        let period = 2 * MS;
        let pace = Pace { clock: Clock::Realtime, period, offset: MS, peer_timeout: 100 * MS };
        let s = scenario(10);
        let mut m = PlantNode::new(&s, pace);
        m.start(0);
        let t0 = period;
        drain(&mut m);
        m.handle_timeout(t0);
        m.handle_message(t0 + 1, &control(0, 0.3));
        drain(&mut m);
        // Paused through instants 1 to 4: woken in the middle of the period of step 5.
        m.handle_timeout(t0 + 5 * period + period / 2);
        let mut reference = Plant::new(&s);
        for _ in 0..5 {
            reference.step(0.3);
        }
        assert_eq!(drain(&mut m), [Msg::Output(Output { k: 5, y: reference.output() })]);
        assert_eq!(m.report().skipped_steps, 4);
        assert_eq!(m.poll_timeout(), Some(t0 + 6 * period));
        // Woken after the last instant: the run ends.
        m.handle_timeout(t0 + 20 * period);
        assert_eq!(m.status(), &Status::Done);
    }

    #[test]
    fn a_diverged_state_is_sent_and_logged_then_ends_the_run() {
        let mut s = scenario(5);
        s.plant.x0 = vec![f64::NAN, 0.0];
        let mut m = PlantNode::new(&s, Pace::lockstep(MS));
        m.start(0);
        assert_eq!(drain(&mut m).len(), 1);
        assert!(matches!(m.status(), Status::Failed(Fault::Diverged { k: 0, .. })));
        m.handle_message(1, &control(0, 0.0));
        assert!(drain(&mut m).is_empty(), "inputs after the end are ignored");
    }

    /// A model of the caller's: `y = x1`, `x1 += u`, failing at its step `fails_at`.
    struct Counter {
        x: [f64; 2],
        steps: Vec<(u64, f64)>,
        fails_at: u64,
    }

    impl Dynamics for Counter {
        fn output(&mut self) -> Result<f64, String> {
            Ok(self.x[0])
        }
        fn state(&self) -> &[f64] {
            &self.x
        }
        fn step(&mut self, k: u64, u: f64) -> Result<(), String> {
            if k == self.fails_at {
                return Err(format!("boom at {k}"));
            }
            self.steps.push((k, u));
            self.x[0] += u;
            Ok(())
        }
    }

    #[test]
    fn a_model_of_the_caller_s_is_stepped_with_k_and_its_failure_ends_the_run_naming_the_step() {
        let s = scenario(5);
        let counter = Counter { x: [1.0, 0.0], steps: Vec::new(), fails_at: 2 };
        let mut m = PlantNode::with_plant(&s, Pace::lockstep(1000 * MS), counter);
        m.start(0);
        assert_eq!(drain(&mut m), [Msg::Output(Output { k: 0, y: 1.0 })]);
        m.handle_message(1, &control(0, 0.5));
        assert_eq!(drain(&mut m), [Msg::Output(Output { k: 1, y: 1.5 })]);
        m.handle_message(2, &control(1, 0.25));
        assert_eq!(drain(&mut m), [Msg::Output(Output { k: 2, y: 1.75 })]);
        assert_eq!(m.plant.steps, [(0, 0.5), (1, 0.25)]);
        m.handle_message(3, &control(2, 1.0));
        assert!(drain(&mut m).is_empty());
        assert_eq!(m.status(), &Status::Failed(Fault::Plant { k: 2, reason: "boom at 2".into() }));
        assert_eq!(m.report().steps, 3);
    }
}
