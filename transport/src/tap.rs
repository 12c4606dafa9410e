//! Recording a node as its shell sees it: [`Tap`], a [`Transport`] decorator that logs every
//! frame the node sends (at its send time) and takes off a channel (at its receive time), and
//! [`Traced`], a [`Machine`] decorator that logs the shell's calls into the machine (start,
//! timeouts, and when a received frame was handed over). Both write into one [`Log`], in the
//! order the shell did things: replaying those inputs in that order, at those times, to a
//! fresh machine gives the same outputs ([`proto::Machine`] has no other inputs).

use std::cell::RefCell;
use std::rc::Rc;

use proto::report::NodeReport;
use proto::{Channel, Machine, Msg, NodeId, Status, Time};

use crate::{Error, Transport};

/// One thing a node's shell did, as a [`Log`] is told about it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Entry<'a> {
    /// [`Machine::start`] at `at`.
    Start { at: Time },
    /// A frame went out on `channel` at `at`.
    Sent { at: Time, channel: Channel, frame: &'a [u8] },
    /// A frame was taken off `channel` at `at` (whether it decodes or not).
    Received { at: Time, channel: Channel, frame: &'a [u8] },
    /// The frame received last decoded and was handed to [`Machine::handle_message`] at `at`.
    Handled { at: Time },
    /// [`Machine::handle_timeout`] at `at`.
    Timeout { at: Time },
}

/// Where a node's entries go (a file, memory).
pub trait Log {
    fn log(&mut self, entry: Entry<'_>);
}

/// A log shared by a node's [`Tap`] and [`Traced`] (one thread: the shell's).
pub type SharedLog = Rc<RefCell<dyn Log>>;

/// A transport that logs every frame through it.
pub struct Tap<T> {
    inner: T,
    log: SharedLog,
    clock: Box<dyn Fn() -> Time>,
}

impl<T> Tap<T> {
    /// `inner`, logging into `log` with times from `clock` (the shell's clock).
    pub fn new(inner: T, log: SharedLog, clock: impl Fn() -> Time + 'static) -> Self {
        Self { inner, log, clock: Box::new(clock) }
    }

    pub fn inner(&mut self) -> &mut T {
        &mut self.inner
    }
}

impl<T: std::fmt::Debug> std::fmt::Debug for Tap<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tap").field("inner", &self.inner).finish_non_exhaustive()
    }
}

impl<T: Transport> Transport for Tap<T> {
    /// Logs the frame at the instant it is handed to the inner transport, once that succeeded.
    fn send(&mut self, channel: Channel, frame: &[u8]) -> Result<(), Error> {
        let at = (self.clock)();
        self.inner.send(channel, frame)?;
        self.log.borrow_mut().log(Entry::Sent { at, channel, frame });
        Ok(())
    }

    fn try_recv(&mut self, buf: &mut Vec<u8>) -> Result<Option<Channel>, Error> {
        let got = self.inner.try_recv(buf)?;
        if let Some(channel) = got {
            let at = (self.clock)();
            self.log.borrow_mut().log(Entry::Received { at, channel, frame: buf });
        }
        Ok(got)
    }

    crate::forward!(inner: connect, wait, close_inputs, linger, bye, said_bye, count_into);
}

/// A machine whose inputs from the shell are logged.
pub struct Traced<M> {
    inner: M,
    log: SharedLog,
}

impl<M> Traced<M> {
    pub fn new(inner: M, log: SharedLog) -> Self {
        Self { inner, log }
    }

    pub fn into_inner(self) -> M {
        self.inner
    }
}

impl<M: Machine> Machine for Traced<M> {
    fn node(&self) -> NodeId {
        self.inner.node()
    }

    fn start(&mut self, now: Time) {
        self.log.borrow_mut().log(Entry::Start { at: now });
        self.inner.start(now);
    }

    fn handle_message(&mut self, now: Time, msg: &Msg) {
        self.log.borrow_mut().log(Entry::Handled { at: now });
        self.inner.handle_message(now, msg);
    }

    fn handle_timeout(&mut self, now: Time) {
        self.log.borrow_mut().log(Entry::Timeout { at: now });
        self.inner.handle_timeout(now);
    }

    fn poll_transmit(&mut self) -> Option<&Msg> {
        self.inner.poll_transmit()
    }

    fn poll_timeout(&self) -> Option<Time> {
        self.inner.poll_timeout()
    }

    fn status(&self) -> &Status {
        self.inner.status()
    }

