//! The contract every etcnet node agrees on: scenario types, message types, codec and framing,
//! channel (service) names, and the report each node leaves for the launcher.

pub mod codec;
pub mod divergence;
pub mod message;
pub mod report;
pub mod scenario;
pub mod validate;

pub use message::{Channel, Control, Event, Output, Tick};
pub use report::Clock;
pub use scenario::{Override, Pattern, Scenario, ScenarioError, TriggerMode};
