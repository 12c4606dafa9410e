//! The NN state observer (10) with the weight update (13).

use honn::Basis;
use nalgebra::DVectorView;
use proto::scenario::ObserverConfig;

/// A saved `xhat(k)` and `Theta(k)` ([`Observer::save`]), for a replay from step `k`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Snapshot {
    xhat: Vec<f64>,
    theta: Vec<f64>,
}

impl Snapshot {
    /// `xhat_1(k)` as saved.
    pub fn xhat1(&self) -> f64 {
        self.xhat[0]
    }
}

/// `xhat(k)` and the weights `Theta_1 .. Theta_n`.
#[derive(Debug, Clone)]
pub struct Observer {
    bases: Vec<Basis>,
    /// The system order `n`, and `sum l_oi`.
    n: usize,
    weights: usize,
    /// Everything a step reads and writes, in one block (a fleet steps thousands of observers
    /// in turn: one run of cache lines each, not a dozen scattered blocks): `Theta_1 .. Theta_n`,
    /// then `psi_1 .. psi_n` (each `l_oi` long), `xhat`, `xhat(k+1)`, the input of `psi_n`
    /// (`[xhat, u]`), and for each `i` its gains `kappa_i, g_i, rho_i, sigma_i` (`g_n` unused).
    state: Vec<f64>,
}

/// The gains of one dimension in [`Observer::state`].
const GAINS: usize = 4;

impl Observer {
    /// The observer at `xhat(0)`, every weight `theta0`.
    pub fn new(cfg: &ObserverConfig) -> Self {
        // psi_i has dimension i + 1 (1-based), psi_n has n + 1: 0-based i has i + 2.
        let bases: Vec<Basis> = cfg.neurons.iter().enumerate().map(|(i, &l)| Basis::new(i + 2, l)).collect();
        let n = cfg.xhat0.len();
        let weights = bases.iter().map(Basis::neurons).sum();
        let mut state = Vec::with_capacity(2 * weights + (3 + GAINS) * n + 1);
        state.resize(weights, cfg.theta0);
        state.resize(2 * weights, 0.0);
        state.extend_from_slice(&cfg.xhat0);
        state.resize(2 * weights + 3 * n + 1, 0.0);
        for i in 0..n {
            let gain = |v: &[f64]| v.get(i).copied().unwrap_or(0.0);
            state.extend([gain(&cfg.kappa), gain(&cfg.g), gain(&cfg.rho), gain(&cfg.sigma)]);
        }
        Self { bases, n, weights, state }
    }

    /// Its numbers toward the CPU's caches ([`proto::machine::prefetch`]).
    pub fn prefetch(&self) {
        proto::machine::prefetch(self.state.as_slice());
    }

    fn theta(&self) -> &[f64] {
        &self.state[..self.weights]
    }

    /// Where `xhat` lies in [`Observer::state`]: after the weights and the `psi_i`.
    fn xhat(&self) -> std::ops::Range<usize> {
        2 * self.weights..2 * self.weights + self.n
    }

    /// `xhat(k)`.
    pub fn estimate(&self) -> &[f64] {
        &self.state[self.xhat()]
    }

    /// `Theta_1 .. Theta_n` concatenated into `out` (cleared first): what an event carries with
    /// a delay bound ([`proto::Model`]).
    pub fn weights_into(&self, out: &mut Vec<f64>) {
        out.clear();
        out.extend_from_slice(self.theta());
    }

    /// The number of weights, `sum l_oi`.
    pub fn weight_count(&self) -> usize {
        self.weights
    }

    /// Puts the observer at `xhat` with the weights `theta` (concatenated, as
    /// [`Observer::weights_into`] gives them): the controller's copy of the observer's model at
    /// an event. False, and nothing changed, if the lengths are not this observer's.
    pub fn set(&mut self, xhat: &[f64], theta: &[f64]) -> bool {
        if xhat.len() != self.n || theta.len() != self.weights {
            return false;
        }
        let at = self.xhat();
        self.state[at].copy_from_slice(xhat);
        self.state[..self.weights].copy_from_slice(theta);
        true
    }

    /// Saves `xhat(k)` and `Theta(k)` into `into` (its buffers reused).
    pub fn save(&self, into: &mut Snapshot) {
        into.xhat.clear();
        into.xhat.extend_from_slice(self.estimate());
        self.weights_into(&mut into.theta);
    }

    /// Back to what [`Observer::save`] saved.
    pub fn restore(&mut self, from: &Snapshot) {
        let restored = self.set(&from.xhat, &from.theta);
        debug_assert!(restored, "a snapshot of this observer");
    }

