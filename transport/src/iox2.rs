//! The iceoryx2 backend: [iceoryx2] 0.10 (`ipc::Service`, shared memory) ports for the etcnet
//! node processes and the launcher, and [`Iox2`], the [`crate::Transport`] over them.
//!
//! * Frames are opaque byte slices (`[u8]`); the codec lives elsewhere.
//! * Every [`Publisher`] is paired with an iceoryx2 *event* service so that a
//!   [`Subscriber`] can block ([`Wait::Blocking`]) instead of spinning ([`Wait::BusyPoll`]).
//! * Both sides count messages and bytes ([`Counters`]).
//! * A [`RunScope`] isolates one run (own file prefix and root directory) from every other
//!   run on the machine and removes what the run left behind.
//!
//! # Start-up protocol
//!
//! iceoryx2 does not queue anything for ports that do not exist yet: a sample only reaches
//! subscribers connected when it is sent, a wake-up only reaches listeners existing when it
//! is emitted. Hence, before its first frame, a publisher calls
//! [`Publisher::wait_for_subscribers`] with the number of subscribers it expects, and a
//! subscriber that must not miss its upstream calls [`Subscriber::wait_for_publisher`].
//! A frame lives in its publisher's memory: frames still queued when their publisher is
//! dropped are lost if the subscriber had not connected to that publisher yet (which any
//! `wait_for_publisher`, `try_recv` or `recv_timeout` after the publisher appeared does).
//!
//! # Queue depth and back-pressure
//!
//! Every subscriber buffers up to [`QUEUE_DEPTH`] frames per publisher. Services are
//! created *without* safe overflow, so a frame is never dropped silently: when a
//! subscriber's queue is full, [`Publisher::send`] retries until there is space, for at most
//! [`SEND_TIMEOUT`]; then it gives up on that subscriber (the frame still reaches all
//! other subscribers) and returns [`Error::SubscriberStalled`].
//!
//! # Threads and signals
//!
//! [`Publisher`] and [`Subscriber`] are not `Send` (`ipc::Service` ports are
//! single-threaded): a thread that needs ports opens its own [`Ports`]. Nodes are
//! created with [`SignalHandlingMode::Disabled`], so SIGINT/SIGTERM keep their default
//! effect (terminate the process) and a launcher can stop a node by signal.
//!
//! [iceoryx2]: https://docs.rs/iceoryx2/0.10

use std::hint::spin_loop;
use std::io;
use std::path::{Path, PathBuf};
use std::thread;
use std::time::{Duration, Instant};

use proto::report::Clock;
use proto::{Channel, NodeId};

use iceoryx2::config::Config;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, SendError};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};

/// Frames a subscriber can hold per publisher before the publisher blocks.
pub const QUEUE_DEPTH: usize = 64;
/// How long [`Publisher::send`] waits by default for space in a full subscriber queue before
/// it returns [`Error::SubscriberStalled`] ([`Ports::set_send_timeout`] changes it).
pub const SEND_TIMEOUT: Duration = Duration::from_secs(1);
/// [`Wait::BusyPoll`] spins this long per call, then yields the CPU between polls (on a
/// 2-core machine pure spinning could starve the very peer it waits for).
pub const BUSY_SPIN: Duration = Duration::from_micros(100);
/// Maximum number of subscribers per service.
pub const MAX_SUBSCRIBERS: usize = 4;
/// Maximum number of publishers per service.
pub const MAX_PUBLISHERS: usize = 2;
/// Directory under which every run gets its own iceoryx2 root path.
pub const ROOT_DIR: &str = "/tmp/etcnet-iox2";
/// Longest accepted run id. iceoryx2 puts each wake-up listener's Unix datagram socket at
/// `<root_path><prefix><port id, up to 39 digits>.event`, and a socket path must fit in
/// `sun_path` (108 bytes including the NUL). With the root path and prefix both holding the
/// run id, that leaves 18 characters for it.
pub const MAX_RUN_ID_LEN: usize = (107
    - ROOT_DIR.len()
    - "/".len()
    - "/".len()
    - PREFIX_HEAD.len()
    - "_".len()
    - 39
    - ".event".len())
    / 2;
