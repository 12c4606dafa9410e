//! The medium's channels ([`proto::MediumChannel`]) of a fleet over Zenoh (`etcnet run --loops
//! M --transport zenoh`): the Zenoh [`MediumLine`], [`GoReceiver`] and [`GoSender`].
//!
//! * The fleet's arbiter has one session, listening at its own endpoint ([`MediumSession::listen`]);
//!   every node of every loop opens a second session of its own, beside its loop's, connected
//!   to the arbiter only and listening nowhere ([`MediumSession::connect`]). So the medium's
//!   frames never ride on a loop's links, nor on their TCP connections.
//! * Keys below the loop's run id: `etcnet/<run>/medium_request` (observer to arbiter),
//!   `etcnet/<run>/medium_grant` (arbiter to observer), `etcnet/<run>/medium_go/<node>`
//!   (arbiter to each node: one key per node, so that the arbiter's matching status says that
//!   *that* node waits, as the loop's links do).

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::mpsc::{self, Receiver, Sender};
use std::time::{Duration, Instant};

use proto::{MediumChannel, NodeId};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::{Session, Wait};

use super::{EndPoint, Options, call, close_within, config, declare_matched, key};
use crate::Error;
use crate::medium::{GoReceiver, GoSender, MediumLine, no_go, recv_within};

/// A session for the medium's channels, closed (within its timeout) when its last user is dropped.
#[derive(Clone)]
pub struct MediumSession(Arc<Closing>);

struct Closing {
    session: Session,
    timeout: Duration,
}

impl Drop for Closing {
    fn drop(&mut self) {
        close_within(&self.session, self.timeout, "the medium");
    }
}

impl std::fmt::Debug for MediumSession {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MediumSession").field("zid", &self.0.session.zid()).finish()
    }
}

/// What the callbacks of a medium channel hand over.
enum Incoming {
    Frame(Vec<u8>),
    /// The publisher at this index got (true) or lost (false) its subscriber.
    Matching(usize, bool),
}

impl MediumSession {
    fn open(options: &Options, timeout: Duration) -> Result<Self, Error> {
        let session =
            zenoh::open(config(options, timeout)?).wait().map_err(call("opening the medium's session"))?;
        Ok(Self(Arc::new(Closing { session, timeout })))
    }

    /// The fleet's arbiter's session, listening at `endpoint`; a send that cannot be queued for
    /// `timeout` ends the session with that peer.
    pub fn listen(endpoint: EndPoint, timeout: Duration) -> Result<Self, Error> {
        Self::open(&Options { listen: vec![endpoint], ..Options::default() }, timeout)
    }

    /// A fleet loop's node's session, connected to the arbiter at `arbiter` (retried until it
    /// is there), listening nowhere.
    pub fn connect(arbiter: EndPoint, timeout: Duration) -> Result<Self, Error> {
        Self::open(&Options { connect: vec![arbiter], ..Options::default() }, timeout)
    }

    /// A publisher on `key` whose matching status goes to `tx` as [`Incoming::Matching`] `i`,
    /// and its status now.
    fn publisher(
        &self,
        key: String,
        i: usize,
        tx: &Sender<Incoming>,
    ) -> Result<(Publisher<'static>, bool), Error> {
        let tx = tx.clone();
        declare_matched(&self.0.session, &key, move |m| drop(tx.send(Incoming::Matching(i, m))))
    }

    /// A subscriber on `key` whose frames go to `tx`.
    fn subscriber(&self, key: String, tx: &Sender<Incoming>) -> Result<Subscriber<()>, Error> {
        let tx = tx.clone();
        self.0
            .session
            .declare_subscriber(key.clone())
            .callback(move |s| drop(tx.send(Incoming::Frame(s.payload().to_bytes().into_owned()))))
            .wait()
            .map_err(call(format!("declaring the subscriber {key}")))
    }

    /// The line of loop `run_id`: frames out on `out`, in on `input`.
    pub fn line(&self, run_id: &str, out: MediumChannel, input: MediumChannel) -> Result<Line, Error> {
        let (tx, rx) = mpsc::channel();
        let (out, matched) = self.publisher(key(run_id, out.service()), 0, &tx)?;
        let input = self.subscriber(key(run_id, input.service()), &tx)?;
        Ok(Line {
            ends: Ends { rx, queued: VecDeque::new(), matched: vec![matched] },
            out,
            _input: input,
            _session: self.clone(),
        })
    }

