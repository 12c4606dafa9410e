//! `etcnet.serve_plant`: a plant written in Python joins a run as its plant node. The node is
//! the project's own (`plant_node::PlantNode` in `launch::node::serve_plant`'s shell: the same
//! transport, codec, counts, rows and report as `etcnet node plant`); only the plant model is
//! the caller's, its `output()` and `step(k, u)` called back with the GIL taken for the call.

use std::cell::RefCell;
use std::path::PathBuf;
use std::rc::Rc;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use launch::PaceArgs;
use launch::node::{Backend, NodeArgs, NodeError, ZenohArgs};
use plant_node::{Dynamics, PlantNode};
use proto::{Clock, Machine, Msg, NodeId, Status, Time};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyString};

use crate::scenario::type_name;

/// The first Python exception of a run: the caller gets it back.
type Raised = Rc<RefCell<Option<PyErr>>>;

/// The caller's plant object as the plant node's [`Dynamics`].
struct PyPlant {
    plant: Py<PyAny>,
    /// Its class's name, for messages.
    name: String,
    /// `x(k)` as `state()` gave it, or `[y, 0, ..]` without one.
    x: Vec<f64>,
    has_state: bool,
    raised: Raised,
}

impl PyPlant {
    /// Keeps `e` (the first only) and says what failed.
    fn fail(&self, py: Python<'_>, call: String, e: PyErr) -> String {
        let what = format!(
            "{}.{call} raised {}",
            self.name,
            e.value(py).repr().map_or_else(|_| "?".into(), |r| r.to_string())
        );
        self.raised.borrow_mut().get_or_insert(e);
        what
    }

    fn refuse(&self, message: String) -> String {
        self.raised.borrow_mut().get_or_insert_with(|| PyTypeError::new_err(message.clone()));
        message
    }

    /// `v` as a finite float, or why not.
    fn number(&self, v: &Bound<'_, PyAny>, call: &str) -> Result<f64, String> {
        let not = |what: String| format!("{}.{call} returned {what}, not a finite float", self.name);
        if v.cast::<PyString>().is_ok() || v.cast::<PyBytes>().is_ok() || v.is_none() {
            return Err(self.refuse(not(format!(
                "{} ({})",
                v.repr().map_or_else(|_| "?".into(), |r| r.to_string()),
                type_name(v)
            ))));
        }
        match v.extract::<f64>() {
            Ok(f) if f.is_finite() => Ok(f),
            Ok(_) => Err(self.refuse(not(v.repr().map_or_else(|_| "?".into(), |r| r.to_string())))),
            Err(_) => Err(self.refuse(not(format!("a {}", type_name(v))))),
        }
    }
}

impl Dynamics for PyPlant {
    fn output(&mut self) -> Result<f64, String> {
        Python::attach(|py| {
            let plant = self.plant.bind(py);
            let y = plant.call_method0("output").map_err(|e| self.fail(py, "output()".into(), e))?;
            let y = self.number(&y, "output()")?;
            if self.has_state {
                let x = plant.call_method0("state").map_err(|e| self.fail(py, "state()".into(), e))?;
                let values: Vec<Bound<'_, PyAny>> =
                    x.try_iter().and_then(|i| i.collect::<PyResult<_>>()).map_err(|_| {
                        self.refuse(format!(
                            "{}.state() returned a {}, not a sequence of {} floats",
                            self.name,
                            type_name(&x),
                            self.x.len()
                        ))
                    })?;
                if values.len() != self.x.len() {
                    return Err(self.refuse(format!(
                        "{}.state() returned {} values, the scenario's order is {}",
                        self.name,
                        values.len(),
                        self.x.len()
                    )));
                }
                for (slot, v) in self.x.iter_mut().zip(&values) {
                    *slot = v
                        .extract::<f64>()
                        .map_err(|_| format!("{}.state() holds a {}", self.name, type_name(v)))?;
                }
            } else {
                self.x[0] = y;
            }
            Ok(y)
        })
    }

    fn state(&self) -> &[f64] {
        &self.x
    }

    fn step(&mut self, k: u64, u: f64) -> Result<(), String> {
        Python::attach(|py| {
            self.plant
                .bind(py)
                .call_method1("step", (k, u))
                .map(drop)
                .map_err(|e| self.fail(py, format!("step({k}, {u})"), e))
        })
    }
}

