//! `etcnet bench`: the transport against its physical limit, measured side by side in one run.
//!
//! 1. Raw iceoryx2 ping-pong with a second process (`etcnet bench --peer pong`, hidden), one
//!    frame size per real channel, blocking and busy-poll: one-way is half the round trip.
//! 2. The raw ring: this process as the plant, two peer processes (`--peer observer`,
//!    `--peer controller`) passing the real frames in the real order and fan-out, nothing else.
//! 3. The three-process lock-step loop (a real `etcnet run`), blocking and busy-poll: the time
//!    per step as the plant node measured it (first send to last receive, so start-up is out),
//!    against `hops x one-way latency` (hops = 3: output, tick, control), the raw ring, and the
//!    same steps in one process without transport (`etcnet::sim::simulate`).
//! 4. Over Zenoh ([`zenoh`]): raw Zenoh and TCP ping-pong across two network
//!    namespaces and on loopback, the lock-step loop over both, beside iceoryx2's.
//! 5. Real-time mode at 10 ms and 1 ms: sampling jitter and deadline misses, beside the jitter
//!    of the same schedule kept by one idle process (the platform's own).
//!
//! Each peer process is reaped and each measurement's [`RunScope`] removed before the next.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use clap::{Args, ValueEnum};
use etcnet::launch::{LaunchOptions, Launched, fresh_run_id, launch};
use etcnet::joined::{Timing, quantile, timing};
use proto::codec::{self, encode};
use proto::{Channel, Clock, Control, Event, Output, Pattern, Scenario, Tick};
use etcnet::network::Network;
use serde::{Deserialize, Serialize};
use transport::iox2::Ports;
use transport::{RunScope, Wait};

use crate::cli::common::{Failure, write_json};

pub mod zenoh;

/// Sequential transport hops per lock-step step: output, tick, control.
pub const HOPS: usize = 3;
/// What the ping side sends to end a pong process (shorter than any codec frame's header).
const STOP: &[u8] = b"stop";
/// A pong process that hears nothing for this long gives up.
const PONG_IDLE: Duration = Duration::from_secs(10);
const CONNECT: Duration = Duration::from_secs(10);

#[derive(Args)]
pub struct BenchArgs {
    /// Steps of each three-process run (lock-step and real-time); at least 3000 for the record.
    #[arg(long, default_value_t = 3000)]
    steps: u64,
    /// Ping-pong round trips per frame size and wait mode (after 10 % more for warm-up).
    #[arg(long, default_value_t = 20000)]
    rounds: usize,
    /// Measure each row this many times, interleaved, and keep the best (the least disturbed).
    #[arg(long, default_value_t = 3)]
    repeat: usize,
    /// The scenario of the three-process runs (`paper`: events are rare, so a step is the 3 hops).
    #[arg(long, default_value = "paper")]
    scenario: String,
    /// Skip the real-time runs (3000 steps at 10 ms take 30 s, and as long again for the
    /// sleep-only baseline).
    #[arg(long)]
    no_realtime: bool,
    /// Skip the Zenoh rows (ping-pong and lock-step across namespaces and on loopback).
    #[arg(long)]
    no_zenoh: bool,
    /// Zenoh's own json5 configuration for the raw Zenoh ping-pong (to compare its settings; the
    /// lock-step runs keep etcnet's).
    #[arg(long, value_name = "FILE.json5")]
    zenoh_config: Option<PathBuf>,
    /// Also write the table as JSON here.
    #[arg(long, value_name = "F.json")]
    json: Option<PathBuf>,
    /// Subscribers of the raw ring's control frame: 2 as in the real system (plant and
    /// observer); 1 (plant only) shows what the second costs.
    #[arg(long, default_value_t = 2, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=2))]
    ring_fanout: usize,
    /// Internal: be this peer of a raw measurement (`pong`: echo every frame until `stop`;
    /// `observer`, `controller`: the raw three-process ring).
    #[arg(long, hide = true, value_enum, requires = "run_id")]
    peer: Option<Peer>,
    /// Internal: be this peer of a Zenoh or TCP measurement.
    #[arg(long, hide = true, value_enum, requires = "run_id")]
    zenoh_peer: Option<crate::cli::bench::zenoh::Peer>,
    /// Internal: the peer's run id.
    #[arg(long, hide = true)]
    run_id: Option<String>,
    /// Internal: the Zenoh or TCP peer's endpoint to listen on.
    #[arg(long, hide = true)]
    listen: Option<String>,
    /// Internal: the Zenoh or TCP peer's endpoint to connect to.
    #[arg(long, hide = true)]
    connect: Option<String>,
    /// Internal: the peer's wait mode.
    #[arg(long, hide = true, default_value_t = Wait::Blocking)]
    wait: Wait,
}