const PREFIX_HEAD: &str = "etcnet_";
const SHM_DIR: &str = "/dev/shm";
const SERVICE_NAMESPACE: &str = "etcnet";
/// How often a connecting port looks at its service's peer counts again: iceoryx2 0.10 has no
/// notification for a port that connects, so start-up waits on a WaitSet interval.
const CONNECT_INTERVAL: Duration = Duration::from_millis(1);

/// Everything that can go wrong in this crate. Messages name the run, node or service
/// involved and the reason.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A run id outside `[A-Za-z0-9_-]{1,MAX_RUN_ID_LEN}`.
    #[error("bad run id {0:?}: expected 1 to {MAX_RUN_ID_LEN} characters from [A-Za-z0-9_-]")]
    BadRunId(String),
    /// A node or service name that iceoryx2 rejects.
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
    /// A peer node's queue on a channel stayed full for the send timeout: it is hung or dead.
    #[error("{peers} is not answering: its {channel} queue stayed full, no frame taken within {waited:.1?}")]
    PeerStalled {
        /// The channel's subscribers, e.g. `observer-node` or `plant-node or observer-node`.
        peers: String,
        channel: Channel,
        waited: Duration,
    },
    /// A stop signal arrived while waiting.
    #[error("stopped by a signal")]
    Stopped,
    /// The Zenoh backend failed.
    #[error(transparent)]
    Zenoh(#[from] crate::zenoh::ZenohError),
    /// A subscriber's queue stayed full for [`SEND_TIMEOUT`]: the frame was not delivered to
    /// it (other subscribers got it). The subscriber is probably hung or dead.
    #[error(
        "service {service:?}: a subscriber's queue stayed full for {SEND_TIMEOUT:?}, frame not delivered to it (peer hung or dead?)"
    )]
    SubscriberStalled {
        /// The service concerned.
        service: String,
    },
}

fn iox_err(what: &'static str, subject: &str, reason: impl std::fmt::Debug) -> Error {
    Error::Iceoryx {
        what,
        subject: subject.to_owned(),
        reason: format!("{reason:?}"),
    }
}

/// Limits iceoryx2's own console logging to warnings and errors, unless the environment
/// variable `IOX2_LOG_LEVEL` (e.g. `debug`) says otherwise. Call once at start-up.
pub fn quiet_iceoryx_logs() {
    set_log_level_from_env_or(LogLevel::Warn);
}

/// One run: the isolation domain shared by all processes of that run.
///
/// All iceoryx2 files of the run carry the prefix [`RunScope::prefix`] (in `/dev/shm`) or
/// live under [`RunScope::root_path`], so runs with different ids never see each other.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunScope {
    run_id: String,
}

impl RunScope {
    /// Scope for `run_id`, which must match `[A-Za-z0-9_-]{1,18}` ([`MAX_RUN_ID_LEN`]), else
    /// [`Error::BadRunId`].
    pub fn new(run_id: &str) -> Result<Self, Error> {
        let valid = (1..=MAX_RUN_ID_LEN).contains(&run_id.len())
            && run_id
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if !valid {
            return Err(Error::BadRunId(run_id.to_owned()));
        }
        Ok(Self {
            run_id: run_id.to_owned(),
        })
    }

    /// The run id.
    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// File-name prefix of all the run's iceoryx2 resources: `etcnet_<run_id>_`.
    pub fn prefix(&self) -> String {
        format!("{PREFIX_HEAD}{}_", self.run_id)
    }

    /// The run's iceoryx2 root directory: `/tmp/etcnet-iox2/<run_id>/`.
    pub fn root_path(&self) -> PathBuf {
        Path::new(ROOT_DIR).join(&self.run_id)
    }

    /// The iceoryx2 config of this run: iceoryx2 defaults (no config file is read), with
    /// `global.prefix` = [`RunScope::prefix`] and `global.root_path` = [`RunScope::root_path`].
    pub fn config(&self) -> Config {
        let mut config = Config::default();
        // Both values are valid by construction: the run id is short and [A-Za-z0-9_-]+.
        config.global.prefix = FileName::new(self.prefix().as_bytes())
            .expect("prefix from a validated run id is a valid file name");
        let root = format!("{}/", self.root_path().display());
        config.global.set_root_path(
            &iceoryx2::prelude::Path::new(root.as_bytes())
                .expect("root path from a validated run id is a valid path"),
        );
        config
    }

