//! `etcnet.scenario`: a shipped scenario or a TOML file, with overrides exactly as the CLI's
//! `--set KEY=VALUE` takes them, loaded and checked by `proto` (the CLI's own validation).

use std::path::PathBuf;

use proto::{Override, ScenarioError as Invalid};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};

use crate::ScenarioError;

/// A resolved, validated scenario. Made by `etcnet.scenario(...)`.
#[pyclass(module = "etcnet", frozen)]
#[derive(Clone)]
pub struct Scenario {
    pub inner: proto::Scenario,
}

#[pymethods]
impl Scenario {
    /// The scenario's name (a shipped one's, or the file's `name`).
    #[getter]
    fn name(&self) -> &str {
        &self.inner.name
    }

    /// `n`, the plant's order.
    #[getter]
    fn n(&self) -> usize {
        self.inner.n
    }

    /// `K`, the number of steps.
    #[getter]
    fn steps(&self) -> u64 {
        self.inner.steps
    }

    /// The resolved scenario as nested dicts (every default written out, as `toml()`).
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let table: toml::Table = self.inner.to_toml_resolved().parse().map_err(|e: toml::de::Error| {
            pyo3::exceptions::PyRuntimeError::new_err(format!("cannot read back the scenario: {e}"))
        })?;
        crate::convert::table(py, &table)
    }

    /// The resolved scenario as TOML text (loads back to the same scenario).
    fn toml(&self) -> String {
        self.inner.to_toml_resolved()
    }

    /// A copy with `overrides` applied (dotted keys, as `etcnet.scenario` takes them).
    fn replace(&self, overrides: &Bound<'_, PyDict>) -> PyResult<Scenario> {
        let set = overrides_of(Some(overrides))?;
        let inner = proto::Scenario::from_toml(&self.inner.name, &self.inner.to_toml_resolved(), &set)
            .map_err(error)?;
        Ok(Scenario { inner })
    }

    fn __repr__(&self) -> String {
        format!("Scenario(name={:?}, n={}, steps={})", self.inner.name, self.inner.n, self.inner.steps)
    }

    fn __eq__(&self, other: &Bound<'_, PyAny>) -> bool {
        other
            .cast::<Scenario>()
            .is_ok_and(|o| o.get().inner.to_toml_resolved() == self.inner.to_toml_resolved())
    }
}

/// Loads a shipped scenario by name (`paper`, `paper_kmax`, ...) or a TOML file by path, then
/// applies `overrides`, a dict of dotted keys as `--set` takes them
/// (`{"trigger.kmax": 3, "steps": 500}`; `None` removes an optional key; a string is taken as
/// the command line takes it). Raises `ScenarioError` naming the key (or the file).
#[pyfunction]
#[pyo3(signature = (name_or_path, overrides=None))]
pub fn scenario(
    name_or_path: &Bound<'_, PyAny>,
    overrides: Option<&Bound<'_, PyDict>>,
) -> PyResult<Scenario> {
    let name = name_of(name_or_path)?;
    let set = overrides_of(overrides)?;
    let inner = proto::Scenario::load(&name, &set).map_err(error)?;
    Ok(Scenario { inner })
}

/// The names of the shipped scenarios.
#[pyfunction]
pub fn scenarios() -> Vec<&'static str> {
    proto::scenario::BUILTIN.iter().map(|(n, _)| *n).collect()
}

/// A `Scenario`, or a name or path loaded as it is (no overrides).
pub fn resolve(arg: &Bound<'_, PyAny>) -> PyResult<proto::Scenario> {
    if let Ok(s) = arg.cast::<Scenario>() {
        return Ok(s.get().inner.clone());
    }
    let name = name_of(arg).map_err(|_| {
        PyTypeError::new_err(format!(
            "scenario: expected an etcnet.Scenario, a shipped scenario's name or a path, got {}",
            type_name(arg)
        ))
    })?;
    proto::Scenario::load(&name, &[]).map_err(error)
}

