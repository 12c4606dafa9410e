//! The medium in real time (`etcnet run --loops M --clock realtime` with a `[medium]`): a bus
//! that carries `capacity` event frames a second over all loops, each frame holding it for
//! `1 / capacity` seconds, the frames served in the order they are offered. [`Bus`] is the
//! arbiter's model of it; [`Reserved`] is the observer's side, which asks the fleet's arbiter
//! for a [`Slot`] for every event frame, then sends it at once, holds it until its slot, or drops
//! it. Real time has no step at which the loops' frames stand side by side, so the protocols of
//! lock-step do not apply: a frame offered while the bus is busy waits behind those before it
//! (`overflow = "delay"`) or is dropped (`"drop"`, try once).

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use proto::Channel;
use proto::codec::frame_step;
use proto::medium::{MediumCount, Overflow, Request, Slot};

use super::{MAX_HELD, MediumLine, ask};
use crate::{Error, Transport};

/// The arbiter's model of the bus: when it is next free.
#[derive(Debug, Clone)]
pub struct Bus {
    /// How long one frame holds the bus.
    slot: Duration,
    overflow: Overflow,
    /// When the last frame granted leaves the bus.
    free_at: Option<Instant>,
}

impl Bus {
    /// A bus of `capacity` frames a second (at least 1), with `overflow` for a frame that finds
    /// it busy.
    pub fn new(capacity: u64, overflow: Overflow) -> Self {
        Self {
            slot: Duration::from_secs(1) / u32::try_from(capacity.max(1)).unwrap_or(u32::MAX),
            overflow,
            free_at: None,
        }
    }

    /// A frame offered at `now`: how long after `now` it goes on the bus, or `None` when it is
    /// dropped (the bus busy and `overflow = "drop"`).
    pub fn offer(&mut self, now: Instant) -> Option<Duration> {
        let free_at = self.free_at.unwrap_or(now);
        let wait = free_at.saturating_duration_since(now);
        if !wait.is_zero() && self.overflow == Overflow::Drop {
            return None;
        }
        self.free_at = Some(now.max(free_at) + self.slot);
        Some(wait)
    }
}

/// An observer's transport in a real-time fleet: each event frame waits for its [`Slot`] from
/// the fleet's arbiter, over the observer's own [`MediumLine`].
#[derive(Debug)]
pub struct Reserved<T, L> {
    inner: T,
    line: L,
    /// Frames waiting for their slot, in slot order: when each goes, and the frame.
    held: VecDeque<(Instant, Vec<u8>)>,
    counts: MediumCount,
    /// The arbiter is lost when a slot takes longer than this.
    timeout: Duration,
    stop: fn() -> bool,
    frame: Vec<u8>,
}

impl<T: Transport, L: MediumLine> Reserved<T, L> {
    /// `inner`, its event frames sent when `line`'s arbiter says; a slot later than `timeout`
    /// is an error, and so is `stop`.
    pub fn new(inner: T, line: L, timeout: Duration, stop: fn() -> bool) -> Self {
        Self {
            inner,
            line,
            held: VecDeque::new(),
            counts: MediumCount::default(),
            timeout,
            stop,
            frame: Vec::new(),
        }
    }

    /// Asks the arbiter for the slot of step `k`'s frame.
    fn reserve(&mut self, k: u64) -> Result<Option<Duration>, Error> {
        let waiting = u32::try_from(self.held.len() + 1).unwrap_or(u32::MAX);
        let request = Request { k, waiting, margin: f64::NAN };
        let slot: Slot = ask(
            &mut self.line,
            &mut self.frame,
            &request,
            "slot",
            (self.timeout, &self.stop),
            |s: &Slot| s.k,
        )?;
        Ok(slot.wait_ns.map(Duration::from_nanos))
    }

    /// Sends the held frames whose slot has come.
    fn release(&mut self) -> Result<(), Error> {
        let now = Instant::now();
        while self.held.front().is_some_and(|(at, _)| *at <= now) {
            let (_, frame) = self.held.pop_front().expect("just looked");
            self.inner.send(Channel::Event, &frame)?;
            self.counts.delivered += 1;
        }
        Ok(())
    }
}

