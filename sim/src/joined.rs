//! `etcnet run`: what the three processes' reports add up to — the joined trace, the summary,
//! and the per-channel counts as the nodes counted them at the transport.

use std::collections::{BTreeMap, VecDeque};
use std::ops::ControlFlow;

use proto::clock_sync::ClockCheck;
use proto::report::{ControllerRow, Count, NodeReport, ObserverRow, PlantRow, Rows};
use proto::rows::Entry;
use proto::{Channel, Clock, NodeId};
use serde::Serialize;

use crate::links::Wire;
use crate::links::{LinkCount, links_table, sent};
use crate::summary::Figures;
use crate::trace::Record;

/// Joins the nodes' parts of the trace as they come, step by step: a record once all three
/// nodes have logged its step. The tracking error is the plant's, `z1 = y - yd` (the observer's
/// own `z1` is the same unless the link lost `y(k)`, when the observer had only its prediction).
/// The rows' values are held flat, and [`Joiner::next_ref`] writes each record into the vectors
/// of the one before: once its queues have grown, joining allocates nothing. The queues are made
/// with the first rows taken: joined straight from the reports ([`Joiner::join`], the in-process
/// run) it has none.
#[derive(Debug)]
pub struct Joiner {
    held: Option<Box<Held>>,
    /// The record handed out last.
    record: Record,
}

/// The rows a [`Joiner`] holds, of each node, oldest first.
#[derive(Debug, Default)]
struct Held {
    plant: VecDeque<PlantRow>,
    /// `x` of each plant row, `plant_width` values a row.
    x: VecDeque<f64>,
    plant_width: usize,
    observer: VecDeque<ObserverRow>,
    /// `xhat`, then `|Theta_i|`, of each observer row, `observer_width` values a row.
    values: VecDeque<f64>,
    observer_width: usize,
    controller: VecDeque<ControllerRow>,
}

impl Default for Joiner {
    fn default() -> Self {
        Self {
            held: None,
            record: Record {
                k: 0,
                y: 0.0,
                yd: 0.0,
                z1: 0.0,
                x: Vec::new(),
                xhat: Vec::new(),
                u: 0.0,
                j: 0.0,
                event: false,
                theta: Vec::new(),
                wc: 0.0,
                wa: 0.0,
            },
        }
    }
}

impl Joiner {
    /// Takes the rows `report` holds (leaving it none, with the room they took).
    pub fn take_rows(&mut self, report: &mut NodeReport) {
        let held = self.held.get_or_insert_default();
        match &mut report.rows {
            Rows::Plant(t) => {
                held.plant_width = t.width();
                held.plant.extend(t.heads().iter().cloned());
                t.rows().for_each(|(_, x)| held.x.extend(x));
                t.clear();
            }
            Rows::Observer(t) => {
                held.observer_width = t.width();
                held.observer.extend(t.heads().iter().cloned());
                t.rows().for_each(|(_, v)| held.values.extend(v));
                t.clear();
            }
            Rows::Controller(t) => {
                held.controller.extend(t.heads().iter().cloned());
                t.clear();
            }
        }
    }

