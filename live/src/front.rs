//! The view's address: the page (static files built into the binary, and what the view is)
//! over plain HTTP, and every WebSocket upgrade handed on to the Foxglove server on its own
//! loopback port: the client's bytes as they are, the server's frames through the client's
//! outbox, which counts what the client loses ([`crate::outbox`]). A request's head is read up to [`MAX_HEAD`] bytes within
//! [`HEAD_TIMEOUT`]; at most [`MAX_CONNECTIONS`] connections are served at once.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::Semaphore;

use crate::outbox::{Clients, relay};

/// A request's head (request line and headers) is at most this long.
pub const MAX_HEAD: usize = 16 * 1024;
/// A client has this long to send a request's head.
pub const HEAD_TIMEOUT: Duration = Duration::from_secs(10);
/// Connections served at once; more wait to be accepted.
pub const MAX_CONNECTIONS: usize = 64;

/// The page's files, built into the binary (`assets/live/`; uPlot is vendored there with its
/// licence).
const FILES: &[(&str, &str, &[u8])] = &[
    ("/", "text/html; charset=utf-8", include_bytes!("../../assets/live/index.html")),
    ("/app.js", "text/javascript; charset=utf-8", include_bytes!("../../assets/live/app.js")),
    (
        "/uPlot.iife.min.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../assets/live/uPlot.iife.min.js"),
    ),
    ("/uPlot.min.css", "text/css; charset=utf-8", include_bytes!("../../assets/live/uPlot.min.css")),
    ("/foxglove-layout.json", "application/json", include_bytes!("../../assets/foxglove-layout.json")),
];

/// What the page is to show: `/view.json` (live, or a recording) and, for a recording, its
/// messages as `/recording.json`.
#[derive(Debug, Clone)]
pub struct Page {
    pub view: Vec<u8>,
    pub recording: Option<Vec<u8>>,
}

/// Serves `listener` until the runtime stops, handing WebSocket upgrades to `inner`, each
/// client's counts in `clients`.
pub async fn serve(listener: TcpListener, inner: SocketAddr, page: Arc<Page>, clients: Arc<Clients>) {
    let slots = Arc::new(Semaphore::new(MAX_CONNECTIONS));
    loop {
        let Ok(permit) = slots.clone().acquire_owned().await else { return };
        let Ok((stream, peer)) = listener.accept().await else { continue };
        let (page, clients) = (page.clone(), clients.clone());
        tokio::spawn(async move {
            if let Err(e) = connection(stream, inner, &page, (&clients, peer)).await {
                tracing::debug!("live view connection: {e}");
            }
            drop(permit);
        });
    }
}

async fn connection(
    mut stream: TcpStream,
    inner: SocketAddr,
    page: &Page,
    (clients, peer): (&Clients, SocketAddr),
) -> std::io::Result<()> {
    let head = match tokio::time::timeout(HEAD_TIMEOUT, read_head(&mut stream)).await {
        Ok(head) => head?,
        Err(_) => return respond(&mut stream, "408 Request Timeout", "text/plain", b"request timeout").await,
    };
    let Some(head) = head else {
        return respond(&mut stream, "431 Request Header Fields Too Large", "text/plain", b"head too long")
            .await;
    };
    let text = String::from_utf8_lossy(&head);
    let mut lines = text.split("\r\n");
    let mut request = lines.next().unwrap_or_default().split(' ');
    let (method, target) = (request.next().unwrap_or_default(), request.next().unwrap_or_default());
    let upgrade = lines.any(|l| {
        l.split_once(':').is_some_and(|(k, v)| {
            k.trim().eq_ignore_ascii_case("upgrade") && v.trim().eq_ignore_ascii_case("websocket")
        })
    });
    if upgrade {
        let (head, legacy) = subprotocol(&text);
        let mut server = TcpStream::connect(inner).await?;
        server.set_nodelay(true)?;
        stream.set_nodelay(true)?;
        server.write_all(head.as_bytes()).await?;
        // The server's answer, then its frames from the first on: the outbox splits them.
        let Some(answer) = read_head(&mut server).await? else {
            return Err(std::io::ErrorKind::InvalidData.into());
        };
        let answer = String::from_utf8_lossy(&answer);
        let answer = if legacy { answer.replace(SDK, LEGACY) } else { answer.into_owned() };
        stream.write_all(answer.as_bytes()).await?;
        return relay(stream, server, clients.join(peer)).await;
    }
    if method != "GET" {
        return respond(&mut stream, "405 Method Not Allowed", "text/plain", b"GET only").await;
    }
    let path = target.split('?').next().unwrap_or_default();
    let found = match path {
        "/view.json" => Some(("application/json", page.view.as_slice())),
        "/recording.json" => page.recording.as_deref().map(|r| ("application/json", r)),
        _ => FILES.iter().find(|(p, ..)| *p == path).map(|(_, t, b)| (*t, *b)),
    };
    match found {
        Some((kind, body)) => respond(&mut stream, "200 OK", kind, body).await,
        None => respond(&mut stream, "404 Not Found", "text/plain", b"not found").await,
    }
}

