//! A viewer's outbox in the front ([`crate::front`]): the Foxglove server's WebSocket frames to
//! one client, taken off the server's socket as they come and held, at most [`OUTBOX`] of them,
//! until the client reads them. A client that does not keep up loses the oldest data message
//! (a whole unfragmented `messageData` or `time` frame; never a control or text frame), and the
//! loss is counted for that client ([`ClientStat`], `/metrics` `clients`): the server's own
//! outbox never fills, so it never drops uncounted. The view's publisher waits for a client that
//! reads but is behind ([`Clients::wait_for_readers`]), never for one that does not read. Sans
//! I/O but for [`relay`].

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::sync::Notify;

use crate::feed::ClientSeen;

/// Frames a client's outbox holds before it loses the oldest data message.
pub const OUTBOX: usize = 16_384;
/// A client that reads with more than this many frames in its outbox is waited for.
pub const BEHIND: usize = OUTBOX / 2;
/// A client behind that takes nothing for this long is stuck: not waited for until it takes
/// something.
pub const STUCK: Duration = Duration::from_millis(250);
/// A frame from the server longer than this ends the connection (the view's are far shorter).
pub const MAX_FRAME: u64 = 64 << 20;
/// Clients remembered: those connected, then those gone that lost messages, the newest first.
pub const MAX_CLIENTS: usize = 1024;

/// One frame of the server's: its bytes, and whether it may be dropped.
#[derive(Debug)]
struct Frame {
    bytes: Vec<u8>,
    data: bool,
}

/// The bounded queue of one client's frames.
#[derive(Debug)]
pub struct Outbox {
    queue: VecDeque<Frame>,
    cap: usize,
    dropped: u64,
}

/// The outbox is full of frames that may not be dropped: the client is closed.
#[derive(Debug, PartialEq)]
pub struct Full;

impl Outbox {
    pub fn new(cap: usize) -> Self {
        Self { queue: VecDeque::new(), cap: cap.max(1), dropped: 0 }
    }

    /// Queues `bytes` (a whole frame; `data`: one that may be dropped), losing the oldest data
    /// frame if full.
    pub fn push(&mut self, bytes: Vec<u8>, data: bool) -> Result<(), Full> {
        if self.queue.len() >= self.cap {
            let oldest = self.queue.iter().position(|f| f.data).ok_or(Full)?;
            self.queue.remove(oldest);
            self.dropped += 1;
        }
        self.queue.push_back(Frame { bytes, data });
        Ok(())
    }

    pub fn pop(&mut self) -> Option<Vec<u8>> {
        self.queue.pop_front().map(|f| f.bytes)
    }

    /// Frames held.
    pub fn len(&self) -> usize {
        self.queue.len()
    }

    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }

    /// Data frames lost so far.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// Splits the server's byte stream into whole WebSocket frames (RFC 6455 section 5.2).
#[derive(Debug, Default)]
pub struct Frames {
    buf: Vec<u8>,
}

/// A frame's header that cannot be: the connection ends.
#[derive(Debug, PartialEq)]
pub struct Malformed;

