//! Clock checks of a real-time run, as NTP does them: the observer and the controller each ask
//! the plant, whose clock is the run's (it fixes `t0`), for the time, with four timestamps.
//!
//! `t1`: the node sends its [`ClockAsk`] (its clock); `t2`: the plant takes it and `t3`: the
//! plant sends its [`ClockReply`] (the plant's clock); `t4`: the node takes the reply (its
//! clock). Then the node's clock is ahead of the plant's by
//! `offset = ((t1 - t2) + (t4 - t3)) / 2` and the round trip is `(t4 - t1) - (t3 - t2)`; the
//! true offset is within half the round trip of the measured one, however the two ways differ.
//!
//! [`ClockClient`] is the node's side, sans I/O: the check at the start ([`START_ROUNDS`]
//! rounds, the one of least round trip kept, as NTP's clock filter does) and one round every
//! [`EVERY`] during the run; [`ClockCheck`] is what it found, in the node's report.

use serde::{Deserialize, Serialize};

use crate::machine::Time;
use crate::topology::{Channel, NodeId};

/// Node to plant: what time is it? ([`Channel::ClockObserver`], [`Channel::ClockController`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClockAsk {
    /// The asking node (the observer or the controller).
    pub from: NodeId,
    pub seq: u32,
    /// `t1`, sent at, on the asking node's clock.
    pub t1: Time,
    /// The node's round before this one, as it measured it: what a watcher of the run, which
    /// never sees `t4`, shows as the node's offset and round trip.
    pub last: Option<Sample>,
}

/// Plant to the asking node ([`Channel::ClockReply`], which both nodes take: each keeps its own).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClockReply {
    pub to: NodeId,
    pub seq: u32,
    /// The ask's `t1`.
    pub t1: Time,
    /// `t2`, the ask taken at, on the plant's clock.
    pub t2: Time,
    /// `t3`, this reply sent at, on the plant's clock.
    pub t3: Time,
}

impl ClockAsk {
    /// The channel that carries an ask of `from`: the observer's or the controller's.
    pub fn channel(&self) -> Channel {
        match self.from {
            NodeId::Controller => Channel::ClockController,
            _ => Channel::ClockObserver,
        }
    }

    /// The plant's answer, taken at `t2` and sent at `t3`.
    pub fn answer(&self, t2: Time, t3: Time) -> ClockReply {
        ClockReply { to: self.from, seq: self.seq, t1: self.t1, t2, t3 }
    }
}

/// Rounds of the check at the start; the one of least round trip is kept.
pub const START_ROUNDS: u32 = 8;
/// A round during the run every this many ns.
pub const EVERY: u64 = 2_000_000_000;
/// An ask not answered within this many ns is given up (and counted); the next one goes out.
pub const ASK_TIMEOUT: u64 = 500_000_000;
/// The default of `--clock-budget-ms`.
pub const DEFAULT_BUDGET_MS: f64 = 1.0;

/// One round: the node's clock's offset from the plant's, and the round trip.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Sample {
    /// The node's clock less the plant's, in ns (positive: the node is ahead).
    pub offset_ns: i64,
    pub rtt_ns: u64,
}

impl Sample {
    /// The round of the four timestamps.
    pub fn of(t1: Time, t2: Time, t3: Time, t4: Time) -> Self {
        let (t1, t2, t3, t4) = (t1 as i128, t2 as i128, t3 as i128, t4 as i128);
        let offset = ((t1 - t2) + (t4 - t3)) / 2;
        let rtt = (t4 - t1) - (t3 - t2);
        Self {
            offset_ns: offset.clamp(i64::MIN as i128, i64::MAX as i128) as i64,
            rtt_ns: rtt.clamp(0, u64::MAX as i128) as u64,
        }
    }

    /// Whether the clock is off by more than `budget_ns` for certain: the measured offset exceeds
    /// it by more than the round's uncertainty, half its round trip.
    pub fn beyond(&self, budget_ns: u64) -> bool {
        self.offset_ns.unsigned_abs() > budget_ns.saturating_add(self.rtt_ns / 2)
    }
}

