//! The NN state observer (10) with the weight update (13).

use honn::Basis;
use nalgebra::DVector;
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
    theta: Vec<DVector<f64>>,
    kappa: Vec<f64>,
    g: Vec<f64>,
    rho: Vec<f64>,
    sigma: Vec<f64>,
    xhat: DVector<f64>,
    /// Reused by each step: `psi_i`, the input of `psi_n` (`[xhat, u]`), and `xhat(k+1)`.
    psi: Vec<DVector<f64>>,
    input: Vec<f64>,
    next: DVector<f64>,
}

impl Observer {
    /// The observer at `xhat(0)`, every weight `theta0`.
    pub fn new(cfg: &ObserverConfig) -> Self {
        // psi_i has dimension i + 1 (1-based), psi_n has n + 1: 0-based i has i + 2.
        let bases: Vec<Basis> = cfg.neurons.iter().enumerate().map(|(i, &l)| Basis::new(i + 2, l)).collect();
        let theta = bases.iter().map(|b| DVector::from_element(b.neurons(), cfg.theta0)).collect();
        let psi = bases.iter().map(|b| DVector::zeros(b.neurons())).collect();
        let n = cfg.xhat0.len();
        Self {
            bases,
            theta,
            psi,
            input: Vec::with_capacity(n + 1),
            next: DVector::zeros(n),
            kappa: cfg.kappa.clone(),
            g: cfg.g.clone(),
            rho: cfg.rho.clone(),
            sigma: cfg.sigma.clone(),
            xhat: DVector::from_column_slice(&cfg.xhat0),
        }
    }

    /// `xhat(k)`.
    pub fn estimate(&self) -> &DVector<f64> {
        &self.xhat
    }

    /// `Theta_1 .. Theta_n` concatenated into `out` (cleared first): what an event carries with
    /// a delay bound ([`proto::Model`]).
    pub fn weights_into(&self, out: &mut Vec<f64>) {
        out.clear();
        for t in &self.theta {
            out.extend_from_slice(t.as_slice());
        }
    }

    /// The number of weights, `sum l_oi`.
    pub fn weight_count(&self) -> usize {
        self.theta.iter().map(|t| t.len()).sum()
    }

    /// Puts the observer at `xhat` with the weights `theta` (concatenated, as
    /// [`Observer::weights_into`] gives them): the controller's copy of the observer's model at
    /// an event. False, and nothing changed, if the lengths are not this observer's.
    pub fn set(&mut self, xhat: &[f64], theta: &[f64]) -> bool {
        if xhat.len() != self.xhat.len() || theta.len() != self.weight_count() {
            return false;
        }
        self.xhat.copy_from_slice(xhat);
        let mut rest = theta;
        for t in &mut self.theta {
            let (mine, tail) = rest.split_at(t.len());
            t.copy_from_slice(mine);
            rest = tail;
        }
        true
    }

    /// Saves `xhat(k)` and `Theta(k)` into `into` (its buffers reused).
    pub fn save(&self, into: &mut Snapshot) {
        into.xhat.clear();
        into.xhat.extend_from_slice(self.xhat.as_slice());
        self.weights_into(&mut into.theta);
    }

    /// Back to what [`Observer::save`] saved.
    pub fn restore(&mut self, from: &Snapshot) {
        let restored = self.set(&from.xhat, &from.theta);
        debug_assert!(restored, "a snapshot of this observer");
    }

    /// `|Theta_i|` for each `i`.
    pub fn weight_norms(&self) -> impl Iterator<Item = f64> + '_ {
        self.theta.iter().map(|t| t.norm())
    }

    /// One step without `y(k)`: (10), (13) with `e(k) = 0` (the prediction `xhat1(k)` stands in
    /// for `y(k)`), so no correction, and the weights only leak.
    pub fn predict(&mut self, u: f64) {
        self.step(self.xhat[0], u);
    }

    /// One step with `y(k)` and `u(k)`: `xhat(k+1)` by (10) with `Theta(k)`, then `Theta(k+1)`
    /// by (13), both with the same `psi_i`.
    pub fn step(&mut self, y: f64, u: f64) {
        let n = self.xhat.len();
        let e = self.xhat[0] - y;
        for i in 0..n {
            let psi = &mut self.psi[i];
            if i + 1 < n {
                self.bases[i].eval_into(&self.xhat.as_slice()[..i + 2], psi.as_mut_slice());
            } else {
                self.input.clear();
                self.input.extend_from_slice(self.xhat.as_slice());
                self.input.push(u);
                self.bases[i].eval_into(&self.input, psi.as_mut_slice());
            }
            let theta = &mut self.theta[i];
            self.next[i] = if i + 1 < n {
                theta.dot(psi) + self.g[i] * self.xhat[i + 1] + self.kappa[i] * e
            } else {
                theta.dot(psi) + self.kappa[i] * e
            };
            let scale = self.rho[i] * e / (1.0 + psi.norm_squared() * e * e);
            let decay = 1.0 - self.sigma[i];
            for (w, p) in theta.as_mut_slice().iter_mut().zip(psi.as_slice()) {
                *w = *w * decay - p * scale;
            }
        }
        std::mem::swap(&mut self.xhat, &mut self.next);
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
        assert_eq!(o.estimate().as_slice(), &[0.4 * 2.0, 0.4 * 3.0, 0.0]);
        assert!(o.weight_norms().all(|w| w == 0.0));
    }
}
