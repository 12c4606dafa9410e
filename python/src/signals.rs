//! Ctrl-C in a long run: the run goes on without the GIL, and every [`EVERY`] steps takes it
//! back for a moment to let Python handle its signals; a handler that raises (SIGINT's raises
//! `KeyboardInterrupt`) stops the run, and the exception is the caller's.

use pyo3::prelude::*;

/// Steps between two looks at Python's signals (a few milliseconds of the paper's scenario).
pub const EVERY: u64 = 1024;

/// Counts steps and looks at Python's signals every [`EVERY`] of them; keeps the first
/// exception a handler raised.
#[derive(Default)]
pub struct Watch {
    steps: u64,
    pub raised: Option<PyErr>,
}

impl Watch {
    /// One more step; true if the run must stop.
    pub fn step(&mut self) -> bool {
        self.steps += 1;
        if self.steps.is_multiple_of(EVERY) {
            self.check();
        }
        self.raised.is_some()
    }

    /// Looks at Python's signals now; true if the run must stop.
    pub fn check(&mut self) -> bool {
        if self.raised.is_none() {
            self.raised = Python::attach(|py| py.check_signals().err());
        }
        self.raised.is_some()
    }

    /// The exception a handler raised, if one did.
    pub fn result(self) -> PyResult<()> {
        self.raised.map_or(Ok(()), Err)
    }
}
