//! `etcnet bench`: the transport against its physical limit, measured side by side in one run.
//!
//! 1. Raw iceoryx2 ping-pong with a second process (`etcnet bench --peer pong`, hidden), one
//!    frame size per real channel, blocking and busy-poll: one-way is half the round trip.
//! 2. The raw ring: this process as the plant, two peer processes (`--peer observer`,
//!    `--peer controller`) passing the real frames in the real order and fan-out, nothing else.
//! 3. The three-process lock-step loop (a real `etcnet run`), blocking and busy-poll: the time
//!    per step as the plant node measured it (first send to last receive, so start-up is out),
//!    against `hops x one-way latency` (hops = 3: output, tick, control), the raw ring, and the
//!    same steps in one process without transport (`sim::simulate::simulate`).
//! 4. Over Zenoh ([`zenoh`]): raw Zenoh and TCP ping-pong across two network
//!    namespaces and on loopback, the lock-step loop over both, beside iceoryx2's.
//! 5. Real-time mode at 10 ms and 1 ms: sampling jitter and deadline misses, beside the jitter
//!    of the same schedule kept by one idle process (the platform's own).
//!
//! Each peer process is reaped and each measurement's [`RunScope`](transport::RunScope) removed before the next.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Result, anyhow, bail};
use proto::{Channel, Clock, Scenario};
use sim::joined::timing;
use transport::Wait;

use crate::network::Network;

mod raw;
pub mod report;
mod runs;
pub mod zenoh;

pub use raw::Peer;
use raw::*;
use report::*;
pub use report::{BenchReport, table};
use runs::*;

/// Sequential transport hops per lock-step step: output, tick, control.
pub const HOPS: usize = 3;
/// What the ping side sends to end a pong process (shorter than any codec frame's header).
pub(crate) const STOP: &[u8] = b"stop";
/// A pong process that hears nothing for this long gives up.
pub(crate) const PONG_IDLE: Duration = Duration::from_secs(10);
pub(crate) const CONNECT: Duration = Duration::from_secs(10);

/// An error once SIGINT or SIGTERM asked the bench to stop ([`crate::stop`]): each loop checks
/// it, so that the peers are stopped and every run's files removed on the way out.
pub(crate) fn interrupted() -> Result<()> {
    match crate::stop::requested() {
        true => bail!("interrupted by a signal; nothing written"),
        false => Ok(()),
    }
}

/// What `etcnet bench` measures, and how often (the flags of the command line).
#[derive(Debug, Clone, PartialEq)]
pub struct BenchOptions {
    /// Steps of each three-process run (lock-step and real-time).
    pub steps: u64,
    /// Ping-pong round trips per frame size and wait mode (after 10 % more for warm-up).
    pub rounds: usize,
    /// Each row is measured this many times, interleaved, and the best kept.
    pub repeat: usize,
    /// The scenario of the three-process runs, a shipped name or a path.
    pub scenario: String,
    /// Skip the real-time runs.
    pub no_realtime: bool,
    /// Skip the Zenoh rows.
    pub no_zenoh: bool,
    /// Zenoh's own json5 configuration for the raw Zenoh ping-pong.
    pub zenoh_config: Option<PathBuf>,
    /// Subscribers of the raw ring's control frame: 2 (plant and observer) or 1 (plant only).
    pub ring_fanout: usize,
}

/// Runs the hidden peer process `peer` of a raw measurement in run `run_id`: `pong` echoes
/// every frame until [`STOP`]; `observer` and `controller` are the raw ring's.
pub fn peer(peer: Peer, run_id: &str, wait: Wait, fanout: usize) -> Result<()> {
    match peer {
        Peer::Pong => pong(run_id, wait),
        Peer::Observer => ring_observer(run_id, wait, fanout),
        Peer::Controller => ring_controller(run_id, wait, fanout),
    }
}

