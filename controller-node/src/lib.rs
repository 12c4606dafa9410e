//! The controller as a sans-I/O state machine: critic (51), (56), action (45), (65), and the
//! zero-order hold of the newest event's `xhat(k_s)`, `chi(k_s)`.
//!
//! Per step, in the spec's order: (1) the action weights `Wa(k)`; (2) `J(k) = Wc^T PhiC(chi(k_s))`;
//! (3) at an event the critic update; (4) `u(k) = Wa(k)^T PhiA([xhat(k_s), yd(k+n)])`;
//! (5) keep `PhiA(k)` and `J(k)` for step `k + n`.
//!
//! Over a lossy or late link (networked pattern, `docs/NETWORK.md`): the controller holds the
//! newest event it has; an event no newer than the one held is stale and discarded; an event of
//! step `j` taken at a later step `k` still feeds the update (65) of its own step,
//! `-gamma_a PhiA(j-n) (z1(j) + J(j-n))`, added to the weights of residue `j mod n` as they
//! stand, provided `k - j` is within the lateness the controller keeps `PhiA`, `J` for.
//!
//! With a delay bound `D` (`link.bound`, `docs/DELAY.md`): a late event that carries the
//! observer's model is predicted through the observer's (10) to the step its control is applied
//! at, `k + lag` (the controls in between known: the controller's own, `lag` steps old at the
//! plant); the update (65) pairs `z1(j)` with the regressor of the input that produced it,
//! `PhiA(j-n-lag)`, at a rate capped by the stability limit of a loop with that delay. With
//! every delay 0 each of these is the scheme without them, bit for bit.

pub mod node;

use std::sync::Arc;

pub use node::ControllerNode;

use honn::Basis;
use nalgebra::DVectorView;
use observer_node::Observer;
#[cfg(test)]
use proto::Model;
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
    scenario: Arc<Scenario>,
    pattern: Pattern,
    critic: Basis,
    action: Basis,
    /// The weights and what each step reuses, in one block (a fleet steps thousands of
    /// controllers in turn: one run of cache lines each, not a dozen scattered blocks), at the
    /// offsets of [`Layout`]: `Wc`; `PhiC(chi(k_s))`; `Wa` by residue `k mod n` (before step `k`
    /// slot `k mod n` holds `Wa(k-n)`, with the late updates that came since, after it
    /// `Wa(k)`); `PhiA(j)` of the last `depth` steps by `j mod depth`, for the update of `j + n`
    /// (on time, or up to `late` steps late); `J(j)` and `u(j)` likewise (`u` for the prediction
    /// of a late event); the action's input `[xhat(k_s), yd(k+n)]`.
    state: Vec<f64>,
    layout: Layout,
    /// The step each history slot (`PhiA`, `J`, `u`) holds, once written (a step a real-time
    /// controller skipped after a pause leaves its slot to an older step).
    at: Vec<Option<u64>>,
    /// Whether an event fired at `j`, by residue (the centralized pattern's due rule).
    fired: Vec<bool>,
    /// `J(k-1)`, with `J(-1) = 0`.
    j_prev: f64,
    /// `xhat(k_s)`, `chi(k_s)`: the zero-order hold (`xhat(0)`, zeros before the first event).
    held: Event,
    /// `k_s`, the step of the held event, once one has come.
    held_k: Option<u64>,
    /// `D`, the largest lateness the controller predicts over (0: no prediction).
    bound: u64,
    /// The observer's model (10), run forward from a late event (with a bound only).
    predictor: Option<Box<Observer>>,
    /// How many steps old the controls are at the plant, as the held event's model says (its
    /// `lag`, at most `D`; 0 without a model): `u(k)` is applied at `k + lag`.
    lag: u64,
}

/// Where the parts of [`Controller::state`] start: `lc` critic and `la` action neurons, `depth`
/// history slots.
#[derive(Debug, Clone, Copy)]
struct Layout {
    lc: usize,
    la: usize,
    depth: usize,
    wa: usize,
    phi_a: usize,
    j_at: usize,
    u_at: usize,
    xi: usize,
    len: usize,
}

impl Layout {
    const WC: usize = 0;

    fn new(lc: usize, la: usize, n: usize, depth: usize) -> Self {
        let wa = 2 * lc;
        let phi_a = wa + n * la;
        let j_at = phi_a + depth * la;
        let (u_at, xi) = (j_at + depth, j_at + 2 * depth);
        Self { lc, la, depth, wa, phi_a, j_at, u_at, xi, len: xi + n + 1 }
    }