    /// Number of this run's iceoryx2 nodes whose processes are alive (a zombie counts as alive:
    /// reap children first).
    pub fn live_nodes(&self) -> usize {
        let mut alive = 0;
        let _ = Node::<ipc::Service>::list(&self.config(), |state| {
            if matches!(state, NodeState::Alive(_)) {
                alive += 1;
            }
            CallbackProgression::Continue
        });
        alive
    }

    /// Everything the run has left on disk: `/dev/shm/<prefix>*` and the root path with
    /// all its contents (parents before children).
    pub fn leftovers(&self) -> Vec<PathBuf> {
        let prefix = self.prefix();
        let mut found: Vec<PathBuf> = std::fs::read_dir(SHM_DIR)
            .into_iter()
            .flatten()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
            .map(|e| e.path())
            .collect();
        found.sort();
        collect_tree(&self.root_path(), &mut found);
        found
    }

    /// Removes everything listed by [`RunScope::leftovers`] and returns how many entries
    /// that were. Idempotent (a second call returns `Ok(0)`). Call it only when every
    /// process of the run has exited (and been reaped): files still in use would vanish
    /// under their users.
    pub fn cleanup(&self) -> io::Result<usize> {
        let found = self.leftovers();
        let root = self.root_path();
        for path in found.iter().filter(|p| !p.starts_with(&root)) {
            ignore_not_found(std::fs::remove_file(path))?;
        }
        ignore_not_found(std::fs::remove_dir_all(&root))?;
        tracing::debug!(run_id = %self.run_id, removed = found.len(), "iceoryx2 leftovers removed");
        Ok(found.len())
    }
}

fn collect_tree(path: &Path, out: &mut Vec<PathBuf>) {
    if std::fs::symlink_metadata(path).is_err() {
        return;
    }
    out.push(path.to_owned());
    if path.is_dir() && !path.is_symlink() {
        let mut children: Vec<PathBuf> = std::fs::read_dir(path)
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.path())
            .collect();
        children.sort();
        for child in children {
            collect_tree(&child, out);
        }
    }
}

fn ignore_not_found(result: io::Result<()>) -> io::Result<()> {
    match result {
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
        other => other,
    }
}

/// How a [`Subscriber`] waits in [`Subscriber::recv_timeout`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wait {
    /// Sleep on the paired wake-up listener (costs a kernel wake-up, frees the core).
    Blocking,
    /// Poll the queue: spin for [`BUSY_SPIN`], then poll with `yield_now` in between
    /// (lowest latency, burns a core).
    BusyPoll,
}

/// Messages and bytes moved through one port.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// Number of frames.
    pub messages: u64,
    /// Sum of the frame lengths.
    pub bytes: u64,
}

impl Counters {
    fn count(&mut self, len: usize) {
        self.messages += 1;
        self.bytes += len as u64;
    }
}

/// One process's (or thread's) iceoryx2 node within a [`RunScope`], and the ports it opens.
#[derive(Debug)]
pub struct Ports {
    node: Node<ipc::Service>,
    send_timeout: Duration,
}

#[derive(Debug)]
struct Services {
    name: String,
    data: publish_subscribe::PortFactory<ipc::Service, [u8], ()>,
    wake: event::PortFactory<ipc::Service>,
}

