//! The Zenoh backend: [Zenoh] 1.10 (peer mode, TCP, explicit endpoints) between node processes
//! on any hosts, and [`Zenoh`], the [`crate::Transport`] over it.
//!
//! * Frames stay the project's codec bytes; Zenoh carries them as opaque payloads.
//! * Every link has its own key expression, `etcnet/<run id>/<channel>/<subscriber>` (e.g.
//!   `etcnet/r42-1f/control/observer`), so runs never cross-talk and a publisher's matching
//!   status says whether *that* subscriber is routed: a frame sent to two subscribers is two
//!   puts, which on the wire it is anyway (one TCP connection per peer).
//! * Each node's session has the Zenoh id [`node_zid`] of its run and name, so that every node
//!   knows its peers' before they meet. Each declares a liveliness token
//!   `etcnet/<run id>/node/<name>/<its id>` once its subscribers are declared, and watches its
//!   peers' tokens; a token whose id is not that node's (an outsider's) is said and ignored.
//! * Outsiders over plain TCP: the run's publishers drop a frame for a session whose queue is
//!   full (a read-only subscriber that stopped reading holds nothing up), and block only for the
//!   run's own peers (Zenoh's `qos/network` overwrite by Zenoh id); a frame is taken only from
//!   the session of its channel's publisher (its source, which every put carries): one from
//!   another is said once, counted `rejected` and dropped. Its last frame, its bye
//!   ([`proto::message::Bye`]), goes to every peer on `etcnet/<run id>/bye/<name>`: once
//!   connected, a peer that says it failed, or whose token goes without a bye (its process
//!   killed: the session's TCP connection closes), ends this node at once, naming it.
//! * Everything that arrives — frames, a peer's token coming or going, a publisher's matching
//!   status changing, a [`Waker`]'s wake-up — goes through the callbacks into ONE channel, so
//!   [`crate::Transport::wait`] is a single blocking receive and
//!   [`crate::Transport::try_recv`] a non-blocking one. The channel is unbounded (a callback
//!   must not block Zenoh's runtime); back-pressure is TCP's and the sender's: a send that cannot
//!   be queued for the peer timeout ends the session with that peer.
//!
//! # Start-up
//!
//! Zenoh drops a sample that no subscriber is routed for. So [`crate::Transport::connect`]
//! returns only once every publisher of the node matches its subscriber and every peer's token is
//! there, whatever the start order: a node started first keeps retrying its `connect` endpoints
//! (every 50 ms at first, at most every 500 ms) and waits.
//!
//! # Configuration
//!
//! etcnet's defaults — peer mode, multicast scouting off, the retry periods above, a session
//! open that does not wait for scouting (the connect wait does), and listening nowhere but at the
//! `--listen` endpoints — apply to every key a `--zenoh-config` file leaves unset; `--listen` and
//! `--connect` replace the file's endpoints.
//!
//! [Zenoh]: https://docs.rs/zenoh/1.10

use std::collections::{BTreeSet, VecDeque};
use std::net::{SocketAddr, ToSocketAddrs};
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender, TryRecvError};
use std::time::{Duration, Instant};

use proto::Clock;
use proto::{Channel, NodeId};
pub use zenoh::config::EndPoint;
use zenoh::config::Locator;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::{SampleKind, SourceInfo};
use zenoh::session::ZenohId;
use zenoh::{Config, Session, Wait};

use crate::{Error, RunScope};

pub mod medium;
pub mod watch;

/// The first key chunk of everything etcnet declares.
const ROOT: &str = "etcnet";

/// Where a node listens and whom it connects to, and Zenoh's own configuration for the rest.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// Endpoints to listen on, in Zenoh's syntax (`tcp/10.0.0.2:7447`).
    pub listen: Vec<EndPoint>,
    /// Endpoints of peers to connect to.
    pub connect: Vec<EndPoint>,
    /// A Zenoh json5 configuration file, the base of the session's configuration.
    pub config: Option<PathBuf>,
    /// Mutual TLS: every endpoint is then `tls/`, and only peers with a certificate of the same
    /// authority are let in.
    pub tls: Option<Tls>,
}

/// A node's credentials for mutual TLS, PEM files: the run's certificate authority (the only
/// one whose certificates this node accepts, from a server or a client), and this node's own
/// certificate (naming its address) and private key.
#[derive(Debug, Clone)]
pub struct Tls {
    pub ca: PathBuf,
    pub cert: PathBuf,
    pub key: PathBuf,
}

