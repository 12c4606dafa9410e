//! The run's topology, declared once: the three nodes, the channels between them, who publishes
//! and who subscribes, and the links (node-to-node routes) whose traffic a run reports.

use serde::{Deserialize, Serialize};

use crate::clock::Clock;

/// A node of the three-process system.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NodeId {
    Plant,
    Observer,
    Controller,
}

impl NodeId {
    /// In start order.
    pub const ALL: [NodeId; 3] = [NodeId::Plant, NodeId::Observer, NodeId::Controller];

    /// `plant`, `observer`, `controller`: the `etcnet node` argument and the report's name.
    pub fn name(self) -> &'static str {
        match self {
            NodeId::Plant => "plant",
            NodeId::Observer => "observer",
            NodeId::Controller => "controller",
        }
    }

    /// `plant-node`, ...: the process, as messages name it.
    pub fn process(self) -> &'static str {
        match self {
            NodeId::Plant => "plant-node",
            NodeId::Observer => "observer-node",
            NodeId::Controller => "controller-node",
        }
    }

    /// The channels this node publishes under `clock`.
    pub fn publishes(self, clock: Clock) -> impl Iterator<Item = Channel> {
        Channel::ALL.into_iter().filter(move |c| c.publisher() == self && c.used_in(clock))
    }

    /// The channels this node subscribes to under `clock`.
    pub fn subscribes(self, clock: Clock) -> impl Iterator<Item = Channel> {
        Channel::ALL.into_iter().filter(move |c| c.subscribers().contains(&self) && c.used_in(clock))
    }
}

impl std::fmt::Display for NodeId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.process())
    }
}

impl std::str::FromStr for NodeId {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        NodeId::ALL
            .into_iter()
            .find(|n| n.name() == s)
            .ok_or_else(|| format!("unknown node `{s}` (expected plant, observer or controller)"))
    }
}

/// What a channel is for, which decides how a run reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ChannelKind {
    /// Data of the control loop, carried by a link: the traffic a run's savings are about.
    Data,
    /// Lock-step only: the simulation's clock, the stand-in for the wall clock that sensor and
    /// controller share in real time. Reported apart, never as traffic of a link.
    SimClock,
    /// Real time only: one frame at the start that fixes the sampling instants for everyone.
    Handshake,
    /// Real time only: the clock checks of the observer and the controller against the plant's
    /// clock (`crate::clock_sync`), taken in the node's shell: no machine sees them, no link
    /// counts them.
    Clock,
}

/// A channel of the three-process system: one publish-subscribe topic each.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Channel {
    /// Plant to observer: `y(k)`, every step (the sensor is at the plant).
    Output,
    /// Observer to controller: `(k, xhat(k), chi(k))`, only at events.
    Event,
    /// Controller to plant and observer: `(k, u(k), w(k+1))`, every step.
    Control,
    /// Lock-step only, observer to controller: "step `k` is decided on the sensor side, with or
    /// without an event" ([`ChannelKind::SimClock`]).
    SimClock,
    /// Real time only, plant to controller: the run's first sampling instant and period
    /// ([`ChannelKind::Handshake`]).
    Start,
    /// Real time only, observer to plant: the observer's clock asks ([`ChannelKind::Clock`]).
    ClockObserver,
    /// Real time only, controller to plant: the controller's clock asks.
    ClockController,
    /// Real time only, plant to observer and controller: the answers to the clock asks.
    ClockReply,
}

impl Channel {
    pub const ALL: [Channel; 8] = [
        Channel::Output,
        Channel::Event,
        Channel::Control,
        Channel::SimClock,
        Channel::Start,
        Channel::ClockObserver,
        Channel::ClockController,
        Channel::ClockReply,
    ];

    /// The topic name, below the run's own prefix.
    pub fn service(self) -> &'static str {
        match self {
            Channel::Output => "output",
            Channel::Event => "event",
            Channel::Control => "control",
            Channel::SimClock => "sim_clock",
            Channel::Start => "start",
            Channel::ClockObserver => "clock_observer",
            Channel::ClockController => "clock_controller",
            Channel::ClockReply => "clock_reply",
        }
    }

    pub fn kind(self) -> ChannelKind {
        match self {
            Channel::Output | Channel::Event | Channel::Control => ChannelKind::Data,
            Channel::SimClock => ChannelKind::SimClock,
            Channel::Start => ChannelKind::Handshake,
            Channel::ClockObserver | Channel::ClockController | Channel::ClockReply => ChannelKind::Clock,
        }
    }

    /// Whether a run under `clock` has this channel.
    pub fn used_in(self, clock: Clock) -> bool {
        match self.kind() {
            ChannelKind::Data => true,
            ChannelKind::SimClock => clock == Clock::Lockstep,
            ChannelKind::Handshake | ChannelKind::Clock => clock == Clock::Realtime,
        }
    }

    /// The node that publishes on the channel.
    pub fn publisher(self) -> NodeId {
        match self {
            Channel::Output | Channel::Start | Channel::ClockReply => NodeId::Plant,
            Channel::Event | Channel::SimClock | Channel::ClockObserver => NodeId::Observer,
            Channel::Control | Channel::ClockController => NodeId::Controller,
        }
    }

    /// The nodes that subscribe to the channel.
    pub fn subscribers(self) -> &'static [NodeId] {
        match self {
            Channel::Output => &[NodeId::Observer],
            Channel::Event | Channel::SimClock | Channel::Start => &[NodeId::Controller],
            Channel::Control => &[NodeId::Plant, NodeId::Observer],
            Channel::ClockReply => &[NodeId::Observer, NodeId::Controller],
            Channel::ClockObserver | Channel::ClockController => &[NodeId::Plant],
        }
    }
}

