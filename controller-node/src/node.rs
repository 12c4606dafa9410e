//! The controller node's step protocol as a sans-I/O machine ([`proto::Machine`]), networked
//! pattern.
//!
//! Step `k` acts on the events that reached it for step `k` (normally the event of step `k`, if
//! one fired), else holds the newest (zero-order hold), and sends `(k, u(k), w(k+1), ack)`. In
//! lock-step it acts on `k` once the simulation clock's tick of `k` is there and as many events
//! as the tick announces (what the link delivers at this step, late ones included). In real time
//! it keeps its own sampling clock: the plant's start message fixes `t0` and `T`, and at
//! `t0 + k T + offset` the controller acts with the events that have arrived; an event that
//! arrives after its step's instant is counted late and taken at the next step. An event no
//! newer than the one held is stale; a late one feeds the update (65) of its own step
//! ([`crate::Controller::receive`], `docs/NETWORK.md`). The run ends after step `K-1`.

use std::collections::VecDeque;
use std::sync::Arc;

use proto::Clock;
use proto::divergence::scalar;
use proto::machine::{Outbox, after};
use proto::report::{ControllerRow, NodeReport, Rows};
use proto::{
    Channel, Event, Fault, Machine, Msg, NodeId, Pace, Pattern, Scenario, Start, Status, Tick, Time,
};

use crate::{Controller, Receipt};

/// The controller node.
#[derive(Debug)]
pub struct ControllerNode {
    controller: Controller,
    steps: u64,
    pace: Pace,
    /// The longest the trigger stays silent, in steps, if it is bounded (a heartbeat, or the
    /// time-triggered mode): in real time a longer silence means the observer is lost.
    max_silence: Option<u64>,
    /// The next step to act on.
    k: u64,
    /// Lock-step: the tick of step `k`, once it has arrived.
    tick: Option<Tick>,
    /// Events that arrived and are not used yet, oldest first.
    events: VecDeque<Event>,
    /// Events used, their buffers kept for the next ones that arrive.
    spare: Vec<Event>,
    /// The step of the last event used (real time, for `max_silence`).
    last_event: u64,
    heard_observer: Time,
    started: Time,
    /// Real time: the plant's start message.
    clock: Option<Start>,
    outbox: Outbox,
    status: Status,
    report: NodeReport,
}

impl ControllerNode {
    /// What its step reads most toward the CPU's caches ([`proto::machine::prefetch`]).
    pub fn prefetch(&self) {
        self.controller.prefetch();
    }

    pub fn new(s: impl Into<Arc<Scenario>>, pace: Pace) -> Self {
        let s: Arc<Scenario> = s.into();
        let report = NodeReport::with_order(NodeId::Controller, s.n);
        let t = &s.trigger;
        let max_silence = match t.mode {
            proto::TriggerMode::Time => Some(1),
            proto::TriggerMode::Event => t.kmax.map(|m| m.max(t.min_interval.unwrap_or(0))),
        };
        Self {
            controller: Controller::delay_tolerant(
                s.clone(),
                Pattern::Networked,
                lateness(&s, &pace),
                s.link.bound(&pace),
            ),
            steps: s.steps,
            pace,
            max_silence,
            k: 0,
            tick: None,
            events: VecDeque::new(),
            spare: Vec::new(),
            last_event: 0,
            heard_observer: 0,
            started: 0,
            clock: None,
            outbox: Outbox::default(),
            status: Status::Running,
            report,
        }
    }

    fn stale(&mut self, channel: Channel) {
        *self.report.stale.entry(channel).or_default() += 1;
    }

    fn fail(&mut self, fault: Fault) {
        self.status = Status::Failed(fault);
    }

