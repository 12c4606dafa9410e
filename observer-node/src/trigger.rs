//! The event trigger (6), (67), and the laws beyond the paper that `docs/TRIGGERS.md` writes out:
//! the heartbeat `kmax`, the minimum inter-event time, the dynamic form of (67) and the
//! tracking-error watch; a second reading of (67)'s threshold, `gamma_term = "denominator"`; and
//! the loss-aware reference of `ack = true` (`docs/NETWORK.md`). With none of them configured this
//! is exactly (67).

use std::collections::VecDeque;

use nalgebra::DVector;
use proto::TriggerMode;
use proto::scenario::{GammaTerm, TriggerConfig};

/// What the trigger keeps of the last event: `k_s`, `xhat(k_s)` and `z1(k_s)`.
#[derive(Debug, Clone)]
struct Sent {
    k: u64,
    xhat: DVector<f64>,
    z1: f64,
}

/// With `ack`: at most this many events sent and not yet acknowledged are remembered (the oldest
/// is forgotten first; an acknowledgement of a forgotten one is ignored).
pub const MAX_UNACKED: usize = 4096;

/// The trigger's memory: the last event, for the dynamic form its internal variable `eta`, and
/// with `ack` what the controller is known to hold.
#[derive(Debug, Clone)]
pub struct Trigger {
    cfg: TriggerConfig,
    last: Option<Sent>,
    eta: f64,
    /// With `ack`: the newest acknowledged event, or what the controller holds before any
    /// ([`Trigger::holding`]).
    acked: Option<Sent>,
    /// With `ack`: the events sent since, not yet acknowledged, oldest first.
    unacked: VecDeque<Sent>,
    /// Events forgotten, their buffers kept for the next ones.
    spare: Vec<Sent>,
    /// Reused by each decision: `xhat(k) - xhat(k_s)` (sized at the first).
    delta: DVector<f64>,
    /// [`Trigger::margin`] of the newest decision.
    margin: f64,
}

impl Trigger {
    pub fn new(cfg: &TriggerConfig) -> Self {
        let eta = cfg.dynamic.as_ref().map_or(0.0, |d| d.eta0);
        Self {
            cfg: cfg.clone(),
            last: None,
            eta,
            acked: None,
            unacked: VecDeque::new(),
            spare: Vec::new(),
            delta: DVector::zeros(0),
            margin: f64::INFINITY,
        }
    }

    /// With `ack`: the estimate the controller holds before any event reaches it (`xhat(0)`,
    /// with `z1 = 0`), the reference until the first acknowledgement. Without it, the reference
    /// before the first acknowledgement is the last event sent.
    pub fn holding(mut self, xhat0: &[f64]) -> Self {
        self.acked = Some(Sent { k: 0, xhat: DVector::from_column_slice(xhat0), z1: 0.0 });
        self
    }

    /// With `ack`: the controller holds the event of step `ack` (from a control message). The
    /// trigger's reference becomes that event, if it is one sent since the last acknowledgement;
    /// anything else (none, an older or unknown step) changes nothing. Without `ack`, ignored.
    #[inline]
    pub fn acknowledge(&mut self, ack: Option<u64>) {
        if let Some(j) = ack.filter(|_| self.cfg.ack) {
            self.acknowledged(j);
        }
    }

    /// [`Trigger::acknowledge`] of step `j`, with `ack`.
    fn acknowledged(&mut self, j: u64) {
        while let Some(sent) = self.unacked.pop_front_if(|s| s.k <= j) {
            let forgotten = if sent.k == j { self.acked.replace(sent) } else { Some(sent) };
            self.spare.extend(forgotten);
        }
    }

    /// `(k, xhat, z1)` to remember, in the buffer of a forgotten event if there is one.
    fn remember(&mut self, k: u64, xhat: &[f64], z1: f64) -> Sent {
        match self.spare.pop() {
            Some(mut s) if s.xhat.len() == xhat.len() => {
                (s.k, s.z1) = (k, z1);
                s.xhat.copy_from_slice(xhat);
                s
            }
            _ => Sent { k, xhat: DVector::from_column_slice(xhat), z1 },
        }
    }

    /// The threshold `T` of the test on `Delta`: the right-hand side of (67),
    /// `(Gamma z1^2 + a) / (b w + c)`, or with `gamma_term = "denominator"` the reading
    /// `a / (b w + c + Gamma z1^2)`.
    pub fn threshold(&self, z1: f64, w: f64) -> f64 {
        let t = &self.cfg;
        match t.gamma_term {
            GammaTerm::Numerator => (t.gamma * z1 * z1 + t.a) / (t.b * w + t.c),
            GammaTerm::Denominator => t.a / (t.b * w + t.c + t.gamma * z1 * z1),
        }
    }

