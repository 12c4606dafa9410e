//! The logging of every etcnet process (the nodes and the command): to stderr, filtered by
//! `RUST_LOG` (else `default`) and by [`transport::kept_in_logs`], coloured only on a terminal;
//! iceoryx2's own console logging limited as [`transport::quiet_iceoryx_logs`] says.

use std::io::IsTerminal;

use tracing_subscriber::prelude::*;

/// Installs the logging, unless this process already has some.
pub fn init(default: &str) {
    transport::quiet_iceoryx_logs();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let stderr = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_target(false)
        // A node's logs go to the launcher through a pipe; if it is gone, the process must still
        // end cleanly rather than panic on "failed printing to stderr".
        .log_internal_errors(false);
    let _ = tracing_subscriber::registry()
        .with(filter)
        .with(tracing_subscriber::filter::filter_fn(transport::kept_in_logs))
        .with(stderr)
        .try_init();
}
