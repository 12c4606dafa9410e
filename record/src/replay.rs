//! `etcnet replay`: one node's machine, rebuilt from the recorded scenario and pace, fed the
//! node's recorded inputs (start, frames received, timeouts) in the recorded order at the
//! recorded times, its outputs checked against the frames it sent.
//!
//! The shell sends what a machine has to send right after each input, so "the frames sent
//! after input `i`" is part of what is compared: a frame that is right but comes at another
//! point differs too. With changed parameters the outputs are compared step by step instead
//! ([`Divergence`]).

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};

use controller_node::ControllerNode;
use observer_node::ObserverNode;
use plant_node::PlantNode;
use proto::codec::{decode_msg, encode_msg};
use proto::{Channel, Machine, Msg, NodeId, Override, Scenario};

use super::file::Recording;
use super::log::{Item, NodeLog};

/// A frame a node sent, and after how many of its inputs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    pub after: usize,
    pub channel: Channel,
    pub bytes: Vec<u8>,
}

/// What replaying one node gives.
#[derive(Debug, Clone)]
pub struct Replay {
    pub node: NodeId,
    pub inputs: usize,
    pub recorded: Vec<Frame>,
    pub replayed: Vec<Frame>,
    /// The system order, for decoding.
    n: usize,
}

/// Why a recording cannot be replayed.
pub type Error = String;

/// Replays `node` of `rec`, with `overrides` applied to the recorded scenario; `None` if `stop`
/// was set.
pub fn replay(
    rec: &Recording,
    node: NodeId,
    overrides: &[Override],
    stop: &AtomicBool,
) -> Result<Option<Replay>, Error> {
    let log = rec.node(node).ok_or_else(|| format!("the recording has no log of the {}", node.name()))?;
    let recorded_scenario =
        Scenario::from_toml("the recorded scenario", &rec.run.scenario, &[]).map_err(|e| e.to_string())?;
    let s = Scenario::from_toml("the recorded scenario", &rec.run.scenario, overrides)
        .map_err(|e| e.to_string())?;
    if s.n != recorded_scenario.n {
        return Err(format!(
            "the recorded frames are of a system of order n = {}: --set cannot change it",
            recorded_scenario.n
        ));
    }
    let pace = rec.run.pace();
    let replayed = match node {
        NodeId::Plant => feed(PlantNode::new(&s, pace), log, s.n, stop)?,
        NodeId::Observer => feed(ObserverNode::new(&s, pace), log, s.n, stop)?,
        NodeId::Controller => feed(ControllerNode::new(&s, pace), log, s.n, stop)?,
    };
    let Some(replayed) = replayed else { return Ok(None) };
    let (inputs, recorded) = sent(log);
    Ok(Some(Replay { node, inputs, recorded, replayed, n: s.n }))
}

/// The frames `log` says its node sent, and its number of inputs.
fn sent(log: &NodeLog) -> (usize, Vec<Frame>) {
    let mut inputs = 0;
    let mut frames = Vec::new();
    for item in &log.items {
        match item {
            Item::Start { .. } | Item::Received { .. } | Item::Timeout { .. } => inputs += 1,
            Item::Handled { .. } | Item::Clock { .. } => {}
            Item::Sent { channel, frame, .. } => {
                frames.push(Frame { after: inputs, channel: *channel, bytes: frame.clone() })
            }
        }
    }
    (inputs, frames)
}

/// Feeds `machine` the inputs of `log`; the frames it sends.
fn feed(
    mut machine: impl Machine,
    log: &NodeLog,
    n: usize,
    stop: &AtomicBool,
) -> Result<Option<Vec<Frame>>, Error> {
    let items = &log.items;
    let mut inputs = 0;
    let mut out = Vec::new();
    for (i, item) in items.iter().enumerate() {
        if stop.load(Ordering::Relaxed) {
            return Ok(None);
        }
        match item {
            Item::Start { at } => machine.start(*at),
            Item::Timeout { at } => machine.handle_timeout(*at),
            Item::Received { channel, frame, .. } => {
                let handled = match items.get(i + 1) {
                    Some(Item::Handled { at }) => Some(*at),
                    _ => None,
                };
                match (decode_msg(*channel, frame, n), handled) {
                    (Ok(msg), Some(at)) => machine.handle_message(at, &msg),
                    (Err(_), None) => {}
                    (Ok(_), None) => {
                        return Err(format!("entry {i}: a {channel} frame recorded as rejected decodes"));
                    }
                    (Err(e), Some(_)) => {
                        return Err(format!(
                            "entry {i}: a {channel} frame handed to the machine does not decode: {e}"
                        ));
                    }
                }
            }
            Item::Handled { .. } | Item::Sent { .. } | Item::Clock { .. } => continue,
        }
        inputs += 1;
        while let Some(msg) = machine.poll_transmit() {
            let mut bytes = Vec::new();
            encode_msg(msg, &mut bytes);
            out.push(Frame { after: inputs, channel: msg.channel(), bytes });
        }
    }
    Ok(Some(out))
}

