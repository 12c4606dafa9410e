//! The transport crate's integration tests, in one binary: the tests of each backend are
//! compiled with its cargo feature (`cargo test -p transport --features iceoryx2,zenoh`).

mod endpoint;
#[cfg(feature = "iceoryx2")]
mod iox2;
#[cfg(feature = "iceoryx2")]
mod monitor;
#[cfg(feature = "zenoh")]
mod zenoh;