    /// `k_s`, the last event instant.
    pub fn last_event(&self) -> Option<u64> {
        self.last.as_ref().map(|s| s.k)
    }

    /// By how much the newest decision's test on `Delta` passed its threshold: (67) `D - T`, the
    /// dynamic form `-(eta + theta (sigma T - D))`; positive when the test fires, whatever else
    /// fired (the heartbeat, the watch, time-triggered mode) or held the event back (the minimum
    /// interval). Infinite before any event has a reference to measure `D` from (`k = 0`). The
    /// priority of a loop on a shared medium (`medium.protocol = "priority"`, `docs/FLEET.md`).
    pub fn margin(&self) -> f64 {
        self.margin
    }

    /// `eta(k)` of the dynamic form before the next decision (`eta(0)` before the first; 0 when
    /// the dynamic form is off).
    pub fn eta(&self) -> f64 {
        self.eta
    }

    /// Decides step `k`. An event fires at the first step, in time-triggered mode at every step,
    /// and otherwise when `k - k_s >= min_interval` (if given) and any of:
    /// - the test on `D = |xhat(k) - xhat(k_s)|^2` against `T` = [`Trigger::threshold`] (unless
    ///   `delta_test = false`): (67) `D > T`, or in the dynamic form `eta + theta (sigma T - D) < 0`;
    /// - the heartbeat `k - k_s >= kmax`;
    /// - the watch `|z1(k)| > level` or `|z1(k) - z1(k_s)| > change`.
    ///
    /// At an event `k_s := k` and `xhat(k)`, `z1(k)` are remembered. The dynamic form then steps
    /// `eta := lambda eta + sigma T - D`, with `D = 0` at an event (`Delta(k_s) = 0`, (6)).
    ///
    /// With `ack = true`, `xhat(k_s)` and `z1(k_s)` in `D` and the watch's change are those of
    /// the acknowledged event ([`Trigger::acknowledge`]) instead of the last sent; the heartbeat
    /// and the minimum interval still count from the last sent.
    pub fn decide(&mut self, k: u64, xhat: &[f64], z1: f64, w: f64) -> bool {
        let threshold = self.threshold(z1, w);
        let cfg = &self.cfg;
        // The event `Delta` and the watch's change are measured from: with `ack` the acknowledged
        // one (or the last sent, before anything is acknowledged and without
        // [`Trigger::holding`]), else the last sent.
        let reference = if cfg.ack { self.acked.as_ref().or(self.last.as_ref()) } else { self.last.as_ref() };
        if self.delta.len() != xhat.len() {
            self.delta = DVector::zeros(xhat.len());
        }
        let mut d = 0.0;
        self.margin = f64::INFINITY;
        if let (Some(_), Some(sent)) = (&self.last, reference) {
            self.delta.copy_from_slice(xhat);
            self.delta -= &sent.xhat;
            d = self.delta.norm_squared();
            self.margin = match &cfg.dynamic {
                None => d - threshold,
                Some(dy) => -(self.eta + dy.theta * (dy.sigma * threshold - d)),
            };
        }
        let fire = match (&self.last, reference) {
            (None, _) | (_, None) => true,
            (Some(_), _) if cfg.mode == TriggerMode::Time => true,
            (Some(last), Some(sent)) => {
                let since = k - last.k;
                let delta = cfg.delta_test
                    && match &cfg.dynamic {
                        None => d > threshold,
                        Some(dy) => self.eta + dy.theta * (dy.sigma * threshold - d) < 0.0,
                    };
                let heartbeat = cfg.kmax.is_some_and(|kmax| since >= kmax);
                let watch = cfg.track.as_ref().is_some_and(|t| {
                    t.level.is_some_and(|l| z1.abs() > l)
                        || t.change.is_some_and(|c| (z1 - sent.z1).abs() > c)
                });
                let allowed = cfg.min_interval.is_none_or(|m| since >= m);
                allowed && (delta || heartbeat || watch)
            }
        };
        if let Some(dy) = &cfg.dynamic {
            let d = if fire { 0.0 } else { d };
            self.eta = dy.lambda * self.eta + dy.sigma * threshold - d;
        }
        if fire {
            if self.cfg.ack {
                if self.unacked.len() == MAX_UNACKED {
                    self.spare.extend(self.unacked.pop_front());
                }
                let sent = self.remember(k, xhat, z1);
                self.unacked.push_back(sent);
            }
            let sent = self.remember(k, xhat, z1);
            let forgotten = self.last.replace(sent);
            self.spare.extend(forgotten);
        }
        fire
    }
}

