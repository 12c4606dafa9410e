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
//! # Monitors
//!
//! A [`Monitor`] attaches to a live run read-only: a subscriber port named [`MONITOR_PORT`],
//! no wake-up listener. Publishers count only the other subscribers (the topology's) when they
//! wait for their peers or linger, and drop a frame for a monitor whose queue is full at once
//! instead of waiting: a monitor that falls behind loses frames, the run never waits for it. A
//! monitor's queue holds up to [`MONITOR_DEPTH`] frames per publisher.
//!
//! [iceoryx2]: https://docs.rs/iceoryx2/0.10

use std::hint::spin_loop;
use std::io;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

use proto::Clock;
use proto::{Channel, NodeId};

use iceoryx2::config::Config;
use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::node::NodeView;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, SendError};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};

pub use crate::Error;
use crate::scope::effective_uid;
pub use crate::scope::{RUNTIME_DIR_VAR, RunScope, max_run_id_len, private_dir, runtime_dir};
pub use crate::wait::{BUSY_SPIN, SPIN_MAX, SPIN_MIN, Wait};

mod line;
mod monitor;
pub use line::{GoSend, GoWait, Line, Switchboard};
pub use monitor::{Monitor, POLL};

/// Frames a subscriber can hold per publisher before the publisher blocks.
pub const QUEUE_DEPTH: usize = 64;
/// Frames a [`Monitor`] can hold per publisher before it loses the oldest: deeper than a peer's
/// queue, so that a watcher busy for a moment (`etcnet run --live`) still sees every frame of a
/// lock-step run. A service's subscribers may each have up to this many, and its publisher's
/// shared memory holds that many frames per subscriber: 256 x 4 KiB x 4 = 4 MiB.
pub const MONITOR_DEPTH: usize = 256;
/// How long [`Publisher::send`] waits by default for space in a full subscriber queue before
/// it returns [`Error::SubscriberStalled`] ([`Ports::set_send_timeout`] changes it).
pub const SEND_TIMEOUT: Duration = Duration::from_secs(1);
/// Maximum number of subscribers per service.
pub const MAX_SUBSCRIBERS: usize = 4;
/// The port name of a [`Monitor`]'s subscriber, by which publishers tell it from their peers.
pub const MONITOR_PORT: &str = "etcnet-monitor";
/// Maximum number of publishers per service.
pub const MAX_PUBLISHERS: usize = 2;

const SHM_DIR: &str = "/dev/shm";
const SERVICE_NAMESPACE: &str = "etcnet";
/// How often a connecting port looks at its service's peer counts again: iceoryx2 0.10 has no
/// notification for a port that connects, so start-up waits on a WaitSet interval.
const CONNECT_INTERVAL: Duration = Duration::from_millis(1);
/// How often a node's [`Iox2`] looks whether a peer's process has died (iceoryx2 0.10 tells of
/// a dead node only when asked: its node list): a wait lasts at most this long before it looks.
pub const LIVENESS_EVERY: Duration = Duration::from_millis(50);

fn service_name(name: &str) -> Result<ServiceName, Error> {
    ServiceName::new(name).map_err(|e| Error::BadName {
        kind: "service",
        name: name.to_owned(),
        reason: format!("{e:?}"),
    })
}

fn iox_err(what: &'static str, subject: &str, reason: impl std::fmt::Debug) -> Error {
    Error::Iceoryx { what, subject: subject.to_owned(), reason: format!("{reason:?}") }
}

/// Limits iceoryx2's own console logging to errors, unless the environment variable
/// `IOX2_LOG_LEVEL` (e.g. `warn`, `debug`) says otherwise. Call once at start-up. Its warnings
/// are about what etcnet says itself, in its own words, or about nothing a user can act on: the
/// cleanup of a dead node whose details are gone falls back to iceoryx2's global config ("No
/// config file was loaded", iceoryx2 0.10), and two peers cleaning up the same dead node find
/// its files "already removed".
pub fn quiet_iceoryx_logs() {
    set_log_level_from_env_or(LogLevel::Error);
}