    /// Joins the rows of the three nodes' reports (plant, observer, controller) and hands `each`
    /// every record they complete, in order, until it breaks (true). When nothing is held from
    /// before (the in-process run), the records are joined straight from the reports' rows, and
    /// the rows of a step not all three have logged yet stay in their report (the rows of steps
    /// passed that one of them skipped are dropped): nothing is copied but into the record.
    /// Otherwise the reports' rows are taken (leaving them none) and joined with those held.
    pub fn join(
        &mut self,
        [plant, observer, controller]: [&mut NodeReport; 3],
        each: &mut impl FnMut(&Record) -> ControlFlow<()>,
    ) -> bool {
        if self.empty() != [true; 3] {
            for report in [plant, observer, controller] {
                self.take_rows(report);
            }
            while let Some(record) = self.next_ref() {
                if each(record).is_break() {
                    return true;
                }
            }
            return false;
        }
        let (Rows::Plant(p), Rows::Observer(o), Rows::Controller(c)) =
            (&mut plant.rows, &mut observer.rows, &mut controller.rows)
        else {
            unreachable!("the reports of plant, observer and controller, in that order")
        };
        // Lock-step, every round: one row of each, of the same step.
        if let ([pr], [or], [cr]) = (p.heads(), o.heads(), c.heads())
            && pr.k == or.k
            && or.k == cr.k
        {
            self.record.fill(pr, p.values(), or, o.values(), cr);
            p.clear();
            o.clear();
            c.clear();
            return each(&self.record).is_break();
        }
        let (mut i, mut j, mut l) = (0, 0, 0);
        let mut stopped = false;
        while let (Some((pr, x)), Some((or, v)), Some(cr)) = (p.row(i), o.row(j), c.heads().get(l)) {
            let k = pr.k.max(or.k).max(cr.k);
            if (pr.k, or.k, cr.k) != (k, k, k) {
                i += usize::from(pr.k < k);
                j += usize::from(or.k < k);
                l += usize::from(cr.k < k);
                continue;
            }
            self.record.fill(pr, x, or, v, cr);
            (i, j, l) = (i + 1, j + 1, l + 1);
            if each(&self.record).is_break() {
                stopped = true;
                break;
            }
        }
        p.forget(i);
        o.forget(j);
        c.forget(l);
        stopped
    }

    /// Takes one entry of a node's row stream (timings are not rows: they are left out).
    pub fn push(&mut self, entry: Entry) {
        let held = self.held.get_or_insert_default();
        match entry {
            Entry::Plant(r, x) => {
                held.plant_width = x.len();
                held.plant.push_back(r);
                held.x.extend(x);
            }
            Entry::Observer(r, v) => {
                held.observer_width = v.len();
                held.observer.push_back(r);
                held.values.extend(v);
            }
            Entry::Controller(r) => held.controller.push_back(r),
            Entry::Round(_) | Entry::Lateness(_) => {}
        }
    }

    /// Which nodes (plant, observer, controller) it has no row of at hand.
    pub fn empty(&self) -> [bool; 3] {
        self.held
            .as_ref()
            .map_or([true; 3], |h| [h.plant.is_empty(), h.observer.is_empty(), h.controller.is_empty()])
    }

    /// The next step's record, once all three have logged it, written over the one handed out
    /// before. A step that one of them skipped (real time, after a pause) has no record: the
    /// others' rows of it are dropped.
    pub fn next_ref(&mut self) -> Option<&Record> {
        let h = self.held.as_deref_mut()?;
        let (pw, ow) = (h.plant_width, h.observer_width);
        loop {
            let ks = [h.plant.front()?.k, h.observer.front()?.k, h.controller.front()?.k];
            let k = ks.into_iter().max()?;
            if ks == [k; 3] {
                break;
            }
            if h.plant.pop_front_if(|r| r.k < k).is_some() {
                h.x.drain(..pw);
            }
            if h.observer.pop_front_if(|r| r.k < k).is_some() {
                h.values.drain(..ow);
            }
            h.controller.pop_front_if(|r| r.k < k);
        }
        let (p, o, c) = (h.plant.pop_front()?, h.observer.pop_front()?, h.controller.pop_front()?);
        self.record.fill(&p, &h.x.make_contiguous()[..pw], &o, &h.values.make_contiguous()[..ow], &c);
        h.x.drain(..pw);
        h.values.drain(..ow);
        Some(&self.record)
    }
}

impl Iterator for Joiner {
    type Item = Record;

    /// [`Joiner::next_ref`], as a record of its own.
    fn next(&mut self) -> Option<Record> {
        self.next_ref().cloned()
    }
}

impl Record {
    /// This record, written over with step `k`'s rows: the plant's (`x(k)`), the observer's
    /// (`xhat(k)`, then `|Theta_i|`, as many) and the controller's.
    #[inline]
    fn fill(&mut self, p: &PlantRow, x: &[f64], o: &ObserverRow, values: &[f64], c: &ControllerRow) {
        let (xhat, theta) = values.split_at(values.len() / 2);
        overwrite(&mut self.x, x);
        overwrite(&mut self.xhat, xhat);
        overwrite(&mut self.theta, theta);
        (self.k, self.y, self.yd, self.z1, self.u, self.j, self.event, self.wc, self.wa) =
            (p.k, p.y, o.yd, p.y - o.yd, c.u, c.j, o.event, c.wc, c.wa);
    }
}

