//! How etcnet nodes move frames: one [`Transport`] trait (publish and subscribe by channel, send
//! bytes, receive, wait with a deadline), its backends side by side ([`memory`] for the
//! in-process simulator, `iox2` for processes on one host, `zenoh` for processes on any
//! hosts), [`link`], the link model that decorates any of them (loss and delay), [`medium`], the
//! medium a fleet's loops share, and
//! [`endpoint`], the one shell loop that joins any node's [`proto::Machine`] to any transport:
//! encoding, decoding, counting, waiting; [`tap`] records what a node's shell does.
//!
//! # Features
//!
//! Each process backend is behind a cargo feature of its own, and none is on by default:
//!
//! * `iceoryx2` enables `iox2`, the iceoryx2 backend (shared memory, one host), its medium
//!   lines, and `quiet_iceoryx_logs`;
//! * `zenoh` enables `zenoh`, the Zenoh backend (TCP or TLS, any hosts), and its medium session.
//!
//! Without either, the crate is what an in-process run needs: [`Transport`], [`memory`],
//! [`link`], [`medium`], [`tap`], [`endpoint`], [`Error`] (whose backend variants come with
//! their features), [`RunScope`] and [`Wait`].

/// Writes, inside a decorator's `impl Transport`, the methods it passes unchanged to its field
/// `$inner` (the transport it decorates): `forward!(inner: wait, close_inputs, linger);`.
macro_rules! forward {
    ($inner:ident: $($method:ident),+ $(,)?) => { $( $crate::forward!(@ $inner $method); )+ };
    (@ $inner:ident connect) => {
        fn connect(&mut self, timeout: std::time::Duration, stop: &dyn Fn() -> bool) -> Result<(), $crate::Error> {
            self.$inner.connect(timeout, stop)
        }
    };
    (@ $inner:ident send) => {
        fn send(&mut self, channel: proto::Channel, frame: &[u8]) -> Result<(), $crate::Error> {
            self.$inner.send(channel, frame)
        }
    };
    (@ $inner:ident try_recv) => {
        fn try_recv(&mut self, buf: &mut Vec<u8>) -> Result<Option<proto::Channel>, $crate::Error> {
            self.$inner.try_recv(buf)
        }
    };
    (@ $inner:ident wait) => {
        fn wait(&mut self, timeout: std::time::Duration) -> Result<(), $crate::Error> {
            self.$inner.wait(timeout)
        }
    };
    (@ $inner:ident close_inputs) => {
        fn close_inputs(&mut self) {
            self.$inner.close_inputs()
        }
    };
    (@ $inner:ident linger) => {
        fn linger(&mut self, timeout: std::time::Duration) {
            self.$inner.linger(timeout)
        }
    };
    (@ $inner:ident bye) => {
        fn bye(&mut self, frame: &[u8]) {
            self.$inner.bye(frame)
        }
    };
    (@ $inner:ident said_bye) => {
        fn said_bye(&self, peer: proto::NodeId) -> bool {
            self.$inner.said_bye(peer)
        }
    };
    (@ $inner:ident count_into) => {
        fn count_into(&self, report: &mut proto::report::NodeReport) {
            self.$inner.count_into(report)
        }
    };
}
pub(crate) use forward;

pub mod endpoint;
mod error;
#[cfg(feature = "iceoryx2")]
pub mod iox2;
pub mod link;
pub mod medium;
pub mod memory;
pub mod process;
pub mod scope;
pub mod tap;
pub mod wait;
#[cfg(feature = "zenoh")]
pub mod zenoh;

use std::time::Duration;

use proto::{Channel, NodeId};

pub use error::Error;
#[cfg(feature = "iceoryx2")]
pub use iox2::quiet_iceoryx_logs;
pub use scope::RunScope;
pub use wait::Wait;

/// Whether a log event is kept: the logging of the nodes and of `etcnet` filters with it, to leave
/// out what a backend knows to be noise (Zenoh's errors about frames still arriving while this
/// process closes its session).
pub fn kept_in_logs(meta: &tracing::Metadata<'_>) -> bool {
    #[cfg(feature = "zenoh")]
    if zenoh::closing_noise(meta) {
        return false;
    }
    let _ = meta;
    true
}

