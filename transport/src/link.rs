//! The link model as a decorator of any [`Transport`]: [`Lossy`] wraps a node's backend and
//! decides, where each frame is sent, whether it is lost or held back, by the scenario's `[link]`
//! (`proto::link`) and the per-channel draws of [`model`]. Deciding at the sender makes the same
//! seed give the same losses over every backend: in `etcnet sim` (in-memory) and `etcnet run`
//! (iceoryx2) alike.
//!
//! Real time: a lost frame is not sent; a delayed one is sent once `delay` periods plus
//! `delay_ms` have passed (released whenever the node's shell calls the transport, and waits
//! are cut short for it: up to about 2 ms late, the resolution of the shell's and the backends'
//! waits).
//!
//! Lock-step (no wall clock, so the link also keeps the simulation clock honest):
//! - a channel with a frame every step ([`Channel::Output`], [`Channel::Control`]): a frame of
//!   step `j` held back goes out just before the sender's frame of step `j + delay`; a frame not
//!   delivered at its step is replaced by a [`Gap`] (`docs/NETWORK.md`), so that the receiver
//!   passes the step without it;
//! - the event channel: a frame of step `j` held back goes out just before the observer's tick
//!   of step `j + delay`, and every tick's [`Tick::events`] is set to the number of event frames
//!   delivered since the previous tick, so the controller knows what to wait for.
//!
//! Frames still held back when the run ends are never delivered (counted `delayed`).

pub mod model;

use std::collections::VecDeque;
use std::time::Duration;

use proto::Clock;
use proto::codec::{carries_gaps, decode, encode_into, frame_step};
use proto::link::LinkConfig;
use proto::report::NodeReport;
use proto::{Channel, Gap, NodeId, Pace, Tick, Time};

use crate::endpoint::now;
use crate::{Error, Transport};

use model::Losses;

/// One imperfect channel this node publishes.
#[derive(Debug)]
struct Wire {
    channel: Channel,
    losses: Losses,
    /// Lock-step: steps a frame is held back.
    delay_steps: u64,
    /// Real time: ns a frame is held back.
    delay_ns: u64,
    /// Held frames, oldest first, with their release (lock-step: a step; real time: a time).
    held: VecDeque<(u64, Vec<u8>)>,
    dropped: u64,
    delayed: u64,
}

/// What the link does with one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fate {
    Deliver,
    Drop,
    /// Held until this release (a step in lock-step, a time in real time).
    Hold(u64),
}

/// A transport whose sends go through the link model.
#[derive(Debug)]
pub struct Lossy<T> {
    inner: T,
    clock: Clock,
    wires: Vec<Wire>,
    /// Lock-step: event frames delivered since the last tick.
    events: u32,
    scratch: Vec<u8>,
}

impl<T: Transport> Lossy<T> {
    /// `inner`, the transport of `node`, behind the models `link` gives the channels it
    /// publishes under `pace` (a perfect channel passes frames through untouched).
    pub fn new(inner: T, link: &LinkConfig, node: NodeId, pace: &Pace) -> Self {
        let wires = node
            .publishes(pace.clock)
            .filter_map(|channel| {
                let l = link.imperfect(channel)?;
                let ns = l.delay.saturating_mul(pace.period).saturating_add((l.delay_ms * 1e6) as u64);
                Some(Wire {
                    channel,
                    losses: Losses::new(link.seed, channel, l),
                    delay_steps: l.delay,
                    delay_ns: ns,
                    held: VecDeque::new(),
                    dropped: 0,
                    delayed: 0,
                })
            })
            .collect();
        Self { inner, clock: pace.clock, wires, events: 0, scratch: Vec::new() }
    }

    fn wire(&mut self, channel: Channel) -> Option<usize> {
        self.wires.iter().position(|w| w.channel == channel)
    }

    /// Sends `frame` on the inner transport, counting an event frame for the next tick.
    fn deliver(inner: &mut T, events: &mut u32, channel: Channel, frame: &[u8]) -> Result<(), Error> {
        if channel == Channel::Event {
            *events = events.saturating_add(1);
        }
        inner.send(channel, frame)
    }

    /// Sends the held frames of wire `i` whose release is at or before `until`.
    fn release(&mut self, i: usize, until: u64) -> Result<(), Error> {
        let w = &mut self.wires[i];
        while let Some((_, frame)) = w.held.pop_front_if(|(at, _)| *at <= until) {
            Self::deliver(&mut self.inner, &mut self.events, w.channel, &frame)?;
        }
        Ok(())
    }

