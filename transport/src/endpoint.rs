//! The one shell loop of every node: it joins a [`Machine`] to a [`Transport`], encoding what
//! the machine sends, decoding what arrives (a frame that does not decode is rejected, logged and
//! counted, never a crash), counting both at the transport, and waiting for the next frame or the
//! machine's next timeout. Once every buffer has grown to its size, it allocates nothing: frames
//! are encoded into and received into one buffer (grown to the largest frame of the run, not
//! to `MAX_FRAME`: a fleet holds three a loop), an event is decoded into the vectors of the one
//! before, and the counts are arrays by channel.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicI64, Ordering};
use std::time::Duration;

use proto::codec::{decode_msg_into, encode_msg, frame_step};
use proto::report::{Count, NodeReport};
use proto::{Channel, ChannelKind, Event, Fault, Gap, Machine, Msg, Status, Time};

use crate::{Error, Transport};

/// Why a node ended early.
#[derive(Debug, thiserror::Error)]
pub enum Stop {
    #[error(transparent)]
    Transport(#[from] Error),
    #[error(transparent)]
    Fault(#[from] Fault),
    #[error("stopped by a signal at step {step}")]
    Signal { step: u64 },
}

/// Transports may round a wait up to whole milliseconds (iceoryx2's epoll does): a timeout
/// closer than this is slept for instead (to the nanosecond, less the timer slack: 50 us for
/// ordinary threads, none under a real-time policy), and frames arriving meanwhile are taken
/// right after. The loop never spins: a spinning thread under SCHED_FIFO starves everything
/// else on its CPU.
const COARSE: Duration = Duration::from_millis(2);

/// Added to [`now`] ([`shift_clock`]).
static SHIFT_NS: AtomicI64 = AtomicI64::new(0);

/// Nanoseconds since the Unix epoch on the system's real-time clock, shifted by [`shift_clock`]:
/// the [`Time`] of the shells.
pub fn now() -> Time {
    let t =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
    t.saturating_add_signed(SHIFT_NS.load(Ordering::Relaxed))
}

/// Shifts this process's [`now`] by `ns` (`etcnet node --clock-offset-ms`: a node whose clock
/// is off, on a machine whose processes all share one clock).
pub fn shift_clock(ns: i64) {
    SHIFT_NS.store(ns, Ordering::Relaxed);
}

/// A machine's transport with its codec and counters.
#[derive(Debug)]
pub struct Endpoint<T> {
    transport: T,
    /// What is sent is encoded into it; what arrives is copied into it by a transport that
    /// cannot hand a frame where it lies ([`Transport::recv_with`]).
    frame: Vec<u8>,
    /// By channel (`Channel as usize`).
    sent: [Count; CHANNELS],
    inbox: Inbox,
}

/// The receiving side of an [`Endpoint`]: what an arriving frame is decoded into and counted by.
#[derive(Debug)]
struct Inbox {
    /// The system order, which the decoder checks vector lengths against.
    n: usize,
    /// The message last received, written over by the next ([`slot`]).
    msg: Msg,
    /// The event last received, while `msg` holds another message: the next is decoded into its
    /// vectors.
    event: Option<Box<Event>>,
    /// By channel (`Channel as usize`).
    received: [Count; CHANNELS],
    rejected: [u64; CHANNELS],
    gaps: [u64; CHANNELS],
    /// The run's steps `K`: a frame of a step at or beyond it is from no peer ([`Endpoint::with_horizon`]).
    horizon: u64,
}

/// What became of a frame taken.
enum Taken {
    /// Decoded into [`Inbox::msg`], for the machine.
    Message,
    /// It did not decode (rejected, logged and counted).
    Bad,
    /// Of a step beyond the run's (rejected, logged and counted): no peer's.
    Outsider,
}

impl Inbox {
    /// Decodes `frame`, taken off `channel`, into [`Inbox::msg`], counting it.
    #[inline(always)]
    fn take(&mut self, channel: Channel, frame: &[u8]) -> Taken {
        let stepped = matches!(channel.kind(), ChannelKind::Data | ChannelKind::SimClock);
        if let Some(k) = frame_step(frame).filter(|&k| stepped && k >= self.horizon) {
            self.rejected[channel as usize] += 1;
            tracing::warn!(%channel, "rejected a frame of step {k}, beyond the run's {} steps: no peer's", self.horizon);
            return Taken::Outsider;
        }
        let slot = slot(&mut self.msg, &mut self.event, channel);
        let decoded = decode_msg_into(channel, frame, self.n, slot);
        match (&decoded, &*slot) {
            (Ok(()), Msg::Gap(..)) => self.gaps[channel as usize] += 1,
            _ => count(&mut self.received, channel, frame.len()),
        }
        match decoded {
            Ok(()) => Taken::Message,
            Err(e) => {
                self.rejected[channel as usize] += 1;
                tracing::warn!(%channel, "rejected a frame: {e}");
                Taken::Bad
            }
        }
    }
}

const CHANNELS: usize = Channel::ALL.len();

impl<T: Transport> Endpoint<T> {
    pub fn new(transport: T, n: usize) -> Self {
        Self {
            transport,
            frame: Vec::new(),
            sent: [Count::default(); CHANNELS],
            inbox: Inbox {
                n,
                msg: Msg::Gap(Channel::Output, Gap { k: 0 }),
                event: None,
                received: [Count::default(); CHANNELS],
                rejected: [0; CHANNELS],
                gaps: [0; CHANNELS],
                horizon: u64::MAX,
            },
        }
    }

    /// Rejects (and counts) a frame of the loop whose step is `steps` or more: no peer of a run
    /// of `steps` steps sends one, so it is an outsider's (over Zenoh without TLS), not taken as
    /// the peer's being out of step.
    pub fn with_horizon(mut self, steps: u64) -> Self {
        self.inbox.horizon = steps;
        self
    }

    pub fn transport(&mut self) -> &mut T {
        &mut self.transport
    }

    /// Sends everything `machine` has to send.
    #[inline]
    pub fn flush(&mut self, machine: &mut impl Machine) -> Result<(), Error> {
        while let Some(msg) = machine.poll_transmit() {
            let channel = msg.channel();
            encode_msg(msg, &mut self.frame);
            self.transport.send(channel, &self.frame)?;
            count(&mut self.sent, channel, self.frame.len());
        }
        Ok(())
    }

    /// Hands every queued frame to `machine`, sending what it answers after each; true if there
    /// was any. A [`proto::Gap`] is counted apart from the frames received (it is pacing).
    pub fn pump(&mut self, machine: &mut impl Machine, now: impl Fn() -> Time) -> Result<bool, Error> {
        let mut any = false;
        loop {
            let inbox = &mut self.inbox;
            let Some(taken) = self.transport.recv_with(&mut self.frame, |c, frame| inbox.take(c, frame))?
            else {
                break;
            };
            any = true;
            match taken {
                Taken::Message => machine.handle_message(now(), &self.inbox.msg),
                Taken::Bad => {}
                Taken::Outsider => continue,
            }
            self.flush(machine)?;
            // A machine that failed says so before anything else it might take: a peer's last
            // word, which its own failure may have caused, must not be blamed instead.
            if matches!(machine.status(), Status::Failed(_)) {
                break;
            }
        }
        Ok(any)
    }

    /// Writes the transport's counts into `report`: each channel that had any.
    pub fn count_into(&self, report: &mut NodeReport) {
        report.sent = by_channel(&self.sent, |c| c.messages > 0);
        report.received = by_channel(&self.inbox.received, |c| c.messages > 0);
        report.rejected = by_channel(&self.inbox.rejected, |&n| n > 0);
        report.gaps = by_channel(&self.inbox.gaps, |&n| n > 0);
    }
}

/// What a frame of `channel` is decoded into: `msg`, the message last received; for an event,
/// the event before (`event` keeps it aside while other messages come), into whose vectors it is
/// decoded.
#[inline(always)]
fn slot<'a>(msg: &'a mut Msg, event: &mut Option<Box<Event>>, channel: Channel) -> &'a mut Msg {
    if (channel == Channel::Event) != matches!(msg, Msg::Event(_)) {
        match std::mem::replace(msg, Msg::Gap(channel, Gap { k: 0 })) {
            Msg::Event(e) => *event = Some(e),
            _ => {
                if let Some(e) = event.take() {
                    *msg = Msg::Event(e);
                }
            }
        }
    }
    msg
}