fn name_of(arg: &Bound<'_, PyAny>) -> PyResult<String> {
    if let Ok(s) = arg.cast::<PyString>() {
        return Ok(s.to_cow()?.into_owned());
    }
    match arg.extract::<PathBuf>() {
        Ok(p) => p
            .to_str()
            .map(str::to_string)
            .ok_or_else(|| ScenarioError::new_err(format!("scenario path `{}` is not UTF-8", p.display()))),
        Err(_) => Err(PyTypeError::new_err(format!(
            "name_or_path: expected a str or a path, got {}",
            type_name(arg)
        ))),
    }
}

pub fn type_name(v: &Bound<'_, PyAny>) -> String {
    v.get_type().name().map_or_else(|_| "?".to_string(), |n| n.to_string())
}

/// The dict's items as `--set KEY=VALUE` overrides, in its order.
pub fn overrides_of(overrides: Option<&Bound<'_, PyDict>>) -> PyResult<Vec<Override>> {
    let Some(dict) = overrides else { return Ok(Vec::new()) };
    let mut set = Vec::with_capacity(dict.len());
    for (key, value) in dict.iter() {
        let key: String = key.extract().map_err(|_| {
            PyTypeError::new_err(format!("overrides: a key must be a dotted str, got {}", type_name(&key)))
        })?;
        let text = value_text(&key, &value)?;
        let o: Override = format!("{key}={text}")
            .parse()
            .map_err(|reason: String| raise(format!("--set {key}={text}: {reason}"), Some(&key)))?;
        set.push(o);
    }
    Ok(set)
}

/// A Python value of `key` as `--set KEY=VALUE` writes VALUE: a str as it is, None as `none`,
/// anything else as TOML.
pub fn value_text(key: &str, value: &Bound<'_, PyAny>) -> PyResult<String> {
    Ok(match value.cast::<PyString>() {
        Ok(s) => s.to_cow()?.into_owned(),
        Err(_) if value.is_none() => "none".to_string(),
        Err(_) => toml_value(key, value)?.to_string(),
    })
}

/// A Python value as the TOML value `--set` would read (bool, int, float, lists and dicts of
/// those, and strings inside them).
fn toml_value(key: &str, v: &Bound<'_, PyAny>) -> PyResult<toml::Value> {
    use toml::Value;
    if let Ok(b) = v.cast::<PyBool>() {
        return Ok(Value::Boolean(b.is_true()));
    }
    if v.cast::<PyInt>().is_ok() {
        let i: i64 =
            v.extract().map_err(|_| raise(format!("overrides: `{key}`: {v} is out of range"), Some(key)))?;
        return Ok(Value::Integer(i));
    }
    if let Ok(f) = v.cast::<PyFloat>() {
        return Ok(Value::Float(f.value()));
    }
    if let Ok(s) = v.cast::<PyString>() {
        return Ok(Value::String(s.to_cow()?.into_owned()));
    }
    if v.cast::<PyList>().is_ok() || v.cast::<PyTuple>().is_ok() {
        let items: PyResult<Vec<Value>> = v.try_iter()?.map(|item| toml_value(key, &item?)).collect();
        return Ok(Value::Array(items?));
    }
    if let Ok(d) = v.cast::<PyDict>() {
        let mut t = toml::Table::new();
        for (k, item) in d.iter() {
            let k: String = k.extract()?;
            t.insert(k, toml_value(key, &item)?);
        }
        return Ok(Value::Table(t));
    }
    // numpy scalars and the like: anything that says it is a float.
    if let Ok(f) = v.extract::<f64>() {
        return Ok(Value::Float(f));
    }
    Err(PyTypeError::new_err(format!(
        "overrides: `{key}`: expected a bool, int, float, str, list, dict or None, got {}",
        type_name(v)
    )))
}

/// `etcnet.ScenarioError` with `message` and the key it is about (its `key` attribute).
pub fn raise(message: String, key: Option<&str>) -> PyErr {
    let err = ScenarioError::new_err(message);
    Python::attach(|py| {
        let _ = err.value(py).setattr("key", key);
    });
    err
}

/// `proto`'s error as `etcnet.ScenarioError`, its `key` attribute the key it names, if any.
pub fn error(e: Invalid) -> PyErr {
    let key = match &e {
        Invalid::Invalid { key, .. } => Some(key.clone()),
        Invalid::BadOverride { arg, .. } => arg.split_once('=').map(|(k, _)| k.trim().to_string()),
        _ => None,
    };
    raise(e.to_string(), key.as_deref())
}