/// The transports a served plant can use in this build (`etcnet.TRANSPORTS`).
#[cfg(feature = "zenoh")]
pub const TRANSPORTS: (&str, &str) = ("iceoryx2", "zenoh");
#[cfg(not(feature = "zenoh"))]
pub const TRANSPORTS: (&str,) = ("iceoryx2",);

/// How often a waiting plant node looks at Python's signals, in ns (100 ms).
const SIGNALS_NS: Time = 100_000_000;

/// The plant node, woken at least every [`SIGNALS_NS`] to let Python handle its signals: an
/// exception from a handler (Ctrl-C's KeyboardInterrupt) stops the run.
struct Interruptible<'a, M> {
    inner: M,
    stop: &'a AtomicBool,
    raised: Raised,
}

impl<M: Machine> Machine for Interruptible<'_, M> {
    fn node(&self) -> NodeId {
        self.inner.node()
    }
    fn start(&mut self, now: Time) {
        self.inner.start(now);
    }
    fn handle_message(&mut self, now: Time, msg: &Msg) {
        self.inner.handle_message(now, msg);
    }
    fn handle_timeout(&mut self, now: Time) {
        if let Some(e) = Python::attach(|py| py.check_signals().err()) {
            self.raised.borrow_mut().get_or_insert(e);
            self.stop.store(true, Ordering::Relaxed);
        }
        if self.inner.poll_timeout().is_some_and(|t| now >= t) {
            self.inner.handle_timeout(now);
        }
    }
    fn poll_transmit(&mut self) -> Option<&Msg> {
        self.inner.poll_transmit()
    }
    fn poll_timeout(&self) -> Option<Time> {
        let soon = transport::endpoint::now().saturating_add(SIGNALS_NS);
        Some(self.inner.poll_timeout().map_or(soon, |t| t.min(soon)))
    }
    fn status(&self) -> &Status {
        self.inner.status()
    }
    fn report(&mut self) -> &mut proto::report::NodeReport {
        self.inner.report()
    }
}

/// The Rust side of `etcnet.serve_plant` (python/etcnet/_plant.py): `scenario` is a name or a
/// path. Returns the plant node's report as a dict; raises the plant's own exception if it
/// raised, `ScenarioError` / `ValueError` for bad input, `RuntimeError` for a run that failed.
#[pyfunction]
#[pyo3(signature = (plant, scenario, *, run_id, transport, out, clock, period_ms, peer_timeout_ms, connect_timeout_ms, listen, connect))]
#[allow(clippy::too_many_arguments)]
pub fn serve_plant(
    py: Python<'_>,
    plant: &Bound<'_, PyAny>,
    scenario: String,
    run_id: String,
    transport: &str,
    out: Option<PathBuf>,
    clock: &str,
    period_ms: Option<f64>,
    peer_timeout_ms: Option<u64>,
    connect_timeout_ms: Option<u64>,
    listen: Vec<String>,
    connect: Vec<String>,
) -> PyResult<Py<PyAny>> {
    for method in ["output", "step"] {
        if !plant.getattr(method).is_ok_and(|m| m.is_callable()) {
            return Err(PyTypeError::new_err(format!(
                "plant: a {} has no method {method}() (a plant needs output() -> float and step(k, u))",
                type_name(plant)
            )));
        }
    }
    let has_state = plant.getattr("state").is_ok_and(|m| m.is_callable());
    let clock: Clock = clock.parse().map_err(|e: String| PyValueError::new_err(format!("clock: {e}")))?;
    let backend: Backend =
        transport.parse().map_err(|e: String| PyValueError::new_err(format!("transport: {e}")))?;
    backend.check_built().map_err(|_| {
        PyValueError::new_err(
            "transport: zenoh is not in this build of the package: install it with MATURIN_PEP517_ARGS=\"--features zenoh\" pip install ./python",
        )
    })?;
    let mut pace = PaceArgs { clock, ..PaceArgs::DEFAULT };
    if let Some(p) = period_ms {
        pace.period_ms = p;
    }
    if let Some(t) = peer_timeout_ms {
        pace.peer_timeout_ms = t;
    }
    let args = NodeArgs {
        scenario,
        set: Vec::new(),
        run_id,
        pace,
        connect_timeout_ms: connect_timeout_ms.unwrap_or(30_000),
        transport: backend,
        zenoh: ZenohArgs { listen, connect, zenoh_config: None, tls: None },
        out,
        progress_every: 0,
        medium: false,
        medium_connect: None,
        go: false,
        record_dir: None,
    };
    let name = plant.get_type().name().map_or_else(|_| "plant".into(), |n| n.to_string());
    let plant = plant.clone().unbind();
    // The shell and its machine live on this thread inside the closure (they are not Send);
    // the GIL is taken back for each callback.
    // A signal stops the shell at once, in any of its waits (connecting too): Python's own
    // handler writes it to the wakeup fd, which a thread watches for the run.
    let stop = Arc::new(AtomicBool::new(false));
    let wakeup = Wakeup::watch(py, Arc::clone(&stop));
    let (report, ended, raised) = py.detach(|| {
        let raised: Raised = Rc::default();
        let stop = &*stop;
        let (report, result, code) = launch::node::serve_plant(
            &args,
            |s, pace| {
                let x = vec![0.0; s.n];
                let dynamics =
                    PyPlant { plant, name: name.clone(), x, has_state, raised: Rc::clone(&raised) };
                Interruptible {
                    inner: PlantNode::with_plant(s, pace, dynamics),
                    stop,
                    raised: Rc::clone(&raised),
                }
            },
            stop,
        );
        let ended = match result {
            Ok(()) => Ended::Done,
            Err(NodeError::Scenario(e)) => Ended::Scenario(e),
            // Exit code 2: bad input (an argument, a run id, a link setting).
            Err(e) if code == 2 => Ended::BadInput(e.to_string()),
            Err(e) => Ended::Failed(e.to_string()),
        };
        let raised = raised.borrow_mut().take();
        (report, ended, raised)
    });
    drop(wakeup);
    // A signal that stopped the shell: Python's handler raises now (Ctrl-C: KeyboardInterrupt).
    let raised = match raised {
        None if stop.load(Ordering::Relaxed) => py.check_signals().err(),
        other => other,
    };
    if let Some(e) = raised {
        if let Ended::Failed(failure) = &ended {
            let note = format!("etcnet: the plant node ({name}) stopped: {failure}");
            let _ = e.value(py).call_method1("add_note", (note,));
        }
        return Err(e);
    }
    match ended {
        Ended::Done => crate::convert::serialized(py, &report),
        Ended::Scenario(e) => Err(crate::scenario::error(e)),
        Ended::BadInput(e) => Err(PyValueError::new_err(e)),
        Ended::Failed(e) => Err(PyRuntimeError::new_err(format!("the plant node ({name}) failed: {e}"))),
    }
}