    /// Acts on step `k` with the first `arrived` events queued (those that reached it for `k`),
    /// oldest first, sends the control message and logs the row.
    fn act(&mut self, arrived: usize) {
        let k = self.k;
        let mut taken = false;
        for e in std::iter::from_fn(|| self.events.pop_front()).take(arrived) {
            let receipt = self.controller.receive(k, &e);
            match receipt {
                Receipt::Stale => *self.report.stale.entry(Channel::Event).or_default() += 1,
                // Real time counts an event late where it arrives, after its instant.
                Receipt::Late if self.pace.clock == Clock::Lockstep => self.report.late_events += 1,
                Receipt::Fresh | Receipt::Late => {}
            }
            taken |= receipt != Receipt::Stale;
            self.last_event = self.last_event.max(e.k);
            if self.spare.len() == self.spare.capacity() {
                self.spare.reserve_exact(1);
            }
            self.spare.push(e);
        }
        let step = self.controller.decide(k, taken);
        let diverged = proto::divergence::first([scalar("u", step.control.u), scalar("J", step.j)]);
        if let Rows::Controller(rows) = &mut self.report.rows {
            let row = ControllerRow {
                k,
                u: step.control.u,
                j: step.j,
                wc: self.controller.critic_norm(),
                wa: self.controller.action_norm(k),
            };
            rows.push(row, []);
        }
        self.outbox.push(Msg::Control(step.control));
        self.k += 1;
        self.report.steps = self.k;
        if let Some((signal, value)) = diverged {
            self.fail(Fault::Diverged { k, signal, value });
        } else if self.k == self.steps && self.pace.clock == Clock::Lockstep {
            self.status = Status::Done;
        }
    }

    /// Lock-step: act once the tick of `k` and the events it announces are all here.
    fn try_act(&mut self) {
        let Some(tick) = &self.tick else { return };
        let announced = tick.events as usize;
        if self.events.len() < announced {
            return;
        }
        self.tick = None;
        self.act(announced);
    }

    fn on_tick(&mut self, tick: Tick) {
        if tick.k < self.k || (tick.k == self.k && self.tick.is_some()) {
            return self.stale(Channel::SimClock);
        }
        if tick.k > self.k {
            let (want, got) = (self.k, tick.k);
            return self.fail(Fault::OutOfStep {
                peer: NodeId::Observer,
                channel: Channel::SimClock,
                want,
                got,
            });
        }
        self.tick = Some(tick);
        self.try_act();
    }

    fn on_event(&mut self, e: &Event) {
        match self.pace.clock {
            Clock::Lockstep if e.k > self.k => {
                let (want, got) = (self.k, e.k);
                return self.fail(Fault::OutOfStep {
                    peer: NodeId::Observer,
                    channel: Channel::Event,
                    want,
                    got,
                });
            }
            Clock::Realtime if e.k < self.k => self.report.late_events += 1,
            _ => {}
        }
        let mut kept = self.spare.pop().unwrap_or_default();
        kept.clone_from(e);
        // Grown one at a time: one or two wait at a step.
        if self.events.len() == self.events.capacity() {
            self.events.reserve_exact(1);
        }
        self.events.push_back(kept);
        if self.pace.clock == Clock::Lockstep {
            self.try_act();
        }
    }

    /// Real time: the instant of step `k` (`k < K`), or the run's end (`k = K`).
    fn instant(&self, start: &Start, k: u64) -> Time {
        let at = after(start.t0, k.saturating_mul(start.period));
        if k < self.steps { at.saturating_add(self.pace.offset) } else { at }
    }

    /// Real time: by when the observer must have sent its next event (a bounded trigger only).
    fn silence_deadline(&self, start: &Start) -> Option<Time> {
        let due = self.last_event + self.max_silence?;
        Some(after(self.instant(start, due), self.pace.peer_timeout))
    }

    /// The next timeout and the fault it means if it expires, if it is a fault.
    fn next(&self) -> (Time, Option<Fault>) {
        let lost =
            |peer, channel, step| Fault::PeerLost { peer, channel, step, waited: self.pace.peer_timeout };
        match (&self.clock, self.pace.clock) {
            (_, Clock::Lockstep) => (
                after(self.heard_observer, self.pace.peer_timeout),
                Some(lost(NodeId::Observer, Channel::SimClock, self.k)),
            ),
            (None, Clock::Realtime) => {
                (after(self.started, self.pace.peer_timeout), Some(lost(NodeId::Plant, Channel::Start, 0)))
            }
            (Some(start), Clock::Realtime) => {
                let act = self.instant(start, self.k);
                match self.silence_deadline(start) {
                    Some(silent) if silent < act => {
                        let due = self.last_event + self.max_silence.unwrap_or(0);
                        (silent, Some(lost(NodeId::Observer, Channel::Event, due)))
                    }
                    _ => (act, None),
                }
            }
        }
    }

    /// Real time, woken after later instants have passed too (the process was paused): the
    /// steps of those instants are missed, and skipped rather than acted on as if current.
    fn skip_missed(&mut self, now: Time) {
        let Some(start) = &self.clock else { return };
        let since = now.saturating_sub(start.t0.saturating_add(self.pace.offset));
        let current = (since / start.period).min(self.steps);
        if current > self.k && self.k < self.steps {
            let to = current.min(self.steps - 1).max(self.k);
            self.report.skipped_steps += to - self.k;
            self.k = to;
        }
    }

