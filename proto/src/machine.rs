//! What every node's state machine is, in the manner of quinn-proto's `Connection`: messages
//! and timeouts in, frames (as messages) and the next timeout out, no clock and no I/O. A shell
//! (a process over a transport, or the in-process simulator) moves the messages.
//!
//! Call order: [`Machine::start`] once, then any number of [`Machine::handle_message`] and
//! [`Machine::handle_timeout`] in any order; after each, drain [`Machine::poll_transmit`] and
//! look at [`Machine::status`] and [`Machine::poll_timeout`]. Inputs after the machine has
//! ended are ignored.
//!
//! Messages cross the interface by reference, both ways, so that once a run is under way no
//! message costs an allocation: a machine copies what it keeps of a message it is handed, and
//! keeps what it sends in its [`Outbox`], whose event buffers are reused.

use crate::clock::Clock;
use crate::message::{Event, Msg};
use crate::report::NodeReport;
use crate::topology::{Channel, NodeId};

/// A point in time: nanoseconds on a clock every node of the run shares (the shells use the
/// system's real-time clock; nodes on different hosts need synchronised clocks, NTP or PTP, as
/// any distributed sampled system does).
pub type Time = u64;

/// How a node keeps time; the same for every node of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pace {
    pub clock: Clock,
    /// `T`, the sampling period (real time), in ns.
    pub period: u64,
    /// Real time: the controller acts on step `k` at `t0 + k T + offset`; an event of step `k`
    /// that arrives later is late. In ns, below `period`.
    pub offset: u64,
    /// A peer silent for this long (when it owes a message) is lost, in ns.
    pub peer_timeout: u64,
}

impl Pace {
    /// Lock-step with the given peer timeout.
    pub fn lockstep(peer_timeout: u64) -> Self {
        Self { clock: Clock::Lockstep, period: 0, offset: 0, peer_timeout }
    }
}

/// Why a node stopped early.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Fault {
    #[error("{peer} is not answering: no {channel} message for step {step} within {:.1?}", std::time::Duration::from_nanos(*waited))]
    PeerLost { peer: NodeId, channel: Channel, step: u64, waited: u64 },
    #[error("{peer} is out of step: expected its {channel} message for step {want}, got step {got}")]
    OutOfStep { peer: NodeId, channel: Channel, want: u64, got: u64 },
    #[error("diverged at step {k}: {signal} = {value}")]
    Diverged { k: u64, signal: String, value: f64 },
    /// A plant model of the caller's (`plant_node::Dynamics`: one written in Python) failed.
    #[error("the plant model failed at step {k}: {reason}")]
    Plant { k: u64, reason: String },
}

/// Where a machine is.
#[derive(Debug, Clone, PartialEq)]
pub enum Status {
    Running,
    /// Every step done, the run's last message taken.
    Done,
    Failed(Fault),
}

impl Status {
    /// Still running (a test of the variant alone: no fault is compared).
    pub fn is_running(&self) -> bool {
        matches!(self, Status::Running)
    }
}

/// A node's state machine.
pub trait Machine {
    /// Which node this is.
    fn node(&self) -> NodeId;
    /// Every peer is connected; the run starts at `now`.
    fn start(&mut self, now: Time);
    /// A well-formed message arrived at `now` on one of the node's channels.
    fn handle_message(&mut self, now: Time, msg: &Msg);
    /// `now` has reached (or passed) the instant [`Machine::poll_timeout`] gave.
    fn handle_timeout(&mut self, now: Time);
    /// The next message to send, if any; it stays the machine's (valid until the next call).
    fn poll_transmit(&mut self) -> Option<&Msg>;
    /// When the machine wants [`Machine::handle_timeout`] at the latest, if at all.
    fn poll_timeout(&self) -> Option<Time>;
    fn status(&self) -> &Status;
    /// The node's account so far (the shell adds the transport's counts).
    fn report(&mut self) -> &mut NodeReport;
}

/// Asks the CPU to bring the cache lines of `x` toward its caches: a hint, which reads nothing
/// into the program and cannot fault (a fleet steps thousands of loops in turn, each loop's
/// state long out of the cache; its next loop's is asked for while it steps one). Does nothing
/// where no such instruction is known.
#[inline]
pub fn prefetch<T: ?Sized>(x: &T) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        let p = (x as *const T).cast::<i8>();
        let start = p.wrapping_sub(p as usize % 64);
        let lines = (p as usize % 64 + size_of_val(x)).div_ceil(64);
        for i in 0..lines {
            // SAFETY: a prefetch is a hint: it neither faults nor reads into the program,
            // whatever the address.
            unsafe { _mm_prefetch(start.wrapping_add(64 * i), _MM_HINT_T0) };
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = x;
}

