//! `etcnet.sim`: `sim::simulate::simulate_with`, the same call as `etcnet sim`, its figures
//! summed by `sim::summary::Tally` as the CLI sums them: the same numbers to the bit.

use std::ops::ControlFlow;

use proto::{Pattern, Scenario};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use sim::summary::{Figures, Tally};

use crate::signals::Watch;
use crate::trace::Columns;

/// What one run adds up to, as the JSON summary of `etcnet sim --summary` has it, and its trace.
#[pyclass(module = "etcnet", frozen, get_all)]
pub struct SimResult {
    /// The scenario's name.
    pub scenario: String,
    /// `centralized` or `networked`.
    pub pattern: String,
    /// `K`, or the steps done before a divergence.
    pub steps: u64,
    /// Events, `k = 0` included.
    pub events: u64,
    /// `events / K`.
    pub trigger_rate: f64,
    /// `1 - trigger_rate`.
    pub savings: f64,
    /// `(1/K) sum z1(k)^2`.
    pub mste: f64,
    /// `mste / 2`.
    pub half_mste: f64,
    /// Why the run stopped early (`diverged at step k: x2 = inf`), or None.
    pub diverged: Option<String>,
    /// The warning of a loop that deadlocked or does not track, or None (event-triggered run).
    pub warning: Option<String>,
    /// Networked: each link's counts (dicts as in the JSON summary); empty when centralized.
    pub links: Py<PyAny>,
    /// The time-triggered run of the same scenario, or None.
    pub baseline: Option<Py<SimResult>>,
    /// Column name -> numpy array (the CSV trace's columns), or None without `trace=True`.
    pub trace: Option<Py<PyDict>>,
}

#[pymethods]
impl SimResult {
    fn __repr__(&self) -> String {
        format!(
            "SimResult(scenario={:?}, pattern={:?}, steps={}, events={}, mste={:e})",
            self.scenario, self.pattern, self.steps, self.events, self.mste
        )
    }
}

/// One run: its figures, links and (if kept) trace columns.
struct Run {
    figures: Figures,
    links: Vec<sim::links::LinkCount>,
    columns: Option<Columns>,
}

/// Runs `s` without the GIL, summing as `etcnet sim` does; stops at a Python exception from a
/// signal handler (Ctrl-C), which it returns.
fn run(py: Python<'_>, s: &Scenario, pattern: Pattern, keep: bool) -> PyResult<Run> {
    let capacity = usize::try_from(s.steps).unwrap_or(usize::MAX).min(s.step_capacity());
    let (figures, links, columns, watch) = py.detach(|| {
        let mut tally = Tally::default();
        let mut columns = keep.then(|| Columns::new(s.n, capacity));
        let mut watch = Watch::default();
        let end = sim::simulate::simulate_with(s, pattern, |r| {
            tally.add(r);
            if let Some(c) = &mut columns {
                c.push(r);
            }
            if watch.step() { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
        });
        (tally.figures(end.divergence.as_ref().map(ToString::to_string)), end.links, columns, watch)
    });
    watch.result()?;
    Ok(Run { figures, links, columns })
}

fn result(
    py: Python<'_>,
    s: &Scenario,
    pattern: Pattern,
    run: Run,
    warning: Option<String>,
) -> PyResult<SimResult> {
    let f = run.figures;
    Ok(SimResult {
        scenario: s.name.clone(),
        pattern: pattern.to_string(),
        steps: f.steps,
        events: f.events,
        trigger_rate: f.trigger_rate,
        savings: f.savings,
        mste: f.mste,
        half_mste: f.half_mste,
        diverged: f.diverged,
        warning,
        links: crate::convert::serialized(py, &run.links)?,
        baseline: None,
        trace: run.columns.map(|c| c.into_dict(py)).transpose()?,
    })
}

pub fn pattern_of(pattern: &str) -> PyResult<Pattern> {
    match pattern {
        "networked" => Ok(Pattern::Networked),
        "centralized" => Ok(Pattern::Centralized),
        other => Err(PyValueError::new_err(format!(
            "pattern: unknown pattern `{other}` (expected networked or centralized)"
        ))),
    }
}

/// The lock-step link check of `etcnet sim`: a delay in milliseconds is for real time only.
pub fn lockstep_link(s: &Scenario) -> PyResult<()> {
    s.link.check_clock(proto::Clock::Lockstep).map_err(|(key, reason)| {
        crate::scenario::raise(format!("scenario `{}`: key `{key}`: {reason}", s.name), Some(&key))
    })
}

/// Simulates `scenario` in this process, as `etcnet sim --pattern PATTERN` does: the same
/// figures to the bit (`mste`, `events`, ...), and with `baseline` the time-triggered run of the
/// same scenario beside it (`.baseline`). `trace=False` keeps no trace (memory does not grow with
/// the steps). The GIL is released while it runs; Ctrl-C interrupts it (KeyboardInterrupt).
#[pyfunction]
#[pyo3(name = "sim", signature = (scenario, pattern="networked", baseline=true, trace=true))]
pub fn simulate(
    py: Python<'_>,
    scenario: &Bound<'_, PyAny>,
    pattern: &str,
    baseline: bool,
    trace: bool,
) -> PyResult<SimResult> {
    let s = crate::scenario::resolve(scenario)?;
    let pattern = pattern_of(pattern)?;
    lockstep_link(&s)?;
    if trace {
        crate::trace::check_size(&s)?;
    }
    let event_triggered = run(py, &s, pattern, trace)?;
    let Some(()) = baseline.then_some(()) else {
        return result(py, &s, pattern, event_triggered, None);
    };
    let tt = s.time_triggered();
    let time_triggered = run(py, &tt, pattern, trace)?;
    let warning = sim::summary::tracking_warning(&event_triggered.figures, &time_triggered.figures);
    let base = result(py, &tt, pattern, time_triggered, None)?;
    let mut out = result(py, &s, pattern, event_triggered, warning)?;
    out.baseline = Some(Py::new(py, base)?);
    Ok(out)
}