    /// Real time, at the instant of step `k`: the events of steps up to `k` that have arrived.
    /// After the last step the run ends at `t0 + K T`, as the plant's does: an event of the last
    /// step that comes late is still counted late until then.
    fn act_on_clock(&mut self) {
        if self.k == self.steps {
            self.status = Status::Done;
            return;
        }
        let arrived = self.events.iter().take_while(|e| e.k <= self.k).count();
        self.act(arrived);
    }
}

/// The most steps an event can be late under the scenario's link, for which the controller keeps
/// its history of `PhiA`, `J` (`Controller::with_lateness`): lock-step, the event link's delay;
/// real time, its delay in periods rounded up, plus 2 for the transport's own latency.
fn lateness(s: &Scenario, pace: &Pace) -> u64 {
    let (delay, ms) = s.link.channel(Channel::Event).map_or((0, 0.0), |l| (l.delay, l.delay_ms));
    match pace.clock {
        Clock::Lockstep => delay,
        Clock::Realtime => delay + (ms * 1e6 / pace.period.max(1) as f64).ceil() as u64 + 2,
    }
}

impl Machine for ControllerNode {
    fn node(&self) -> NodeId {
        NodeId::Controller
    }

    fn start(&mut self, now: Time) {
        self.started = now;
        self.heard_observer = now;
    }

    fn handle_message(&mut self, now: Time, msg: &Msg) {
        if !self.status.is_running() {
            return;
        }
        match msg {
            Msg::Tick(t) => {
                self.heard_observer = now;
                self.on_tick(t.clone());
            }
            Msg::Event(e) => {
                self.heard_observer = now;
                self.on_event(e);
            }
            Msg::Start(s) if self.clock.is_none() => self.clock = Some(s.clone()),
            Msg::Start(_) => self.stale(Channel::Start),
            _ => {}
        }
    }

    fn handle_timeout(&mut self, now: Time) {
        if !self.status.is_running() {
            return;
        }
        let (deadline, fault) = self.next();
        if now < deadline {
            return;
        }
        match fault {
            Some(f) => self.fail(f),
            None => {
                self.skip_missed(now);
                self.act_on_clock();
            }
        }
    }

    #[inline]
    fn poll_transmit(&mut self) -> Option<&Msg> {
        self.outbox.pop()
    }

