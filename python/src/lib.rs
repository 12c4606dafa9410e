//! `etcnet._etcnet`, the Rust side of the Python package `etcnet` (python/etcnet): the
//! project's own libraries called from Python, nothing of the scheme written again. A scenario
//! is loaded and checked by `proto` ([`scenario`]), simulated by `sim` ([`simulate`]).
//!
//! Every error from Python's side of the call is a Python exception naming what is wrong; the
//! interpreter never sees a panic. Long runs release the GIL and look at Python's signals every
//! [`signals::EVERY`] steps, so that Ctrl-C interrupts them.

mod convert;
mod plant;
mod recording;
mod scenario;
mod signals;
mod simulate;
mod sweep;
mod trace;

use pyo3::prelude::*;

pyo3::create_exception!(
    etcnet,
    ScenarioError,
    pyo3::exceptions::PyValueError,
    "A scenario that cannot be loaded or is not valid: its message names the key (or the file)."
);

#[pymodule]
fn _etcnet(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("ScenarioError", m.py().get_type::<ScenarioError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("TRANSPORTS", plant::TRANSPORTS)?;
    m.add_class::<scenario::Scenario>()?;
    m.add_class::<simulate::SimResult>()?;
    m.add_function(wrap_pyfunction!(scenario::scenario, m)?)?;
    m.add_function(wrap_pyfunction!(scenario::scenarios, m)?)?;
    m.add_function(wrap_pyfunction!(simulate::simulate, m)?)?;
    m.add_function(wrap_pyfunction!(sweep::sweep, m)?)?;
    m.add_function(wrap_pyfunction!(sweep::fleet, m)?)?;
    m.add_function(wrap_pyfunction!(recording::read_recording, m)?)?;
    m.add_function(wrap_pyfunction!(recording::replay, m)?)?;
    m.add_function(wrap_pyfunction!(recording::read_trace, m)?)?;
    m.add_function(wrap_pyfunction!(recording::read_report, m)?)?;
    m.add_function(wrap_pyfunction!(plant::serve_plant, m)?)?;
    Ok(())
}