impl Ports {
    /// Creates the iceoryx2 node `node_name` in `scope`.
    pub fn open(scope: &RunScope, node_name: &str) -> Result<Self, Error> {
        let name = NodeName::new(node_name).map_err(|e| Error::BadName {
            kind: "node",
            name: node_name.to_owned(),
            reason: format!("{e:?}"),
        })?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&scope.config())
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| iox_err("create node", node_name, e))?;
        Ok(Self { node, send_timeout: SEND_TIMEOUT })
    }

    /// Opens (or creates) service `etcnet/<name>` and its wake-up event service
    /// `etcnet/<name>/wake`, with the same settings from every side.
    fn services(&self, name: &str) -> Result<Services, Error> {
        let full = format!("{SERVICE_NAMESPACE}/{name}");
        let service_name = |n: &str| {
            ServiceName::new(n).map_err(|e| Error::BadName {
                kind: "service",
                name: n.to_owned(),
                reason: format!("{e:?}"),
            })
        };
        let data = self
            .node
            .service_builder(&service_name(&full)?)
            .publish_subscribe::<[u8]>()
            .enable_safe_overflow(false)
            .subscriber_max_buffer_size(QUEUE_DEPTH)
            .history_size(0)
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_publishers(MAX_PUBLISHERS)
            .open_or_create()
            .map_err(|e| iox_err("open service", &full, e))?;
        let wake_name = format!("{full}/wake");
        let wake = self
            .node
            .service_builder(&service_name(&wake_name)?)
            .event()
            .open_or_create()
            .map_err(|e| iox_err("open service", &wake_name, e))?;
        Ok(Services {
            name: full,
            data,
            wake,
        })
    }

    /// Publisher on service `name` for frames of up to `max_len` bytes. Each
    /// [`Publisher::send`] also notifies the paired wake-up service.
    /// How long the publishers created from now on wait for space in a full subscriber queue.
    pub fn set_send_timeout(&mut self, timeout: Duration) {
        self.send_timeout = timeout;
    }

    pub fn publisher(&self, name: &str, max_len: usize) -> Result<Publisher, Error> {
        let send_timeout = self.send_timeout;
        let services = self.services(name)?;
        let port = services
            .data
            .publisher_builder()
            .initial_max_slice_len(max_len.max(1))
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(move |info: &iceoryx2::port::BackpressureInfo| {
                if info.elapsed_time < send_timeout {
                    BackpressureAction::Retry
                } else {
                    BackpressureAction::DiscardDataAndFail
                }
            })
            .create()
            .map_err(|e| iox_err("create publisher", &services.name, e))?;
        let notifier = services
            .wake
            .notifier_builder()
            .create()
            .map_err(|e| iox_err("create notifier", &services.name, e))?;
        Ok(Publisher {
            port,
            notifier,
            services,
            max_len,
            counters: Counters::default(),
        })
    }

    /// Subscriber on service `name`, accepting frames of up to `max_len` bytes, waiting the
    /// `wait` way. It always registers a wake-up listener (also for [`Wait::BusyPoll`]), which
    /// [`Publisher::wait_for_subscribers`] counts.
    pub fn subscriber(&self, name: &str, max_len: usize, wait: Wait) -> Result<Subscriber, Error> {
        let services = self.services(name)?;
        // The port first, its listener second: a publisher that has seen the listener (see
        // `wait_for_subscribers`) knows the port is fully set up, not half-registered.
        let port = services
            .data
            .subscriber_builder()
            .buffer_size(QUEUE_DEPTH)
            .create()
            .map_err(|e| iox_err("create subscriber", &services.name, e))?;
        let listener = services
            .wake
            .listener_builder()
            .create()
            .map_err(|e| iox_err("create listener", &services.name, e))?;
        Ok(Subscriber {
            port,
            listener,
            services,
            max_len,
            wait,
            counters: Counters::default(),
        })
    }

    /// Removes the stale resources of dead nodes of this run (processes that crashed or were
    /// killed and have been reaped; zombies still count as alive). Returns how many dead
    /// nodes were cleaned up.
    pub fn dead_peers_cleanup(&self) -> usize {
        let state = self.node.try_cleanup_dead_nodes();
        if state.failed_cleanups > 0 {
            tracing::warn!(
                node = %self.node.name(),
                failed = state.failed_cleanups,
                "could not clean up some dead iceoryx2 nodes"
            );
        }
        state.cleanups as usize
    }
}

/// Waits on a WaitSet interval until `ready` holds, `stop` says so ([`Error::Stopped`]) or
/// `timeout` expires (`Err(None)`).
fn wait_until(
    timeout: Duration,
    stop: &dyn Fn() -> bool,
    mut ready: impl FnMut() -> bool,
) -> Result<(), Option<Error>> {
    let deadline = Instant::now() + timeout;
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| Some(iox_err("create waitset", "connect", e)))?;
    let _interval = waitset
        .attach_interval(CONNECT_INTERVAL)
        .map_err(|e| Some(iox_err("attach interval", "connect", e)))?;
    loop {
        if ready() {
            return Ok(());
        }
        if stop() {
            return Err(Some(Error::Stopped));
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(None);
        }
        waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, left)
            .map_err(|e| Some(iox_err("wait", "connect", e)))?;
    }
}

fn never() -> bool {
    false
}

