//! The sans-I/O core of a live view: a run's frames in (as a watcher takes them off its
//! channels, or as a recording holds them), the messages of the view's topics and its metrics
//! out. No clock, thread or socket: the caller says when each frame came.
//!
//! * The link topics are the recording's (`/output/observer`, `/control/plant`, ...: one per
//!   link, [`record::file::TopicKind`]), with its JSON Schemas: a frame of a channel is one
//!   message on each of the channel's link topics, its decoded fields and the frame itself
//!   (base64); the times a recording adds (sent, received) are null, as a watcher does not
//!   know them.
//! * `/tracking`: per step, `y(k)`, `yd(k)` and the tracking error `z1(k) = y(k) - yd(k)` (24).
//! * `/metrics`: what the run has done so far ([`Metrics`]); in real time also its timing as the
//!   view sees it ([`LiveTiming`]: deadline misses and the sampling jitter's quantiles) and each
//!   node's clock against the plant's ([`ClockSeen`], from the clock checks' asks).
//!
//! A message's time is the run's own clock: `k T` in lock-step (the simulated time, which the
//! server also broadcasts), the wall clock in real time.

use base64::Engine;
use base64::engine::general_purpose::STANDARD as BASE64;
use proto::codec::decode_msg_any;
use proto::{Channel, ChannelKind, Clock, Msg, NodeId, Scenario};
use record::file::{Delivery, TopicKind, msg_fields, schema};
use serde::Serialize;
use serde_json::{Map, Value, json};
use sim::joined::Timings;

/// The derived topic of `y`, `yd` and `z1` per step.
pub const TRACKING: &str = "/tracking";
/// The topic of the run's metrics so far.
pub const METRICS: &str = "/metrics";

/// A topic of the view: its name and the JSON Schema of its messages.
#[derive(Debug, Clone)]
pub struct Topic {
    pub name: String,
    pub schema: Value,
}

/// The topics of a view of a run under `clock`: its links', then [`TRACKING`] and [`METRICS`].
pub fn topics(clock: Clock) -> Vec<Topic> {
    let links = TopicKind::all(clock)
        .into_iter()
        .filter(|k| matches!(k, TopicKind::Link { .. }))
        .map(|k| Topic { name: k.topic(), schema: schema(k) });
    let real = json!({"type": ["number", "null"], "description": "null if not finite"});
    let tracking = json!({
        "title": "etcnet tracking: y(k), yd(k), z1(k) = y(k) - yd(k)",
        "type": "object",
        "properties": {"k": {"type": "integer"}, "t": {"type": "number", "description": "k T, seconds"},
                       "y": real, "yd": real, "z1": real},
        "required": ["k", "t"],
    });
    let metrics = json!({
        "title": "etcnet metrics of a run so far",
        "type": "object",
        "properties": {
            "k": {"type": ["integer", "null"], "description": "the newest step seen"},
            "steps": {"type": "integer"}, "events": {"type": "integer"},
            "trigger_rate": real, "savings": real, "mste": real,
            "links": {"type": "array", "items": {"type": "object"}},
            "viewer_dropped": {"type": "integer", "description": "frames the viewer could not keep up with"},
            "clients": {"type": "array", "items": {"type": "object"},
                        "description": "each viewer connected: its address and the messages it lost (it did not read them in time)"},
            "timing": {"type": ["object", "null"],
                       "description": "real time, as the view sees it: deadline_misses, jitter_us_p50, jitter_us_p99, jitter_us_max"},
            "clocks": {"type": "array", "items": {"type": "object"},
                       "description": "real time: each node's clock against the plant's, as its clock checks measured it (node, rounds, offset_ns and rtt_ns of the newest round, worst_offset_ns)"},
            "final": {"type": "boolean"},
            "summary": {"type": ["object", "null"], "description": "the run's summary (final only)"},
        },
        "required": ["steps", "events", "links", "final"],
    });
    links
        .chain([
            Topic { name: TRACKING.into(), schema: tracking },
            Topic { name: METRICS.into(), schema: metrics },
        ])
        .collect()
}

