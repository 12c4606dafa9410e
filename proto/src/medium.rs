//! The scenario's shared medium (`[medium]`): how many event frames the medium that every loop
//! of a fleet shares carries (per step in lock-step, per second in real time), in what order it
//! grants them, and what becomes of a frame that does not fit. Absent, the medium is unlimited:
//! every loop's events go through as if on a link of its own. Read by `etcnet fleet` (lock-step,
//! in one process) and `etcnet run --loops` (as processes: [`Request`] and [`Grant`], or in real
//! time [`Slot`], are the messages between each loop's observer and the fleet's arbiter, [`Go`]
//! the arbiter's word to every node that the fleet is up, on the channels of
//! [`crate::topology::MediumChannel`]); the model is `transport::medium`, what the keys mean
//! `docs/FLEET.md`.
//!
//! ```toml
//! [medium]
//! capacity = 20            # event frames per step (lock-step), per second (real time)
//! protocol = "priority"    # or "round_robin"
//! overflow = "drop"        # or "delay"
//! ```

use serde::{Deserialize, Serialize};

/// The largest `capacity`, in frames per step or per second.
pub const MAX_CAPACITY: u64 = 1_000_000_000;

/// `[medium]`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MediumConfig {
    /// Event frames the medium carries over all loops, per step in lock-step, per second in
    /// real time; absent, unlimited.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub capacity: Option<u64>,
    #[serde(default)]
    pub protocol: Protocol,
    #[serde(default)]
    pub overflow: Overflow,
}

/// Who sends first when more frames wait than the medium carries.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    /// TDMA-like slots: the loops take turns in a fixed cyclic order, each step starting after
    /// the last loop served the step before, one frame a turn.
    #[default]
    RoundRobin,
    /// The loop whose trigger test exceeds its threshold by the largest margin first (the
    /// observer's `margin`), ties to the lower loop index; one frame a turn.
    Priority,
}

/// What becomes of a frame the medium has no room for at its step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Overflow {
    /// Discarded: try once (the try-once-discard of networked control).
    #[default]
    Drop,
    /// Held by the sender and offered again at the next step (oldest first).
    Delay,
}

impl std::fmt::Display for Protocol {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Protocol::RoundRobin => "round_robin",
            Protocol::Priority => "priority",
        })
    }
}

impl std::fmt::Display for Overflow {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Overflow::Drop => "drop",
            Overflow::Delay => "delay",
        })
    }
}

/// What the medium did with one loop's event frames: `offered = delivered + dropped + held`
/// (`held`: still waiting when the run ended); `delayed` counts frames held past their step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct MediumCount {
    pub offered: u64,
    pub delivered: u64,
    pub dropped: u64,
    pub delayed: u64,
    pub held: u64,
}

/// Observer to arbiter, once a step (lock-step): step `k` is decided, `waiting` event frames
/// wait at the loop's gate, and the observer's trigger margin is `margin` (`|xhat(k) -
/// xhat(k_s)|^2 - T` of (67), infinite before the first event), the priority protocol's key.
/// In real time, once an event frame, step `k`'s: `waiting` counts it and the frames the
/// observer holds for their slots; `margin` is NaN (no protocol orders real-time frames).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Request {
    pub k: u64,
    pub waiting: u32,
    pub margin: f64,
}

/// Arbiter to observer: at step `k` the loop may send `frames` of its waiting event frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Grant {
    pub k: u64,
    pub frames: u32,
}

/// Arbiter to observer in real time, for the event frame of step `k` it has just offered: sent
/// after `wait_ns` nanoseconds (0: at once) when the medium has room for it by then, or dropped
/// (`None`, `overflow = "drop"` and the medium busy).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Slot {
    pub k: u64,
    pub wait_ns: Option<u64>,
}

/// Arbiter to each loop's nodes, once: all `loops` loops of the fleet are connected; begin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Go {
    pub loops: u32,
}

impl MediumConfig {
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

/// The checks of `[medium]`, as [`crate::scenario::validate`] runs them: `(key, reason)` of the first failure.
pub fn validate(m: &MediumConfig) -> Result<(), (String, String)> {
    match m.capacity {
        Some(c) if !(1..=MAX_CAPACITY).contains(&c) => Err((
            "medium.capacity".into(),
            format!(
                "must be in [1, {MAX_CAPACITY}] frames per step, or per second in real time (leave it out for an unlimited medium), got {c}"
            ),
        )),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Scenario;
    use crate::scenario::testing::{load, refused_key};

    #[test]
    fn the_medium_is_unlimited_by_default_and_left_out_of_the_toml() {
        let s = load("paper_watch", &[]).unwrap();
        assert!(s.medium.is_default() && s.medium.capacity.is_none());
        assert!(!s.to_toml().contains("medium"));
    }

    #[test]
    fn every_key_is_usable_with_set_and_round_trips() {
        let s =
            load("paper_watch", &["medium.capacity=7", "medium.protocol=priority", "medium.overflow=delay"])
                .unwrap();
        assert_eq!(
            s.medium,
            MediumConfig { capacity: Some(7), protocol: Protocol::Priority, overflow: Overflow::Delay }
        );
        assert_eq!(Scenario::from_toml("copy", &s.to_toml(), &[]).unwrap(), s);
    }

    #[test]
    fn bad_settings_are_refused_naming_the_key() {
        let (key, reason) = refused_key("paper_watch", &["medium.capacity=0"]);
        assert_eq!(key, "medium.capacity");
        assert!(reason.contains("[1, "), "{reason}");
        assert_eq!(refused_key("paper_watch", &["medium.capacity=-3"]).0, "medium.capacity");
        let (key, reason) = refused_key("paper_watch", &["medium.protocol=csma"]);
        assert_eq!(key, "medium.protocol");
        assert!(reason.contains("csma") && reason.contains("round_robin"), "{reason}");
        assert_eq!(refused_key("paper_watch", &["medium.overflow=retry"]).0, "medium.overflow");
        assert!(refused_key("paper_watch", &["medium.slots=3"]).0.starts_with("medium"));
    }
}
