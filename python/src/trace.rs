//! A run's trace as numpy arrays, one per column of the CSV trace (`sim::trace::header`): `k`,
//! `y`, `yd`, `z1`, `x1..xn`, `xhat1..xhatn`, `u`, `J`, `event` (bool), `theta1..thetan`, `wc`,
//! `wa`. Gathered column by column as the records stream by: no record is kept.

use numpy::PyArray1;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use sim::trace::Record;

/// The largest trace kept in memory, in bytes (1 GiB): a longer run is summed without one
/// (`trace=False`).
pub const MAX_BYTES: u64 = 1 << 30;

/// Refuses a trace of `s` larger than [`MAX_BYTES`], saying how to run without one.
pub fn check_size(s: &proto::Scenario) -> PyResult<()> {
    let columns = sim::trace::header(s.n).len() as u64;
    let bytes = s.steps.saturating_mul(columns).saturating_mul(8);
    if bytes > MAX_BYTES {
        return Err(pyo3::exceptions::PyValueError::new_err(format!(
            "trace: {} steps of order {} make a trace of {:.1} GiB, over the 1 GiB cap; pass trace=False (the figures are summed without one)",
            s.steps,
            s.n,
            bytes as f64 / (1u64 << 30) as f64
        )));
    }
    Ok(())
}

/// The trace's columns so far.
#[derive(Debug, Default)]
pub struct Columns {
    n: usize,
    k: Vec<u64>,
    event: Vec<bool>,
    /// Every `f64` column, in [`sim::trace::header`] order (`k` and `event` left out).
    values: Vec<Vec<f64>>,
}

impl Columns {
    /// For order `n`, room for `steps` records.
    pub fn new(n: usize, steps: usize) -> Self {
        let floats = 3 + 2 * n + 2 + n + 2;
        Self {
            n,
            k: Vec::with_capacity(steps),
            event: Vec::with_capacity(steps),
            values: (0..floats).map(|_| Vec::with_capacity(steps)).collect(),
        }
    }

    pub fn push(&mut self, r: &Record) {
        self.k.push(r.k);
        self.event.push(r.event);
        let scalars = [r.y, r.yd, r.z1];
        let tail = [r.u, r.j];
        let norms = [r.wc, r.wa];
        let row = scalars.iter().chain(&r.x).chain(&r.xhat).chain(&tail).chain(&r.theta).chain(&norms);
        for (column, v) in self.values.iter_mut().zip(row) {
            column.push(*v);
        }
    }

    /// The columns as a dict from name to numpy array, in the CSV trace's order.
    pub fn into_dict(self, py: Python<'_>) -> PyResult<Py<PyDict>> {
        let dict = PyDict::new(py);
        let mut values = self.values.into_iter();
        for name in sim::trace::header(self.n) {
            match name.as_str() {
                "k" => dict.set_item(name, PyArray1::from_vec(py, self.k.clone()))?,
                "event" => dict.set_item(name, PyArray1::from_vec(py, self.event.clone()))?,
                _ => dict.set_item(name, PyArray1::from_vec(py, values.next().unwrap_or_default()))?,
            }
        }
        Ok(dict.unbind())
    }
}
