//! [`Watcher`]: a run's channels over iceoryx2 or Zenoh, read-only, into a [`Live`] view.
//!
//! Two threads: the reader attaches to every channel of the run — over iceoryx2 a [`Monitor`]
//! each, over Zenoh a [`transport::zenoh::watch::Watch`] each on one session to the run's
//! endpoints — gives the nodes their go (iceoryx2, a run the launcher started), and every
//! [`transport::iox2::POLL`] takes off the frames that came, as one batch, into a queue of at
//! most [`QUEUE`] bytes (a batch that finds no room is dropped and counted); the publisher
//! turns them into the view's messages ([`Feed`]), the simulated time and, every
//! [`METRICS_EVERY`], the metrics, no faster than its viewers that read take them
//! ([`Live::wait_for_readers`]). The run never waits for either: a monitor that falls behind
//! loses frames ([`transport::iox2::MONITOR_DEPTH`]; a Zenoh watch's queue,
//! [`transport::zenoh::watch::QUEUE`], counted with the rest), and so does a viewer
//! ([`crate::server::BACKLOG`]). The reader runs at the nodes' priority and sleeps a poll between
//! its looks: it only moves frames, and a monitor holds a few hundred steps of a lock-step run,
//! so it must not wait for a CPU behind nodes that spin; nor do the server's threads, which only
//! move bytes. The publisher, which encodes every message, runs under SCHED_IDLE
//! ([`launch::rt::background`]) and yields after each frame: a node that wakes or spins takes
//! the CPU from it at once. The
//! reader wakes the publisher once a poll, not once a frame (in lock-step a frame comes every
//! few microseconds).

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, SyncSender, channel, sync_channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, anyhow};
use foxglove::websocket::Status;
use proto::medium::Go;
use proto::{Channel, Clock, NodeId, Scenario};
use transport::RunScope;
use transport::iox2::{GoSend, Monitor};
use transport::medium::GoSender;

use crate::feed::Feed;
use crate::server::Live;

/// Bytes of frames between the reader and the publisher, at most (each frame counted with
/// [`FRAME_COST`] more): a lock-step run of 20 000 steps, about 110 000 frames, fits.
pub const QUEUE: usize = 64 << 20;
/// What a queued frame costs beyond its bytes.
const FRAME_COST: usize = 64;
/// The longest the publisher waits at once for a viewer that reads but is behind.
const READERS_WAIT: Duration = Duration::from_secs(1);
/// The longest it waits for them in all: past it, a slow viewer loses messages (counted) and the
/// view ends with the run.
const READERS_BUDGET: Duration = Duration::from_secs(10);
/// The metrics go out at most this often (and once at the end).
pub const METRICS_EVERY: Duration = Duration::from_millis(50);

type Frame = (Channel, Vec<u8>, u64);

/// A batch of frames and what it counts for in the queue ([`FRAME_COST`] a frame more than its
/// bytes).
type Batch = (Vec<Frame>, usize);

/// The reader's batches on their way to the publisher, and the bytes they hold (at most
/// [`QUEUE`]).
struct Batches {
    tx: Sender<Batch>,
    queued: Arc<AtomicUsize>,
}

impl Batches {
    /// Queues `batch` if there is room for all of it; whether there was.
    fn send(&self, batch: Vec<Frame>) -> bool {
        let n = batch.iter().map(|(_, f, _)| f.len() + FRAME_COST).sum();
        if self.queued.load(Ordering::Acquire) + n > QUEUE {
            return false;
        }
        self.queued.fetch_add(n, Ordering::AcqRel);
        self.tx.send((batch, n)).is_ok()
    }
}

/// The reader's ends of a run: a tap per channel, and the go it gave (kept until the end:
/// a frame lives in its publisher's memory).
type Attached = (Vec<(Channel, Tap)>, Option<GoSend>);

/// Where a watcher reads the run's channels.
#[derive(Debug, Clone, Default)]
pub enum Via {
    /// The run's iceoryx2 services on this host.
    #[default]
    Iceoryx2,
    /// A Zenoh session of the watcher's own to the run's endpoints.
    #[cfg(feature = "zenoh")]
    Zenoh(transport::zenoh::Options),
}

