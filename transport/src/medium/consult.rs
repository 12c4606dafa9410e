//! [`Consulted`]: the medium at the sender of a process fleet (`etcnet run --loops`, lock-step);
//! [`AfterGo`]: every node of the fleet begins at the fleet's go.
//! The observer's [`Gate`] holds its event frames and its tick of step `k` as in the in-process
//! fleet; when the tick comes, the observer asks the fleet's arbiter over its own [`MediumLine`]
//! ([`Request`]: `k`, the frames waiting, the trigger margin), waits for the [`Grant`], and lets
//! the gate send what was granted, then the tick. The arbiter decides with the same
//! [`super::Arbiter`] as `etcnet fleet`, so the loop's trace is the in-process fleet's.

use std::cell::Cell;
use std::rc::Rc;
use std::time::Duration;

use proto::Channel;
use proto::codec::{decode, frame_step};
use proto::medium::{Go, Grant, MediumCount, Overflow, Request};

use super::{Gate, GoReceiver, MediumLine, ask};
use crate::{Error, Transport};

/// An observer's transport whose event frames wait for the fleet's arbiter.
#[derive(Debug)]
pub struct Consulted<T, L> {
    gate: Gate<T>,
    line: L,
    /// The observer's trigger margin at its newest step, written by its shell.
    margin: Rc<Cell<f64>>,
    overflow: Overflow,
    /// The arbiter is lost when a grant takes longer than this.
    timeout: Duration,
    stop: fn() -> bool,
    frame: Vec<u8>,
}

impl<T: Transport, L: MediumLine> Consulted<T, L> {
    /// `inner` behind a gate, arbitrated over `line`; `margin` is kept up to date by whoever
    /// drives the observer; a grant later than `timeout` is an error, and so is `stop`.
    pub fn new(
        inner: T,
        line: L,
        margin: Rc<Cell<f64>>,
        overflow: Overflow,
        timeout: Duration,
        stop: fn() -> bool,
    ) -> Self {
        Self { gate: Gate::new(inner), line, margin, overflow, timeout, stop, frame: Vec::new() }
    }

    /// Asks the arbiter about step `k` and waits for its word.
    fn arbitrate(&mut self, k: u64) -> Result<usize, Error> {
        let waiting = u32::try_from(self.gate.waiting()).unwrap_or(u32::MAX);
        let request = Request { k, waiting, margin: self.margin.get() };
        let grant: Grant = ask(
            &mut self.line,
            &mut self.frame,
            &request,
            "grant",
            (self.timeout, &self.stop),
            |g: &Grant| g.k,
        )?;
        Ok(grant.frames as usize)
    }
}

impl<T: Transport, L: MediumLine> Transport for Consulted<T, L> {
    fn connect(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<(), Error> {
        self.gate.connect(timeout, stop)?;
        self.line.connect(timeout, stop)
    }

    fn send(&mut self, channel: Channel, frame: &[u8]) -> Result<(), Error> {
        self.gate.send(channel, frame)?;
        if channel != Channel::SimClock {
            return Ok(());
        }
        let k = frame_step(frame).ok_or_else(|| Error::Medium("a tick without its step".into()))?;
        let granted = self.arbitrate(k)?;
        self.gate.grant(granted, self.overflow)
    }

    /// The inner transport's counts, and what the medium did with the event frames.
    fn count_into(&self, report: &mut proto::report::NodeReport) {
        self.gate.count_into(report);
        let c = self.gate.counts();
        let held = self.gate.waiting() as u64;
        report.medium = Some(MediumCount {
            offered: c.offered,
            delivered: c.delivered,
            dropped: c.dropped,
            delayed: c.delayed,
            held,
        });
    }

    crate::forward!(gate: try_recv, wait, close_inputs, linger, bye, said_bye);
}

/// A fleet loop's node's transport: connected, it waits for the fleet's go (every loop's nodes
/// connected) before the node begins, so that no loop's peer timeout runs while the others
/// come up.
#[derive(Debug)]
pub struct AfterGo<T, G> {
    inner: T,
    go: G,
}

impl<T: Transport, G: GoReceiver> AfterGo<T, G> {
    pub fn new(inner: T, go: G) -> Self {
        Self { inner, go }
    }
}

impl<T: Transport, G: GoReceiver> Transport for AfterGo<T, G> {
    /// The inner transport's connect, then the go, each within `timeout`.
    fn connect(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<(), Error> {
        self.inner.connect(timeout, stop)?;
        let frame = self.go.wait(timeout, stop)?;
        decode::<Go>(&frame, 0).map(drop).map_err(|e| Error::Medium(format!("the fleet's go: {e}")))
    }

    crate::forward!(inner: send, try_recv, wait, close_inputs, linger, bye, said_bye, count_into);
}
