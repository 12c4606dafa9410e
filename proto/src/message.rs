//! The messages the three nodes exchange, one type per [`Channel`].

use serde::{Deserialize, Serialize};

pub use crate::clock_sync::{ClockAsk, ClockReply};
pub use crate::topology::Channel;

/// `y(k)`, plant to observer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Output {
    pub k: u64,
    pub y: f64,
}

/// The event message `(k, xhat(k), chi(k))`, observer to controller, sent only at events.
///
/// With a delay bound (`link.bound > 0`, `docs/DELAY.md`) it also carries the observer's
/// [`Model`] of step `k`, from which the controller predicts the estimate to the step it uses it
/// at; without one, `model` is `None` and the frame is byte for byte the event without it
/// (`crate::codec`).
#[derive(Debug, Default, PartialEq)]
pub struct Event {
    pub k: u64,
    /// `xhat(k)`, `n` values.
    pub xhat: Vec<f64>,
    /// `chi(k) = [z1(k), .., z1(k-n+1)]`, `n` values.
    pub chi: Vec<f64>,
    /// The observer's model at `k`, with a delay bound only.
    pub model: Option<Model>,
}

/// What the controller needs to run the observer's model (10) forward from an event of step
/// `k`, and to learn from what was measured: the weights `Theta_1(k) .. Theta_n(k)`
/// (concatenated, `observer.neurons[i]` values each); `lag`, how many steps late the newest
/// control message reached the observer (the controls the plant applies are that much older);
/// `age`, how many steps old the newest output the observer has measured is (`k - age` its
/// step; more than `k` if none), and `z1`, its tracking error `y - yd`.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Model {
    pub theta: Vec<f64>,
    pub lag: u64,
    pub age: u64,
    pub z1: f64,
}

/// Serialized as the struct of its fields, `model` only when present: bincode writes a struct's
/// fields one after the other, so an event without a model is the frame it always was.
impl Serialize for Event {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let mut st = s.serialize_struct("Event", 3 + usize::from(self.model.is_some()))?;
        st.serialize_field("k", &self.k)?;
        st.serialize_field("xhat", &self.xhat)?;
        st.serialize_field("chi", &self.chi)?;
        if let Some(m) = &self.model {
            st.serialize_field("model", m)?;
        }
        st.end()
    }
}

/// `clone_from` reuses the vectors' buffers (the derived one would allocate new ones).
impl Clone for Event {
    fn clone(&self) -> Self {
        Self { k: self.k, xhat: self.xhat.clone(), chi: self.chi.clone(), model: self.model.clone() }
    }

    fn clone_from(&mut self, source: &Self) {
        self.k = source.k;
        self.xhat.clone_from(&source.xhat);
        self.chi.clone_from(&source.chi);
        match (&mut self.model, &source.model) {
            (Some(m), Some(from)) => {
                m.theta.clone_from(&from.theta);
                (m.lag, m.age, m.z1) = (from.lag, from.age, from.z1);
            }
            (m, from) => m.clone_from(from),
        }
    }
}

/// `(k, u(k), w(k+1), ack)`, controller to plant and observer. `w_next` is `|Wa(k+1-n)|^2`, the
/// `w` of the trigger (67) at `k + 1` under the networked pattern.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Control {
    pub k: u64,
    pub u: f64,
    pub w_next: f64,
    /// The step of the newest event the controller holds after step `k` (none before the first
    /// event reaches it): what `trigger.ack` measures `Delta` against (`docs/NETWORK.md`).
    pub ack: Option<u64>,
}

/// Lock-step only: the simulation clock's tick for step `k`, sent by the sensor side once it
/// has decided `k` ([`Channel::SimClock`]). `events` is the number of event frames the link
/// delivers to the controller at step `k` (sent before the tick): over a perfect link 1 if an
/// event of step `k` was sent, else 0; the link model (`transport::link`) sets it to what it
/// released, late frames included. The controller acts on `k` once it has the tick and that many
/// events, whatever order they arrive in: the knowledge that a shared wall clock gives the
/// controller in real time ("the instant has passed, and what has come has come"), made
/// deterministic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Tick {
    pub k: u64,
    pub events: u32,
}

/// Lock-step only: the frame of step `k` on a channel that has one every step ([`Channel::Output`],
/// [`Channel::Control`]) is not delivered at its step (lost, or held back by the link's delay).
/// The link model sends it in the frame's place, so that the receiver passes step `k` without it,
/// as the wall clock's instant passing tells it in real time. Simulation-clock pacing, counted
/// apart (`NodeReport::gaps`), never a frame of the link.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Gap {
    pub k: u64,
}

/// Real time only: the sampling instants `t0 + k T`, fixed by the plant at the start
/// ([`Channel::Start`]). Times are nanoseconds of the clock the run's nodes share (see
/// [`crate::machine::Time`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Start {
    /// `t0`, the instant of step 0.
    pub t0: u64,
    /// `T`, the sampling period.
    pub period: u64,
}

/// A node's last frame, sent by its shell as it ends, past any link model, to every peer it
/// has (`transport`: on each channel it publishes; over Zenoh to every peer): it ended normally
/// (`failed` is `None`) or failed, and why. A peer that takes a failed one ends at once naming
/// it; one that sees a node's process end without it takes the node for killed. No machine
/// sees it: it is the shells' word, as the clock checks are.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bye {
    pub node: crate::NodeId,
    pub failed: Option<String>,
}

impl Bye {
    /// The longest reason a bye carries, in bytes (a frame holds at most `codec::MAX_FRAME`).
    pub const MAX_REASON: usize = 1024;

    /// `node`'s bye: ended normally, or failed for `reason` (cut to [`Bye::MAX_REASON`]).
    pub fn new(node: crate::NodeId, reason: Option<&str>) -> Self {
        let cut = |r: &str| {
            let mut end = r.len().min(Self::MAX_REASON);
            while !r.is_char_boundary(end) {
                end -= 1;
            }
            r[..end].to_string()
        };
        Self { node, failed: reason.map(cut) }
    }
}

/// A message of any channel. The event, the one message whose size grows with the system order
/// and sent at events only, is boxed: a `Msg` moved through the nodes' queues stays small (48
/// bytes, against 104 with the event inline).
#[derive(Debug, Clone, PartialEq)]
pub enum Msg {
    Output(Output),
    Event(Box<Event>),
    Control(Control),
    Tick(Tick),
    Start(Start),
    /// A [`Gap`] on the data channel it came on.
    Gap(Channel, Gap),
    /// Real time, a node's shell to the plant's: a clock check ([`crate::clock_sync`]).
    ClockAsk(ClockAsk),
    ClockReply(ClockReply),
}

impl Msg {
    /// The channel that carries it.
    pub fn channel(&self) -> Channel {
        match self {
            Msg::Output(_) => Channel::Output,
            Msg::Event(_) => Channel::Event,
            Msg::Control(_) => Channel::Control,
            Msg::Tick(_) => Channel::SimClock,
            Msg::Start(_) => Channel::Start,
            Msg::Gap(c, _) => *c,
            Msg::ClockAsk(a) => a.channel(),
            Msg::ClockReply(_) => Channel::ClockReply,
        }
    }
}
