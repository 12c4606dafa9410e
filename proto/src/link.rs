//! The scenario's link model (`[link]`): per data channel, frame loss (Bernoulli, or
//! Gilbert-Elliott bursts) and delay, and the seed of the draws. Every key is optional and off by
//! default: a scenario without `[link]` runs over a perfect link. What the keys mean, and what
//! each node does about a lost or late frame, is `docs/NETWORK.md`; the model itself is
//! `transport::link`.
//!
//! ```toml
//! [link]
//! seed = 7
//! [link.event]
//! loss = 0.1                                    # Bernoulli (the good state's, with a burst)
//! burst = { p_gb = 0.05, p_bg = 0.5, loss = 0.8 } # Gilbert-Elliott
//! delay = 2                                     # steps
//! [link.control]
//! delay_ms = 3.5                                # real time only
//! ```
//!
//! `bound` is not the network's but the loop's: the largest delay, in steps, that the observer
//! and the controller compensate (`docs/DELAY.md`); by default the largest delay of the model.

use serde::{Deserialize, Serialize};

use crate::clock::Clock;
use crate::machine::Pace;
use crate::topology::Channel;

/// The largest `delay`, in steps: a sender holds up to this many frames per channel, and the
/// controller keeps `n + delay` action regressors for late events.
pub const MAX_DELAY: u64 = 1000;

/// The largest `delay_ms`: one minute.
pub const MAX_DELAY_MS: f64 = 60_000.0;

/// The largest `bound`, in steps: the observer keeps that many past steps (its state, output and
/// control), the controller three times that many (its regressors, costs and controls).
pub const MAX_BOUND: u64 = MAX_DELAY;

/// `[link]`: the seed and each data channel's model.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkConfig {
    /// The seed of every draw: channel `c` draws from its own ChaCha8 stream of this seed, so
    /// that channels do not perturb each other (`transport::link`). Any u64: TOML integers
    /// stop at `i64::MAX`, so a larger seed is written (and may be given) as a string of digits.
    #[serde(default, with = "seed")]
    pub seed: u64,
    /// Plant to observer, `y(k)`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub output: Option<ChannelLink>,
    /// Observer to controller, the events.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub event: Option<ChannelLink>,
    /// Controller to plant and observer, `u(k)` (one draw per frame: both get it or neither).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub control: Option<ChannelLink>,
    /// `D`, the largest delay in steps the loop compensates (`docs/DELAY.md`): a late output is
    /// replayed into the observer, a late event predicted to the step it is used at, a late
    /// datum learned at its own step, up to `D` steps late. Absent, the largest delay the
    /// channels are given ([`LinkConfig::bound`]); `0` is the paper's scheme.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bound: Option<u64>,
}

/// One channel's loss and delay.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChannelLink {
    /// The probability that a frame is lost, in `[0, 1]`; with a `burst`, in the good state.
    #[serde(default)]
    pub loss: f64,
    /// Gilbert-Elliott bursts: a good and a bad state, switching once per step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub burst: Option<Burst>,
    /// Whole steps a frame is held back: lock-step, a frame of step `j` goes out when the
    /// sender's frames of step `j + delay` do; real time, `delay` periods.
    #[serde(default)]
    pub delay: u64,
    /// Real time only: milliseconds a frame is held back, on top of `delay` periods.
    #[serde(default)]
    pub delay_ms: f64,
}

/// The Gilbert-Elliott chain: per step, good to bad with `p_gb`, bad to good with `p_bg`; a frame
/// in the bad state is lost with `loss` (in the good state with [`ChannelLink::loss`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Burst {
    pub p_gb: f64,
    pub p_bg: f64,
    pub loss: f64,
}

impl ChannelLink {
    /// Whether this channel may lose or hold back a frame.
    pub fn is_perfect(&self) -> bool {
        self.loss == 0.0
            && self.burst.as_ref().is_none_or(|b| b.loss == 0.0 || b.p_gb == 0.0)
            && self.delay == 0
            && self.delay_ms == 0.0
    }
}

impl LinkConfig {
    /// The model of `channel`, if it has one (only the data channels do).
    pub fn channel(&self, channel: Channel) -> Option<&ChannelLink> {
        match channel {
            Channel::Output => self.output.as_ref(),
            Channel::Event => self.event.as_ref(),
            Channel::Control => self.control.as_ref(),
            Channel::SimClock
            | Channel::Start
            | Channel::ClockObserver
            | Channel::ClockController
            | Channel::ClockReply => None,
        }
    }