/// `t + d`, saturating.
pub fn after(t: Time, d: u64) -> Time {
    t.saturating_add(d)
}

/// A machine's messages waiting to be sent, oldest first, and those handed out since the queue
/// was last empty. Without an allocation once warm: the queue keeps its capacity (grown one
/// message at a time: a node queues one or two a step), and the vectors of an event handed out
/// come back for the next one ([`Outbox::event`]). A message is moved once, into the queue;
/// [`Outbox::pop`] hands it out where it is.
#[derive(Debug, Default)]
pub struct Outbox {
    queue: Vec<Msg>,
    /// How many of `queue` [`Outbox::pop`] has handed out.
    next: usize,
    /// How many of `queue` are events.
    events: usize,
    /// Events sent, their buffers kept for the next: the boxes [`Msg::Event`] moves, kept as
    /// they are so that reusing one moves a pointer.
    #[expect(clippy::vec_box, reason = "the boxes of the messages sent, reused as they are")]
    spare: Vec<Box<Event>>,
}

impl Outbox {
    #[inline]
    pub fn push(&mut self, msg: Msg) {
        if self.queue.len() == self.queue.capacity() {
            self.queue.reserve_exact(1);
        }
        self.events += usize::from(matches!(msg, Msg::Event(_)));
        self.queue.push(msg);
    }

    /// An event to fill and [`Outbox::push`]: one sent before if there is one (its vectors keep
    /// their capacity), else a new one.
    pub fn event(&mut self) -> Box<Event> {
        self.spare.pop().unwrap_or_default()
    }

    /// The next message to send, if any ([`Machine::poll_transmit`]). Once all are handed out
    /// (`None`), the queue is emptied and the events' buffers kept.
    #[inline(always)]
    pub fn pop(&mut self) -> Option<&Msg> {
        if self.next < self.queue.len() {
            self.next += 1;
            return self.queue.get(self.next - 1);
        }
        if self.next > 0 {
            self.recycle();
        }
        None
    }

    /// Empties the queue, every message handed out, keeping the events' buffers (a queue without
    /// an event, most steps' outbox, is only cleared).
    #[inline(always)]
    fn recycle(&mut self) {
        if self.events > 0 {
            self.keep_events();
        } else {
            self.queue.clear();
        }
        self.next = 0;
    }

    /// Empties the queue into `spare`, its events' boxes kept.
    #[inline(never)]
    fn keep_events(&mut self) {
        self.events = 0;
        for msg in self.queue.drain(..) {
            if let Msg::Event(e) = msg {
                if self.spare.len() == self.spare.capacity() {
                    self.spare.reserve_exact(1);
                }
                self.spare.push(e);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::message::{Output, Tick};

    #[test]
    fn messages_come_out_in_the_order_pushed_and_an_event_s_buffers_come_back() {
        let mut outbox = Outbox::default();
        let mut e = outbox.event();
        e.xhat = vec![1.0; 7];
        outbox.push(Msg::Output(Output { k: 0, y: 1.0 }));
        outbox.push(Msg::Event(e));
        assert_eq!(outbox.pop(), Some(&Msg::Output(Output { k: 0, y: 1.0 })));
        outbox.push(Msg::Tick(Tick { k: 0, events: 1 }));
        assert!(matches!(outbox.pop(), Some(Msg::Event(_))));
        assert!(outbox.event().xhat.is_empty(), "not back before the queue is drained");
        assert_eq!(outbox.pop(), Some(&Msg::Tick(Tick { k: 0, events: 1 })));
        assert_eq!(outbox.pop(), None);
        assert_eq!(outbox.pop(), None);
        assert_eq!(outbox.event().xhat.capacity(), 7, "the event's vectors, back");
        outbox.push(Msg::Output(Output { k: 1, y: 2.0 }));
        assert_eq!(outbox.pop(), Some(&Msg::Output(Output { k: 1, y: 2.0 })));
        assert_eq!(outbox.pop(), None);
        assert_eq!(outbox.queue.capacity(), 3, "grown one at a time");
    }
}