impl Tls {
    /// Zenoh's TLS keys for these files: both directions authenticated, the server's name
    /// (its address in the endpoint) checked against its certificate.
    fn keys(&self) -> Vec<(&'static str, String)> {
        let path = |p: &Path| serde_json::to_string(&p.to_string_lossy()).expect("a string");
        vec![
            ("transport/link/tls/root_ca_certificate", path(&self.ca)),
            ("transport/link/tls/listen_certificate", path(&self.cert)),
            ("transport/link/tls/listen_private_key", path(&self.key)),
            ("transport/link/tls/connect_certificate", path(&self.cert)),
            ("transport/link/tls/connect_private_key", path(&self.key)),
            ("transport/link/tls/enable_mtls", "true".into()),
            ("transport/link/tls/verify_name_on_connect", "true".into()),
        ]
    }
}

/// A Zenoh endpoint from the command line, checked: `tcp/<host>:<port>` or `tls/<host>:<port>`.
pub fn endpoint(s: &str) -> Result<EndPoint, String> {
    let e = EndPoint::from_str(s).map_err(|e| format!("bad Zenoh endpoint {s:?}: {e}"))?;
    if !matches!(e.protocol().as_str(), "tcp" | "tls") {
        return Err(format!(
            "bad Zenoh endpoint {s:?}: only tcp/<host>:<port> and tls/<host>:<port> are built in"
        ));
    }
    match e.address().as_str().rsplit_once(':') {
        Some((host, port)) if !host.is_empty() && port.parse::<u16>().is_ok() => Ok(e),
        _ => Err(format!("bad Zenoh endpoint {s:?}: expected tcp/<host>:<port>")),
    }
}

/// What went wrong in the Zenoh backend. Messages name the node, key or endpoint concerned.
#[derive(Debug, thiserror::Error)]
pub enum ZenohError {
    /// The configuration file or a value etcnet puts into the configuration was refused.
    #[error("Zenoh configuration{}: {reason}", path.as_ref().map(|p| format!(" {}", p.display())).unwrap_or_default())]
    Config { path: Option<PathBuf>, reason: String },
    /// A Zenoh call failed (opening the session, e.g. an endpoint that cannot be listened on).
    #[error("Zenoh: {what} failed: {reason}")]
    Call { what: String, reason: String },
    /// Not every peer was there at the connect timeout.
    #[error("could not reach {missing} within {timeout:.1?}{}", endpoints_note(silent, answered))]
    NotConnected {
        /// The peers and subscriptions still missing, e.g. `plant-node (no token), observer-node
        /// (not subscribed to event)`.
        missing: String,
        /// The `connect` endpoints nothing answered at.
        silent: Vec<String>,
        /// The `connect` endpoints a session is open with.
        answered: Vec<String>,
        timeout: Duration,
    },
}

fn endpoints_note(silent: &[String], answered: &[String]) -> String {
    match (silent.is_empty(), answered.is_empty()) {
        (false, _) => format!(": nothing answered at {}", silent.join(", ")),
        (true, false) => {
            format!(" (connected to {}: is every node started with the same --run-id?)", answered.join(", "))
        }
        (true, true) => " (no --connect endpoint: the peers must connect to this node)".to_string(),
    }
}