/// The channels a view watches in `clock`: the run's links and its pacing, and in real time the
/// nodes' asks of the clock checks (each tells the node's round before it,
/// [`proto::clock_sync::ClockAsk::last`]; the plant's replies tell the view nothing more).
pub fn watched(clock: Clock) -> impl Iterator<Item = Channel> {
    Channel::ALL.into_iter().filter(move |c| c.used_in(clock) && *c != Channel::ClockReply)
}

/// A node's clock as the asks of its clock checks tell it (real time).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClockSeen {
    pub node: NodeId,
    /// Rounds told so far.
    pub rounds: u64,
    /// The newest round: the node's clock less the plant's, and the round trip.
    pub offset_ns: i64,
    pub rtt_ns: u64,
    /// The round of the largest offset (either sign) told so far.
    pub worst_offset_ns: i64,
}

/// One message for topic `topic` (an index into [`topics`]) at `log_time` ns.
#[derive(Debug, Clone, PartialEq)]
pub struct Out {
    pub topic: usize,
    pub log_time: u64,
    pub data: Vec<u8>,
}

/// One channel's frames as the view saw them.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct LinkSeen {
    pub channel: Option<Channel>,
    pub from: Option<NodeId>,
    /// The link topics the channel's frames go to.
    pub topics: Vec<String>,
    /// Frames seen (gaps apart) and their bytes.
    pub frames: u64,
    pub bytes: u64,
    /// Lock-step: steps the link did not deliver at their step (lost or delayed), each said by
    /// a gap frame in the frame's place.
    pub gaps: u64,
    /// Channels with a frame every step: steps skipped between two frames seen (the link lost
    /// them in real time, or the viewer fell behind).
    pub unseen: u64,
    #[serde(skip)]
    next: Option<u64>,
}

/// A viewer and the messages it lost: its outbox was full (it did not read them in time).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClientSeen {
    pub addr: String,
    pub dropped: u64,
}

/// Real time, as the view sees the frames: the sampling instants are `t0 + k T` (the plant's
/// start frame).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LiveTiming {
    /// Steps `k > 0` whose output came before the control of step `k - 1`: the control input was
    /// not there when the plant sampled (the nodes count theirs, in the summary's `timing`).
    pub deadline_misses: u64,
    /// Lateness of each output `y(k)`, `k > 0`, against its instant `t0 + k T`, as it reached the
    /// view (the plant's sampling lateness and the frame's way to the view), in microseconds;
    /// `None` until there is one (a view that attached after the start has no `t0`).
    pub jitter_us_p50: Option<f64>,
    pub jitter_us_p99: Option<f64>,
    pub jitter_us_max: Option<f64>,
}

/// The metrics of a run so far: a [`METRICS`] message.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Metrics {
    pub k: Option<u64>,
    pub steps: u64,
    pub events: u64,
    pub trigger_rate: Option<f64>,
    pub savings: Option<f64>,
    /// `(1/K) sum z1(k)^2` over the steps seen.
    pub mste: Option<f64>,
    pub links: Vec<LinkSeen>,
    pub viewer_dropped: u64,
    pub clients: Vec<ClientSeen>,
    /// Real time only.
    pub timing: Option<LiveTiming>,
    /// Real time only: the observer's and the controller's, once each has told a round.
    pub clocks: Vec<ClockSeen>,
    #[serde(rename = "final")]
    pub last: bool,
    pub summary: Option<Value>,
}

/// The state of a view of one run.
#[derive(Debug, Clone)]
pub struct Feed {
    scenario: Scenario,
    clock: Clock,
    ts_ns: f64,
    topics: Vec<Topic>,
    links: Vec<LinkSeen>,
    steps: u64,
    events: u64,
    sq_sum: f64,
    newest: Option<u64>,
    /// The first step whose output was not finite.
    diverged: Option<u64>,
    /// Frames the view's queue had no room for.
    pub viewer_dropped: u64,
    /// The viewers and what each lost.
    pub clients: Vec<ClientSeen>,
    /// Real time: the start (`t0`, `T`), the newest control step seen, the misses and the
    /// outputs' lateness.
    start: Option<(u64, u64)>,
    control: Option<u64>,
    misses: u64,
    lateness: Timings,
    clocks: Vec<ClockSeen>,
}