/// One node's attachment to its run's channels. A backend is opened for one node, and its
/// channels are that node's in the topology (`proto::topology`): it publishes and subscribes
/// to exactly those.
pub trait Transport {
    /// Waits until the peers of every channel of this node are connected (subscribers of what
    /// it publishes, the publisher of what it subscribes to), at most `timeout`; gives up with
    /// [`Error::Stopped`] once `stop` says so.
    fn connect(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<(), Error>;
    /// Sends `frame` on `channel` to every subscriber.
    fn send(&mut self, channel: Channel, frame: &[u8]) -> Result<(), Error>;
    /// The next frame of any subscribed channel, copied into `buf`, if one is queued.
    fn try_recv(&mut self, buf: &mut Vec<u8>) -> Result<Option<Channel>, Error>;
    /// The next frame as [`Transport::try_recv`] takes it, handed to `take` with its channel; a
    /// backend that holds its frames in memory hands it where it lies, without the copy into
    /// `buf` (`take` must not call the transport).
    #[inline(always)]
    fn recv_with<R>(
        &mut self,
        buf: &mut Vec<u8>,
        take: impl FnOnce(Channel, &[u8]) -> R,
    ) -> Result<Option<R>, Error>
    where
        Self: Sized,
    {
        Ok(self.try_recv(buf)?.map(|channel| take(channel, buf)))
    }
    /// Blocks until a frame may be queued, `timeout` passes, or a signal arrives.
    fn wait(&mut self, timeout: Duration) -> Result<(), Error>;
    /// Leaves the subscribed channels, so that peers waiting in [`Transport::linger`] can end.
    fn close_inputs(&mut self);
    /// Waits, at most `timeout`, until the subscribers of what this node sent have left, so
    /// that frames not yet taken are not lost with the sender.
    fn linger(&mut self, timeout: Duration);
    /// Sends the node's last frame, its [`proto::message::Bye`], to every peer, past any link
    /// model or medium (it is the shells' word, no frame of the loop), as well as it can: a
    /// node that is ending has no one to tell of a failure. Where a backend takes one from a
    /// peer, [`Transport::try_recv`] gives [`Error::PeerEnded`] for a failed one, and a peer
    /// whose process ends without one (killed) ends this node too.
    fn bye(&mut self, frame: &[u8]);
    /// Whether `peer` has ended normally (its bye said so): real time, before this node has
    /// what it waits for from it, means the peer skipped its last steps (woken too late).
    fn said_bye(&self, peer: NodeId) -> bool;
    /// Adds what a decorator counted itself (the link model's dropped and delayed frames) to the
    /// node's report. Nothing for a backend: the shell counts what it sends and receives.
    fn count_into(&self, _report: &mut proto::report::NodeReport) {}
}

/// What a backend makes of a [`proto::message::Bye`] it took from `from` (the publisher of the
/// channel or key it came on): `Ok(true)` for one that ended normally (its peers go on to their
/// own end), [`Error::PeerEnded`] naming a failed one and its reason; a frame that does not
/// decode, or names another node, is no one's word (`Ok(false)`, with a warning).
pub fn peer_bye(frame: &[u8], from: NodeId) -> Result<bool, Error> {
    let bye: proto::message::Bye = match proto::codec::decode(frame, 0) {
        Ok(bye) => bye,
        Err(e) => {
            tracing::warn!("a last frame from {from} that does not decode, ignored: {e}");
            return Ok(false);
        }
    };
    if bye.node != from {
        tracing::warn!("a last frame of {} on a channel of {from}, ignored", bye.node);
        return Ok(false);
    }
    match bye.failed {
        None => Ok(true),
        Some(how) => Err(Error::PeerEnded { peer: from, how: format!("it failed: {how}") }),
    }
}

/// A boxed transport is a transport: a node process picks its backend at run time.
impl<T: Transport + ?Sized> Transport for Box<T> {
    fn connect(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<(), Error> {
        (**self).connect(timeout, stop)
    }
    fn send(&mut self, channel: Channel, frame: &[u8]) -> Result<(), Error> {
        (**self).send(channel, frame)
    }
    fn try_recv(&mut self, buf: &mut Vec<u8>) -> Result<Option<Channel>, Error> {
        (**self).try_recv(buf)
    }
    fn wait(&mut self, timeout: Duration) -> Result<(), Error> {
        (**self).wait(timeout)
    }
    fn close_inputs(&mut self) {
        (**self).close_inputs()
    }
    fn linger(&mut self, timeout: Duration) {
        (**self).linger(timeout)
    }
    fn bye(&mut self, frame: &[u8]) {
        (**self).bye(frame)
    }
    fn said_bye(&self, peer: NodeId) -> bool {
        (**self).said_bye(peer)
    }
    fn count_into(&self, report: &mut proto::report::NodeReport) {
        (**self).count_into(report)
    }
}