/// Sending end of a service; see [`Transport::publisher`].
#[derive(Debug)]
pub struct Publisher {
    port: iceoryx2::port::publisher::Publisher<ipc::Service, [u8], ()>,
    notifier: Notifier<ipc::Service>,
    services: Services,
    max_len: usize,
    counters: Counters,
}

impl Publisher {
    /// Sends `frame` to every subscriber connected now (none is fine) and wakes them.
    /// Counts it on success and returns how many subscribers it reached.
    ///
    /// Errors: [`Error::FrameTooLong`] if `frame` is longer than `max_len` (nothing sent);
    /// [`Error::SubscriberStalled`] if a subscriber's queue stayed full for [`SEND_TIMEOUT`].
    pub fn send(&mut self, frame: &[u8]) -> Result<usize, Error> {
        let service = &self.services.name;
        if frame.len() > self.max_len {
            return Err(Error::FrameTooLong {
                service: service.clone(),
                len: frame.len(),
                max_len: self.max_len,
            });
        }
        let sample = self
            .port
            .loan_slice_uninit(frame.len())
            .map_err(|e| iox_err("loan sample", service, e))?
            .write_from_slice(frame);
        let sent = sample.send();
        // Wake the subscribers even if one of them stalled: the others got the frame.
        let woken = self.notifier.notify();
        let delivered = match sent {
            Err(SendError::UnableToDeliver) => {
                return Err(Error::SubscriberStalled {
                    service: service.clone(),
                });
            }
            Err(e) => return Err(iox_err("send", service, e)),
            Ok(n) => n,
        };
        woken.map_err(|e| iox_err("notify", service, e))?;
        self.counters.count(frame.len());
        Ok(delivered)
    }

    /// Frames and bytes sent successfully so far.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// Number of subscribers currently connected to this service.
    pub fn subscribers(&self) -> usize {
        self.services.data.dynamic_config().number_of_subscribers()
    }

    /// Blocks until at least `subscribers` subscribers and as many wake-up listeners are
    /// connected to this service, then connects to them. Else, after `timeout`,
    /// [`Error::PeersMissing`].
    pub fn wait_for_subscribers(
        &mut self,
        subscribers: usize,
        timeout: Duration,
    ) -> Result<(), Error> {
        self.connect(subscribers, timeout, &never)
    }

    /// Whether `subscribers` subscribers and as many wake-up listeners are there; else what is
    /// missing and how many of it there are.
    fn missing(&self, subscribers: usize) -> Option<(&'static str, usize)> {
        let have = self.services.data.dynamic_config().number_of_subscribers();
        if have < subscribers {
            return Some(("subscribers", have));
        }
        let have = self.services.wake.dynamic_config().number_of_listeners();
        (have < subscribers).then_some(("wake-up listeners", have))
    }

    fn connect(&mut self, subscribers: usize, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<(), Error> {
        wait_until(timeout, stop, || self.missing(subscribers).is_none()).map_err(|e| {
            e.unwrap_or_else(|| {
                let (peers, have) = self.missing(subscribers).unwrap_or(("subscribers", subscribers));
                Error::PeersMissing { service: self.services.name.clone(), peers, have, want: subscribers, timeout }
            })
        })?;
        self.port
            .update_connections()
            .map_err(|e| iox_err("connect to subscribers", &self.services.name, e))?;
        self.notifier
            .update_connections()
            .map_err(|e| iox_err("connect to listeners", &self.services.name, e))
    }
}

/// Receiving end of a service; see [`Transport::subscriber`].
#[derive(Debug)]
pub struct Subscriber {
    port: iceoryx2::port::subscriber::Subscriber<ipc::Service, [u8], ()>,
    listener: Listener<ipc::Service>,
    services: Services,
    max_len: usize,
    wait: Wait,
    counters: Counters,
}

impl Subscriber {
    /// The next queued frame, if any, counted as received. A frame longer than `max_len`
    /// is consumed and reported as [`Error::FrameTooLong`].
    pub fn try_recv(&mut self) -> Result<Option<Vec<u8>>, Error> {
        let service = &self.services.name;
        let Some(sample) = self
            .port
            .receive()
            .map_err(|e| iox_err("receive", service, e))?
        else {
            return Ok(None);
        };
        let frame = sample.payload();
        if frame.len() > self.max_len {
            return Err(Error::FrameTooLong {
                service: service.clone(),
                len: frame.len(),
                max_len: self.max_len,
            });
        }
        self.counters.count(frame.len());
        Ok(Some(frame.to_vec()))
    }