/// The hidden peer processes of the raw measurements.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Peer {
    Pong,
    Observer,
    Controller,
}

/// A wait mode in the JSON, as on the command line.
fn wait_name<S: serde::Serializer>(w: &Wait, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(w.as_str())
}

/// A wait mode from the JSON (a hidden peer's measurement).
fn wait_parse<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Wait, D::Error> {
    String::deserialize(d)?.parse().map_err(serde::de::Error::custom)
}

/// Where the figures came from.
#[derive(Debug, Clone, Serialize)]
pub struct Machine {
    pub nproc: usize,
    pub cpu: String,
    pub kernel: String,
    /// `/proc/loadavg`'s 1, 5, 15 minute averages when the bench started and when it ended.
    pub load_start: String,
    pub load_end: String,
}

fn read_trimmed(path: &str) -> String {
    std::fs::read_to_string(path).map(|s| s.trim().to_string()).unwrap_or_else(|_| "?".into())
}

fn load() -> String {
    read_trimmed("/proc/loadavg").split_whitespace().take(3).collect::<Vec<_>>().join(" ")
}

fn machine(load_start: String) -> Machine {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| t.lines().find(|l| l.starts_with("model name")).and_then(|l| l.split_once(':')).map(|(_, v)| v.trim().to_string()))
        .unwrap_or_else(|| "?".into());
    Machine {
        nproc: std::thread::available_parallelism().map_or(0, |n| n.get()),
        cpu,
        kernel: read_trimmed("/proc/sys/kernel/osrelease"),
        load_start,
        load_end: load(),
    }
}

/// One frame size over the raw transport, one wait mode.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PingPong {
    /// The channel whose frame size this is.
    pub frame: String,
    pub bytes: usize,
    #[serde(serialize_with = "wait_name", deserialize_with = "wait_parse")]
    pub wait: Wait,
    pub rounds: usize,
    /// One-way latency (half the round trip), in microseconds.
    pub one_way_us_p50: f64,
    pub one_way_us_p99: f64,
    pub one_way_us_mean: f64,
}

/// The three-process lock-step loop, one wait mode.
#[derive(Debug, Clone, Serialize)]
pub struct Lockstep {
    #[serde(serialize_with = "wait_name")]
    pub wait: Wait,
    pub scenario: String,
    pub steps: u64,
    pub events: u64,
    /// The plant's loop (first send to last receive) over the steps, in microseconds.
    pub step_us: f64,
    /// Percentiles of one round, the plant's `y(k)` sent to its `u(k)` received, in
    /// microseconds (`NodeReport::round_ns`).
    pub round_us_p50: f64,
    pub round_us_p99: f64,
    /// `hops x` the raw one-way latency: the sum of the median one-way latencies of the output,
    /// tick and control frame sizes, same wait mode, in microseconds.
    pub transport_limit_us: f64,
    /// The raw ring: three processes passing the real channels' frames in the real order and
    /// fan-out (control to two), no codec, no state machine; per step, in microseconds.
    pub ring_us: f64,
    /// The same steps in one process without transport (`simulate`), per step, in microseconds.
    pub compute_us: f64,
    /// `step_us / transport_limit_us`.
    pub ratio: f64,
    /// `step_us - ring_us - compute_us`: what the node shells add on top.
    pub rest_us: f64,
    /// `step_us / (busy-poll's 3 x 1-way + compute_us)`: against the best the hardware
    /// allows (the busy-poll hops, and the in-process step).
    pub hardware_ratio: f64,
}

/// A real-time run.
#[derive(Debug, Clone, Serialize)]
pub struct Realtime {
    pub scenario: String,
    pub steps: u64,
    #[serde(serialize_with = "wait_name")]
    pub wait: Wait,
    #[serde(flatten)]
    pub timing: Timing,
    /// The platform alone: one process keeping the plant's schedule the plant's way (sleep,
    /// then spin through the last 100 us), no transport, no work; lateness in microseconds.
    pub sleep_only_us_p50: f64,
    pub sleep_only_us_p99: f64,
    pub sleep_only_us_max: f64,
}

