//! The integration tests, one binary: each module spawns the real `etcnet` processes (or runs
//! the in-process crate) and checks what a user sees. The tests of the Zenoh transport need the
//! cargo feature `zenoh` (`cargo test --workspace --all-features`); those that make network
//! namespaces need root. The allocation tests have binaries of their own (`tests/alloc.rs`,
//! `tests/memory.rs`): each counts allocations with its own global allocator.

mod bench;
mod cli;
mod clocks;
mod common;
mod delay;
mod fleet;
mod fleet_processes;
mod hostile;
#[cfg(feature = "zenoh")]
mod hosts;
mod links;
mod live;
mod nodes;
mod plot;
mod processes;
mod promises;
mod record;
mod signals;
mod sim;
mod sweep;
mod wire;
#[cfg(feature = "zenoh")]
mod zenoh;
