//! `etcnet.sweep` and `etcnet.fleet`: `sim::sweep` and `sim::fleet`, as `etcnet sweep` and
//! `etcnet fleet` run them, their results as columns (numpy arrays).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, PoisonError};

use numpy::PyArray1;
use proto::Clock;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyString};
use sim::fleet::Vary;
use sim::fleet::summary::{FleetSummary, peak_rss_mib};
use sim::sweep::{Axis, Row};

use crate::scenario::{overrides_of, raise, type_name, value_text};
use crate::signals::Watch;

/// The most points a sweep may have.
pub const MAX_POINTS: usize = 100_000;

/// The grid as `--grid KEY=V1,V2,...` axes, in the dict's order.
fn axes(grid: &Bound<'_, PyDict>) -> PyResult<Vec<Axis>> {
    let mut axes = Vec::with_capacity(grid.len());
    let mut points: usize = 1;
    for (key, values) in grid.iter() {
        let key: String = key.extract().map_err(|_| {
            pyo3::exceptions::PyTypeError::new_err(format!(
                "grid: a key must be a dotted str, got {}",
                type_name(&key)
            ))
        })?;
        if values.cast::<PyString>().is_ok() {
            return Err(pyo3::exceptions::PyTypeError::new_err(format!(
                "grid: `{key}`: expected a list of values, got a str"
            )));
        }
        let values: Vec<String> = values
            .try_iter()
            .map_err(|_| {
                pyo3::exceptions::PyTypeError::new_err(format!(
                    "grid: `{key}`: expected a list of values, got {}",
                    type_name(&values)
                ))
            })?
            .map(|v| value_text(&key, &v?))
            .collect::<PyResult<_>>()?;
        if values.is_empty() {
            return Err(raise(format!("grid: `{key}` has no values"), Some(&key)));
        }
        points = points.saturating_mul(values.len());
        if points > MAX_POINTS {
            return Err(PyValueError::new_err(format!("grid: more than {MAX_POINTS} points")));
        }
        axes.push(Axis { key, values });
    }
    Ok(axes)
}

/// Runs every point of the cartesian `grid` (a dict from dotted key to a list of values) on
/// `scenario` with `overrides`, as `etcnet sweep` does (its default pattern: centralized), in
/// parallel. Returns sweep.csv's columns: each grid key (the values as given, as str), then
/// `events`, `trigger_rate`, `mste` and the flags `diverged`, `deadlocked`, `pareto` as numpy
/// arrays. The GIL is released; Ctrl-C interrupts it between batches of points.
#[pyfunction]
#[pyo3(signature = (scenario, grid, *, overrides=None, pattern="centralized"))]
pub fn sweep<'py>(
    py: Python<'py>,
    scenario: &str,
    grid: &Bound<'py, PyDict>,
    overrides: Option<&Bound<'py, PyDict>>,
    pattern: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let pattern = crate::simulate::pattern_of(pattern)?;
    let set = overrides_of(overrides)?;
    let grid = axes(grid)?;
    let points = sim::sweep::points(scenario, &set, &grid).map_err(|e| raise(format!("{e:#}"), None))?;
    for p in &points {
        crate::simulate::lockstep_link(&p.scenario)?;
    }
    let name = points[0].scenario.name.clone();
    let batch = std::thread::available_parallelism().map_or(2, |n| n.get()) * 2;
    let (mut rows, watch) = py.detach(|| {
        let mut watch = Watch::default();
        let mut rows: Vec<Row> = Vec::with_capacity(points.len());
        let mut left = points.into_iter();
        loop {
            let chunk: Vec<_> = left.by_ref().take(batch).collect();
            if chunk.is_empty() || watch.check() {
                break;
            }
            let done = sim::sweep::evaluate(&name, pattern, &grid, chunk, || {}, &AtomicBool::new(false));
            rows.extend(done.expect("never stopped").rows);
        }
        (rows, watch)
    });
    watch.result()?;
    // The front over every point (each batch marked its own).
    sim::sweep::mark_front(&mut rows);
    let out = PyDict::new(py);
    for (i, a) in grid.iter().enumerate() {
        out.set_item(&a.key, PyList::new(py, rows.iter().map(|r| r.values[i].clone()))?)?;
    }
    out.set_item("events", PyArray1::from_iter(py, rows.iter().map(|r| r.figures.events)))?;
    out.set_item("trigger_rate", PyArray1::from_iter(py, rows.iter().map(|r| r.figures.trigger_rate)))?;
    out.set_item("mste", PyArray1::from_iter(py, rows.iter().map(|r| r.figures.mste)))?;
    out.set_item("diverged", PyArray1::from_iter(py, rows.iter().map(Row::diverged)))?;
    out.set_item("deadlocked", PyArray1::from_iter(py, rows.iter().map(Row::deadlocked)))?;
    out.set_item("pareto", PyArray1::from_iter(py, rows.iter().map(|r| r.pareto)))?;
    Ok(out)
}

