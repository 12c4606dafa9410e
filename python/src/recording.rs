//! `etcnet.read_recording` and `etcnet.replay`: a run's MCAP recording read by `record` (the
//! reader `etcnet inspect` and `etcnet replay` use) and laid out per topic as columns; and a
//! trace CSV read by `sim::trace`.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use numpy::PyArray1;
use numpy::prelude::*;
use proto::NodeId;
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use serde_json::{Map, Value};

use crate::scenario::overrides_of;

/// Why a recording cannot be read: the file (missing, too large, not a recording) named.
fn unreadable(e: String) -> PyErr {
    if e.contains("No such file") || e.contains("Permission denied") {
        PyOSError::new_err(e)
    } else {
        PyValueError::new_err(e)
    }
}

/// Reads the recording at `path` (an MCAP file of `etcnet run --record` or `etcnet sim
/// --record`). Returns `{"run": {...}, "topics": {topic: columns}}`: per topic (`/output/observer`,
/// `/event/controller`, ..., `/shell/plant`) a dict of columns, one entry per message in the
/// file's order: `log_time` and `publish_time` (int64, ns), then the decoded fields (`k`, `y`,
/// `xhat` as an array of rows, ...) and the times `sent_ns`, `received_ns`, `handled_ns`,
/// `latency_ns` (int64; -1 where the recording has none). A float that was not finite reads
/// as NaN. Raises OSError for a file that cannot be opened, ValueError for one that is not a
/// recording, naming what is wrong.
#[pyfunction]
pub fn read_recording<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyDict>> {
    let contents = py.detach(|| record::read_file(&path)).map_err(unreadable)?;
    let run = &contents.run;
    let info = PyDict::new(py);
    info.set_item("run_id", &run.run_id)?;
    info.set_item("scenario", &run.scenario)?;
    info.set_item("clock", record::file::clock_name(run.clock))?;
    info.set_item("period_ns", run.period)?;
    info.set_item("offset_ns", run.offset)?;
    info.set_item("peer_timeout_ns", run.peer_timeout)?;
    let metadata = PyDict::new(py);
    for (k, v) in &contents.metadata {
        metadata.set_item(k, v)?;
    }
    info.set_item("metadata", metadata)?;
    let topics = PyDict::new(py);
    for (i, topic) in contents.topics.iter().enumerate() {
        let messages: Vec<&record::file::Message> =
            contents.messages.iter().filter(|m| m.topic == i).collect();
        let mut rows: Vec<Map<String, Value>> = Vec::with_capacity(messages.len());
        for m in &messages {
            match serde_json::from_slice::<Value>(&m.data) {
                Ok(Value::Object(mut map)) => {
                    map.remove("frame");
                    rows.push(map);
                }
                _ => {
                    return Err(PyValueError::new_err(format!(
                        "{}: {}: a message is not a JSON object",
                        path.display(),
                        topic.name
                    )));
                }
            }
        }
        let columns = PyDict::new(py);
        columns.set_item("log_time", PyArray1::from_iter(py, messages.iter().map(|m| m.log_time as i64)))?;
        columns.set_item(
            "publish_time",
            PyArray1::from_iter(py, messages.iter().map(|m| m.publish_time as i64)),
        )?;
        for name in field_names(&rows) {
            columns.set_item(&name, column(py, &rows, &name)?)?;
        }
        topics.set_item(&topic.name, columns)?;
    }
    let out = PyDict::new(py);
    out.set_item("run", info)?;
    out.set_item("topics", topics)?;
    Ok(out)
}

/// Every field of `rows`, in the order they first appear.
fn field_names(rows: &[Map<String, Value>]) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for r in rows {
        for k in r.keys() {
            if !names.contains(k) {
                names.push(k.clone());
            }
        }
    }
    names
}

/// One field of every row as a numpy array (int64, float64, bool, or 2-d float64 for vectors
/// of one length), or a list where the values are text or of mixed kinds.
fn column(py: Python<'_>, rows: &[Map<String, Value>], name: &str) -> PyResult<Py<PyAny>> {
    let values: Vec<&Value> = rows.iter().map(|r| r.get(name).unwrap_or(&Value::Null)).collect();
    let present = || values.iter().filter(|v| !v.is_null());
    let is_times = name.ends_with("_ns") || name.ends_with("_seq") || name == "t0" || name == "period";
    if present().all(|v| v.is_i64() || v.is_u64()) && (is_times || name == "k") {
        return Ok(PyArray1::from_iter(py, values.iter().map(|v| v.as_i64().unwrap_or(-1)))
            .into_any()
            .unbind());
    }
    if present().all(|v| v.is_number()) {
        let f = values.iter().map(|v| v.as_f64().unwrap_or(f64::NAN));
        return Ok(PyArray1::from_iter(py, f).into_any().unbind());
    }
    if present().all(|v| v.is_boolean()) && present().count() == values.len() {
        return Ok(PyArray1::from_iter(py, values.iter().map(|v| v.as_bool() == Some(true)))
            .into_any()
            .unbind());
    }
    let vectors: Option<Vec<Vec<f64>>> = values
        .iter()
        .map(|v| v.as_array().map(|a| a.iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect()))
        .collect();
    if let Some(vectors) = vectors.filter(|v| v.windows(2).all(|w| w[0].len() == w[1].len())) {
        let width = vectors.first().map_or(0, Vec::len);
        let flat: Vec<f64> = vectors.into_iter().flatten().collect();
        let array = PyArray1::from_vec(py, flat).reshape([values.len(), width])?;
        return Ok(array.into_any().unbind());
    }
    let list = PyList::empty(py);
    for v in values {
        list.append(crate::convert::json(py, v)?)?;
    }
    Ok(list.into_any().unbind())
}