impl std::fmt::Display for Sample {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:+.3} ms (round trip {:.3} ms)", self.offset_ns as f64 / 1e6, self.rtt_ns as f64 / 1e6)
    }
}

/// What a node's clock checks found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClockCheck {
    /// `--clock-budget-ms`, in ns.
    pub budget_ns: u64,
    /// The check at the start: the round of least round trip.
    pub start: Option<Sample>,
    /// Rounds during the run.
    pub samples: u64,
    /// Of them, those [`Sample::beyond`] the budget.
    pub beyond_budget: u64,
    /// The round of the largest offset (either sign) during the run.
    pub worst: Option<Sample>,
    /// The largest round trip during the run, in ns.
    pub rtt_max_ns: u64,
    /// Asks given up unanswered ([`ASK_TIMEOUT`]).
    pub unanswered: u64,
}

/// The asking node's side: which ask is due, and what the replies say.
#[derive(Debug, Clone)]
pub struct ClockClient {
    node: NodeId,
    seq: u32,
    /// The ask out and when (`t1`).
    pending: Option<(u32, Time)>,
    /// Rounds of the start check done.
    rounds: u32,
    /// The next round during the run, once the start check is done.
    next: Time,
    /// The newest round, told with the next ask ([`ClockAsk::last`]).
    last: Option<Sample>,
    pub check: ClockCheck,
}

impl ClockClient {
    pub fn new(node: NodeId, budget_ns: u64) -> Self {
        Self {
            node,
            seq: 0,
            pending: None,
            rounds: 0,
            next: 0,
            last: None,
            check: ClockCheck {
                budget_ns,
                start: None,
                samples: 0,
                beyond_budget: 0,
                worst: None,
                rtt_max_ns: 0,
                unanswered: 0,
            },
        }
    }

    /// Whether the start check is done.
    pub fn started(&self) -> bool {
        self.rounds >= START_ROUNDS
    }

    /// The ask to send at `now`, if one is due: at once during the start check, every
    /// [`EVERY`] after it, and whenever the one out has waited [`ASK_TIMEOUT`].
    pub fn poll_ask(&mut self, now: Time) -> Option<ClockAsk> {
        match self.pending {
            Some((_, t1)) if now.saturating_sub(t1) < ASK_TIMEOUT => return None,
            Some(_) => self.check.unanswered += 1,
            None if self.started() && now < self.next => return None,
            None => {}
        }
        self.seq = self.seq.wrapping_add(1);
        self.pending = Some((self.seq, now));
        Some(ClockAsk { from: self.node, seq: self.seq, t1: now, last: self.last })
    }

    /// A reply taken at `now` (`t4`): the round, if it answers the ask out.
    pub fn handle_reply(&mut self, now: Time, reply: &ClockReply) -> Option<Sample> {
        let (seq, t1) = self.pending?;
        if reply.to != self.node || reply.seq != seq || reply.t1 != t1 {
            return None;
        }
        self.pending = None;
        let s = Sample::of(t1, reply.t2, reply.t3, now);
        let started = self.started();
        let c = &mut self.check;
        if !started {
            self.rounds += 1;
            if c.start.is_none_or(|b| s.rtt_ns < b.rtt_ns) {
                c.start = Some(s);
            }
        } else {
            c.samples += 1;
            c.beyond_budget += u64::from(s.beyond(c.budget_ns));
            if c.worst.is_none_or(|w| s.offset_ns.unsigned_abs() > w.offset_ns.unsigned_abs()) {
                c.worst = Some(s);
            }
            c.rtt_max_ns = c.rtt_max_ns.max(s.rtt_ns);
        }
        self.next = now.saturating_add(EVERY);
        self.last = Some(s);
        Some(s)
    }

