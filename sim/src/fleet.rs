//! `etcnet fleet`: many independent loops (each its own plant, observer and controller machine,
//! as `etcnet sim --pattern networked` wires them) whose event links share one medium
//! (`proto::medium`, `transport::medium`), lock-step, in one process.
//!
//! On an unlimited medium the loops never meet: every frame offered is granted at its step, so
//! each loop is the networked simulator's run, from its first step to its last, on whichever
//! thread is free (rayon), its state in that core's cache; only a few loops are in memory at a
//! time. On a limited
//! medium they meet at every step: each of the fleet's threads (one a core) builds
//! and keeps a contiguous share of the loops and runs them up to their observer's tick of the
//! step, their event frames held at the [`Gate`]; the last thread to get there arbitrates the
//! frames of all loops (the one sync point of the step, [`meet`]) and wakes the others; then
//! every loop is granted its frames, its controller acts, and it runs up to the next step's
//! tick. Either way the results are the same, bit for bit. Each loop keeps running sums, never
//! its trace: memory grows with the loops, not with the steps.

mod meet;
pub mod summary;
pub mod sweep;
pub mod vary;

use std::borrow::Borrow;
use std::cell::Cell;
use std::ops::ControlFlow;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};
use controller_node::ControllerNode;
use observer_node::ObserverNode;
use plant_node::PlantNode;
use proto::medium::MediumConfig;
pub use proto::medium::MediumCount;
use proto::{Machine, NodeId, Override, Pattern, Scenario, Time};
use rayon::prelude::*;
use transport::endpoint::Endpoint;
use transport::link::Lossy;
use transport::medium::{Claim, Gate};
use transport::memory::{Hub, Memory};

use crate::joined::Joiner;
use crate::simulate::{PACE, settle, simulate_with};
use crate::summary::{Figures, Tally};
use crate::trace::Record;
use crate::trajectory::{Divergence, find_divergence};

pub use vary::Vary;

/// On a limited medium the fleet has a thread for every this many loops, at most one a core
/// (rayon's count): the meeting of the threads at each step (a wake-up) costs more than a few
/// loop-steps.
const MIN_PER_THREAD: usize = 256;

/// A fleet's loops before they are made: each one's scenario, and what a loop holds, as the
/// memory was checked with ([`loop_bytes`]).
#[derive(Debug)]
pub struct Loops {
    pub scenarios: Vec<Arc<Scenario>>,
    pub loop_bytes: u64,
}

/// The `loops` loops of a fleet: `set` then each `--vary`'s value for the loop, the `--vary`
/// rules drawn under `seed` (`vary`), once the memory they need is known to be there
/// ([`check_loops`]). Loaded in parallel; the first refusal is the error, naming the loop and the
/// key. Without `--vary` every loop shares one scenario.
pub fn loops(name: &str, set: &[Override], vary: &[Vary], loops: usize, seed: u64) -> Result<Loops> {
    if loops == 0 {
        anyhow::bail!("--loops 0: a fleet has at least one loop");
    }
    // Before anything is made for each loop, the estimate of the loops without their `--vary`
    // values (which change values, not sizes).
    let base = Arc::new(Scenario::load(name, set)?);
    let loop_bytes = loop_bytes(&base, !vary.is_empty());
    check_loops(loops, loop_bytes, available_memory())?;
    if vary.is_empty() {
        return Ok(Loops { scenarios: vec![base; loops], loop_bytes });
    }
    let values: Vec<Vec<String>> =
        vary.iter().enumerate().map(|(j, v)| v.values(loops, seed, j as u64)).collect();
    let load = |i: usize| {
        let mut o = set.to_vec();
        for (v, values) in vary.iter().zip(&values) {
            let text = format!("{}={}", v.key, values[i]);
            o.push(text.parse().map_err(|e: String| anyhow::anyhow!("--vary {v}: loop {i}: {e}"))?);
        }
        let here = || {
            format!(
                "--vary {}: loop {i}",
                vary.iter().map(Vary::to_string).collect::<Vec<_>>().join(" --vary ")
            )
        };
        Scenario::load(name, &o).map(Arc::new).with_context(here)
    };
    let scenarios = (0..loops).into_par_iter().map(load).collect::<Result<_>>()?;
    Ok(Loops { scenarios, loop_bytes })
}

