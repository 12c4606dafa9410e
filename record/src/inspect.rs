//! `etcnet inspect`: what a recording holds, per topic.

use base64::Engine;
use base64::engine::general_purpose::STANDARD as BASE64;
use proto::Scenario;
use serde::Serialize;

use super::file::{Call, ClockRound, Contents, Delivery, TopicKind, clock_name};
use super::log::TimeBase;

/// Send-to-receive latency over a topic's received frames, in ns (nearest-rank quantiles).
#[derive(Debug, Clone, Serialize)]
pub struct Latency {
    pub p50_ns: i64,
    pub p99_ns: i64,
    pub max_ns: i64,
}

/// One topic of a recording.
#[derive(Debug, Clone, Serialize)]
pub struct TopicStats {
    pub topic: String,
    /// Frames (one per receiver) or shell calls.
    pub messages: u64,
    /// Frames that reached the receiver.
    pub received: u64,
    /// Frames the receiver rejected (they do not decode).
    pub rejected: u64,
    /// Frames received that match no frame sent.
    pub unmatched: u64,
    /// The frames' bytes (whole codec frames).
    pub bytes: u64,
    /// Messages per second of the recording's time, between its first and last message.
    pub rate_hz: Option<f64>,
    pub first_k: Option<u64>,
    pub last_k: Option<u64>,
    pub latency: Option<Latency>,
    /// Of a `/clock/<node>` topic: what its rounds measured.
    pub clock: Option<ClockStats>,
}

/// A node's clock checks as recorded: the range of its offsets from the plant's clock (ns,
/// positive: the node ahead) and its largest round trip.
#[derive(Debug, Clone, Serialize)]
pub struct ClockStats {
    pub offset_min_ns: i64,
    pub offset_max_ns: i64,
    pub rtt_max_ns: u64,
}

/// What `etcnet inspect` shows.
#[derive(Debug, Clone, Serialize)]
pub struct Inspection {
    pub run_id: String,
    pub clock: &'static str,
    /// `real_time` or `simulated (N ns per round)`.
    pub time: String,
    pub scenario_name: String,
    pub n: usize,
    pub steps: u64,
    pub command_line: String,
    /// The nodes whose logs were merged.
    pub nodes: Vec<String>,
    /// Nanoseconds from the first message to the last.
    pub span_ns: u64,
    pub topics: Vec<TopicStats>,
    /// The resolved scenario, TOML.
    pub scenario: String,
}

/// Sums up `contents`.
pub fn inspect(contents: &Contents) -> Result<Inspection, String> {
    let run = &contents.run;
    let scenario =
        Scenario::from_toml("the recorded scenario", &run.scenario, &[]).map_err(|e| e.to_string())?;
    let mut topics = Vec::with_capacity(contents.topics.len());
    for (i, topic) in contents.topics.iter().enumerate() {
        let messages: Vec<_> = contents.messages.iter().filter(|m| m.topic == i).collect();
        let mut t = TopicStats {
            topic: topic.name.clone(),
            messages: messages.len() as u64,
            received: 0,
            rejected: 0,
            unmatched: 0,
            bytes: 0,
            rate_hz: None,
            first_k: None,
            last_k: None,
            latency: None,
            clock: None,
        };
        let mut latencies = Vec::new();
        for m in &messages {
            let bad = |e: &dyn std::fmt::Display| format!("{}: a message does not parse: {e}", topic.name);
            match topic.kind {
                TopicKind::Shell { .. } => {
                    serde_json::from_slice::<Call>(&m.data).map_err(|e| bad(&e))?;
                }
                TopicKind::Clock { .. } => {
                    let r: ClockRound = serde_json::from_slice(&m.data).map_err(|e| bad(&e))?;
                    let c = t.clock.get_or_insert(ClockStats {
                        offset_min_ns: r.offset_ns,
                        offset_max_ns: r.offset_ns,
                        rtt_max_ns: r.rtt_ns,
                    });
                    c.offset_min_ns = c.offset_min_ns.min(r.offset_ns);
                    c.offset_max_ns = c.offset_max_ns.max(r.offset_ns);
                    c.rtt_max_ns = c.rtt_max_ns.max(r.rtt_ns);
                }
                TopicKind::Link { .. } => {
                    let d: Delivery = serde_json::from_slice(&m.data).map_err(|e| bad(&e))?;
                    t.bytes += BASE64.decode(&d.frame).map_err(|e| bad(&e))?.len() as u64;
                    t.received += u64::from(d.received_ns.is_some());
                    t.unmatched += u64::from(d.sent_ns.is_none());
                    t.rejected += u64::from(d.fields.contains_key("rejected"));
                    if let Some(k) = d.fields.get("k").and_then(|k| k.as_u64()) {
                        t.first_k = Some(t.first_k.map_or(k, |f| f.min(k)));
                        t.last_k = Some(t.last_k.map_or(k, |l| l.max(k)));
                    }
                    latencies.extend(d.latency_ns);
                }
            }
        }
        let first = messages.iter().map(|m| m.log_time).min();
        let last = messages.iter().map(|m| m.log_time).max();
        if let (Some(first), Some(last)) = (first, last)
            && last > first
        {
            t.rate_hz = Some((messages.len() - 1) as f64 / ((last - first) as f64 * 1e-9));
        }
        latencies.sort_unstable();
        if let Some(&max_ns) = latencies.last() {
            let q = |q: f64| {
                latencies[((q * latencies.len() as f64).ceil() as usize).clamp(1, latencies.len()) - 1]
            };
            t.latency = Some(Latency { p50_ns: q(0.5), p99_ns: q(0.99), max_ns });
        }
        topics.push(t);
    }
    let first = contents.messages.iter().map(|m| m.log_time).min().unwrap_or(0);
    let last = contents.messages.iter().map(|m| m.log_time).max().unwrap_or(0);
    Ok(Inspection {
        run_id: run.run_id.clone(),
        clock: clock_name(run.clock),
        time: match run.time {
            TimeBase::RealTime => "real_time".into(),
            TimeBase::Simulated { round_ns } => format!("simulated ({round_ns} ns per round)"),
        },
        scenario_name: scenario.name.clone(),
        n: scenario.n,
        steps: scenario.steps,
        command_line: contents.metadata.get("command_line").cloned().unwrap_or_default(),
        nodes: contents.nodes()?.iter().map(|n| n.name().to_string()).collect(),
        span_ns: last - first,
        topics,
        scenario: run.scenario.clone(),
    })
}