/// Measures everything `etcnet bench` reports, as `args` say (progress on stderr).
pub fn measure(args: &BenchOptions) -> Result<BenchReport> {
    if args.steps == 0 || args.rounds == 0 || args.repeat == 0 {
        bail!("--steps, --rounds and --repeat must be >= 1");
    }
    crate::stop::flag();
    let load_start = load();
    let set = [format!("steps={}", args.steps).parse().map_err(|e: String| anyhow!(e))?];
    let s = Scenario::load(&args.scenario, &set)?;
    let compute_us = compute_per_step(&s);
    let (mut pp, mut measured) = (Vec::new(), Vec::new());
    for mode in Wait::ALL {
        // Best of `repeat`, interleaved, so that a burst of other load spoils one try, not a row.
        let mut best_pp: Option<Vec<PingPong>> = None;
        let mut ring_us = f64::INFINITY;
        let mut step: Option<LockstepRun> = None;
        for i in 1..=args.repeat {
            interrupted()?;
            eprintln!("bench: {} {i}/{}: ping-pong, raw ring, lock-step", mode.as_str(), args.repeat);
            let rows = ping_pong(mode, args.rounds)?;
            let limit = |r: &[PingPong]| {
                [Channel::Output, Channel::SimClock, Channel::Control]
                    .map(|ch| hop(r, mode, ch))
                    .iter()
                    .sum::<f64>()
            };
            if best_pp.as_deref().is_none_or(|b| limit(&rows) < limit(b)) {
                best_pp = Some(rows);
            }
            ring_us = ring_us.min(ring(mode, s.steps, args.ring_fanout)?);
            let run = lockstep_run(&s, mode, Network::Iceoryx2)?;
            if step.is_none_or(|b| run.step_us < b.step_us) {
                step = Some(run);
            }
        }
        pp.extend(best_pp.expect("repeat >= 1"));
        measured.push((mode, step.expect("repeat >= 1"), ring_us));
    }
    // Each row is also set against the best hops of all (busy-poll's): all are measured first.
    let lock: Vec<Lockstep> = measured
        .into_iter()
        .map(|(mode, step, ring_us)| lockstep_row(&s, mode, &pp, step, ring_us, compute_us))
        .collect();
    let zenoh = if args.no_zenoh {
        None
    } else if !crate::ZENOH {
        eprintln!("bench: no Zenoh rows: {}", crate::NO_ZENOH);
        None
    } else {
        let iox2 = lock.iter().find(|l| l.wait == Wait::Blocking).expect("every mode measured");
        let run = LockstepRun {
            step_us: iox2.step_us,
            round_us_p50: iox2.round_us_p50,
            round_us_p99: iox2.round_us_p99,
            events: iox2.events,
        };
        let rows: Vec<PingPong> = pp.iter().filter(|p| p.wait == Wait::Blocking).cloned().collect();
        Some(zenoh_rows(&s, args, (run, &rows))?)
    };
    let mut realtime = Vec::new();
    if !args.no_realtime {
        for period_ms in [10.0, 1.0] {
            eprintln!(
                "bench: real time at {period_ms} ms ({:.0} s, twice)",
                s.steps as f64 * period_ms / 1000.0
            );
            let [p50, p99, max] = sleep_only(Duration::from_secs_f64(period_ms / 1000.0), s.steps)?;
            let l = three_processes(&s, Clock::Realtime, period_ms, Wait::Blocking, Network::Iceoryx2)?;
            realtime.push(Realtime {
                scenario: s.name.clone(),
                steps: s.steps,
                wait: Wait::Blocking,
                timing: timing(&l.reports(), &l.timings, period_ms),
                sleep_only_us_p50: p50,
                sleep_only_us_p99: p99,
                sleep_only_us_max: max,
            });
        }
    }
    Ok(BenchReport {
        machine: machine(load_start),
        ping_pong: pp,
        hops: HOPS,
        lockstep: lock,
        zenoh,
        realtime,
    })
}

