//! The MCAP file of a recording: the nodes' logs merged, and read back.
//!
//! * One MCAP channel per link of the run's topology, topic `/<channel>/<receiver>` (e.g.
//!   `/control/plant` and `/control/observer`: a control frame reaches two nodes at two
//!   instants), JSON messages with a JSON Schema per etcnet channel. One message per frame and
//!   receiver: `log_time` = its receive time, `publish_time` = its send time, `sequence` = its
//!   index on the topic. The decoded fields (`k`, `y`, `xhat`, ...) come first, then the frame
//!   itself (`frame`, base64: replay is bit for bit), `sent_ns`, `received_ns`, `handled_ns`
//!   (when the shell handed it to the machine), `latency_ns` and the entry numbers in the
//!   sender's and the receiver's logs (`sender_seq`, `receiver_seq`: the order the shells did
//!   things in). A frame sent and never received still appears, with `received_ns` null and
//!   `log_time` = its send time; a frame received that matches no send, with `sent_ns` null.
//! * One channel per node, `/shell/<node>`: the shell's other calls into the machine (`start`,
//!   `timeout`) with their times and entry numbers.
//! * In real time, one channel per asking node, `/clock/<node>` (observer, controller): each
//!   round of its clock checks against the plant's clock (the offset and the round trip, four
//!   timestamps as NTP takes them), `log_time` = when the answer came.
//! * A metadata record `etcnet`: the resolved scenario (TOML), the pace, the run id, the time
//!   base, which nodes' logs were merged, and the command line.
//!
//! A frame of a sender's log and one of a receiver's are the same frame when their bytes are:
//! every frame of a channel carries its step, so no two frames of a channel are equal.

use std::collections::{BTreeMap, HashMap};
use std::io::{Cursor, Seek, Write};

use base64::Engine;
use base64::engine::general_purpose::STANDARD as BASE64;
use proto::clock_sync::Sample;
use proto::codec::decode_msg;
use proto::{Channel, ChannelKind, Clock, Msg, NodeId, Scenario};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value, json};

use super::log::{Item, NodeLog, Run, TimeBase};

/// `format` in the metadata: bumped whenever the layout changes.
pub const FORMAT: &str = "etcnet-recording/1";
/// The metadata record's name.
pub const METADATA: &str = "etcnet";

/// A whole recording: the run and each node's log.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub run: Run,
    /// The command that made it.
    pub command_line: String,
    /// The logs merged, in [`NodeId::ALL`] order (a node whose log was missing is absent).
    pub nodes: Vec<NodeLog>,
}

impl Recording {
    pub fn node(&self, node: NodeId) -> Option<&NodeLog> {
        self.nodes.iter().find(|l| l.node == node)
    }
}

/// One frame as one receiver got it: an MCAP message of a link's topic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Delivery {
    /// The decoded message's fields, or `rejected` with why the frame does not decode.
    #[serde(flatten)]
    pub fields: Map<String, Value>,
    /// The frame, base64.
    pub frame: String,
    pub sent_ns: Option<u64>,
    pub received_ns: Option<u64>,
    pub handled_ns: Option<u64>,
    pub latency_ns: Option<i64>,
    pub sender_seq: Option<u64>,
    pub receiver_seq: Option<u64>,
}

/// A shell call into a machine: an MCAP message of a `/shell/<node>` topic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Call {
    /// `start` or `timeout`.
    pub call: String,
    pub at_ns: u64,
    pub seq: u64,
}

/// A round of a node's clock checks: an MCAP message of a `/clock/<node>` topic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClockRound {
    /// When the answer came, by the node's clock.
    pub at_ns: u64,
    /// The node's clock less the plant's.
    pub offset_ns: i64,
    pub rtt_ns: u64,
    /// A round of the start check (the node runs only if the best of them is within budget).
    pub start: bool,
    pub seq: u64,
}

/// What an MCAP channel of a recording carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TopicKind {
    Link {
        channel: Channel,
        from: NodeId,
        to: NodeId,
    },
    Shell {
        node: NodeId,
    },
    /// The clock checks of an asking node (real time only).
    Clock {
        node: NodeId,
    },
}

impl TopicKind {
    pub fn topic(self) -> String {
        match self {
            TopicKind::Link { channel, to, .. } => format!("/{channel}/{}", to.name()),
            TopicKind::Shell { node } => format!("/shell/{}", node.name()),
            TopicKind::Clock { node } => format!("/clock/{}", node.name()),
        }
    }