    /// Real time: sends every held frame that is due.
    #[inline]
    fn release_due(&mut self) -> Result<(), Error> {
        if self.clock == Clock::Realtime && self.wires.iter().any(|w| !w.held.is_empty()) {
            let t = now();
            for i in 0..self.wires.len() {
                self.release(i, t)?;
            }
        }
        Ok(())
    }

    /// The next real-time release, if a frame is held.
    fn next_release(&self) -> Option<Time> {
        self.wires.iter().filter_map(|w| w.held.front().map(|(at, _)| *at)).min()
    }

    /// The fate of wire `i`'s frame of step `k`, counted.
    fn fate(&mut self, i: usize, k: u64) -> Fate {
        let clock = self.clock;
        let w = &mut self.wires[i];
        if w.losses.lost(k) {
            w.dropped += 1;
            return Fate::Drop;
        }
        let release = match clock {
            Clock::Lockstep if w.delay_steps > 0 => k.saturating_add(w.delay_steps),
            Clock::Realtime if w.delay_ns > 0 => now().saturating_add(w.delay_ns),
            _ => return Fate::Deliver,
        };
        w.delayed += 1;
        Fate::Hold(release)
    }

    /// Lock-step: the observer's tick of step `k`, after the event frames due by it, announcing
    /// how many event frames were delivered since the last tick.
    fn tick(&mut self, frame: &[u8]) -> Result<(), Error> {
        let Ok(mut tick) = decode::<Tick>(frame, 0) else {
            return self.inner.send(Channel::SimClock, frame);
        };
        if let Some(i) = self.wire(Channel::Event) {
            self.release(i, tick.k)?;
        }
        tick.events = std::mem::take(&mut self.events);
        encode_into(&tick, &mut self.scratch);
        self.inner.send(Channel::SimClock, &self.scratch)
    }
}

impl<T: Transport> Transport for Lossy<T> {
    /// Writes the link's counts (`dropped`, `delayed` per imperfect channel) into `report`.
    fn count_into(&self, report: &mut NodeReport) {
        for w in &self.wires {
            report.dropped.insert(w.channel, w.dropped);
            report.delayed.insert(w.channel, w.delayed);
        }
    }

    #[inline(always)]
    fn send(&mut self, channel: Channel, frame: &[u8]) -> Result<(), Error> {
        if self.wires.is_empty() {
            // A perfect link: no frame is held, no tick rewritten (the events counted are a tick's).
            return self.inner.send(channel, frame);
        }
        self.release_due()?;
        if channel == Channel::SimClock && self.wire(Channel::Event).is_some() {
            return self.tick(frame);
        }
        let (Some(i), Some(k)) = (self.wire(channel), frame_step(frame)) else {
            return Self::deliver(&mut self.inner, &mut self.events, channel, frame);
        };
        let gaps = self.clock == Clock::Lockstep && carries_gaps(channel);
        if gaps {
            self.release(i, k)?;
        }
        match self.fate(i, k) {
            Fate::Deliver => Self::deliver(&mut self.inner, &mut self.events, channel, frame),
            fate => {
                if let Fate::Hold(at) = fate {
                    self.wires[i].held.push_back((at, frame.to_vec()));
                }
                if gaps {
                    encode_into(&Gap { k }, &mut self.scratch);
                    self.inner.send(channel, &self.scratch)?;
                }
                Ok(())
            }
        }
    }

    #[inline(always)]
    fn try_recv(&mut self, buf: &mut Vec<u8>) -> Result<Option<Channel>, Error> {
        if !self.wires.is_empty() {
            self.release_due()?;
        }
        self.inner.try_recv(buf)
    }

    #[inline(always)]
    fn recv_with<R>(
        &mut self,
        buf: &mut Vec<u8>,
        take: impl FnOnce(Channel, &[u8]) -> R,
    ) -> Result<Option<R>, Error> {
        if !self.wires.is_empty() {
            self.release_due()?;
        }
        self.inner.recv_with(buf, take)
    }

    fn wait(&mut self, timeout: Duration) -> Result<(), Error> {
        let timeout = match (self.clock, self.next_release()) {
            (Clock::Realtime, Some(at)) => timeout.min(Duration::from_nanos(at.saturating_sub(now()))),
            _ => timeout,
        };
        self.inner.wait(timeout)?;
        self.release_due()
    }

    crate::forward!(inner: connect, close_inputs, linger, bye, said_bye);
}

#[cfg(test)]
mod tests;
