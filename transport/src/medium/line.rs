//! The medium's channels ([`proto::MediumChannel`]) as three small traits, so that the fleet's
//! medium works over any backend: [`MediumLine`], between a loop's observer and the fleet's
//! arbiter (request and grant); [`GoReceiver`] and [`GoSender`], the fleet's go, at which every
//! node of every loop begins. The backends implement them, each behind its cargo feature: over
//! iceoryx2 its `Line`, `GoWait` and `GoSend`; over Zenoh its `medium` module.

use std::time::Duration;

use proto::codec::{Message, decode, encode_into};
use proto::medium::Request;

use crate::Error;

/// One end of a loop's line to the fleet's arbiter.
pub trait MediumLine {
    /// Waits until the other end is there (its subscriber, and its publisher where the backend
    /// can tell), at most `timeout`; [`Error::Stopped`] once `stop` says so.
    fn connect(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<(), Error>;
    /// Sends `frame` to the other end.
    fn send(&mut self, frame: &[u8]) -> Result<(), Error>;
    /// The next frame from the other end, waiting at most `timeout`; `None` once it has passed,
    /// [`Error::Stopped`] once `stop` says so.
    fn recv(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<Option<Vec<u8>>, Error>;
}

/// Where a fleet loop's node waits for the fleet's go.
pub trait GoReceiver {
    /// The go's frame, at most `timeout` after the call; [`Error::Stopped`] once `stop` says so.
    fn wait(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<Vec<u8>, Error>;
}

/// The arbiter's end of one loop's go.
pub trait GoSender {
    /// Waits until `nodes` nodes wait for the go, at most `timeout`.
    fn connect(&mut self, nodes: usize, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<(), Error>;
    /// Sends the go to every node waiting for it.
    fn send(&mut self, frame: &[u8]) -> Result<(), Error>;
}

impl<L: MediumLine + ?Sized> MediumLine for Box<L> {
    fn connect(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<(), Error> {
        (**self).connect(timeout, stop)
    }
    fn send(&mut self, frame: &[u8]) -> Result<(), Error> {
        (**self).send(frame)
    }
    fn recv(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<Option<Vec<u8>>, Error> {
        (**self).recv(timeout, stop)
    }
}

impl<G: GoReceiver + ?Sized> GoReceiver for Box<G> {
    fn wait(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<Vec<u8>, Error> {
        (**self).wait(timeout, stop)
    }
}

impl<G: GoSender + ?Sized> GoSender for Box<G> {
    fn connect(&mut self, nodes: usize, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<(), Error> {
        (**self).connect(nodes, timeout, stop)
    }
    fn send(&mut self, frame: &[u8]) -> Result<(), Error> {
        (**self).send(frame)
    }
}

/// How often a wait on the medium's channels looks at `stop` (a backend's [`MediumLine`] and go
/// wait with [`recv_within`]).
pub const SLICE: Duration = Duration::from_millis(20);

/// The next frame that `recv` (a receive waiting at most its argument) gives, waiting at most
/// `timeout` in slices of [`SLICE`], between which `stop` is asked ([`Error::Stopped`]); `None`
/// once `timeout` has passed.
pub fn recv_within(
    timeout: Duration,
    stop: &dyn Fn() -> bool,
    mut recv: impl FnMut(Duration) -> Result<Option<Vec<u8>>, Error>,
) -> Result<Option<Vec<u8>>, Error> {
    let until = std::time::Instant::now() + timeout;
    loop {
        if stop() {
            return Err(Error::Stopped);
        }
        let left = until.saturating_duration_since(std::time::Instant::now());
        if let Some(frame) = recv(left.min(SLICE))? {
            return Ok(Some(frame));
        }
        if left <= SLICE {
            return Ok(None);
        }
    }
}

/// Sends `request` on `line` (through `frame`) and waits at most `timeout` for the fleet
/// arbiter's answer to it, `M` of the same step (`step` reads it; `what` names it in errors);
/// [`Error::Stopped`] once `stop` says so.
pub(crate) fn ask<M: Message>(
    line: &mut impl MediumLine,
    frame: &mut Vec<u8>,
    request: &Request,
    what: &str,
    (timeout, stop): (Duration, &dyn Fn() -> bool),
    step: fn(&M) -> u64,
) -> Result<M, Error> {
    let k = request.k;
    encode_into(request, frame);
    line.send(frame)?;
    let lost = |why: String| Error::Medium(format!("step {k}: {why}"));
    let answer = line
        .recv(timeout, stop)?
        .ok_or_else(|| lost(format!("no {what} from the fleet's arbiter within {timeout:?}")))?;
    let answer: M = decode(&answer, 0).map_err(|e| lost(format!("the arbiter's frame: {e}")))?;
    match step(&answer) {
        at if at == k => Ok(answer),
        at => Err(lost(format!("the arbiter's {what} is for step {at}"))),
    }
}

/// A fleet's go that did not come within `timeout`.
pub fn no_go(timeout: Duration) -> Error {
    Error::Medium(format!("no go from the fleet within {timeout:?} (its other loops did not all come up)"))
}