#[cfg(feature = "zenoh")]
fn zenoh_rows(
    s: &Scenario,
    args: &BenchOptions,
    iox2: (LockstepRun, &[PingPong]),
) -> Result<zenoh::ZenohBench> {
    zenoh::measure::measure(s, args.rounds, args.repeat, args.zenoh_config.as_deref(), iox2)
}

#[cfg(not(feature = "zenoh"))]
fn zenoh_rows(_: &Scenario, _: &BenchOptions, _: (LockstepRun, &[PingPong])) -> Result<zenoh::ZenohBench> {
    bail!(crate::NO_ZENOH)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_frames_are_the_real_channels_sizes() {
        let sizes: Vec<usize> = frames(2).iter().map(|(_, f)| f.len()).collect();
        assert_eq!(sizes, [24, 8 + 8 + 4, 8 + 24 + 9, 64]);
        assert_eq!(frames(6)[3].1.len(), 8 + 8 + 2 * (8 + 6 * 8));
        assert!(frames(2).iter().all(|(_, f)| f.len() > STOP.len()));
    }

    #[test]
    fn the_ratio_is_the_step_over_the_sum_of_the_hops() {
        assert_eq!(ratio(30.0, &[4.0, 5.0, 6.0]), 2.0);
        assert_eq!(ratio(15.0, &[5.0; HOPS]), 1.0);
    }

    #[test]
    fn the_lockstep_row_adds_up() {
        // One-way p50 of output 1 us, tick 2 us, control 3 us, event 4 us: the limit is 6 us.
        // Busy-poll, half of that: its limit is 3 us.
        let pp: Vec<PingPong> = [(Wait::Blocking, 1000), (Wait::BusyPoll, 500)]
            .into_iter()
            .flat_map(|(wait, ns)| {
                frames(2)
                    .into_iter()
                    .enumerate()
                    .map(move |(i, (frame, f))| summarise(frame, f.len(), wait, vec![ns * (i as u64 + 1); 4]))
            })
            .collect();
        let s = Scenario::load("paper", &[]).unwrap();
        let run = LockstepRun { step_us: 18.0, round_us_p50: 17.0, round_us_p99: 40.0, events: 1 };
        let row = lockstep_row(&s, Wait::Blocking, &pp, run, 10.0, 1.5);
        assert_eq!(row.transport_limit_us, 6.0);
        assert_eq!(row.ratio, 3.0);
        assert_eq!(row.rest_us, 6.5);
        assert_eq!(row.hardware_ratio, 18.0 / (3.0 + 1.5));
        assert_eq!((row.steps, row.events), (3000, 1));
        assert_eq!((row.round_us_p50, row.round_us_p99), (17.0, 40.0));
    }

    #[test]
    fn the_table_shows_every_row() {
        let pp = vec![summarise("output".into(), 24, Wait::BusyPoll, vec![1500, 2500])];
        let r = BenchReport {
            machine: Machine {
                nproc: 2,
                cpu: "cpu".into(),
                kernel: "k".into(),
                load_start: "1".into(),
                load_end: "2".into(),
            },
            ping_pong: pp,
            hops: HOPS,
            lockstep: vec![Lockstep {
                wait: Wait::BusyPoll,
                scenario: "paper".into(),
                steps: 3000,
                events: 1,
                step_us: 20.0,
                round_us_p50: 19.0,
                round_us_p99: 61.5,
                transport_limit_us: 5.0,
                ring_us: 7.0,
                compute_us: 3.0,
                ratio: 4.0,
                rest_us: 10.0,
                hardware_ratio: 2.5,
            }],
            zenoh: None,
            realtime: Vec::new(),
        };
        let t = table(&r);
        assert!(t.contains("busy-poll"), "{t}");
        assert!(t.contains("4.00x"), "{t}");
        assert!(t.contains("61.50"), "{t}");
        assert!(t.contains("2.50x"), "{t}");
        assert!(t.contains("output              24"), "{t}");
    }
}
