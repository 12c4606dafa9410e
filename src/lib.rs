//! etcnet: the event-triggered output-feedback optimal tracking scheme of Wang & Wang (IJNDI
//! 2024), in process ([`sim`]) and as three processes over iceoryx2 or Zenoh ([`node`],
//! [`launch`]), on one host or each on its own ([`network`], [`netns`]).

pub mod files;
pub mod plot;
pub mod launch;
pub mod netns;
pub mod network;
pub mod node;
pub mod run;
pub mod sim;
pub mod summary;
pub mod sweep;
pub mod trace;
