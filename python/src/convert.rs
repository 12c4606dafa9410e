//! Values between Rust and Python: JSON and TOML values as Python's own (dict, list, float,
//! int, str, bool, None), so that a summary reads in Python as it does in the CLI's JSON.

use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

/// `v` as Python values; a number keeps its exact `f64` (or integer).
pub fn json(py: Python<'_>, v: &serde_json::Value) -> PyResult<Py<PyAny>> {
    use serde_json::Value;
    Ok(match v {
        Value::Null => py.None(),
        Value::Bool(b) => b.into_pyobject(py)?.to_owned().into_any().unbind(),
        Value::Number(n) => match (n.as_u64(), n.as_i64()) {
            (Some(u), _) => u.into_pyobject(py)?.into_any().unbind(),
            (None, Some(i)) => i.into_pyobject(py)?.into_any().unbind(),
            _ => n.as_f64().unwrap_or(f64::NAN).into_pyobject(py)?.into_any().unbind(),
        },
        Value::String(s) => s.into_pyobject(py)?.into_any().unbind(),
        Value::Array(items) => {
            let list = PyList::empty(py);
            for item in items {
                list.append(json(py, item)?)?;
            }
            list.into_any().unbind()
        }
        Value::Object(map) => {
            let dict = PyDict::new(py);
            for (k, item) in map {
                dict.set_item(k, json(py, item)?)?;
            }
            dict.into_any().unbind()
        }
    })
}

/// Anything serde serialises, as Python values (through [`json`]).
pub fn serialized(py: Python<'_>, v: &impl serde::Serialize) -> PyResult<Py<PyAny>> {
    let value = serde_json::to_value(v)
        .map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(format!("cannot convert a summary: {e}")))?;
    json(py, &value)
}

/// A TOML value as Python values (tables as dicts, in their order).
pub fn toml(py: Python<'_>, v: &toml::Value) -> PyResult<Py<PyAny>> {
    use toml::Value;
    Ok(match v {
        Value::String(s) => s.into_pyobject(py)?.into_any().unbind(),
        Value::Integer(i) => i.into_pyobject(py)?.into_any().unbind(),
        Value::Float(f) => f.into_pyobject(py)?.into_any().unbind(),
        Value::Boolean(b) => b.into_pyobject(py)?.to_owned().into_any().unbind(),
        Value::Datetime(d) => d.to_string().into_pyobject(py)?.into_any().unbind(),
        Value::Array(items) => {
            let list = PyList::empty(py);
            for item in items {
                list.append(toml(py, item)?)?;
            }
            list.into_any().unbind()
        }
        Value::Table(t) => table(py, t)?.into_any().unbind(),
    })
}

pub fn table<'py>(py: Python<'py>, t: &toml::Table) -> PyResult<Bound<'py, PyDict>> {
    let dict = PyDict::new(py);
    for (k, item) in t {
        dict.set_item(k, toml(py, item)?)?;
    }
    Ok(dict)
}