fn call(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> Error {
    let what = what.into();
    move |e| ZenohError::Call { what, reason: e.to_string() }.into()
}

/// What the callbacks hand to the node's thread.
#[derive(Debug)]
enum Incoming {
    Frame(Channel, Vec<u8>),
    /// A frame on `channel` (none: a last frame) from a session that is not its publisher's
    /// (its id, if it said it).
    Foreign(Option<Channel>, Option<ZenohId>),
    /// A liveliness token under the run's `node/` not declared by the run's own session of
    /// the node it names: its key.
    Impostor(String),
    /// A peer's last frame.
    Bye(NodeId, Vec<u8>),
    /// A peer's liveliness token appeared (true) or went (false).
    Node(NodeId, bool),
    /// The publisher at this index got (true) or lost (false) its subscriber.
    Matching(usize, bool),
    Wake,
}

/// Wakes a [`Zenoh`] transport blocked in a wait (e.g. from a signal-handling thread).
#[derive(Debug, Clone)]
pub struct Waker(Sender<Incoming>);

impl Waker {
    pub fn wake(&self) {
        let _ = self.0.send(Incoming::Wake);
    }
}

/// One link's sending end: the channel, its subscriber, the publisher on its key.
struct Out {
    channel: Channel,
    to: NodeId,
    publisher: Publisher<'static>,
    matched: bool,
    /// The sequence number of the next frame, in its source info.
    sn: u32,
}

/// A node's [`crate::Transport`] over a Zenoh session.
pub struct Zenoh {
    node: NodeId,
    run_id: String,
    outs: Vec<Out>,
    subscribers: Vec<Subscriber<()>>,
    /// Peers whose liveliness token is there.
    present: BTreeSet<NodeId>,
    /// The nodes this one exchanges frames with.
    peers: BTreeSet<NodeId>,
    rx: Receiver<Incoming>,
    tx: Sender<Incoming>,
    /// Frames taken off the channel while waiting for something else.
    queued: VecDeque<(Channel, Vec<u8>)>,
    connect: Vec<EndPoint>,
    peer_timeout: Duration,
    /// From connected to [`crate::Transport::close_inputs`]: a peer's end is this node's.
    running: bool,
    /// The peers that said they ended normally.
    said_bye: BTreeSet<NodeId>,
    /// A peer's end, for the next [`crate::Transport::try_recv`].
    ended: Option<Error>,
    /// Frames taken from sessions other than their channel's publisher, by channel.
    foreign: [u64; Channel::ALL.len()],
    /// The outsiders already named (a session's id, or a token's key), each said once.
    named: BTreeSet<String>,
    bye: Publisher<'static>,
    _byes: Subscriber<()>,
    _token: LivelinessToken,
    _nodes: Subscriber<()>,
    /// Closed by `Drop` (which undeclares everything above), within the peer timeout.
    session: Session,
}

impl std::fmt::Debug for Zenoh {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Zenoh")
            .field("node", &self.node)
            .field("run_id", &self.run_id)
            .field("present", &self.present)
            .finish()
    }
}

/// `etcnet/<run>/<rest>`.
fn key(run_id: &str, rest: &str) -> String {
    format!("{ROOT}/{run_id}/{rest}")
}

