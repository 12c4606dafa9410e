//! The sensor side of one step: the tracking error, its window, the trigger, the observer; with
//! a delay bound `D`, the replay of a late output (`docs/DELAY.md`).

use std::collections::VecDeque;
use std::sync::Arc;

use nalgebra::DVector;
use proto::{Event, Model, Scenario};

use crate::observer::Snapshot;
use crate::{Observer, Trigger};

/// Observer, trigger and the window `chi(k) = [z1(k), .., z1(k-n+1)]` (`z1(j) = 0` for `j < 0`).
#[derive(Debug, Clone)]
pub struct Sensor {
    scenario: Arc<Scenario>,
    observer: Observer,
    trigger: Trigger,
    chi: DVector<f64>,
    /// The event message of the last event, rewritten at each.
    event: Event,
    /// `D`: how many steps late an output may be and still be replayed into the observer.
    bound: u64,
    /// The last `D` steps the observer took, oldest first (none without a bound).
    past: VecDeque<Past>,
    spare: Vec<Past>,
    /// The newest output measured: its step and `z1`.
    newest: Option<(u64, f64)>,
}

/// One step `k -> k+1` of the observer, as it was taken: the observer before it, `y(k)` if it
/// was measured (else the prediction stood in), and `u(k)`.
#[derive(Debug, Clone, Default)]
struct Past {
    k: u64,
    before: Snapshot,
    y: Option<f64>,
    u: f64,
}

/// What became of a late output ([`Sensor::late`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Late {
    /// Of the step before the current one, whose observer step is still to come: it is that
    /// step's `y` now, instead of the prediction.
    Pending,
    /// Of an earlier step within the bound: replayed into the observer.
    Replayed,
    /// Measured already, or older than the bound: of no use.
    Stale,
}

impl Sensor {
    /// Its observer's numbers toward the CPU's caches ([`proto::machine::prefetch`]).
    pub fn prefetch(&self) {
        self.observer.prefetch();
    }

    pub fn new(s: impl Into<Arc<Scenario>>) -> Self {
        Self::with_bound(s, 0)
    }

    /// A sensor that replays an output up to `bound` steps late (`D`, [`proto::link::LinkConfig::bound`]),
    /// and whose events carry its model ([`proto::Model`]) when `bound > 0`.
    pub fn with_bound(s: impl Into<Arc<Scenario>>, bound: u64) -> Self {
        let s: Arc<Scenario> = s.into();
        let observer = Observer::new(&s.observer);
        let model = (bound > 0).then(|| {
            let mut m = Model::default();
            observer.weights_into(&mut m.theta);
            m
        });
        Self {
            trigger: Trigger::new(&s.trigger).holding(&s.observer.xhat0),
            chi: DVector::zeros(s.n),
            event: Event { k: 0, xhat: s.observer.xhat0.clone(), chi: vec![0.0; s.n], model },
            observer,
            bound,
            past: VecDeque::new(),
            spare: Vec::new(),
            newest: None,
            scenario: s,
        }
    }

