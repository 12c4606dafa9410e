//! The in-process fleet against the machine's limit, both measured in one run (BENCHMARKS.md,
//! "The fleet against the machine's limit"):
//!
//! ```text
//! cargo run --profile profiling -p sim --example fleet_limit -- LOOPS STEPS [KEY=VALUE ...]
//! ```
//!
//! First the limit: one loop of the scenario (`paper_watch`, `steps=STEPS` and the `KEY=VALUE`
//! overrides, e.g. `medium.capacity=2000 medium.protocol=priority`) simulated under the
//! centralized pattern on one thread, the fastest of three runs: its µs per step `c`, and the limit
//! `cores / c` loop-steps per second. Then `sim::fleet::run` of `LOOPS` such loops, as
//! `etcnet fleet` runs them: its wall time, its CPU time (`getrusage`), its loop-steps per second
//! against the limit, and the heap it held at its peak per loop (a counting allocator, from
//! before the loops' scenarios are made to the end of the run), and whether the fleet meets the
//! goal (at least 0.5 of the limit by wall clock, at most 10 KiB a loop). Under callgrind,
//! `--toggle-collect='fleet_limit::measured_*'` counts the fleet alone, and
//! `--toggle-collect='sim::fleet::meet::Meeting::run'` its steps alone (a limited medium; the
//! loops made before); `LIMIT_STEPS` sets the length of the limit's runs (default STEPS, at least 1,000,000:
//! under callgrind, 1 saves minutes).

use std::alloc::{GlobalAlloc, Layout, System};
use std::hint::black_box;
use std::ops::ControlFlow;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;

use proto::{Override, Pattern, Scenario};
use sim::fleet::{self, LoopResult};
use sim::simulate::simulate_with;

/// The system allocator, counting the bytes live and their peak.
struct Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every call is passed on to `System` unchanged; only counters are added.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let live = LIVE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
        PEAK.fetch_max(live, Ordering::Relaxed);
        // SAFETY: the caller's contract is `System`'s.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        // SAFETY: the caller's contract is `System`'s.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new: usize) -> *mut u8 {
        if new > layout.size() {
            let live = LIVE.fetch_add(new - layout.size(), Ordering::Relaxed) + new - layout.size();
            PEAK.fetch_max(live, Ordering::Relaxed);
        } else {
            LIVE.fetch_sub(layout.size() - new, Ordering::Relaxed);
        }
        // SAFETY: the caller's contract is `System`'s.
        unsafe { System.realloc(ptr, layout, new) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

#[inline(never)]
fn measured_fleet(scenarios: &[Arc<Scenario>]) -> Vec<LoopResult> {
    fleet::run(scenarios, &scenarios[0].medium, false, |_| {}, &AtomicBool::new(false)).expect("not stopped")
}

/// CPU seconds of this process so far (user and system).
fn cpu_seconds() -> f64 {
    // SAFETY: `getrusage` writes the struct it is given.
    let usage = unsafe {
        let mut u = std::mem::zeroed::<libc::rusage>();
        libc::getrusage(libc::RUSAGE_SELF, &mut u);
        u
    };
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    s(usage.ru_utime) + s(usage.ru_stime)
}

/// µs per step of the centralized pattern on one thread: of wall time the least of three runs,
/// of CPU time their mean (the kernel counts CPU time by its ticks: the least would be biased).
fn centralized_us(s: &Scenario) -> (f64, f64) {
    (0..3)
        .map(|_| {
            let (start, cpu) = (Instant::now(), cpu_seconds());
            let end = simulate_with(black_box(s), Pattern::Centralized, |r| {
                black_box(r);
                ControlFlow::Continue(())
            });
            assert_eq!(end.steps, s.steps, "the centralized run ended early");
            let per_step = 1e6 / s.steps as f64;
            (start.elapsed().as_secs_f64() * per_step, (cpu_seconds() - cpu) * per_step)
        })
        .fold((f64::INFINITY, 0.0), |(w, c), (w2, c2)| (w.min(w2), c + c2 / 3.0))
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (Some(loops), Some(steps)) = (args.first(), args.get(1)) else {
        eprintln!("usage: fleet_limit LOOPS STEPS [KEY=VALUE ...]");
        std::process::exit(2);
    };
    let loops: usize = loops.parse().expect("LOOPS is a count");
    let steps: u64 = steps.parse().expect("STEPS is a count");
    let mut set: Vec<Override> = vec![format!("steps={steps}").parse().expect("a key")];
    set.extend(args[2..].iter().map(|a| a.parse::<Override>().expect("KEY=VALUE")));

    let one = Scenario::load("paper_watch", &set).expect("a scenario");
    // The limit's run is long enough to time, whatever STEPS.
    let limit_steps: u64 = std::env::var("LIMIT_STEPS")
        .map_or(Ok(steps.max(1_000_000)), |v| v.parse())
        .expect("LIMIT_STEPS is a count");
    let long: Override = format!("steps={limit_steps}").parse().expect("a key");
    let (c, c_cpu) = centralized_us(
        &Scenario::load("paper_watch", &[set.clone(), vec![long]].concat()).expect("a scenario"),
    );
    let cores = rayon::current_num_threads();
    let limit = cores as f64 / c * 1e6;

    let before = LIVE.load(Ordering::Relaxed);
    PEAK.store(before, Ordering::Relaxed);
    let scenarios = fleet::loops("paper_watch", &set, &[], loops, 0).expect("the loops").scenarios;
    let (cpu, start) = (cpu_seconds(), Instant::now());
    let results = measured_fleet(&scenarios);
    let (wall, cpu) = (start.elapsed().as_secs_f64(), cpu_seconds() - cpu);
    let peak = PEAK.load(Ordering::Relaxed) - before;
    let loop_steps: u64 = results.iter().map(|r| r.figures.steps).sum();
    let events: u64 = results.iter().map(|r| r.figures.events).sum();
    let rate = loop_steps as f64 / wall;
    println!(
        "scenario paper_watch, medium {:?}, {loops} loops x {steps} steps ({loop_steps} loop-steps, {events} events)",
        one.medium
    );
    println!(
        "limit: {cores} cores / centralized step {c:.3} us = {limit:.0} loop-steps/s (the step's CPU time {c_cpu:.3} us)"
    );
    println!(
        "fleet: wall {wall:.3} s, CPU {cpu:.3} s ({:.0} % of {cores} cores), {rate:.0} loop-steps/s = {:.3} of the limit",
        100.0 * cpu / wall / cores as f64,
        rate / limit
    );
    let cpu_us = cpu * 1e6 / loop_steps as f64;
    println!(
        "per loop-step: {:.3} us of wall, {cpu_us:.3} us of CPU = {:.2}x the centralized step's CPU: \
         given the {cores} cores, {:.3} of the limit",
        wall * 1e6 / loop_steps as f64,
        cpu_us / c_cpu,
        c_cpu / cpu_us
    );
    let kib = peak as f64 / 1024.0 / loops as f64;
    println!("heap at its peak: {:.1} MiB, {kib:.2} KiB a loop", peak as f64 / 1048576.0);
    let met = |yes: bool| if yes { "met" } else { "not met" };
    println!(
        "goal: at least 0.5 of the limit ({:.3}: {}), at most 10 KiB a loop ({kib:.2}: {})",
        rate / limit,
        met(rate / limit >= 0.5),
        met(kib <= 10.0)
    );
}