/// The Zenoh id of `node`'s session in run `run_id`: 64 bits of FNV-1a of the run id (its top
/// bit set), then the node, so that every node of the run knows its peers' ids before they meet. Not a secret:
/// anyone who knows the run id can take it (only `--tls` keeps such a peer out).
pub fn node_zid(run_id: &str, node: NodeId) -> ZenohId {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in run_id.bytes() {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    // The top bit set: a Zenoh id's hex form has no leading zero.
    ZenohId::from_str(&format!("{:016x}{:02x}", h | 1 << 63, node as u8 + 1))
        .expect("18 lowercase hex digits, the first not 0, are a Zenoh id")
}

/// What a node's session adds to [`config`]: its [`node_zid`], and a `qos/network` rule (after
/// any of the file's) that makes its puts to the run's own two peers block when their queue is
/// full; its publishers drop, so that to anyone else a full queue loses the frame instead of
/// holding the node up.
fn own_session(config: &mut Config, run_id: &str, node: NodeId) -> Result<(), Error> {
    let bad = |e: zenoh::Error| Error::from(ZenohError::Config { path: None, reason: e.to_string() });
    config.insert_json5("id", &format!("\"{}\"", node_zid(run_id, node))).map_err(bad)?;
    let peers: Vec<String> =
        NodeId::ALL.into_iter().filter(|&p| p != node).map(|p| node_zid(run_id, p).to_string()).collect();
    let mut rules: Vec<serde_json::Value> =
        serde_json::from_str(&config.get_json("qos/network").map_err(bad)?).unwrap_or_default();
    rules.push(serde_json::json!({
        "id": "etcnet_own_links_block",
        "zids": peers,
        "messages": ["put"],
        "flows": ["egress"],
        "overwrite": { "congestion_control": "block" },
    }));
    config.insert_json5("qos/network", &serde_json::Value::Array(rules).to_string()).map_err(bad)
}

/// The Zenoh configuration of `options`: the file (or Zenoh's defaults), etcnet's defaults where
/// the file says nothing, the endpoints of the flags, and `peer_timeout` as the longest a send
/// may wait for a peer's full queue before Zenoh closes the session with that peer.
pub fn config(options: &Options, peer_timeout: Duration) -> Result<Config, Error> {
    let bad = |path: Option<&Path>| {
        let path = path.map(Path::to_path_buf);
        move |e: zenoh::Error| Error::from(ZenohError::Config { path, reason: e.to_string() })
    };
    let mut config = match &options.config {
        Some(path) => {
            small_regular_file(path)?;
            Config::from_file(path).map_err(bad(Some(path)))?
        }
        None => Config::default(),
    };
    for (key, value) in [
        ("mode", r#""peer""#),
        ("scouting/multicast/enabled", "false"),
        ("open/return_conditions/connect_scouted", "false"),
        ("connect/retry", r#"{ period_init_ms: 50, period_max_ms: 500, period_increase_factor: 2 }"#),
    ] {
        if config.get_json(key).map_err(bad(None))? == "null" {
            config.insert_json5(key, value).map_err(bad(None))?;
        }
    }
    let list = |eps: &[EndPoint]| {
        serde_json::to_string(&eps.iter().map(ToString::to_string).collect::<Vec<_>>()).expect("strings")
    };
    // A node listens where it is told, nowhere else (Zenoh's default: a random port everywhere).
    let default_listen = Config::default().get_json("listen/endpoints").map_err(bad(None))?;
    if !options.listen.is_empty() {
        config.insert_json5("listen/endpoints", &list(&options.listen)).map_err(bad(None))?;
    } else if config.get_json("listen/endpoints").map_err(bad(None))? == default_listen {
        config.insert_json5("listen/endpoints", "[]").map_err(bad(None))?;
    }
    if !options.connect.is_empty() {
        config.insert_json5("connect/endpoints", &list(&options.connect)).map_err(bad(None))?;
    }
    let micros = peer_timeout.as_micros().to_string();
    config
        .insert_json5("transport/link/tx/queue/congestion_control/block/wait_before_close", &micros)
        .map_err(bad(None))?;
    if let Some(tls) = &options.tls {
        for file in [&tls.ca, &tls.cert, &tls.key] {
            small_regular_file(file)?;
        }
        for (key, value) in tls.keys() {
            config.insert_json5(key, &value).map_err(bad(None))?;
        }
    }
    check_protocols(&config, options.tls.is_some())?;
    Ok(config)
}

/// The environment variable Zenoh reads its runtime's threads from.
pub const RUNTIME_ENV: &str = "ZENOH_RUNTIME";
/// etcnet's setting of it when it is not set: two receive worker threads, Zenoh's own default.
/// One (`(rx: (worker_threads: 1))`) took 1.5 to 2 context switches off each round trip
/// (`BENCHMARKS.md`, "Zenoh close to the wire"), but then an outside session that stops reading
/// stalls the node: when its lease runs out, closing it holds the one receive thread for over a
/// second, and the node's peers take it for lost (`tests/it/zenoh.rs`,
/// `an_outside_subscriber_that_stops_reading_cannot_stall_the_run`). The `etcnet` binary sets it
/// at its start, so that every process it starts has it.
pub const RUNTIME: &str = "(rx: (worker_threads: 2))";

/// The largest configuration, certificate or key file Zenoh is given to read (1 MiB).
const MAX_FILE: u64 = 1 << 20;

/// Zenoh reads the files it is given whole: each must be a regular file of at most
/// [`MAX_FILE`] (a FIFO would hang it, `/dev/zero` fill the memory).
fn small_regular_file(path: &Path) -> Result<(), Error> {
    let refuse = |reason: String| Error::from(ZenohError::Config { path: Some(path.to_path_buf()), reason });
    let m = std::fs::metadata(path).map_err(|e| refuse(format!("cannot read it: {e}")))?;
    if !m.is_file() {
        return Err(refuse("cannot read it: not a regular file".into()));
    }
    if m.len() > MAX_FILE {
        return Err(refuse(format!("cannot read it: {} bytes, over the limit of {MAX_FILE}", m.len())));
    }
    Ok(())
}

/// With TLS every endpoint must be `tls/` (a `tcp/` one would let anyone in); without, a `tls/`
/// endpoint has no credentials to use.
fn check_protocols(config: &Config, tls: bool) -> Result<(), Error> {
    for e in ["listen/endpoints", "connect/endpoints"].into_iter().flat_map(|key| configured(config, key)) {
        let reason = match (tls, e.protocol().as_str() == "tls") {
            (true, false) => format!("endpoint {e}: with TLS every endpoint must be tls/<host>:<port>"),
            (false, true) => {
                format!("endpoint {e}: a tls/ endpoint needs --tls-ca, --tls-cert and --tls-key")
            }
            _ => continue,
        };
        return Err(ZenohError::Config { path: None, reason }.into());
    }
    Ok(())
}

/// A publisher on `key` that sends a frame at once (express) and drops it for a session whose
/// queue is full (blocks for the run's own peers: [`own_session`]), whose subscriber coming and
/// going is handed to `matching`; and whether it has one now.
fn declare_matched(
    session: &Session,
    key: &str,
    matching: impl Fn(bool) + Send + Sync + 'static,
) -> Result<(Publisher<'static>, bool), Error> {
    let publisher = session
        .declare_publisher(key.to_string())
        .congestion_control(CongestionControl::Drop)
        .express(true)
        .wait()
        .map_err(call(format!("declaring the publisher {key}")))?;
    publisher
        .matching_listener()
        .callback(move |s| matching(s.matching()))
        .background()
        .wait()
        .map_err(call(format!("declaring the matching listener of {key}")))?;
    let matched =
        publisher.matching_status().wait().map_err(call(format!("the matching status of {key}")))?.matching();
    Ok((publisher, matched))
}

impl Zenoh {
    /// Opens `node`'s session of run `scope` under `clock`: its publishers (one per link it
    /// sends on), its subscribers, then its liveliness token. A send that cannot get its frame
    /// queued for `peer_timeout` (the peer takes nothing) ends the session with that peer.
    pub fn open(
        scope: &RunScope,
        node: NodeId,
        clock: Clock,
        options: &Options,
        peer_timeout: Duration,
    ) -> Result<Self, Error> {
        let run_id = scope.run_id().to_owned();
        let mut config = config(options, peer_timeout)?;
        own_session(&mut config, &run_id, node)?;
        let connect = configured(&config, "connect/endpoints");
        let session = zenoh::open(config).wait().map_err(call(format!("opening the {node} session")))?;
        let (tx, rx) = mpsc::channel();
        let mut outs = Vec::new();
        for channel in node.publishes(clock) {
            for &to in channel.subscribers() {
                let k = key(&run_id, &format!("{}/{}", channel.service(), to.name()));
                let (i, tx) = (outs.len(), tx.clone());
                let (publisher, matched) =
                    declare_matched(&session, &k, move |m| drop(tx.send(Incoming::Matching(i, m))))?;
                outs.push(Out { channel, to, publisher, matched, sn: 0 });
            }
        }
        let subscribers = node
            .subscribes(clock)
            .map(|channel| {
                let k = key(&run_id, &format!("{}/{}", channel.service(), node.name()));
                let tx = tx.clone();
                let publisher = node_zid(&run_id, channel.publisher());
                session
                    .declare_subscriber(k.clone())
                    .callback(move |s| {
                        let from = s.source_info().map(|i| i.source_id().zid());
                        drop(tx.send(match from {
                            Some(zid) if zid == publisher => {
                                Incoming::Frame(channel, s.payload().to_bytes().into_owned())
                            }
                            other => Incoming::Foreign(Some(channel), other),
                        }))
                    })
                    .wait()
                    .map_err(call(format!("declaring the subscriber {k}")))
            })
            .collect::<Result<Vec<_>, Error>>()?;
        let bye = session
            .declare_publisher(key(&run_id, &format!("bye/{}", node.name())))
            .congestion_control(CongestionControl::Drop)
            .express(true)
            .wait()
            .map_err(call("declaring the publisher of the last frame"))?;
        let byes_key = key(&run_id, "bye/*");
        let (bye_tx, id) = (tx.clone(), run_id.clone());
        let byes = session
            .declare_subscriber(byes_key.clone())
            .callback(move |s| {
                let name = s.key_expr().as_str().rsplit('/').next().unwrap_or_default();
                let Some(peer) = name.parse::<NodeId>().ok().filter(|&p| p != node) else { return };
                let from = s.source_info().map(|i| i.source_id().zid());
                let _ = bye_tx.send(match from {
                    Some(zid) if zid == node_zid(&id, peer) => {
                        Incoming::Bye(peer, s.payload().to_bytes().into_owned())
                    }
                    other => Incoming::Foreign(None, other),
                });
            })
            .wait()
            .map_err(call(format!("declaring the subscriber {byes_key}")))?;
        let nodes_key = key(&run_id, "node/**");
        let (node_tx, id) = (tx.clone(), run_id.clone());
        let nodes = session
            .liveliness()
            .declare_subscriber(nodes_key.clone())
            .history(true)
            .callback(move |s| {
                let key = s.key_expr().as_str();
                let mut chunks = key.rsplit('/');
                let (zid, name) = (chunks.next().unwrap_or_default(), chunks.next().unwrap_or_default());
                let _ = node_tx.send(match name.parse::<NodeId>() {
                    Ok(peer) if zid == node_zid(&id, peer).to_string() => {
                        Incoming::Node(peer, s.kind() == SampleKind::Put)
                    }
                    _ => Incoming::Impostor(key.to_string()),
                });
            })
            .wait()
            .map_err(call(format!("watching the tokens {nodes_key}")))?;
        let token_key = key(&run_id, &format!("node/{}/{}", node.name(), session.zid()));
        let token = session
            .liveliness()
            .declare_token(token_key.clone())
            .wait()
            .map_err(call(format!("declaring the token {token_key}")))?;
        let peers = node
            .publishes(clock)
            .flat_map(|c| c.subscribers().iter().copied())
            .chain(node.subscribes(clock).map(Channel::publisher))
            .collect();
        Ok(Self {
            node,
            run_id,
            outs,
            subscribers,
            present: BTreeSet::new(),
            peers,
            rx,
            tx,
            queued: VecDeque::new(),
            connect,
            peer_timeout,
            running: false,
            said_bye: BTreeSet::new(),
            ended: None,
            foreign: [0; Channel::ALL.len()],
            named: BTreeSet::new(),
            bye,
            _byes: byes,
            _token: token,
            _nodes: nodes,
            session,
        })
    }

    /// A handle that wakes this transport from a wait.
    pub fn waker(&self) -> Waker {
        Waker(self.tx.clone())
    }

    /// Takes in what arrived: a frame is queued, anything else noted.
    fn take(&mut self, incoming: Incoming) {
        match incoming {
            Incoming::Frame(channel, frame) => self.queued.push_back((channel, frame)),
            Incoming::Foreign(channel, from) => {
                let on = match channel {
                    Some(c) => {
                        self.foreign[c as usize] += 1;
                        format!("{c}, which only {} does", c.publisher())
                    }
                    None => "the nodes' last frames".to_string(),
                };
                let who = from.map_or_else(
                    || "a session that does not say which".into(),
                    |z| format!("Zenoh session {z}"),
                );
                if self.named.insert(who.clone()) {
                    tracing::warn!(
                        "{who} publishes on {on} in run {}: an outsider, its frames are rejected (over plain TCP anyone who can connect can; --tls keeps them out)",
                        self.run_id
                    );
                }
            }
            Incoming::Impostor(key) => {
                if self.named.insert(key.clone()) {
                    tracing::warn!(
                        "a liveliness token {key} not declared by the run's own session of the node it names: an outsider, ignored (over plain TCP anyone who can connect can declare one; --tls keeps them out)"
                    );
                }
            }
            Incoming::Bye(peer, frame) => match crate::peer_bye(&frame, peer) {
                Ok(true) => drop(self.said_bye.insert(peer)),
                Ok(false) => {}
                Err(e) => self.end(e),
            },
            Incoming::Node(peer, there) => {
                if there {
                    self.present.insert(peer);
                } else {
                    self.present.remove(&peer);
                    if self.peers.contains(&peer) && !self.said_bye.contains(&peer) {
                        self.end(Error::PeerEnded {
                            peer,
                            how:
                                "its session ended without a last word (killed, crashed, or its host cut off)"
                                    .into(),
                        });
                    }
                }
            }
            Incoming::Matching(i, matched) => self.outs[i].matched = matched,
            Incoming::Wake => {}
        }
    }

    /// A peer's end, while this node runs: the first is kept for [`crate::Transport::try_recv`].
    fn end(&mut self, e: Error) {
        if self.running && self.ended.is_none() {
            self.ended = Some(e);
        }
    }

    /// Waits at most `timeout` for the next thing to arrive, and takes it in; false on timeout.
    fn next(&mut self, timeout: Duration) -> bool {
        match self.rx.recv_timeout(timeout) {
            Ok(incoming) => {
                self.take(incoming);
                true
            }
            Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => false,
        }
    }

    /// What is still missing before the node may send: peers without a token, links without a
    /// routed subscriber.
    fn missing(&self) -> Vec<String> {
        self.peers
            .iter()
            .filter_map(|&peer| {
                let unmatched: Vec<&str> = self
                    .outs
                    .iter()
                    .filter(|o| o.to == peer && !o.matched)
                    .map(|o| o.channel.service())
                    .collect();
                match (self.present.contains(&peer), unmatched.is_empty()) {
                    (false, _) => Some(format!("{peer}")),
                    (true, false) => Some(format!("{peer} (not yet subscribed to {})", unmatched.join(", "))),
                    (true, true) => None,
                }
            })
            .collect()
    }

    /// The `connect` endpoints with and without an open link, as (answered, silent).
    fn endpoints(&self) -> (Vec<String>, Vec<String>) {
        let dsts: Vec<Locator> = self.session.info().links().wait().map(|l| l.dst().clone()).collect();
        self.connect.iter().map(ToString::to_string).partition(|e| {
            let e = EndPoint::from_str(e).expect("configured endpoints parse");
            dsts.iter().any(|d| same_place(&e.to_locator(), d))
        })
    }
}

/// The `connect` endpoints of `config`, whatever said them.
/// The endpoints under `key` of a peer's configuration (a list, or a list per mode).
fn configured(config: &Config, key: &str) -> Vec<EndPoint> {
    let json = config.get_json(key).unwrap_or_default();
    let value: serde_json::Value = serde_json::from_str(&json).unwrap_or_default();
    let list = match &value {
        serde_json::Value::Object(by_mode) => by_mode.get("peer").cloned().unwrap_or_default(),
        other => other.clone(),
    };
    list.as_array()
        .into_iter()
        .flatten()
        .filter_map(|v| v.as_str().and_then(|s| EndPoint::from_str(s).ok()))
        .collect()
}

/// Whether two locators are the same protocol at the same socket address (names resolved).
fn same_place(a: &Locator, b: &Locator) -> bool {
    let addrs = |l: &Locator| -> Vec<SocketAddr> {
        l.address().as_str().to_socket_addrs().map(Iterator::collect).unwrap_or_default()
    };
    a.protocol() == b.protocol() && addrs(a).iter().any(|x| addrs(b).contains(x))
}

/// Sessions of this process being closed ([`close_within`]).
static CLOSING: AtomicUsize = AtomicUsize::new(0);

/// Whether a log event is Zenoh's complaint, while this process closes a session, about a frame
/// that arrived after the session had dropped what it knew of its peers: Zenoh's close clears
/// them before it closes the links, so a peer's last frames still in flight ("Received Data for
/// unknown key_expr") find nothing. The frames are of no use to a node that ends; the error is
/// left out of the logs ([`crate::kept_in_logs`]).
pub(crate) fn closing_noise(meta: &tracing::Metadata<'_>) -> bool {
    noise(*meta.level(), meta.target(), CLOSING.load(Ordering::Relaxed))
}

/// [`closing_noise`] of an event at `level` from `target`, with `closing` sessions being closed.
fn noise(level: tracing::Level, target: &str, closing: usize) -> bool {
    level == tracing::Level::ERROR && target == "zenoh::api::session" && closing > 0
}

/// Closes `session`, waiting at most `timeout`: a graceful close waits up to 10 s for a peer it
/// cannot reach (its link cut), and the process is about to end anyway. `who` names it in the
/// warning.
fn close_within(session: &Session, timeout: Duration, who: &str) {
    let session = session.clone();
    let (done, closed) = mpsc::channel();
    CLOSING.fetch_add(1, Ordering::Relaxed);
    let closing = std::thread::spawn(move || {
        if let Err(e) = session.close().wait() {
            tracing::debug!("closing the Zenoh session: {e}");
        }
        CLOSING.fetch_sub(1, Ordering::Relaxed);
        let _ = done.send(());
    });
    match closed.recv_timeout(timeout) {
        Ok(()) => drop(closing.join()),
        Err(_) => tracing::warn!(
            "{who}: the Zenoh session did not close within {timeout:.1?}; left to the process's end"
        ),
    }
}

impl Drop for Zenoh {
    /// Closes the session, waiting at most the peer timeout.
    fn drop(&mut self) {
        close_within(&self.session, self.peer_timeout, &self.node.to_string());
    }
}

impl crate::Transport for Zenoh {
    fn connect(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<(), Error> {
        let deadline = Instant::now() + timeout;
        loop {
            if self.missing().is_empty() {
                self.running = true;
                return Ok(());
            }
            if stop() {
                return Err(Error::Stopped);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                let (answered, silent) = self.endpoints();
                return Err(ZenohError::NotConnected {
                    missing: self.missing().join(", "),
                    silent,
                    answered,
                    timeout,
                }
                .into());
            }
            self.next(left);
        }
    }

    fn send(&mut self, channel: Channel, frame: &[u8]) -> Result<(), Error> {
        let mut sent = false;
        for out in self.outs.iter_mut().filter(|o| o.channel == channel) {
            let source = SourceInfo::new(out.publisher.id(), out.sn);
            out.sn = out.sn.wrapping_add(1);
            out.publisher
                .put(frame)
                .source_info(source)
                .wait()
                .map_err(call(format!("sending on {channel} to {}", out.to)))?;
            sent = true;
        }
        if sent { Ok(()) } else { Err(Error::NotPublished(channel)) }
    }

    fn try_recv(&mut self, buf: &mut Vec<u8>) -> Result<Option<Channel>, Error> {
        loop {
            if let Some((channel, frame)) = self.queued.pop_front() {
                *buf = frame;
                return Ok(Some(channel));
            }
            match self.rx.try_recv() {
                Ok(incoming) => self.take(incoming),
                // What came before a peer's end is taken first.
                Err(TryRecvError::Empty | TryRecvError::Disconnected) => {
                    return self.ended.take().map_or(Ok(None), Err);
                }
            }
        }
    }

    fn wait(&mut self, timeout: Duration) -> Result<(), Error> {
        if self.queued.is_empty() && self.ended.is_none() {
            self.next(timeout);
        }
        Ok(())
    }

    fn close_inputs(&mut self) {
        self.running = false;
        self.subscribers.clear();
        self.queued.clear();
    }

    /// Frames rejected as another session's.
    fn count_into(&self, report: &mut proto::report::NodeReport) {
        for (c, &n) in Channel::ALL.into_iter().zip(&self.foreign).filter(|(_, n)| **n > 0) {
            *report.rejected.entry(c).or_default() += n;
        }
    }

    fn said_bye(&self, peer: NodeId) -> bool {
        self.said_bye.contains(&peer)
    }

    fn bye(&mut self, frame: &[u8]) {
        if let Err(e) = self.bye.put(frame).source_info(SourceInfo::new(self.bye.id(), 0)).wait() {
            tracing::debug!("the last frame: {e}");
        }
    }

    fn linger(&mut self, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        while self.outs.iter().any(|o| o.matched) {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() || !self.next(left) {
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_session_s_errors_while_one_closes_are_left_out_of_the_logs() {
        use tracing::Level;
        assert!(noise(Level::ERROR, "zenoh::api::session", 1));
        assert!(!noise(Level::ERROR, "zenoh::api::session", 0), "no session closing");
        assert!(!noise(Level::WARN, "zenoh::api::session", 1), "a warning");
        assert!(!noise(Level::ERROR, "zenoh::net::routing", 1), "another module's error");
        assert!(!noise(Level::ERROR, "transport::zenoh", 1), "ours");
    }

    #[test]
    fn files_for_zenoh_must_be_small_regular_files() {
        let text = |p: &str| small_regular_file(Path::new(p)).unwrap_err().to_string();
        assert!(text("/dev/zero").contains("not a regular file"), "{}", text("/dev/zero"));
        assert!(text("/no/such/file").contains("/no/such/file"), "{}", text("/no/such/file"));
        let path = std::env::temp_dir().join(format!("etcnet-zenoh-file-{}", std::process::id()));
        std::fs::write(&path, "{}").unwrap();
        small_regular_file(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
    }
}
