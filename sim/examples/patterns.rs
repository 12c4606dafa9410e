//! The networked in-process step against the centralized one, side by side in one run
//! (BENCHMARKS.md, "The networked step against the centralized one"):
//!
//! ```text
//! cargo run --profile profiling -p sim --example patterns -- [SCENARIO [STEPS [ROUNDS]]]
//! ```
//!
//! Both patterns run `simulate_with` on the same scenario (default `paper_watch`) for the same
//! steps (default 300,000), summing the figures as `etcnet sim` does, one after the other,
//! `ROUNDS` times (default 5), alternating which goes first. Prints each round's µs per step and
//! their ratio, then the ratio of the fastest runs of each (on a shared machine the fastest run is
//! the one least disturbed). Under callgrind, `--toggle-collect='patterns::measured_*'` counts one
//! pattern's run each (`ROUNDS=1`).

use std::hint::black_box;
use std::ops::ControlFlow;
use std::time::Instant;

use proto::{Override, Pattern, Scenario};
use sim::simulate::simulate_with;
use sim::summary::{Figures, Tally};

#[inline(never)]
fn measured_centralized(s: &Scenario) -> Figures {
    run(s, Pattern::Centralized)
}

#[inline(never)]
fn measured_networked(s: &Scenario) -> Figures {
    run(s, Pattern::Networked)
}

fn run(s: &Scenario, pattern: Pattern) -> Figures {
    let mut tally = Tally::default();
    let end = simulate_with(s, pattern, |r| {
        tally.add(r);
        ControlFlow::Continue(())
    });
    tally.figures(end.divergence.map(|d| d.to_string()))
}

/// µs per step of one run of `pattern`.
fn timed(s: &Scenario, pattern: Pattern) -> f64 {
    let start = Instant::now();
    let figures = match pattern {
        Pattern::Centralized => measured_centralized(black_box(s)),
        Pattern::Networked => measured_networked(black_box(s)),
    };
    let us = start.elapsed().as_secs_f64() * 1e6 / s.steps as f64;
    assert_eq!(figures.steps, s.steps, "{pattern}: the run ended early: {:?}", figures.diverged);
    us
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let name = args.first().map_or("paper_watch", String::as_str);
    let steps: u64 = args.get(1).map_or(Ok(300_000), |a| a.parse()).expect("STEPS is a count");
    let rounds: usize = args.get(2).map_or(Ok(5), |a| a.parse()).expect("ROUNDS is a count");
    let set: Override = format!("steps={steps}").parse().expect("a key");
    let s = Scenario::load(name, &[set]).expect("a scenario");
    println!("{name}, {steps} steps, {rounds} rounds: µs per step");
    println!("{:>6} {:>12} {:>12} {:>8}", "round", "centralized", "networked", "ratio");
    let (mut best_c, mut best_n) = (f64::INFINITY, f64::INFINITY);
    for round in 0..rounds {
        let (c, n) = if round % 2 == 0 {
            let c = timed(&s, Pattern::Centralized);
            (c, timed(&s, Pattern::Networked))
        } else {
            let n = timed(&s, Pattern::Networked);
            (timed(&s, Pattern::Centralized), n)
        };
        best_c = best_c.min(c);
        best_n = best_n.min(n);
        println!("{round:>6} {c:>12.3} {n:>12.3} {:>8.3}", n / c);
    }
    println!("{:>6} {best_c:>12.3} {best_n:>12.3} {:>8.3}", "best", best_n / best_c);
}
