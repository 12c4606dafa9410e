//! `etcnet run`: what the three processes' reports add up to — the joined trace, the summary,
//! and the per-channel counts as the nodes counted them at the transport.

use std::collections::BTreeMap;

use proto::report::{Count, NodeReport, Rows};
use proto::{Channel, Clock};
use serde::Serialize;

use crate::launch::Launched;
use crate::sim::{Divergence, Run, find_divergence};
use crate::summary::Figures;
use crate::trace::Record;

/// Joins the nodes' parts of the trace, step by step, up to the last step all three logged.
pub fn join(plant: &NodeReport, observer: &NodeReport, controller: &NodeReport) -> Vec<Record> {
    let (Rows::Plant(p), Rows::Observer(o), Rows::Controller(c)) =
        (&plant.rows, &observer.rows, &controller.rows)
    else {
        return Vec::new();
    };
    p.iter()
        .zip(o)
        .zip(c)
        .map(|((p, o), c)| Record {
            k: p.k,
            y: p.y,
            yd: o.yd,
            z1: o.z1,
            x: p.x.clone(),
            xhat: o.xhat.clone(),
            u: c.u,
            j: c.j,
            event: o.event,
            theta: o.theta.clone(),
            wc: c.wc,
            wa: c.wa,
        })
        .collect()
}

/// One channel as both of its ends counted it.
#[derive(Debug, Clone, Serialize)]
pub struct ChannelCount {
    pub publisher: String,
    pub sent: Count,
    /// Per subscribing node: every frame it took off the channel.
    pub received: BTreeMap<String, Count>,
    /// Per subscribing node: frames that failed to decode.
    pub rejected: BTreeMap<String, u64>,
}