impl Feed {
    pub fn new(scenario: &Scenario, clock: Clock) -> Self {
        let topics = topics(clock);
        let links = watched(clock)
            .filter(|c| c.kind() != ChannelKind::Clock)
            .map(|c| LinkSeen {
                channel: Some(c),
                from: Some(c.publisher()),
                topics: c.subscribers().iter().map(|to| format!("/{c}/{}", to.name())).collect(),
                ..LinkSeen::default()
            })
            .collect();
        Self {
            scenario: scenario.clone(),
            clock,
            ts_ns: scenario.ts * 1e9,
            topics,
            links,
            steps: 0,
            events: 0,
            sq_sum: 0.0,
            newest: None,
            diverged: None,
            viewer_dropped: 0,
            clients: Vec::new(),
            start: None,
            control: None,
            misses: 0,
            lateness: Timings::default(),
            clocks: Vec::new(),
        }
    }

    pub fn topics(&self) -> &[Topic] {
        &self.topics
    }

    pub fn clock(&self) -> Clock {
        self.clock
    }

    fn topic(&self, name: &str) -> usize {
        self.topics.iter().position(|t| t.name == name).expect("a topic of the view")
    }

    /// `k T` in ns.
    fn step_time(&self, k: u64) -> u64 {
        (k as f64 * self.ts_ns).round() as u64
    }

    /// The simulated time of the newest step seen, in lock-step.
    pub fn sim_time(&self) -> Option<u64> {
        (self.clock == Clock::Lockstep).then_some(self.step_time(self.newest?))
    }

    /// The first step whose output was not finite (the run has failed there).
    pub fn diverged(&self) -> Option<u64> {
        self.diverged
    }

    /// A frame of `channel` that came at `wall_ns` (ns since the Unix epoch): the messages it
    /// makes.
    pub fn frame(&mut self, channel: Channel, frame: &[u8], wall_ns: u64) -> Vec<Out> {
        self.frame_for(channel, frame, wall_ns, &|_| true)
    }

    /// [`Feed::frame`], making only the messages of the topics `wanted` (by index into
    /// [`topics`]: those some viewer subscribes to); the metrics count every frame.
    pub fn frame_for(
        &mut self,
        channel: Channel,
        frame: &[u8],
        wall_ns: u64,
        wanted: &dyn Fn(usize) -> bool,
    ) -> Vec<Out> {
        let msg = decode_msg_any(channel, frame).ok();
        if let Some(Msg::ClockAsk(ask)) = &msg {
            self.clock_told(ask);
            return Vec::new();
        }
        let k = msg.as_ref().and_then(step);
        let log_time = match (self.clock, k) {
            (Clock::Lockstep, Some(k)) => self.step_time(k),
            _ => wall_ns,
        };
        let Some(link) = self.links.iter_mut().find(|l| l.channel == Some(channel)) else {
            return Vec::new();
        };
        if let Some(Msg::Gap(..)) = msg {
            link.gaps += 1;
            return Vec::new();
        }
        link.frames += 1;
        link.bytes += frame.len() as u64;
        if let (Some(k), true) = (k, every_step(channel)) {
            if let Some(next) = link.next {
                link.unseen += k.saturating_sub(next);
            }
            link.next = Some(link.next.map_or(k + 1, |n| n.max(k + 1)));
        }
        let names = link.topics.clone();
        let mut out = Vec::with_capacity(names.len() + 1);
        let to: Vec<usize> = names.iter().map(|n| self.topic(n)).filter(|&t| wanted(t)).collect();
        if !to.is_empty() {
            let data = delivery(msg.as_ref(), frame);
            out.extend(to.into_iter().map(|topic| Out { topic, log_time, data: data.clone() }));
        }
        if self.clock == Clock::Realtime {
            self.time(msg.as_ref(), wall_ns);
        }
        match msg {
            Some(Msg::Output(o)) => {
                self.steps += 1;
                self.newest = Some(self.newest.map_or(o.k, |n| n.max(o.k)));
                let yd = self.scenario.yd(o.k);
                let z1 = o.y - yd;
                if z1.is_finite() {
                    self.sq_sum += z1 * z1;
                } else {
                    self.diverged.get_or_insert(o.k);
                }
                let topic = self.topic(TRACKING);
                if wanted(topic) {
                    let t = o.k as f64 * self.scenario.ts;
                    let data =
                        json!({"k": o.k, "t": t, "y": finite(o.y), "yd": finite(yd), "z1": finite(z1)});
                    out.push(Out { topic, log_time, data: data.to_string().into_bytes() });
                }
            }
            Some(Msg::Event(_)) => self.events += 1,
            _ => {}
        }
        out
    }