impl Frames {
    pub fn feed(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// The next whole frame and whether it is a data message that may be dropped: a final,
    /// unfragmented binary frame whose first byte is the protocol's `messageData` (1) or `time`
    /// (2) opcode.
    pub fn next_frame(&mut self) -> Result<Option<(Vec<u8>, bool)>, Malformed> {
        let b = &self.buf;
        if b.len() < 2 {
            return Ok(None);
        }
        let (fin, opcode, masked) = (b[0] & 0x80 != 0, b[0] & 0x0f, b[1] & 0x80 != 0);
        let (len, mut at) = match b[1] & 0x7f {
            126 if b.len() >= 4 => (u64::from(u16::from_be_bytes([b[2], b[3]])), 4),
            127 if b.len() >= 10 => (u64::from_be_bytes(b[2..10].try_into().expect("8 bytes")), 10),
            126 | 127 => return Ok(None),
            n => (u64::from(n), 2),
        };
        if len > MAX_FRAME {
            return Err(Malformed);
        }
        let mask = masked.then(|| b.get(at..at + 4).map(|m| m[0]));
        if masked {
            at += 4;
        }
        let end = at + len as usize;
        if b.len() < end {
            return Ok(None);
        }
        let first = b.get(at).map(|&p| p ^ mask.flatten().unwrap_or(0));
        let data = fin && opcode == 2 && matches!(first, Some(1 | 2));
        let frame: Vec<u8> = self.buf.drain(..end).collect();
        Ok(Some((frame, data)))
    }
}

/// One client of the view: where from, whether it is still connected, what it lost, what its
/// outbox holds and what it has taken.
#[derive(Debug)]
pub struct ClientStat {
    pub addr: SocketAddr,
    pub open: AtomicBool,
    pub dropped: AtomicU64,
    pub queued: AtomicUsize,
    pub written: AtomicU64,
    /// Behind and took nothing for [`STUCK`]: not waited for until it takes something.
    pub stuck: AtomicBool,
}

impl ClientStat {
    fn new(addr: SocketAddr) -> Self {
        Self {
            addr,
            open: AtomicBool::new(true),
            dropped: AtomicU64::new(0),
            queued: AtomicUsize::new(0),
            written: AtomicU64::new(0),
            stuck: AtomicBool::new(false),
        }
    }

    /// Connected, not stuck, and more than [`BEHIND`] frames behind.
    fn behind(&self) -> bool {
        self.open.load(Ordering::Relaxed)
            && !self.stuck.load(Ordering::Relaxed)
            && self.queued.load(Ordering::Relaxed) > BEHIND
    }
}

/// The view's clients, as [`crate::Live::clients`] reports them.
#[derive(Debug, Default)]
pub struct Clients {
    list: Mutex<Vec<Arc<ClientStat>>>,
}

impl Clients {
    /// A new client from `addr`; the list forgets gone clients that lost nothing, then the
    /// oldest gone, beyond [`MAX_CLIENTS`].
    pub fn join(&self, addr: SocketAddr) -> Arc<ClientStat> {
        let stat = Arc::new(ClientStat::new(addr));
        if let Ok(mut list) = self.list.lock() {
            list.retain(|c| c.open.load(Ordering::Relaxed) || c.dropped.load(Ordering::Relaxed) > 0);
            while list.len() >= MAX_CLIENTS {
                let Some(gone) = list.iter().position(|c| !c.open.load(Ordering::Relaxed)) else { break };
                list.remove(gone);
            }
            list.push(stat.clone());
        }
        stat
    }

    /// Waits, at most `max`, while a client that reads is more than [`BEHIND`] frames behind: the
    /// view then makes messages no faster than its readers take them. A client behind that
    /// takes nothing for [`STUCK`] is stuck and no longer waited for (it loses messages, counted)
    /// until it takes something.
    pub fn wait_for_readers(&self, max: Duration) {
        let started = Instant::now();
        let behind = || -> Vec<(Arc<ClientStat>, u64, Instant)> {
            let list = self.list.lock().map(|l| l.clone()).unwrap_or_default();
            let now = Instant::now();
            list.into_iter()
                .filter(|c| c.behind())
                .map(|c| (c.clone(), c.written.load(Ordering::Relaxed), now))
                .collect()
        };
        let mut waiting = behind();
        while !waiting.is_empty() && started.elapsed() < max {
            std::thread::sleep(PACE);
            waiting.retain_mut(|(c, before, since)| {
                let now = c.written.load(Ordering::Relaxed);
                if now != *before {
                    (*before, *since) = (now, Instant::now());
                } else if since.elapsed() >= STUCK {
                    c.stuck.store(true, Ordering::Relaxed);
                }
                c.behind()
            });
        }
    }

