//! The sensor side as sans-I/O state machines: the NN state observer (10), (13), the event
//! trigger (6), (67), and the [`Sensor`] that joins them to the tracking-error window.

pub mod node;
pub mod observer;
pub mod sensor;
pub mod trigger;

pub use node::ObserverNode;
pub use observer::Observer;
pub use sensor::Sensor;
pub use trigger::Trigger;
