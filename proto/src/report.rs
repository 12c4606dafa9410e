//! What a node process leaves for the launcher when it ends: its transport counts and timings.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::message::Channel;

/// Messages and bytes through one end of a channel.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Count {
    pub messages: u64,
    pub bytes: u64,
}

/// One node's account of its run, as counted at the transport.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct NodeReport {
    /// `plant`, `observer` or `controller`.
    pub node: String,
    /// Steps completed.
    pub steps: u64,
    /// Sends by this node's publishers.
    pub sent: BTreeMap<Channel, Count>,
    /// Receives by this node's subscribers (well-formed frames).
    pub received: BTreeMap<Channel, Count>,
    /// Frames that failed to decode, per channel.
    pub rejected: BTreeMap<Channel, u64>,
    /// Real-time mode: steps whose input had not arrived by the deadline.
    pub deadline_misses: u64,
    /// Real-time mode: lateness of each step's start against the wall-clock schedule, in ns.
    pub lateness_ns: Vec<u64>,
}