    /// Each client still remembered and the messages it lost.
    pub fn seen(&self) -> Vec<ClientSeen> {
        let list = self.list.lock().map(|l| l.clone()).unwrap_or_default();
        list.iter()
            .map(|c| ClientSeen { addr: c.addr.to_string(), dropped: c.dropped.load(Ordering::Relaxed) })
            .collect()
    }
}

/// The most a relay writes to its client at once (then it takes what came meanwhile).
pub const WRITE: usize = 64 * 1024;
/// How long [`Clients::wait_for_readers`] sleeps between its looks.
pub const PACE: Duration = Duration::from_millis(1);

/// Relays a WebSocket connection between `client` and the Foxglove `server` once upgraded:
/// the client's bytes as they are, the server's frames through the client's [`Outbox`]. Ends
/// when either side closes.
pub async fn relay(client: TcpStream, server: TcpStream, stat: Arc<ClientStat>) -> std::io::Result<()> {
    let (mut client_r, mut client_w) = client.into_split();
    let (mut server_r, mut server_w) = server.into_split();
    let outbox = Mutex::new(Outbox::new(OUTBOX));
    let (ready, closed) = (Notify::new(), AtomicBool::new(false));
    let bad = |what: &str| std::io::Error::new(std::io::ErrorKind::InvalidData, what.to_string());
    let take = async {
        let (mut frames, mut buf) = (Frames::default(), vec![0u8; 64 * 1024]);
        loop {
            let n = server_r.read(&mut buf).await?;
            if n == 0 {
                break;
            }
            frames.feed(&buf[..n]);
            while let Some((frame, data)) = frames.next_frame().map_err(|_| bad("a frame from the server"))? {
                let mut o = outbox.lock().map_err(|_| bad("the outbox"))?;
                o.push(frame, data).map_err(|_| bad("the client's outbox is full of control frames"))?;
                stat.dropped.store(o.dropped(), Ordering::Relaxed);
                stat.queued.store(o.len(), Ordering::Relaxed);
            }
            ready.notify_one();
        }
        closed.store(true, Ordering::Release);
        ready.notify_one();
        Ok::<_, std::io::Error>(())
    };
    // What the outbox holds goes out in one write, up to [`WRITE`] bytes: one system call for
    // many frames, not one a frame.
    let give = async {
        let mut out = Vec::with_capacity(WRITE);
        loop {
            out.clear();
            let mut frames = 0u64;
            {
                let mut o = outbox.lock().map_err(|_| bad("the outbox"))?;
                while out.len() < WRITE {
                    let Some(frame) = o.pop() else { break };
                    out.extend_from_slice(&frame);
                    frames += 1;
                }
                stat.queued.store(o.len(), Ordering::Relaxed);
            }
            match out.is_empty() {
                false => {
                    client_w.write_all(&out).await?;
                    stat.written.fetch_add(frames, Ordering::Relaxed);
                    stat.stuck.store(false, Ordering::Relaxed);
                }
                true if closed.load(Ordering::Acquire) => return client_w.shutdown().await,
                true => ready.notified().await,
            }
        }
    };
    let result = tokio::select! {
        r = tokio::io::copy(&mut client_r, &mut server_w) => r.map(drop),
        r = async { tokio::try_join!(take, give) } => r.map(drop),
    };
    stat.open.store(false, Ordering::Relaxed);
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn readers_behind_are_waited_for_and_one_that_takes_nothing_is_not() {
        let clients = Clients::default();
        let stuck = clients.join("127.0.0.1:1".parse().unwrap());
        let gone = clients.join("127.0.0.1:2".parse().unwrap());
        gone.open.store(false, Ordering::Relaxed);
        gone.queued.store(OUTBOX, Ordering::Relaxed);
        let fine = clients.join("127.0.0.1:3".parse().unwrap());
        fine.queued.store(BEHIND, Ordering::Relaxed);
        stuck.queued.store(BEHIND + 1, Ordering::Relaxed);
        // The one behind takes nothing: after STUCK it is stuck, and the wait is over long
        // before its bound.
        let started = Instant::now();
        clients.wait_for_readers(Duration::from_secs(600));
        assert!(stuck.stuck.load(Ordering::Relaxed));
        assert!(started.elapsed() >= STUCK && started.elapsed() < Duration::from_secs(600));
        assert!(!fine.stuck.load(Ordering::Relaxed) && !gone.stuck.load(Ordering::Relaxed));
        // Not waited for again while stuck.
        assert!(!stuck.behind());
        // Taking something makes it a reader again (the relay clears the mark as it writes).
        stuck.stuck.store(false, Ordering::Relaxed);
        assert!(stuck.behind());
    }

    #[test]
    fn a_reader_behind_that_takes_is_waited_for_until_it_is_not_behind() {
        let clients = Clients::default();
        let reader = clients.join("127.0.0.1:1".parse().unwrap());
        reader.queued.store(BEHIND + 3000, Ordering::Relaxed);
        let taking = {
            let reader = reader.clone();
            std::thread::spawn(move || {
                // Takes a frame every 0.1 ms, for longer than STUCK, until it is no longer behind.
                for left in (BEHIND - 1..BEHIND + 3000).rev() {
                    reader.queued.store(left, Ordering::Relaxed);
                    reader.written.fetch_add(1, Ordering::Relaxed);
                    std::thread::sleep(Duration::from_micros(100));
                }
            })
        };
        clients.wait_for_readers(Duration::from_secs(600));
        assert!(
            reader.queued.load(Ordering::Relaxed) <= BEHIND,
            "the wait ended while the reader was behind"
        );
        assert!(!reader.stuck.load(Ordering::Relaxed));
        taking.join().unwrap();
    }

    fn frame(opcode: u8, fin: bool, payload: &[u8]) -> Vec<u8> {
        let mut f = vec![if fin { 0x80 } else { 0 } | opcode];
        match payload.len() {
            n if n < 126 => f.push(n as u8),
            n if n < 65_536 => {
                f.push(126);
                f.extend_from_slice(&(n as u16).to_be_bytes());
            }
            n => {
                f.push(127);
                f.extend_from_slice(&(n as u64).to_be_bytes());
            }
        }
        f.extend_from_slice(payload);
        f
    }

    #[test]
    fn frames_are_split_whole_and_only_binary_message_data_and_time_may_be_dropped() {
        let big = vec![1u8; 70_000];
        let cases = [
            (frame(2, true, &[1, 9, 9]), true),
            (frame(2, true, &[2, 0]), true),
            (frame(2, true, &big), true),
            (frame(2, true, &[4, 0]), false),
            (frame(1, true, br#"{"op":"status"}"#), false),
            (frame(2, false, &[1, 0]), false),
            (frame(9, true, &[]), false),
        ];
        let stream: Vec<u8> = cases.iter().flat_map(|(f, _)| f.clone()).collect();
        let mut frames = Frames::default();
        let mut got = Vec::new();
        // Fed a few bytes at a time: a frame comes out only when it is whole.
        for chunk in stream.chunks(7) {
            frames.feed(chunk);
            while let Some(f) = frames.next_frame().unwrap() {
                got.push(f);
            }
        }
        assert_eq!(got, cases.to_vec());
        let mut frames = Frames::default();
        frames.feed(&[0x82, 127]);
        frames.feed(&u64::MAX.to_be_bytes());
        assert_eq!(frames.next_frame(), Err(Malformed));
    }

    #[test]
    fn a_full_outbox_loses_its_oldest_data_frame_counted_and_keeps_control_frames() {
        let mut o = Outbox::new(3);
        o.push(b"status".to_vec(), false).unwrap();
        for i in 0..5u8 {
            o.push(vec![i], true).unwrap();
        }
        assert_eq!(o.dropped(), 3);
        assert_eq!(
            [o.pop(), o.pop(), o.pop(), o.pop()],
            [Some(b"status".to_vec()), Some(vec![3]), Some(vec![4]), None]
        );
        let mut o = Outbox::new(1);
        o.push(b"advertise".to_vec(), false).unwrap();
        assert_eq!(o.push(b"status".to_vec(), false), Err(Full));
    }

    #[test]
    fn gone_clients_that_lost_nothing_are_forgotten() {
        let clients = Clients::default();
        let (a, b) =
            (clients.join("127.0.0.1:1".parse().unwrap()), clients.join("127.0.0.1:2".parse().unwrap()));
        a.dropped.store(5, Ordering::Relaxed);
        a.open.store(false, Ordering::Relaxed);
        b.open.store(false, Ordering::Relaxed);
        clients.join("127.0.0.1:3".parse().unwrap());
        let seen: Vec<(String, u64)> = clients.seen().into_iter().map(|c| (c.addr, c.dropped)).collect();
        assert_eq!(seen, [("127.0.0.1:1".into(), 5), ("127.0.0.1:3".into(), 0)]);
    }
}
