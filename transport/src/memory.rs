//! The in-memory backend: the three nodes in one thread, each channel a queue per subscriber.
//! Nothing blocks: frames sent are queued at once, in order, for every subscriber of the channel.
//! A frame taken leaves its buffer to the next one sent, so that a run in steady state allocates
//! nothing.
//! A hub and its transports may move to another thread together (`etcnet fleet` steps its loops
//! on a thread pool); the lock is never contended, since one thread moves a loop at a time.

use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use proto::Clock;
use proto::{Channel, NodeId};

use crate::{Error, Transport};

/// The queues of one run, shared by its nodes' [`Memory`] transports.
#[derive(Debug, Clone, Default)]
pub struct Hub {
    queues: Arc<Mutex<Queues>>,
}

#[derive(Debug, Default)]
struct Queues {
    /// Frames not yet taken, per channel and subscriber.
    frames: BTreeMap<(Channel, NodeId), VecDeque<Vec<u8>>>,
    /// Buffers of frames taken, for the next ones sent.
    free: Vec<Vec<u8>>,
}

impl Hub {
    pub fn new() -> Self {
        Self::default()
    }

    /// `node`'s transport under `clock`.
    pub fn attach(&self, node: NodeId, clock: Clock) -> Memory {
        Memory { hub: self.clone(), node, subscribes: node.subscribes(clock).collect(), next: 0 }
    }

    /// Frames queued and not yet taken, over all channels.
    pub fn queued(&self) -> usize {
        self.lock().frames.values().map(VecDeque::len).sum()
    }

    /// The queues; a panic elsewhere while they were held leaves them as they were.
    fn lock(&self) -> MutexGuard<'_, Queues> {
        self.queues.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

/// One node's end of a [`Hub`].
#[derive(Debug)]
pub struct Memory {
    hub: Hub,
    node: NodeId,
    subscribes: Vec<Channel>,
    next: usize,
}

impl Transport for Memory {
    fn connect(&mut self, _timeout: Duration, _stop: &dyn Fn() -> bool) -> Result<(), Error> {
        Ok(())
    }

    fn send(&mut self, channel: Channel, frame: &[u8]) -> Result<(), Error> {
        if channel.publisher() != self.node {
            return Err(Error::NotPublished(channel));
        }
        let mut guard = self.hub.lock();
        let queues = &mut *guard;
        for &to in channel.subscribers() {
            let mut buf = queues.free.pop().unwrap_or_default();
            buf.clear();
            buf.extend_from_slice(frame);
            queues.frames.entry((channel, to)).or_default().push_back(buf);
        }
        Ok(())
    }

    fn try_recv(&mut self, buf: &mut Vec<u8>) -> Result<Option<Channel>, Error> {
        let mut guard = self.hub.lock();
        let queues = &mut *guard;
        let n = self.subscribes.len();
        for i in 0..n {
            let at = (self.next + i) % n;
            let channel = self.subscribes[at];
            if let Some(frame) = queues.frames.get_mut(&(channel, self.node)).and_then(VecDeque::pop_front) {
                buf.clear();
                buf.extend_from_slice(&frame);
                queues.free.push(frame);
                self.next = (at + 1) % n;
                return Ok(Some(channel));
            }
        }
        Ok(None)
    }

    fn wait(&mut self, _timeout: Duration) -> Result<(), Error> {
        Ok(())
    }

    fn close_inputs(&mut self) {
        self.subscribes.clear();
    }

    fn linger(&mut self, _timeout: Duration) {}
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
    fn a_node_sends_only_on_what_it_publishes() {
        let hub = Hub::new();
        let mut plant = hub.attach(NodeId::Plant, Clock::Lockstep);
        assert!(matches!(plant.send(Channel::Event, b"x"), Err(Error::NotPublished(Channel::Event))));
    }
}
