//! What a node process leaves for the launcher when it ends: its transport counts, the error
//! that ended it if one did, and its summary fields. Stored as one bincode file; its part of the
//! trace and its per-step timings go to its row stream as the run goes ([`crate::rows`]).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::clock::Clock;
use crate::topology::{Channel, NodeId};

/// Messages and bytes through one end of a channel.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Count {
    pub messages: u64,
    pub bytes: u64,
}

/// A node's rows, flat: each row's scalars (`R`) in one buffer, and its vectors' values,
/// `width` a row, side by side in another. Logging a row allocates nothing while both have room:
/// the shell of a node process reserves room for a chunk of rows ([`NodeReport::reserve`]) and
/// drains them into its row stream whenever a chunk is full ([`NodeReport::drain`]), and the
/// in-process simulator takes the rows every round; both keep the room.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table<R> {
    width: usize,
    heads: Vec<R>,
    values: Vec<f64>,
}

impl<R> Table<R> {
    /// No rows yet; each will have `width` values.
    pub fn new(width: usize) -> Self {
        Self { width, heads: Vec::new(), values: Vec::new() }
    }

    /// Logs a row: its scalars and its `width` values.
    pub fn push(&mut self, head: R, values: impl IntoIterator<Item = f64>) {
        self.heads.push(head);
        self.values.extend(values);
        debug_assert_eq!(self.values.len(), self.heads.len() * self.width, "a row has `width` values");
    }

    pub fn len(&self) -> usize {
        self.heads.len()
    }

    /// The values a row has.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Each row's scalars, in the order logged.
    pub fn heads(&self) -> &[R] {
        &self.heads
    }

    pub fn is_empty(&self) -> bool {
        self.heads.is_empty()
    }

    /// Every row's values, side by side, in the order logged.
    pub fn values(&self) -> &[f64] {
        &self.values
    }

    /// Each row's scalars and values, in the order logged.
    pub fn rows(&self) -> impl Iterator<Item = (&R, &[f64])> {
        let w = self.width;
        self.heads.iter().enumerate().map(move |(i, h)| (h, &self.values[i * w..(i + 1) * w]))
    }

    /// Row `i`'s scalars and values, if it has one.
    pub fn row(&self, i: usize) -> Option<(&R, &[f64])> {
        let w = self.width;
        Some((self.heads.get(i)?, &self.values[i * w..(i + 1) * w]))
    }

    /// Forgets the rows, keeping the room.
    #[inline]
    pub fn clear(&mut self) {
        self.heads.clear();
        self.values.clear();
    }

    /// Forgets the first `rows` rows (all of them if there are fewer), keeping the room.
    #[inline]
    pub fn forget(&mut self, rows: usize) {
        if rows >= self.heads.len() {
            return self.clear();
        }
        self.heads.drain(..rows);
        self.values.drain(..rows * self.width);
    }

    /// Room for `rows` more rows.
    pub fn reserve(&mut self, rows: usize) {
        self.heads.reserve(rows);
        self.values.reserve(rows.saturating_mul(self.width));
    }
}

/// The plant's columns of the trace at step `k`; its row's values are `x(k)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantRow {
    pub k: u64,
    pub y: f64,
}

/// The sensor side's columns of the trace at step `k`; its row's values are `xhat(k)`, then
/// `|Theta_1| .. |Theta_n|`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObserverRow {
    pub k: u64,
    pub yd: f64,
    pub z1: f64,
    pub event: bool,
}

/// The controller's columns of the trace at step `k` (its rows have no values).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerRow {
    pub k: u64,
    pub u: f64,
    pub j: f64,
    pub wc: f64,
    pub wa: f64,
}

/// A node's part of the trace.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Rows {
    Plant(Table<PlantRow>),
    Observer(Table<ObserverRow>),
    Controller(Table<ControllerRow>),
}