/// `loops` loops of `scenario` (with `overrides`, and `vary` rules `KEY=SPEC` as `--vary` takes
/// them, drawn with `seed`) on the scenario's one shared medium, lock-step, as `etcnet fleet`
/// runs them. Returns its JSON summary as a dict, `per_loop` as columns: `events`, `mste`,
/// `diverged` (bool) and the medium's counts `offered`, `delivered`, `dropped`, `delayed`,
/// `held`, one entry per loop. The GIL is released; Ctrl-C interrupts it.
#[pyfunction]
#[pyo3(signature = (scenario="paper_watch", loops=1, *, overrides=None, vary=None, seed=0))]
pub fn fleet<'py>(
    py: Python<'py>,
    scenario: &str,
    loops: usize,
    overrides: Option<&Bound<'py, PyDict>>,
    vary: Option<Vec<String>>,
    seed: u64,
) -> PyResult<Bound<'py, PyDict>> {
    let set = overrides_of(overrides)?;
    let vary: Vec<Vary> = vary
        .unwrap_or_default()
        .iter()
        .map(|v| {
            v.parse::<Vary>().map_err(|e| raise(format!("vary: {e}"), v.split_once('=').map(|(k, _)| k)))
        })
        .collect::<PyResult<_>>()?;
    let sim::fleet::Loops { scenarios, loop_bytes } =
        sim::fleet::loops(scenario, &set, &vary, loops, seed).map_err(|e| raise(format!("{e:#}"), None))?;
    crate::simulate::lockstep_link(&scenarios[0])?;
    let medium = scenarios[0].medium.clone();
    let (results, seconds, watch) = py.detach(|| {
        let start = std::time::Instant::now();
        // Told of the loop-steps done, from any of the fleet's threads.
        let (watch, stop) = (Mutex::new(Watch::default()), AtomicBool::new(false));
        let progress = |_| {
            if watch.lock().unwrap_or_else(PoisonError::into_inner).check() {
                stop.store(true, Ordering::Relaxed);
            }
        };
        let results = sim::fleet::run(&scenarios, &medium, false, progress, &stop);
        (results, start.elapsed().as_secs_f64(), watch.into_inner().unwrap_or_else(PoisonError::into_inner))
    });
    watch.result()?;
    let results = results.expect("a fleet stops only when a signal handler raised");
    let mut summary = FleetSummary::of(&results).described(
        &scenarios[0].name,
        Clock::Lockstep,
        &medium,
        seed,
        &vary,
        seconds,
    );
    summary.peak_rss_mib = peak_rss_mib();
    summary.estimated_kib_a_loop = Some(loop_bytes as f64 / 1024.0);
    let dict = crate::convert::serialized(py, &summary)?.into_bound(py).cast_into::<PyDict>()?;
    let lines = &summary.per_loop;
    let per_loop = PyDict::new(py);
    per_loop.set_item("events", PyArray1::from_iter(py, lines.iter().map(|l| l.events)))?;
    per_loop.set_item("mste", PyArray1::from_iter(py, lines.iter().map(|l| l.mste)))?;
    per_loop.set_item("diverged", PyArray1::from_iter(py, lines.iter().map(|l| l.diverged.is_some())))?;
    let medium: Vec<&sim::fleet::MediumCount> = lines.iter().map(|l| &l.medium).collect();
    let counts =
        |of: fn(&sim::fleet::MediumCount) -> u64| PyArray1::from_iter(py, medium.iter().map(|m| of(m)));
    per_loop.set_item("offered", counts(|m| m.offered))?;
    per_loop.set_item("delivered", counts(|m| m.delivered))?;
    per_loop.set_item("dropped", counts(|m| m.dropped))?;
    per_loop.set_item("delayed", counts(|m| m.delayed))?;
    per_loop.set_item("held", counts(|m| m.held))?;
    dict.set_item("per_loop", per_loop)?;
    Ok(dict)
}