/// What one loop holds where the heap cannot be measured ([`loop_bytes`]): 80 KiB, about the
/// most measured of the shipped scenarios' loops (`chain6` with `link.event.delay=3`: 77 KiB;
/// `paper_watch` 10 KiB).
pub const LOOP_BYTES: u64 = 80 << 10;

/// The most loops a fleet has, whatever the memory: ten million.
pub const MAX_LOOPS: usize = 10_000_000;

/// The loops (and scenarios) [`loop_bytes`] makes to measure: enough that the few blocks a size
/// glibc keeps for reuse per thread (its tcache, 7 a size, which it counts as in use) are lost in
/// them; fewer, down to 2, for loops that run long to warm up (a long delay bound), each of
/// which holds that much more: at most [`WARM_STEPS`] loop-steps in all, or two loops' warm-up.
const COPIES: usize = 64;

/// The loop-steps [`loop_bytes`] runs at most (a few tens of milliseconds).
const WARM_STEPS: u64 = 64 * 100;

/// The steps a measured loop runs beyond three times its delay bound `D` (its histories hold
/// `n + 3D` steps): its buffers have grown to their size by then.
const WARM: u64 = 40;

/// Refuses, before anything is allocated for them, more loops than [`MAX_LOOPS`] or than the
/// `available` memory holds (in bytes, if known) at `per_loop` bytes a loop, with the estimate.
pub fn check_loops(loops: usize, per_loop: u64, available: Option<u64>) -> Result<()> {
    let need = (loops as u64).saturating_mul(per_loop);
    let gib = |bytes: u64| bytes as f64 / f64::from(1u32 << 30);
    let estimate = format!("about {:.1} GiB, {:.1} KiB a loop", gib(need), per_loop as f64 / 1024.0);
    if loops > MAX_LOOPS {
        anyhow::bail!("--loops {loops}: a fleet has at most {MAX_LOOPS} loops (these would need {estimate})");
    }
    if let Some(available) = available.filter(|&a| need > a) {
        anyhow::bail!(
            "--loops {loops}: the fleet would need {estimate}, more than the {:.1} GiB of memory available",
            gib(available)
        );
    }
    Ok(())
}

/// What a loop of `s` holds in a fleet whose loops are all in memory at once (a limited medium;
/// on an unlimited one a loop is in memory only while it runs), measured: the heap's growth
/// while [`COPIES`] of the loop are made and run a while (every frame granted), a share of it
/// each, and what the fleet keeps beside a loop (its claim, grant and result);
/// with `own_scenarios` (`--vary`) its scenario too, twice (the fleet's and its loop's copy).
/// Every loop of a fleet alike: `--vary` changes values, not sizes. [`LOOP_BYTES`] where the
/// heap cannot be measured. (Frames held for the medium, `overflow = "delay"`, come on top:
/// at most [`transport::medium::MAX_HELD`] a loop.)
fn loop_bytes(s: &Arc<Scenario>, own_scenarios: bool) -> u64 {
    let Some(before) = heap_in_use() else { return LOOP_BYTES };
    let warm = (WARM + 3 * s.link.bound(&PACE)).min(s.steps);
    let copies = usize::try_from(WARM_STEPS / warm.max(1)).unwrap_or(COPIES).clamp(2, COPIES);
    let scenarios: Vec<Arc<Scenario>> = (0..copies).map(|_| Arc::new(Scenario::clone(s))).collect();
    let scenario = heap_in_use().map_or(0, |h| h.saturating_sub(before)) / copies as u64;
    drop(scenarios);
    let before = heap_in_use().unwrap_or(before);
    let loops: Vec<Member> = (0..copies).map(|_| Member::warm(s, warm)).collect();
    let grown = heap_in_use().map_or(0, |h| h.saturating_sub(before)) / copies as u64;
    drop(loops);
    let beside =
        size_of::<Claim>() + size_of::<usize>() + size_of::<LoopResult>() + size_of::<Arc<Scenario>>();
    grown + beside as u64 + if own_scenarios { 2 * scenario } else { 0 }
}