    fn metadata(self) -> BTreeMap<String, String> {
        let pairs = match self {
            TopicKind::Link { channel, from, to } => {
                vec![("channel", channel.service()), ("from", from.name()), ("to", to.name())]
            }
            TopicKind::Shell { node } => vec![("node", node.name())],
            TopicKind::Clock { node } => vec![("clock_of", node.name())],
        };
        pairs.into_iter().map(|(k, v)| (k.to_string(), v.to_string())).collect()
    }

    fn of(metadata: &BTreeMap<String, String>) -> Option<TopicKind> {
        let node = |key: &str| metadata.get(key)?.parse::<NodeId>().ok();
        if let Some(n) = node("node") {
            return Some(TopicKind::Shell { node: n });
        }
        if let Some(n) = node("clock_of") {
            return Some(TopicKind::Clock { node: n });
        }
        let channel =
            Channel::ALL.into_iter().find(|c| metadata.get("channel").is_some_and(|m| m == c.service()))?;
        Some(TopicKind::Link { channel, from: node("from")?, to: node("to")? })
    }

    /// The topics of a run under `clock`.
    pub fn all(clock: Clock) -> Vec<TopicKind> {
        // The clock checks are the shells' own, below the tap: never recorded.
        let recorded = |c: &Channel| c.used_in(clock) && c.kind() != ChannelKind::Clock;
        let links = Channel::ALL.into_iter().filter(recorded).flat_map(|channel| {
            channel.subscribers().iter().map(move |&to| TopicKind::Link {
                channel,
                from: channel.publisher(),
                to,
            })
        });
        let asking = [NodeId::Observer, NodeId::Controller].into_iter().filter(|_| clock == Clock::Realtime);
        let shells = NodeId::ALL.map(|node| TopicKind::Shell { node });
        links.chain(shells).chain(asking.map(|node| TopicKind::Clock { node })).collect()
    }
}

/// The JSON Schema of a topic's messages (a live run's topics have the same: `live`).
pub fn schema(kind: TopicKind) -> Value {
    let int = json!({"type": "integer"});
    let real = json!({"type": ["number", "null"], "description": "null if not finite"});
    let reals = json!({"type": "array", "items": real});
    let opt = |what: &str| json!({"type": ["integer", "null"], "description": what});
    match kind {
        TopicKind::Shell { node } => json!({
            "title": format!("etcnet shell calls into the {}", node.name()),
            "type": "object",
            "properties": {
                "call": {"type": "string", "enum": ["start", "timeout"]},
                "at_ns": int,
                "seq": {"type": "integer", "description": "entry number in the node's log"},
            },
            "required": ["call", "at_ns", "seq"],
        }),
        TopicKind::Clock { node } => json!({
            "title": format!("etcnet clock checks of the {} against the plant", node.name()),
            "type": "object",
            "properties": {
                "at_ns": {"type": "integer", "description": "when the answer came, by the node's clock"},
                "offset_ns": {"type": "integer", "description": "the node's clock less the plant's"},
                "rtt_ns": {"type": "integer", "description": "the round trip"},
                "start": {"type": "boolean", "description": "a round of the start check"},
                "seq": {"type": "integer", "description": "entry number in the node's log"},
            },
            "required": ["at_ns", "offset_ns", "rtt_ns", "start", "seq"],
        }),
        TopicKind::Link { channel, from, to } => {
            let mut props = match channel {
                Channel::Output => json!({"k": int, "y": real}),
                Channel::Event => json!({"k": int, "xhat": reals, "chi": reals, "model": {
                    "type": "object",
                    "description": "the observer's model, sent only with a delay bound (link.bound > 0)",
                    "properties": {"theta": reals, "lag": int, "age": int, "z1": real},
                }}),
                Channel::Control => json!({"k": int, "u": real, "w_next": real, "ack": {
                    "type": ["integer", "null"],
                    "description": "the step of the newest event the controller holds after step k; null before the first",
                }}),
                Channel::SimClock => json!({"k": int, "event": {"type": "boolean"}}),
                Channel::Start => json!({"t0": int, "period": int}),
                Channel::ClockObserver | Channel::ClockController => {
                    json!({"from": {"type": "string"}, "seq": int, "t1": int, "last": {
                        "type": ["object", "null"],
                        "description": "the node's round before this one, as it measured it",
                        "properties": {"offset_ns": int, "rtt_ns": int},
                    }})
                }
                Channel::ClockReply => {
                    json!({"to": {"type": "string"}, "seq": int, "t1": int, "t2": int, "t3": int})
                }
            };
            let common = json!({
                "rejected": {"type": "string", "description": "why the frame does not decode (then no decoded fields)"},
                "frame": {"type": "string", "contentEncoding": "base64", "description": "the codec frame"},
                "sent_ns": opt("send time; null if no send matches"),
                "received_ns": opt("receive time; null if never received"),
                "handled_ns": opt("when the shell handed it to the machine; null if rejected or never received"),
                "latency_ns": opt("received_ns - sent_ns"),
                "sender_seq": opt("entry number in the sender's log"),
                "receiver_seq": opt("entry number in the receiver's log"),
            });
            if let (Some(p), Some(c)) = (props.as_object_mut(), common.as_object()) {
                p.extend(c.clone());
            }
            json!({
                "title": format!("etcnet {channel} frame, {} -> {}", from.name(), to.name()),
                "type": "object",
                "properties": props,
                "required": ["frame"],
            })
        }
    }
}

