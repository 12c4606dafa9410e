//! etcnet: the event-triggered output-feedback optimal tracking scheme of Wang & Wang (IJNDI
//! 2024), in process ([`sim`]) and as three processes over iceoryx2 or Zenoh ([`node`],
//! [`launch`]), on one host or each on its own ([`network`], [`netns`]).

pub mod certs;
pub mod files;
pub mod fleet;
pub mod plot;
pub mod record;
pub mod reports;
pub mod launch;
pub mod live;
pub mod link_sweep;
pub mod netns;
pub mod network;
pub mod node;
pub mod rt;
pub mod joined;
pub mod sim;
pub mod stop;
pub mod stream;
pub mod summary;
pub mod sweep;
pub mod trace;