/// Replays `node` (`plant`, `observer` or `controller`) of the recording at `path`, as
/// `etcnet replay` does: its machine fed its recorded inputs. Without `overrides` the replay must
/// be bit for bit the recording (`identical`, else `first_difference` says where it parts);
/// with them (dotted keys of the recorded scenario) `divergence` says how each channel's outputs
/// moved. Returns a dict.
#[pyfunction]
#[pyo3(signature = (path, node, overrides=None))]
pub fn replay<'py>(
    py: Python<'py>,
    path: PathBuf,
    node: &str,
    overrides: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyDict>> {
    let node: NodeId = node.parse().map_err(|e: String| PyValueError::new_err(format!("node: {e}")))?;
    let set = overrides_of(overrides)?;
    let shown = path.display().to_string();
    let r = py
        .detach(|| -> Result<_, String> {
            let contents = record::read_file(&path)?;
            let rec = contents.recording().map_err(|e| format!("{shown}: {e}"))?;
            let r = record::replay::replay(&rec, node, &set, &AtomicBool::new(false))
                .map_err(|e| format!("{shown}: {e}"))?
                .expect("never stopped");
            Ok((rec.run.run_id, r))
        })
        .map_err(unreadable)?;
    let (run_id, r) = r;
    let out = PyDict::new(py);
    out.set_item("node", node.name())?;
    out.set_item("run_id", run_id)?;
    out.set_item("inputs", r.inputs)?;
    out.set_item("recorded", r.recorded.len())?;
    out.set_item("replayed", r.replayed.len())?;
    let first = r.first_difference();
    out.set_item("identical", first.is_none())?;
    out.set_item("first_difference", first.map(|d| d.to_string()))?;
    let divergence = PyList::empty(py);
    for d in r.divergence() {
        let item = PyDict::new(py);
        let text = d.to_string();
        item.set_item("channel", d.channel.to_string())?;
        item.set_item("recorded", d.recorded)?;
        item.set_item("replayed", d.replayed)?;
        item.set_item("differing", d.differing)?;
        item.set_item("first", d.first)?;
        item.set_item("largest", d.largest)?;
        item.set_item("text", text)?;
        divergence.append(item)?;
    }
    out.set_item("divergence", divergence)?;
    Ok(out)
}

/// Reads a node's report, `<node>.report` in a node's `--out DIR` (`etcnet node`, or
/// `serve_plant(out=...)`), as a dict: its counts per channel, steps, timings and error.
#[pyfunction]
pub fn read_report(py: Python<'_>, path: PathBuf) -> PyResult<Py<PyAny>> {
    let bytes = ::sim::files::read_limited(&path, launch::reports::MAX_REPORT).map_err(unreadable)?;
    let report = proto::report::NodeReport::from_bytes(&bytes)
        .map_err(|e| PyValueError::new_err(format!("{}: not a node report: {e}", path.display())))?;
    crate::convert::serialized(py, &report)
}

/// The largest trace CSV read back, in bytes (4 GiB).
const MAX_TRACE_FILE: u64 = 4 << 30;

/// Reads a trace CSV (`--trace FILE.csv` of `etcnet sim` or `etcnet run`) as columns: the
/// same dict of numpy arrays as `SimResult.trace`.
#[pyfunction]
pub fn read_trace(py: Python<'_>, path: PathBuf) -> PyResult<Py<PyDict>> {
    let read = py.detach(|| -> Result<_, String> {
        let file = std::fs::File::open(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        if file.metadata().is_ok_and(|m| m.len() > MAX_TRACE_FILE) {
            return Err(format!("{}: larger than the 4 GiB cap on traces", path.display()));
        }
        sim::trace::read(std::io::BufReader::new(file)).map_err(|e| format!("{}: {e:#}", path.display()))
    });
    let (n, records) = read.map_err(unreadable)?;
    let mut columns = crate::trace::Columns::new(n, records.len());
    records.iter().for_each(|r| columns.push(r));
    columns.into_dict(py)
}