/// The lateness of `steps` wake-ups every `period`, kept the way the plant node keeps its
/// schedule, in one process with nothing else to do: the OS's (or VM's) own jitter.
fn sleep_only(period: Duration, steps: u64) -> [f64; 3] {
    let spin = Duration::from_micros(100);
    let t0 = Instant::now();
    let mut late: Vec<u64> = (1..=steps)
        .map(|k| {
            let t = t0 + period.mul_f64(k as f64);
            let now = Instant::now();
            if t > now + spin {
                std::thread::sleep(t - now - spin);
            }
            while Instant::now() < t {
                std::hint::spin_loop();
            }
            Instant::now().duration_since(t).as_nanos() as u64
        })
        .collect();
    late.sort_unstable();
    let us = |v: u64| v as f64 / 1000.0;
    [us(quantile(&late, 0.5)), us(quantile(&late, 0.99)), us(*late.last().unwrap_or(&0))]
}

/// Everything `etcnet bench` measured.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub machine: Machine,
    pub ping_pong: Vec<PingPong>,
    pub hops: usize,
    pub lockstep: Vec<Lockstep>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub zenoh: Option<crate::cli::bench::zenoh::ZenohBench>,
    pub realtime: Vec<Realtime>,
}

/// A real frame of each channel, as the nodes send it (the event for `n`).
pub fn frames(n: usize) -> Vec<(String, Vec<u8>)> {
    vec![
        (Channel::Output.service().to_string(), encode(&Output { k: 1, y: 0.25 })),
        (Channel::SimClock.service().to_string(), encode(&Tick { k: 1, events: 0 })),
        (Channel::Control.service().to_string(), encode(&Control { k: 1, u: 0.5, w_next: 1e-5, ack: Some(1) })),
        (format!("{} (n = {n})", Channel::Event.service()), encode(&Event { k: 1, xhat: vec![0.1; n], chi: vec![0.2; n] })),
    ]
}

/// `step / sum(hops)`: how many times the raw transport's limit a step takes.
pub fn ratio(step_us: f64, hop_us: &[f64]) -> f64 {
    step_us / hop_us.iter().sum::<f64>()
}

/// The pong side: echo every frame on `pong` as it came on `ping`, until [`STOP`].
fn pong(run_id: &str, wait: Wait) -> Result<()> {
    transport::quiet_iceoryx_logs();
    let scope = RunScope::new(run_id)?;
    let t = Ports::open(&scope, "bench-pong")?;
    let mut rx = t.subscriber("ping", codec::MAX_FRAME, wait)?;
    let mut tx = t.publisher("pong", codec::MAX_FRAME)?;
    tx.wait_for_subscribers(1, CONNECT)?;
    rx.wait_for_publisher(CONNECT)?;
    loop {
        let frame = rx.recv_timeout(PONG_IDLE)?.ok_or_else(|| anyhow!("no frame for {PONG_IDLE:?}"))?;
        if frame == STOP {
            return Ok(());
        }
        tx.send(&frame)?;
    }
}

/// Starts `etcnet bench --peer <peer>` in `scope`.
fn spawn_peer(peer: Peer, scope: &RunScope, mode: Wait, fanout: usize) -> Result<std::process::Child> {
    let name = |v: Option<clap::builder::PossibleValue>| v.expect("no skipped variants").get_name().to_string();
    Command::new(std::env::current_exe()?)
        .args(["bench", "--peer", &name(peer.to_possible_value()), "--run-id", scope.run_id()])
        .args(["--wait", mode.as_str()])
        .args(["--ring-fanout", &fanout.to_string()])
        .stdin(Stdio::null())
        .spawn()
        .with_context(|| format!("cannot start the {peer:?} peer process"))
}

