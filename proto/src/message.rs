//! The messages the three nodes exchange, one type per channel.

use serde::{Deserialize, Serialize};

/// A channel of the three-process system: one iceoryx2 publish-subscribe service each.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Channel {
    /// Plant to observer: `y(k)`, every step (the sensor is at the plant).
    Output,
    /// Observer to controller: `(k, xhat(k), chi(k))`, only at events.
    Event,
    /// Controller to plant and observer: `(k, u(k), w(k+1))`, every step.
    Control,
    /// Observer to controller: "step `k` is decided". The stand-in for a sampling clock shared
    /// by sensor and controller: it tells the controller that no event is coming for `k`. It
    /// carries nothing else and is counted apart from the event channel.
    Clock,
}

impl Channel {
    pub const ALL: [Channel; 4] = [Channel::Output, Channel::Event, Channel::Control, Channel::Clock];

    /// The service name, below the run's own prefix.
    pub fn service(self) -> &'static str {
        match self {
            Channel::Output => "output",
            Channel::Event => "event",
            Channel::Control => "control",
            Channel::Clock => "clock",
        }
    }

    /// How many subscribers the channel has.
    pub fn subscribers(self) -> usize {
        match self {
            Channel::Control => 2,
            _ => 1,
        }
    }
}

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

/// Step `k` is decided on the sensor side (see [`Channel::Clock`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Tick {
    pub k: u64,
}