/// One channel's reading end.
enum Tap {
    Iox2(Monitor),
    #[cfg(feature = "zenoh")]
    Zenoh(transport::zenoh::watch::Watch),
}

impl Tap {
    /// The next frame, if one is there.
    fn try_recv(&mut self) -> Option<Vec<u8>> {
        match self {
            Tap::Iox2(m) => m.try_recv().ok().flatten(),
            #[cfg(feature = "zenoh")]
            Tap::Zenoh(w) => w.recv_timeout(Duration::ZERO),
        }
    }

    /// Whether the channel's publisher has left.
    fn gone(&self) -> bool {
        match self {
            Tap::Iox2(m) => m.publishers() == 0,
            #[cfg(feature = "zenoh")]
            Tap::Zenoh(w) => w.gone(),
        }
    }

    /// Frames it lost before the reader took them (counted: a Zenoh watch's full queue).
    fn lost(&self) -> u64 {
        match self {
            Tap::Iox2(_) => 0,
            #[cfg(feature = "zenoh")]
            Tap::Zenoh(w) => w.dropped(),
        }
    }
}

/// A run's watcher: attach with [`launch::watch::Watch::attach`] (the launcher does), then
/// [`Watcher::finish`] with the run's summary.
#[derive(Debug)]
pub struct Watcher {
    live: Arc<Live>,
    scenario: Scenario,
    clock: Clock,
    /// Give the nodes their go once attached (a run the launcher started with `--go`).
    go: bool,
    via: Via,
    running: Mutex<Option<Running>>,
    /// The view's state once the run has ended.
    ended: Mutex<Option<Feed>>,
}

#[derive(Debug)]
struct Running {
    done: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
    reader: JoinHandle<()>,
    publisher: JoinHandle<Feed>,
}

/// Nanoseconds since the Unix epoch.
pub fn wall_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

impl Watcher {
    /// A watcher of a run whose nodes wait for its go (`go`: the launcher started them with
    /// `--go`), or of a run that goes on its own (`etcnet view --run-id`).
    pub fn new(live: Arc<Live>, scenario: &Scenario, clock: Clock, go: bool) -> Self {
        let (running, ended) = (Mutex::new(None), Mutex::new(None));
        Self { live, scenario: scenario.clone(), clock, go, via: Via::Iceoryx2, running, ended }
    }

    /// A watcher of a run that goes on its own, over Zenoh through the run's endpoints in
    /// `options` (`etcnet view --run-id --connect`).
    #[cfg(feature = "zenoh")]
    pub fn zenoh(
        live: Arc<Live>,
        scenario: &Scenario,
        clock: Clock,
        options: transport::zenoh::Options,
    ) -> Self {
        Self { via: Via::Zenoh(options), ..Self::new(live, scenario, clock, false) }
    }

    /// Whether the run has ended: every channel's publisher has left and all was taken.
    pub fn ended(&self) -> bool {
        self.running.lock().map_or(true, |r| r.as_ref().is_none_or(|r| r.reader.is_finished()))
    }

    /// The run is over: the last metrics, with the run's `summary`, and a status for a run that
    /// does not track (`warning`) or failed (`error`, at step `failed_at`).
    pub fn finish(&self, summary: serde_json::Value, warning: Option<&str>, error: Option<(u64, &str)>) {
        let ended = self.ended.lock().ok().and_then(|mut e| e.take());
        let mut feed = ended.unwrap_or_else(|| Feed::new(&self.scenario, self.clock));
        feed.clients = self.live.clients();
        for c in feed.clients.iter().filter(|c| c.dropped > 0) {
            tracing::warn!(
                "the viewer at {} did not keep up: it lost {} messages (the run was not held up)",
                c.addr,
                c.dropped
            );
        }
        let at = feed.sim_time().unwrap_or_else(wall_ns);
        self.live.publish(&feed.metrics_out(Some(summary), at));
        if let Some(w) = warning {
            self.live.status(Status::warning(format!("WARNING: {w}")).with_id("warning"));
        }
        if let Some((k, e)) = error {
            self.live.status(Status::error(format!("FAILED at step {k}: {e}")).with_id("failed"));
        }
    }
}