    /// `|Theta_i|` for each `i`.
    pub fn weight_norms(&self) -> impl Iterator<Item = f64> + '_ {
        let mut rest = self.theta();
        self.bases.iter().map(move |b| {
            let (theta, tail) = rest.split_at(b.neurons());
            rest = tail;
            DVectorView::from_slice(theta, theta.len()).norm()
        })
    }

    /// One step without `y(k)`: (10), (13) with `e(k) = 0` (the prediction `xhat1(k)` stands in
    /// for `y(k)`), so no correction, and the weights only leak.
    pub fn predict(&mut self, u: f64) {
        let y = self.estimate()[0];
        self.step(y, u);
    }

    /// One step with `y(k)` and `u(k)`: `xhat(k+1)` by (10) with `Theta(k)`, then `Theta(k+1)`
    /// by (13), both with the same `psi_i`.
    pub fn step(&mut self, y: f64, u: f64) {
        let n = self.n;
        let (weights, rest) = self.state.split_at_mut(2 * self.weights);
        let (mut thetas, mut psis) = weights.split_at_mut(self.weights);
        let (xhat, rest) = rest.split_at_mut(n);
        let (next, rest) = rest.split_at_mut(n);
        let (input, gains) = rest.split_at_mut(n + 1);
        let e = xhat[0] - y;
        for (i, (basis, gains)) in self.bases.iter().zip(gains.chunks_exact(GAINS)).enumerate() {
            let &[kappa, g, rho, sigma] = gains else { unreachable!("chunks of GAINS") };
            let l = basis.neurons();
            let (theta, t_rest) = std::mem::take(&mut thetas).split_at_mut(l);
            let (psi, p_rest) = std::mem::take(&mut psis).split_at_mut(l);
            (thetas, psis) = (t_rest, p_rest);
            if i + 1 < n {
                basis.eval_into(&xhat[..i + 2], psi);
            } else {
                input[..n].copy_from_slice(xhat);
                input[n] = u;
                basis.eval_into(input, psi);
            }
            let (theta_v, psi_v) = (DVectorView::from_slice(theta, l), DVectorView::from_slice(psi, l));
            next[i] = if i + 1 < n {
                theta_v.dot(&psi_v) + g * xhat[i + 1] + kappa * e
            } else {
                theta_v.dot(&psi_v) + kappa * e
            };
            let scale = rho * e / (1.0 + psi_v.norm_squared() * e * e);
            let decay = 1.0 - sigma;
            for (w, p) in theta.iter_mut().zip(psi.iter()) {
                *w = *w * decay - p * scale;
            }
        }
        xhat.copy_from_slice(next);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::Scenario;

    #[test]
    fn one_step_by_hand_for_n_2() {
        let mut cfg = Scenario::load("paper", &[]).unwrap().observer;
        cfg.neurons = vec![3, 4];
        cfg.xhat0 = vec![0.2, -0.1];
        let mut o = Observer::new(&cfg);
        let (y, u) = (0.5, 0.3);
        o.step(y, u);

        let (x1, x2) = (0.2_f64, -0.1_f64);
        let e = x1 - y;
        let (t1, t2, tu) = (x1.tanh(), x2.tanh(), u.tanh());
        // psi_1 over (xhat1, xhat2): 1, t1, t2.   psi_2 over (xhat1, xhat2, u): 1, t1, t2, tu.
        let psi1 = [1.0, t1, t2];
        let psi2 = [1.0, t1, t2, tu];
        let th = 0.001;
        let xhat1 = th * psi1.iter().sum::<f64>() + 0.4 * x2 + (-0.6) * e;
        let xhat2 = th * psi2.iter().sum::<f64>() + (-0.2) * e;
        assert!((o.estimate()[0] - xhat1).abs() < 1e-15);
        assert!((o.estimate()[1] - xhat2).abs() < 1e-15);

        let n1: f64 = psi1.iter().map(|p| p * p).sum();
        let w1: Vec<f64> = psi1.iter().map(|p| 0.999 * th - 0.058 * p * e / (1.0 + n1 * e * e)).collect();
        let want = w1.iter().map(|w| w * w).sum::<f64>().sqrt();
        assert!((o.weight_norms().next().unwrap() - want).abs() < 1e-15);
    }

    #[test]
    fn no_error_and_zero_weights_leave_only_the_g_chain() {
        let mut cfg = Scenario::load("third_order", &[]).unwrap().observer;
        cfg.theta0 = 0.0;
        cfg.sigma = vec![0.0; 3];
        cfg.xhat0 = vec![1.0, 2.0, 3.0];
        let mut o = Observer::new(&cfg);
        o.step(1.0, 0.7);
        // e = 0: xhat_i(k+1) = g_i xhat_{i+1}, xhat_n(k+1) = 0; weights stay at zero.
        assert_eq!(o.estimate(), &[0.4 * 2.0, 0.4 * 3.0, 0.0]);
        assert!(o.weight_norms().all(|w| w == 0.0));
    }
}
