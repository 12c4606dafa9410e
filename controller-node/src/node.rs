//! The controller node's step protocol as a sans-I/O machine ([`proto::Machine`]), networked
//! pattern.
//!
//! Step `k` acts on the event of step `k` if one came, else holds the last (zero-order hold),
//! and sends `(k, u(k), w(k+1))`. In lock-step it acts on `k` once the simulation clock's tick
//! of `k` is there and, if the tick says an event was sent, that event too. In real time it
//! keeps its own sampling clock: the plant's start message fixes `t0` and `T`, and at
//! `t0 + k T + offset` the controller acts with the newest event that has arrived; an event that
//! arrives after its step's instant is counted late and used at the next step as the newest
//! estimate. The run ends after step `K-1`.

use std::collections::VecDeque;

use proto::divergence::components;
use proto::machine::after;
use proto::report::{Clock, ControllerRow, NodeReport, Rows};
use proto::{Channel, Event, Fault, Machine, Msg, NodeId, Pace, Pattern, Scenario, Start, Status, Tick, Time};

use crate::Controller;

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
    /// The step of the last event used (real time, for `max_silence`).
    last_event: u64,
    heard_observer: Time,
    started: Time,
    /// Real time: the plant's start message.
    clock: Option<Start>,
    outbox: VecDeque<Msg>,
    status: Status,
    report: NodeReport,
}