/// How a served plant's run ended, carried out of the GIL-free part.
enum Ended {
    Done,
    Scenario(proto::ScenarioError),
    BadInput(String),
    Failed(String),
}

/// Python's signal wakeup fd, pointed for a run at a socket that a thread watches: any signal
/// Python's handler sees (Ctrl-C) sets `stop`. Dropped, it puts the previous wakeup fd back and
/// ends the thread. Python allows this on its main thread only; elsewhere nothing is watched
/// (no signal is handled there either).
struct Wakeup<'py> {
    py: Python<'py>,
    previous: i64,
    ours: std::os::unix::net::UnixStream,
    done: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl<'py> Wakeup<'py> {
    fn watch(py: Python<'py>, stop: Arc<AtomicBool>) -> Option<Self> {
        use std::io::Read;
        use std::os::fd::AsRawFd;
        let (ours, mut theirs) = std::os::unix::net::UnixStream::pair().ok()?;
        ours.set_nonblocking(true).ok()?;
        let signal = py.import("signal").ok()?;
        let previous: i64 = signal.call_method1("set_wakeup_fd", (ours.as_raw_fd(),)).ok()?.extract().ok()?;
        let done = Arc::new(AtomicBool::new(false));
        let finished = Arc::clone(&done);
        let thread = std::thread::spawn(move || {
            let mut byte = [0u8; 1];
            while theirs.read(&mut byte).is_ok_and(|n| n > 0) && !finished.load(Ordering::Acquire) {
                stop.store(true, Ordering::Release);
            }
        });
        Some(Self { py, previous, ours, done, thread: Some(thread) })
    }
}

impl Drop for Wakeup<'_> {
    fn drop(&mut self) {
        use std::io::Write;
        if let Ok(signal) = self.py.import("signal") {
            let _ = signal.call_method1("set_wakeup_fd", (self.previous,));
        }
        self.done.store(true, Ordering::Release);
        let _ = self.ours.set_nonblocking(false);
        let _ = self.ours.write_all(&[0]);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