#[cfg(test)]
mod tests_ack;

#[cfg(test)]
mod tests {
    use super::*;
    use proto::Scenario;
    use proto::scenario::{DynamicTrigger, TrackTrigger};

    fn trigger(kmax: Option<u64>) -> Trigger {
        let mut cfg = Scenario::load("paper", &[]).unwrap().trigger;
        cfg.kmax = kmax;
        Trigger::new(&cfg)
    }

    fn v(a: f64, b: f64) -> [f64; 2] {
        [a, b]
    }

    #[test]
    fn threshold_is_67() {
        let t = trigger(None);
        assert_eq!(t.threshold(0.5, 2.0), (2.85 * 0.25 + 0.0022) / (1.0 * 2.0 + 1.5));
    }

    #[test]
    fn first_step_always_fires() {
        let mut t = trigger(None);
        assert!(t.decide(0, &v(0.0, 0.0), 0.0, 0.0));
        assert_eq!(t.last_event(), Some(0));
    }

    #[test]
    fn the_margin_is_delta_less_the_threshold_whatever_fired() {
        let mut t = trigger(Some(2));
        t.decide(0, &v(0.0, 0.0), 0.0, 0.0);
        assert_eq!(t.margin(), f64::INFINITY);
        let threshold = t.threshold(0.1, 0.5);
        assert!(!t.decide(1, &v(0.01, 0.0), 0.1, 0.5));
        assert_eq!(t.margin(), 0.01f64.powi(2) - threshold);
        // The heartbeat fires with the test short of its threshold: the margin stays negative.
        assert!(t.decide(2, &v(0.01, 0.0), 0.1, 0.5));
        assert!(t.margin() < 0.0);
        assert!(t.decide(3, &v(1.0, 1.0), 0.1, 0.5));
        assert_eq!(t.margin(), (1.0f64 - 0.01).powi(2) + 1.0 - threshold);
        assert!(t.margin() > 0.0);
    }

    #[test]
    fn the_comparison_is_strict_at_the_boundary() {
        // Threshold with z1 = 0, w = 0 is a / c; choose a = c so that it is exactly 1.
        let mut cfg = Scenario::load("paper", &[]).unwrap().trigger;
        cfg.a = 1.5;
        let mut t = Trigger::new(&cfg);
        assert_eq!(t.threshold(0.0, 0.0), 1.0);
        t.decide(0, &v(0.0, 0.0), 0.0, 0.0);
        // |Delta|^2 = 1 exactly: no event.
        assert!(!t.decide(1, &v(1.0, 0.0), 0.0, 0.0));
        assert_eq!(t.last_event(), Some(0));
        // Just above: event, and Delta is then measured from the new estimate.
        let above = 1.0 + f64::EPSILON * 4.0;
        assert!(t.decide(2, &v(above, 0.0), 0.0, 0.0));
        assert_eq!(t.last_event(), Some(2));
        assert!(!t.decide(3, &v(above + 0.5, 0.0), 0.0, 0.0));
    }

    #[test]
    fn kmax_fires_exactly_kmax_steps_after_the_last_event() {
        let mut t = trigger(Some(3));
        let x = v(0.0, 0.0);
        let fired: Vec<bool> = (0..8).map(|k| t.decide(k, &x, 0.0, 0.0)).collect();
        assert_eq!(fired, [true, false, false, true, false, false, true, false]);
    }

    #[test]
    fn time_mode_fires_at_every_step() {
        let mut cfg = Scenario::load("paper", &[]).unwrap().trigger;
        cfg.mode = TriggerMode::Time;
        let mut t = Trigger::new(&cfg);
        assert!((0..5).all(|k| t.decide(k, &v(0.0, 0.0), 0.0, 0.0)));
    }

    /// The paper's trigger with `Gamma = 0` and `a = c`: the threshold is 1 whenever `w = 0`.
    fn unit_threshold() -> TriggerConfig {
        let mut cfg = Scenario::load("paper", &[]).unwrap().trigger;
        cfg.gamma = 0.0;
        cfg.a = cfg.c;
        cfg
    }

    #[test]
    fn the_options_are_off_in_the_paper() {
        let cfg = Scenario::load("paper", &[]).unwrap().trigger;
        assert!(cfg.delta_test);
        assert_eq!((cfg.min_interval, &cfg.dynamic, &cfg.track), (None, &None, &None));
        assert_eq!(cfg.gamma_term, GammaTerm::Numerator);
        assert!(!cfg.ack);
        assert_eq!(Trigger::new(&cfg).eta(), 0.0);
    }

