//! [`Live`]: the Foxglove WebSocket server of a view and the page beside it, on one address.
//!
//! The `foxglove` crate's server listens on a port of its own on the loopback, which nobody is
//! told; the view's address is [`crate::front`]'s, which serves the page and hands every
//! WebSocket upgrade on to it. Every client has an outbox of [`crate::outbox::OUTBOX`] frames in
//! the front: a client that does not keep up loses the oldest data messages, counted for it
//! ([`Live::clients`]), and nothing ever waits for it. The crate's own outbox of [`BACKLOG`]
//! messages behind it, which loses messages uncounted, is emptied by the front as fast as the
//! server fills it: the server and the front run at the nodes' priority (they only move bytes),
//! while the publisher that fills them runs under SCHED_IDLE.

use std::collections::HashSet;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result};
use foxglove::websocket::{Capability, ChannelView, Client, ServerListener, Status};
use foxglove::{
    ChannelId, Context, PartialMetadata, RawChannel, Schema, WebSocketServer, WebSocketServerHandle,
};
use proto::Clock;

use crate::feed::{ClientSeen, Out, Topic};
use crate::front::{self, Page};
use crate::outbox::Clients;

/// Messages a client's outbox holds before it loses the oldest.
pub const BACKLOG: usize = 16_384;
/// A viewer that has subscribed to some channels, and to no new one for this long, is ready
/// (Foxglove subscribes only to what its panels show).
const SETTLE: Duration = Duration::from_millis(500);

/// Which channels some client has subscribed to, and when the last subscription came.
#[derive(Debug, Default)]
struct Subscriptions {
    ids: Mutex<(HashSet<ChannelId>, Option<Instant>)>,
}

impl ServerListener for Subscriptions {
    fn on_subscribe(&self, _client: Client, channel: ChannelView) {
        if let Ok(mut s) = self.ids.lock() {
            s.0.insert(channel.id());
            s.1 = Some(Instant::now());
        }
    }
}

/// A view's server, running until dropped.
pub struct Live {
    runtime: tokio::runtime::Runtime,
    server: Option<WebSocketServerHandle>,
    /// The channels' context: they close when it is dropped.
    _context: Arc<Context>,
    channels: Vec<Arc<RawChannel>>,
    subscriptions: Arc<Subscriptions>,
    clients: Arc<Clients>,
    clock: Clock,
    addr: SocketAddr,
}

impl std::fmt::Debug for Live {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Live").field("addr", &self.addr).field("clock", &self.clock).finish_non_exhaustive()
    }
}

/// What [`Live::start`] could not do: listen on the address (the flag's fault) or start at all.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error("cannot listen on {addr}: {source}")]
    Listen { addr: SocketAddr, source: std::io::Error },
    #[error(transparent)]
    Other(#[from] anyhow::Error),
}

impl Live {
    /// Listens on `addr` for the page and for Foxglove clients, with `topics` advertised (their
    /// messages are JSON with a JSON Schema) and, in lock-step, the simulated time.
    pub fn start(addr: SocketAddr, topics: &[Topic], clock: Clock, page: Page) -> Result<Self, StartError> {
        let listener =
            std::net::TcpListener::bind(addr).map_err(|source| StartError::Listen { addr, source })?;
        let addr = listener.local_addr().map_err(|source| StartError::Listen { addr, source })?;
        listener.set_nonblocking(true).context("the listener")?;
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("etcnet-live")
            .enable_all()
            .build()
            .context("the live server's runtime")?;
        let context = Context::new();
        let channels = topics
            .iter()
            .map(|t| {
                let schema = Schema::new(t.name.clone(), "jsonschema", t.schema.to_string().into_bytes());
                context.channel_builder(t.name.clone()).message_encoding("json").schema(schema).build_raw()
            })
            .collect::<Result<Vec<_>, _>>()
            .context("the live topics")?;
        let subscriptions = Arc::new(Subscriptions::default());
        let mut capabilities = Vec::new();
        if clock == Clock::Lockstep {
            capabilities.push(Capability::Time);
        }
        let server = WebSocketServer::new()
            .name("etcnet")
            .context(&context)
            .bind("127.0.0.1", 0)
            .capabilities(capabilities)
            .message_backlog_size(BACKLOG)
            .listener(subscriptions.clone() as Arc<dyn ServerListener>);
        let server = runtime.block_on(server.start()).context("the Foxglove server")?;
        let inner = SocketAddr::from(([127, 0, 0, 1], server.port()));
        let _guard = runtime.enter();
        let listener = tokio::net::TcpListener::from_std(listener).context("the listener")?;
        let clients = Arc::new(Clients::default());
        runtime.spawn(front::serve(listener, inner, Arc::new(page), clients.clone()));
        let server = Some(server);
        Ok(Self { runtime, server, _context: context, channels, subscriptions, clients, clock, addr })
    }

    /// Where the view listens.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Viewers connected now.
    pub fn viewers(&self) -> usize {
        self.server.as_ref().map_or(0, |s| s.client_count())
    }

    /// Each viewer (those connected, and those gone that lost messages) and the messages it
    /// lost.
    pub fn clients(&self) -> Vec<ClientSeen> {
        self.clients.seen()
    }

    /// Waits up to `timeout` for a first viewer to subscribe: to every channel, or to some
    /// and then to none for a moment. Whether one did.
    pub fn wait_for_viewer(&self, timeout: Duration) -> bool {
        let until = Instant::now() + timeout;
        let all = self.channels.len();
        loop {
            let ready = self.subscriptions.ids.lock().is_ok_and(|s| {
                s.0.len() >= all || s.1.is_some_and(|at| !s.0.is_empty() && at.elapsed() >= SETTLE)
            });
            if ready {
                return true;
            }
            if Instant::now() >= until {
                return false;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Whether some viewer subscribes to topic `topic` (an index into the view's topics).
    pub fn wanted(&self, topic: usize) -> bool {
        self.channels.get(topic).is_some_and(|c| c.has_sinks())
    }

    /// Waits, at most `max`, for the viewers that read but are behind
    /// ([`crate::outbox::Clients::wait_for_readers`]).
    pub fn wait_for_readers(&self, max: Duration) {
        self.clients.wait_for_readers(max);
    }

    /// Sends `out` to every viewer subscribed to its topic (never waits).
    pub fn publish(&self, out: &Out) {
        if let Some(c) = self.channels.get(out.topic) {
            c.log_with_meta(&out.data, PartialMetadata::with_log_time(out.log_time));
        }
    }

    /// Lock-step: the simulated time, `ns` since step 0.
    pub fn time(&self, ns: u64) {
        if let (Clock::Lockstep, Some(s)) = (self.clock, &self.server) {
            s.broadcast_time(ns);
        }
    }

    /// A status message to every viewer.
    pub fn status(&self, status: Status) {
        if let Some(s) = &self.server {
            s.publish_status(status);
        }
    }

    /// Waits until no viewer is connected, for at most `hold`.
    pub fn linger(&self, hold: Duration) {
        let until = Instant::now() + hold;
        while self.viewers() > 0 && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Live {
    fn drop(&mut self) {
        if let Some(s) = self.server.take() {
            self.runtime.block_on(async move { s.stop().wait().await });
        }
    }
}
