//! [`Line`]: one publisher and one subscriber of a run's medium channels
//! ([`proto::MediumChannel`]), an iceoryx2 node of their own: the line between a fleet loop's
//! observer and the fleet's arbiter (`etcnet run --loops`), beside the loop's channels and never
//! on them.

use std::time::{Duration, Instant};

use proto::MediumChannel;

use super::{Error, Ports, Publisher, RunScope, ServiceSettings, Subscriber, Wait};

/// The medium's frames are small and fixed: a header and a few numbers.
const MAX_LEN: usize = 64;

/// A line of the medium in one run: frames out on `out`, in on `input`.
#[derive(Debug)]
pub struct Line {
    out: Publisher,
    input: Subscriber,
    /// Last, so that it is dropped last.
    _ports: Ports,
}

impl Line {
    /// The iceoryx2 node `name` in `scope`, publishing on `out` and subscribing to `input`.
    pub fn open(scope: &RunScope, name: &str, out: MediumChannel, input: MediumChannel) -> Result<Self, Error> {
        let mut ports = Ports::open(scope, name)?;
        ports.set_service_settings(ServiceSettings::RUN);
        let out = ports.publisher(out.service(), MAX_LEN)?;
        let input = ports.subscriber(input.service(), MAX_LEN, Wait::Blocking)?;
        Ok(Self { out, input, _ports: ports })
    }

    /// Waits until the other end's subscriber and publisher are there, at most `timeout`;
    /// [`Error::Stopped`] once `stop` says so.
    pub fn connect(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<(), Error> {
        let until = Instant::now() + timeout;
        self.out.connect(1, timeout, stop)?;
        self.input.connect(until.saturating_duration_since(Instant::now()), stop)
    }

    /// Sends `frame` to the other end.
    pub fn send(&mut self, frame: &[u8]) -> Result<(), Error> {
        self.out.send(frame).map(drop)
    }

    /// The next frame from the other end, waiting at most `timeout` in slices of `slice`
    /// between which `stop` is asked ([`Error::Stopped`]); `None` once `timeout` has passed.
    pub fn recv(&mut self, timeout: Duration, slice: Duration, stop: &dyn Fn() -> bool) -> Result<Option<Vec<u8>>, Error> {
        let until = Instant::now() + timeout;
        loop {
            if stop() {
                return Err(Error::Stopped);
            }
            let left = until.saturating_duration_since(Instant::now());
            if let Some(frame) = self.input.recv_timeout(left.min(slice))? {
                return Ok(Some(frame));
            }
            if left <= slice {
                return Ok(None);
            }
        }
    }
}
