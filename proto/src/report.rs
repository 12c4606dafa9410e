//! What a node process leaves for the launcher when it ends: its transport counts, timings, the
//! error that ended it if one did, and its part of the trace. Stored as one bincode file.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::topology::{Channel, NodeId};

/// How the three processes keep time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Clock {
    /// Each node waits for the message it needs next: deterministic, as fast as the transport.
    Lockstep,
    /// The plant samples on the wall clock at the period; the others use whatever has arrived.
    Realtime,
}

impl std::str::FromStr for Clock {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "lockstep" => Ok(Clock::Lockstep),
            "realtime" => Ok(Clock::Realtime),
            _ => Err(format!("unknown clock `{s}` (expected lockstep or realtime)")),
        }
    }
}

/// Messages and bytes through one end of a channel.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Count {
    pub messages: u64,
    pub bytes: u64,
}

/// The plant's columns of the trace at step `k`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantRow {
    pub k: u64,
    pub y: f64,
    pub x: Vec<f64>,
}

/// The sensor side's columns of the trace at step `k`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObserverRow {
    pub k: u64,
    pub yd: f64,
    pub z1: f64,
    pub xhat: Vec<f64>,
    pub event: bool,
    pub theta: Vec<f64>,
}

/// The controller's columns of the trace at step `k`.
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
    Plant(Vec<PlantRow>),
    Observer(Vec<ObserverRow>),
    Controller(Vec<ControllerRow>),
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
    /// Real time: steps this node missed, woken too late for them (a pause, a stop), and skipped
    /// rather than replayed as if they were current.
    pub skipped_steps: u64,
    /// Real-time mode: steps whose input had not arrived when it was needed (plant and
    /// observer: `u(k-1)`).
    pub deadline_misses: u64,
    /// Real-time mode (plant): lateness of each step's start against the schedule, in ns.
    pub lateness_ns: Vec<u64>,
    /// Plant: ns from its first send to its last receive (the loop, without start-up); 0 if it
    /// did not get that far.
    pub loop_ns: u64,
    /// Lock-step (plant): per step, from sending `y(k)` to receiving `u(k)` (one round through
    /// observer and controller), in ns.
    pub round_ns: Vec<u64>,
    /// The error that ended the node, if one did.
    pub error: Option<String>,
    /// The peers that error says are lost (not answering, or their queue stayed full).
    pub blames: Vec<NodeId>,
    /// The step at which this node's own signals diverged, if they did.
    pub diverged_at: Option<u64>,
    /// The real-time knobs asked for and how each went, e.g. `SCHED_FIFO 50 applied (...)`.
    pub knobs: Vec<String>,
    pub rows: Rows,
    /// The run, written by the node's process (none in the simulator).
    pub run: Option<RunInfo>,
}

impl NodeReport {
    pub fn new(node: NodeId) -> Self {
        let rows = match node {
            NodeId::Plant => Rows::Plant(Vec::new()),
            NodeId::Observer => Rows::Observer(Vec::new()),
            NodeId::Controller => Rows::Controller(Vec::new()),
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
            skipped_steps: 0,
            deadline_misses: 0,
            lateness_ns: Vec::new(),
            loop_ns: 0,
            round_ns: Vec::new(),
            error: None,
            blames: Vec::new(),
            diverged_at: None,
            knobs: Vec::new(),
            rows,
            run: None,
        }
    }

    /// The report as bytes for its file.
    pub fn to_bytes(&self) -> Vec<u8> {
        bincode::serde::encode_to_vec(self, bincode::config::standard())
            .expect("a report always encodes")
    }

    /// A report read back from its file.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, String> {
        bincode::serde::decode_from_slice(bytes, bincode::config::standard())
            .map(|(r, _)| r)
            .map_err(|e| e.to_string())
    }
}