impl ControllerNode {
    pub fn new(s: &Scenario, pace: Pace) -> Self {
        let report = NodeReport::new(NodeId::Controller);
        let t = &s.trigger;
        let max_silence = match t.mode {
            proto::TriggerMode::Time => Some(1),
            proto::TriggerMode::Event => t.kmax.map(|m| m.max(t.min_interval.unwrap_or(0))),
        };
        Self {
            controller: Controller::new(s, Pattern::Networked),
            steps: s.steps,
            pace,
            max_silence,
            k: 0,
            tick: None,
            events: VecDeque::new(),
            last_event: 0,
            heard_observer: 0,
            started: 0,
            clock: None,
            outbox: VecDeque::new(),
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

    /// Acts on step `k` with `event`, sends the control message and logs the row.
    fn act(&mut self, event: Option<Event>) {
        let k = self.k;
        if let Some(e) = &event {
            self.last_event = e.k;
        }
        let step = self.controller.act(k, event.as_ref());
        let diverged = proto::divergence::first(
            components("u", &[step.control.u]).map(|(_, v)| ("u".to_string(), v)).chain([("J".to_string(), step.j)]),
        );
        if let Rows::Controller(rows) = &mut self.report.rows {
            rows.push(ControllerRow {
                k,
                u: step.control.u,
                j: step.j,
                wc: self.controller.critic_norm(),
                wa: self.controller.action_norm(k),
            });
        }
        self.outbox.push_back(Msg::Control(step.control));
        self.k += 1;
        self.report.steps = self.k;
        if let Some((signal, value)) = diverged {
            self.fail(Fault::Diverged { k, signal, value });
        } else if self.k == self.steps && self.pace.clock == Clock::Lockstep {
            self.status = Status::Done;
        }
    }

    /// Lock-step: act once the tick of `k` and the event it announces are both here.
    fn try_act(&mut self) {
        let Some(tick) = &self.tick else { return };
        let event = match (tick.event, self.events.front()) {
            (false, _) => None,
            (true, Some(e)) if e.k == self.k => self.events.pop_front(),
            (true, _) => return,
        };
        self.tick = None;
        self.act(event);
    }

    fn on_tick(&mut self, tick: Tick) {
        if tick.k < self.k || (tick.k == self.k && self.tick.is_some()) {
            return self.stale(Channel::SimClock);
        }
        if tick.k > self.k {
            let (want, got) = (self.k, tick.k);
            return self.fail(Fault::OutOfStep { peer: NodeId::Observer, channel: Channel::SimClock, want, got });
        }
        self.tick = Some(tick);
        self.try_act();
    }

    fn on_event(&mut self, e: Event) {
        if e.k < self.k {
            match self.pace.clock {
                Clock::Lockstep => return self.stale(Channel::Event),
                Clock::Realtime => self.report.late_events += 1,
            }
        }
        self.events.push_back(e);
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
        let lost = |peer, channel, step| Fault::PeerLost { peer, channel, step, waited: self.pace.peer_timeout };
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

    /// Real time, at the instant of step `k`: the newest event of a step up to `k`. After the
    /// last step the run ends at `t0 + K T`, as the plant's does: an event of the last step that
    /// comes late is still taken (and counted late) until then.
    fn act_on_clock(&mut self) {
        if self.k == self.steps {
            self.status = Status::Done;
            return;
        }
        let mut newest = None;
        while let Some(e) = self.events.pop_front_if(|e| e.k <= self.k) {
            if newest.replace(e).is_some() {
                self.stale(Channel::Event);
            }
        }
        self.act(newest);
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

    fn handle_message(&mut self, now: Time, msg: Msg) {
        if self.status != Status::Running {
            return;
        }
        match msg {
            Msg::Tick(t) => {
                self.heard_observer = now;
                self.on_tick(t);
            }
            Msg::Event(e) => {
                self.heard_observer = now;
                self.on_event(e);
            }
            Msg::Start(s) if self.clock.is_none() => self.clock = Some(s),
            Msg::Start(_) => self.stale(Channel::Start),
            _ => {}
        }
    }

    fn handle_timeout(&mut self, now: Time) {
        if self.status != Status::Running {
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

    fn poll_transmit(&mut self) -> Option<Msg> {
        self.outbox.pop_front()
    }

    fn poll_timeout(&self) -> Option<Time> {
        (self.status == Status::Running).then(|| self.next().0)
    }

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
        Event { k, xhat: vec![0.1 * k as f64, 0.0], chi: vec![0.05, 0.0] }
    }

    fn tick(k: u64, event: bool) -> Msg {
        Msg::Tick(Tick { k, event })
    }

    fn drain(m: &mut ControllerNode) -> Vec<Msg> {
        std::iter::from_fn(|| m.poll_transmit()).collect()
    }

    fn controls(msgs: &[Msg]) -> Vec<u64> {
        msgs.iter().map(|m| match m {
            Msg::Control(c) => c.k,
            other => panic!("not a control message: {other:?}"),
        }).collect()
    }

    #[test]
    fn lockstep_acts_on_a_tick_and_the_event_it_announces_in_either_order() {
        let s = scenario(3, &[]);
        let mut reference = Controller::new(&s, Pattern::Networked);
        let mut m = ControllerNode::new(&s, Pace::lockstep(MS));
        m.start(0);
        // Tick before its event: wait for the event.
        m.handle_message(1, tick(0, true));
        assert!(drain(&mut m).is_empty());
        m.handle_message(2, Msg::Event(event(0)));
        assert_eq!(drain(&mut m), [Msg::Control(reference.act(0, Some(&event(0))).control)]);
        // No event: act on the tick alone.
        m.handle_message(3, tick(1, false));
        assert_eq!(drain(&mut m), [Msg::Control(reference.act(1, None).control)]);
        // Event before its tick.
        m.handle_message(4, Msg::Event(event(2)));
        assert!(drain(&mut m).is_empty());
        m.handle_message(5, tick(2, true));
        assert_eq!(drain(&mut m), [Msg::Control(reference.act(2, Some(&event(2))).control)]);
        assert_eq!(m.status(), &Status::Done);
    }

    #[test]
    fn lockstep_a_tick_from_the_future_is_out_of_step_and_a_silent_observer_lost() {
        let s = scenario(5, &[]);
        let mut m = ControllerNode::new(&s, Pace::lockstep(MS));
        m.start(0);
        m.handle_message(1, tick(1, false));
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
        m.handle_message(1, Msg::Start(Start { t0, period }));
        assert_eq!(m.poll_timeout(), Some(t0 + offset));
        m.handle_message(t0 + 10, Msg::Event(event(0)));
        m.handle_timeout(t0 + offset);
        assert_eq!(controls(&drain(&mut m)), [0]);
        // Step 1 without an event: the hold; then the event of step 1 comes late.
        m.handle_timeout(t0 + period + offset);
        m.handle_message(t0 + period + offset + 5, Msg::Event(event(1)));
        assert_eq!(m.report().late_events, 1);
        // Step 2 acts with the late event as the newest estimate.
        let mut reference = Controller::new(&s, Pattern::Networked);
        reference.act(0, Some(&event(0)));
        reference.act(1, None);
        m.handle_timeout(t0 + 2 * period + offset);
        assert_eq!(drain(&mut m).last(), Some(&Msg::Control(reference.act(2, Some(&event(1))).control)));
        // Two events queued for one step: the newest counts, the older (late, too) is stale.
        m.handle_message(t0 + 3 * period, Msg::Event(event(2)));
        m.handle_message(t0 + 3 * period + 1, Msg::Event(event(3)));
        m.handle_timeout(t0 + 3 * period + offset);
        assert_eq!(m.report().stale[&Channel::Event], 1);
        // The run ends at t0 + K T: a late event of the last step is still taken.
        assert_eq!(m.poll_timeout(), Some(t0 + 4 * period));
        m.handle_message(t0 + 4 * period - 1, Msg::Event(event(3)));
        assert_eq!(m.report().late_events, 3);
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
        m.handle_message(0, Msg::Start(Start { t0: 0, period }));
        m.handle_message(1, Msg::Event(event(0)));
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
        m.handle_message(0, Msg::Start(Start { t0: 0, period }));
        m.handle_message(1, Msg::Event(event(0)));
        let mut now = 0;
        while let Some(t) = m.poll_timeout() {
            now = t;
            m.handle_timeout(t);
        }
        // The event of step 3 was due at its instant; the observer gets the peer timeout on top.
        assert_eq!(now, 3 * period + offset + timeout);
        let Status::Failed(f) = m.status() else { panic!() };
        assert_eq!(f.to_string(), "observer-node is not answering: no event message for step 3 within 50.0ms");

        let silent = scenario(100, &[]);
        let mut m = ControllerNode::new(&silent, pace);
        m.start(0);
        m.handle_message(0, Msg::Start(Start { t0: 0, period }));
        while let Some(t) = m.poll_timeout() {
            m.handle_timeout(t);
        }
        assert_eq!(m.status(), &Status::Done, "without a heartbeat, silence is the trigger's right");
    }
}
