//! The contract every etcnet node agrees on: the topology (nodes, channels, links), message
//! types, codec and framing, the state-machine interface, scenario types, and the report each
//! node leaves for the launcher.

pub mod clock;
pub mod clock_sync;
pub mod codec;
pub mod divergence;
pub mod link;
pub mod machine;
pub mod medium;
pub mod message;
pub mod report;
pub mod rows;
pub mod scenario;
pub mod topology;

pub use clock::Clock;
pub use machine::{Fault, Machine, Pace, Status, Time};
pub use message::{Control, Event, Gap, Model, Msg, Output, Start, Tick};
pub use scenario::{Override, Pattern, Scenario, ScenarioError, TriggerMode};
pub use topology::{Channel, ChannelKind, Link, MediumChannel, NodeId};
