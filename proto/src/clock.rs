//! How the three processes keep time: in lock-step or on the wall clock.

use serde::{Deserialize, Serialize};

/// How the three processes keep time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Clock {
    /// Each node waits for the message it needs next: deterministic, as fast as the transport.
    Lockstep,
    /// The plant samples on the wall clock at the period; the others use whatever has arrived.
    Realtime,
}

impl std::str::FromStr for Clock {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "lockstep" => Ok(Clock::Lockstep),
            "realtime" => Ok(Clock::Realtime),
            _ => Err(format!("unknown clock `{s}` (expected lockstep or realtime)")),
        }
    }
}

impl Clock {
    /// Its name on the command line and in files: `lockstep` or `realtime`.
    pub fn as_str(self) -> &'static str {
        match self {
            Clock::Lockstep => "lockstep",
            Clock::Realtime => "realtime",
        }
    }
}

impl std::fmt::Display for Clock {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}
