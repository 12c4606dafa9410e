//! The in-memory backend: the three nodes in one thread, each node's frames in one queue, in
//! the order they were sent. Nothing blocks: a frame sent is queued at once for every subscriber
//! of its channel. A queue is one byte buffer of frames (each its channel, its length and its
//! bytes), emptied and reused whenever its node has taken everything, so that a run in steady
//! state allocates nothing.
//!
//! A hub and its transports belong to the thread that made them (`Rc`, no lock: an uncontended
//! lock costs about as much as the rest of a frame's trip, BENCHMARKS.md): `etcnet fleet` builds
//! and runs each of its loops on one thread.

use std::cell::RefCell;
use std::rc::Rc;
use std::time::Duration;

use proto::Clock;
use proto::{Channel, NodeId};

use crate::{Error, Transport};

/// The queues of one run, one per node, shared by its nodes' [`Memory`] transports.
#[derive(Debug, Clone, Default)]
pub struct Hub {
    queues: Rc<RefCell<[Queue; NodeId::ALL.len()]>>,
}

/// Frames not yet taken, from `read` on: each its channel (a byte), its length (`u32`, native
/// order), its bytes.
#[derive(Debug, Default)]
struct Queue {
    bytes: Vec<u8>,
    read: usize,
}

/// A frame's channel and length, ahead of its bytes.
const HEAD: usize = 5;

impl Queue {
    #[inline]
    fn push(&mut self, channel: Channel, frame: &[u8]) {
        let [a, b, c, d] =
            u32::try_from(frame.len()).expect("a frame is at most MAX_FRAME bytes").to_ne_bytes();
        self.bytes.reserve(HEAD + frame.len());
        self.bytes.extend_from_slice(&[channel as u8, a, b, c, d]);
        self.bytes.extend_from_slice(frame);
    }

    /// The oldest frame's channel, its bytes copied into `buf`, if there is one.
    #[inline(always)]
    fn pop_into(&mut self, buf: &mut Vec<u8>) -> Option<Channel> {
        self.pop_with(|channel, frame| {
            buf.clear();
            buf.extend_from_slice(frame);
            channel
        })
    }

    /// The oldest frame, if there is one, handed to `take` where it lies, then taken off.
    #[inline(always)]
    fn pop_with<R>(&mut self, take: impl FnOnce(Channel, &[u8]) -> R) -> Option<R> {
        if self.is_empty() {
            return None;
        }
        let head = &self.bytes[self.read..self.read + HEAD];
        let channel = Channel::ALL[usize::from(head[0])];
        let len = u32::from_ne_bytes([head[1], head[2], head[3], head[4]]) as usize;
        let at = self.read + HEAD;
        let taken = take(channel, &self.bytes[at..at + len]);
        self.read = at + len;
        if self.read == self.bytes.len() {
            self.bytes.clear();
            self.read = 0;
        }
        Some(taken)
    }

    #[inline]
    fn is_empty(&self) -> bool {
        self.read == self.bytes.len()
    }

    fn frames(&self) -> usize {
        let mut at = self.read;
        let mut n = 0;
        while let Some(head) = self.bytes.get(at..at + HEAD) {
            at += HEAD + u32::from_ne_bytes([head[1], head[2], head[3], head[4]]) as usize;
            n += 1;
        }
        n
    }
}

impl Hub {
    pub fn new() -> Self {
        Self::default()
    }

    /// `node`'s transport under `clock` (in lock-step and in real time alike it takes what is
    /// sent to it on the channels it subscribes to under that clock).
    pub fn attach(&self, node: NodeId, _clock: Clock) -> Memory {
        Memory { hub: self.clone(), node, open: true }
    }

    /// Frames queued and not yet taken, over all nodes.
    pub fn queued(&self) -> usize {
        self.queues.borrow().iter().map(Queue::frames).sum()
    }

    /// No frame is queued for any node ([`Hub::queued`] is 0, without counting them).
    pub fn is_idle(&self) -> bool {
        self.queues.borrow().iter().all(Queue::is_empty)
    }
}

/// One node's end of a [`Hub`].
#[derive(Debug)]
pub struct Memory {
    hub: Hub,
    node: NodeId,
    /// Until [`Transport::close_inputs`]: it takes frames.
    open: bool,
}

impl Transport for Memory {
    fn connect(&mut self, _timeout: Duration, _stop: &dyn Fn() -> bool) -> Result<(), Error> {
        Ok(())
    }

    #[inline(always)]
    fn send(&mut self, channel: Channel, frame: &[u8]) -> Result<(), Error> {
        if channel.publisher() != self.node {
            return Err(Error::NotPublished(channel));
        }
        let mut queues = self.hub.queues.borrow_mut();
        for &to in channel.subscribers() {
            queues[to as usize].push(channel, frame);
        }
        Ok(())
    }