impl<T: Transport, L: MediumLine> Transport for Reserved<T, L> {
    fn connect(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<(), Error> {
        self.inner.connect(timeout, stop)?;
        self.line.connect(timeout, stop)
    }

    fn send(&mut self, channel: Channel, frame: &[u8]) -> Result<(), Error> {
        if channel != Channel::Event {
            return self.inner.send(channel, frame);
        }
        self.release()?;
        let k = frame_step(frame).ok_or_else(|| Error::Medium("an event frame without its step".into()))?;
        self.counts.offered += 1;
        match self.reserve(k)? {
            None => self.counts.dropped += 1,
            Some(wait) if wait.is_zero() => {
                self.inner.send(Channel::Event, frame)?;
                self.counts.delivered += 1;
            }
            Some(wait) => {
                if self.held.len() == MAX_HELD {
                    self.held.pop_front();
                    self.counts.dropped += 1;
                }
                self.held.push_back((Instant::now() + wait, frame.to_vec()));
                self.counts.delayed += 1;
            }
        }
        Ok(())
    }

    fn try_recv(&mut self, buf: &mut Vec<u8>) -> Result<Option<Channel>, Error> {
        self.release()?;
        self.inner.try_recv(buf)
    }

    /// The inner wait, cut short when a held frame's slot comes first.
    fn wait(&mut self, timeout: Duration) -> Result<(), Error> {
        self.release()?;
        let until_slot = self.held.front().map(|(at, _)| at.saturating_duration_since(Instant::now()));
        self.inner.wait(until_slot.map_or(timeout, |s| s.min(timeout)))?;
        self.release()
    }

    /// The inner transport's counts, and what the medium did with the event frames.
    fn count_into(&self, report: &mut proto::report::NodeReport) {
        self.inner.count_into(report);
        report.medium = Some(MediumCount { held: self.held.len() as u64, ..self.counts });
    }

    crate::forward!(inner: close_inputs, linger, bye, said_bye);
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn a_free_bus_takes_a_frame_at_once_and_is_busy_for_one_slot() {
        let t0 = Instant::now();
        for overflow in [Overflow::Drop, Overflow::Delay] {
            let mut bus = Bus::new(100, overflow);
            assert_eq!(bus.offer(t0), Some(Duration::ZERO));
            assert_eq!(bus.offer(t0 + 10 * MS), Some(Duration::ZERO), "free again after 1/100 s");
            assert_eq!(bus.offer(t0 + 25 * MS), Some(Duration::ZERO));
        }
    }

    #[test]
    fn a_frame_that_finds_the_bus_busy_is_dropped_or_waits_behind_the_others() {
        let t0 = Instant::now();
        let mut drop = Bus::new(100, Overflow::Drop);
        assert_eq!(drop.offer(t0), Some(Duration::ZERO));
        assert_eq!(drop.offer(t0 + 3 * MS), None);
        assert_eq!(drop.offer(t0 + 9 * MS), None, "a dropped frame holds no slot, the first still does");
        assert_eq!(drop.offer(t0 + 10 * MS), Some(Duration::ZERO));

        let mut delay = Bus::new(100, Overflow::Delay);
        assert_eq!(delay.offer(t0), Some(Duration::ZERO));
        assert_eq!(delay.offer(t0 + 3 * MS), Some(7 * MS));
        assert_eq!(delay.offer(t0 + 4 * MS), Some(16 * MS), "behind both");
        assert_eq!(delay.offer(t0 + 50 * MS), Some(Duration::ZERO), "the queue has drained by then");
    }

    #[test]
    fn over_any_second_the_bus_carries_at_most_its_capacity() {
        // Frames offered every 0.3 ms for 2 s on a bus of 1000 a second: one frame a slot. The
        // delayed frames keep the bus busy; with drops it idles until the next offer, at most
        // 0.3 ms a frame.
        let t0 = Instant::now();
        for overflow in [Overflow::Drop, Overflow::Delay] {
            let mut bus = Bus::new(1000, overflow);
            let starts: Vec<Duration> = (0..6666u32)
                .filter_map(|i| {
                    let at = Duration::from_micros(300) * i;
                    bus.offer(t0 + at).map(|wait| at + wait)
                })
                .collect();
            assert!(starts.windows(2).all(|w| w[1] - w[0] >= MS), "{overflow}: one frame a slot");
            let first_second = starts.iter().filter(|&&s| s < Duration::from_secs(1)).count();
            let least = if overflow == Overflow::Delay { 1000 } else { 769 };
            assert!((least..=1000).contains(&first_second), "{overflow}: {first_second}");
        }
    }
}