/// The bytes the allocator has handed out and not had back (glibc's `mallinfo2`: its arenas'
/// chunks in use and its mapped blocks), if it says.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn heap_in_use() -> Option<u64> {
    // SAFETY: mallinfo2 takes nothing and only reads the allocator's counts.
    let m = unsafe { libc::mallinfo2() };
    u64::try_from(m.uordblks + m.hblkhd).ok()
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn heap_in_use() -> Option<u64> {
    None
}

/// The memory available to a new allocation (`MemAvailable` of `/proc/meminfo`), in bytes, if
/// the system says.
fn available_memory() -> Option<u64> {
    let [kib] = crate::files::proc_kb("/proc/meminfo", ["MemAvailable:"]);
    kib.map(|kib| kib.saturating_mul(1024))
}

/// One loop of the fleet: its three machines over their in-memory transports behind its link
/// model, the observer's behind the medium's [`Gate`], and its running sums. Made and run on
/// one thread (the in-memory transport's queues are not shared between threads).
struct Member {
    plant: (PlantNode, Endpoint<Lossy<Memory>>),
    observer: (ObserverNode, Endpoint<Gate<Lossy<Memory>>>),
    controller: (ControllerNode, Endpoint<Lossy<Memory>>),
    clock: Cell<Time>,
    /// The queues of its transports.
    hub: Hub,
    rows: Joiner,
    tally: Tally,
    divergence: Option<Divergence>,
    /// With `trace`: every record (tests; memory grows with the steps).
    records: Option<Vec<Record>>,
    ended: bool,
}

impl Member {
    /// The loop of `s` (shared by its machines, and with other loops of the same scenario).
    fn new(s: &Arc<Scenario>, trace: bool) -> Self {
        let hub = Hub::new();
        let lossy = |node| Lossy::new(hub.attach(node, PACE.clock), &s.link, node, &PACE);
        let mut m = Self {
            plant: (PlantNode::new(s, PACE), Endpoint::new(lossy(NodeId::Plant), s.n)),
            observer: (
                ObserverNode::new(s.clone(), PACE),
                Endpoint::new(Gate::new(lossy(NodeId::Observer)), s.n),
            ),
            controller: (ControllerNode::new(s.clone(), PACE), Endpoint::new(lossy(NodeId::Controller), s.n)),
            clock: Cell::new(0),
            hub: hub.clone(),
            rows: Joiner::default(),
            tally: Tally::default(),
            divergence: None,
            records: trace.then(Vec::new),
            ended: false,
        };
        m.plant.0.start(0);
        m.observer.0.start(0);
        m.controller.0.start(0);
        m.advance();
        m
    }

    /// The loop of `s` run `steps` steps alone, every frame it offers granted ([`loop_bytes`]).
    fn warm(s: &Arc<Scenario>, steps: u64) -> Self {
        let mut m = Self::new(s, false);
        for _ in 0..steps {
            if m.ended {
                break;
            }
            let offered = m.gate().waiting();
            m.grant(offered, proto::medium::Overflow::Drop);
        }
        m
    }

    fn gate(&mut self) -> &mut Gate<Lossy<Memory>> {
        self.observer.1.transport()
    }