    /// The next frame, waiting up to `timeout` for it ([`Wait::Blocking`]: on the wake-up
    /// listener; [`Wait::BusyPoll`]: polling [`Subscriber::try_recv`], see [`BUSY_SPIN`]).
    /// `Ok(None)` once `timeout` has passed without a frame.
    pub fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<Vec<u8>>, Error> {
        let start = Instant::now();
        let deadline = start + timeout;
        loop {
            if let Some(frame) = self.try_recv()? {
                return Ok(Some(frame));
            }
            let now = Instant::now();
            let remaining = deadline.saturating_duration_since(now);
            if remaining.is_zero() {
                return Ok(None);
            }
            match self.wait {
                // A wake-up that raced with the `try_recv` above is kept by the listener, so
                // this returns at once and the loop receives the frame.
                Wait::Blocking => match self.listener.timed_wait(|_| {}, remaining) {
                    Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                    Err(e) => return Err(iox_err("wait for wake-up", &self.services.name, e)),
                },
                Wait::BusyPoll if now - start < BUSY_SPIN => spin_loop(),
                Wait::BusyPoll => thread::yield_now(),
            }
        }
    }

    /// Frames and bytes received so far.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// Number of publishers currently connected to this service.
    pub fn publishers(&self) -> usize {
        self.services.data.dynamic_config().number_of_publishers()
    }

    /// Blocks until at least one publisher and its wake-up notifier are connected to this
    /// service, then connects to it. Else, after `timeout`, [`Error::PeersMissing`].
    pub fn wait_for_publisher(&mut self, timeout: Duration) -> Result<(), Error> {
        self.connect(timeout, &never)
    }

    /// Whether a publisher and its wake-up notifier are there; else which is missing.
    fn missing(&self) -> Option<&'static str> {
        if self.publishers() == 0 {
            return Some("publishers");
        }
        // A publisher creates its notifier after its port: once the notifier is there, the
        // port is fully set up and connecting to it cannot catch it half-registered.
        (self.services.wake.dynamic_config().number_of_notifiers() == 0).then_some("wake-up notifiers")
    }

    fn connect(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<(), Error> {
        wait_until(timeout, stop, || self.missing().is_none()).map_err(|e| {
            e.unwrap_or_else(|| Error::PeersMissing {
                service: self.services.name.clone(),
                peers: self.missing().unwrap_or("publishers"),
                have: 0,
                want: 1,
                timeout,
            })
        })?;
        self.port
            .update_connections()
            .map_err(|e| iox_err("connect to publishers", &self.services.name, e))
    }
}

impl Subscriber {
    /// The next queued frame copied into `buf`, counted as received; false if none is queued.
    fn recv_into(&mut self, buf: &mut Vec<u8>) -> Result<bool, Error> {
        let Some(sample) = self.port.receive().map_err(|e| iox_err("receive", &self.services.name, e))? else {
            return Ok(false);
        };
        buf.clear();
        buf.extend_from_slice(sample.payload());
        self.counters.count(buf.len());
        Ok(true)
    }

    fn has_frames(&self) -> Result<bool, Error> {
        self.port.has_samples().map_err(|e| iox_err("look at the queue", &self.services.name, e))
    }
}

/// A node's [`crate::Transport`] over iceoryx2: one publisher per channel the node publishes,
/// one subscriber per channel it subscribes to (the topology of [`proto::topology`]), waiting
/// on a WaitSet with every subscriber's wake-up listener attached.
#[derive(Debug)]
pub struct Iox2 {
    publishers: Vec<(Channel, Publisher)>,
    subscribers: Vec<(Channel, Subscriber)>,
    wait: Wait,
    /// Where the next [`crate::Transport::try_recv`] starts looking (round robin).
    next: usize,
    /// Last, so that it is dropped last: once the node is gone, peers may take the run as
    /// ended and remove its files, which the ports above must not find gone.
    ports: Ports,
}

impl Iox2 {
    /// `node`'s ports in `scope` under `clock`; a subscriber whose queue stays full for
    /// `peer_timeout` is taken as lost ([`Error::PeerStalled`]).
    pub fn open(scope: &RunScope, node: NodeId, clock: Clock, wait: Wait, peer_timeout: Duration) -> Result<Self, Error> {
        let mut ports = Ports::open(scope, node.process())?;
        ports.set_send_timeout(peer_timeout);
        let publishers = node
            .publishes(clock)
            .map(|c| Ok((c, ports.publisher(c.service(), proto::codec::MAX_FRAME)?)))
            .collect::<Result<_, Error>>()?;
        let subscribers = node
            .subscribes(clock)
            .map(|c| Ok((c, ports.subscriber(c.service(), proto::codec::MAX_FRAME, wait)?)))
            .collect::<Result<_, Error>>()?;
        Ok(Self { publishers, subscribers, wait, next: 0, ports })
    }