    /// Where `node` of loop `run_id` waits for the fleet's go. Its subscriber is declared at its
    /// first [`GoReceiver::wait`]: the arbiter, which gives the go once every node's is there,
    /// then gives it once every node has connected to its peers and waits, not before.
    pub fn go_wait(&self, run_id: &str, node: NodeId) -> GoWait {
        let (tx, rx) = mpsc::channel();
        GoWait {
            ends: Ends { rx, queued: VecDeque::new(), matched: Vec::new() },
            key: go_key(run_id, node),
            tx,
            input: None,
            session: self.clone(),
        }
    }

    /// The arbiter's end of loop `run_id`'s go, to each of its nodes.
    pub fn go_send(&self, run_id: &str) -> Result<GoSend, Error> {
        let (tx, rx) = mpsc::channel();
        let (mut outs, mut matched) = (Vec::new(), Vec::new());
        for (i, &node) in NodeId::ALL.iter().enumerate() {
            let (out, m) = self.publisher(go_key(run_id, node), i, &tx)?;
            outs.push(out);
            matched.push(m);
        }
        Ok(GoSend { ends: Ends { rx, queued: VecDeque::new(), matched }, outs, _session: self.clone() })
    }
}

/// `etcnet/<run>/medium_go/<node>`.
fn go_key(run_id: &str, node: NodeId) -> String {
    key(run_id, &format!("{}/{}", MediumChannel::Go.service(), node.name()))
}

/// What a medium channel's callbacks handed over: frames queued, its publishers' matching.
struct Ends {
    rx: Receiver<Incoming>,
    queued: VecDeque<Vec<u8>>,
    matched: Vec<bool>,
}

impl Ends {
    /// Takes in what arrives within `timeout`; false if nothing did.
    fn next(&mut self, timeout: Duration) -> bool {
        match self.rx.recv_timeout(timeout) {
            Ok(Incoming::Frame(frame)) => self.queued.push_back(frame),
            Ok(Incoming::Matching(i, m)) => self.matched[i] = m,
            Err(_) => return false,
        }
        true
    }

    /// Waits until at least `n` publishers match, at most `timeout`; `what` names the wait.
    fn matched(
        &mut self,
        n: usize,
        timeout: Duration,
        stop: &dyn Fn() -> bool,
        what: &str,
    ) -> Result<(), Error> {
        let until = Instant::now() + timeout;
        while self.matched.iter().filter(|&&m| m).count() < n {
            if stop() {
                return Err(Error::Stopped);
            }
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(Error::Medium(format!("{what} not there within {timeout:.1?}")));
            }
            self.next(left.min(Duration::from_millis(20)));
        }
        Ok(())
    }

    /// The next frame, waiting at most `timeout`.
    fn recv(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<Option<Vec<u8>>, Error> {
        recv_within(timeout, stop, |slice| {
            let until = Instant::now() + slice;
            loop {
                if let Some(frame) = self.queued.pop_front() {
                    return Ok(Some(frame));
                }
                let left = until.saturating_duration_since(Instant::now());
                if left.is_zero() || !self.next(left) {
                    return Ok(None);
                }
            }
        })
    }
}

/// A line of the medium over Zenoh: one publisher, one subscriber.
pub struct Line {
    ends: Ends,
    out: Publisher<'static>,
    _input: Subscriber<()>,
    /// Last, so that it is dropped last.
    _session: MediumSession,
}