    fn phi_c(self) -> usize {
        self.lc
    }

    /// `Wa` of residue `r`.
    fn wa(self, r: usize) -> usize {
        self.wa + r * self.la
    }

    /// `PhiA` of history slot `h`.
    fn phi_a(self, h: usize) -> usize {
        self.phi_a + h * self.la
    }
}

/// What became of an event the controller got (networked pattern).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Receipt {
    /// Of the step it is taken at: held, and its update (65) due now.
    Fresh,
    /// Of an earlier step, newer than the one held: held; its update (65) applied if its
    /// `PhiA(j-n)` is still kept.
    Late,
    /// No newer than the one held: discarded.
    Stale,
}

impl Controller {
    /// Its numbers toward the CPU's caches ([`proto::machine::prefetch`]).
    pub fn prefetch(&self) {
        proto::machine::prefetch(self.state.as_slice());
    }

    /// A controller whose events all come on time.
    pub fn new(s: impl Into<Arc<Scenario>>, pattern: Pattern) -> Self {
        Self::with_lateness(s, pattern, 0)
    }

    /// A controller that keeps `PhiA(j)`, `J(j)` long enough for an event up to `late` steps late
    /// to feed its update (65).
    pub fn with_lateness(s: impl Into<Arc<Scenario>>, pattern: Pattern, late: u64) -> Self {
        Self::delay_tolerant(s, pattern, late, 0)
    }

    /// A controller as [`Controller::with_lateness`] that compensates delays up to `bound` steps
    /// (`D`): it predicts a late event's estimate to the step its control is applied at, and
    /// keeps `PhiA`, `J` and `u` `3 D` steps deeper (an event `D` late, of an output `D` late,
    /// of an input `D` old).
    pub fn delay_tolerant(s: impl Into<Arc<Scenario>>, pattern: Pattern, late: u64, bound: u64) -> Self {
        let s: Arc<Scenario> = s.into();
        let n = s.n;
        let depth = n + late as usize + 3 * bound as usize;
        let action = Basis::new(n + 1, s.action.neurons);
        let layout = Layout::new(s.critic.neurons, action.neurons(), n, depth);
        let mut state = Vec::with_capacity(layout.len);
        state.resize(layout.phi_c(), s.critic.w0);
        state.resize(layout.wa, 0.0);
        state.resize(layout.phi_a, s.action.w0);
        state.resize(layout.len, 0.0);
        Self {
            pattern,
            critic: Basis::new(n, s.critic.neurons),
            action,
            state,
            layout,
            at: vec![None; depth],
            fired: vec![false; n],
            j_prev: 0.0,
            held: Event { k: 0, xhat: s.observer.xhat0.clone(), chi: vec![0.0; n], model: None },
            held_k: None,
            bound,
            predictor: (bound > 0).then(|| Box::new(Observer::new(&s.observer))),
            lag: 0,
            scenario: s,
        }
    }

    fn n(&self) -> usize {
        self.scenario.n
    }

    fn slot(&self, k: u64) -> usize {
        (k % self.n() as u64) as usize
    }

    /// Where `PhiA(j)` and `J(j)` are kept.
    fn history(&self, j: u64) -> usize {
        (j % self.layout.depth as u64) as usize
    }

