//! Watching a run: its frames, its simulated time and its metrics over the Foxglove WebSocket
//! protocol ([`server`], the `foxglove` crate), with the recording's topics and JSON Schemas, so
//! that a layout made for recordings works live; and a page of its own on the same address
//! ([`front`], the files in `assets/live/`), for a run as it goes or a recording
//! (`etcnet view FILE.mcap`, [`file`]). [`feed`] is the sans-I/O core; [`watcher`] takes a
//! run's frames off its iceoryx2 channels read-only.

pub mod feed;
pub mod file;
pub mod front;
pub mod outbox;
pub mod server;
pub mod watcher;

pub use feed::Feed;
pub use front::Page;
pub use server::{Live, StartError};
pub use watcher::Watcher;

/// The address a view listens on unless told otherwise.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// `/view.json`: what the page shows.
pub fn view_json(mode: &str, title: &str, scenario: &proto::Scenario, clock: proto::Clock) -> Vec<u8> {
    serde_json::json!({
        "mode": mode,
        "title": title,
        "clock": record::file::clock_name(clock),
        "ts": scenario.ts,
        "steps": scenario.steps,
        "n": scenario.n,
    })
    .to_string()
    .into_bytes()
}
