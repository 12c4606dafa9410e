//! The high-order neural network (HONN) basis of the paper, (4):
//! `phi_i(xi) = prod_j tanh(xi_j)^{e_ij}`.
//!
//! The exponent vectors `e_i` are listed by total degree `d = 0, 1, 2, ...` (the constant `1` is
//! the first neuron), inside one degree in descending lexicographic order, and the first `l` are
//! kept. For `m = 2`: `(0,0) (1,0) (0,1) (2,0) (1,1) (0,2) (3,0) ...`.

use nalgebra::DVector;

/// A HONN basis `Phi: R^m -> R^l`.
#[derive(Debug, Clone, PartialEq)]
pub struct Basis {
    inputs: usize,
    exponents: Vec<Vec<u32>>,
}

impl Basis {
    /// The first `neurons` monomials over `inputs` variables, in the order of (4) above.
    ///
    /// # Panics
    /// If `inputs` or `neurons` is zero (scenario validation refuses both before this is reached).
    pub fn new(inputs: usize, neurons: usize) -> Self {
        assert!(inputs > 0 && neurons > 0, "a HONN basis needs inputs and neurons");
        let mut exponents = Vec::with_capacity(neurons);
        let mut degree = 0;
        while exponents.len() < neurons {
            let mut prefix = Vec::with_capacity(inputs);
            push_degree(inputs, degree, &mut prefix, &mut exponents, neurons);
            degree += 1;
        }
        Self { inputs, exponents }
    }

    /// `m`, the input dimension.
    pub fn inputs(&self) -> usize {
        self.inputs
    }

    /// `l`, the number of neurons.
    pub fn neurons(&self) -> usize {
        self.exponents.len()
    }

    /// The exponent vector `e_i` of neuron `i` (0-based).
    pub fn exponent(&self, i: usize) -> &[u32] {
        &self.exponents[i]
    }

    /// `Phi(xi)`.
    ///
    /// # Panics
    /// If `xi.len() != self.inputs()`.
    pub fn eval(&self, xi: &[f64]) -> DVector<f64> {
        assert_eq!(xi.len(), self.inputs, "HONN input dimension");
        let t: Vec<f64> = xi.iter().map(|v| v.tanh()).collect();
        DVector::from_iterator(
            self.exponents.len(),
            self.exponents.iter().map(|e| {
                e.iter()
                    .zip(&t)
                    .filter(|(p, _)| **p > 0)
                    .map(|(p, tj)| tj.powi(*p as i32))
                    .product::<f64>()
            }),
        )
    }
}

/// Appends the exponent vectors of total degree `degree` over `remaining` more variables, in
/// descending lexicographic order, stopping once `out` holds `limit` vectors.
fn push_degree(
    remaining: usize,
    degree: u32,
    prefix: &mut Vec<u32>,
    out: &mut Vec<Vec<u32>>,
    limit: usize,
) {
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
        let want: [[u32; 2]; 12] = [
            [0, 0],
            [1, 0],
            [0, 1],
            [2, 0],
            [1, 1],
            [0, 2],
            [3, 0],
            [2, 1],
            [1, 2],
            [0, 3],
            [4, 0],
            [3, 1],
        ];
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

    #[test]
    fn basis_is_bounded_by_one_elementwise() {
        let b = Basis::new(3, 20);
        let phi = b.eval(&[50.0, -50.0, 3.0]);
        assert!(phi.iter().all(|v| v.abs() <= 1.0));
    }
}