    /// The `len` numbers of [`Controller::state`] at `at`, as a vector.
    fn view(&self, at: usize, len: usize) -> DVectorView<'_, f64> {
        DVectorView::from_slice(&self.state[at..at + len], len)
    }

    /// `Wa` of residue `r`.
    fn wa(&self, r: usize) -> DVectorView<'_, f64> {
        self.view(self.layout.wa(r), self.layout.la)
    }

    /// `k_s`, the step of the newest event held, if one has come.
    pub fn held_event(&self) -> Option<u64> {
        self.held_k
    }

    /// The estimate held: `xhat(k_s)` as the event brought it, or, late, as predicted.
    pub fn held_estimate(&self) -> &[f64] {
        &self.held.xhat
    }

    /// `|Wc|`.
    pub fn critic_norm(&self) -> f64 {
        self.view(Layout::WC, self.layout.lc).norm()
    }

    /// `|Wa(k)|` for the step last prepared or taken.
    pub fn action_norm(&self, k: u64) -> f64 {
        self.wa(self.slot(k)).norm()
    }

    /// Where `PhiA(i)`, `J(i)`, `u(i)` are kept, if they still are (not too old, nor a step that
    /// was skipped).
    fn kept(&self, i: u64) -> Option<usize> {
        let h = self.history(i);
        (self.at[h] == Some(i)).then_some(h)
    }

    /// (65) of step `j` with `z1(j)`, the controls `lag` steps old at the plant: the input that
    /// produced `z1(j)` through the `n` steps of relative degree is `u(m)`, `m = j - n - lag`, so
    /// `-gamma_a PhiA(m) (z1(j) + J(m))` is added to the weights of residue `m mod n`, those that
    /// computed `u(m)` (with `lag = 0`: `PhiA(j-n)`, residue `j mod n`, before step `j` the
    /// weights `Wa(j-n)`, and this is step 1); nothing if `PhiA(m)` is not kept. `delay` is the
    /// loop's delay from `z1(j)` to the plant's input (0 on time, or without a bound): above 0
    /// the rate is `min(gamma_a, K(delay) / |PhiA(m)|^2)` ([`delayed_gain`]).
    fn action_update(&mut self, j: u64, z1: f64, lag: u64, delay: u64) {
        let Some(m) = j.checked_sub(self.n() as u64 + lag) else { return };
        let Some(h) = self.kept(m) else { return };
        let gamma_a = self.scenario.action.gamma_a;
        let l = self.layout;
        let rate = if delay == 0 {
            gamma_a
        } else {
            gamma_a.min(delayed_gain(delay) / self.view(l.phi_a(h), l.la).norm_squared())
        };
        let scale = rate * (z1 + self.state[l.j_at + h]);
        let r = self.slot(m);
        let (weights, history) = self.state.split_at_mut(l.phi_a(h));
        let wa = &mut weights[l.wa(r)..][..l.la];
        for (w, p) in wa.iter_mut().zip(&history[..l.la]) {
            *w -= p * scale;
        }
    }

    /// Centralized pattern, step 1 before the trigger: the update is due when an event fired at
    /// `k - n`, with `z1(k)` known everywhere. Returns `w(k) = |Wa(k)|^2`. (Under the networked
    /// pattern step 1 is part of [`Controller::act`]: this only returns `w(k)`.)
    pub fn prepare(&mut self, k: u64, z1: f64) -> f64 {
        if self.pattern == Pattern::Centralized && self.fired[self.slot(k)] {
            self.action_update(k, z1, 0, 0);
        }
        self.wa(self.slot(k)).norm_squared()
    }

    /// Networked pattern, before [`Controller::decide`] at step `k`: an event that reached the
    /// controller for step `k`, of step `e.k <= k`. Unless it is stale it is held from now on
    /// and feeds the update (65) of its own step (step 1 when it is on time; see the module's
    /// doc when it is late).
    pub fn receive(&mut self, k: u64, e: &Event) -> Receipt {
        if self.held_k.is_some_and(|h| e.k <= h) {
            return Receipt::Stale;
        }
        // With a bound: the controls' lag at the plant, and the newest measurement the event
        // brings (of step j - age: under an output delay z1(j) itself is a prediction).
        let (lag, measured) = match (&e.model, self.bound) {
            (Some(m), b) if b > 0 => (m.lag.min(b), e.k.checked_sub(m.age).map(|j| (j, m.z1))),
            _ => (0, Some((e.k, e.chi[0]))),
        };
        // A delayed update's rate is capped by the loop's delay from the measurement to the
        // plant's input, k - j + lag ([`delayed_gain`]).
        if let Some((j, z1)) = measured {
            let delay = if self.bound > 0 { k - j + lag } else { 0 };
            self.action_update(j, z1, lag, delay);
        }
        self.held.clone_from(e);
        self.held_k = Some(e.k);
        self.lag = lag;
        self.predict(k);
        if e.k == k { Receipt::Fresh } else { Receipt::Late }
    }

    /// The held event of step `j`, taken at `k`, carried to `t = k + lag`, the step at which
    /// `u(k)` reaches the plant: the observer's (10), (13) from `xhat(j)` and `Theta(j)`, with
    /// `y(j) = z1(j) + yd(j)` at step `j` and without outputs after it (the prediction `xhat1`
    /// standing in, as the observer does for an output it has not got), the plant's input at
    /// step `i` being `u(i - lag)` (0 before the first). The window `chi(j)` stays the measured
    /// one. False, and the event held as it came, when `t = j` (on time, controls current), when
    /// `k - j > D`, or without a model.
    fn predict(&mut self, k: u64) -> bool {
        let j = self.held.k;
        let (Some(model), Some(p)) = (&self.held.model, &mut self.predictor) else { return false };
        let late = k - j;
        if late + self.lag == 0 || late > self.bound || !p.set(&self.held.xhat, &model.theta) {
            return false;
        }
        let y = self.held.chi[0] + self.scenario.yd(j);
        let depth = self.layout.depth as u64;
        for i in j..k + self.lag {
            let u = match i.checked_sub(self.lag) {
                None => 0.0,
                Some(s) => {
                    let h = (s % depth) as usize;
                    if self.at[h] != Some(s) {
                        break;
                    }
                    self.state[self.layout.u_at + h]
                }
            };
            if i == j { p.step(y, u) } else { p.predict(u) }
        }
        self.held.xhat.copy_from_slice(p.estimate());
        true
    }

    /// Steps 1 to 5 at `k`, given the event of step `k` if one fired: under the networked pattern
    /// [`Controller::receive`] (step 1 due when `event` is present, it brings `z1(k)`) and
    /// [`Controller::decide`]; under the centralized pattern step 1 is [`Controller::prepare`]
    /// (without it, `Wa(k) = Wa(k-n)`).
    pub fn act(&mut self, k: u64, event: Option<&Event>) -> Step {
        let fresh = match (event, self.pattern) {
            (None, _) => false,
            (Some(e), Pattern::Networked) => self.receive(k, e) != Receipt::Stale,
            (Some(e), Pattern::Centralized) => {
                self.held.clone_from(e);
                self.held_k = Some(e.k);
                true
            }
        };
        self.decide(k, fresh)
    }

    /// Steps 2 to 5 at `k` with the held event; `event` says whether one was taken at this step
    /// (then the critic update (56) is due, with `p` of the held `z1(k_s)`).
    pub fn decide(&mut self, k: u64, event: bool) -> Step {
        let (c, l) = (&self.scenario.critic, self.layout);
        let (wc, rest) = self.state.split_at_mut(l.phi_c());
        let phi_c = &mut rest[..l.lc];
        self.critic.eval_into(&self.held.chi, phi_c);
        let j = if c.enabled {
            DVectorView::from_slice(wc, l.lc).dot(&DVectorView::from_slice(phi_c, l.lc))
        } else {
            0.0
        };
        if event && c.enabled {
            let e = &self.held;
            let p = if e.chi[0].abs() <= c.tau { 0.0 } else { 1.0 };
            let td = j - c.gamma * self.j_prev + discount(c.gamma, c.horizon) * p;
            let scale = c.gamma_c * td;
            for (w, p) in wc.iter_mut().zip(phi_c.iter()) {
                *w -= p * scale;
            }
        }
        let n = self.n();
        let yd = self.scenario.yd(k + self.lag + n as u64);
        let (r, h) = (self.slot(k), self.history(k));
        let (front, xi) = self.state.split_at_mut(l.xi);
        xi[..n].copy_from_slice(&self.held.xhat);
        xi[n] = yd;
        self.action.eval_into(xi, &mut front[l.phi_a(h)..][..l.la]);
        let u = self.wa(r).dot(&self.view(l.phi_a(h), l.la));
        self.state[l.j_at + h] = j;
        self.state[l.u_at + h] = u;
        self.at[h] = Some(k);
        self.fired[r] = event;
        self.j_prev = j;
        let w_next = self.wa(self.slot(k + 1)).norm_squared();
        Step { control: Control { k, u, w_next, ack: self.held_k }, j }
    }
}

/// The largest gain `K` for which the delayed integrator `x(k+1) = x(k) - K x(k-d)` is stable,
/// `2 sin(pi / (2 (2d + 1)))` (2 at `d = 0`, 1 at `d = 1`, 0.618 at 2, 0.445 at 3): a delayed
/// update (65) feeds `z1(j)` back into the control through `gamma_a |PhiA|^2` with the loop's
/// delay `d`, and its rate is capped so that this gain stays below `K(d)` (`docs/DELAY.md`).
fn delayed_gain(d: u64) -> f64 {
    2.0 * (std::f64::consts::PI / (2.0 * (2.0 * d as f64 + 1.0))).sin()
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
#[cfg(test)]
mod tests_delay;
#[cfg(test)]
mod tests_late;
