//! The messages the three nodes exchange, one type per [`Channel`].

use serde::{Deserialize, Serialize};

pub use crate::topology::Channel;

/// `y(k)`, plant to observer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Output {
    pub k: u64,
    pub y: f64,
}

/// The event message `(k, xhat(k), chi(k))`, observer to controller, sent only at events.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    pub k: u64,
    /// `xhat(k)`, `n` values.
    pub xhat: Vec<f64>,
    /// `chi(k) = [z1(k), .., z1(k-n+1)]`, `n` values.
    pub chi: Vec<f64>,
}

/// `(k, u(k), w(k+1))`, controller to plant and observer. `w_next` is `|Wa(k+1-n)|^2`, the
/// `w` of the trigger (67) at `k + 1` under the networked pattern.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Control {
    pub k: u64,
    pub u: f64,
    pub w_next: f64,
}

/// Lock-step only: the simulation clock's tick for step `k`, sent by the sensor side once it
/// has decided `k` ([`Channel::SimClock`]). `event` says whether an event of step `k` was sent,
/// so that the controller acts on `k` once it has both, whatever order they arrive in: the
/// knowledge that a shared wall clock gives the controller in real time ("the instant has
/// passed"), made deterministic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Tick {
    pub k: u64,
    pub event: bool,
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

/// A message of any channel.
#[derive(Debug, Clone, PartialEq)]
pub enum Msg {
    Output(Output),
    Event(Event),
    Control(Control),
    Tick(Tick),
    Start(Start),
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
        }
    }
}