impl launch::watch::Watch for Watcher {
    fn attach(&self, run_id: &str, timeout: Duration) -> Result<()> {
        let done = Arc::new(AtomicBool::new(false));
        let dropped = Arc::new(AtomicU64::new(0));
        let (tx, rx) = channel::<Batch>();
        let queued = Arc::new(AtomicUsize::new(0));
        let (tx, rx) = (Batches { tx, queued: queued.clone() }, (rx, queued));
        let (ready_tx, ready) = sync_channel::<Result<()>>(1);
        let reader = {
            let (run_id, clock, go, via) = (run_id.to_string(), self.clock, self.go, self.via.clone());
            let (done, dropped) = (done.clone(), dropped.clone());
            std::thread::Builder::new().name("live-reader".into()).spawn(move || {
                read(&run_id, (clock, go, &via), timeout, &done, &tx, &ready_tx, &dropped);
            })?
        };
        let publisher = {
            let (live, feed, dropped) =
                (self.live.clone(), Feed::new(&self.scenario, self.clock), dropped.clone());
            std::thread::Builder::new()
                .name("live-publisher".into())
                .spawn(move || publish(&live, feed, &rx, &dropped))?
        };
        if let Ok(mut r) = self.running.lock() {
            *r = Some(Running { done, dropped, reader, publisher });
        }
        match ready.recv_timeout(timeout + timeout) {
            Ok(r) => r,
            Err(_) => Err(anyhow!("the live view did not attach within {timeout:?}")),
        }
    }

    fn detach(&self) {
        let Some(r) = self.running.lock().ok().and_then(|mut r| r.take()) else { return };
        r.done.store(true, Ordering::Release);
        let _ = r.reader.join();
        if let (Ok(feed), Ok(mut e)) = (r.publisher.join(), self.ended.lock()) {
            *e = Some(feed);
        }
        let dropped = r.dropped.load(Ordering::Relaxed);
        if dropped > 0 {
            tracing::warn!(
                "the live view fell behind the run: {dropped} frames dropped (the run was not held up)"
            );
        }
    }
}

/// Attaches to every channel of run `run_id` over Zenoh: one session, every subscriber declared
/// before it waits for the first publisher.
#[cfg(feature = "zenoh")]
fn attach_zenoh(
    run_id: &str,
    clock: Clock,
    options: &transport::zenoh::Options,
    timeout: Duration,
    stop: &dyn Fn() -> bool,
) -> Result<Vec<(Channel, Tap)>> {
    use transport::zenoh::watch::Watch;
    let session = Watch::session(options, timeout).context("the view's Zenoh session")?;
    let watches = crate::feed::watched(clock)
        .map(|c| Ok((c, Watch::subscribe(&session, run_id, c)?)))
        .collect::<Result<Vec<_>, transport::Error>>()?;
    for (channel, w) in &watches {
        w.wait_seen(timeout, stop).with_context(|| format!("attaching to {channel} of run {run_id}"))?;
    }
    Ok(watches.into_iter().map(|(c, w)| (c, Tap::Zenoh(w))).collect())
}