/// A field's value.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Value {
    Int(u64),
    Real(f64),
}

impl Value {
    fn same(self, other: Value) -> bool {
        match (self, other) {
            (Value::Real(a), Value::Real(b)) => a.to_bits() == b.to_bits(),
            (a, b) => a == b,
        }
    }

    fn real(self) -> Option<f64> {
        match self {
            Value::Real(v) => Some(v),
            Value::Int(v) => Some(v as f64),
        }
    }
}

impl std::fmt::Display for Value {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Value::Int(v) => write!(f, "{v}"),
            Value::Real(v) => write!(f, "{v:?} (bits {:#018x})", v.to_bits()),
        }
    }
}

/// A message's fields by name, in order.
fn fields(msg: &Msg) -> Vec<(String, Value)> {
    let mut out = Vec::new();
    let mut put = |name: &str, v: Value| out.push((name.to_string(), v));
    match msg {
        Msg::Output(m) => {
            put("k", Value::Int(m.k));
            put("y", Value::Real(m.y));
        }
        Msg::Event(m) => {
            put("k", Value::Int(m.k));
            for (name, values) in [("xhat", &m.xhat), ("chi", &m.chi)] {
                for (i, v) in values.iter().enumerate() {
                    put(&format!("{name}[{i}]"), Value::Real(*v));
                }
            }
        }
        Msg::Control(m) => {
            put("k", Value::Int(m.k));
            put("u", Value::Real(m.u));
            put("w_next", Value::Real(m.w_next));
        }
        Msg::Tick(m) => {
            put("k", Value::Int(m.k));
            put("events", Value::Int(u64::from(m.events)));
        }
        Msg::Gap(_, m) => put("k", Value::Int(m.k)),
        Msg::Start(m) => {
            put("t0", Value::Int(m.t0));
            put("period", Value::Int(m.period));
        }
        Msg::ClockAsk(m) => {
            put("seq", Value::Int(u64::from(m.seq)));
            put("t1", Value::Int(m.t1));
        }
        Msg::ClockReply(m) => {
            put("seq", Value::Int(u64::from(m.seq)));
            for (name, t) in [("t1", m.t1), ("t2", m.t2), ("t3", m.t3)] {
                put(name, Value::Int(t));
            }
        }
    }
    out
}

/// The step a frame is of (`None` for the start handshake or a frame that does not decode).
fn step(frame: &Frame, n: usize) -> Option<u64> {
    match decode_msg(frame.channel, &frame.bytes, n).ok()? {
        Msg::Output(m) => Some(m.k),
        Msg::Event(m) => Some(m.k),
        Msg::Control(m) => Some(m.k),
        Msg::Tick(m) => Some(m.k),
        Msg::Gap(_, m) => Some(m.k),
        Msg::Start(_) | Msg::ClockAsk(_) | Msg::ClockReply(_) => None,
    }
}

/// The first frame where a replay and its recording part.
#[derive(Debug, Clone, PartialEq)]
pub struct Difference {
    /// Its number among the node's frames, from 1.
    pub number: usize,
    pub channel: Channel,
    pub k: Option<u64>,
    /// What differs: a field with both values, or where the frame is.
    pub what: String,
}

impl std::fmt::Display for Difference {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "frame {} differs: {}", self.number, self.channel)?;
        if let Some(k) = self.k {
            write!(f, " k = {k}")?;
        }
        write!(f, ": {}", self.what)
    }
}

impl Replay {
    /// The first frame that is not bit for bit the recorded one at the same point, if any.
    pub fn first_difference(&self) -> Option<Difference> {
        let n = self.n;
        let count = self.recorded.len().max(self.replayed.len());
        (0..count).find_map(|i| {
            let (r, p) = (self.recorded.get(i), self.replayed.get(i));
            let shown = r.or(p).expect("one of the two exists below the longer length");
            let what = match (r, p) {
                (Some(r), Some(p)) if r == p => return None,
                (None, Some(p)) => format!("the replay sent a frame more (after input {})", p.after),
                (Some(r), None) => format!("the replay did not send it (recorded after input {})", r.after),
                (Some(r), Some(p)) if r.channel != p.channel => {
                    format!("recorded on {}, replayed on {}", r.channel, p.channel)
                }
                (Some(r), Some(p)) if r.bytes != p.bytes => describe(r, p, n),
                (Some(r), Some(p)) => format!(
                    "sent after input {} in the recording, after input {} in the replay",
                    r.after, p.after
                ),
                (None, None) => unreachable!(),
            };
            Some(Difference { number: i + 1, channel: shown.channel, k: step(shown, n), what })
        })
    }