    #[inline(always)]
    fn try_recv(&mut self, buf: &mut Vec<u8>) -> Result<Option<Channel>, Error> {
        if !self.open {
            return Ok(None);
        }
        Ok(self.hub.queues.borrow_mut()[self.node as usize].pop_into(buf))
    }

    /// The frame where it lies in the queue: `take` must not touch the hub (it is borrowed).
    #[inline(always)]
    fn recv_with<R>(
        &mut self,
        _buf: &mut Vec<u8>,
        take: impl FnOnce(Channel, &[u8]) -> R,
    ) -> Result<Option<R>, Error> {
        if !self.open {
            return Ok(None);
        }
        Ok(self.hub.queues.borrow_mut()[self.node as usize].pop_with(take))
    }

    fn wait(&mut self, _timeout: Duration) -> Result<(), Error> {
        Ok(())
    }

    fn close_inputs(&mut self) {
        self.open = false;
    }

    fn linger(&mut self, _timeout: Duration) {}

    /// Nothing: in process every node ends with the run, and none outlives a failed one.
    fn bye(&mut self, _frame: &[u8]) {}

    fn said_bye(&self, _peer: NodeId) -> bool {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_reaches_every_subscriber_of_its_channel_in_order() {
        let hub = Hub::new();
        let mut controller = hub.attach(NodeId::Controller, Clock::Lockstep);
        let mut plant = hub.attach(NodeId::Plant, Clock::Lockstep);
        let mut observer = hub.attach(NodeId::Observer, Clock::Lockstep);
        controller.send(Channel::Control, b"u0").unwrap();
        controller.send(Channel::Control, b"u1").unwrap();
        let mut buf = Vec::new();
        for node in [&mut plant, &mut observer] {
            assert_eq!(node.try_recv(&mut buf).unwrap(), Some(Channel::Control));
            assert_eq!(buf, b"u0");
            assert_eq!(node.try_recv(&mut buf).unwrap(), Some(Channel::Control));
            assert_eq!(buf, b"u1");
            assert_eq!(node.try_recv(&mut buf).unwrap(), None);
        }
        assert_eq!(hub.queued(), 0);
    }

    #[test]
    fn channels_and_nodes_index_in_their_declared_order() {
        assert!(Channel::ALL.iter().enumerate().all(|(i, &c)| c as usize == i));
        assert!(NodeId::ALL.iter().enumerate().all(|(i, &n)| n as usize == i));
    }

    #[test]
    fn frames_of_any_length_come_out_whole_in_the_order_sent() {
        let hub = Hub::new();
        let mut observer = hub.attach(NodeId::Observer, Clock::Lockstep);
        let mut controller = hub.attach(NodeId::Controller, Clock::Lockstep);
        let long = vec![7u8; proto::codec::MAX_FRAME];
        observer.send(Channel::Event, &long).unwrap();
        observer.send(Channel::Event, b"").unwrap();
        observer.send(Channel::SimClock, b"t0").unwrap();
        observer.send(Channel::Event, b"e2").unwrap();
        assert_eq!(hub.queued(), 4);
        assert!(!hub.is_idle());
        let mut buf = Vec::new();
        let mut got = Vec::new();
        while let Some(c) = controller.try_recv(&mut buf).unwrap() {
            got.push((c, buf.clone()));
        }
        let want = [
            (Channel::Event, long),
            (Channel::Event, Vec::new()),
            (Channel::SimClock, b"t0".to_vec()),
            (Channel::Event, b"e2".to_vec()),
        ];
        assert_eq!(got, want);
        assert_eq!(hub.queued(), 0);
        assert!(hub.is_idle());
    }

    #[test]
    fn a_node_whose_inputs_are_closed_takes_nothing_more() {
        let hub = Hub::new();
        let mut plant = hub.attach(NodeId::Plant, Clock::Lockstep);
        let mut observer = hub.attach(NodeId::Observer, Clock::Lockstep);
        plant.send(Channel::Output, b"y0").unwrap();
        observer.close_inputs();
        assert_eq!(observer.try_recv(&mut Vec::new()).unwrap(), None);
        assert_eq!(hub.queued(), 1);
        assert!(!hub.is_idle());
    }

    #[test]
    fn a_node_sends_only_on_what_it_publishes() {
        let hub = Hub::new();
        let mut plant = hub.attach(NodeId::Plant, Clock::Lockstep);
        assert!(matches!(plant.send(Channel::Event, b"x"), Err(Error::NotPublished(Channel::Event))));
    }
}
