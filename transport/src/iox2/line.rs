//! The medium's channels ([`proto::MediumChannel`]) in a fleet loop's run (`etcnet run
//! --loops`), each end an iceoryx2 node of its own, beside the loop's channels and never on them:
//! [`Line`], one publisher and one subscriber, between the loop's observer and the fleet's
//! arbiter ([`Switchboard`]: the arbiter's ends of all of them, waited on together); [`GoWait`]
//! and [`GoSend`], the fleet's go, at which every node of every loop begins. They are the
//! iceoryx2 [`MediumLine`], [`GoReceiver`] and [`GoSender`].

use std::time::{Duration, Instant};

use proto::MediumChannel;

use super::{Error, Ports, Publisher, RunScope, ServiceSettings, Subscriber, Wait};
use crate::medium::{GoReceiver, GoSender, MediumLine, SLICE, no_go, recv_within};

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
    pub fn open(
        scope: &RunScope,
        name: &str,
        out: MediumChannel,
        input: MediumChannel,
    ) -> Result<Self, Error> {
        let mut ports = Ports::open(scope, name)?;
        ports.set_service_settings(ServiceSettings::RUN);
        let out = ports.publisher(out.service(), MAX_LEN)?;
        let input = ports.subscriber(input.service(), MAX_LEN, Wait::Blocking)?;
        Ok(Self { out, input, _ports: ports })
    }
}

impl MediumLine for Line {
    /// Waits until the other end's subscriber and publisher are there.
    fn connect(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<(), Error> {
        let until = Instant::now() + timeout;
        self.out.connect(1, timeout, stop)?;
        self.input.connect(until.saturating_duration_since(Instant::now()), stop)
    }

    fn send(&mut self, frame: &[u8]) -> Result<(), Error> {
        self.out.send(frame).map(drop)
    }

    fn recv(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<Option<Vec<u8>>, Error> {
        let input = &mut self.input;
        recv_within(timeout, stop, |slice| input.recv_timeout(slice))
    }
}

/// The arbiter's ends of many [`Line`]s (a real-time fleet's, one a loop), waited on together.
#[derive(Debug)]
pub struct Switchboard {
    lines: Vec<Line>,
    /// The lines' wake-up descriptors, in their order.
    fds: Vec<libc::pollfd>,
    /// Where the next look starts (round robin, so that no line starves the others).
    next: usize,
}

impl Switchboard {
    pub fn new(lines: Vec<Line>) -> Self {
        let fds = lines.iter().map(|l| l.input.wake_fd()).collect();
        Self { lines, fds, next: 0 }
    }

    /// The next frame from any line, with the line's index, waiting at most `timeout`; `None`
    /// once it has passed, [`Error::Stopped`] once `stop` says so.
    pub fn recv(
        &mut self,
        timeout: Duration,
        stop: &dyn Fn() -> bool,
    ) -> Result<Option<(usize, Vec<u8>)>, Error> {
        let until = Instant::now() + timeout;
        loop {
            if stop() {
                return Err(Error::Stopped);
            }
            if let Some(got) = self.try_recv()? {
                return Ok(Some(got));
            }
            for line in &self.lines {
                line.input.consume_wakeups()?;
            }
            if let Some(got) = self.try_recv()? {
                return Ok(Some(got));
            }
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            super::ppoll(&mut self.fds, left.min(SLICE))
                .map_err(|e| super::iox_err("wait", "the medium's lines", e))?;
        }
    }

    fn try_recv(&mut self) -> Result<Option<(usize, Vec<u8>)>, Error> {
        let n = self.lines.len();
        for i in (0..n).map(|j| (self.next + j) % n) {
            if let Some(frame) = self.lines[i].input.try_recv()? {
                self.next = (i + 1) % n;
                return Ok(Some((i, frame)));
            }
        }
        Ok(None)
    }

    /// Sends `frame` on line `i`.
    pub fn send(&mut self, i: usize, frame: &[u8]) -> Result<(), Error> {
        self.lines[i].send(frame)
    }
}

/// Where a fleet loop's node waits for the fleet's go ([`MediumChannel::Go`]): its own iceoryx2
/// node with one subscriber.
#[derive(Debug)]
pub struct GoWait {
    input: Subscriber,
    _ports: Ports,
}

impl GoWait {
    /// The iceoryx2 node `name` in `scope`, subscribed to the go.
    pub fn open(scope: &RunScope, name: &str) -> Result<Self, Error> {
        let mut ports = Ports::open(scope, name)?;
        ports.set_service_settings(ServiceSettings::RUN);
        let input = ports.subscriber(MediumChannel::Go.service(), MAX_LEN, Wait::Blocking)?;
        Ok(Self { input, _ports: ports })
    }
}

impl GoReceiver for GoWait {
    fn wait(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<Vec<u8>, Error> {
        let until = Instant::now() + timeout;
        self.input.connect(timeout, stop)?;
        let input = &mut self.input;
        recv_within(until.saturating_duration_since(Instant::now()), stop, |slice| input.recv_timeout(slice))?
            .ok_or_else(|| no_go(timeout))
    }
}

/// The arbiter's end of a loop's go: its own iceoryx2 node with one publisher.
#[derive(Debug)]
pub struct GoSend {
    out: Publisher,
    _ports: Ports,
}

impl GoSend {
    /// The iceoryx2 node `name` in `scope`, publishing the go.
    pub fn open(scope: &RunScope, name: &str) -> Result<Self, Error> {
        let mut ports = Ports::open(scope, name)?;
        ports.set_service_settings(ServiceSettings::RUN);
        let out = ports.publisher(MediumChannel::Go.service(), MAX_LEN)?;
        Ok(Self { out, _ports: ports })
    }
}

impl GoSender for GoSend {
    fn connect(&mut self, nodes: usize, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<(), Error> {
        self.out.connect(nodes, timeout, stop)
    }

    fn send(&mut self, frame: &[u8]) -> Result<(), Error> {
        self.out.send(frame).map(drop)
    }
}