/// The decoded fields of a frame of `channel`, or why it does not decode.
pub fn fields(channel: Channel, frame: &[u8], n: usize) -> Map<String, Value> {
    match decode_msg(channel, frame, n) {
        Ok(msg) => msg_fields(&msg),
        Err(e) => Map::from_iter([("rejected".to_string(), Value::String(e.to_string()))]),
    }
}

/// A message's fields as JSON (a float that is not finite is null).
pub fn msg_fields(msg: &Msg) -> Map<String, Value> {
    let value = match msg {
        Msg::Output(m) => serde_json::to_value(m),
        Msg::Event(m) => serde_json::to_value(m),
        Msg::Control(m) => serde_json::to_value(m),
        Msg::Tick(m) => serde_json::to_value(m),
        Msg::Gap(_, m) => serde_json::to_value(m),
        Msg::Start(m) => serde_json::to_value(m),
        Msg::ClockAsk(m) => serde_json::to_value(m),
        Msg::ClockReply(m) => serde_json::to_value(m),
    };
    match value {
        Ok(Value::Object(m)) => m,
        _ => Map::new(),
    }
}

/// A sender's frame of a channel: entry number, time, bytes.
struct Sent<'a> {
    seq: u64,
    at: u64,
    frame: &'a [u8],
}

/// A receiver's frame of a channel, with when it was handed over (if it was).
struct Received<'a> {
    seq: u64,
    at: u64,
    handled: Option<u64>,
    frame: &'a [u8],
}

fn sends(log: &NodeLog, channel: Channel) -> Vec<Sent<'_>> {
    let sent = log.items.iter().enumerate().filter_map(|(i, item)| match item {
        Item::Sent { at, channel: c, frame } if *c == channel => Some(Sent { seq: i as u64, at: *at, frame }),
        _ => None,
    });
    sent.collect()
}

fn receives(log: &NodeLog, channel: Channel) -> Vec<Received<'_>> {
    let items = &log.items;
    let got = items.iter().enumerate().filter_map(|(i, item)| match item {
        Item::Received { at, channel: c, frame } if *c == channel => {
            let handled = match items.get(i + 1) {
                Some(Item::Handled { at }) => Some(*at),
                _ => None,
            };
            Some(Received { seq: i as u64, at: *at, handled, frame })
        }
        _ => None,
    });
    got.collect()
}

/// Checks that every `Handled` follows the `Received` of the frame it hands over.
fn check(log: &NodeLog) -> Result<(), String> {
    for (i, item) in log.items.iter().enumerate() {
        if matches!(item, Item::Handled { .. })
            && !matches!(i.checked_sub(1).map(|j| &log.items[j]), Some(Item::Received { .. }))
        {
            return Err(format!(
                "the {}'s log, entry {i}: a frame handed over that was not just received",
                log.node.name()
            ));
        }
    }
    Ok(())
}

/// One MCAP message before it is written.
struct Out {
    channel: u16,
    log_time: u64,
    publish_time: u64,
    data: Vec<u8>,
}

