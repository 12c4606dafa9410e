//! The clock checks of a real-time run in a node's shell ([`proto::clock_sync`]): a transport
//! layer right on the backend, below the link model and the tap, that takes the clock channels'
//! frames for itself. The plant's answers every ask as it takes it; the observer's and the
//! controller's asks at the start (in [`Transport::connect`]: a clock beyond the budget refuses
//! the node, naming it and the offset) and every few seconds during the run (a warning and a
//! count). No machine sees a clock frame and no link counts one.

use std::cell::RefCell;
use std::collections::VecDeque;
use std::rc::Rc;
use std::time::{Duration, Instant};

use proto::clock_sync::{ClockAsk, ClockCheck, ClockClient, ClockReply, START_ROUNDS, Sample};
use proto::codec::{decode, encode_into};
use proto::{Channel, ChannelKind, NodeId, Time};
use transport::endpoint::now;
use transport::{Error, Transport};

/// Frames of the loop that came during the start check, kept for the machine; more than a
/// start check can see (the plant starts once it has answered every start round).
const MAX_HELD: usize = 1024;

/// What the layer found, for the node's report (shared with the shell).
pub type Found = Rc<RefCell<Option<ClockCheck>>>;

enum Side {
    /// The plant: the start rounds answered, per asking node (observer, controller).
    Plant {
        answered: [u32; 2],
    },
    Asking(ClockClient),
}

/// Where each round goes as it is measured (`start`: a round of the start check): the node's
/// recording.
pub type Rounds = Box<dyn FnMut(Time, Sample, bool)>;

/// A node's transport with its clock checks.
pub struct Clocked<T> {
    inner: T,
    node: NodeId,
    side: Side,
    held: VecDeque<(Channel, Vec<u8>)>,
    frame: Vec<u8>,
    found: Found,
    rounds: Option<Rounds>,
}

impl<T: Transport> Clocked<T> {
    /// `node`'s transport `inner` with its checks against `budget_ns` (the plant checks nothing
    /// itself: it answers).
    pub fn new(inner: T, node: NodeId, budget_ns: u64) -> (Self, Found) {
        let side = match node {
            NodeId::Plant => Side::Plant { answered: [0; 2] },
            _ => Side::Asking(ClockClient::new(node, budget_ns)),
        };
        let found = Found::default();
        let layer = Self {
            inner,
            node,
            side,
            held: VecDeque::new(),
            frame: Vec::new(),
            found: Rc::clone(&found),
            rounds: None,
        };
        (layer, found)
    }

    /// Hands every round measured to `rounds` as well.
    pub fn with_rounds(self, rounds: Rounds) -> Self {
        Self { rounds: Some(rounds), ..self }
    }

    /// Takes a clock frame of `channel` in `buf`; sends what it asks for.
    fn take(&mut self, channel: Channel, buf: &[u8]) -> Result<(), Error> {
        let t = now();
        match (&mut self.side, channel) {
            (Side::Plant { answered }, Channel::ClockObserver | Channel::ClockController) => {
                let ask: ClockAsk = match decode(buf, 0) {
                    Ok(a) => a,
                    Err(e) => {
                        tracing::warn!(%channel, "rejected a clock ask: {e}");
                        return Ok(());
                    }
                };
                answered[usize::from(ask.from == NodeId::Controller)] += 1;
                let reply = ask.answer(t, now());
                encode_into(&reply, &mut self.frame);
                self.inner.send(Channel::ClockReply, &self.frame)
            }
            (Side::Asking(client), Channel::ClockReply) => {
                let reply: ClockReply = match decode(buf, 0) {
                    Ok(r) => r,
                    Err(e) => {
                        tracing::warn!(%channel, "rejected a clock reply: {e}");
                        return Ok(());
                    }
                };
                let started = client.started();
                if let Some(s) = client.handle_reply(t, &reply) {
                    if started && s.beyond(client.check.budget_ns) {
                        tracing::warn!(
                            "the {}'s clock is {s} off the plant's, beyond --clock-budget-ms {}",
                            self.node.name(),
                            client.check.budget_ns as f64 / 1e6
                        );
                    }
                    if let Some(rounds) = &mut self.rounds {
                        rounds(t, s, !started);
                    }
                }
                *self.found.borrow_mut() = Some(client.check.clone());
                Ok(())
            }
            _ => Ok(()),
        }
    }

