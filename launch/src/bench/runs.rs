//! The measurements through the launcher: the three-process lock-step loop and real-time runs,
//! the in-process step, and the platform's own sleep jitter.

use std::time::{Duration, Instant};

use anyhow::{Result, anyhow, bail};
use proto::{Channel, Clock, Pattern, Scenario};
use sim::joined::quantile;
use transport::Wait;

use super::*;
use crate::PaceArgs;
use crate::launcher::{LaunchOptions, Launched, launch};
use crate::network::Network;

/// The lateness of `steps` wake-ups every `period` in one process with nothing else to do (a
/// sleep to 100 us before each instant, then a spin): the OS's (or VM's) own jitter, the best a
/// process can keep, beside which the nodes' jitter is read.
pub(crate) fn sleep_only(period: Duration, steps: u64) -> Result<[f64; 3]> {
    let spin = Duration::from_micros(100);
    let t0 = Instant::now();
    let mut late: Vec<u64> = (1..=steps)
        .map(|k| {
            interrupted()?;
            let t = t0 + period.mul_f64(k as f64);
            let now = Instant::now();
            if t > now + spin {
                std::thread::sleep(t - now - spin);
            }
            while Instant::now() < t {
                std::hint::spin_loop();
            }
            Ok(Instant::now().duration_since(t).as_nanos() as u64)
        })
        .collect::<Result<_>>()?;
    late.sort_unstable();
    let us = |v: u64| v as f64 / 1000.0;
    Ok([us(quantile(&late, 0.5)), us(quantile(&late, 0.99)), us(*late.last().unwrap_or(&0))])
}

/// One `etcnet run` of `s` through the launcher; fails unless all three nodes finished.
pub(crate) fn three_processes(
    s: &Scenario,
    clock: Clock,
    period_ms: f64,
    wait: Wait,
    network: Network,
) -> Result<Launched> {
    let paced = if clock == Clock::Realtime { s.steps as f64 * period_ms / 1000.0 } else { 0.0 };
    let opts = LaunchOptions {
        program: std::env::current_exe()?,
        scenario_toml: s.to_toml(),
        pace: PaceArgs { clock, period_ms, wait: Some(wait), ..PaceArgs::DEFAULT },
        network,
        tls: false,
        timeout: Duration::from_secs_f64(60.0 + 2.0 * paced + s.steps as f64 * 1e-3),
        record_dir: None,
        live: false,
        medium: false,
        watch: None,
    };
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    let l = runtime.block_on(launch(&opts, &mut |_| {}))?;
    // A signal the launcher forwarded to the run's nodes is the bench's stop too.
    interrupted()?;
    if let Some(why) = &l.stopped {
        bail!("run {} {why}", l.run_id);
    }
    if let Some(f) = l.failure() {
        bail!("run {}: the {} node {}", l.run_id, f.node, f.how());
    }
    if !l.leftovers.is_empty() {
        tracing::warn!("run {} left {:?}", l.run_id, l.leftovers);
    }
    Ok(l)
}

/// What one lock-step `etcnet run` measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LockstepRun {
    /// The plant's loop per step, in microseconds.
    pub step_us: f64,
    /// One round's median and 99th percentile, in microseconds.
    pub round_us_p50: f64,
    pub round_us_p99: f64,
    pub events: u64,
}

/// One lock-step `etcnet run` of `s` over `network`, timed by its plant node.
pub(crate) fn lockstep_run(s: &Scenario, mode: Wait, network: Network) -> Result<LockstepRun> {
    let l = three_processes(s, Clock::Lockstep, 10.0, mode, network)?;
    let plant = l.report(proto::NodeId::Plant).ok_or_else(|| anyhow!("the plant node left no report"))?;
    if plant.loop_ns == 0 || plant.steps != s.steps {
        bail!("the plant node timed {} of {} steps", plant.steps, s.steps);
    }
    let events =
        l.report(proto::NodeId::Observer).and_then(|r| r.sent.get(&Channel::Event)).map_or(0, |c| c.messages);
    let us = |q| l.timings.quantile(q) as f64 / 1000.0;
    Ok(LockstepRun {
        step_us: plant.loop_ns as f64 / s.steps as f64 / 1000.0,
        round_us_p50: us(0.5),
        round_us_p99: us(0.99),
        events,
    })
}

/// The median one-way latency of `channel`'s frame in `mode`, from the ping-pong rows (the
/// median: the mean of a few thousand round trips on a shared machine is its neighbours' load).
pub(crate) fn hop(pp: &[PingPong], mode: Wait, channel: Channel) -> f64 {
    pp.iter()
        .find(|p| p.wait == mode && p.frame == channel.service())
        .map(|p| p.one_way_us_p50)
        .expect("every channel's frame was measured")
}

/// The lock-step row of `mode` from its measurements.
pub(crate) fn lockstep_row(
    s: &Scenario,
    mode: Wait,
    pp: &[PingPong],
    run: LockstepRun,
    ring_us: f64,
    compute_us: f64,
) -> Lockstep {
    let step_us = run.step_us;
    let hops: [f64; HOPS] =
        [Channel::Output, Channel::SimClock, Channel::Control].map(|ch| hop(pp, mode, ch));
    Lockstep {
        wait: mode,
        scenario: s.name.clone(),
        steps: s.steps,
        events: run.events,
        step_us,
        round_us_p50: run.round_us_p50,
        round_us_p99: run.round_us_p99,
        transport_limit_us: hops.iter().sum(),
        ring_us,
        compute_us,
        ratio: ratio(step_us, &hops),
        rest_us: step_us - ring_us - compute_us,
        hardware_ratio: step_us
            / ([Channel::Output, Channel::SimClock, Channel::Control]
                .map(|ch| hop(pp, Wait::BusyPoll, ch))
                .iter()
                .sum::<f64>()
                + compute_us),
    }
}

/// The in-process run of `s` (the state machines' work and the trace records, no transport),
/// best of five, per step in microseconds.
pub(crate) fn compute_per_step(s: &Scenario) -> f64 {
    (0..5)
        .map(|_| {
            let start = Instant::now();
            std::hint::black_box(sim::simulate::simulate(s, Pattern::Networked));
            start.elapsed().as_secs_f64() * 1e6 / s.steps as f64
        })
        .fold(f64::INFINITY, f64::min)
}