    /// Blocks on the WaitSet until a listener is notified, `timeout` passes, or a signal.
    fn block(&self, timeout: Duration) -> Result<(), Error> {
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| iox_err("create waitset", self.ports.node.name().as_str(), e))?;
        let _guards = self
            .subscribers
            .iter()
            .map(|(c, s)| waitset.attach_notification(&s.listener).map_err(|e| iox_err("attach", c.service(), e)))
            .collect::<Result<Vec<_>, Error>>()?;
        waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Stop, timeout)
            .map(drop)
            .map_err(|e| iox_err("wait", self.ports.node.name().as_str(), e))
    }
}

impl crate::Transport for Iox2 {
    fn connect(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<(), Error> {
        let until = Instant::now() + timeout;
        for (c, p) in &mut self.publishers {
            p.connect(c.subscribers().len(), until.saturating_duration_since(Instant::now()), stop)?;
        }
        for (_, s) in &mut self.subscribers {
            s.connect(until.saturating_duration_since(Instant::now()), stop)?;
        }
        Ok(())
    }

    fn send(&mut self, channel: Channel, frame: &[u8]) -> Result<(), Error> {
        let Some((_, p)) = self.publishers.iter_mut().find(|(c, _)| *c == channel) else {
            return Err(Error::NotPublished(channel));
        };
        let reached = p.send(frame).map_err(|e| match e {
            Error::SubscriberStalled { .. } => Error::PeerStalled {
                peers: channel.subscribers().iter().map(|n| n.process()).collect::<Vec<_>>().join(" or "),
                channel,
                waited: self.ports.send_timeout,
            },
            e => e,
        })?;
        let want = channel.subscribers().len();
        if reached < want {
            tracing::warn!(%channel, "a frame reached {reached} of {want} subscribers");
        }
        Ok(())
    }

    fn try_recv(&mut self, buf: &mut Vec<u8>) -> Result<Option<Channel>, Error> {
        let n = self.subscribers.len();
        for i in 0..n {
            let at = (self.next + i) % n;
            let (channel, s) = &mut self.subscribers[at];
            if s.recv_into(buf)? {
                self.next = (at + 1) % n;
                return Ok(Some(*channel));
            }
        }
        Ok(None)
    }

    fn wait(&mut self, timeout: Duration) -> Result<(), Error> {
        // Consume the wake-ups first, then look at the queues: a frame that lands after the
        // look brings a fresh wake-up, so the wait below cannot sleep through it.
        for (_, s) in &self.subscribers {
            s.listener.try_wait(|_| {}).map_err(|e| iox_err("wait for wake-up", &s.services.name, e))?;
        }
        for (_, s) in &self.subscribers {
            if s.has_frames()? {
                return Ok(());
            }
        }
        match self.wait {
            Wait::Blocking => self.block(timeout),
            Wait::BusyPoll => {
                let start = Instant::now();
                while start.elapsed() < timeout {
                    for (_, s) in &self.subscribers {
                        if s.has_frames()? {
                            return Ok(());
                        }
                    }
                    if start.elapsed() < BUSY_SPIN {
                        spin_loop();
                    } else {
                        thread::yield_now();
                    }
                }
                Ok(())
            }
        }
    }

    fn close_inputs(&mut self) {
        self.subscribers.clear();
    }

    fn linger(&mut self, timeout: Duration) {
        let until = Instant::now() + timeout;
        let _ = wait_until(timeout, &never, || {
            Instant::now() >= until || self.publishers.iter().all(|(_, p)| p.subscribers() == 0)
        });
    }
}