    /// The model of `channel` if it may lose or hold back a frame.
    pub fn imperfect(&self, channel: Channel) -> Option<&ChannelLink> {
        self.channel(channel).filter(|l| !l.is_perfect())
    }

    /// Whether every channel is perfect: then nothing differs from a run without `[link]`.
    pub fn is_perfect(&self) -> bool {
        [Channel::Output, Channel::Event, Channel::Control].into_iter().all(|c| self.imperfect(c).is_none())
    }

    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// The channels that have a model, and their models.
    fn channels(&self) -> impl Iterator<Item = (Channel, &ChannelLink)> {
        [Channel::Output, Channel::Event, Channel::Control]
            .into_iter()
            .filter_map(|c| self.channel(c).map(|l| (c, l)))
    }

    /// `D` under `pace`: `bound` if given, else the largest delay of any channel in steps, and in
    /// real time (`delay` periods plus `delay_ms`, rounded up to periods) 2 more for the
    /// transport's own latency, if any channel is delayed at all; 0 without a delay.
    pub fn bound(&self, pace: &Pace) -> u64 {
        if let Some(b) = self.bound {
            return b;
        }
        let steps = |l: &ChannelLink| match pace.clock {
            Clock::Lockstep => l.delay,
            Clock::Realtime => {
                let ms = (l.delay_ms * 1e6 / pace.period.max(1) as f64).ceil() as u64;
                l.delay.saturating_add(ms)
            }
        };
        let most = self.channels().map(|(_, l)| steps(l)).max().unwrap_or(0);
        match pace.clock {
            Clock::Realtime if most > 0 => (most + 2).min(MAX_BOUND),
            _ => most,
        }
    }

