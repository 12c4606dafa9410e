//! What `etcnet bench` measured (the JSON) and the printed table.

use anyhow::Result;
use serde::{Deserialize, Serialize};
use sim::joined::Timing;
use transport::Wait;

/// A wait mode in the JSON, as on the command line.
pub(crate) fn wait_name<S: serde::Serializer>(w: &Wait, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(w.as_str())
}

/// A wait mode from the JSON (a hidden peer's measurement).
pub(crate) fn wait_parse<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Wait, D::Error> {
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

pub(crate) fn read_trimmed(path: &str) -> String {
    std::fs::read_to_string(path).map(|s| s.trim().to_string()).unwrap_or_else(|_| "?".into())
}

pub(crate) fn load() -> String {
    read_trimmed("/proc/loadavg").split_whitespace().take(3).collect::<Vec<_>>().join(" ")
}

pub(crate) fn machine(load_start: String) -> Machine {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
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

/// Everything `etcnet bench` measured.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub machine: Machine,
    pub ping_pong: Vec<PingPong>,
    pub hops: usize,
    pub lockstep: Vec<Lockstep>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub zenoh: Option<crate::bench::zenoh::ZenohBench>,
    pub realtime: Vec<Realtime>,
}

/// `step / sum(hops)`: how many times the raw transport's limit a step takes.
pub fn ratio(step_us: f64, hop_us: &[f64]) -> f64 {
    step_us / hop_us.iter().sum::<f64>()
}

/// The printed table.
pub fn table(r: &BenchReport) -> String {
    let m = &r.machine;
    let mut out = format!(
        "machine: {} cores, {}, kernel {}; load {} at start, {} at end\n\n",
        m.nproc, m.cpu, m.kernel, m.load_start, m.load_end
    );
    if let Some(p) = r.ping_pong.first() {
        out += &format!(
            "raw iceoryx2 ping-pong between two processes, one-way = RTT/2, {} rounds per row (us)\n",
            p.rounds
        );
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
            "wait",
            "events",
            "step",
            "3 x 1-way",
            "raw ring",
            "in-process",
            "rest",
            "ratio",
            "round p50",
            "round p99",
            "vs hw"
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
        out += &crate::bench::zenoh::table(z);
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