fn us(ns: i64) -> String {
    format!("{:.1}", ns as f64 / 1e3)
}

/// The table `etcnet inspect` prints.
pub fn table(i: &Inspection) -> String {
    let mut out = format!(
        "run {}: scenario {} (n = {}, {} steps), {} clock, time {}\nrecorded by: {}\nnodes: {}; {:.3} s from the first message to the last\n\n",
        i.run_id,
        i.scenario_name,
        i.n,
        i.steps,
        i.clock,
        i.time,
        i.command_line,
        i.nodes.join(", "),
        i.span_ns as f64 * 1e-9
    );
    out += &format!(
        "{:<22}{:>9}{:>10}{:>10}{:>11}{:>8}{:>8}   {:>10}{:>10}{:>10}\n",
        "topic",
        "messages",
        "received",
        "bytes",
        "rate Hz",
        "first k",
        "last k",
        "p50 us",
        "p99 us",
        "max us"
    );
    let opt = |v: Option<u64>| v.map_or("-".to_string(), |v| v.to_string());
    for t in &i.topics {
        let (p50, p99, max) = t
            .latency
            .as_ref()
            .map_or(("-".into(), "-".into(), "-".into()), |l| (us(l.p50_ns), us(l.p99_ns), us(l.max_ns)));
        let received = match t.clock.is_some() || t.topic.starts_with("/shell/") {
            true => "-".to_string(),
            false => t.received.to_string(),
        };
        out += &format!(
            "{:<22}{:>9}{:>10}{:>10}{:>11}{:>8}{:>8}   {:>10}{:>10}{:>10}\n",
            t.topic,
            t.messages,
            received,
            t.bytes,
            t.rate_hz.map_or("-".into(), |r| format!("{r:.1}")),
            opt(t.first_k),
            opt(t.last_k),
            p50,
            p99,
            max
        );
        if let Some(c) = &t.clock {
            let ms = |ns: i64| ns as f64 / 1e6;
            out += &format!(
                "{:<22}(offset from the plant's clock {:+.3} to {:+.3} ms, round trip at most {:.3} ms)\n",
                "",
                ms(c.offset_min_ns),
                ms(c.offset_max_ns),
                ms(c.rtt_max_ns as i64)
            );
        }
        if t.rejected > 0 || t.unmatched > 0 {
            out += &format!(
                "{:<22}({} rejected by the receiver, {} matching no frame sent)\n",
                "", t.rejected, t.unmatched
            );
        }
    }
    out += "\nscenario (resolved):\n";
    for line in i.scenario.lines() {
        out += &format!("  {line}\n");
    }
    out
}