    fn report(&mut self) -> &mut NodeReport {
        self.inner.report()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::endpoint::Endpoint;
    use crate::memory::Hub;
    use proto::Clock;
    use proto::codec::encode;
    use proto::{Control, Output, Tick};

    /// Entries as owned values, for comparing.
    #[derive(Debug, PartialEq)]
    enum Owned {
        Start(Time),
        Sent(Time, Channel, Vec<u8>),
        Received(Time, Channel, Vec<u8>),
        Handled(Time),
        Timeout(Time),
    }

    #[derive(Default)]
    struct Memo(Vec<Owned>);

    impl Log for Memo {
        fn log(&mut self, e: Entry<'_>) {
            self.0.push(match e {
                Entry::Start { at } => Owned::Start(at),
                Entry::Sent { at, channel, frame } => Owned::Sent(at, channel, frame.to_vec()),
                Entry::Received { at, channel, frame } => Owned::Received(at, channel, frame.to_vec()),
                Entry::Handled { at } => Owned::Handled(at),
                Entry::Timeout { at } => Owned::Timeout(at),
            });
        }
    }

    fn memo() -> (Rc<RefCell<Memo>>, SharedLog) {
        let memo = Rc::new(RefCell::new(Memo::default()));
        let log: SharedLog = memo.clone();
        (memo, log)
    }

    #[test]
    fn a_tap_logs_sends_and_receives_with_the_clocks_time_and_not_refused_sends() {
        let hub = Hub::new();
        let mut controller = hub.attach(NodeId::Controller, Clock::Lockstep);
        let (memo, log) = memo();
        let now = Rc::new(std::cell::Cell::new(10));
        let clock = Rc::clone(&now);
        let mut plant = Tap::new(hub.attach(NodeId::Plant, Clock::Lockstep), log, move || clock.get());
        let out = encode(&Output { k: 0, y: 0.5 });
        plant.send(Channel::Output, &out).unwrap();
        assert!(plant.send(Channel::Control, &out).is_err(), "the plant does not publish control");
        now.set(20);
        let ctl = encode(&Control { k: 0, u: 0.1, w_next: 0.0, ack: None });
        controller.send(Channel::Control, &ctl).unwrap();
        let mut buf = Vec::new();
        assert_eq!(plant.try_recv(&mut buf).unwrap(), Some(Channel::Control));
        assert_eq!(plant.try_recv(&mut buf).unwrap(), None);
        assert_eq!(
            memo.borrow().0,
            [Owned::Sent(10, Channel::Output, out), Owned::Received(20, Channel::Control, ctl)]
        );
    }

    /// An observer-like machine: every output is answered with the tick of its step.
    struct Ticker {
        out: proto::machine::Outbox,
        report: NodeReport,
    }

    impl Machine for Ticker {
        fn node(&self) -> NodeId {
            NodeId::Observer
        }
        fn start(&mut self, _now: Time) {}
        fn handle_message(&mut self, _now: Time, msg: &Msg) {
            if let Msg::Output(o) = msg {
                self.out.push(Msg::Tick(Tick { k: o.k, events: 0 }));
            }
        }
        fn handle_timeout(&mut self, _now: Time) {}
        fn poll_transmit(&mut self) -> Option<&Msg> {
            self.out.pop()
        }
        fn poll_timeout(&self) -> Option<Time> {
            None
        }
        fn status(&self) -> &Status {
            &Status::Running
        }
        fn report(&mut self) -> &mut NodeReport {
            &mut self.report
        }
    }

    #[test]
    fn traced_logs_the_shells_calls_and_a_rejected_frame_is_received_not_handled() {
        let hub = Hub::new();
        let mut plant = hub.attach(NodeId::Plant, Clock::Lockstep);
        let (memo, log) = memo();
        let mut machine = Traced::new(
            Ticker { out: Default::default(), report: NodeReport::new(NodeId::Observer) },
            log.clone(),
        );
        let mut endpoint =
            Endpoint::new(Tap::new(hub.attach(NodeId::Observer, Clock::Lockstep), log, || 7), 2);
        machine.start(5);
        machine.handle_timeout(6);
        let out = encode(&Output { k: 3, y: 0.25 });
        plant.send(Channel::Output, b"garbage").unwrap();
        plant.send(Channel::Output, &out).unwrap();
        assert!(endpoint.pump(&mut machine, || 8).unwrap());
        assert_eq!(
            memo.borrow().0,
            [
                Owned::Start(5),
                Owned::Timeout(6),
                Owned::Received(7, Channel::Output, b"garbage".to_vec()),
                Owned::Received(7, Channel::Output, out),
                Owned::Handled(8),
                Owned::Sent(7, Channel::SimClock, encode(&Tick { k: 3, events: 0 })),
            ]
        );
    }
}