/// The ping side: `rounds` round trips per frame with a pong process in `mode`.
fn ping_pong(mode: Wait, rounds: usize) -> Result<Vec<PingPong>> {
    let scope = RunScope::new(&fresh_run_id())?;
    let result = (|| {
        let t = Ports::open(&scope, "bench-ping")?;
        let mut rx = t.subscriber("pong", codec::MAX_FRAME, mode)?;
        let mut tx = t.publisher("ping", codec::MAX_FRAME)?;
        let mut child = spawn_peer(Peer::Pong, &scope, mode, 1)?;
        let measured = (|| {
            tx.wait_for_subscribers(1, CONNECT)?;
            rx.wait_for_publisher(CONNECT)?;
            let mut out = Vec::new();
            for (name, frame) in frames(2) {
                let mut one_way = Vec::with_capacity(rounds);
                for i in 0..rounds + rounds / 10 {
                    let start = Instant::now();
                    tx.send(&frame)?;
                    let back = rx.recv_timeout(CONNECT)?.ok_or_else(|| anyhow!("the pong process went silent"))?;
                    let rtt = start.elapsed();
                    if back != frame {
                        bail!("the pong process echoed {} bytes for {}", back.len(), frame.len());
                    }
                    if i >= rounds / 10 {
                        one_way.push(rtt.as_nanos() as u64 / 2);
                    }
                }
                out.push(summarise(name, frame.len(), mode, one_way));
            }
            tx.send(STOP)?;
            Ok(out)
        })();
        if measured.is_err() {
            let _ = child.kill();
        }
        let status = child.wait()?;
        let out = measured?;
        if !status.success() {
            bail!("the pong process {status}");
        }
        Ok(out)
    })();
    scope.cleanup()?;
    result
}

pub(crate) fn summarise(frame: String, bytes: usize, wait: Wait, mut ns: Vec<u64>) -> PingPong {
    ns.sort_unstable();
    let us = |v: u64| v as f64 / 1000.0;
    PingPong {
        frame,
        bytes,
        wait,
        rounds: ns.len(),
        one_way_us_p50: us(quantile(&ns, 0.5)),
        one_way_us_p99: us(quantile(&ns, 0.99)),
        one_way_us_mean: ns.iter().sum::<u64>() as f64 / ns.len().max(1) as f64 / 1000.0,
    }
}

fn recv(rx: &mut transport::iox2::Subscriber, what: &str) -> Result<Vec<u8>> {
    rx.recv_timeout(PONG_IDLE)?.ok_or_else(|| anyhow!("no {what} frame for {PONG_IDLE:?}"))
}

/// The raw ring's observer: on each output frame (after the first, also the control frame of
/// the step before, like the node, unless `fanout` is 1), a tick; [`STOP`] is passed on.
fn ring_observer(run_id: &str, wait: Wait, fanout: usize) -> Result<()> {
    transport::quiet_iceoryx_logs();
    let scope = RunScope::new(run_id)?;
    let t = Ports::open(&scope, "bench-observer")?;
    let mut clock = t.publisher(Channel::SimClock.service(), codec::MAX_FRAME)?;
    let mut output = t.subscriber(Channel::Output.service(), codec::MAX_FRAME, wait)?;
    let mut control = (fanout > 1).then(|| t.subscriber(Channel::Control.service(), codec::MAX_FRAME, wait)).transpose()?;
    clock.wait_for_subscribers(Channel::SimClock.subscribers().len(), CONNECT)?;
    output.wait_for_publisher(CONNECT)?;
    if let Some(control) = &mut control {
        control.wait_for_publisher(CONNECT)?;
    }
    let tick = encode(&Tick { k: 1, events: 0 });
    for k in 0.. {
        if recv(&mut output, "output")? == STOP {
            clock.send(STOP)?;
            break;
        }
        if let Some(control) = control.as_mut().filter(|_| k > 0) {
            recv(control, "control")?;
        }
        clock.send(&tick)?;
    }
    drop((output, control));
    clock.linger(PONG_IDLE);
    Ok(())
}

/// The raw ring's controller: on each tick, a control frame to plant and observer (to the
/// plant only if `fanout` is 1).
fn ring_controller(run_id: &str, wait: Wait, fanout: usize) -> Result<()> {
    transport::quiet_iceoryx_logs();
    let scope = RunScope::new(run_id)?;
    let t = Ports::open(&scope, "bench-controller")?;
    let mut control = t.publisher(Channel::Control.service(), codec::MAX_FRAME)?;
    let mut clock = t.subscriber(Channel::SimClock.service(), codec::MAX_FRAME, wait)?;
    control.wait_for_subscribers(fanout, CONNECT)?;
    clock.wait_for_publisher(CONNECT)?;
    let frame = encode(&Control { k: 1, u: 0.5, w_next: 1e-5, ack: Some(1) });
    while recv(&mut clock, "tick")? != STOP {
        control.send(&frame)?;
    }
    Ok(())
}

