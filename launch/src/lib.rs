//! etcnet as processes: one node as its own process ([`node`], the shell around a node's state
//! machine), the launcher of a run's three nodes ([`launcher`]) where its [`network`] puts them
//! (this host, or network namespaces: [`netns`]), credentials for mutual TLS ([`certs`]),
//! real-time knobs ([`rt`]), the processes' logging ([`log`]), the clock checks of a real-time run ([`clocks`]), the nodes' row streams and reports ([`stream`], [`reports`]), many
//! loops as processes ([`fleet`]), a live run's channels ([`live`]), clean stops on a signal
//! ([`stop`]) and the transport against its limit ([`bench`]).

pub mod bench;
pub mod certs;
pub mod clocks;
pub mod fleet;
pub mod launcher;
pub mod live;
pub mod log;
pub mod netns;
pub mod network;
pub mod node;
pub mod pace;
pub mod reports;
pub mod rt;
pub mod stop;
pub mod stream;
pub mod watch;

pub use launcher::{LaunchOptions, Launched, fresh_run_id, launch};
pub use pace::PaceArgs;

/// Whether this build has the Zenoh transport (cargo feature `zenoh`).
pub const ZENOH: bool = cfg!(feature = "zenoh");

/// What a command that needs Zenoh says in a build without it.
pub const NO_ZENOH: &str = "the Zenoh transport is not in this build: rebuild etcnet with the cargo feature `zenoh` (cargo run --release --features zenoh -- ...)";