    /// Real time: what a node's ask tells of its clock.
    fn clock_told(&mut self, ask: &proto::clock_sync::ClockAsk) {
        let Some(s) = ask.last else { return };
        let i = self.clocks.iter().position(|c| c.node == ask.from).unwrap_or_else(|| {
            let offset_ns = s.offset_ns;
            self.clocks.push(ClockSeen {
                node: ask.from,
                rounds: 0,
                offset_ns,
                rtt_ns: 0,
                worst_offset_ns: offset_ns,
            });
            self.clocks.len() - 1
        });
        let seen = &mut self.clocks[i];
        seen.rounds += 1;
        (seen.offset_ns, seen.rtt_ns) = (s.offset_ns, s.rtt_ns);
        if s.offset_ns.unsigned_abs() > seen.worst_offset_ns.unsigned_abs() {
            seen.worst_offset_ns = s.offset_ns;
        }
    }

    /// Real time: a frame's part in the timing, seen at `wall_ns`.
    fn time(&mut self, msg: Option<&Msg>, wall_ns: u64) {
        match msg {
            Some(Msg::Start(s)) => self.start = Some((s.t0, s.period)),
            Some(Msg::Control(c)) => self.control = Some(self.control.map_or(c.k, |n| n.max(c.k))),
            Some(Msg::Output(o)) if o.k > 0 => {
                if self.control.is_none_or(|c| c + 1 < o.k) {
                    self.misses += 1;
                }
                if let Some((t0, period)) = self.start {
                    let due = t0.saturating_add(o.k.saturating_mul(period));
                    self.lateness.add(wall_ns.saturating_sub(due));
                }
            }
            _ => {}
        }
    }

    /// Real time: the timing so far.
    pub fn timing(&self) -> Option<LiveTiming> {
        let us = |ns: u64| (!self.lateness.is_empty()).then_some(ns as f64 / 1000.0);
        (self.clock == Clock::Realtime).then(|| LiveTiming {
            deadline_misses: self.misses,
            jitter_us_p50: us(self.lateness.quantile(0.5)),
            jitter_us_p99: us(self.lateness.quantile(0.99)),
            jitter_us_max: us(self.lateness.max()),
        })
    }

    /// The metrics so far; the last one carries the run's summary.
    pub fn metrics(&self, summary: Option<Value>) -> Metrics {
        let rate = (self.steps > 0).then(|| self.events as f64 / self.steps as f64);
        Metrics {
            k: self.newest,
            steps: self.steps,
            events: self.events,
            trigger_rate: rate,
            savings: rate.map(|r| 1.0 - r),
            mste: (self.steps > 0).then(|| self.sq_sum / self.steps as f64).filter(|m| m.is_finite()),
            links: self.links.clone(),
            viewer_dropped: self.viewer_dropped,
            clients: self.clients.clone(),
            timing: self.timing(),
            clocks: self.clocks.clone(),
            last: summary.is_some(),
            summary,
        }
    }

    /// The metrics so far as a [`METRICS`] message at `log_time`.
    pub fn metrics_out(&self, summary: Option<Value>, log_time: u64) -> Out {
        let data = serde_json::to_vec(&self.metrics(summary)).expect("metrics always serialise");
        Out { topic: self.topic(METRICS), log_time, data }
    }
}

/// A link message: the frame's decoded fields (or that it does not decode) and the frame.
fn delivery(msg: Option<&Msg>, frame: &[u8]) -> Vec<u8> {
    let fields = match msg {
        Some(m) => msg_fields(m),
        None => Map::from_iter([("rejected".to_string(), Value::from("the frame does not decode"))]),
    };
    let delivery = Delivery {
        fields,
        frame: BASE64.encode(frame),
        sent_ns: None,
        received_ns: None,
        handled_ns: None,
        latency_ns: None,
        sender_seq: None,
        receiver_seq: None,
    };
    serde_json::to_vec(&delivery).expect("a delivery always serialises")
}