impl std::fmt::Display for Channel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.service())
    }
}

/// The channels of a fleet's medium (`etcnet run --loops`): between a loop's observer
/// and the fleet's arbiter, below the loop's own run prefix. Not channels of the loop: no link
/// carries them, no node's traffic counts them, and the event link carries nothing but events.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MediumChannel {
    /// Observer to arbiter: `(k, frames waiting, trigger margin)`, once a step in lock-step,
    /// once an event frame in real time.
    Request,
    /// Arbiter to observer: `(k, frames granted)` in lock-step, the frame's slot in real time.
    Grant,
    /// Arbiter to the loop's three nodes, once: every loop of the fleet is up, begin. Without it
    /// a loop up early would wait for its first grant (all loops' step 0) past its peer timeout.
    Go,
}

impl MediumChannel {
    /// The topic name, below the loop's run prefix.
    pub fn service(self) -> &'static str {
        match self {
            MediumChannel::Request => "medium_request",
            MediumChannel::Grant => "medium_grant",
            MediumChannel::Go => "medium_go",
        }
    }
}

/// A route from one node to another, carrying one data channel (they may be on different hosts).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Link {
    pub from: NodeId,
    pub to: NodeId,
    pub channel: Channel,
}

impl Link {
    /// Every link of the loop: one per data channel and subscriber.
    pub fn all() -> impl Iterator<Item = Link> {
        Channel::ALL.into_iter().filter(|c| c.kind() == ChannelKind::Data).flat_map(|channel| {
            channel.subscribers().iter().map(move |&to| Link { from: channel.publisher(), to, channel })
        })
    }

    /// The link whose savings the scheme is about: the estimate, observer to controller.
    pub const EVENT: Link = Link { from: NodeId::Observer, to: NodeId::Controller, channel: Channel::Event };
}

impl std::fmt::Display for Link {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} -> {}", self.from.name(), self.to.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_channel_has_one_publisher_and_subscribers_apart_from_it() {
        for c in Channel::ALL {
            assert!(!c.subscribers().is_empty());
            assert!(!c.subscribers().contains(&c.publisher()), "{c}");
        }
    }

    #[test]
    fn the_links_are_the_four_routes_of_the_loop() {
        let links: Vec<String> = Link::all().map(|l| format!("{} {l}", l.channel)).collect();
        assert_eq!(
            links,
            [
                "output plant -> observer",
                "event observer -> controller",
                "control controller -> plant",
                "control controller -> observer"
            ]
        );
        assert!(Link::all().any(|l| l == Link::EVENT));
    }

    #[test]
    fn in_real_time_nothing_but_events_goes_from_observer_to_controller() {
        let carried: Vec<Channel> = NodeId::Observer
            .publishes(Clock::Realtime)
            .filter(|c| c.subscribers().contains(&NodeId::Controller))
            .collect();
        assert_eq!(carried, [Channel::Event]);
        let lockstep: Vec<Channel> = NodeId::Controller.subscribes(Clock::Lockstep).collect();
        assert_eq!(lockstep, [Channel::Event, Channel::SimClock]);
        let realtime: Vec<Channel> = NodeId::Controller.subscribes(Clock::Realtime).collect();
        assert_eq!(realtime, [Channel::Event, Channel::Start, Channel::ClockReply]);
    }

    #[test]
    fn in_real_time_the_observer_and_controller_ask_the_plant_for_the_time() {
        let asked: Vec<Channel> = NodeId::Plant.subscribes(Clock::Realtime).collect();
        assert_eq!(asked, [Channel::Control, Channel::ClockObserver, Channel::ClockController]);
        assert!(
            Channel::ALL
                .iter()
                .filter(|c| c.kind() == ChannelKind::Clock)
                .all(|c| !c.used_in(Clock::Lockstep))
        );
        assert!(Link::all().all(|l| l.channel.kind() == ChannelKind::Data));
    }

    #[test]
    fn the_medium_channels_are_none_of_the_loops() {
        for m in [MediumChannel::Request, MediumChannel::Grant, MediumChannel::Go] {
            assert!(Channel::ALL.iter().all(|c| c.service() != m.service()), "{m:?}");
        }
        assert_ne!(MediumChannel::Request.service(), MediumChannel::Grant.service());
    }

    #[test]
    fn node_names_parse_back() {
        for n in NodeId::ALL {
            assert_eq!(n.name().parse::<NodeId>(), Ok(n));
        }
        assert!("sensor".parse::<NodeId>().unwrap_err().contains("sensor"));
    }
}