    /// How the replayed outputs differ from the recorded ones, step by step, per channel.
    pub fn divergence(&self) -> Vec<Divergence> {
        let n = self.n;
        let by_step = |frames: &[Frame], channel: Channel| -> BTreeMap<u64, Msg> {
            let of = frames.iter().filter(|f| f.channel == channel);
            let decoded = of.enumerate().filter_map(|(i, f)| {
                Some((step(f, n).unwrap_or(i as u64), decode_msg(channel, &f.bytes, n).ok()?))
            });
            decoded.collect()
        };
        let channels: Vec<Channel> = Channel::ALL
            .into_iter()
            .filter(|c| self.recorded.iter().chain(&self.replayed).any(|f| f.channel == *c))
            .collect();
        channels
            .into_iter()
            .map(|channel| {
                let (r, p) = (by_step(&self.recorded, channel), by_step(&self.replayed, channel));
                let mut d = Divergence {
                    channel,
                    recorded: r.len(),
                    replayed: p.len(),
                    differing: 0,
                    first: None,
                    largest: None,
                };
                let steps: std::collections::BTreeSet<u64> = r.keys().chain(p.keys()).copied().collect();
                for k in steps {
                    let same = match (r.get(&k), p.get(&k)) {
                        (Some(a), Some(b)) => {
                            let (fa, fb) = (fields(a), fields(b));
                            for ((name, x), (_, y)) in fa.iter().zip(&fb) {
                                if let (Some(x), Some(y)) = (x.real(), y.real()) {
                                    let gap = (x - y).abs();
                                    if gap > 0.0 && d.largest.as_ref().is_none_or(|(_, g, _)| gap > *g) {
                                        d.largest = Some((name.clone(), gap, k));
                                    }
                                }
                            }
                            fa.len() == fb.len() && fa.iter().zip(&fb).all(|((_, x), (_, y))| x.same(*y))
                        }
                        _ => false,
                    };
                    if !same {
                        d.differing += 1;
                        d.first.get_or_insert(k);
                    }
                }
                d
            })
            .collect()
    }
}

/// The first field in which two frames of the same channel differ, with both values.
fn describe(r: &Frame, p: &Frame, n: usize) -> String {
    match (decode_msg(r.channel, &r.bytes, n), decode_msg(p.channel, &p.bytes, n)) {
        (Ok(a), Ok(b)) => {
            let (fa, fb) = (fields(&a), fields(&b));
            for ((name, x), (_, y)) in fa.iter().zip(&fb) {
                if !x.same(*y) {
                    return format!("field {name}: recorded {x}, replayed {y}");
                }
            }
            format!("recorded {} fields, replayed {}", fa.len(), fb.len())
        }
        (Err(e), _) => format!(
            "the recorded frame does not decode ({e}); first differing byte {}",
            first_byte(&r.bytes, &p.bytes)
        ),
        (_, Err(e)) => format!("the replayed frame does not decode ({e})"),
    }
}

fn first_byte(a: &[u8], b: &[u8]) -> String {
    match a.iter().zip(b).position(|(x, y)| x != y) {
        Some(i) => format!("at {i}: recorded {:#04x}, replayed {:#04x}", a[i], b[i]),
        None => format!("none, lengths {} and {}", a.len(), b.len()),
    }
}

/// How one channel's replayed outputs differ from the recorded ones.
#[derive(Debug, Clone, PartialEq)]
pub struct Divergence {
    pub channel: Channel,
    pub recorded: usize,
    pub replayed: usize,
    /// Steps whose frames differ, or that one side has and the other not.
    pub differing: usize,
    /// The first such step (for the start handshake: its index).
    pub first: Option<u64>,
    /// The largest difference of a numeric field: its name, size and step.
    pub largest: Option<(String, f64, u64)>,
}

impl std::fmt::Display for Divergence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {} recorded, {} replayed", self.channel, self.recorded, self.replayed)?;
        match self.first {
            None => write!(f, ", all identical"),
            Some(k) => {
                write!(f, "; {} steps differ, the first at k = {k}", self.differing)?;
                match &self.largest {
                    Some((name, gap, at)) => {
                        write!(f, "; largest difference {gap:.3e} in {name} at k = {at}")
                    }
                    None => Ok(()),
                }
            }
        }
    }
}
