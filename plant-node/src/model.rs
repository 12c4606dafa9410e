//! The built-in plants' `f`, without the disturbance.

use nalgebra::DVector;
use proto::scenario::PlantModel;

/// `f(x, u)` of `model`.
pub fn f(model: PlantModel, x: &DVector<f64>, u: f64) -> DVector<f64> {
    match model {
        PlantModel::Paper => paper(x[0], x[1], u),
        PlantModel::ThirdOrder => third_order(x[0], x[1], x[2], u),
    }
}

/// (81): `f1 = 0.2 x1^2 x2 / (1 + x1^2) + 0.5 x2`,
/// `f2 = x1 / (1 + x1^2 + x2^2) + u + 0.2 sin(u)`.
fn paper(x1: f64, x2: f64, u: f64) -> DVector<f64> {
    let f1 = 0.2 * x1 * x1 * x2 / (1.0 + x1 * x1) + 0.5 * x2;
    let f2 = x1 / (1.0 + x1 * x1 + x2 * x2) + u + 0.2 * u.sin();
    DVector::from_vec(vec![f1, f2])
}

/// A third-order pure-feedback plant in the paper's class (Assumptions 1-2: each `f_i` smooth,
/// `0 < g_lo <= df_i/dx_{i+1} <= g_hi`, and `df_n/du` likewise):
///
/// - `f1 = 0.2 x1^2 x2 / (1 + x1^2) + 0.5 x2`, so `df1/dx2` is in `[0.5, 0.7]`;
/// - `f2 = 0.2 x1 / (1 + x2^2) + 0.5 x3 + 0.1 sin(x3)`, so `df2/dx3` is in `[0.4, 0.6]`;
/// - `f3 = 0.5 x1 x2 / (1 + x1^2 + x2^2 + x3^2) + u + 0.2 sin(u)`, so `df3/du` is in `[0.8, 1.2]`.
fn third_order(x1: f64, x2: f64, x3: f64, u: f64) -> DVector<f64> {
    let f1 = 0.2 * x1 * x1 * x2 / (1.0 + x1 * x1) + 0.5 * x2;
    let f2 = 0.2 * x1 / (1.0 + x2 * x2) + 0.5 * x3 + 0.1 * x3.sin();
    let f3 = 0.5 * x1 * x2 / (1.0 + x1 * x1 + x2 * x2 + x3 * x3) + u + 0.2 * u.sin();
    DVector::from_vec(vec![f1, f2, f3])
}
