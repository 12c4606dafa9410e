//! etcnet in one process: the event-triggered output-feedback optimal tracking scheme of Wang &
//! Wang (IJNDI 2024) simulated ([`simulate`]: the paper's centralized idealisation, or the three
//! node machines over the in-memory transport in lock-step), many loops over one medium
//! ([`fleet`]), grids of scenario values ([`sweep`]) and of link settings ([`link_sweep`]), and
//! what a run adds up to: its trace ([`trace`]), trajectory ([`trajectory`]), per-link counts
//! ([`links`]), figures of merit ([`summary`]) and the summary of a run joined from the nodes'
//! reports ([`joined`]). Outputs are written whole or not at all ([`files`]).
//!
//! Nothing here does I/O but files: no tokio, no Zenoh, no iceoryx2, no plotting.

pub mod files;
pub mod fleet;
pub mod joined;
pub mod link_sweep;
pub mod links;
pub mod simulate;
pub mod summary;
pub mod sweep;
pub mod trace;
pub mod trajectory;
