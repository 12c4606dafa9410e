//! [`Watch`]: one channel of a live run over Zenoh, read-only (`etcnet topic --connect`,
//! `etcnet view --connect`): a session connected to the run's endpoints (its own, or one that
//! the watches of a view share), subscribed to the channel's first link
//! (`etcnet/<run id>/<channel>/<subscriber>`), and watching the publisher's liveliness token to
//! know when the run has ended. Its callback never blocks Zenoh: a frame that finds the queue of
//! [`QUEUE`] frames full is dropped and counted, so a watcher that falls behind loses frames
//! and never holds the run's session up.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, sync_channel};
use std::time::{Duration, Instant};

use proto::Channel;
use zenoh::pubsub::Subscriber;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use super::{Options, call, config, key};
use crate::Error;

/// Frames a watcher holds before it drops new ones.
pub const QUEUE: usize = 4096;

/// A read-only subscriber on one channel of a run over Zenoh.
pub struct Watch {
    rx: Receiver<Vec<u8>>,
    key: String,
    /// The channel's publisher's token: seen, and gone since.
    seen: Arc<AtomicBool>,
    gone: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
    _frames: Subscriber<()>,
    _tokens: Subscriber<()>,
    _session: Session,
}

impl std::fmt::Debug for Watch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Watch").field("key", &self.key).finish_non_exhaustive()
    }
}

impl Watch {
    /// Subscribes to `channel` of run `run_id` through the endpoints of `options` and waits at
    /// most `wait` for the channel's publisher to be there ([`Error::PeersMissing`]); `stop`
    /// ends the wait ([`Error::Stopped`]).
    pub fn open(
        run_id: &str,
        channel: Channel,
        options: &Options,
        wait: Duration,
        stop: &dyn Fn() -> bool,
    ) -> Result<Self, Error> {
        let watch = Self::subscribe(&Self::session(options, wait)?, run_id, channel)?;
        watch.wait_seen(wait, stop)?;
        Ok(watch)
    }

    /// A watcher's session, connected to the endpoints of `options` (several [`Watch`]es may
    /// share it: a [`Session`] is a handle).
    pub fn session(options: &Options, wait: Duration) -> Result<Session, Error> {
        zenoh::open(config(options, wait)?).wait().map_err(call("opening the watcher's session"))
    }

    /// Subscribes to `channel` of run `run_id` on `session`, without waiting for its publisher
    /// ([`Watch::wait_seen`]).
    pub fn subscribe(session: &Session, run_id: &str, channel: Channel) -> Result<Self, Error> {
        let to = channel.subscribers()[0];
        let k = key(run_id, &format!("{}/{}", channel.service(), to.name()));
        let (tx, rx) = sync_channel(QUEUE);
        let dropped = Arc::new(AtomicU64::new(0));
        let lost = dropped.clone();
        let frames = session
            .declare_subscriber(k.clone())
            .callback(move |s| {
                if tx.try_send(s.payload().to_bytes().into_owned()).is_err() {
                    lost.fetch_add(1, Ordering::Relaxed);
                }
            })
            .wait()
            .map_err(call(format!("declaring the subscriber {k}")))?;
        let token = key(
            run_id,
            &format!("node/{}/{}", channel.publisher().name(), super::node_zid(run_id, channel.publisher())),
        );
        let (seen, gone) = (Arc::new(AtomicBool::new(false)), Arc::new(AtomicBool::new(false)));
        let (s, g) = (seen.clone(), gone.clone());
        let tokens = session
            .liveliness()
            .declare_subscriber(token.clone())
            .history(true)
            .callback(move |sample| match sample.kind() {
                SampleKind::Put => s.store(true, Ordering::Release),
                SampleKind::Delete => g.store(true, Ordering::Release),
            })
            .wait()
            .map_err(call(format!("watching the token {token}")))?;
        let session = session.clone();
        Ok(Self { rx, key: k, seen, gone, dropped, _frames: frames, _tokens: tokens, _session: session })
    }

    /// Waits at most `wait` for the channel's publisher to be there ([`Error::PeersMissing`]);
    /// `stop` ends the wait ([`Error::Stopped`]).
    pub fn wait_seen(&self, wait: Duration, stop: &dyn Fn() -> bool) -> Result<(), Error> {
        let until = Instant::now() + wait;
        while !self.seen.load(Ordering::Acquire) {
            if stop() {
                return Err(Error::Stopped);
            }
            if Instant::now() >= until {
                return Err(Error::PeersMissing {
                    service: self.key.clone(),
                    peers: "publishers",
                    have: 0,
                    want: 1,
                    timeout: wait,
                });
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(())
    }

    /// The key subscribed to.
    pub fn key(&self) -> &str {
        &self.key
    }

    /// Whether the channel's publisher has left (the run has ended).
    pub fn gone(&self) -> bool {
        self.seen.load(Ordering::Acquire) && self.gone.load(Ordering::Acquire)
    }

    /// Frames dropped because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// The next frame, waiting at most `timeout`.
    pub fn recv_timeout(&self, timeout: Duration) -> Option<Vec<u8>> {
        self.rx.recv_timeout(timeout).ok()
    }
}