    /// Runs the loop until it waits for the medium (its observer has ticked the step) or has
    /// ended: every node done, one failed, or a signal diverged.
    fn advance(&mut self) {
        let (tally, divergence, records) = (&mut self.tally, &mut self.divergence, &mut self.records);
        let mut take = |r: &Record| {
            tally.add(r);
            *divergence = find_divergence(r);
            if let Some(kept) = records {
                kept.push(r.clone());
            }
            if divergence.is_some() { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
        };
        let settled = settle(
            &mut self.plant,
            &mut self.observer,
            &mut self.controller,
            &self.clock,
            Some(&mut self.rows),
            &mut take,
            || self.hub.is_idle(),
        );
        self.ended = !settled || !self.gate().ticked();
    }

    /// Its state toward the CPU's caches ([`proto::machine::prefetch`]): the loop's own
    /// struct and the observer's and the controller's numbers (asking for the rest of its heap
    /// blocks too, its transport's buffers, its rows, measured no better).
    fn prefetch(&self) {
        proto::machine::prefetch(self);
        self.observer.0.prefetch();
        self.controller.0.prefetch();
    }

    fn claim(&mut self) -> Claim {
        let waiting = if self.ended { 0 } else { self.gate().waiting() };
        Claim { waiting, margin: self.observer.0.margin() }
    }

    fn grant(&mut self, frames: usize, overflow: proto::medium::Overflow) {
        // The in-memory transport fails only on a channel the node does not publish: a bug.
        self.gate().grant(frames, overflow).expect("the observer sends on its own channels");
        self.advance();
    }

    fn result(mut self) -> LoopResult {
        let held = self.gate().waiting() as u64;
        let medium = self.gate().counts();
        LoopResult {
            figures: self.tally.figures(self.divergence.as_ref().map(Divergence::to_string)),
            medium: MediumCount {
                offered: medium.offered,
                delivered: medium.delivered,
                dropped: medium.dropped,
                delayed: medium.delayed,
                held,
            },
            records: self.records.unwrap_or_default(),
        }
    }
}

/// One loop's run.
#[derive(Debug, Clone)]
pub struct LoopResult {
    pub figures: Figures,
    pub medium: MediumCount,
    /// Its trace, if the fleet was run with `trace`.
    pub records: Vec<Record>,
}

/// A loop on a medium that grants every frame at its step, as if it were its own: the networked
/// simulator's run of `s` (no gate; the medium's counts are the event link's), its records kept
/// with `trace`; it ends at the step `stop` is set in.
fn alone(s: &Scenario, trace: bool, stop: &AtomicBool) -> LoopResult {
    let (mut tally, mut records) = (Tally::default(), trace.then(Vec::new));
    let end = simulate_with(s, Pattern::Networked, |r| {
        tally.add(r);
        if let Some(kept) = &mut records {
            kept.push(r.clone());
        }
        if stop.load(Ordering::Relaxed) { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
    });
    let offered = crate::links::event_link(&end.links).messages;
    LoopResult {
        figures: tally.figures(end.divergence.as_ref().map(Divergence::to_string)),
        medium: MediumCount { offered, delivered: offered, dropped: 0, delayed: 0, held: 0 },
        records: records.unwrap_or_default(),
    }
}

/// Runs the loops of `scenarios` on one medium, `medium`, lock-step, until every loop has ended;
/// `progress` is told of the loop-steps done as they are (a progress bar). With `trace` each
/// loop keeps its records. `None` if `stop` was set: every loop ends at the step it was set in.
pub fn run(
    scenarios: &[impl Borrow<Scenario> + Sync],
    medium: &MediumConfig,
    trace: bool,
    progress: impl Fn(u64) + Sync,
    stop: &AtomicBool,
) -> Option<Vec<LoopResult>> {
    let results = run_until(scenarios, medium, trace, progress, stop);
    (!stop.load(Ordering::Relaxed)).then_some(results)
}

/// [`run`], the loops' results of the steps they had done when `stop` was set.
fn run_until(
    scenarios: &[impl Borrow<Scenario> + Sync],
    medium: &MediumConfig,
    trace: bool,
    progress: impl Fn(u64) + Sync,
    stop: &AtomicBool,
) -> Vec<LoopResult> {
    if medium.capacity.is_none() {
        return scenarios
            .par_iter()
            .map(|s| {
                let result = alone(s.borrow(), trace, stop);
                progress(result.figures.steps);
                result
            })
            .collect();
    }
    let threads = rayon::current_num_threads().min(scenarios.len().div_ceil(MIN_PER_THREAD)).max(1);
    let share = scenarios.len().div_ceil(threads).max(1);
    let meeting = meet::Meeting::new(scenarios.len().div_ceil(share), scenarios.len(), medium);
    let run_share = &|i: usize| {
        let part = &scenarios[i * share..((i + 1) * share).min(scenarios.len())];
        let mut last: Option<Arc<Scenario>> = None;
        let members = part
            .iter()
            .map(|s| {
                let s: &Scenario = s.borrow();
                let shared = match last.take() {
                    Some(same) if *same == *s => same,
                    _ => Arc::new(s.clone()),
                };
                let member = Member::new(&shared, trace);
                last = Some(shared);
                member
            })
            .collect();
        meeting.run(i * share, members, &progress, stop)
    };
    std::thread::scope(|scope| {
        let others: Vec<_> = (1..meeting.threads()).map(|i| scope.spawn(move || run_share(i))).collect();
        let mut results = run_share(0);
        for other in others {
            results.extend(other.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic)));
        }
        results
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::medium::{Overflow, Protocol};

    /// `loops` loops of `paper_watch`, `steps` steps, each from its own `x1(0)`.
    fn spread(loops: usize, steps: u64) -> Vec<Scenario> {
        let s = Scenario::load("paper_watch", &[format!("steps={steps}").parse().unwrap()]).unwrap();
        (0..loops)
            .map(|i| {
                let mut s = s.clone();
                s.plant.x0[0] = -0.3 + 0.6 * i as f64 / loops as f64;
                s
            })
            .collect()
    }

    /// The fleet's results on `threads` threads, every bit written out.
    fn on(threads: usize, loops: &[Scenario], medium: &MediumConfig) -> (String, Vec<LoopResult>) {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        let results = pool.install(|| run(loops, medium, false, |_| {}, &AtomicBool::new(false)));
        let results = results.expect("not stopped");
        (format!("{results:?}"), results)
    }

    #[test]
    fn a_stop_ends_the_fleet_on_every_thread_and_alone() {
        let loops = spread(600, 400);
        let limited = MediumConfig { capacity: Some(150), ..MediumConfig::default() };
        for medium in [limited, MediumConfig::default()] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap();
            let (stop, steps) = (AtomicBool::new(false), std::sync::atomic::AtomicU64::new(0));
            let stopped = pool.install(|| {
                run(
                    &loops,
                    &medium,
                    false,
                    |n| {
                        steps.fetch_add(n, Ordering::Relaxed);
                        stop.store(true, Ordering::Relaxed);
                    },
                    &stop,
                )
            });
            assert!(stopped.is_none(), "{medium:?}");
            assert!(steps.into_inner() < 600 * 400, "{medium:?}: the loops ended early");
        }
    }

    #[test]
    fn the_threads_sharing_a_limited_medium_change_nothing() {
        let loops = spread(600, 40);
        for protocol in [Protocol::RoundRobin, Protocol::Priority] {
            let medium = MediumConfig { capacity: Some(150), protocol, overflow: Overflow::Delay };
            let (one, results) = on(1, &loops, &medium);
            assert_eq!(one, on(3, &loops, &medium).0, "{protocol}");
            assert!(
                results.iter().map(|r| r.medium.delayed).sum::<u64>() > 0,
                "{protocol}: the medium is full"
            );
        }
    }

    #[test]
    fn loops_run_alone_on_an_unlimited_medium_are_those_of_a_medium_that_never_fills() {
        let loops = spread(300, 60);
        let never_full = MediumConfig { capacity: Some(u64::MAX), ..MediumConfig::default() };
        assert_eq!(on(2, &loops, &MediumConfig::default()).0, on(2, &loops, &never_full).0);
        let (counted, total) = (std::sync::atomic::AtomicU64::new(0), 300 * 60);
        let results = run(
            &loops,
            &MediumConfig::default(),
            false,
            |n| {
                counted.fetch_add(n, Ordering::Relaxed);
            },
            &AtomicBool::new(false),
        );
        assert_eq!(results.expect("not stopped").len(), 300);
        assert_eq!(counted.into_inner(), total, "progress counts every loop-step");
    }

    #[test]
    fn too_many_loops_are_refused_up_front_with_the_estimate() {
        check_loops(1000, 40 << 10, Some(1 << 30)).unwrap();
        check_loops(1000, 40 << 10, None).unwrap();
        let e = check_loops(4_000_000, 40 << 10, Some(8 << 30)).unwrap_err().to_string();
        assert!(e.contains("--loops 4000000") && e.contains("152.6 GiB") && e.contains("8.0 GiB"), "{e}");
        assert!(e.contains("40.0 KiB a loop"), "{e}");
        let e = check_loops(usize::MAX, 1, None).unwrap_err().to_string();
        assert!(e.contains("at most 10000000 loops"), "{e}");
        // Refused before a scenario is cloned for each loop.
        let e = loops("paper_watch", &[], &[], usize::MAX, 0).unwrap_err().to_string();
        assert!(e.contains("at most"), "{e}");
    }
}
