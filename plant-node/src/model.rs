//! The built-in plants' `f`, without the disturbance.

use nalgebra::DVector;
use proto::scenario::PlantModel;

/// `f(x, u)` of `model`, written into `next` (of `x`'s length): no allocation.
pub fn f_into(model: PlantModel, x: &DVector<f64>, u: f64, next: &mut DVector<f64>) {
    match model {
        PlantModel::Paper => next.copy_from_slice(&paper(x[0], x[1], u)),
        PlantModel::ThirdOrder => next.copy_from_slice(&third_order(x[0], x[1], x[2], u)),
        PlantModel::Chain => chain(x, u, next),
    }
}

/// (81): `f1 = 0.2 x1^2 x2 / (1 + x1^2) + 0.5 x2`,
/// `f2 = x1 / (1 + x1^2 + x2^2) + u + 0.2 sin(u)`.
fn paper(x1: f64, x2: f64, u: f64) -> [f64; 2] {
    let f1 = 0.2 * x1 * x1 * x2 / (1.0 + x1 * x1) + 0.5 * x2;
    let f2 = x1 / (1.0 + x1 * x1 + x2 * x2) + u + 0.2 * u.sin();
    [f1, f2]
}

/// A third-order pure-feedback plant in the paper's class (Assumptions 1-2: each `f_i` smooth,
/// `0 < g_lo <= df_i/dx_{i+1} <= g_hi`, and `df_n/du` likewise):
///
/// - `f1 = 0.2 x1^2 x2 / (1 + x1^2) + 0.5 x2`, so `df1/dx2` is in `[0.5, 0.7]`;
/// - `f2 = 0.2 x1 / (1 + x2^2) + 0.5 x3 + 0.1 sin(x3)`, so `df2/dx3` is in `[0.4, 0.6]`;
/// - `f3 = 0.5 x1 x2 / (1 + x1^2 + x2^2 + x3^2) + u + 0.2 sin(u)`, so `df3/du` is in `[0.8, 1.2]`.
fn third_order(x1: f64, x2: f64, x3: f64, u: f64) -> [f64; 3] {
    let f1 = 0.2 * x1 * x1 * x2 / (1.0 + x1 * x1) + 0.5 * x2;
    let f2 = 0.2 * x1 / (1.0 + x2 * x2) + 0.5 * x3 + 0.1 * x3.sin();
    let f3 = 0.5 * x1 * x2 / (1.0 + x1 * x1 + x2 * x2 + x3 * x3) + u + 0.2 * u.sin();
    [f1, f2, f3]
}

/// A pure-feedback chain of any order `n >= 2` (for cost benchmarks at larger `n`):
///
/// - `f_i = 0.5 x_{i+1} + 0.2 x_i^2 x_{i+1} / (1 + x_i^2)` for `i < n`, so `df_i/dx_{i+1}` is in
///   `[0.5, 0.7]`;
/// - `f_n = 0.3 x1 / (1 + |x|^2) + u + 0.2 sin(u)`, so `df_n/du` is in `[0.8, 1.2]`.
fn chain(x: &DVector<f64>, u: f64, next: &mut DVector<f64>) {
    let n = x.len();
    for i in 0..n - 1 {
        let (xi, x_next) = (x[i], x[i + 1]);
        next[i] = 0.5 * x_next + 0.2 * xi * xi * x_next / (1.0 + xi * xi);
    }
    next[n - 1] = 0.3 * x[0] / (1.0 + x.norm_squared()) + u + 0.2 * u.sin();
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f(model: PlantModel, x: &DVector<f64>, u: f64) -> DVector<f64> {
        let mut next = DVector::zeros(x.len());
        f_into(model, x, u, &mut next);
        next
    }

    #[test]
    fn one_chain_step_by_hand() {
        let x = DVector::from_vec(vec![0.5, -0.4, 0.2, 1.0]);
        let u = 0.3;
        let f = f(PlantModel::Chain, &x, u);
        let want = [
            0.5 * -0.4 + 0.2 * 0.25 * -0.4 / 1.25,
            0.5 * 0.2 + 0.2 * 0.16 * 0.2 / 1.16,
            0.5 * 1.0 + 0.2 * 0.04 * 1.0 / 1.04,
            0.3 * 0.5 / (1.0 + 0.25 + 0.16 + 0.04 + 1.0) + 0.3 + 0.2 * 0.3_f64.sin(),
        ];
        assert_eq!(f.len(), 4);
        for (i, w) in want.iter().enumerate() {
            assert!((f[i] - w).abs() < 1e-15, "f{} = {}, want {w}", i + 1, f[i]);
        }
    }

    #[test]
    fn a_chain6_plant_step_adds_the_disturbance_to_the_last_state() {
        let mut s = proto::Scenario::load("chain6", &[]).unwrap();
        s.plant.x0 = vec![0.1, 0.2, -0.3, 0.4, -0.5, 0.6];
        let mut p = crate::Plant::new(&s);
        let x = DVector::from_column_slice(&s.plant.x0);
        p.step(-0.2);
        let mut want = f(PlantModel::Chain, &x, -0.2);
        want[5] += 0.01 * 0.1_f64.cos();
        assert_eq!(p.state().len(), 6);
        assert!((p.state() - want).amax() < 1e-15);
    }

    #[test]
    fn the_second_order_chain_is_the_paper_s_first_row() {
        let x = DVector::from_vec(vec![0.7, -0.3]);
        let (c, p) = (f(PlantModel::Chain, &x, 0.1), f(PlantModel::Paper, &x, 0.1));
        assert!((c[0] - p[0]).abs() < 1e-15);
    }
}