/// What a [`RunScope`] means to iceoryx2: the run's config, its live nodes, and its files.
impl RunScope {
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

    /// Makes the run's global management segment (`/dev/shm/<prefix>..._node.<version>.global_mgmt`,
    /// iceoryx2's node counter) owner-only. iceoryx2 0.10 creates it `0666` whatever the
    /// configuration (`GlobalManagementSegment::open_or_create` sets `enable_global_access(true)`),
    /// so that any local user could overwrite it for as long as the run lasts; this narrows that
    /// to the moment between its creation and this call (see docs/SECURITY.md). Only files this
    /// user owns are touched.
    pub fn restrict_global_mgmt(&self) {
        use std::os::unix::fs::{MetadataExt, PermissionsExt};
        let prefix = self.prefix();
        let uid = effective_uid();
        for entry in std::fs::read_dir(SHM_DIR).into_iter().flatten().flatten() {
            let name = entry.file_name();
            let name = name.to_string_lossy();
            if !name.starts_with(&prefix) || !name.ends_with(".global_mgmt") {
                continue;
            }
            let path = entry.path();
            match std::fs::symlink_metadata(&path) {
                Ok(m) if m.is_file() && m.uid() == uid && m.mode() & 0o077 != 0 => {
                    if let Err(e) = std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)) {
                        tracing::warn!("cannot make {} owner-only: {e}", path.display());
                    }
                }
                _ => {}
            }
        }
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
        tracing::debug!(run_id = %self.run_id(), removed = found.len(), "iceoryx2 leftovers removed");
        Ok(found.len())
    }
}