/// `v`, written over with `from`: in place, value by value, when it has as many (every record
/// after the first).
#[inline]
fn overwrite(v: &mut Vec<f64>, from: &[f64]) {
    if v.len() == from.len() {
        v.iter_mut().zip(from).for_each(|(a, b)| *a = *b);
    } else {
        v.clear();
        v.extend_from_slice(from);
    }
}

/// Joins the nodes' parts of the trace, step by step, up to the last step all three logged; the
/// tracking error is the plant's, as in [`Joiner`].
pub fn join(plant: &NodeReport, observer: &NodeReport, controller: &NodeReport) -> Vec<Record> {
    let mut joiner = Joiner::default();
    for r in [plant, observer, controller] {
        joiner.take_rows(&mut r.clone());
    }
    joiner.collect()
}

/// What the run's pacing cost apart from the links: the simulation clock's ticks (lock-step) or
/// the start handshake (real time).
#[derive(Debug, Clone, Serialize)]
pub struct Pacing {
    pub channel: Channel,
    pub sent: Count,
    /// Lock-step: the gaps the link sent in place of frames not delivered at their step, as their
    /// receivers counted them (the control channel's twice, one per subscriber), per channel.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub gaps: BTreeMap<Channel, u64>,
}

pub fn pacing(reports: &[&NodeReport], clock: Clock) -> Pacing {
    let channel = if clock == Clock::Lockstep { Channel::SimClock } else { Channel::Start };
    let mut gaps = BTreeMap::new();
    for r in reports {
        for (c, n) in &r.gaps {
            *gaps.entry(*c).or_default() += n;
        }
    }
    Pacing { channel, sent: sent(reports, channel), gaps }
}

/// The observer -> controller link of the event-triggered run against the time-triggered run's.
#[derive(Debug, Clone, Serialize)]
pub struct Savings {
    pub event_triggered: Count,
    pub time_triggered: Count,
    /// `1 - event-triggered / time-triggered`, in frames.
    pub frames: f64,
    /// The same in bytes.
    pub bytes: f64,
}

impl Savings {
    pub fn of(event_triggered: Count, time_triggered: Count) -> Self {
        let saved = |a: u64, b: u64| 1.0 - a as f64 / b.max(1) as f64;
        Self {
            event_triggered,
            time_triggered,
            frames: saved(event_triggered.messages, time_triggered.messages),
            bytes: saved(event_triggered.bytes, time_triggered.bytes),
        }
    }
}

/// One host's sent traffic on the wire, event-triggered against the time-triggered baseline on
/// the same hosts: everything its interface sent (frames, Zenoh, TCP/IP headers and ACKs).
#[derive(Debug, Clone, Serialize)]
pub struct WireSavings {
    pub node: NodeId,
    pub event_triggered_bytes: u64,
    pub time_triggered_bytes: u64,
    pub event_triggered_packets: u64,
    pub time_triggered_packets: u64,
    /// `1 - event-triggered / time-triggered`, in bytes.
    pub bytes: f64,
    /// The same in packets.
    pub packets: f64,
}

impl WireSavings {
    /// `node`'s host in `et` against `tt`, if both runs were on namespaced hosts.
    pub fn of(node: NodeId, et: Option<&[Wire]>, tt: Option<&[Wire]>) -> Option<Self> {
        let sent = |w: Option<&[Wire]>| w?.iter().find(|w| w.node == Some(node)).map(|w| w.counters);
        let (e, t) = (sent(et)?, sent(tt)?);
        let saved = |a: u64, b: u64| 1.0 - a as f64 / b.max(1) as f64;
        Some(Self {
            node,
            event_triggered_bytes: e.tx_bytes,
            time_triggered_bytes: t.tx_bytes,
            event_triggered_packets: e.tx_packets,
            time_triggered_packets: t.tx_packets,
            bytes: saved(e.tx_bytes, t.tx_bytes),
            packets: saved(e.tx_packets, t.tx_packets),
        })
    }
}