/// The raw ring: this process as the plant, two peer processes as observer and controller, the
/// real channels' frames, fan-out (`fanout` 2: control to plant and observer) and order, and
/// nothing else. Per step, in microseconds.
fn ring(mode: Wait, steps: u64, fanout: usize) -> Result<f64> {
    let scope = RunScope::new(&fresh_run_id())?;
    let result = (|| {
        let t = Ports::open(&scope, "bench-plant")?;
        let mut output = t.publisher(Channel::Output.service(), codec::MAX_FRAME)?;
        let mut control = t.subscriber(Channel::Control.service(), codec::MAX_FRAME, mode)?;
        let mut children = Vec::new();
        let measured: Result<f64> = (|| {
            for peer in [Peer::Observer, Peer::Controller] {
                children.push(spawn_peer(peer, &scope, mode, fanout)?);
            }
            output.wait_for_subscribers(Channel::Output.subscribers().len(), CONNECT)?;
            control.wait_for_publisher(CONNECT)?;
            let frame = encode(&Output { k: 1, y: 0.25 });
            let start = Instant::now();
            for _ in 0..steps {
                output.send(&frame)?;
                recv(&mut control, "control")?;
            }
            let per_step = start.elapsed().as_secs_f64() * 1e6 / steps as f64;
            output.send(STOP)?;
            Ok(per_step)
        })();
        if measured.is_err() {
            children.iter_mut().for_each(|c| drop(c.kill()));
        }
        let statuses: Vec<_> = children.iter_mut().map(|c| c.wait()).collect::<Result<_, _>>()?;
        let per_step = measured?;
        if let Some(s) = statuses.iter().find(|s| !s.success()) {
            bail!("a ring peer process {s}");
        }
        Ok(per_step)
    })();
    scope.cleanup()?;
    result
}

/// One `etcnet run` of `s` through the launcher; fails unless all three nodes finished.
fn three_processes(s: &Scenario, clock: Clock, period_ms: f64, wait: Wait, network: Network) -> Result<Launched> {
    let paced = if clock == Clock::Realtime { s.steps as f64 * period_ms / 1000.0 } else { 0.0 };
    let opts = LaunchOptions {
        program: std::env::current_exe()?,
        scenario_toml: s.to_toml(),
        clock,
        period_ms,
        offset: 0.5,
        rt: etcnet::rt::RtArgs::default(),
        peer_timeout_ms: 1000,
        wait,
        network,
        tls: false,
        timeout: Duration::from_secs_f64(60.0 + 2.0 * paced + s.steps as f64 * 1e-3),
        record_dir: None,
        live: false,
        medium: false,
    };
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    let l = runtime.block_on(launch(&opts, &mut |_| {}))?;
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
    let events = l.report(proto::NodeId::Observer).and_then(|r| r.sent.get(&Channel::Event)).map_or(0, |c| c.messages);
    let mut rounds = plant.round_ns.clone();
    rounds.sort_unstable();
    let us = |q| quantile(&rounds, q) as f64 / 1000.0;
    Ok(LockstepRun {
        step_us: plant.loop_ns as f64 / s.steps as f64 / 1000.0,
        round_us_p50: us(0.5),
        round_us_p99: us(0.99),
        events,
    })
}

/// The median one-way latency of `channel`'s frame in `mode`, from the ping-pong rows (the
/// median: the mean of a few thousand round trips on a shared machine is its neighbours' load).
fn hop(pp: &[PingPong], mode: Wait, channel: Channel) -> f64 {
    pp.iter()
        .find(|p| p.wait == mode && p.frame == channel.service())
        .map(|p| p.one_way_us_p50)
        .expect("every channel's frame was measured")
}

/// The lock-step row of `mode` from its measurements.
fn lockstep_row(s: &Scenario, mode: Wait, pp: &[PingPong], run: LockstepRun, ring_us: f64, compute_us: f64) -> Lockstep {
    let step_us = run.step_us;
    let hops: [f64; HOPS] = [Channel::Output, Channel::SimClock, Channel::Control].map(|ch| hop(pp, mode, ch));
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
            / ([Channel::Output, Channel::SimClock, Channel::Control].map(|ch| hop(pp, Wait::BusyPoll, ch)).iter().sum::<f64>()
                + compute_us),
    }
}