impl MediumLine for Line {
    /// Waits until the other end's subscriber is there (frames come in as they are put).
    fn connect(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<(), Error> {
        let what = format!("the other end of the medium's line {}", self.out.key_expr());
        self.ends.matched(1, timeout, stop, &what)
    }

    fn send(&mut self, frame: &[u8]) -> Result<(), Error> {
        self.out.put(frame).wait().map_err(call(format!("sending on {}", self.out.key_expr())))
    }

    fn recv(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<Option<Vec<u8>>, Error> {
        self.ends.recv(timeout, stop)
    }
}

/// Where a node waits for the fleet's go over Zenoh.
pub struct GoWait {
    ends: Ends,
    key: String,
    tx: Sender<Incoming>,
    /// Declared at the first wait.
    input: Option<Subscriber<()>>,
    session: MediumSession,
}

impl GoReceiver for GoWait {
    fn wait(&mut self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<Vec<u8>, Error> {
        if self.input.is_none() {
            self.input = Some(self.session.subscriber(self.key.clone(), &self.tx)?);
        }
        self.ends.recv(timeout, stop)?.ok_or_else(|| no_go(timeout))
    }
}

/// The arbiter's end of a loop's go over Zenoh: a publisher per node.
pub struct GoSend {
    ends: Ends,
    outs: Vec<Publisher<'static>>,
    _session: MediumSession,
}

impl GoSender for GoSend {
    fn connect(&mut self, nodes: usize, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<(), Error> {
        let keys: Vec<String> = self.outs.iter().map(|o| o.key_expr().to_string()).collect();
        self.ends.matched(nodes, timeout, stop, &format!("the nodes waiting on {}", keys.join(", ")))
    }

    fn send(&mut self, frame: &[u8]) -> Result<(), Error> {
        for out in &self.outs {
            out.put(frame).wait().map_err(call(format!("sending on {}", out.key_expr())))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The arbiter's session on a free loopback port, and a node's connected to it.
    fn sessions() -> (MediumSession, MediumSession) {
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let at = || super::super::endpoint(&format!("tcp/127.0.0.1:{port}")).unwrap();
        let timeout = Duration::from_secs(1);
        (MediumSession::listen(at(), timeout).unwrap(), MediumSession::connect(at(), timeout).unwrap())
    }

    #[test]
    fn a_line_carries_frames_both_ways_and_the_go_waits_for_every_node() {
        let (arbiter, node) = sessions();
        let never = || false;
        let wait = Duration::from_secs(10);
        let mut ours = node.line("r1-l0", MediumChannel::Request, MediumChannel::Grant).unwrap();
        let mut theirs = arbiter.line("r1-l0", MediumChannel::Grant, MediumChannel::Request).unwrap();
        ours.connect(wait, &never).unwrap();
        theirs.connect(wait, &never).unwrap();
        ours.send(b"request").unwrap();
        assert_eq!(theirs.recv(wait, &never).unwrap().as_deref(), Some(&b"request"[..]));
        theirs.send(b"grant").unwrap();
        assert_eq!(ours.recv(wait, &never).unwrap().as_deref(), Some(&b"grant"[..]));
        assert_eq!(ours.recv(Duration::from_millis(50), &never).unwrap(), None, "nothing more was sent");
        // Another loop's line does not hear this one.
        let mut other = arbiter.line("r1-l1", MediumChannel::Grant, MediumChannel::Request).unwrap();
        ours.send(b"request").unwrap();
        assert_eq!(theirs.recv(wait, &never).unwrap().as_deref(), Some(&b"request"[..]));
        assert_eq!(other.recv(Duration::from_millis(50), &never).unwrap(), None);

        // A node is waited for once it waits, not once its end is made.
        let mut go = arbiter.go_send("r1-l0").unwrap();
        let made = node.go_wait("r1-l0", NodeId::Plant);
        let short = go.connect(1, Duration::from_millis(300), &never).unwrap_err().to_string();
        assert!(short.contains("medium_go/plant"), "{short}");
        let waiting: Vec<_> = std::iter::once(made)
            .chain(NodeId::ALL[1..].iter().map(|&n| node.go_wait("r1-l0", n)))
            .map(|mut w| std::thread::spawn(move || (w.wait(wait, &|| false), w)))
            .collect();
        go.connect(3, wait, &never).unwrap();
        go.send(b"go").unwrap();
        let mut waiting: Vec<GoWait> = waiting
            .into_iter()
            .map(|t| {
                let (got, w) = t.join().unwrap();
                assert_eq!(got.unwrap(), b"go");
                w
            })
            .collect();
        assert!(matches!(waiting[0].wait(Duration::from_millis(50), &|| true), Err(Error::Stopped)));
    }
}