    #[test]
    fn min_interval_blocks_every_condition_until_exactly_min_interval_steps() {
        // A watch at level 0 and a huge Delta would fire at every step; min_interval = 3 holds
        // them back until k - k_s = 3 exactly.
        let mut cfg = unit_threshold();
        cfg.min_interval = Some(3);
        cfg.track = Some(TrackTrigger { level: Some(0.0), change: None });
        let mut t = Trigger::new(&cfg);
        let fired: Vec<bool> = (0..8).map(|k| t.decide(k, &v(k as f64 * 10.0, 0.0), 1.0, 0.0)).collect();
        assert_eq!(fired, [true, false, false, true, false, false, true, false]);
        // With kmax = min_interval the heartbeat fires exactly then, even with nothing else.
        let mut cfg = unit_threshold();
        cfg.min_interval = Some(2);
        cfg.kmax = Some(2);
        let mut t = Trigger::new(&cfg);
        let fired: Vec<bool> = (0..5).map(|k| t.decide(k, &v(0.0, 0.0), 0.0, 0.0)).collect();
        assert_eq!(fired, [true, false, true, false, true]);
    }

    #[test]
    fn the_dynamic_form_fires_exactly_when_eta_plus_theta_margin_goes_negative() {
        // T = 1 throughout (z1 = 0, w = 0); lambda = 1/2, sigma = 1/2, theta = 2, eta(0) = 1.
        // The test eta + 2 (1/2 - D) < 0 is D > 1/2 + eta/2. Every number below is exact in f64.
        let mut cfg = unit_threshold();
        cfg.dynamic = Some(DynamicTrigger { lambda: 0.5, sigma: 0.5, theta: 2.0, eta0: 1.0 });
        let mut t = Trigger::new(&cfg);
        assert_eq!(t.eta(), 1.0);
        assert!(t.decide(0, &v(0.0, 0.0), 0.0, 0.0));
        // At the event D = 0: eta(1) = 1/2 * 1 + 1/2 * 1 = 1.
        assert_eq!(t.eta(), 1.0);
        // k = 1, D = 1: 1 + 2 (1/2 - 1) = 0, not < 0, so no event although D > sigma T.
        assert!(!t.decide(1, &v(1.0, 0.0), 0.0, 0.0));
        // eta(2) = 1/2 + 1/2 - 1 = 0: the budget is spent.
        assert_eq!(t.eta(), 0.0);
        // k = 2, D = 1/2 exactly: 0 + 2 (1/2 - 1/2) = 0, no event; eta(3) = 0.
        assert!(!t.decide(2, &v(0.5, 0.5), 0.0, 0.0));
        assert_eq!(t.eta(), 0.0);
        // k = 3, D just above 1/2: event, and eta(4) = 0 + 1/2 - 0.
        let above = 0.5 + 2f64.powi(-20);
        assert!(t.decide(3, &v(0.5, above), 0.0, 0.0));
        assert_eq!(t.last_event(), Some(3));
        assert_eq!(t.eta(), 0.5);
        // Delta is measured from the new estimate: D = 0, no event; eta(5) = 1/4 + 1/2.
        assert!(!t.decide(4, &v(0.5, above), 0.0, 0.0));
        assert_eq!(t.eta(), 0.75);
    }

    #[test]
    fn the_watch_fires_just_past_its_level() {
        let mut cfg = unit_threshold();
        cfg.delta_test = false;
        cfg.track = Some(TrackTrigger { level: Some(0.5), change: None });
        let mut t = Trigger::new(&cfg);
        let x = v(0.0, 0.0);
        assert!(t.decide(0, &x, 0.0, 0.0));
        let above = 0.5 + f64::EPSILON;
        let fired: Vec<bool> =
            [0.5, -0.5, above, -above, 0.25].iter().zip(1..).map(|(&z, k)| t.decide(k, &x, z, 0.0)).collect();
        assert_eq!(fired, [false, false, true, true, false]);
        // With the test on Delta off, a huge Delta alone fires nothing.
        assert!(!t.decide(6, &v(1e3, 1e3), 0.0, 0.0));
    }