/// The channels' counts that `any` says are there, as a report holds them.
fn by_channel<C: Copy>(counts: &[C; CHANNELS], any: impl Fn(&C) -> bool) -> BTreeMap<Channel, C> {
    Channel::ALL.into_iter().zip(counts.iter().copied()).filter(|(_, c)| any(c)).collect()
}

#[inline(always)]
fn count(counts: &mut [Count; CHANNELS], channel: Channel, len: usize) {
    let c = &mut counts[channel as usize];
    c.messages += 1;
    c.bytes += len as u64;
}

/// Runs `machine` over `endpoint` to its end: connects, starts it, then moves frames and
/// timeouts until it is done or failed, or `stop` is set (checked whenever a wait returns: a
/// signal interrupts the wait). `connected` is told once every peer is there.
pub fn run<T: Transport>(
    machine: &mut impl Machine,
    endpoint: &mut Endpoint<T>,
    connect_timeout: Duration,
    stop: &AtomicBool,
    connected: impl FnOnce(),
) -> Result<(), Stop> {
    let stopped = || stop.load(Ordering::Relaxed);
    match endpoint.transport.connect(connect_timeout, &stopped) {
        Err(Error::Stopped) => return Err(Stop::Signal { step: 0 }),
        other => other?,
    }
    connected();
    machine.start(now());
    loop {
        endpoint.flush(machine)?;
        match machine.status() {
            Status::Done => return Ok(()),
            // A peer that ended normally before this node had what it waited for from it had
            // nothing more to send: in real time it skipped its last steps (woken too late).
            Status::Failed(Fault::PeerLost { peer, step, .. }) if endpoint.transport.said_bye(*peer) => {
                tracing::warn!(
                    "{} ended normally before step {step}: the steps after it are skipped",
                    peer.process()
                );
                return Ok(());
            }
            Status::Failed(f) => return Err(f.clone().into()),
            Status::Running => {}
        }
        if endpoint.pump(machine, now)? {
            continue;
        }
        if stopped() {
            return Err(Stop::Signal { step: machine.report().steps });
        }
        let t = now();
        let left = machine
            .poll_timeout()
            .map_or(Duration::from_secs(1), |d| Duration::from_nanos(d.saturating_sub(t)));
        if left.is_zero() {
            machine.handle_timeout(t);
        } else if left >= COARSE {
            endpoint.transport.wait(left - COARSE / 2)?;
        } else {
            std::thread::sleep(left);
        }
    }
}