/// Real-time mode figures.
#[derive(Debug, Clone, Serialize)]
pub struct Timing {
    pub period_ms: f64,
    /// Steps whose control input had not arrived when needed, for the plant (at its sampling
    /// instant) and the observer (when the next output came).
    pub deadline_misses: BTreeMap<String, u64>,
    /// Events that reached the controller after the instant of their step.
    pub late_events: u64,
    /// Steps of the run with no record, because a node woken too late for them skipped them.
    pub skipped_steps: u64,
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

/// The plant's per-step timings of one run, in nanoseconds (lock-step: each step's round;
/// real time: each sample's lateness), summed in a histogram of 3 significant digits
/// (HdrHistogram): its quantiles are within 0.1 % of the exact ones and its size does not grow
/// with the steps. The largest is kept exactly.
#[derive(Debug, Clone)]
pub struct Timings {
    histogram: hdrhistogram::Histogram<u64>,
    max: u64,
}

impl Default for Timings {
    fn default() -> Self {
        Self {
            histogram: hdrhistogram::Histogram::new(3).expect("3 significant digits are in range"),
            max: 0,
        }
    }
}

impl Timings {
    pub fn add(&mut self, ns: u64) {
        // An auto-resizing histogram takes any u64.
        let _ = self.histogram.record(ns);
        self.max = self.max.max(ns);
    }

    /// How many were added.
    pub fn len(&self) -> u64 {
        self.histogram.len()
    }

    pub fn is_empty(&self) -> bool {
        self.histogram.is_empty()
    }

    /// The `q`-quantile (0 if there is none).
    pub fn quantile(&self, q: f64) -> u64 {
        if self.is_empty() { 0 } else { self.histogram.value_at_quantile(q).min(self.max) }
    }