    /// `xhat(k)`.
    pub fn estimate(&self) -> &[f64] {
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
        self.event.xhat.copy_from_slice(xhat);
        self.event.chi.copy_from_slice(self.chi.as_slice());
        if let Some(m) = &mut self.event.model {
            self.observer.weights_into(&mut m.theta);
            (m.age, m.z1) = self.newest.map_or((k + 1, 0.0), |(j, z1)| (k - j, z1));
        }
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

    /// `z1(k)` of step `k` was measured (not predicted): the newest measurement, if it is newer.
    pub fn measured(&mut self, k: u64, z1: f64) {
        if self.newest.is_none_or(|(j, _)| j < k) {
            self.newest = Some((k, z1));
        }
    }

    /// The observer's step `k -> k+1` with `y(k)` if it was measured, else with the prediction
    /// `xhat1(k)` for it (no correction), and `u(k)`; with a bound, kept for a replay.
    pub fn learn_at(&mut self, k: u64, y: Option<f64>, u: f64) {
        if self.bound > 0 {
            let mut past = self.spare.pop().unwrap_or_default();
            self.observer.save(&mut past.before);
            (past.k, past.y, past.u) = (k, y, u);
            self.past.push_back(past);
            if self.past.len() as u64 > self.bound {
                self.spare.extend(self.past.pop_front());
            }
        }
        match y {
            Some(y) => self.observer.step(y, u),
            None => self.observer.predict(u),
        }
    }

    /// `y(j)` arrives late, when the window holds `z1` up to step `k - 1` (the next step to
    /// decide is `k`, and the observer's step `k-1 -> k` is still to come, with `pending`, the
    /// `y(k-1)` it will use). Within the bound (`k - j <= D`) it is used: `z1(j)` measured in
    /// the window, and, for `j < k - 1`, the observer replayed from its state of step `j` with
    /// `y(j)` and, after it, the outputs and controls it had, so that its estimate is what it
    /// would be had `y(j)` come on time; the window's predicted entries after `j` are the
    /// replayed predictions. Stale if `y(j)` was measured already or is older than the bound.
    pub fn late(&mut self, j: u64, y: f64, k: u64, pending: &mut Option<f64>) -> Late {
        let late = self.replay(j, y, k, pending);
        if late != Late::Stale {
            self.measured(j, y - self.scenario.yd(j));
        }
        late
    }

    fn replay(&mut self, j: u64, y: f64, k: u64, pending: &mut Option<f64>) -> Late {
        if self.bound == 0 || j >= k || k - j > self.bound {
            return Late::Stale;
        }
        if j + 1 == k {
            if pending.is_some() {
                return Late::Stale;
            }
            *pending = Some(y);
            self.rewindow(j, y, k, *pending);
            return Late::Pending;
        }
        let Some(i) = self.past.iter().position(|p| p.k == j) else { return Late::Stale };
        if self.past[i].y.is_some() {
            return Late::Stale;
        }
        self.past[i].y = Some(y);
        self.observer.restore(&self.past[i].before);
        for p in self.past.range_mut(i..) {
            self.observer.save(&mut p.before);
            match p.y {
                Some(y) => self.observer.step(y, p.u),
                None => self.observer.predict(p.u),
            }
        }
        self.rewindow(j, y, k, *pending);
        Late::Replayed
    }

    /// The window's entries of steps `j .. k-1` after `y(j)` came: `z1(j)` measured; each later
    /// step's measured if it was, else `xhat1 - yd` of the replayed observer (of step `k - 1`,
    /// whose `y` is `pending`, the estimate as it now stands).
    fn rewindow(&mut self, j: u64, y: f64, k: u64, pending: Option<f64>) {
        let n = self.chi.len() as u64;
        for i in j..k {
            let at = k - 1 - i;
            if at >= n {
                continue;
            }
            let predicted = if i == j {
                None
            } else if i + 1 == k {
                pending.is_none().then(|| self.observer.estimate()[0])
            } else {
                self.past.iter().find(|p| p.k == i).filter(|p| p.y.is_none()).map(|p| p.before.xhat1())
            };
            match (i == j, predicted) {
                (true, _) => self.chi[at as usize] = y - self.scenario.yd(i),
                (false, Some(x1)) => self.chi[at as usize] = x1 - self.scenario.yd(i),
                (false, None) => {}
            }
        }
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

    /// Steps `0..ks` of a sensor: `y(k)` from `ys` unless `late` says it comes at a later step
    /// (then the prediction stands in until it does), `u(k) = us[k]`. Returns the window and the
    /// estimate after step `ks - 1` is measured, and each step's late receipts.
    fn run(s: &Scenario, bound: u64, ys: &[f64], us: &[f64], late: &[(u64, u64)]) -> (Sensor, Vec<Late>) {
        let mut sensor = Sensor::with_bound(s, bound);
        let mut pending = None;
        let mut receipts = Vec::new();
        for k in 0..ys.len() as u64 {
            for &(j, at) in late {
                if at == k {
                    receipts.push(sensor.late(j, ys[j as usize], k, &mut pending));
                }
            }
            if k > 0 {
                sensor.learn_at(k - 1, pending, us[k as usize - 1]);
            }
            let on_time = !late.iter().any(|&(j, _)| j == k);
            let y = if on_time { ys[k as usize] } else { sensor.estimate()[0] };
            sensor.measure(k, y);
            pending = on_time.then_some(y);
        }
        (sensor, receipts)
    }

    const YS: [f64; 7] = [0.3, 0.25, 0.1, -0.05, 0.2, 0.4, 0.35];
    const US: [f64; 7] = [0.1, -0.2, 0.05, 0.3, -0.1, 0.0, 0.2];

    #[test]
    fn a_late_output_replayed_gives_the_estimate_and_window_of_it_on_time_bit_for_bit() {
        let s = Scenario::load("third_order", &[]).unwrap();
        let (on_time, _) = run(&s, 3, &YS, &US, &[]);
        // y(2) comes at step 5 (3 late), y(4) at step 5 (1 late, its observer step still to come).
        let (late, receipts) = run(&s, 3, &YS, &US, &[(2, 5), (4, 5)]);
        assert_eq!(receipts, [Late::Replayed, Late::Pending]);
        assert_eq!(late.estimate(), on_time.estimate());
        assert_eq!(late.chi, on_time.chi);
        assert_eq!(late.observer_norms().collect::<Vec<_>>(), on_time.observer_norms().collect::<Vec<_>>());
    }

    #[test]
    fn a_late_output_corrects_the_estimate_and_the_window_s_predictions_after_it() {
        let s = Scenario::load("third_order", &[]).unwrap();
        // y(2) and y(3) lost (never come) against y(2) late by 2 (at step 4) and y(3) lost.
        let (lost, _) = run(&s, 3, &YS[..6], &US, &[(2, 99), (3, 99)]);
        let (late, r) = run(&s, 3, &YS[..6], &US, &[(2, 4), (3, 99)]);
        assert_eq!(r, [Late::Replayed]);
        assert_ne!(late.estimate(), lost.estimate(), "the replay corrected the estimate");
        // The window after step 5: z1(5), z1(4) measured, z1(3) the replayed prediction.
        assert_eq!(late.chi[0], YS[5] - s.yd(5));
        assert_eq!(late.chi[1], YS[4] - s.yd(4));
        assert_ne!(late.chi[2], lost.chi[2]);
    }

    #[test]
    fn an_output_beyond_the_bound_measured_already_or_without_a_bound_is_stale() {
        let s = Scenario::load("paper", &[]).unwrap();
        let (_, r) = run(&s, 2, &YS, &US, &[(1, 4)]);
        assert_eq!(r, [Late::Stale], "3 late, bound 2");
        let (_, r) = run(&s, 0, &YS, &US, &[(1, 2)]);
        assert_eq!(r, [Late::Stale], "no bound: the paper's scheme");
        let mut sensor = Sensor::with_bound(&s, 3);
        sensor.measure(0, 0.3);
        let mut pending = Some(0.3);
        assert_eq!(sensor.late(0, 0.3, 1, &mut pending), Late::Stale, "y(0) was measured");
    }

    #[test]
    fn with_a_bound_an_event_carries_the_observer_s_weights() {
        let s = Scenario::load("paper", &[]).unwrap();
        let mut sensor = Sensor::with_bound(&s, 2);
        sensor.measure(0, 0.3);
        let e = sensor.decide(0, 0.0).unwrap().clone();
        let m = e.model.expect("a model with a bound");
        assert_eq!(m.theta.len(), s.observer.neurons.iter().sum::<usize>());
        assert!(Sensor::new(&s).decide(0, 0.0).unwrap().model.is_none());
    }
}