impl Rows {
    /// Rows logged.
    pub fn len(&self) -> usize {
        match self {
            Rows::Plant(t) => t.len(),
            Rows::Observer(t) => t.len(),
            Rows::Controller(t) => t.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The values each row has.
    pub fn width(&self) -> usize {
        match self {
            Rows::Plant(t) => t.width(),
            Rows::Observer(t) => t.width(),
            Rows::Controller(t) => t.width(),
        }
    }

    /// Forgets the rows, keeping the room.
    pub fn clear(&mut self) {
        match self {
            Rows::Plant(t) => t.clear(),
            Rows::Observer(t) => t.clear(),
            Rows::Controller(t) => t.clear(),
        }
    }

    /// Room for `rows` more rows.
    pub fn reserve(&mut self, rows: usize) {
        match self {
            Rows::Plant(t) => t.reserve(rows),
            Rows::Observer(t) => t.reserve(rows),
            Rows::Controller(t) => t.reserve(rows),
        }
    }
}

/// Which run a node's report is of, as its process was started.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    pub run_id: String,
    /// The scenario's name.
    pub scenario: String,
    /// `K`, the steps the run was to take.
    pub steps: u64,
    pub clock: Clock,
    /// `T`, the sampling period (real time), in ns.
    pub period: u64,
}

/// One node's account of its run, as counted at the transport.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeReport {
    pub node: NodeId,
    /// Steps completed.
    pub steps: u64,
    /// Sends by this node's publishers.
    pub sent: BTreeMap<Channel, Count>,
    /// Receives by this node's subscribers, every frame (rejected ones included).
    pub received: BTreeMap<Channel, Count>,
    /// Frames that failed to decode, per channel.
    pub rejected: BTreeMap<Channel, u64>,
    /// Well-formed messages older than the one the node needed, discarded, per channel.
    pub stale: BTreeMap<Channel, u64>,
    /// The link model at this node's sends (`transport::link`): frames it lost, per channel.
    pub dropped: BTreeMap<Channel, u64>,
    /// Frames it held back (delivered late, or never if the run ended first), per channel.
    pub delayed: BTreeMap<Channel, u64>,
    /// Lock-step: [`crate::Gap`]s received in place of a frame not delivered at its step, per
    /// channel (simulation-clock pacing, not counted in `received`).
    pub gaps: BTreeMap<Channel, u64>,
    /// Controller: events taken at a step after their own (real time: arrived after the instant
    /// of their step; lock-step: held back by the link's delay).
    pub late_events: u64,
    /// Observer, with a delay bound: outputs that came after their step and were used
    /// (replayed into the observer, `docs/DELAY.md`); those of no use are `stale`.
    #[serde(default)]
    pub late_outputs: u64,
    /// Real time: steps this node missed, woken too late for them (a pause, a stop), and skipped
    /// rather than replayed as if they were current.
    pub skipped_steps: u64,
    /// Real-time mode: steps whose input had not arrived when it was needed (plant and
    /// observer: `u(k-1)`).
    pub deadline_misses: u64,
    /// Real-time mode (plant): lateness of each step's start against the schedule, in ns (in a
    /// node process, those not yet drained into its row stream).
    pub lateness_ns: Vec<u64>,
    /// Plant: ns from its first send to its last receive (the loop, without start-up); 0 if it
    /// did not get that far.
    pub loop_ns: u64,
    /// Lock-step (plant): per step, from sending `y(k)` to receiving `u(k)` (one round through
    /// observer and controller), in ns (in a node process, those not yet drained).
    pub round_ns: Vec<u64>,
    /// The error that ended the node, if one did.
    pub error: Option<String>,
    /// The peers that error says are lost (not answering, or their queue stayed full).
    pub blames: Vec<NodeId>,
    /// The step at which this node's own signals diverged, if they did.
    pub diverged_at: Option<u64>,
    /// Observer of a fleet's loop (`etcnet run --loops`): what the shared medium did with its
    /// event frames.
    #[serde(default)]
    pub medium: Option<crate::medium::MediumCount>,
    /// The real-time knobs asked for and how each went, e.g. `SCHED_FIFO 50 applied (...)`.
    pub knobs: Vec<String>,
    /// The rows logged (in a node process, those not yet drained into its row stream: none in
    /// its report file).
    pub rows: Rows,
    /// The run, written by the node's process (none in the simulator).
    pub run: Option<RunInfo>,
    /// The node process's peak resident memory (`VmHWM` of `/proc/self/status`) as it ended, in
    /// kB: the shared memory of its transport included; 0 where unknown (and in the simulator).
    pub peak_rss_kb: u64,
    /// Its private anonymous memory (`RssAnon`: the heap, mostly) as it ended, in kB; 0 where
    /// unknown.
    pub anon_rss_kb: u64,
    /// Real time, observer and controller: their clock checks against the plant's.
    #[serde(default)]
    pub clock: Option<crate::clock_sync::ClockCheck>,
}

impl NodeReport {
    /// An empty report of `node` (its rows with no values: a placeholder; a machine's report
    /// is [`NodeReport::with_order`]).
    pub fn new(node: NodeId) -> Self {
        Self::with_order(node, 0)
    }

    /// An empty report of `node` in a system of order `n`.
    pub fn with_order(node: NodeId, n: usize) -> Self {
        let rows = match node {
            NodeId::Plant => Rows::Plant(Table::new(n)),
            NodeId::Observer => Rows::Observer(Table::new(2 * n)),
            NodeId::Controller => Rows::Controller(Table::new(0)),
        };
        Self {
            node,
            steps: 0,
            sent: BTreeMap::new(),
            received: BTreeMap::new(),
            rejected: BTreeMap::new(),
            stale: BTreeMap::new(),
            dropped: BTreeMap::new(),
            delayed: BTreeMap::new(),
            gaps: BTreeMap::new(),
            late_events: 0,
            late_outputs: 0,
            skipped_steps: 0,
            deadline_misses: 0,
            lateness_ns: Vec::new(),
            loop_ns: 0,
            round_ns: Vec::new(),
            error: None,
            blames: Vec::new(),
            diverged_at: None,
            medium: None,
            knobs: Vec::new(),
            rows,
            run: None,
            peak_rss_kb: 0,
            anon_rss_kb: 0,
            clock: None,
        }
    }

    /// Room for the rows and timings of `steps` steps under `clock`, allocated at the start
    /// rather than as the run goes (a node process: a chunk's, between drains).
    pub fn reserve(&mut self, steps: usize, clock: Clock) {
        self.rows.reserve(steps);
        if self.node == NodeId::Plant {
            match clock {
                Clock::Lockstep => self.round_ns.reserve(steps),
                Clock::Realtime => self.lateness_ns.reserve(steps),
            }
        }
    }

    /// The report as bytes for its file.
    pub fn to_bytes(&self) -> Vec<u8> {
        bincode::serde::encode_to_vec(self, bincode::config::standard()).expect("a report always encodes")
    }

    /// A report read back from its file.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, String> {
        // No length in it may claim more than a report holds (64 MiB): a crafted length is an
        // error, not an allocation that aborts.
        let config = bincode::config::standard().with_limit::<{ 64 << 20 }>();
        bincode::serde::decode_from_slice(bytes, config).map(|(r, _)| r).map_err(|e| e.to_string())
    }
}