    pub fn max(&self) -> u64 {
        self.max
    }
}

/// The real-time figures of a run: the nodes' counts and the plant's `lateness` quantiles.
pub fn timing(reports: &[&NodeReport], lateness: &Timings, period_ms: f64) -> Timing {
    let of = |node: NodeId| reports.iter().find(|r| r.node == node);
    let us = |ns: u64| ns as f64 / 1000.0;
    Timing {
        period_ms,
        deadline_misses: reports
            .iter()
            .filter(|r| r.node != NodeId::Controller)
            .map(|r| (r.node.name().to_string(), r.deadline_misses))
            .collect(),
        late_events: of(NodeId::Controller).map_or(0, |r| r.late_events),
        skipped_steps: reports.iter().map(|r| r.skipped_steps).max().unwrap_or(0),
        jitter_us_p50: us(lateness.quantile(0.5)),
        jitter_us_p99: us(lateness.quantile(0.99)),
        jitter_us_max: us(lateness.max()),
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
    /// Why the run failed, if it did: then there are no savings.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// The time-triggered baseline: a second run, same transport, clock and scenario with
    /// `trigger.mode = time`; absent when it was not run (`--no-baseline`, or this run failed).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub time_triggered: Option<Baseline>,
    /// Steps the sensor side decided (`K` unless the run failed).
    pub decided_steps: u64,
    pub links: Vec<LinkCount>,
    /// The run's pacing, apart from the links.
    pub pacing: Pacing,
    /// Outputs that came late, within `link.bound`, and were replayed into the observer
    /// (`docs/DELAY.md`): received, and neither stale nor lost.
    #[serde(skip_serializing_if = "is_zero")]
    pub late_outputs: u64,
    /// The event link against the baseline's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub event_link_savings: Option<Savings>,
    /// On namespaced hosts: what each host's interface carried.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hosts: Option<Vec<Wire>>,
    /// On namespaced hosts: the observer host's sent traffic against the baseline's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub observer_host_savings: Option<WireSavings>,
    /// Set when the event-triggered loop does not track ([`crate::summary::tracking_warning`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub warning: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub realtime: Option<Timing>,
    /// Per node, the real-time knobs asked for and how each went.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub knobs: BTreeMap<String, Vec<String>>,
    /// Real time: the observer's and the controller's clock checks against the plant's.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub clocks: Vec<NodeClock>,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}

/// The outputs the observer took late ([`RunSummary::late_outputs`]).
pub fn late_outputs(reports: &[&NodeReport]) -> u64 {
    reports.iter().filter(|r| r.node == NodeId::Observer).map(|r| r.late_outputs).sum()
}

/// One node's clock checks against the plant's clock ([`proto::clock_sync`]).
#[derive(Debug, Clone, Serialize)]
pub struct NodeClock {
    pub node: NodeId,
    #[serde(flatten)]
    pub check: ClockCheck,
}

/// The clock checks the reports hold, in [`NodeId::ALL`] order.
pub fn clocks(reports: &[&NodeReport]) -> Vec<NodeClock> {
    let checked = reports.iter().filter_map(|r| Some(NodeClock { node: r.node, check: r.clock.clone()? }));
    checked.collect()
}

/// `clock of the observer: ...`, one line per node.
fn clock_lines(clocks: &[NodeClock]) -> String {
    let mut out = String::new();
    for NodeClock { node, check: c } in clocks {
        let start = c.start.map_or("not measured".to_string(), |s| s.to_string());
        let run = match c.worst {
            Some(w) => format!(
                "{}, the largest offset {w}, {} beyond the budget",
                crate::summary::count(c.samples, "check"),
                c.beyond_budget
            ),
            None => "no check".to_string(),
        };
        out += &format!(
            "clock of the {} against the plant's (budget {} ms): at the start {start}; during the run {run}{}\n",
            node.name(),
            c.budget_ns as f64 / 1e6,
            if c.unanswered > 0 { format!(", {} unanswered", c.unanswered) } else { String::new() }
        );
    }
    out
}

/// The time-triggered baseline run.
#[derive(Debug, Clone, Serialize)]
pub struct Baseline {
    pub run_id: String,
    #[serde(flatten)]
    pub figures: Figures,
    pub links: Vec<LinkCount>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hosts: Option<Vec<Wire>>,
    /// Real time: the baseline's figures, as [`RunSummary::realtime`] has the run's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub realtime: Option<Timing>,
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
        "steps {}   events {}   trigger rate {:.1} %   MSTE {:.6}",
        f.steps,
        f.events,
        100.0 * f.trigger_rate,
        f.mste
    );
    match &s.time_triggered {
        Some(b) => out += &format!("   (time-triggered run {}: MSTE {:.6})\n", b.run_id, b.figures.mste),
        None => out += "\n",
    }
    match (&s.error, &s.event_link_savings) {
        (Some(e), _) => out += &format!("FAILED at step {}: {e}\n", s.decided_steps),
        (None, Some(v)) => {
            out += &format!(
                "savings on the observer -> controller link: {:.1} % of frames ({} instead of {}), {:.1} % of bytes ({} instead of {})\n",
                100.0 * v.frames,
                v.event_triggered.messages,
                v.time_triggered.messages,
                100.0 * v.bytes,
                v.event_triggered.bytes,
                v.time_triggered.bytes
            );
        }
        (None, None) => out += "savings: not measured (no time-triggered baseline run)\n",
    }
    if let (None, Some(w)) = (&s.error, &s.observer_host_savings) {
        out += &format!(
            "on the wire, the {} host sent {:.1} % fewer bytes ({} instead of {}), {:.1} % fewer packets ({} instead of {}): \
             everything its interface sent, TCP/IP and Zenoh included{}\n",
            w.node.name(),
            100.0 * w.bytes,
            w.event_triggered_bytes,
            w.time_triggered_bytes,
            100.0 * w.packets,
            w.event_triggered_packets,
            w.time_triggered_packets,
            if s.clock == Clock::Lockstep { ", and the simulation clock's ticks" } else { "" }
        );
    }
    if let Some(w) = &s.warning {
        out += &format!("WARNING: {w}\n");
    }
    out += "\n";
    out += &links_table(&s.links);
    let p = &s.pacing;
    let gaps: Vec<String> =
        p.gaps.iter().map(|(c, n)| format!("{} on {c}", crate::summary::count(*n, "gap"))).collect();
    let gaps = if gaps.is_empty() { String::new() } else { format!("; {}", gaps.join(", ")) };
    out += &match p.channel {
        Channel::SimClock => format!(
            "simulation clock (lock-step pacing, not link traffic): {}, {} bytes{gaps}\n",
            crate::summary::count(p.sent.messages, "tick"),
            p.sent.bytes
        ),
        _ => format!(
            "start handshake (plant -> controller): {}\n",
            crate::summary::count(p.sent.messages, "frame")
        ),
    };
    if s.late_outputs > 0 {
        out += &format!("late outputs replayed into the observer (within link.bound): {}\n", s.late_outputs);
    }
    for (node, knobs) in &s.knobs {
        out += &format!("real-time knobs, {node}: {}\n", knobs.join("; "));
    }
    if let Some(hosts) = &s.hosts {
        out += &host_table(hosts);
    }
    let baseline = s.time_triggered.as_ref().and_then(|b| b.realtime.as_ref());
    for (t, which) in [(&s.realtime, ""), (&baseline.cloned(), ", time-triggered baseline")] {
        let Some(t) = t else { continue };
        let misses: Vec<String> = t.deadline_misses.iter().map(|(n, m)| format!("{n} {m}")).collect();
        out += &format!(
            "\nreal time at {} ms{which}: deadline misses {}; late events {}; steps skipped (a node woke too late for them) {}; sampling jitter p50 {:.1} us, p99 {:.1} us, max {:.1} us\n",
            t.period_ms,
            misses.join(", "),
            t.late_events,
            t.skipped_steps,
            t.jitter_us_p50,
            t.jitter_us_p99,
            t.jitter_us_max
        );
    }
    out + &clock_lines(&s.clocks)
}

/// What each host's interface carried.
pub fn host_table(hosts: &[Wire]) -> String {
    let ns = hosts.iter().map(|w| w.namespace.len() + 2).max().unwrap_or(0);
    let mut out = format!(
        "\n{:<12}{:<ns$}{:<12}{:>12}{:>10}{:>12}{:>10}\n",
        "host", "namespace", "address", "sent bytes", "packets", "recv bytes", "packets"
    );
    for w in hosts {
        let c = &w.counters;
        out += &format!(
            "{:<12}{:<ns$}{:<12}{:>12}{:>10}{:>12}{:>10}\n",
            w.host,
            w.namespace,
            w.address.to_string(),
            c.tx_bytes,
            c.tx_packets,
            c.rx_bytes,
            c.rx_packets
        );
    }
    out + &format!(
        "(on each host's {}: every frame of TCP/IP and Zenoh, both ways)\n",
        hosts.first().map_or("", |w| w.interface)
    )
}

#[cfg(test)]
mod tests {
    use super::{Timings, quantile};

    #[test]
    fn nearest_rank_quantiles() {
        let v: Vec<u64> = (1..=100).collect();
        assert_eq!(quantile(&v, 0.5), 50);
        assert_eq!(quantile(&v, 0.99), 99);
        assert_eq!(quantile(&v, 1.0), 100);
        assert_eq!(quantile(&[7], 0.5), 7);
        assert_eq!(quantile(&[], 0.5), 0);
    }

    #[test]
    fn timings_quantiles_are_within_a_thousandth_of_the_exact_ones_and_the_max_is_exact() {
        // Lateness-like values from 1 us to 2 ms, uneven, in no order.
        let values: Vec<u64> = (0..200_000u64).map(|i| 1_000 + (i * 7919 % 200_003) * 10 + i % 13).collect();
        let mut t = Timings::default();
        values.iter().for_each(|&v| t.add(v));
        let mut sorted = values.clone();
        sorted.sort_unstable();
        assert_eq!(t.len(), values.len() as u64);
        assert_eq!(t.max(), *sorted.last().unwrap());
        for q in [0.5, 0.9, 0.99, 0.999] {
            let (got, exact) = (t.quantile(q) as f64, quantile(&sorted, q) as f64);
            assert!((got - exact).abs() <= exact * 1e-3, "q {q}: {got} against {exact}");
        }
        assert_eq!(Timings::default().quantile(0.5), 0);
    }
}