/// The deliveries of one link: the sender's frames matched with the receiver's, in order.
fn deliveries(
    sent: &[Sent<'_>],
    received: &[Received<'_>],
    channel: Channel,
    n: usize,
    topic: u16,
) -> Vec<Out> {
    let delivery = |s: Option<&Sent<'_>>, r: Option<&Received<'_>>| {
        let frame = s.map(|s| s.frame).or(r.map(|r| r.frame)).unwrap_or_default();
        let (sent_ns, received_ns) = (s.map(|s| s.at), r.map(|r| r.at));
        let d = Delivery {
            fields: fields(channel, frame, n),
            frame: BASE64.encode(frame),
            sent_ns,
            received_ns,
            handled_ns: r.and_then(|r| r.handled),
            latency_ns: sent_ns.zip(received_ns).map(|(s, r)| r as i64 - s as i64),
            sender_seq: s.map(|s| s.seq),
            receiver_seq: r.map(|r| r.seq),
        };
        let log_time = received_ns.or(sent_ns).unwrap_or(0);
        let data = serde_json::to_vec(&d).expect("a delivery always serialises");
        Out { channel: topic, log_time, publish_time: sent_ns.unwrap_or(log_time), data }
    };
    let mut index: HashMap<&[u8], usize> = HashMap::with_capacity(sent.len());
    for (i, s) in sent.iter().enumerate() {
        index.entry(s.frame).or_insert(i);
    }
    let mut out = Vec::with_capacity(sent.len().max(received.len()));
    let mut next = 0;
    for r in received {
        match index.get(r.frame).copied().filter(|&i| i >= next) {
            Some(i) => {
                for s in &sent[next..i] {
                    out.push(delivery(Some(s), None));
                }
                out.push(delivery(Some(&sent[i]), Some(r)));
                next = i + 1;
            }
            None => out.push(delivery(None, Some(r))),
        }
    }
    for s in &sent[next..] {
        out.push(delivery(Some(s), None));
    }
    out
}

fn mcap_err(e: ::mcap::McapError) -> String {
    format!("MCAP: {e}")
}

/// Writes `rec` as an MCAP file into `out`.
pub fn write(rec: &Recording, out: impl Write + Seek) -> Result<(), String> {
    let scenario =
        Scenario::from_toml("the recorded scenario", &rec.run.scenario, &[]).map_err(|e| e.to_string())?;
    for log in &rec.nodes {
        check(log)?;
    }
    let options = ::mcap::WriteOptions::new().compression(Some(::mcap::Compression::Zstd)).profile("");
    let mut w = options.create(out).map_err(mcap_err)?;
    let mut messages = Vec::new();
    let empty = NodeLog { node: NodeId::Plant, items: Vec::new() };
    let log = |node: NodeId| rec.node(node).unwrap_or(&empty);
    for kind in TopicKind::all(rec.run.clock) {
        let schema = serde_json::to_vec(&schema(kind)).expect("a schema always serialises");
        let name = match kind {
            TopicKind::Link { channel, .. } => format!("etcnet.{channel}"),
            TopicKind::Shell { .. } => "etcnet.shell_call".to_string(),
            TopicKind::Clock { .. } => "etcnet.clock_round".to_string(),
        };
        let schema = w.add_schema(&name, "jsonschema", &schema).map_err(mcap_err)?;
        let topic = w.add_channel(schema, &kind.topic(), "json", &kind.metadata()).map_err(mcap_err)?;
        match kind {
            TopicKind::Link { channel, from, to } => {
                let (s, r) = (sends(log(from), channel), receives(log(to), channel));
                messages.extend(deliveries(&s, &r, channel, scenario.n, topic));
            }
            TopicKind::Shell { node } => {
                for (i, item) in log(node).items.iter().enumerate() {
                    let (call, at) = match item {
                        Item::Start { at } => ("start", *at),
                        Item::Timeout { at } => ("timeout", *at),
                        _ => continue,
                    };
                    let data = serde_json::to_vec(&Call { call: call.into(), at_ns: at, seq: i as u64 })
                        .expect("a call always serialises");
                    messages.push(Out { channel: topic, log_time: at, publish_time: at, data });
                }
            }
            TopicKind::Clock { node } => {
                for (i, item) in log(node).items.iter().enumerate() {
                    let Item::Clock { at, sample, start } = *item else { continue };
                    let round = ClockRound {
                        at_ns: at,
                        offset_ns: sample.offset_ns,
                        rtt_ns: sample.rtt_ns,
                        start,
                        seq: i as u64,
                    };
                    let data = serde_json::to_vec(&round).expect("a clock round always serialises");
                    messages.push(Out { channel: topic, log_time: at, publish_time: at, data });
                }
            }
        }
    }
    messages.sort_by_key(|m| m.log_time);
    let mut sequence: BTreeMap<u16, u32> = BTreeMap::new();
    for m in &messages {
        let seq = sequence.entry(m.channel).or_default();
        let header = ::mcap::records::MessageHeader {
            channel_id: m.channel,
            sequence: *seq,
            log_time: m.log_time,
            publish_time: m.publish_time,
        };
        *seq += 1;
        w.write_to_known_channel(&header, &m.data).map_err(mcap_err)?;
    }
    w.write_metadata(&::mcap::records::Metadata { name: METADATA.into(), metadata: metadata(rec) })
        .map_err(mcap_err)?;
    w.finish().map_err(mcap_err)?;
    Ok(())
}

/// `rec` as the bytes of an MCAP file.
pub fn to_bytes(rec: &Recording) -> Result<Vec<u8>, String> {
    let mut out = Cursor::new(Vec::new());
    write(rec, &mut out)?;
    Ok(out.into_inner())
}

fn metadata(rec: &Recording) -> BTreeMap<String, String> {
    let r = &rec.run;
    let (time, round) = match r.time {
        TimeBase::RealTime => ("real_time", None),
        TimeBase::Simulated { round_ns } => ("simulated", Some(round_ns)),
    };
    let nodes: Vec<&str> = rec.nodes.iter().map(|l| l.node.name()).collect();
    let mut m = BTreeMap::from([
        ("format", FORMAT.to_string()),
        ("run_id", r.run_id.clone()),
        ("scenario", r.scenario.clone()),
        ("clock", clock_name(r.clock).to_string()),
        ("period_ns", r.period.to_string()),
        ("offset_ns", r.offset.to_string()),
        ("peer_timeout_ns", r.peer_timeout.to_string()),
        ("time", time.to_string()),
        ("nodes", nodes.join(",")),
        ("command_line", rec.command_line.clone()),
    ]);
    if let Some(round) = round {
        m.insert("round_ns", round.to_string());
    }
    m.into_iter().map(|(k, v)| (k.to_string(), v)).collect()
}

pub fn clock_name(clock: Clock) -> &'static str {
    match clock {
        Clock::Lockstep => "lockstep",
        Clock::Realtime => "realtime",
    }
}

/// An MCAP channel of a file, as read.
#[derive(Debug, Clone)]
pub struct Topic {
    pub name: String,
    pub kind: TopicKind,
}

/// An MCAP message of a file, as read.
#[derive(Debug, Clone)]
pub struct Message {
    /// Index into [`Contents::topics`].
    pub topic: usize,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: Vec<u8>,
}

/// Everything of a recording's MCAP file, checked: its metadata, topics and messages.
#[derive(Debug, Clone)]
pub struct Contents {
    pub metadata: BTreeMap<String, String>,
    pub run: Run,
    pub topics: Vec<Topic>,
    pub messages: Vec<Message>,
}

/// Reads an MCAP file written by [`write`]. Anything wrong (not MCAP, truncated, a chunk's
/// CRC, not a recording of this format, a message that does not parse) is an error naming it.
pub fn read(bytes: &[u8]) -> Result<Contents, String> {
    use ::mcap::records::Record;
    use ::mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    // The sans-I/O reader with a record length limit, which `read::ChunkFlattener` has not: a
    // corrupt length must be an error, not an allocation that aborts.
    let options = LinearReaderOptions::default()
        .with_record_length_limit(RECORD_LIMIT)
        .with_prevalidate_chunk_crcs(true)
        .with_validate_data_section_crc(true)
        .with_validate_summary_section_crc(true);
    check_sizes(bytes)?;
    let mut reader = LinearReader::new_with_options(options);
    let mut rest = bytes;
    let mut channels: BTreeMap<u16, usize> = BTreeMap::new();
    let mut topics = Vec::new();
    let mut metadata = None;
    let mut messages = Vec::new();
    while let Some(event) = reader.next_event() {
        let (opcode, data) = match event.map_err(|e| describe(&e))? {
            LinearReadEvent::ReadRequest(need) => {
                let len = need.min(rest.len());
                reader.insert(len).copy_from_slice(&rest[..len]);
                reader.notify_read(len);
                rest = &rest[len..];
                continue;
            }
            LinearReadEvent::Record { opcode, data } => (opcode, data),
        };
        match ::mcap::read::parse_record(opcode, data).map_err(|e| describe(&e))? {
            Record::Channel(c) => {
                let kind = TopicKind::of(&c.metadata)
                    .ok_or_else(|| format!("topic {}: not a topic of an etcnet recording", c.topic))?;
                if kind.topic() != c.topic {
                    return Err(format!("topic {}: its metadata says {}", c.topic, kind.topic()));
                }
                let at = topics.iter().position(|t: &Topic| t.name == c.topic).unwrap_or_else(|| {
                    topics.push(Topic { name: c.topic.clone(), kind });
                    topics.len() - 1
                });
                channels.insert(c.id, at);
            }
            Record::Message { header, data } => {
                let topic = *channels
                    .get(&header.channel_id)
                    .ok_or_else(|| format!("a message of unknown channel {}", header.channel_id))?;
                messages.push(Message {
                    topic,
                    log_time: header.log_time,
                    publish_time: header.publish_time,
                    data: data.into_owned(),
                });
            }
            Record::Metadata(m) if m.name == METADATA => metadata = Some(m.metadata),
            _ => {}
        }
    }
    let metadata = metadata.ok_or("no etcnet metadata record: not an etcnet recording")?;
    let run = run_of(&metadata)?;
    Ok(Contents { metadata, run, topics, messages })
}

/// The longest record accepted when reading, decompressed chunks included (ours are well below).
const RECORD_LIMIT: usize = 64 << 20;

/// The largest recording file read (2 GiB): it is read whole.
pub const MAX_FILE: u64 = 2 << 30;

/// The most a chunk may decompress to (16 MiB): the writer closes a chunk once it passes 1 MiB
/// (`mcap`'s default chunk size), and no message of a recording is near 15 MiB.
pub const MAX_CHUNK: u64 = 16 << 20;

/// The most a recording's chunks may decompress to against its size: 1000 times (a recording's
/// JSON compresses about tenfold), so that a small file claiming a long run is refused too.
const MAX_RATIO: u64 = 1000;

/// What the messages of one step of a run of order `n` decompress to, at most: each step carries
/// fewer than 16 messages (one per link and shell call), each under 1 KiB and 96 bytes a state.
fn step_bytes(n: u64) -> u64 {
    16 * (1024 + 96 * n)
}

/// Checks, before anything is decompressed, what the file's chunks say they decompress to:
/// each at most [`MAX_CHUNK`], all together at most what a recording of the steps of the
/// scenario in its metadata can hold (a file without that metadata: one chunk's worth) and at
/// most [`MAX_RATIO`] times the file's size (but never less than one chunk's worth). A small
/// file that claims gigabytes is refused at once, instead of costing minutes to decompress.
/// Only the top-level records are walked, by their lengths; anything malformed is left to the
/// reader, which says what it is.
fn check_sizes(bytes: &[u8]) -> Result<(), String> {
    use ::mcap::records::{Record, op};
    let mut at = ::mcap::MAGIC.len();
    let mut chunks: Vec<u64> = Vec::new();
    let mut scenario = None;
    while let Some(head) = bytes.get(at..at + 9) {
        let opcode = head[0];
        let len = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
        let Some(body) = usize::try_from(len).ok().and_then(|l| bytes.get(at + 9..(at + 9).checked_add(l)?))
        else {
            break;
        };
        at += 9 + body.len();
        match opcode {
            op::CHUNK => match ::mcap::read::parse_record(opcode, body) {
                Ok(Record::Chunk { header, .. }) => chunks.push(header.uncompressed_size),
                _ => break,
            },
            op::METADATA => {
                if let Ok(Record::Metadata(m)) = ::mcap::read::parse_record(opcode, body)
                    && m.name == METADATA
                {
                    scenario = m.metadata.get("scenario").cloned();
                }
            }
            op::FOOTER => break,
            _ => {}
        }
    }
    let steps = scenario.and_then(|text| Scenario::from_toml("the recorded scenario", &text, &[]).ok());
    let by_size = (bytes.len() as u64).saturating_mul(MAX_RATIO);
    let by_steps = steps.map_or(0, |s| s.steps.saturating_mul(step_bytes(s.n as u64)));
    let total_limit = by_steps.min(by_size).max(MAX_CHUNK);
    if let Some(big) = chunks.iter().find(|&&c| c > MAX_CHUNK) {
        return Err(format!(
            "a chunk that decompresses to {big} bytes, over the limit of {MAX_CHUNK} bytes a chunk of a \
             recording may hold"
        ));
    }
    let total = chunks.iter().fold(0u64, |t, &c| t.saturating_add(c));
    if total > total_limit {
        return Err(format!(
            "chunks that decompress to {total} bytes in all, over the limit of {total_limit} bytes a \
             recording of its scenario's steps and of its size can hold"
        ));
    }
    Ok(())
}

/// Says what is wrong with a file the MCAP reader refused.
fn describe(e: &::mcap::McapError) -> String {
    use ::mcap::McapError as E;
    match e {
        E::BadMagic => "not an MCAP file (bad magic)".into(),
        E::UnexpectedEof | E::BadFooter => format!("truncated MCAP file ({e})"),
        E::Parse(p) if p.is_eof() => format!("truncated MCAP file ({e})"),
        _ => format!("corrupt MCAP file: {e}"),
    }
}

fn run_of(m: &BTreeMap<String, String>) -> Result<Run, String> {
    let get = |k: &str| m.get(k).ok_or_else(|| format!("the etcnet metadata has no {k}"));
    let num = |k: &str| get(k)?.parse::<u64>().map_err(|e| format!("the etcnet metadata's {k}: {e}"));
    if get("format")? != FORMAT {
        return Err(format!("a recording of format {}, this build reads {FORMAT}", get("format")?));
    }
    let clock = get("clock")?.parse::<Clock>()?;
    let time = match get("time")?.as_str() {
        "real_time" => TimeBase::RealTime,
        "simulated" => TimeBase::Simulated { round_ns: num("round_ns")? },
        other => return Err(format!("the etcnet metadata's time: unknown time base {other:?}")),
    };
    Ok(Run {
        run_id: get("run_id")?.clone(),
        scenario: get("scenario")?.clone(),
        clock,
        period: num("period_ns")?,
        offset: num("offset_ns")?,
        peer_timeout: num("peer_timeout_ns")?,
        time,
    })
}

impl Contents {
    /// The nodes whose logs the file holds.
    pub fn nodes(&self) -> Result<Vec<NodeId>, String> {
        let listed = self.metadata.get("nodes").map(String::as_str).unwrap_or_default();
        listed.split(',').filter(|s| !s.is_empty()).map(|s| s.parse::<NodeId>()).collect()
    }

    /// The recording back: each node's log rebuilt from the topics.
    pub fn recording(&self) -> Result<Recording, String> {
        let nodes = self.nodes()?;
        let mut entries: BTreeMap<NodeId, BTreeMap<u64, Item>> =
            nodes.iter().map(|&n| (n, BTreeMap::new())).collect();
        let mut put = |node: NodeId, seq: u64, item: Item, topic: &str| -> Result<(), String> {
            let Some(log) = entries.get_mut(&node) else { return Ok(()) };
            match log.insert(seq, item.clone()) {
                Some(old) if old != item => {
                    Err(format!("{topic}: the {}'s entry {seq} appears twice, differently", node.name()))
                }
                _ => Ok(()),
            }
        };
        for m in &self.messages {
            let topic = &self.topics[m.topic];
            let bad = |e: &dyn std::fmt::Display| format!("{}: a message does not parse: {e}", topic.name);
            match topic.kind {
                TopicKind::Shell { node } => {
                    let c: Call = serde_json::from_slice(&m.data).map_err(|e| bad(&e))?;
                    let item = match c.call.as_str() {
                        "start" => Item::Start { at: c.at_ns },
                        "timeout" => Item::Timeout { at: c.at_ns },
                        other => return Err(bad(&format!("unknown call {other:?}"))),
                    };
                    put(node, c.seq, item, &topic.name)?;
                }
                TopicKind::Clock { node } => {
                    let c: ClockRound = serde_json::from_slice(&m.data).map_err(|e| bad(&e))?;
                    let sample = Sample { offset_ns: c.offset_ns, rtt_ns: c.rtt_ns };
                    put(node, c.seq, Item::Clock { at: c.at_ns, sample, start: c.start }, &topic.name)?;
                }
                TopicKind::Link { channel, from, to } => {
                    let d: Delivery = serde_json::from_slice(&m.data).map_err(|e| bad(&e))?;
                    let frame = BASE64.decode(&d.frame).map_err(|e| bad(&e))?;
                    let missing = |what: &str| bad(&format!("{what} is null"));
                    if let Some(seq) = d.sender_seq {
                        let at = d.sent_ns.ok_or_else(|| missing("sent_ns"))?;
                        put(from, seq, Item::Sent { at, channel, frame: frame.clone() }, &topic.name)?;
                    }
                    if let Some(seq) = d.receiver_seq {
                        let at = d.received_ns.ok_or_else(|| missing("received_ns"))?;
                        put(to, seq, Item::Received { at, channel, frame }, &topic.name)?;
                        if let Some(at) = d.handled_ns {
                            put(to, seq + 1, Item::Handled { at }, &topic.name)?;
                        }
                    }
                }
            }
        }
        let mut logs = Vec::new();
        for (node, items) in entries {
            if let Some(gap) = items.keys().zip(0..).find(|(seq, i)| *seq != i).map(|(_, i)| i) {
                return Err(format!("the recording lacks the {}'s entry {gap}", node.name()));
            }
            logs.push(NodeLog { node, items: items.into_values().collect() });
        }
        let command_line = self.metadata.get("command_line").cloned().unwrap_or_default();
        Ok(Recording { run: self.run.clone(), command_line, nodes: logs })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(opcode: u8, body: &[u8]) -> Vec<u8> {
        let mut r = vec![opcode];
        r.extend((body.len() as u64).to_le_bytes());
        r.extend(body);
        r
    }

    fn string(s: &str) -> Vec<u8> {
        let mut b = (s.len() as u32).to_le_bytes().to_vec();
        b.extend(s.as_bytes());
        b
    }

    /// A chunk header claiming `size` decompressed bytes, with no data.
    fn chunk(size: u64) -> Vec<u8> {
        let mut c = [0u64.to_le_bytes(), 0u64.to_le_bytes(), size.to_le_bytes()].concat();
        c.extend(0u32.to_le_bytes());
        c.extend(string("zstd"));
        c.extend(0u64.to_le_bytes());
        record(0x06, &c)
    }

    fn metadata(scenario: &str) -> Vec<u8> {
        let pairs = [string("scenario"), string(scenario)].concat();
        let body = [string(METADATA), (pairs.len() as u32).to_le_bytes().to_vec(), pairs].concat();
        record(0x0C, &body)
    }

    #[test]
    fn chunks_are_checked_against_their_limits_before_decompressing() {
        let file = |records: &[Vec<u8>]| [::mcap::MAGIC.to_vec(), records.concat()].concat();
        let three = [chunk(10 << 20), chunk(10 << 20), chunk(10 << 20)];
        // No metadata: one chunk's worth in all.
        let e = check_sizes(&file(&three)).unwrap_err();
        assert!(e.contains("31457280 bytes in all") && e.contains("16777216"), "{e}");
        // The recorded scenario's 3000 steps of order 2 hold 58 MB.
        let scenario = Scenario::load("paper", &[]).unwrap().to_toml();
        let mut with = three.to_vec();
        with.push(metadata(&scenario));
        // The file is too small for 30 MiB (1000 times its size), until it is 40 kB.
        assert!(check_sizes(&file(&with)).unwrap_err().contains("in all"));
        with.insert(0, record(0x80, &vec![0; 40_000]));
        check_sizes(&file(&with)).unwrap();
        let short = Scenario::load("paper", &["steps=10".parse().unwrap()]).unwrap().to_toml();
        *with.last_mut().unwrap() = metadata(&short);
        assert!(check_sizes(&file(&with)).unwrap_err().contains("its scenario's steps"));
        let e = check_sizes(&file(&[chunk(3 << 29)])).unwrap_err();
        assert!(e.contains("1610612736") && e.contains("a chunk of a recording"), "{e}");
    }
}
