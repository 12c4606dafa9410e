//! The pace flags that `etcnet run` and `etcnet node` both take, as one shape
//! ([`launch::PaceArgs`] is what they become).

use clap::Args;
use launch::PaceArgs;
use launch::pace::parse_clock_offset;
use launch::rt::{Cpus, Knobs, parse_cpus};
use proto::{Clock, NodeId};
use transport::Wait;

/// `--clock`, `--period-ms`, `--offset`, `--peer-timeout-ms`, `--wait` and the real-time knobs.
#[derive(Args, Clone, Debug)]
pub struct PaceFlags {
    /// lockstep: each node waits for what it needs (deterministic); realtime: the plant samples
    /// on the wall clock every --period-ms, the controller acts on its own clock and the
    /// observer with whatever has arrived.
    #[arg(long, default_value_t = PaceArgs::DEFAULT.clock)]
    pub clock: Clock,
    /// The sampling period in real-time mode, in milliseconds.
    #[arg(long, default_value_t = PaceArgs::DEFAULT.period_ms)]
    pub period_ms: f64,
    /// Real time: the controller acts on step k this fraction of a period after its sampling
    /// instant; an event that arrives later is late.
    #[arg(long, default_value_t = PaceArgs::DEFAULT.offset)]
    pub offset: f64,
    /// A node whose peer is silent this long says so and exits, in milliseconds.
    #[arg(long, default_value_t = PaceArgs::DEFAULT.peer_timeout_ms)]
    pub peer_timeout_ms: u64,
    /// How the nodes wait for their next frame over iceoryx2: blocking (sleep on the wake-up
    /// event), busy-poll, or adaptive (poll with yields for an adaptive budget, then sleep)
    /// [default: adaptive]. Zenoh's nodes block.
    #[arg(long)]
    pub wait: Option<Wait>,
    /// Run the nodes under SCHED_FIFO at this priority (1 to 99; needs CAP_SYS_NICE or root).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(i32).range(1..=99))]
    pub rt_priority: Option<i32>,
    /// Pin the nodes to these CPUs, e.g. `1` or `0,2-3` (`etcnet run` deals one list out over
    /// the three nodes, one CPU each, round robin).
    #[arg(long, value_name = "LIST", value_parser = parse_cpus)]
    pub cpus: Option<Cpus>,
    /// Lock the nodes' memory (mlockall, current and future pages): no page faults to disk.
    #[arg(long)]
    pub lock_memory: bool,
    /// Real time: the observer and the controller check their clocks against the plant's at
    /// the start and every 2 s (round trip and offset, as NTP does); a node further off than
    /// this, beyond the round's uncertainty, is refused at the start (exit 2) and counted with a
    /// warning during the run, in milliseconds (docs/HOSTS.md).
    #[arg(long, value_name = "MS", default_value_t = PaceArgs::DEFAULT.clock_budget_ms, allow_negative_numbers = true)]
    pub clock_budget_ms: f64,
    /// Shift a node's clock by this many milliseconds, to test the clock check on one machine
    /// (whose processes share one clock): `controller=5` on `etcnet run` (repeatable), `5` on
    /// `etcnet node`; at most a day either way.
    #[arg(long, value_name = "[NODE=]MS", value_parser = parse_clock_offset, allow_negative_numbers = true)]
    pub clock_offset_ms: Vec<(Option<NodeId>, f64)>,
}

impl PaceFlags {
    pub fn args(&self) -> PaceArgs {
        PaceArgs {
            clock: self.clock,
            period_ms: self.period_ms,
            offset: self.offset,
            peer_timeout_ms: self.peer_timeout_ms,
            wait: self.wait,
            knobs: Knobs {
                rt_priority: self.rt_priority,
                cpus: self.cpus.clone(),
                lock_memory: self.lock_memory,
            },
            clock_budget_ms: self.clock_budget_ms,
            clock_offset_ms: self.clock_offset_ms.clone(),
        }
    }
}