/// Publisher and subscribers of each channel.
pub fn route(channel: Channel) -> (&'static str, &'static [&'static str]) {
    match channel {
        Channel::Output => ("plant", &["observer"]),
        Channel::Event => ("observer", &["controller"]),
        Channel::Control => ("controller", &["plant", "observer"]),
        Channel::Clock => ("observer", &["controller"]),
    }
}

/// The per-channel counts from the nodes' reports.
pub fn channels(l: &Launched) -> BTreeMap<Channel, ChannelCount> {
    Channel::ALL
        .iter()
        .map(|&ch| {
            let (publisher, subscribers) = route(ch);
            let sent = l.report(publisher).and_then(|r| r.sent.get(&ch).copied()).unwrap_or_default();
            let received = subscribers
                .iter()
                .map(|s| (s.to_string(), l.report(s).and_then(|r| r.received.get(&ch).copied()).unwrap_or_default()))
                .collect();
            let rejected = subscribers
                .iter()
                .map(|s| (s.to_string(), l.report(s).and_then(|r| r.rejected.get(&ch).copied()).unwrap_or(0)))
                .collect();
            (ch, ChannelCount { publisher: publisher.to_string(), sent, received, rejected })
        })
        .collect()
}

/// Real-time mode figures.
#[derive(Debug, Clone, Serialize)]
pub struct Timing {
    pub period_ms: f64,
    /// Steps whose control input had not arrived when needed, for the plant (at its sampling
    /// instant) and the observer (when the next output came). The controller has no deadline:
    /// it acts on each tick.
    pub deadline_misses: BTreeMap<String, u64>,
    /// Lateness of the plant's sampling instants against the schedule, in microseconds.
    pub jitter_us_p50: f64,
    pub jitter_us_p99: f64,
    pub jitter_us_max: f64,
}

/// The `q`-quantile (nearest rank) of `sorted`.
pub fn quantile(sorted: &[u64], q: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

pub fn timing(l: &Launched, period_ms: f64) -> Timing {
    let mut lateness = l.report("plant").map(|r| r.lateness_ns.clone()).unwrap_or_default();
    lateness.sort_unstable();
    let us = |ns: u64| ns as f64 / 1000.0;
    Timing {
        period_ms,
        deadline_misses: l
            .nodes
            .iter()
            .filter(|n| n.node != "controller")
            .filter_map(|n| n.report.as_ref().map(|r| (n.node.to_string(), r.deadline_misses)))
            .collect(),
        jitter_us_p50: us(quantile(&lateness, 0.5)),
        jitter_us_p99: us(quantile(&lateness, 0.99)),
        jitter_us_max: us(lateness.last().copied().unwrap_or(0)),
    }
}

/// The JSON summary of `etcnet run`: the sim's keys, then the transport's counts.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    pub scenario: String,
    pub pattern: String,
    pub clock: Clock,
    pub run_id: String,
    #[serde(flatten)]
    pub figures: Figures,
    /// The time-triggered baseline (in-process, same scenario and pattern).
    pub time_triggered: Figures,
    /// Steps the sensor side decided (`K` unless the run failed).
    pub decided_steps: u64,
    /// `1 - event messages / decided steps`: against the time-triggered count of one per step.
    pub event_channel_savings: f64,
    pub channels: BTreeMap<Channel, ChannelCount>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub realtime: Option<Timing>,
}

/// The run's trace as a [`Run`], with the first divergence found in it, if any.
pub fn as_run(records: Vec<Record>) -> Run {
    let divergence: Option<Divergence> = records.iter().find_map(find_divergence);
    Run { pattern: proto::Pattern::Networked, records, divergence }
}

/// The table printed by `etcnet run`.
pub fn table(s: &RunSummary) -> String {
    let f = &s.figures;
    let mut out = format!(
        "run {}: scenario {}, {} pattern, {} clock\n",
        s.run_id,
        s.scenario,
        s.pattern,
        match s.clock {
            Clock::Lockstep => "lock-step",
            Clock::Realtime => "real-time",
        }
    );
    out += &format!(
        "steps {}   events {}   trigger rate {:.1} %   MSTE {:.6}   (time-triggered: MSTE {:.6})\n",
        f.steps, f.events, 100.0 * f.trigger_rate, f.mste, s.time_triggered.mste
    );
    let event_msgs = s.channels.get(&Channel::Event).map_or(0, |c| c.sent.messages);
    out += &format!(
        "savings on the event channel: {:.1} % ({} messages instead of {} time-triggered)\n\n",
        100.0 * s.event_channel_savings,
        event_msgs,
        s.decided_steps
    );
    out += &format!(
        "{:<9}{:<30}{:>10}{:>12}   {}\n",
        "channel", "route", "sent", "bytes", "received (rejected)"
    );
    for (ch, c) in &s.channels {
        let (_, subs) = route(*ch);
        let received: Vec<String> = subs
            .iter()
            .map(|n| format!("{n} {} ({})", c.received[*n].messages, c.rejected[*n]))
            .collect();
        let note = if *ch == Channel::Clock { "   [stand-in for a shared sampling clock]" } else { "" };
        out += &format!(
            "{:<9}{:<30}{:>10}{:>12}   {}{note}\n",
            ch.service(),
            format!("{} -> {}", c.publisher, subs.join(", ")),
            c.sent.messages,
            c.sent.bytes,
            received.join(", ")
        );
    }
    if let Some(t) = &s.realtime {
        let misses: Vec<String> = t.deadline_misses.iter().map(|(n, m)| format!("{n} {m}")).collect();
        out += &format!(
            "\nreal time at {} ms: deadline misses {}; sampling jitter p50 {:.1} us, p99 {:.1} us, max {:.1} us\n",
            t.period_ms,
            misses.join(", "),
            t.jitter_us_p50,
            t.jitter_us_p99,
            t.jitter_us_max
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::quantile;

    #[test]
    fn nearest_rank_quantiles() {
        let v: Vec<u64> = (1..=100).collect();
        assert_eq!(quantile(&v, 0.5), 50);
        assert_eq!(quantile(&v, 0.99), 99);
        assert_eq!(quantile(&v, 1.0), 100);
        assert_eq!(quantile(&[7], 0.5), 7);
        assert_eq!(quantile(&[], 0.5), 0);
    }
}