    fn poll_timeout(&self) -> Option<Time> {
        self.status.is_running().then(|| self.next().0)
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

    const MS: u64 = 1_000_000;

    fn scenario(steps: u64, set: &[&str]) -> Scenario {
        let mut o: Vec<proto::Override> = set.iter().map(|s| s.parse().unwrap()).collect();
        o.push(format!("steps={steps}").parse().unwrap());
        Scenario::load("paper", &o).unwrap()
    }

    fn event(k: u64) -> Event {
        Event { k, xhat: vec![0.1 * k as f64, 0.0], chi: vec![0.05, 0.0], model: None }
    }

    fn tick(k: u64, event: bool) -> Msg {
        Msg::Tick(Tick { k, events: u32::from(event) })
    }

    fn drain(m: &mut ControllerNode) -> Vec<Msg> {
        std::iter::from_fn(|| m.poll_transmit().cloned()).collect()
    }

    fn controls(msgs: &[Msg]) -> Vec<u64> {
        msgs.iter()
            .map(|m| match m {
                Msg::Control(c) => c.k,
                other => panic!("not a control message: {other:?}"),
            })
            .collect()
    }

    #[test]
    fn lockstep_acts_on_a_tick_and_the_event_it_announces_in_either_order() {
        let s = scenario(3, &[]);
        let mut reference = Controller::new(&s, Pattern::Networked);
        let mut m = ControllerNode::new(&s, Pace::lockstep(MS));
        m.start(0);
        // Tick before its event: wait for the event.
        m.handle_message(1, &tick(0, true));
        assert!(drain(&mut m).is_empty());
        m.handle_message(2, &Msg::Event(Box::new(event(0))));
        assert_eq!(drain(&mut m), [Msg::Control(reference.act(0, Some(&event(0))).control)]);
        // No event: act on the tick alone.
        m.handle_message(3, &tick(1, false));
        assert_eq!(drain(&mut m), [Msg::Control(reference.act(1, None).control)]);
        // Event before its tick.
        m.handle_message(4, &Msg::Event(Box::new(event(2))));
        assert!(drain(&mut m).is_empty());
        m.handle_message(5, &tick(2, true));
        assert_eq!(drain(&mut m), [Msg::Control(reference.act(2, Some(&event(2))).control)]);
        assert_eq!(m.status(), &Status::Done);
    }

    fn ticks(k: u64, events: u32) -> Msg {
        Msg::Tick(Tick { k, events })
    }

    #[test]
    fn lockstep_acts_on_the_events_the_tick_announces_late_ones_too() {
        let s = scenario(5, &["link.event.delay=1"]);
        let mut reference = Controller::with_lateness(&s, Pattern::Networked, 1);
        let mut m = ControllerNode::new(&s, Pace::lockstep(MS));
        m.start(0);
        // Step 0: the event of step 0 is held back a step; the tick says none came.
        m.handle_message(1, &ticks(0, 0));
        assert_eq!(drain(&mut m), [Msg::Control(reference.act(0, None).control)]);
        // Step 1: the event of step 0 comes with the tick of 1: late, taken.
        m.handle_message(2, &Msg::Event(Box::new(event(0))));
        assert!(drain(&mut m).is_empty(), "the tick of step 1 is not here yet");
        m.handle_message(3, &ticks(1, 1));
        assert_eq!(reference.receive(1, &event(0)), Receipt::Late);
        let want = reference.decide(1, true).control;
        assert_eq!(want.ack, Some(0));
        assert_eq!(drain(&mut m), [Msg::Control(want)]);
        assert_eq!(m.report().late_events, 1);
        // Step 2: the tick first, then the event it announces; then one older than the held: stale.
        m.handle_message(4, &ticks(2, 2));
        m.handle_message(5, &Msg::Event(Box::new(event(1))));
        assert!(drain(&mut m).is_empty(), "two announced, one here");
        m.handle_message(6, &Msg::Event(Box::new(event(0))));
        reference.receive(2, &event(1));
        assert_eq!(drain(&mut m), [Msg::Control(reference.decide(2, true).control)]);
        assert_eq!((m.report().late_events, m.report().stale[&Channel::Event]), (2, 1));
        // Step 3: a duplicate of the held event is stale, and no event is taken (no critic update).
        m.handle_message(7, &Msg::Event(Box::new(event(1))));
        m.handle_message(8, &ticks(3, 1));
        assert_eq!(reference.receive(3, &event(1)), Receipt::Stale);
        assert_eq!(drain(&mut m), [Msg::Control(reference.decide(3, false).control)]);
        assert_eq!(m.report().stale[&Channel::Event], 2);
    }

    #[test]
    fn lockstep_an_event_from_the_future_is_out_of_step() {
        let mut m = ControllerNode::new(scenario(5, &[]), Pace::lockstep(MS));
        m.start(0);
        m.handle_message(1, &Msg::Event(Box::new(event(1))));
        assert!(matches!(
            m.status(),
            Status::Failed(Fault::OutOfStep { channel: Channel::Event, want: 0, got: 1, .. })
        ));
    }

    #[test]
    fn lockstep_a_tick_from_the_future_is_out_of_step_and_a_silent_observer_lost() {
        let s = scenario(5, &[]);
        let mut m = ControllerNode::new(&s, Pace::lockstep(MS));
        m.start(0);
        m.handle_message(1, &tick(1, false));
        assert!(matches!(m.status(), Status::Failed(Fault::OutOfStep { want: 0, got: 1, .. })));
        let mut m = ControllerNode::new(&s, Pace::lockstep(MS));
        m.start(0);
        m.handle_timeout(MS);
        assert!(matches!(m.status(), Status::Failed(Fault::PeerLost { peer: NodeId::Observer, .. })));
    }

    #[test]
    fn real_time_acts_on_its_own_clock_with_the_newest_event_and_counts_late_ones() {
        let s = scenario(4, &[]);
        let (period, offset) = (2 * MS, MS);
        let pace = Pace { clock: Clock::Realtime, period, offset, peer_timeout: 100 * MS };
        let mut m = ControllerNode::new(&s, pace);
        m.start(0);
        assert_eq!(m.poll_timeout(), Some(100 * MS), "waiting for the plant's start message");
        let t0 = 10 * MS;
        m.handle_message(1, &Msg::Start(Start { t0, period }));
        assert_eq!(m.poll_timeout(), Some(t0 + offset));
        m.handle_message(t0 + 10, &Msg::Event(Box::new(event(0))));
        m.handle_timeout(t0 + offset);
        assert_eq!(controls(&drain(&mut m)), [0]);
        // Step 1 without an event: the hold; then the event of step 1 comes late.
        m.handle_timeout(t0 + period + offset);
        m.handle_message(t0 + period + offset + 5, &Msg::Event(Box::new(event(1))));
        assert_eq!(m.report().late_events, 1);
        // Step 2 acts with the late event as the newest estimate.
        let mut reference = Controller::with_lateness(&s, Pattern::Networked, 2);
        reference.act(0, Some(&event(0)));
        reference.act(1, None);
        m.handle_timeout(t0 + 2 * period + offset);
        assert_eq!(drain(&mut m).last(), Some(&Msg::Control(reference.act(2, Some(&event(1))).control)));
        // Three events queued for one step: the two newer than the one held are both taken (the
        // older late, feeding the update (65) of its own step), the one older than it is stale.
        m.handle_message(t0 + 3 * period, &Msg::Event(Box::new(event(2))));
        m.handle_message(t0 + 3 * period + 1, &Msg::Event(Box::new(event(3))));
        m.handle_message(t0 + 3 * period + 2, &Msg::Event(Box::new(event(1))));
        m.handle_timeout(t0 + 3 * period + offset);
        assert_eq!(m.report().stale[&Channel::Event], 1);
        assert_eq!(reference.receive(3, &event(2)), Receipt::Late);
        assert_eq!(reference.receive(3, &event(3)), Receipt::Fresh);
        assert_eq!(reference.receive(3, &event(1)), Receipt::Stale);
        assert_eq!(drain(&mut m).last(), Some(&Msg::Control(reference.decide(3, true).control)));
        assert_eq!(m.report().late_events, 3, "events 1, 2 and 1 again arrived after their instants");
        // The run ends at t0 + K T: a late event of the last step is still counted.
        assert_eq!(m.poll_timeout(), Some(t0 + 4 * period));
        m.handle_message(t0 + 4 * period - 1, &Msg::Event(Box::new(event(3))));
        assert_eq!(m.report().late_events, 4);
        assert_eq!(m.status(), &Status::Running);
        m.handle_timeout(t0 + 4 * period);
        assert_eq!(m.status(), &Status::Done);
    }

    #[test]
    fn real_time_woken_late_it_acts_on_the_current_step_not_the_missed_ones() {
        let s = scenario(20, &[]);
        let (period, offset) = (2 * MS, MS);
        let pace = Pace { clock: Clock::Realtime, period, offset, peer_timeout: 100 * MS };
        let mut m = ControllerNode::new(&s, pace);
        m.start(0);
        m.handle_message(0, &Msg::Start(Start { t0: 0, period }));
        m.handle_message(1, &Msg::Event(Box::new(event(0))));
        m.handle_timeout(offset);
        assert_eq!(controls(&drain(&mut m)), [0]);
        // Paused until just after the instant of step 7: steps 1 to 6 are skipped.
        m.handle_timeout(7 * period + offset + 5);
        assert_eq!(controls(&drain(&mut m)), [7]);
        assert_eq!(m.report().skipped_steps, 6);
        assert_eq!(m.poll_timeout(), Some(8 * period + offset));
    }

    #[test]
    fn real_time_a_heartbeat_bounds_the_silence_of_the_observer() {
        let s = scenario(100, &["trigger.kmax=3"]);
        let (period, offset, timeout) = (2 * MS, MS, 50 * MS);
        let pace = Pace { clock: Clock::Realtime, period, offset, peer_timeout: timeout };
        let mut m = ControllerNode::new(&s, pace);
        m.start(0);
        m.handle_message(0, &Msg::Start(Start { t0: 0, period }));
        m.handle_message(1, &Msg::Event(Box::new(event(0))));
        let mut now = 0;
        while let Some(t) = m.poll_timeout() {
            now = t;
            m.handle_timeout(t);
        }
        // The event of step 3 was due at its instant; the observer gets the peer timeout on top.
        assert_eq!(now, 3 * period + offset + timeout);
        let Status::Failed(f) = m.status() else { panic!() };
        assert_eq!(
            f.to_string(),
            "observer-node is not answering: no event message for step 3 within 50.0ms"
        );

        let silent = scenario(100, &[]);
        let mut m = ControllerNode::new(&silent, pace);
        m.start(0);
        m.handle_message(0, &Msg::Start(Start { t0: 0, period }));
        while let Some(t) = m.poll_timeout() {
            m.handle_timeout(t);
        }
        assert_eq!(m.status(), &Status::Done, "without a heartbeat, silence is the trigger's right");
    }
}
