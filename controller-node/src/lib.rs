//! The controller as a sans-I/O state machine: critic (45), (56), action (51), (65), and the
//! zero-order hold of the last event's `xhat(k_s)`, `chi(k_s)`.
//!
//! Per step, in the spec's order: (1) the action weights `Wa(k)`; (2) `J(k) = Wc^T PhiC(chi(k_s))`;
//! (3) at an event the critic update; (4) `u(k) = Wa(k)^T PhiA([xhat(k_s), yd(k+n)])`;
//! (5) keep `PhiA(k)` and `J(k)` for step `k + n`.

pub mod node;

pub use node::ControllerNode;

use honn::Basis;
use nalgebra::DVector;
use proto::{Control, Event, Pattern, Scenario};

/// What one step produced.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The message to plant and observer.
    pub control: Control,
    /// `J(k)`, the critic's estimate of the long-term cost.
    pub j: f64,
}

/// Critic and action weights, their histories, and the held event.
#[derive(Debug, Clone)]
pub struct Controller {
    scenario: Scenario,
    pattern: Pattern,
    critic: Basis,
    action: Basis,
    /// `Wc`.
    wc: DVector<f64>,
    /// `Wa` by residue `k mod n`: before step `k` slot `k mod n` holds `Wa(k-n)`, after it `Wa(k)`.
    wa: Vec<DVector<f64>>,
    /// `PhiA(j)` by residue, for the update at `j + n`.
    phi_a: Vec<DVector<f64>>,
    /// `J(j)` by residue.
    j_at: Vec<f64>,
    /// Whether an event fired at `j`, by residue (the centralized pattern's due rule).
    fired: Vec<bool>,
    /// `J(k-1)`, with `J(-1) = 0`.
    j_prev: f64,
    /// `xhat(k_s)`, `chi(k_s)`: the zero-order hold.
    held: Event,
    /// Reused by each step: `PhiC(chi(k_s))` and the action's input `[xhat(k_s), yd(k+n)]`.
    phi_c: DVector<f64>,
    xi: Vec<f64>,
}

impl Controller {
    pub fn new(s: &Scenario, pattern: Pattern) -> Self {
        let n = s.n;
        let action = Basis::new(n + 1, s.action.neurons);
        Self {
            pattern,
            critic: Basis::new(n, s.critic.neurons),
            wc: DVector::from_element(s.critic.neurons, s.critic.w0),
            wa: vec![DVector::from_element(s.action.neurons, s.action.w0); n],
            phi_a: vec![DVector::zeros(action.neurons()); n],
            action,
            j_at: vec![0.0; n],
            fired: vec![false; n],
            j_prev: 0.0,
            held: Event { k: 0, xhat: s.observer.xhat0.clone(), chi: vec![0.0; n] },
            phi_c: DVector::zeros(s.critic.neurons),
            xi: Vec::with_capacity(n + 1),
            scenario: s.clone(),
        }
    }

    fn n(&self) -> usize {
        self.scenario.n
    }

    fn slot(&self, k: u64) -> usize {
        (k % self.n() as u64) as usize
    }

    /// `|Wc|`.
    pub fn critic_norm(&self) -> f64 {
        self.wc.norm()
    }

    /// `|Wa(k)|` for the step last prepared or taken.
    pub fn action_norm(&self, k: u64) -> f64 {
        self.wa[self.slot(k)].norm()
    }

    /// Step 1, (65): `Wa(k) = Wa(k-n) - gamma_a PhiA(k-n) (z1(k) + J(k-n))` if `k >= n` and
    /// `update` carries `z1(k)`, else `Wa(k) = Wa(k-n)`.
    fn action_weights(&mut self, k: u64, update: Option<f64>) {
        let r = self.slot(k);
        if let Some(z1) = update.filter(|_| k >= self.n() as u64) {
            let scale = self.scenario.action.gamma_a * (z1 + self.j_at[r]);
            for (w, p) in self.wa[r].as_mut_slice().iter_mut().zip(self.phi_a[r].as_slice()) {
                *w -= p * scale;
            }
        }
    }

    /// Centralized pattern, step 1 before the trigger: the update is due when an event fired at
    /// `k - n`, with `z1(k)` known everywhere. Returns `w(k) = |Wa(k)|^2`. (Under the networked
    /// pattern step 1 is part of [`Controller::act`]: this only returns `w(k)`.)
    pub fn prepare(&mut self, k: u64, z1: f64) -> f64 {
        if self.pattern == Pattern::Centralized {
            let due = self.fired[self.slot(k)];
            self.action_weights(k, due.then_some(z1));
        }
        self.wa[self.slot(k)].norm_squared()
    }

    /// Steps 2 to 5 at `k`, given the event of step `k` if one fired. Under the networked
    /// pattern this first does step 1, due when `event` is present (it brings `z1(k)`); under the
    /// centralized pattern step 1 is [`Controller::prepare`] (without it, `Wa(k) = Wa(k-n)`).
    pub fn act(&mut self, k: u64, event: Option<&Event>) -> Step {
        if self.pattern == Pattern::Networked {
            self.action_weights(k, event.map(|e| e.chi[0]));
        }
        if let Some(e) = event {
            self.held.clone_from(e);
        }
        let c = &self.scenario.critic;
        self.critic.eval_into(&self.held.chi, self.phi_c.as_mut_slice());
        let j = if c.enabled { self.wc.dot(&self.phi_c) } else { 0.0 };
        if let Some(e) = event.filter(|_| c.enabled) {
            let p = if e.chi[0].abs() <= c.tau { 0.0 } else { 1.0 };
            let td = j - c.gamma * self.j_prev + discount(c.gamma, c.horizon) * p;
            let scale = c.gamma_c * td;
            for (w, p) in self.wc.as_mut_slice().iter_mut().zip(self.phi_c.as_slice()) {
                *w -= p * scale;
            }
        }
        let n = self.n();
        self.xi.clear();
        self.xi.extend_from_slice(&self.held.xhat);
        self.xi.push(self.scenario.yd(k + n as u64));
        let r = self.slot(k);
        self.action.eval_into(&self.xi, self.phi_a[r].as_mut_slice());
        let u = self.wa[r].dot(&self.phi_a[r]);
        self.j_at[r] = j;
        self.fired[r] = event.is_some();
        self.j_prev = j;
        let w_next = self.wa[self.slot(k + 1)].norm_squared();
        Step { control: Control { k, u, w_next }, j }
    }
}

/// `gamma^(N+1)`, the weight of `p(k)` in the critic's update (56), right for every horizon `N`
/// a scenario can hold (any `u32`): `powi` where `N + 1` fits its `i32` (the results of every
/// shipped scenario stay bit for bit what they were), `powf` beyond.
fn discount(gamma: f64, horizon: u32) -> f64 {
    match i32::try_from(u64::from(horizon) + 1) {
        Ok(e) => gamma.powi(e),
        Err(_) => gamma.powf(f64::from(horizon) + 1.0),
    }
}

#[cfg(test)]
mod tests;
