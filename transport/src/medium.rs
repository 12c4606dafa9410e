//! The shared medium as a decorator of any [`Transport`]: [`Gate`] wraps an observer's transport
//! and holds its event frames and its simulation-clock tick until the medium has arbitrated the
//! step ([`arbitrate`], over every loop that shares it); [`Gate::grant`] then sends the frames
//! granted, drops or keeps the rest (`medium.overflow`), and sends the tick announcing how many
//! event frames it let through, as the link model does ([`crate::link`]). Lock-step only: a step
//! is the medium's unit of time. As processes ([`Consulted`]), the gate asks the fleet's arbiter
//! over a line of its own ([`MediumLine`], over iceoryx2 or Zenoh) for each step's grant. What the keys mean is `docs/FLEET.md`.
//!
//! Counts per gate: every frame the observer offered is, at the end, delivered, dropped, or still
//! held (`offered = delivered + dropped + held`); `delayed` counts the frames held past their
//! step (each once), whatever became of them after.

use std::collections::VecDeque;

use proto::codec::{decode, encode_into};
use proto::medium::{Overflow, Protocol};
use proto::{Channel, Tick};

use crate::{Error, Transport};

/// A sender holds at most this many frames for the medium (`overflow = "delay"`): beyond, the
/// oldest is dropped.
pub const MAX_HELD: usize = 1000;

/// What a gate's frames became.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts {
    pub offered: u64,
    pub delivered: u64,
    pub dropped: u64,
    pub delayed: u64,
}

/// An observer's transport whose event frames and ticks wait for the medium. Its buffers are
/// reused: once warm, holding and granting allocates nothing.
#[derive(Debug)]
pub struct Gate<T> {
    inner: T,
    /// Event frames waiting, oldest first, each with whether it has been held past its step.
    held: VecDeque<(Vec<u8>, bool)>,
    /// Buffers of frames sent or dropped, for the next ones held.
    spare: Vec<Vec<u8>>,
    /// The tick of the step, once the observer has sent it.
    tick: Vec<u8>,
    ticked: bool,
    counts: Counts,
}

impl<T: Transport> Gate<T> {
    pub fn new(inner: T) -> Self {
        Self {
            inner,
            held: VecDeque::new(),
            spare: Vec::new(),
            tick: Vec::new(),
            ticked: false,
            counts: Counts::default(),
        }
    }

    /// Event frames waiting for the medium.
    pub fn waiting(&self) -> usize {
        self.held.len()
    }

    /// Whether the observer has ticked the step the medium is to arbitrate.
    pub fn ticked(&self) -> bool {
        self.ticked
    }

    pub fn counts(&self) -> Counts {
        self.counts
    }

    /// The medium's word for this step: the `granted` oldest waiting frames go out, the rest are
    /// dropped or held (`overflow`), then the tick, announcing the frames sent.
    pub fn grant(&mut self, granted: usize, overflow: Overflow) -> Result<(), Error> {
        let granted = granted.min(self.held.len());
        for (frame, _) in self.held.drain(..granted) {
            self.inner.send(Channel::Event, &frame)?;
            self.spare.push(frame);
        }
        self.counts.delivered += granted as u64;
        match overflow {
            Overflow::Drop => {
                self.counts.dropped += self.held.len() as u64;
                self.spare.extend(self.held.drain(..).map(|(frame, _)| frame));
            }
            Overflow::Delay => {
                for (_, late) in self.held.iter_mut().filter(|(_, late)| !*late) {
                    *late = true;
                    self.counts.delayed += 1;
                }
            }
        }
        if !std::mem::take(&mut self.ticked) {
            return Ok(());
        }
        if let Ok(mut tick) = decode::<Tick>(&self.tick, 0) {
            tick.events = granted as u32;
            encode_into(&tick, &mut self.tick);
        }
        self.inner.send(Channel::SimClock, &self.tick)
    }
}

impl<T: Transport> Transport for Gate<T> {
    fn send(&mut self, channel: Channel, frame: &[u8]) -> Result<(), Error> {
        match channel {
            Channel::Event => {
                if self.held.len() == MAX_HELD
                    && let Some((oldest, _)) = self.held.pop_front()
                {
                    self.spare.push(oldest);
                    self.counts.dropped += 1;
                }
                let mut buf = self.spare.pop().unwrap_or_default();
                buf.clear();
                buf.extend_from_slice(frame);
                self.held.push_back((buf, false));
                self.counts.offered += 1;
                Ok(())
            }
            Channel::SimClock => {
                self.tick.clear();
                self.tick.extend_from_slice(frame);
                self.ticked = true;
                Ok(())
            }
            _ => self.inner.send(channel, frame),
        }
    }

    crate::forward!(inner: connect, try_recv, wait, close_inputs, linger, bye, said_bye, count_into);
}

/// One loop's claim on the medium at a step: its frames waiting and its trigger margin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Claim {
    pub waiting: usize,
    pub margin: f64,
}

/// The medium's arbiter: the protocol, the capacity, and round robin's turn.
#[derive(Debug, Clone)]
pub struct Arbiter {
    protocol: Protocol,
    capacity: Option<u64>,
    /// Round robin: the loop whose turn comes first at the next step.
    next: usize,
    order: Vec<usize>,
}

impl Arbiter {
    /// `capacity` frames per step (`None`: unlimited) under `protocol`.
    pub fn new(protocol: Protocol, capacity: Option<u64>) -> Self {
        Self { protocol, capacity, next: 0, order: Vec::new() }
    }

    /// Frames granted to each loop (`grants[i]`, loop `i` of `claims`): every waiting frame when
    /// they fit; otherwise `capacity` frames, one per loop a turn, the loops in the protocol's
    /// order (round robin: cyclic from the loop after the last one served; priority: by margin,
    /// largest first, ties to the lower index).
    pub fn arbitrate(&mut self, claims: &[Claim], grants: &mut Vec<usize>) {
        grants.clear();
        grants.extend(claims.iter().map(|c| c.waiting));
        let total: u64 = claims.iter().map(|c| c.waiting as u64).sum();
        let Some(capacity) = self.capacity.filter(|&c| c < total) else {
            return;
        };
        grants.iter_mut().for_each(|g| *g = 0);
        self.order.clear();
        let m = claims.len();
        match self.protocol {
            Protocol::RoundRobin => {
                self.order.extend((0..m).map(|i| (self.next + i) % m).filter(|&i| claims[i].waiting > 0))
            }
            Protocol::Priority => {
                self.order.extend((0..m).filter(|&i| claims[i].waiting > 0));
                self.order.sort_by(|&a, &b| claims[b].margin.total_cmp(&claims[a].margin).then(a.cmp(&b)));
            }
        }
        let mut left = capacity;
        let mut last = None;
        while left > 0 {
            for &i in &self.order {
                if left == 0 {
                    break;
                }
                if grants[i] < claims[i].waiting {
                    grants[i] += 1;
                    left -= 1;
                    last = Some(i);
                }
            }
        }
        if let Some(i) = last {
            self.next = (i + 1) % m;
        }
    }
}

mod bus;
mod consult;
mod line;
pub use bus::{Bus, Reserved};
pub use consult::{AfterGo, Consulted};
pub(crate) use line::ask;
pub use line::{GoReceiver, GoSender, MediumLine, SLICE, no_go, recv_within};

#[cfg(test)]
mod tests;
