//! The sensor side of one step: the tracking error, its window, the trigger, the observer.

use nalgebra::DVector;
use proto::{Event, Scenario};

use crate::{Observer, Trigger};

/// Observer, trigger and the window `chi(k) = [z1(k), .., z1(k-n+1)]` (`z1(j) = 0` for `j < 0`).
#[derive(Debug, Clone)]
pub struct Sensor {
    scenario: Scenario,
    observer: Observer,
    trigger: Trigger,
    chi: DVector<f64>,
    /// The event message of the last event, rewritten at each.
    event: Event,
}

impl Sensor {
    pub fn new(s: &Scenario) -> Self {
        Self {
            scenario: s.clone(),
            observer: Observer::new(&s.observer),
            trigger: Trigger::new(&s.trigger).holding(&s.observer.xhat0),
            chi: DVector::zeros(s.n),
            event: Event { k: 0, xhat: s.observer.xhat0.clone(), chi: vec![0.0; s.n] },
        }
    }

    /// `xhat(k)`.
    pub fn estimate(&self) -> &DVector<f64> {
        self.observer.estimate()
    }

    /// The observer's `|Theta_i|`.
    pub fn observer_norms(&self) -> impl Iterator<Item = f64> + '_ {
        self.observer.weight_norms()
    }

    /// `y(k)` arrives: forms `z1(k) = y(k) - yd(k)` and shifts it into `chi(k)`. Returns `z1(k)`.
    pub fn measure(&mut self, k: u64, y: f64) -> f64 {
        let z1 = y - self.scenario.yd(k);
        let n = self.chi.len();
        for i in (1..n).rev() {
            self.chi[i] = self.chi[i - 1];
        }
        self.chi[0] = z1;
        z1
    }

    /// The trigger (67) at step `k` with `w(k)`; at an event, the message `(k, xhat(k), chi(k))`
    /// (the sensor's, rewritten at the next event: no allocation).
    pub fn decide(&mut self, k: u64, w: f64) -> Option<&Event> {
        let xhat = self.observer.estimate();
        if !self.trigger.decide(k, xhat, self.chi[0], w) {
            return None;
        }
        self.event.k = k;
        self.event.xhat.copy_from_slice(xhat.as_slice());
        self.event.chi.copy_from_slice(self.chi.as_slice());
        Some(&self.event)
    }

    /// The newest decision's trigger margin ([`Trigger::margin`]).
    pub fn margin(&self) -> f64 {
        self.trigger.margin()
    }

    /// The controller holds the event of step `ack` (`trigger.ack`, [`Trigger::acknowledge`]).
    pub fn acknowledge(&mut self, ack: Option<u64>) {
        self.trigger.acknowledge(ack);
    }

    /// The observer's step with `y(k)` and `u(k)`.
    pub fn learn(&mut self, y: f64, u: f64) {
        self.observer.step(y, u);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_window_holds_the_last_n_errors_newest_first() {
        let s = Scenario::load("third_order", &[]).unwrap();
        let mut sensor = Sensor::new(&s);
        let ys = [0.9, -0.2, 0.4, 1.1];
        let z: Vec<f64> = ys.iter().enumerate().map(|(k, &y)| sensor.measure(k as u64, y)).collect();
        for (k, &y) in ys.iter().enumerate() {
            assert_eq!(z[k], y - s.yd(k as u64));
        }
        let e = sensor.decide(3, 0.0).expect("the first decision is an event");
        assert_eq!(e.chi, vec![z[3], z[2], z[1]]);
        assert_eq!(e.k, 3);
    }

    #[test]
    fn before_n_steps_the_window_is_zero_padded() {
        let s = Scenario::load("paper", &[]).unwrap();
        let mut sensor = Sensor::new(&s);
        let z0 = sensor.measure(0, 1.0);
        let e = sensor.decide(0, 0.0).unwrap();
        assert_eq!(e.chi, vec![z0, 0.0]);
        assert_eq!(e.xhat, vec![0.0, 0.0]);
    }
}