/// The subprotocol of the `foxglove` crate's server.
const SDK: &str = "foxglove.sdk.v1";
/// The same protocol's older name, which Lichtblick and the `@foxglove/ws-protocol` client
/// offer.
const LEGACY: &str = "foxglove.websocket.v1";

/// An upgrade request's head for the server: a client that offers only [`LEGACY`] is offered
/// as [`SDK`] (then `true`: the answer is renamed back).
fn subprotocol(head: &str) -> (String, bool) {
    let mut legacy = false;
    let lines: Vec<String> = head
        .split("\r\n")
        .map(|l| match l.split_once(':') {
            Some((k, v)) if k.trim().eq_ignore_ascii_case("sec-websocket-protocol") => {
                let offered: Vec<&str> = v.split(',').map(str::trim).collect();
                if offered.contains(&LEGACY) && !offered.iter().any(|o| o.starts_with("foxglove.sdk.")) {
                    legacy = true;
                    format!("{k}: {SDK}")
                } else {
                    l.to_string()
                }
            }
            _ => l.to_string(),
        })
        .collect();
    (lines.join("\r\n"), legacy)
}

/// The request's head up to and with its blank line; `None` if longer than [`MAX_HEAD`]. What a
/// client sends after the head (nothing, for a GET or an upgrade) is not read.
async fn read_head(stream: &mut TcpStream) -> std::io::Result<Option<Vec<u8>>> {
    let mut head = Vec::with_capacity(1024);
    let mut byte = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") {
        if head.len() >= MAX_HEAD {
            return Ok(None);
        }
        if stream.read(&mut byte).await? == 0 {
            return Err(std::io::ErrorKind::UnexpectedEof.into());
        }
        head.push(byte[0]);
    }
    Ok(Some(head))
}

async fn respond(stream: &mut TcpStream, status: &str, kind: &str, body: &[u8]) -> std::io::Result<()> {
    let head = format!(
        "HTTP/1.1 {status}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n",
        body.len()
    );
    stream.write_all(head.as_bytes()).await?;
    stream.write_all(body).await?;
    stream.shutdown().await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_older_subprotocol_is_offered_under_the_new_name_and_nothing_else_changes() {
        let head = "GET / HTTP/1.1\r\nHost: x\r\nSec-WebSocket-Protocol: foxglove.websocket.v1\r\n\r\n";
        let (out, legacy) = subprotocol(head);
        assert!(legacy);
        assert_eq!(out, head.replace(LEGACY, SDK));
        for offered in ["foxglove.sdk.v1", "foxglove.websocket.v1, foxglove.sdk.v1.1", "other"] {
            let head = format!("GET / HTTP/1.1\r\nsec-websocket-protocol: {offered}\r\n\r\n");
            assert_eq!(subprotocol(&head), (head.clone(), false), "{offered}");
        }
    }
}