/// The in-process run of `s` (the state machines' work and the trace records, no transport),
/// best of five, per step in microseconds.
fn compute_per_step(s: &Scenario) -> f64 {
    (0..5)
        .map(|_| {
            let start = Instant::now();
            std::hint::black_box(etcnet::sim::simulate(s, Pattern::Networked));
            start.elapsed().as_secs_f64() * 1e6 / s.steps as f64
        })
        .fold(f64::INFINITY, f64::min)
}

/// The printed table.
pub fn table(r: &BenchReport) -> String {
    let m = &r.machine;
    let mut out = format!(
        "machine: {} cores, {}, kernel {}; load {} at start, {} at end\n\n",
        m.nproc, m.cpu, m.kernel, m.load_start, m.load_end
    );
    if let Some(p) = r.ping_pong.first() {
        out += &format!("raw iceoryx2 ping-pong between two processes, one-way = RTT/2, {} rounds per row (us)\n", p.rounds);
    }
    out += &format!("{:<16}{:>6}  {:<10}{:>8}{:>8}{:>8}\n", "frame", "bytes", "wait", "p50", "p99", "mean");
    for p in &r.ping_pong {
        out += &format!(
            "{:<16}{:>6}  {:<10}{:>8.2}{:>8.2}{:>8.2}\n",
            p.frame,
            p.bytes,
            p.wait.as_str(),
            p.one_way_us_p50,
            p.one_way_us_p99,
            p.one_way_us_mean
        );
    }
    if let Some(l) = r.lockstep.first() {
        out += &format!(
            "\nthree-process lock-step loop, scenario {}, {} steps, per step (us; the plant's first send to last receive)\n",
            l.scenario, l.steps
        );
        out += &format!(
            "{:<10}{:>7}{:>9}{:>11}{:>10}{:>12}{:>9}{:>9}{:>12}{:>12}{:>8}\n",
            "wait", "events", "step", "3 x 1-way", "raw ring", "in-process", "rest", "ratio", "round p50", "round p99", "vs hw"
        );
    }
    for l in &r.lockstep {
        out += &format!(
            "{:<10}{:>7}{:>9.2}{:>11.2}{:>10.2}{:>12.2}{:>9.2}{:>8.2}x{:>12.2}{:>12.2}{:>7.2}x\n",
            l.wait.as_str(),
            l.events,
            l.step_us,
            l.transport_limit_us,
            l.ring_us,
            l.compute_us,
            l.rest_us,
            l.ratio,
            l.round_us_p50,
            l.round_us_p99,
            l.hardware_ratio
        );
    }
    if !r.lockstep.is_empty() {
        out += &format!(
            "{} x 1-way: the median one-way latencies of the output, tick and control frames above (the limit);\n\
             raw ring: the same three hops between three processes, real frames and fan-out, nothing else;\n\
             in-process: the same steps in one process by `simulate`, no transport;\n\
             rest = step - raw ring - in-process (the node shells); ratio = step / ({} x 1-way);\n\
             vs hw = step / ({} x busy-poll 1-way + in-process): against the best this hardware allows\n",
            r.hops, r.hops, r.hops
        );
    }
    if let Some(z) = &r.zenoh {
        out += &crate::cli::bench::zenoh::table(z);
    }
    if let Some(t) = r.realtime.first() {
        out += &format!(
            "\nreal time, scenario {}, {} steps, {}: the plant's sampling lateness (us) and deadline misses;\n\
             sleep only: the same schedule kept by one process with nothing else to do (the platform's jitter)\n",
            t.scenario,
            t.steps,
            t.wait.as_str()
        );
        out += &format!(
            "{:<8}{:>9}{:>10}{:>10}{:>17}{:>10}{:>10}   {}\n",
            "period", "p50", "p99", "max", "sleep-only p50", "p99", "max", "deadline misses"
        );
    }
    for t in &r.realtime {
        let misses: Vec<String> = t.timing.deadline_misses.iter().map(|(n, m)| format!("{n} {m}")).collect();
        out += &format!(
            "{:<8}{:>9.1}{:>10.1}{:>10.1}{:>17.1}{:>10.1}{:>10.1}   {}\n",
            format!("{} ms", t.timing.period_ms),
            t.timing.jitter_us_p50,
            t.timing.jitter_us_p99,
            t.timing.jitter_us_max,
            t.sleep_only_us_p50,
            t.sleep_only_us_p99,
            t.sleep_only_us_max,
            misses.join(", ")
        );
    }
    out
}