fn collect_tree(path: &Path, out: &mut Vec<PathBuf>) {
    if std::fs::symlink_metadata(path).is_err() {
        return;
    }
    out.push(path.to_owned());
    if path.is_dir() && !path.is_symlink() {
        let mut children: Vec<PathBuf> =
            std::fs::read_dir(path).into_iter().flatten().flatten().map(|e| e.path()).collect();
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

/// A yield that takes longer than this gave the core to a process that is not a node of the
/// run (a node runs a step in microseconds, then waits): the cores are contended.
const YIELD_LONG: Duration = Duration::from_micros(300);
/// After a yield longer than [`YIELD_LONG`], [`Wait::Adaptive`] sleeps at once for this many
/// waits: on contended cores a yield hands the core away for a whole time slice, while a sleeper
/// woken by its frame is run first.
const CONTENDED_WAITS: u32 = 128;

/// The spin budget of [`Wait::Adaptive`].
#[derive(Debug, Clone, Copy)]
struct Spin {
    budget: Duration,
    /// Waits left that sleep at once (the cores were found contended).
    contended: u32,
}

impl Default for Spin {
    fn default() -> Self {
        Self { budget: SPIN_MAX / 2, contended: 0 }
    }
}

impl Spin {
    /// Spins until `ready` says so (true) or the budget, at most `limit`, is spent (false), with
    /// a yield between looks: three nodes share two cores, and the one whose turn it is may be
    /// waiting for this core (a CPU relax instead, for the first 2 us, made a lock-step step 1.7x
    /// slower: `etcnet bench`, BENCHMARKS.md).
    /// A yield longer than [`YIELD_LONG`] ends the spin, and the next [`CONTENDED_WAITS`] waits
    /// do not spin.
    fn spin(&mut self, limit: Duration, ready: impl FnMut() -> Result<bool, Error>) -> Result<bool, Error> {
        self.spin_on(limit, ready, Instant::now, thread::yield_now)
    }

    /// [`Spin::spin`] on the clock `now`, yielding with `yield_now` (the tests' seam: a clock
    /// they advance themselves).
    fn spin_on(
        &mut self,
        limit: Duration,
        mut ready: impl FnMut() -> Result<bool, Error>,
        mut now: impl FnMut() -> Instant,
        mut yield_now: impl FnMut(),
    ) -> Result<bool, Error> {
        if self.contended > 0 {
            self.contended -= 1;
            return ready();
        }
        let start = now();
        let budget = self.budget.min(limit);
        let mut spent = Duration::ZERO;
        loop {
            if ready()? {
                self.learn(now().saturating_duration_since(start));
                return Ok(true);
            }
            let before = spent;
            spent = now().saturating_duration_since(start);
            if spent - before > YIELD_LONG {
                self.contended = CONTENDED_WAITS;
                return Ok(false);
            }
            if spent >= budget {
                return Ok(false);
            }
            yield_now();
        }
    }

    /// After a wait that had to sleep and took `waited` in all: a wait a longer spin would have
    /// caught grows the budget (a peer that slept is slow once, and spinning wakes it no
    /// faster), a longer one halves it.
    fn slept(&mut self, waited: Duration) {
        if self.contended > 0 {
            return;
        }
        if waited <= SPIN_MAX {
            self.learn(waited);
        } else {
            self.budget = (self.budget / 2).max(SPIN_MIN);
        }
    }

    /// Grows the budget toward twice a wait of `waited`.
    fn learn(&mut self, waited: Duration) {
        self.budget = self.budget.max(waited * 2).min(SPIN_MAX);
    }
}

/// Whether a frame waits in any of `subscribers`' queues.
fn queued(subscribers: &[(Channel, Subscriber)]) -> Result<bool, Error> {
    for (_, s) in subscribers {
        if s.has_frames()? {
            return Ok(true);
        }
    }
    Ok(false)
}

/// Sleeps until one of `fds` (wake-up listeners' descriptors, each alive for the call) is
/// readable, `timeout` passes, or a signal comes.
fn ppoll(fds: &mut [libc::pollfd], timeout: Duration) -> io::Result<()> {
    for fd in fds.iter_mut() {
        fd.revents = 0;
    }
    let timeout = libc::timespec {
        tv_sec: libc::time_t::try_from(timeout.as_secs()).unwrap_or(libc::time_t::MAX),
        tv_nsec: libc::c_long::from(timeout.subsec_nanos().cast_signed()),
    };
    // SAFETY: the pointer and length are the slice's own; `ppoll` only writes `revents`.
    let woke = unsafe {
        libc::ppoll(fds.as_mut_ptr(), fds.len() as libc::nfds_t, &raw const timeout, std::ptr::null())
    };
    let error = io::Error::last_os_error();
    match woke {
        -1 if error.kind() != io::ErrorKind::Interrupted => Err(error),
        _ => Ok(()),
    }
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
    services: ServiceSettings,
}

/// How the services a [`Ports`] opens behave; every side of a service must open it alike.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServiceSettings {
    /// A full subscriber queue drops its oldest frame (newest data wins: a slow or stopped
    /// reader never holds up its sender), instead of back-pressure on the sender.
    pub safe_overflow: bool,
    /// Publishers a service admits; one more is refused.
    pub max_publishers: usize,
}

impl ServiceSettings {
    /// Back-pressure and up to [`MAX_PUBLISHERS`] publishers: [`Ports::open`]'s default.
    pub const STRICT: Self = Self { safe_overflow: false, max_publishers: MAX_PUBLISHERS };
    /// The run's channels ([`Iox2`]): newest data wins, and exactly the one publisher the
    /// topology has, so that a second one (an intruder, a node started twice) is refused.
    pub const RUN: Self = Self { safe_overflow: true, max_publishers: 1 };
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
        scope.restrict_global_mgmt();
        Ok(Self { node, send_timeout: SEND_TIMEOUT, services: ServiceSettings::STRICT })
    }

    /// Opens (or creates) service `etcnet/<name>` and its wake-up event service
    /// `etcnet/<name>/wake`, with the same settings from every side.
    fn services(&self, name: &str) -> Result<Services, Error> {
        let full = format!("{SERVICE_NAMESPACE}/{name}");
        let data =
            self.data_service(&full)?.open_or_create().map_err(|e| iox_err("open service", &full, e))?;
        let wake_name = format!("{full}/wake");
        let wake = self
            .node
            .service_builder(&service_name(&wake_name)?)
            .event()
            .open_or_create()
            .map_err(|e| iox_err("open service", &wake_name, e))?;
        Ok(Services { name: full, data, wake })
    }

    /// The builder of the data service `full`, with the settings every side uses.
    fn data_service(
        &self,
        full: &str,
    ) -> Result<iceoryx2::service::builder::publish_subscribe::Builder<[u8], (), ipc::Service>, Error> {
        Ok(self
            .node
            .service_builder(&service_name(full)?)
            .publish_subscribe::<[u8]>()
            .enable_safe_overflow(self.services.safe_overflow)
            .subscriber_max_buffer_size(MONITOR_DEPTH)
            .history_size(0)
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_publishers(self.services.max_publishers))
    }

    /// How the services opened from now on behave.
    pub fn set_service_settings(&mut self, settings: ServiceSettings) {
        self.services = settings;
    }

    /// How long the publishers created from now on wait for space in a full subscriber queue.
    pub fn set_send_timeout(&mut self, timeout: Duration) {
        self.send_timeout = timeout;
    }

    /// Publisher on service `name` for frames of up to `max_len` bytes. Each
    /// [`Publisher::send`] also notifies the paired wake-up service.
    pub fn publisher(&self, name: &str, max_len: usize) -> Result<Publisher, Error> {
        let send_timeout = self.send_timeout;
        let services = self.services(name)?;
        let peers: Arc<Mutex<Option<Vec<u128>>>> = Arc::default();
        let known = Arc::clone(&peers);
        let port = services
            .data
            .publisher_builder()
            .initial_max_slice_len(max_len.max(1))
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(move |info: &iceoryx2::port::BackpressureInfo| {
                // Once connected, a full queue of anyone but the peers connected to (a monitor)
                // loses the frame at once.
                let peer = known
                    .lock()
                    .map_or(true, |k| k.as_ref().is_none_or(|ids| ids.contains(&info.receiver_port_id)));
                if !peer {
                    BackpressureAction::DiscardData
                } else if info.elapsed_time < send_timeout {
                    BackpressureAction::Retry
                } else {
                    BackpressureAction::DiscardDataAndFail
                }
            })
            .create()
            .map_err(|e| match e {
                iceoryx2::port::publisher::PublisherCreateError::ExceedsMaxSupportedPublishers => {
                    Error::PublisherTaken {
                        service: services.name.clone(),
                        max: self.services.max_publishers,
                    }
                }
                e => iox_err("create publisher", &services.name, e),
            })?;
        let notifier = services
            .wake
            .notifier_builder()
            .create()
            .map_err(|e| iox_err("create notifier", &services.name, e))?;
        Ok(Publisher { port, notifier, services, max_len, counters: Counters::default(), peers })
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
            spin: Spin::default(),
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
    /// The subscribers connected to by [`Publisher::wait_for_subscribers`] (port ids), once
    /// it has returned; the backpressure handler shares it.
    peers: Arc<Mutex<Option<Vec<u128>>>>,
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
                return Err(Error::SubscriberStalled { service: service.clone() });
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

    /// Number of subscribers currently connected to this service, monitors not counted.
    pub fn subscribers(&self) -> usize {
        self.peer_ids().len()
    }

    /// Waits, at most `timeout`, until every subscriber has left (what a [`crate::Transport`]'s
    /// linger does for each of its publishers).
    pub fn linger(&self, timeout: Duration) {
        let until = Instant::now() + timeout;
        let _ = wait_until(timeout, &never, || Instant::now() >= until || self.subscribers() == 0);
    }

    /// The port ids of the subscribers that are not monitors.
    fn peer_ids(&self) -> Vec<u128> {
        let mut ids = Vec::with_capacity(MAX_SUBSCRIBERS);
        self.services.data.dynamic_config().list_subscribers(|d| {
            if d.subscriber_name != MONITOR_PORT {
                ids.push(d.subscriber_id.value());
            }
            CallbackProgression::Continue
        });
        ids
    }

    /// Blocks until at least `subscribers` subscribers and as many wake-up listeners are
    /// connected to this service, then connects to them. Else, after `timeout`,
    /// [`Error::PeersMissing`].
    pub fn wait_for_subscribers(&mut self, subscribers: usize, timeout: Duration) -> Result<(), Error> {
        self.connect(subscribers, timeout, &never)
    }

    /// Whether `subscribers` subscribers and as many wake-up listeners are there; else what is
    /// missing and how many of it there are.
    fn missing(&self, subscribers: usize) -> Option<(&'static str, usize)> {
        let have = self.subscribers();
        if have < subscribers {
            return Some(("subscribers", have));
        }
        let have = self.services.wake.dynamic_config().number_of_listeners();
        (have < subscribers).then_some(("wake-up listeners", have))
    }

    fn connect(
        &mut self,
        subscribers: usize,
        timeout: Duration,
        stop: &dyn Fn() -> bool,
    ) -> Result<(), Error> {
        wait_until(timeout, stop, || self.missing(subscribers).is_none()).map_err(|e| {
            e.unwrap_or_else(|| {
                let (peers, have) = self.missing(subscribers).unwrap_or(("subscribers", subscribers));
                Error::PeersMissing {
                    service: self.services.name.clone(),
                    peers,
                    have,
                    want: subscribers,
                    timeout,
                }
            })
        })?;
        if let Ok(mut peers) = self.peers.lock() {
            *peers = Some(self.peer_ids());
        }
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
    spin: Spin,
    counters: Counters,
}

impl Subscriber {
    /// The next queued frame, if any, counted as received. A frame longer than `max_len`
    /// is consumed and reported as [`Error::FrameTooLong`].
    pub fn try_recv(&mut self) -> Result<Option<Vec<u8>>, Error> {
        let service = &self.services.name;
        let Some(sample) = self.port.receive().map_err(|e| iox_err("receive", service, e))? else {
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
                Wait::Blocking => self.sleep(remaining)?,
                Wait::Adaptive => {
                    let (port, name) = (&self.port, &self.services.name);
                    let came = self.spin.spin(remaining, || {
                        port.has_samples().map_err(|e| iox_err("look at the queue", name, e))
                    })?;
                    if !came {
                        self.sleep(deadline.saturating_duration_since(Instant::now()))?;
                        self.spin.slept(start.elapsed());
                    }
                }
                Wait::BusyPoll if now - start < BUSY_SPIN => spin_loop(),
                Wait::BusyPoll => thread::yield_now(),
            }
        }
    }

    /// Sleeps on the wake-up listener, at most `timeout`.
    fn sleep(&self, timeout: Duration) -> Result<(), Error> {
        match self.listener.timed_wait(|_| {}, timeout) {
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
            Err(e) => Err(iox_err("wait for wake-up", &self.services.name, e)),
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
        self.port.update_connections().map_err(|e| iox_err("connect to publishers", &self.services.name, e))
    }
}

impl Subscriber {
    /// The next queued frame copied into `buf`, counted as received; false if none is queued.
    fn recv_into(&mut self, buf: &mut Vec<u8>) -> Result<bool, Error> {
        let Some(sample) = self.port.receive().map_err(|e| iox_err("receive", &self.services.name, e))?
        else {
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

    /// The wake-up listener's descriptor, for [`ppoll`] (valid while this subscriber lives):
    /// after [`Subscriber::consume_wakeups`], readable once a frame has come since.
    fn wake_fd(&self) -> libc::pollfd {
        // SAFETY: the descriptor is only read, by `ppoll`, while the listener lives.
        let fd = unsafe { self.listener.file_descriptor().native_handle() };
        libc::pollfd { fd, events: libc::POLLIN, revents: 0 }
    }

    /// Consumes the wake-ups that have come.
    fn consume_wakeups(&self) -> Result<(), Error> {
        self.listener
            .try_wait(|_| {})
            .map(drop)
            .map_err(|e| iox_err("wait for wake-up", &self.services.name, e))
    }
}

/// A node's [`crate::Transport`] over iceoryx2: one publisher per channel the node publishes,
/// one subscriber per channel it subscribes to (the topology of [`proto::topology`]), waiting
/// in `ppoll` on every subscriber's wake-up listener.
#[derive(Debug)]
pub struct Iox2 {
    publishers: Vec<(Channel, Publisher)>,
    subscribers: Vec<(Channel, Subscriber)>,
    /// The wake-up listeners' descriptors, in the order of `subscribers`, for `ppoll`.
    wake_fds: Vec<libc::pollfd>,
    wait: Wait,
    spin: Spin,
    /// Where the next [`crate::Transport::try_recv`] starts looking (round robin).
    next: usize,
    /// The peers' iceoryx2 nodes and processes, once connected: a process that dies leaves its
    /// node dead.
    peers: Vec<(NodeId, UniqueNodeId, i32)>,
    /// When [`Iox2::peers`] were last looked at.
    looked: Instant,
    /// The peers whose normal bye this node took.
    said_bye: Vec<NodeId>,
    /// Last, so that it is dropped last: once the node is gone, peers may take the run as
    /// ended and remove its files, which the ports above must not find gone.
    ports: Ports,
}

impl Iox2 {
    /// `node`'s ports in `scope` under `clock`, on services with [`ServiceSettings::RUN`]: a
    /// sender is never held up by a reader (a lost peer is noticed by what it owes, within the
    /// peer timeout), and a second publisher on a channel is refused.
    pub fn open(scope: &RunScope, node: NodeId, clock: Clock, wait: Wait) -> Result<Self, Error> {
        let mut ports = Ports::open(scope, node.process())?;
        ports.set_service_settings(ServiceSettings::RUN);
        let publishers = node
            .publishes(clock)
            .map(|c| Ok((c, ports.publisher(c.service(), proto::codec::MAX_FRAME)?)))
            .collect::<Result<_, Error>>()?;
        let subscribers: Vec<(Channel, Subscriber)> = node
            .subscribes(clock)
            .map(|c| Ok((c, ports.subscriber(c.service(), proto::codec::MAX_FRAME, wait)?)))
            .collect::<Result<_, Error>>()?;
        let wake_fds = subscribers.iter().map(|(_, s)| s.wake_fd()).collect();
        let (peers, looked, said_bye) = (Vec::new(), Instant::now(), Vec::new());
        Ok(Self {
            publishers,
            subscribers,
            wake_fds,
            wait,
            spin: Spin::default(),
            next: 0,
            peers,
            looked,
            said_bye,
            ports,
        })
    }

    /// The nodes of the run's other two processes, by their names, and their process ids: the
    /// one alive, or, if none is, the one left dead (a peer killed after its ports were made and
    /// before this node had connected to them), whose id is then 0 (no process).
    fn peer_nodes(&self) -> Vec<(NodeId, UniqueNodeId, i32)> {
        let (mut alive, mut dead) = (Vec::new(), Vec::new());
        let me = self.ports.node.name().as_str().to_owned();
        let _ = Node::<ipc::Service>::list(self.ports.node.config(), |state| {
            let (view, pid, list) = match &state {
                NodeState::Alive(v) => {
                    (v.details(), v.details().as_ref().map(|d| d.process_id().value()), &mut alive)
                }
                NodeState::Dead(v) => (v.details(), Some(0), &mut dead),
                _ => return CallbackProgression::Continue,
            };
            let name = view.as_ref().map(|d| d.name().as_str().to_owned()).unwrap_or_default();
            let peer = NodeId::ALL.into_iter().find(|p| p.process() == name && name != me);
            if let (Some(peer), Some(pid)) = (peer, pid) {
                list.push((peer, *state.node_id(), pid));
            }
            CallbackProgression::Continue
        });
        for d in dead {
            if !alive.iter().any(|a| a.0 == d.0) {
                alive.push(d);
            }
        }
        alive
    }

    /// A peer whose process has died (its node is dead: killed, or crashed), looked at once
    /// every [`LIVENESS_EVERY`]: whether its process is there (cheap: `/proc`), and once it is
    /// not, whether it left its node dead (iceoryx2's node list, which reads every node's
    /// details: too dear to read often). A peer that ended cleanly has removed its node: its
    /// last word, if it failed, came as its bye.
    fn look_at_peers(&mut self) -> Result<(), Error> {
        if self.peers.is_empty() || self.looked.elapsed() < LIVENESS_EVERY {
            return Ok(());
        }
        self.looked = Instant::now();
        let Some(at) = self.peers.iter().position(|&(_, _, pid)| {
            !u32::try_from(pid).ok().and_then(crate::process::stat).is_some_and(|s| s.runs())
        }) else {
            return Ok(());
        };
        let (peer, id, _) = self.peers.swap_remove(at);
        let dead = matches!(
            Node::<ipc::Service>::state_of(self.ports.node.config(), id),
            Ok(Some(NodeState::Dead(_)))
        );
        // A dead node may already be cleaned up (by a peer that ended): a peer that publishes to
        // this node and left without its bye (the last frame it would have queued) was killed too.
        let owes =
            self.subscribers.iter().any(|(c, _)| c.publisher() == peer) && !self.said_bye.contains(&peer);
        if dead || owes {
            return Err(Error::PeerEnded {
                peer,
                how: "its process ended without a last word (killed, or crashed)".into(),
            });
        }
        Ok(())
    }
}

impl Iox2 {
    /// Sleeps until a frame comes, at most `timeout`, or a signal. The wake-ups are consumed
    /// first, then the queues looked at: a frame that lands after the look brings a fresh
    /// wake-up, so the sleep cannot miss it. Only a sleep consumes them: while one is pending, a
    /// sender's wake-up costs no system call, so a spinning wait makes none.
    fn sleep(&mut self, timeout: Duration) -> Result<(), Error> {
        for (_, s) in &self.subscribers {
            s.consume_wakeups()?;
        }
        if queued(&self.subscribers)? {
            return Ok(());
        }
        // `wake_fds` holds the descriptors of the listeners in `subscribers`, which live as
        // long as it (both are emptied together).
        ppoll(&mut self.wake_fds, timeout).map_err(|e| iox_err("wait", self.ports.node.name().as_str(), e))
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
        self.peers = self.peer_nodes();
        self.looked = Instant::now();
        Ok(())
    }

    fn send(&mut self, channel: Channel, frame: &[u8]) -> Result<(), Error> {
        let Some((_, p)) = self.publishers.iter_mut().find(|(c, _)| *c == channel) else {
            return Err(Error::NotPublished(channel));
        };
        let reached = p.send(frame)?;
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
                if proto::codec::is_bye(buf) {
                    // One publisher a channel: it is the bye of the channel's publisher.
                    let from = channel.publisher();
                    if crate::peer_bye(buf, from)? {
                        self.said_bye.push(from);
                    }
                    return self.try_recv(buf);
                }
                return Ok(Some(*channel));
            }
        }
        // Here too, not only in a wait: a node whose next instant is always near (real time at
        // short periods) sleeps without waiting.
        self.look_at_peers()?;
        Ok(None)
    }

    fn wait(&mut self, timeout: Duration) -> Result<(), Error> {
        self.look_at_peers()?;
        let timeout = timeout.min(LIVENESS_EVERY);
        match self.wait {
            Wait::Blocking => self.sleep(timeout),
            Wait::Adaptive => {
                let start = Instant::now();
                let subscribers = &self.subscribers;
                if self.spin.spin(timeout, || queued(subscribers))? {
                    return Ok(());
                }
                let slept = self.sleep(timeout.saturating_sub(start.elapsed()));
                self.spin.slept(start.elapsed());
                slept
            }
            Wait::BusyPoll => {
                let start = Instant::now();
                while start.elapsed() < timeout {
                    if queued(&self.subscribers)? {
                        return Ok(());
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
        self.wake_fds.clear();
        self.subscribers.clear();
    }

    fn linger(&mut self, timeout: Duration) {
        let until = Instant::now() + timeout;
        for (_, p) in &self.publishers {
            p.linger(until.saturating_duration_since(Instant::now()));
        }
    }

    /// On every channel the node publishes: together they reach every peer (in lock-step the
    /// plant's reaches the observer only, whose own failure then tells the controller).
    fn said_bye(&self, peer: NodeId) -> bool {
        self.said_bye.contains(&peer)
    }

    fn bye(&mut self, frame: &[u8]) {
        for (channel, p) in &mut self.publishers {
            if let Err(e) = p.send(frame) {
                tracing::debug!(%channel, "the last frame: {e}");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_spin_budget_grows_to_cover_short_waits_and_halves_after_long_ones() {
        let mut spin = Spin { budget: Duration::from_micros(10), contended: 0 };
        spin.slept(Duration::from_micros(40));
        assert_eq!(spin.budget, Duration::from_micros(80), "a short wait that slept: twice it");
        spin.slept(Duration::from_micros(30));
        assert_eq!(spin.budget, Duration::from_micros(80), "a shorter one does not shrink it");
        spin.slept(SPIN_MAX * 10);
        assert_eq!(spin.budget, Duration::from_micros(40), "a long one halves it");
        for _ in 0..20 {
            spin.slept(SPIN_MAX * 10);
        }
        assert_eq!(spin.budget, SPIN_MIN);
        spin.slept(SPIN_MAX);
        assert_eq!(spin.budget, SPIN_MAX, "never above SPIN_MAX");
    }

    #[test]
    fn a_long_yield_stops_the_spinning_for_a_while() {
        // On a clock of the test's own: each yield takes 1 us, but the one after the second
        // look takes twice YIELD_LONG (a loaded machine's long yield). A budget of a second, so
        // that only that yield ends the spin.
        let t0 = Instant::now();
        let clock = std::cell::Cell::new(t0);
        let yields = std::cell::Cell::new(0u32);
        let now = || clock.get();
        let yield_now = || {
            yields.set(yields.get() + 1);
            let took = if yields.get() == 2 { YIELD_LONG * 2 } else { Duration::from_micros(1) };
            clock.set(clock.get() + took);
        };
        let mut spin = Spin { budget: Duration::from_secs(1), contended: 0 };
        let mut looks = 0;
        let came = spin.spin_on(
            Duration::from_secs(1),
            || {
                looks += 1;
                Ok(false)
            },
            now,
            yield_now,
        );
        assert!(!came.unwrap());
        assert_eq!(looks, 3, "the spin ended at the look after the long yield");
        assert_eq!(spin.contended, CONTENDED_WAITS);
        for _ in 0..CONTENDED_WAITS {
            let mut looks = 0;
            let came = spin.spin_on(
                Duration::from_secs(1),
                || {
                    looks += 1;
                    Ok(false)
                },
                now,
                || panic!("a contended wait does not yield"),
            );
            assert!(!came.unwrap());
            assert_eq!(looks, 1, "a contended wait looks once and sleeps");
            spin.slept(Duration::from_micros(10));
        }
        assert_eq!(spin.contended, 0);
        assert_eq!(spin.budget, SPIN_MAX, "the last sleep, no longer contended, was learnt");
        let mut looks = 0;
        let came = spin.spin_on(
            Duration::from_secs(1),
            || {
                looks += 1;
                Ok(looks == 3)
            },
            now,
            yield_now,
        );
        assert!(came.unwrap() && looks == 3, "then it spins again");
        assert_eq!(yields.get(), 4, "two yields before the long look, two after the contended waits");
    }

    #[test]
    fn a_spin_ends_when_ready_or_when_its_budget_is_spent() {
        let mut spin = Spin { budget: SPIN_MAX, contended: 0 };
        let mut looks = 0;
        let ready = spin.spin(Duration::from_secs(1), || {
            looks += 1;
            Ok(true)
        });
        assert!(ready.unwrap());
        assert_eq!(looks, 1);
        let mut looks = 0;
        let ready = spin.spin(Duration::ZERO, || {
            looks += 1;
            Ok(false)
        });
        assert!(!ready.unwrap());
        assert_eq!(looks, 1, "a limit below the budget ends it sooner");
        // Were the budget not to end it, this would spin for an hour.
        spin.budget = SPIN_MIN;
        assert!(!spin.spin(Duration::from_secs(3600), || Ok(false)).unwrap());
    }
}