/// The step a message is of.
fn step(msg: &Msg) -> Option<u64> {
    match msg {
        Msg::Output(m) => Some(m.k),
        Msg::Event(m) => Some(m.k),
        Msg::Control(m) => Some(m.k),
        Msg::Tick(m) => Some(m.k),
        Msg::Gap(_, g) => Some(g.k),
        Msg::Start(_) | Msg::ClockAsk(_) | Msg::ClockReply(_) => None,
    }
}

/// Channels that carry a frame (or, in lock-step, a gap) at every step.
fn every_step(channel: Channel) -> bool {
    matches!(channel, Channel::Output | Channel::Control | Channel::SimClock)
}

fn finite(x: f64) -> Value {
    if x.is_finite() { json!(x) } else { Value::Null }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::codec::encode;

    fn feed(clock: Clock) -> Feed {
        Feed::new(&Scenario::load("paper_kmax", &[]).unwrap(), clock)
    }

    fn names(f: &Feed, outs: &[Out]) -> Vec<String> {
        outs.iter().map(|o| f.topics()[o.topic].name.clone()).collect()
    }

    #[test]
    fn a_control_frame_goes_to_both_of_its_links_at_the_simulated_time() {
        let mut f = feed(Clock::Lockstep);
        let c = encode(&proto::Control { k: 4, u: 0.5, w_next: 1.0, ack: None });
        let outs = f.frame(Channel::Control, &c, 123);
        assert_eq!(names(&f, &outs), ["/control/plant", "/control/observer"]);
        assert_eq!(outs[0].log_time, (4.0 * f.scenario.ts * 1e9).round() as u64);
        let d: Delivery = serde_json::from_slice(&outs[0].data).unwrap();
        assert_eq!(d.fields["u"], json!(0.5));
        assert_eq!(BASE64.decode(d.frame).unwrap(), c, "the frame itself, bit for bit");
    }

    #[test]
    fn outputs_make_tracking_and_metrics_count_events_and_unseen_steps() {
        let mut f = feed(Clock::Realtime);
        for k in [0, 1, 4] {
            let outs = f.frame(Channel::Output, &encode(&proto::Output { k, y: 0.0 }), 7);
            assert_eq!(names(&f, &outs), ["/output/observer", TRACKING]);
            assert_eq!(outs[0].log_time, 7, "real time: the wall clock");
        }
        f.frame(
            Channel::Event,
            &encode(&proto::Event { k: 1, xhat: vec![0.0], chi: vec![0.0], model: None }),
            8,
        );
        let m = f.metrics(None);
        assert_eq!((m.steps, m.events, m.k, m.last), (3, 1, Some(4), false));
        let output = m.links.iter().find(|l| l.channel == Some(Channel::Output)).unwrap();
        assert_eq!((output.frames, output.unseen), (3, 2), "steps 2 and 3 were not seen");
        let yd: f64 = [0, 1, 4].iter().map(|&k| f.scenario.yd(k).powi(2)).sum();
        assert!((m.mste.unwrap() - yd / 3.0).abs() < 1e-12);
    }

    #[test]
    fn the_clock_checks_asks_give_each_nodes_offset_and_show_nothing() {
        use proto::clock_sync::{ClockAsk, Sample};
        let mut f = feed(Clock::Realtime);
        assert!(watched(Clock::Realtime).any(|c| c == Channel::ClockController));
        assert!(
            f.metrics(None).links.iter().all(|l| l.channel.is_some_and(|c| c.kind() != ChannelKind::Clock))
        );
        let ask = |from, last| encode(&ClockAsk { from, seq: 1, t1: 5, last });
        let round = |offset_ns, rtt_ns| Some(Sample { offset_ns, rtt_ns });
        assert!(f.frame(Channel::ClockController, &ask(NodeId::Controller, None), 0).is_empty());
        assert!(f.metrics(None).clocks.is_empty(), "no round told yet");
        for (offset, rtt) in [(-3_000, 40_000), (7_000, 50_000), (2_000, 30_000)] {
            let outs = f.frame(Channel::ClockController, &ask(NodeId::Controller, round(offset, rtt)), 0);
            assert!(outs.is_empty(), "no topic of its own");
        }
        f.frame(Channel::ClockObserver, &ask(NodeId::Observer, round(100, 20_000)), 0);
        let m = f.metrics(None);
        let controller = m.clocks.iter().find(|c| c.node == NodeId::Controller).unwrap();
        assert_eq!(
            (controller.rounds, controller.offset_ns, controller.rtt_ns, controller.worst_offset_ns),
            (3, 2_000, 30_000, 7_000)
        );
        assert_eq!(m.clocks.iter().find(|c| c.node == NodeId::Observer).unwrap().offset_ns, 100);
        assert_eq!(m.steps, 0, "asks are not steps");
    }

    #[test]
    fn a_gap_is_counted_not_shown_and_a_non_finite_output_is_a_divergence() {
        let mut f = feed(Clock::Lockstep);
        assert!(f.frame(Channel::Output, &encode(&proto::Gap { k: 2 }), 0).is_empty());
        f.frame(Channel::Output, &encode(&proto::Output { k: 3, y: f64::NAN }), 0);
        assert_eq!(f.diverged(), Some(3));
        let output = f.metrics(None).links.into_iter().find(|l| l.channel == Some(Channel::Output)).unwrap();
        assert_eq!((output.frames, output.gaps), (1, 1));
    }

    #[test]
    fn real_time_counts_an_output_before_the_last_control_as_a_miss_and_its_lateness() {
        let mut f = feed(Clock::Realtime);
        let (t0, p) = (1_000_000_000u64, 10_000_000u64);
        let output = |k| encode(&proto::Output { k, y: 0.0 });
        let control = |k| encode(&proto::Control { k, u: 0.0, w_next: 0.0, ack: None });
        f.frame(Channel::Start, &encode(&proto::Start { t0, period: p }), t0 - 5);
        f.frame(Channel::Output, &output(0), t0 + 90_000);
        f.frame(Channel::Control, &control(0), t0 + p / 2);
        f.frame(Channel::Output, &output(1), t0 + p + 10_000);
        // No control of step 1 before the output of step 2: a miss.
        f.frame(Channel::Output, &output(2), t0 + 2 * p + 30_000);
        f.frame(Channel::Control, &control(1), t0 + 2 * p + 40_000);
        f.frame(Channel::Control, &control(2), t0 + 2 * p + p / 2);
        f.frame(Channel::Output, &output(3), t0 + 3 * p + 5_000);
        let t = f.metrics(None).timing.expect("real time has a timing");
        assert_eq!(t.deadline_misses, 1);
        assert_eq!(t.jitter_us_max, Some(30.0), "the largest exactly; step 0 is no sample of the schedule");
        assert!((t.jitter_us_p50.unwrap() - 10.0).abs() < 0.011, "{t:?}");
        assert!((t.jitter_us_p99.unwrap() - 30.0).abs() < 0.031, "{t:?}");
        assert_eq!(feed(Clock::Lockstep).metrics(None).timing, None);
        // Attached after the start: the misses, but no schedule to be late against.
        let mut late = feed(Clock::Realtime);
        late.frame(Channel::Output, &output(5), t0 + 5 * p);
        late.frame(Channel::Output, &output(6), t0 + 6 * p);
        let t = late.metrics(None).timing.unwrap();
        assert_eq!((t.deadline_misses, t.jitter_us_max), (2, None));
    }

    #[test]
    fn only_the_wanted_topics_are_made_and_every_frame_is_counted() {
        let mut f = feed(Clock::Lockstep);
        let c = encode(&proto::Control { k: 0, u: 0.5, w_next: 1.0, ack: None });
        let plant = f.topic("/control/plant");
        let outs = f.frame_for(Channel::Control, &c, 0, &|t| t == plant);
        assert_eq!(names(&f, &outs), ["/control/plant"]);
        let o = encode(&proto::Output { k: 0, y: 0.25 });
        assert!(f.frame_for(Channel::Output, &o, 0, &|_| false).is_empty());
        let m = f.metrics(None);
        assert_eq!(m.steps, 1);
        let frames: Vec<u64> = m.links.iter().map(|l| l.frames).collect();
        assert_eq!(frames[..3], [1, 0, 1], "output, event, control: each frame counted");
    }
}
