//! The high-order neural network (HONN) basis of the paper, (4):
//! `phi_i(xi) = prod_j tanh(xi_j)^{e_ij}`.
//!
//! The exponent vectors `e_i` are listed by total degree `d = 0, 1, 2, ...` (the constant `1` is
//! the first neuron), inside one degree in descending lexicographic order, and the first `l` are
//! kept. For `m = 2`: `(0,0) (1,0) (0,1) (2,0) (1,1) (0,2) (3,0) ...`.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, PoisonError, Weak};

use nalgebra::DVector;

/// A HONN basis `Phi: R^m -> R^l`.
///
/// Neuron 0 is the constant and neurons `1 ..= m` are `tanh(xi_1) .. tanh(xi_m)` (as far as `l`
/// goes); every later one is the product of two earlier ones, with exactly the roundings of (4) as
/// written, the product over the inputs `j` in order (`e_ij > 0`) of `tanh(xi_j).powi(e_ij)`:
///
/// - a mixed monomial `e = e' + p u_j`, `j` its last input (`u_j` the unit vector, `e' != 0`), is
///   `phi_{e'} * phi_{p u_j}`: the product with its last factor split off;
/// - a pure power `p u_j`, `p >= 2`, is what `powi` computes, binary exponentiation: for
///   `p = 2^k` the square `phi_{p/2 u_j} * phi_{p/2 u_j}`, else `phi_{(p - 2^k) u_j} * phi_{2^k u_j}`
///   with `2^k` the highest power of two in `p` (so `x^3 = x (x x)`, `x^4 = (x x)(x x)`).
///
/// Both factors are of a lower degree, so they come earlier: a graded basis holds every monomial of
/// a lower degree than any it holds.
///
/// A basis never changes once made, and every basis of the same `m` and `l` is the same: they
/// share one copy of their terms (made by the first [`Basis::new`] of that shape while another
/// is alive), so that the thousands of loops of a fleet hold one.
#[derive(Debug, Clone, PartialEq)]
pub struct Basis(Arc<Terms>);

/// What a basis is made of.
#[derive(Debug, PartialEq)]
struct Terms {
    inputs: usize,
    neurons: usize,
    /// The exponent vectors `e_i`, `inputs` values each, one after the other.
    exponents: Vec<u32>,
    /// The factors `(a, b)` of each neuron past `1 + m`: `phi_i = phi_a * phi_b`.
    products: Vec<(usize, usize)>,
}

/// The terms of the bases alive, one of each shape.
static SHARED: Mutex<Vec<Weak<Terms>>> = Mutex::new(Vec::new());

impl Basis {
    /// The first `neurons` monomials over `inputs` variables, in the order of (4) above.
    ///
    /// # Panics
    /// If `inputs` or `neurons` is zero (scenario validation refuses both before this is reached).
    pub fn new(inputs: usize, neurons: usize) -> Self {
        assert!(inputs > 0 && neurons > 0, "a HONN basis needs inputs and neurons");
        let mut shared = SHARED.lock().unwrap_or_else(PoisonError::into_inner);
        let alike = |t: &Arc<Terms>| (t.inputs, t.neurons) == (inputs, neurons);
        if let Some(terms) = shared.iter().filter_map(Weak::upgrade).find(alike) {
            return Self(terms);
        }
        let terms = Arc::new(Terms::new(inputs, neurons));
        shared.retain(|t| t.strong_count() > 0);
        shared.push(Arc::downgrade(&terms));
        Self(terms)
    }

    /// `m`, the input dimension.
    pub fn inputs(&self) -> usize {
        self.0.inputs
    }

    /// `l`, the number of neurons.
    pub fn neurons(&self) -> usize {
        self.0.neurons
    }

    /// The exponent vector `e_i` of neuron `i` (0-based).
    pub fn exponent(&self, i: usize) -> &[u32] {
        let m = self.0.inputs;
        &self.0.exponents[i * m..(i + 1) * m]
    }

    /// `Phi(xi)`, (4).
    ///
    /// # Panics
    /// If `xi.len() != self.inputs()`.
    pub fn eval(&self, xi: &[f64]) -> DVector<f64> {
        let mut phi = DVector::zeros(self.neurons());
        self.eval_into(xi, phi.as_mut_slice());
        phi
    }

    /// `Phi(xi)`, (4), written into `phi`: one `tanh` an input, one multiplication every other
    /// neuron, and no allocation.
    ///
    /// # Panics
    /// If `xi.len() != self.inputs()` or `phi.len() != self.neurons()`.
    pub fn eval_into(&self, xi: &[f64], phi: &mut [f64]) {
        let terms = &*self.0;
        assert_eq!(xi.len(), terms.inputs, "HONN input dimension");
        assert_eq!(phi.len(), terms.neurons, "HONN output dimension");
        let head = phi.len().min(1 + terms.inputs);
        phi[0] = 1.0;
        for (p, x) in phi[1..head].iter_mut().zip(xi) {
            *p = x.tanh();
        }
        for (i, &(a, b)) in (head..).zip(&terms.products) {
            phi[i] = phi[a] * phi[b];
        }
    }
}

