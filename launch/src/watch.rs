//! A watcher of a run (`etcnet run --live`): something that attaches to the run's channels
//! read-only once its nodes are up, before their first frame, and detaches before the run's
//! files are removed. The launcher starts a watched run's nodes with `etcnet node --go`: they
//! begin at the watcher's go, which [`Watch::attach`] gives once it has attached.

use std::time::Duration;

/// What the launcher asks of a run's watcher.
pub trait Watch: std::fmt::Debug + Send + Sync {
    /// Attaches to every channel of run `run_id` (its nodes are up and wait for the go), then
    /// gives the go; within `timeout`. Blocks until done.
    fn attach(&self, run_id: &str, timeout: Duration) -> anyhow::Result<()>;
    /// The run's nodes have ended (or it could not start): lets go of the run's channels.
    fn detach(&self);
}
