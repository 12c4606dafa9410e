//! What each link carried, as both of its ends counted it, and what each host's interface
//! carried on namespaced hosts.

use std::net::Ipv4Addr;

use proto::report::{Count, NodeReport};
use proto::{Channel, Link, NodeId};
use serde::Serialize;

/// One link, one direction, as both of its ends counted it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LinkCount {
    pub from: NodeId,
    pub to: NodeId,
    pub channel: Channel,
    /// Frames the sender sent on the link's channel (each reaches every subscriber), and their
    /// bytes (the whole frame: header and bincode payload): what the node offered the link.
    pub sent: Count,
    /// Of those, frames the link model lost (`docs/NETWORK.md`).
    pub dropped: u64,
    /// Frames it held back: delivered late, or not at all if the run ended first.
    pub delayed: u64,
    /// Frames the receiver took off the channel, rejected ones included.
    pub received: Count,
    /// Frames that failed to decode at the receiver.
    pub rejected: u64,
    /// Well-formed frames older than the receiver needed, discarded.
    pub stale: u64,
}

/// Frames a channel that is not a link carried, as its sender counted them.
pub(crate) fn sent(reports: &[&NodeReport], channel: Channel) -> Count {
    reports
        .iter()
        .find(|r| r.node == channel.publisher())
        .and_then(|r| r.sent.get(&channel).copied())
        .unwrap_or_default()
}

/// A per-channel figure of the channel's publisher.
fn of_sender(reports: &[&NodeReport], channel: Channel, figure: impl Fn(&NodeReport) -> Option<u64>) -> u64 {
    reports.iter().find(|r| r.node == channel.publisher()).and_then(|r| figure(r)).unwrap_or(0)
}

/// The per-link counts from the nodes' reports.
pub fn links(reports: &[&NodeReport]) -> Vec<LinkCount> {
    let of = |node: NodeId| reports.iter().find(|r| r.node == node);
    Link::all()
        .map(|l| {
            let to = of(l.to);
            LinkCount {
                from: l.from,
                to: l.to,
                channel: l.channel,
                sent: sent(reports, l.channel),
                dropped: of_sender(reports, l.channel, |r| r.dropped.get(&l.channel).copied()),
                delayed: of_sender(reports, l.channel, |r| r.delayed.get(&l.channel).copied()),
                received: to.and_then(|r| r.received.get(&l.channel).copied()).unwrap_or_default(),
                rejected: to.and_then(|r| r.rejected.get(&l.channel).copied()).unwrap_or(0),
                stale: to.and_then(|r| r.stale.get(&l.channel).copied()).unwrap_or(0),
            }
        })
        .collect()
}

/// One line per link: what its sender sent, what the link model dropped and held back, what its
/// receiver took, rejected and discarded as stale.
pub fn links_table(links: &[LinkCount]) -> String {
    let mut out = format!(
        "{:<9}{:<24}{:>9}{:>11}{:>9}{:>9}{:>10}{:>10}{:>7}\n",
        "channel", "link", "sent", "bytes", "dropped", "delayed", "received", "rejected", "stale"
    );
    for l in links {
        out += &format!(
            "{:<9}{:<24}{:>9}{:>11}{:>9}{:>9}{:>10}{:>10}{:>7}\n",
            l.channel.service(),
            format!("{} -> {}", l.from.name(), l.to.name()),
            l.sent.messages,
            l.sent.bytes,
            l.dropped,
            l.delayed,
            l.received.messages,
            l.rejected,
            l.stale
        );
    }
    out
}

/// The event link's count in `links`.
pub fn event_link(links: &[LinkCount]) -> Count {
    links
        .iter()
        .find(|l| (l.from, l.to, l.channel) == (Link::EVENT.from, Link::EVENT.to, Link::EVENT.channel))
        .map_or_else(Count::default, |l| l.sent)
}

/// What one host's interface carried: every frame of TCP/IP and Zenoh, both ways.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Counters {
    pub tx_bytes: u64,
    pub tx_packets: u64,
    pub rx_bytes: u64,
    pub rx_packets: u64,
}

impl Counters {
    /// What was carried since `before`.
    pub fn since(self, before: Counters) -> Counters {
        Counters {
            tx_bytes: self.tx_bytes - before.tx_bytes,
            tx_packets: self.tx_packets - before.tx_packets,
            rx_bytes: self.rx_bytes - before.rx_bytes,
            rx_packets: self.rx_packets - before.rx_packets,
        }
    }
}

/// A host and what its interface carried during a run.
#[derive(Debug, Clone, Serialize)]
pub struct Wire {
    /// Its name: its node's on a run's hosts, `h<j>` on a fleet's.
    pub host: String,
    /// The node it holds (a run's hosts), or the role of every node it holds (a fleet's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub node: Option<NodeId>,
    /// A fleet's host: the nodes it holds, `l<i> <node>`.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub holds: Vec<String>,
    pub namespace: String,
    pub interface: &'static str,
    pub address: Ipv4Addr,
    #[serde(flatten)]
    pub counters: Counters,
    /// With `--link-rate`: the token bucket on the interface, and what it did during the run.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bucket: Option<Bucket>,
}

/// A host's token bucket (`tc qdisc ... tbf`) and its counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Bucket {
    pub rate_bits_per_s: u64,
    pub burst_bytes: u64,
    /// Packets it refused (its queue full: more than its latency at the rate). TCP on the same
    /// host offers a refused packet again at once, so one frame may count many times.
    pub dropped: u64,
    /// Packets that had to wait for tokens.
    pub overlimits: u64,
}

impl Bucket {
    /// What it did since `before`.
    pub fn since(self, before: Bucket) -> Bucket {
        Bucket {
            dropped: self.dropped.saturating_sub(before.dropped),
            overlimits: self.overlimits.saturating_sub(before.overlimits),
            ..self
        }
    }
}
