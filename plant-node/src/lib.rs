//! The plant (1) as a sans-I/O state machine: `x(k+1) = f(x(k), u(k), d(k))`, `y(k) = x1(k)`.
//! Only `y` leaves the plant.

pub mod model;
pub mod node;

pub use node::PlantNode;

/// What the plant node steps: the plant (1) with a built-in model ([`Plant`]), or a model of
/// the caller's outside this crate (a plant written in Python, another simulator, a rig), which
/// may fail. The node calls [`Dynamics::output`] once per step, then reads
/// [`Dynamics::state`] for its rows, then [`Dynamics::step`].
pub trait Dynamics {
    /// `y(k)`, the current output.
    fn output(&mut self) -> Result<f64, String>;
    /// `x(k)`, `n` values, for the node's rows and its divergence check (a model that keeps its
    /// state to itself gives `y` and zeros).
    fn state(&self) -> &[f64];
    /// Applies `u(k)` to the state of step `k`, advancing it to `k + 1`.
    fn step(&mut self, k: u64, u: f64) -> Result<(), String>;
}

impl Dynamics for Plant {
    fn output(&mut self) -> Result<f64, String> {
        Ok(Plant::output(self))
    }

    fn state(&self) -> &[f64] {
        self.x.as_slice()
    }

    fn step(&mut self, _k: u64, u: f64) -> Result<(), String> {
        Plant::step(self, u);
        Ok(())
    }
}

use nalgebra::DVector;
use proto::Scenario;
use proto::scenario::PlantModel;

/// The plant's state and clock.
#[derive(Debug, Clone)]
pub struct Plant {
    model: PlantModel,
    disturbance: f64,
    x: DVector<f64>,
    /// Reused by each step: `x(k+1)`.
    next: DVector<f64>,
    k: u64,
}

impl Plant {
    /// The plant at `x(0)`, `k = 0`.
    pub fn new(s: &Scenario) -> Self {
        Self {
            model: s.plant.model,
            disturbance: s.plant.disturbance,
            x: DVector::from_column_slice(&s.plant.x0),
            next: DVector::zeros(s.plant.x0.len()),
            k: 0,
        }
    }

    /// `k`, the index of the current state.
    pub fn k(&self) -> u64 {
        self.k
    }

    /// `x(k)` (not measurable: for traces and tests only).
    pub fn state(&self) -> &DVector<f64> {
        &self.x
    }

    /// `y(k) = x1(k)`.
    pub fn output(&self) -> f64 {
        self.x[0]
    }

    /// `d(k) = D cos(0.01 k) cos(x1(k))`.
    pub fn disturbance(&self) -> f64 {
        self.disturbance * (0.01 * self.k as f64).cos() * self.x[0].cos()
    }

    /// Applies `u(k)`: `x(k+1) = f(x(k), u(k)) + [0, .., 0, d(k)]`, then `k += 1`.
    pub fn step(&mut self, u: f64) {
        let d = self.disturbance();
        model::f_into(self.model, &self.x, u, &mut self.next);
        let last = self.next.len() - 1;
        self.next[last] += d;
        std::mem::swap(&mut self.x, &mut self.next);
        self.k += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_paper_step_by_hand() {
        let mut s = Scenario::load("paper", &[]).unwrap();
        s.plant.x0 = vec![0.5, -0.4];
        let mut p = Plant::new(&s);
        assert_eq!(p.output(), 0.5);
        p.step(0.3);
        let (x1, x2, u) = (0.5_f64, -0.4_f64, 0.3_f64);
        let f1 = 0.2 * x1 * x1 * x2 / (1.0 + x1 * x1) + 0.5 * x2;
        let d = 0.01 * 1.0 * x1.cos();
        let f2 = x1 / (1.0 + x1 * x1 + x2 * x2) + u + 0.2 * u.sin() + d;
        assert!((p.state()[0] - f1).abs() < 1e-15);
        assert!((p.state()[1] - f2).abs() < 1e-15);
        assert_eq!(p.k(), 1);
    }

    #[test]
    fn disturbance_follows_the_clock() {
        let s = Scenario::load("paper", &[]).unwrap();
        let mut p = Plant::new(&s);
        for _ in 0..100 {
            p.step(0.0);
        }
        let want = 0.01 * (1.0_f64).cos() * p.state()[0].cos();
        assert!((p.disturbance() - want).abs() < 1e-15);
    }
}