    /// Real time, with a `bound` given: every channel's delay in periods (`delay` plus `delay_ms`
    /// rounded up to periods of `pace`) must be within it (in lock-step [`validate`] checks
    /// `delay`). The error is `(key, reason)`.
    pub fn check_bound(&self, pace: &Pace) -> Result<(), (String, String)> {
        let (Some(bound), Clock::Realtime) = (self.bound, pace.clock) else { return Ok(()) };
        let period = pace.period.max(1) as f64;
        for (c, l) in self.channels() {
            let periods = l.delay.saturating_add((l.delay_ms * 1e6 / period).ceil() as u64);
            if periods > bound {
                return Err((
                    format!("link.{c}.delay_ms"),
                    format!(
                        "link.{c}.delay = {} and delay_ms = {} make {periods} periods of {} ms, beyond link.bound = {bound}, the largest delay the loop compensates (raise link.bound, or leave it out: it defaults to the largest delay, plus 2)",
                        l.delay,
                        l.delay_ms,
                        period / 1e6
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Checks what depends on the clock, which a scenario does not know: `delay_ms` is a real-time
    /// delay and is refused in lock-step. The error is `(key, reason)`.
    pub fn check_clock(&self, clock: Clock) -> Result<(), (String, String)> {
        if clock == Clock::Realtime {
            return Ok(());
        }
        match self.channels().find(|(_, l)| l.delay_ms != 0.0) {
            Some((c, _)) => Err((
                format!("link.{c}.delay_ms"),
                format!(
                    "a delay in milliseconds applies in real time only (--clock realtime); in lock-step the delay is link.{c}.delay, in steps"
                ),
            )),
            None => Ok(()),
        }
    }
}

/// The checks of `[link]`, as [`crate::scenario::validate`] runs them: `(key, reason)` of the first failure.
pub fn validate(link: &LinkConfig) -> Result<(), (String, String)> {
    let probability = |key: String, p: f64| {
        if (0.0..=1.0).contains(&p) {
            Ok(())
        } else {
            Err((key, format!("must be a probability in [0, 1], got {p}")))
        }
    };
    for (c, l) in link.channels() {
        probability(format!("link.{c}.loss"), l.loss)?;
        if let Some(b) = &l.burst {
            probability(format!("link.{c}.burst.p_gb"), b.p_gb)?;
            probability(format!("link.{c}.burst.p_bg"), b.p_bg)?;
            probability(format!("link.{c}.burst.loss"), b.loss)?;
        }
        if l.delay > MAX_DELAY {
            return Err((
                format!("link.{c}.delay"),
                format!("must be in [0, {MAX_DELAY}] steps, got {}", l.delay),
            ));
        }
        if !(0.0..=MAX_DELAY_MS).contains(&l.delay_ms) {
            return Err((
                format!("link.{c}.delay_ms"),
                format!("must be in [0, {MAX_DELAY_MS}] ms, got {}", l.delay_ms),
            ));
        }
    }
    let Some(bound) = link.bound else { return Ok(()) };
    if bound > MAX_BOUND {
        return Err((
            "link.bound".into(),
            format!(
                "must be in [0, {MAX_BOUND}] steps (the observer keeps that many past steps, the controller three times that many), got {bound}"
            ),
        ));
    }
    match link.channels().find(|(_, l)| l.delay > bound) {
        Some((c, l)) => Err((
            format!("link.{c}.delay"),
            format!(
                "{} steps is beyond link.bound = {bound}, the largest delay the loop compensates (raise link.bound, or leave it out: it defaults to the largest delay)",
                l.delay
            ),
        )),
        None => Ok(()),
    }
}

/// A seed as TOML holds it: an integer up to `i64::MAX`, a string of digits above (a binary
/// format keeps the plain u64).
mod seed {
    use serde::{Deserializer, Serializer, de};

    pub fn serialize<S: Serializer>(seed: &u64, s: S) -> Result<S::Ok, S::Error> {
        match i64::try_from(*seed) {
            Ok(i) if s.is_human_readable() => s.serialize_i64(i),
            Err(_) if s.is_human_readable() => s.serialize_str(&seed.to_string()),
            _ => s.serialize_u64(*seed),
        }
    }

    struct Seed;

    impl de::Visitor<'_> for Seed {
        type Value = u64;

        fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            write!(f, "a seed in [0, {}] (above {}, a string of digits)", u64::MAX, i64::MAX)
        }
        fn visit_u64<E: de::Error>(self, v: u64) -> Result<u64, E> {
            Ok(v)
        }
        fn visit_i64<E: de::Error>(self, v: i64) -> Result<u64, E> {
            u64::try_from(v).map_err(|_| E::invalid_value(de::Unexpected::Signed(v), &self))
        }
        fn visit_str<E: de::Error>(self, v: &str) -> Result<u64, E> {
            v.parse().map_err(|_| E::invalid_value(de::Unexpected::Str(v), &self))
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<u64, D::Error> {
        if d.is_human_readable() { d.deserialize_any(Seed) } else { d.deserialize_u64(Seed) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Scenario;
    use crate::scenario::testing::{load, refused_key};

    #[test]
    fn the_link_is_off_by_default_and_left_out_of_the_toml() {
        for (name, _) in crate::scenario::BUILTIN {
            let s = Scenario::load(name, &[]).unwrap();
            assert!(s.link.is_default() && s.link.is_perfect(), "{name}");
            assert!(!s.to_toml().contains("link"), "{name}");
        }
    }

    #[test]
    fn any_u64_seed_is_taken_and_round_trips() {
        let s = load("paper", &["link.seed=18446744073709551615"]).unwrap();
        assert_eq!(s.link.seed, u64::MAX);
        let back = Scenario::from_toml("back", &s.to_toml(), &[]).unwrap();
        assert_eq!(back.link.seed, u64::MAX);
        assert_eq!(load("paper", &["link.seed=42"]).unwrap().to_toml().matches("seed = 42").count(), 1);
        assert_eq!(refused_key("paper", &["link.seed=-1"]).0, "link.seed");
        assert_eq!(refused_key("paper", &["link.seed=18446744073709551616"]).0, "link.seed");
    }

    #[test]
    fn every_key_is_usable_with_set_and_round_trips() {
        let s = load(
            "paper",
            &[
                "link.seed=42",
                "link.event.loss=0.1",
                "link.event.delay=3",
                "link.control.burst={p_gb=0.05, p_bg=0.5, loss=0.9}",
                "link.control.delay_ms=2.5",
                "link.output.loss=1",
            ],
        )
        .unwrap();
        assert_eq!(s.link.seed, 42);
        let e = s.link.channel(Channel::Event).unwrap();
        assert_eq!((e.loss, e.delay, e.burst.as_ref()), (0.1, 3, None));
        let c = s.link.imperfect(Channel::Control).unwrap();
        assert_eq!(c.burst, Some(Burst { p_gb: 0.05, p_bg: 0.5, loss: 0.9 }));
        assert_eq!(c.delay_ms, 2.5);
        assert_eq!(s.link.channel(Channel::Output).unwrap().loss, 1.0);
        assert_eq!(Scenario::from_toml("copy", &s.to_toml(), &[]).unwrap(), s);
        assert!(!s.link.is_perfect());
    }

    #[test]
    fn a_channel_without_loss_or_delay_is_perfect() {
        let s = load(
            "paper",
            &["link.seed=3", "link.event.loss=0", "link.control.burst={p_gb=0.5, p_bg=0.5, loss=0}"],
        )
        .unwrap();
        assert!(s.link.is_perfect());
        assert!(s.link.imperfect(Channel::Event).is_none());
        assert!(!load("paper", &["link.event.delay=1"]).unwrap().link.is_perfect());
    }

    #[test]
    fn bad_settings_are_refused_naming_the_key() {
        assert_eq!(refused_key("paper", &["link.event.loss=1.5"]).0, "link.event.loss");
        assert_eq!(refused_key("paper", &["link.control.loss=-0.1"]).0, "link.control.loss");
        assert_eq!(refused_key("paper", &["link.event.loss=nan"]).0, "link.event.loss");
        assert_eq!(
            refused_key("paper", &["link.event.burst={p_gb=2, p_bg=0.5, loss=1}"]).0,
            "link.event.burst.p_gb"
        );
        assert_eq!(refused_key("paper", &["link.event.burst={p_gb=0.1, p_bg=0.5}"]).0, "link.event.burst");
        let (key, reason) = refused_key("paper", &["link.event.delay=-1"]);
        assert_eq!(key, "link.event.delay", "{reason}");
        assert_eq!(refused_key("paper", &["link.event.delay=1001"]).0, "link.event.delay");
        assert_eq!(refused_key("paper", &["link.output.delay_ms=-2"]).0, "link.output.delay_ms");
        let (key, reason) = refused_key("paper", &["link.sim_clock.loss=0.1"]);
        assert!(key.starts_with("link"), "{key}");
        assert!(reason.contains("sim_clock") && reason.contains("event"), "{reason}");
        let (key, _) = refused_key("paper", &["link.event.jitter=1"]);
        assert!(key.starts_with("link.event"), "{key}");
    }

    #[test]
    fn a_bound_defaults_to_the_largest_delay_and_a_delay_beyond_it_is_refused() {
        let lockstep = Pace::lockstep(1);
        let rt = |period| Pace { clock: Clock::Realtime, period, offset: 0, peer_timeout: 1 };
        assert_eq!(load("paper", &[]).unwrap().link.bound(&rt(1_000_000)), 0, "no delay: the paper's scheme");
        let s = load("paper", &["link.event.delay=2", "link.output.delay=3"]).unwrap();
        assert_eq!(s.link.bound(&lockstep), 3);
        let s = load("paper", &["link.control.delay_ms=10.5"]).unwrap();
        assert_eq!(
            s.link.bound(&rt(5_000_000)),
            3 + 2,
            "10.5 ms is 3 periods of 5 ms, and 2 for the transport"
        );
        assert_eq!(s.link.bound(&lockstep), 0);
        assert_eq!(load("paper", &["link.bound=7"]).unwrap().link.bound(&lockstep), 7);
        assert_eq!(refused_key("paper", &["link.event.delay=4", "link.bound=3"]).0, "link.event.delay");
        assert_eq!(refused_key("paper", &["link.bound=1001"]).0, "link.bound");
        let s = load("paper", &["link.event.delay_ms=10", "link.bound=2"]).unwrap();
        assert_eq!(s.link.check_bound(&rt(5_000_000)), Ok(()));
        assert_eq!(s.link.check_bound(&rt(4_000_000)).unwrap_err().0, "link.event.delay_ms");
        assert_eq!(s.link.check_bound(&lockstep), Ok(()));
    }

    #[test]
    fn a_delay_in_milliseconds_is_refused_in_lock_step() {
        let s = load("paper", &["link.event.delay_ms=4"]).unwrap();
        assert_eq!(s.link.check_clock(Clock::Realtime), Ok(()));
        let (key, reason) = s.link.check_clock(Clock::Lockstep).unwrap_err();
        assert_eq!(key, "link.event.delay_ms");
        assert!(reason.contains("link.event.delay, in steps"), "{reason}");
        assert_eq!(load("paper", &["link.event.delay=4"]).unwrap().link.check_clock(Clock::Lockstep), Ok(()));
    }
}