    #[test]
    fn the_watch_fires_just_past_a_change_since_the_last_event() {
        let mut cfg = unit_threshold();
        cfg.delta_test = false;
        cfg.track = Some(TrackTrigger { level: None, change: Some(0.25) });
        let mut t = Trigger::new(&cfg);
        let x = v(0.0, 0.0);
        assert!(t.decide(0, &x, 0.125, 0.0));
        // |z1 - z1(k_s)| = 0.25 exactly, either way: no event.
        assert!(!t.decide(1, &x, 0.375, 0.0));
        assert!(!t.decide(2, &x, -0.125, 0.0));
        // Just past: event, and z1(k_s) becomes 0.375 + 2^-40.
        let z3 = 0.375 + 2f64.powi(-40);
        assert!(t.decide(3, &x, z3, 0.0));
        assert!(!t.decide(4, &x, 0.125 + 2f64.powi(-40), 0.0));
        assert!(t.decide(5, &x, 0.125, 0.0));
    }

    #[test]
    fn the_watch_and_the_delta_test_combine_by_or() {
        let mut cfg = unit_threshold();
        cfg.track = Some(TrackTrigger { level: Some(0.5), change: None });
        let mut t = Trigger::new(&cfg);
        assert!(t.decide(0, &v(0.0, 0.0), 0.0, 0.0));
        assert!(!t.decide(1, &v(1.0, 0.0), 0.5, 0.0));
        assert!(t.decide(2, &v(1.0, 0.0), 0.75, 0.0), "the watch");
        assert!(t.decide(3, &v(2.5, 0.0), 0.0, 0.0), "the test on Delta");
    }

    /// `Gamma = 1`, `a = 3`, `b = c = 1` in the reading `gamma_term = "denominator"`: at `z1 = 1`,
    /// `w = 1` the threshold is `3 / (1 + 1 + 1) = 1`, and `(1 + 3) / (1 + 1) = 2` in (67).
    fn denominator() -> TriggerConfig {
        let mut cfg =
            Scenario::load("paper", &["trigger.gamma_term=denominator".parse().unwrap()]).unwrap().trigger;
        (cfg.gamma, cfg.a, cfg.b, cfg.c) = (1.0, 3.0, 1.0, 1.0);
        cfg
    }

    #[test]
    fn the_denominator_reading_puts_gamma_z1_squared_under_a() {
        let mut cfg = denominator();
        assert_eq!(Trigger::new(&cfg).threshold(1.0, 1.0), 1.0);
        assert_eq!(Trigger::new(&cfg).threshold(2.0, 0.5), 3.0 / 5.5);
        cfg.gamma_term = GammaTerm::Numerator;
        assert_eq!(Trigger::new(&cfg).threshold(1.0, 1.0), 2.0);
        // At z1 = 0 the two readings are the same threshold a / (b w + c).
        let numerator = Trigger::new(&cfg).threshold(0.0, 1.0);
        assert_eq!((numerator, Trigger::new(&denominator()).threshold(0.0, 1.0)), (1.5, 1.5));
    }

    #[test]
    fn the_denominator_reading_is_strict_at_the_boundary() {
        let mut t = Trigger::new(&denominator());
        assert!(t.decide(0, &v(0.0, 0.0), 1.0, 1.0));
        // |Delta|^2 = 1 = T exactly: no event.
        assert!(!t.decide(1, &v(1.0, 0.0), 1.0, 1.0));
        // Just above: event.
        let above = 1.0 + f64::EPSILON * 4.0;
        assert!(t.decide(2, &v(above, 0.0), 1.0, 1.0));
        assert_eq!(t.last_event(), Some(2));
    }

    #[test]
    fn a_larger_error_fires_in_the_denominator_reading_and_holds_back_in_67() {
        // The same |Delta|^2 = 1.44 after the event at k = 0, at z1 = 0 (T = 1.5 in both readings)
        // and at z1 = 1 (T = 1 in the denominator reading, 2 in (67)).
        let d = v(1.2, 0.0);
        let mut t = Trigger::new(&denominator());
        t.decide(0, &v(0.0, 0.0), 0.0, 1.0);
        assert!(!t.decide(1, &d, 0.0, 1.0));
        assert!(t.decide(2, &d, 1.0, 1.0));
        let mut cfg = denominator();
        cfg.gamma_term = GammaTerm::Numerator;
        let mut t = Trigger::new(&cfg);
        t.decide(0, &v(0.0, 0.0), 0.0, 1.0);
        assert!(!t.decide(1, &d, 0.0, 1.0));
        assert!(!t.decide(2, &d, 1.0, 1.0));
    }

    #[test]
    fn a_larger_w_lowers_the_threshold() {
        let t = trigger(None);
        assert!(t.threshold(0.1, 10.0) < t.threshold(0.1, 0.0));
    }
}