/// The reader: attaches, gives the go if it is to, and takes frames off until `done` or the
/// run's publishers have all left, and nothing is left.
fn read(
    run_id: &str,
    (clock, give_go, via): (Clock, bool, &Via),
    timeout: Duration,
    done: &AtomicBool,
    tx: &Batches,
    ready: &SyncSender<Result<()>>,
    dropped: &AtomicU64,
) {
    let stop = || done.load(Ordering::Acquire);
    let attached = || -> Result<Attached> {
        match via {
            Via::Iceoryx2 => {}
            #[cfg(feature = "zenoh")]
            Via::Zenoh(options) => return Ok((attach_zenoh(run_id, clock, options, timeout, &stop)?, None)),
        }
        let scope = RunScope::new(run_id)?;
        let mut monitors = Vec::new();
        for channel in crate::feed::watched(clock) {
            let m = Monitor::attach(&scope, channel.service(), timeout, &stop)
                .with_context(|| format!("attaching to {channel} of run {run_id}"))?;
            monitors.push((channel, Tap::Iox2(m)));
        }
        if !give_go {
            return Ok((monitors, None));
        }
        let mut go = GoSend::open(&scope, "watcher-go")?;
        go.connect(NodeId::ALL.len(), timeout, &stop).context("waiting for the nodes to wait for the go")?;
        go.send(&proto::codec::encode(&Go { loops: 1 }))?;
        Ok((monitors, Some(go)))
    };
    let (mut monitors, _go) = match attached() {
        Ok(a) => {
            let _ = ready.send(Ok(()));
            a
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let mut lost = 0;
    loop {
        // Look before taking: what was queued before the run ended is taken below.
        let ending = stop() || monitors.iter().all(|(_, m)| m.gone());
        let mut got = false;
        let mut batch = Vec::new();
        // Controls before outputs: a control that came before the next step's output is taken
        // first (the live deadline misses, `Feed`), and the start before either.
        for (channel, m) in monitors.iter_mut().rev() {
            while let Some(frame) = m.try_recv() {
                got = true;
                // A publisher's last word to its peers (over iceoryx2), no frame of the channel.
                if !proto::codec::is_bye(&frame) {
                    batch.push((*channel, frame, wall_ns()));
                }
            }
        }
        let n = batch.len() as u64;
        if n > 0 && !tx.send(batch) {
            dropped.fetch_add(n, Ordering::Relaxed);
        }
        let now_lost: u64 = monitors.iter().map(|(_, m)| m.lost()).sum();
        dropped.fetch_add(now_lost - lost, Ordering::Relaxed);
        lost = now_lost;
        match (got, ending) {
            (false, true) => return,
            (true, true) => {}
            _ => std::thread::sleep(transport::iox2::POLL),
        }
    }
}

/// The publisher: every frame into the view, the time, and the metrics now and then.
fn publish(
    live: &Live,
    mut feed: Feed,
    (rx, queued): &(Receiver<Batch>, Arc<AtomicUsize>),
    dropped: &AtomicU64,
) -> Feed {
    launch::rt::background();
    let mut metrics_at = Instant::now();
    let mut told = false;
    let mut waited = Duration::ZERO;
    loop {
        match rx.recv_timeout(METRICS_EVERY) {
            Ok((batch, n)) => {
                queued.fetch_sub(n, Ordering::AcqRel);
                let before = feed.sim_time();
                for (channel, frame, wall) in batch {
                    for out in feed.frame_for(channel, &frame, wall, &|t| live.wanted(t)) {
                        live.publish(&out);
                    }
                    // SCHED_IDLE gives way to a node that wakes, not to one that spins: a node
                    // that spins yields, and would wait for this thread's whole slice.
                    std::thread::yield_now();
                }
                // The time once a batch, at its newest step.
                if let Some(t) = feed.sim_time().filter(|&t| Some(t) != before) {
                    live.time(t);
                }
                if let Some(left) = READERS_BUDGET.checked_sub(waited).filter(|l| !l.is_zero()) {
                    let at = Instant::now();
                    live.wait_for_readers(READERS_WAIT.min(left));
                    waited += at.elapsed();
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if let (Some(k), false) = (feed.diverged(), told) {
            live.status(
                Status::error(format!("FAILED at step {k}: the output is not finite")).with_id("failed"),
            );
            told = true;
        }
        if metrics_at.elapsed() >= METRICS_EVERY {
            feed.viewer_dropped = dropped.load(Ordering::Relaxed);
            feed.clients = live.clients();
            live.publish(&feed.metrics_out(None, feed.sim_time().unwrap_or_else(wall_ns)));
            metrics_at = Instant::now();
        }
    }
    feed.viewer_dropped = dropped.load(Ordering::Relaxed);
    feed
}

/// The clock of run `run_id`, from the channels it has (lock-step's `sim_clock`, real time's
/// `start`), waiting up to `wait` for one of them to come up.
pub fn clock_of(run_id: &str, wait: Duration, stop: &dyn Fn() -> bool) -> Result<Clock> {
    let scope = RunScope::new(run_id)?;
    let until = Instant::now() + wait;
    let look = Duration::from_millis(50);
    loop {
        for (channel, clock) in [(Channel::SimClock, Clock::Lockstep), (Channel::Start, Clock::Realtime)] {
            if Monitor::attach(&scope, channel.service(), look, stop).is_ok() {
                return Ok(clock);
            }
        }
        if stop() || Instant::now() >= until {
            return Err(anyhow!("run {run_id} has no channels up (waited {wait:?}): is it running?"));
        }
    }
}
