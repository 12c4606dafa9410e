//! How a node waits for its next frame ([`Wait`]), and how long the waits that poll spin.

use std::time::Duration;

/// [`Wait::BusyPoll`] spins this long per call, then yields the CPU between polls (on a
/// 2-core machine pure spinning could starve the very peer it waits for).
pub const BUSY_SPIN: Duration = Duration::from_micros(100);

/// How a node (or an iceoryx2 `Subscriber`) waits for its next frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wait {
    /// Sleep on the wake-up listeners (costs a kernel wake-up, frees the core).
    Blocking,
    /// Poll the queues: spin for [`BUSY_SPIN`], then poll with `yield_now` in between
    /// (lowest latency while it has a core of its own, burns it).
    BusyPoll,
    /// Poll for a budget, yielding between looks (so that a peer sharing the core runs), then sleep
    /// as [`Wait::Blocking`] does. The budget adapts between [`SPIN_MIN`] and [`SPIN_MAX`]: it
    /// grows toward twice any wait up to [`SPIN_MAX`], caught spinning or not (a peer that slept
    /// once is slow once), and halves after a longer one.
    Adaptive,
}

impl Wait {
    pub const ALL: [Wait; 3] = [Wait::Blocking, Wait::BusyPoll, Wait::Adaptive];
    /// The nodes' wait unless told otherwise: the fastest lock-step step on two cores and three
    /// nodes, and in real time, whose waits are long, a sleep after a spin of [`SPIN_MIN`]
    /// (`etcnet bench`, BENCHMARKS.md).
    pub const DEFAULT: Wait = Wait::Adaptive;

    pub fn as_str(self) -> &'static str {
        match self {
            Wait::Blocking => "blocking",
            Wait::BusyPoll => "busy-poll",
            Wait::Adaptive => "adaptive",
        }
    }
}

impl std::fmt::Display for Wait {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Wait {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Wait::ALL
            .into_iter()
            .find(|w| w.as_str() == s)
            .ok_or_else(|| format!("unknown wait `{s}` (expected blocking, busy-poll or adaptive)"))
    }
}

/// The shortest spin of [`Wait::Adaptive`].
pub const SPIN_MIN: Duration = Duration::from_micros(1);
/// The longest spin of [`Wait::Adaptive`]: a few times a kernel wake-up on this kind of machine
/// (4-40 us), so that a frame a sleeping peer is slow to send is still caught spinning.
pub const SPIN_MAX: Duration = Duration::from_micros(200);