impl Terms {
    fn new(inputs: usize, neurons: usize) -> Self {
        let mut exponents = Vec::with_capacity(neurons);
        let mut degree = 0;
        while exponents.len() < neurons {
            let mut prefix = Vec::with_capacity(inputs);
            push_degree(inputs, degree, &mut prefix, &mut exponents, neurons);
            degree += 1;
        }
        let index: BTreeMap<&[u32], usize> =
            exponents.iter().enumerate().map(|(i, e)| (e.as_slice(), i)).collect();
        let pure = |j: usize, p: u32| {
            let mut e = vec![0; inputs];
            e[j] = p;
            index[e.as_slice()]
        };
        let products = exponents
            .iter()
            .skip(1 + inputs)
            .map(|e| {
                let j = e.iter().rposition(|&p| p > 0).expect("degree >= 2");
                let p = e[j];
                let mut rest = e.clone();
                rest[j] = 0;
                if rest.iter().any(|&q| q > 0) {
                    (index[rest.as_slice()], pure(j, p))
                } else {
                    let top = 1 << p.ilog2();
                    let low = if top == p { top / 2 } else { p - top };
                    (pure(j, low), pure(j, p - low))
                }
            })
            .collect();
        Self { inputs, neurons, exponents: exponents.concat(), products }
    }
}

/// Appends the exponent vectors of total degree `degree` over `remaining` more variables, in
/// descending lexicographic order, stopping once `out` holds `limit` vectors.
fn push_degree(remaining: usize, degree: u32, prefix: &mut Vec<u32>, out: &mut Vec<Vec<u32>>, limit: usize) {
    if out.len() >= limit {
        return;
    }
    if remaining == 1 {
        let mut e = prefix.clone();
        e.push(degree);
        out.push(e);
        return;
    }
    for first in (0..=degree).rev() {
        prefix.push(first);
        push_degree(remaining - 1, degree - first, prefix, out, limit);
        prefix.pop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn order_for_two_inputs_matches_the_spec() {
        let b = Basis::new(2, 12);
        let want: [[u32; 2]; 12] =
            [[0, 0], [1, 0], [0, 1], [2, 0], [1, 1], [0, 2], [3, 0], [2, 1], [1, 2], [0, 3], [4, 0], [3, 1]];
        for (i, w) in want.iter().enumerate() {
            assert_eq!(b.exponent(i), w, "neuron {i}");
        }
    }

    #[test]
    fn ten_and_twenty_neurons_over_three_inputs_are_the_full_quadratic_and_cubic() {
        let q = Basis::new(3, 10);
        assert!((0..10).all(|i| q.exponent(i).iter().sum::<u32>() <= 2));
        assert_eq!(q.exponent(9), &[0, 0, 2]);
        let c = Basis::new(3, 20);
        assert_eq!(c.exponent(10), &[3, 0, 0]);
        assert_eq!(c.exponent(19), &[0, 0, 3]);
        let mut all: Vec<_> = (0..20).map(|i| c.exponent(i).to_vec()).collect();
        all.dedup();
        all.sort();
        all.dedup();
        assert_eq!(all.len(), 20, "no exponent vector repeats");
    }

    #[test]
    fn eval_is_the_product_of_tanh_powers() {
        let b = Basis::new(2, 6);
        let (x, y) = (0.3_f64, -1.2_f64);
        let (tx, ty) = (x.tanh(), y.tanh());
        let phi = b.eval(&[x, y]);
        let want = [1.0, tx, ty, tx * tx, tx * ty, ty * ty];
        for (i, w) in want.iter().enumerate() {
            assert!((phi[i] - w).abs() < 1e-15, "phi[{i}] = {} != {w}", phi[i]);
        }
    }

    /// (4) as written: the product over the inputs in order of `tanh(xi_j)^{e_ij}`.
    fn product_of_powers(b: &Basis, xi: &[f64]) -> Vec<f64> {
        (0..b.neurons())
            .map(|i| {
                b.exponent(i)
                    .iter()
                    .zip(xi)
                    .filter(|(p, _)| **p > 0)
                    .map(|(p, x)| x.tanh().powi(*p as i32))
                    .product::<f64>()
            })
            .collect()
    }

    #[test]
    fn eval_is_the_product_of_powers_bit_for_bit() {
        // Full degrees 16 (m = 1), 6 (m = 2), 4 (m = 3), 3 (m = 11: chain10's last), and part of
        // degree 4 (m = 4).
        for (m, l) in [(1, 17), (2, 28), (3, 35), (4, 40), (11, 364)] {
            let b = Basis::new(m, l);
            for s in 0..50 {
                let xi: Vec<f64> = (0..m).map(|j| ((s * 7 + j * 13) % 41) as f64 * 0.17 - 3.4).collect();
                let want = product_of_powers(&b, &xi);
                let got = b.eval(&xi);
                for i in 0..l {
                    assert_eq!(got[i].to_bits(), want[i].to_bits(), "m {m}, neuron {i}, xi {xi:?}");
                }
            }
        }
    }

    #[test]
    fn bases_of_one_shape_share_their_terms_while_one_is_alive() {
        let a = Basis::new(5, 33);
        let b = Basis::new(5, 33);
        assert!(Arc::ptr_eq(&a.0, &b.0), "one copy");
        let other = Basis::new(5, 34);
        assert!(!Arc::ptr_eq(&a.0, &other.0), "another shape, other terms");
        assert_eq!(other.exponent(33), Basis::new(5, 40).exponent(33));
        drop((a, b));
        assert_eq!(Basis::new(5, 33).neurons(), 33, "made again once none is alive");
    }

    #[test]
    fn basis_is_bounded_by_one_elementwise() {
        let b = Basis::new(3, 20);
        let phi = b.eval(&[50.0, -50.0, 3.0]);
        assert!(phi.iter().all(|v| v.abs() <= 1.0));
    }
}