    /// Once the start check is done: why the node may not run, if its clock is beyond the
    /// budget.
    pub fn refusal(&self) -> Option<String> {
        let s = self.check.start.filter(|s| s.beyond(self.check.budget_ns))?;
        Some(format!(
            "the {}'s clock is {s} off the plant's, beyond --clock-budget-ms {}: synchronise the hosts' clocks (NTP, PTP) or raise the budget",
            self.node.name(),
            self.check.budget_ns as f64 / 1e6
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn four_timestamps_give_the_offset_and_round_trip() {
        // The node is 5 ms ahead; 100 us out, 300 us back, the plant takes 50 us.
        let ahead = 5_000_000;
        let (t1, t2) = (1_000_000_000 + ahead, 1_000_100_000);
        let t3 = t2 + 50_000;
        let t4 = t3 + 300_000 + ahead;
        let s = Sample::of(t1, t2, t3, t4);
        assert_eq!(s.rtt_ns, 400_000);
        // Off by half the asymmetry (100 us), within half the round trip.
        assert_eq!(s.offset_ns, ahead as i64 + 100_000);
        assert!(s.beyond(4_000_000) && !s.beyond(4_900_000));
        // Behind: the same, negative.
        assert_eq!(Sample::of(100, 1100, 1100, 200).offset_ns, -950);
    }

    #[test]
    fn the_start_keeps_the_round_of_least_round_trip_and_refuses_beyond_the_budget() {
        let mut c = ClockClient::new(NodeId::Observer, 1_000_000);
        let mut now = 10_000_000_000u64;
        // The node is 3 ms behind the plant; round trips of 1 ms but one of 0.1 ms.
        for round in 0..START_ROUNDS {
            let ask = c.poll_ask(now).expect("due at once in the start check");
            assert_eq!(c.poll_ask(now), None, "one ask out at a time");
            let rtt = if round == 3 { 100_000 } else { 1_000_000 };
            let t2 = ask.t1 + 3_000_000 + rtt / 2;
            now += rtt;
            let s = c.handle_reply(now, &ask.answer(t2, t2)).unwrap();
            assert_eq!(s.offset_ns, -3_000_000);
        }
        assert!(c.started());
        assert_eq!(c.check.start, Some(Sample { offset_ns: -3_000_000, rtt_ns: 100_000 }));
        let why = c.refusal().unwrap();
        assert!(why.contains("observer") && why.contains("-3.000 ms"), "{why}");
        // During the run: a round every EVERY, counted beyond the budget.
        assert_eq!(c.poll_ask(now + 1), None);
        let ask = c.poll_ask(now + EVERY).unwrap();
        let t2 = ask.t1 + 3_000_000;
        assert!(c.handle_reply(ask.t1 + 10, &ask.answer(t2, t2)).is_some());
        assert_eq!((c.check.samples, c.check.beyond_budget), (1, 1));
    }

    #[test]
    fn a_reply_to_another_node_or_ask_is_ignored_and_a_lost_ask_is_counted() {
        let mut c = ClockClient::new(NodeId::Controller, 1_000_000);
        let ask = c.poll_ask(100).unwrap();
        assert_eq!(ask.channel(), Channel::ClockController);
        let mut other = ask.answer(150, 150);
        other.to = NodeId::Observer;
        assert_eq!(c.handle_reply(200, &other), None);
        let mut stale = ask.answer(150, 150);
        stale.seq += 1;
        assert_eq!(c.handle_reply(200, &stale), None);
        let again = c.poll_ask(100 + ASK_TIMEOUT).unwrap();
        assert_eq!((again.seq, c.check.unanswered), (ask.seq + 1, 1));
        assert_eq!(c.handle_reply(200 + ASK_TIMEOUT, &ask.answer(150, 150)), None, "the old ask");
        let s = c.handle_reply(again.t1 + 100, &again.answer(again.t1 + 50, again.t1 + 50)).unwrap();
        assert_eq!(s, Sample { offset_ns: 0, rtt_ns: 100 });
        assert_eq!(c.refusal(), None);
    }

    #[test]
    fn each_ask_tells_the_round_before_it() {
        let mut c = ClockClient::new(NodeId::Observer, 1_000_000);
        let first = c.poll_ask(1_000).unwrap();
        assert_eq!(first.last, None, "no round yet");
        let s = c.handle_reply(1_400, &first.answer(1_100, 1_200)).unwrap();
        let second = c.poll_ask(1_500).unwrap();
        assert_eq!(second.last, Some(s));
        assert_eq!(s, Sample::of(1_000, 1_100, 1_200, 1_400));
    }
}