fn measure(args: &BenchArgs) -> Result<BenchReport> {
    if args.steps == 0 || args.rounds == 0 || args.repeat == 0 {
        bail!("--steps, --rounds and --repeat must be >= 1");
    }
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
            eprintln!("bench: {} {i}/{}: ping-pong, raw ring, lock-step", mode.as_str(), args.repeat);
            let rows = ping_pong(mode, args.rounds)?;
            let limit = |r: &[PingPong]| [Channel::Output, Channel::SimClock, Channel::Control].map(|ch| hop(r, mode, ch)).iter().sum::<f64>();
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
    let lock: Vec<Lockstep> = measured.into_iter().map(|(mode, step, ring_us)| lockstep_row(&s, mode, &pp, step, ring_us, compute_us)).collect();
    let zenoh = if args.no_zenoh {
        None
    } else {
        let iox2 = lock.iter().find(|l| l.wait == Wait::Blocking).expect("every mode measured");
        let run = LockstepRun { step_us: iox2.step_us, round_us_p50: iox2.round_us_p50, round_us_p99: iox2.round_us_p99, events: iox2.events };
        let rows: Vec<PingPong> = pp.iter().filter(|p| p.wait == Wait::Blocking).cloned().collect();
        Some(crate::cli::bench::zenoh::measure(&s, args.rounds, args.repeat, args.zenoh_config.as_deref(), (run, &rows))?)
    };
    let mut realtime = Vec::new();
    if !args.no_realtime {
        for period_ms in [10.0, 1.0] {
            eprintln!("bench: real time at {period_ms} ms ({:.0} s, twice)", s.steps as f64 * period_ms / 1000.0);
            let [p50, p99, max] = sleep_only(Duration::from_secs_f64(period_ms / 1000.0), s.steps);
            let l = three_processes(&s, Clock::Realtime, period_ms, Wait::Blocking, Network::Iceoryx2)?;
            realtime.push(Realtime {
                scenario: s.name.clone(),
                steps: s.steps,
                wait: Wait::Blocking,
                timing: timing(&l.reports(), period_ms),
                sleep_only_us_p50: p50,
                sleep_only_us_p99: p99,
                sleep_only_us_max: max,
            });
        }
    }
    Ok(BenchReport { machine: machine(load_start), ping_pong: pp, hops: HOPS, lockstep: lock, zenoh, realtime })
}

pub fn main(args: BenchArgs) -> Result<(), Failure> {
    if let Some(peer) = args.zenoh_peer {
        let id = args.run_id.as_deref().expect("clap requires --run-id with --zenoh-peer");
        let a = crate::cli::bench::zenoh::PeerArgs {
            id,
            listen: args.listen.as_deref(),
            connect: args.connect.as_deref(),
            rounds: args.rounds,
            config: args.zenoh_config.as_deref(),
        };
        return crate::cli::bench::zenoh::peer(peer, &a).map_err(Failure::failed);
    }
    if let Some(peer) = args.peer {
        let id = args.run_id.as_deref().expect("clap requires --run-id with --peer");
        let wait = args.wait;
        return match peer {
            Peer::Pong => pong(id, wait),
            Peer::Observer => ring_observer(id, wait, args.ring_fanout),
            Peer::Controller => ring_controller(id, wait, args.ring_fanout),
        }
        .map_err(Failure::failed);
    }
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_target(false).try_init();
    let report = measure(&args).map_err(Failure::failed)?;
    if let Some(path) = &args.json {
        write_json(path, &report)?;
    }
    print!("{}", table(&report));
    Ok(())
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
                frames(2).into_iter().enumerate().map(move |(i, (frame, f))| summarise(frame, f.len(), wait, vec![ns * (i as u64 + 1); 4]))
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
            machine: Machine { nproc: 2, cpu: "cpu".into(), kernel: "k".into(), load_start: "1".into(), load_end: "2".into() },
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
