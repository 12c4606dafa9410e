//! The event trigger (6), (67).

use nalgebra::DVector;
use proto::TriggerMode;
use proto::scenario::TriggerConfig;

/// The trigger's memory: the last event instant `k_s` and the estimate sent then.
#[derive(Debug, Clone)]
pub struct Trigger {
    cfg: TriggerConfig,
    last: Option<(u64, DVector<f64>)>,
}

impl Trigger {
    pub fn new(cfg: &TriggerConfig) -> Self {
        Self { cfg: cfg.clone(), last: None }
    }

    /// The right-hand side of (67): `(Gamma z1^2 + a) / (b w + c)`.
    pub fn threshold(&self, z1: f64, w: f64) -> f64 {
        let t = &self.cfg;
        (t.gamma * z1 * z1 + t.a) / (t.b * w + t.c)
    }

    /// `k_s`, the last event instant.
    pub fn last_event(&self) -> Option<u64> {
        self.last.as_ref().map(|(k, _)| *k)
    }

    /// Decides step `k`: an event fires at the first step, in time-triggered mode at every step,
    /// when `|xhat(k) - xhat(k_s)|^2` exceeds the threshold strictly, or when `k - k_s >= kmax`.
    /// At an event `k_s := k` and `xhat(k)` is remembered.
    pub fn decide(&mut self, k: u64, xhat: &DVector<f64>, z1: f64, w: f64) -> bool {
        let fire = match &self.last {
            None => true,
            Some(_) if self.cfg.mode == TriggerMode::Time => true,
            Some((ks, sent)) => {
                (xhat - sent).norm_squared() > self.threshold(z1, w)
                    || self.cfg.kmax.is_some_and(|kmax| k - ks >= kmax)
            }
        };
        if fire {
            self.last = Some((k, xhat.clone()));
        }
        fire
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::Scenario;

    fn trigger(kmax: Option<u64>) -> Trigger {
        let mut cfg = Scenario::load("paper", &[]).unwrap().trigger;
        cfg.kmax = kmax;
        Trigger::new(&cfg)
    }

    fn v(a: f64, b: f64) -> DVector<f64> {
        DVector::from_vec(vec![a, b])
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

    #[test]
    fn a_larger_w_lowers_the_threshold() {
        let t = trigger(None);
        assert!(t.threshold(0.1, 10.0) < t.threshold(0.1, 0.0));
    }
}
