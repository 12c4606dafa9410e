//! The crate's one error type, [`Error`]: the variants of its backend-agnostic parts, and, behind
//! each backend's cargo feature, the variants that backend adds.

use std::path::PathBuf;
#[cfg(any(feature = "iceoryx2", feature = "zenoh"))]
use std::time::Duration;

use proto::Channel;

#[cfg(feature = "iceoryx2")]
use crate::iox2::SEND_TIMEOUT;

/// Everything that can go wrong in this crate. Messages name the run, node or service
/// involved and the reason.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A run id outside `[A-Za-z0-9_-]{1,max}`.
    #[error("bad run id {id:?}: expected 1 to {max} characters from [A-Za-z0-9_-]")]
    BadRunId { id: String, max: usize },
    /// The runtime directory is not safe to keep a run's files in
    /// ([`runtime_dir`](crate::scope::runtime_dir)).
    #[error("runtime directory {path:?}: {why}")]
    UnsafeDir { path: PathBuf, why: String },
    /// A node or service name that iceoryx2 rejects.
    #[cfg(feature = "iceoryx2")]
    #[error("bad {kind} name {name:?}: {reason}")]
    BadName {
        /// `"node"` or `"service"`.
        kind: &'static str,
        /// The name as given.
        name: String,
        /// Why iceoryx2 rejected it.
        reason: String,
    },
    /// An iceoryx2 call failed.
    #[cfg(feature = "iceoryx2")]
    #[error("{what} failed for {subject:?}: {reason}")]
    Iceoryx {
        /// The operation, e.g. `"open service"`, `"create publisher"`, `"receive"`.
        what: &'static str,
        /// The node or service concerned.
        subject: String,
        /// The iceoryx2 error.
        reason: String,
    },
    /// A frame longer than the `max_len` of the port.
    #[cfg(feature = "iceoryx2")]
    #[error("service {service:?}: frame of {len} bytes exceeds max_len {max_len}")]
    FrameTooLong {
        /// The service concerned.
        service: String,
        /// Length of the frame.
        len: usize,
        /// The port's limit.
        max_len: usize,
    },
    /// Not enough peers connected within the timeout.
    #[cfg(any(feature = "iceoryx2", feature = "zenoh"))]
    #[error("service {service:?}: only {have} of {want} {peers} connected within {timeout:?}")]
    PeersMissing {
        /// The service concerned.
        service: String,
        /// What was counted: `"subscribers"`, `"wake-up listeners"` or `"publishers"`.
        peers: &'static str,
        /// How many were connected at the deadline.
        have: usize,
        /// How many were wanted.
        want: usize,
        /// The timeout that expired.
        timeout: Duration,
    },
    /// A node sent on a channel it does not publish (see `proto::topology`).
    #[error("this node does not publish on channel {0}")]
    NotPublished(Channel),
    /// The service already has all the publishers it admits (a run's channel has one: a node
    /// started twice, or another process publishing into the run).
    #[cfg(feature = "iceoryx2")]
    #[error(
        "service {service:?} already has its {max} publisher(s): is this node already running in this run, or another process publishing into it?"
    )]
    PublisherTaken { service: String, max: usize },
    /// A fleet's medium failed the observer: its arbiter did not answer, or out of step.
    #[error("the medium: {0}")]
    Medium(String),
    /// The clock check of a real-time run: a node's clock beyond the run's budget at the start
    /// (`refused`), or the check got no answer in time.
    #[error("{reason}")]
    Clock { reason: String, refused: bool },
    /// A peer of the run ended while this node still ran: it said it failed (its
    /// [`proto::message::Bye`]), or its process ended without a word (killed, crashed).
    #[error("{peer} ended: {how}")]
    PeerEnded { peer: proto::NodeId, how: String },
    /// A stop signal arrived while waiting.
    #[error("stopped by a signal")]
    Stopped,
    /// The Zenoh backend failed.
    #[cfg(feature = "zenoh")]
    #[error(transparent)]
    Zenoh(#[from] crate::zenoh::ZenohError),
    /// A subscriber's queue stayed full for [`SEND_TIMEOUT`]: the frame was not delivered to
    /// it (other subscribers got it). The subscriber is probably hung or dead.
    #[cfg(feature = "iceoryx2")]
    #[error(
        "service {service:?}: a subscriber's queue stayed full for {SEND_TIMEOUT:?}, frame not delivered to it (peer hung or dead?)"
    )]
    SubscriberStalled {
        /// The service concerned.
        service: String,
    },
}