    /// Sends the ask that is due, if one is.
    fn ask(&mut self, t: Time) -> Result<(), Error> {
        if let Side::Asking(client) = &mut self.side
            && let Some(ask) = client.poll_ask(t)
        {
            encode_into(&ask, &mut self.frame);
            self.inner.send(ask.channel(), &self.frame)?;
        }
        Ok(())
    }

    /// The next frame from the backend, the clock's taken on the way.
    fn next(&mut self, buf: &mut Vec<u8>) -> Result<Option<Channel>, Error> {
        while let Some(channel) = self.inner.try_recv(buf)? {
            if channel.kind() != ChannelKind::Clock {
                return Ok(Some(channel));
            }
            self.take(channel, buf)?;
        }
        Ok(None)
    }

    /// Whether the start check is over: every start round answered (plant), or done (the others).
    fn started(&self) -> bool {
        match &self.side {
            Side::Plant { answered } => answered.iter().all(|&n| n >= START_ROUNDS),
            Side::Asking(c) => c.started(),
        }
    }

    /// The start check, within `timeout`: the loop's frames that come meanwhile are held.
    fn start_check(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<(), Error> {
        let until = Instant::now() + timeout;
        let mut buf = Vec::new();
        while !self.started() {
            self.ask(now())?;
            while let Some(channel) = self.next(&mut buf)? {
                if self.held.len() == MAX_HELD {
                    return Err(Error::Clock {
                        reason: format!("{MAX_HELD} frames came during the clock check at the start"),
                        refused: false,
                    });
                }
                self.held.push_back((channel, std::mem::take(&mut buf)));
            }
            if self.started() {
                break;
            }
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(Error::Clock {
                    reason: format!(
                        "the {}'s clock check at the start got no answer within {timeout:.1?}",
                        self.node.name()
                    ),
                    refused: false,
                });
            }
            if stop() {
                return Err(Error::Stopped);
            }
            self.inner.wait(left.min(Duration::from_millis(50)))?;
        }
        if let Side::Asking(client) = &self.side {
            *self.found.borrow_mut() = Some(client.check.clone());
            if let Some(start) = client.check.start {
                tracing::info!("the {}'s clock at the start: {start} from the plant's", self.node.name());
            }
            if let Some(reason) = client.refusal() {
                return Err(Error::Clock { reason, refused: true });
            }
        }
        Ok(())
    }
}

impl<T: Transport> Transport for Clocked<T> {
    fn connect(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<(), Error> {
        let start = Instant::now();
        self.inner.connect(timeout, stop)?;
        self.start_check(timeout.saturating_sub(start.elapsed()).max(Duration::from_secs(1)), stop)
    }

    fn send(&mut self, channel: Channel, frame: &[u8]) -> Result<(), Error> {
        self.inner.send(channel, frame)
    }

    fn try_recv(&mut self, buf: &mut Vec<u8>) -> Result<Option<Channel>, Error> {
        if let Some((channel, frame)) = self.held.pop_front() {
            buf.clear();
            buf.extend_from_slice(&frame);
            return Ok(Some(channel));
        }
        self.ask(now())?;
        self.next(buf)
    }

    fn wait(&mut self, timeout: Duration) -> Result<(), Error> {
        if self.held.is_empty() { self.inner.wait(timeout) } else { Ok(()) }
    }

    fn close_inputs(&mut self) {
        self.inner.close_inputs()
    }

    fn linger(&mut self, timeout: Duration) {
        self.inner.linger(timeout)
    }

    fn said_bye(&self, peer: NodeId) -> bool {
        self.inner.said_bye(peer)
    }

    fn bye(&mut self, frame: &[u8]) {
        self.inner.bye(frame)
    }

    fn count_into(&self, report: &mut proto::report::NodeReport) {
        self.inner.count_into(report)
    }
}
