//! One codec for every channel: a fixed header, then the message in bincode 2.
//!
//! Frame: `magic (2 bytes "EC") | version (u8) | kind (u8) | payload length (u32 LE) | payload`.
//! Decoding checks all four, that the payload is consumed exactly, and the vector lengths
//! against the system order `n`.
//!
//! The messages of every step ([`Output`], [`Event`], [`Control`], [`Tick`], [`Gap`]) are written
//! and read by hand in bincode's layout ([`config`]: fixed-int little-endian; a struct is its
//! fields in order, an `Option` a tag byte 0 or 1 then the value, a vector its length as a `u64`
//! then its values): the same bytes as bincode's, at a fraction of the cost (the tests check
//! both ways against bincode). The others go through bincode.

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::medium::{Go, Grant, Request, Slot};
use crate::message::{
    Bye, Channel, ClockAsk, ClockReply, Control, Event, Gap, Model, Msg, Output, Start, Tick,
};

/// The frame header's magic bytes.
pub const MAGIC: [u8; 2] = *b"EC";
/// The wire version; bumped whenever a message type changes or one is added (3: `Control::ack`,
/// `Tick::events`, [`Gap`]; 4: [`Bye`]; 5: [`ClockAsk::last`]).
pub const VERSION: u8 = 5;
/// Header length in bytes.
pub const HEADER: usize = 8;
/// The largest frame any channel carries (an [`Event`] of order up to 200 fits).
pub const MAX_FRAME: usize = 4096;

fn config() -> impl bincode::config::Config {
    bincode::config::standard().with_little_endian().with_fixed_int_encoding().with_limit::<MAX_FRAME>()
}

/// A message type with its kind byte, its payload's parser and its checks against `n`.
pub trait Message: Serialize + Sized {
    /// The frame's kind byte.
    const KIND: u8;
    /// For error messages.
    const NAME: &'static str;
    /// Checks what depends on the system order.
    fn check(&self, _n: usize) -> Result<(), String> {
        Ok(())
    }
    /// The message a payload holds and the bytes it took (bincode 2, [`config`]).
    fn parse_payload(payload: &[u8]) -> Result<(Self, usize), String>;
    /// Appends the payload (bincode 2, [`config`]).
    fn write_payload(&self, out: &mut Vec<u8>) {
        bincode::serde::encode_into_std_write(self, out, config()).expect("etcnet messages always encode");
    }
}

/// A payload in bincode 2: the message and the bytes it took.
fn bincode_payload<M: DeserializeOwned>(payload: &[u8]) -> Result<(M, usize), String> {
    bincode::serde::decode_from_slice(payload, config()).map_err(|e| e.to_string())
}

/// `impl Message` for types without checks: `Type = kind byte, name;`.
macro_rules! messages {
    ($($t:ty = $kind:literal, $name:literal;)+) => {
        $(impl Message for $t {
            const KIND: u8 = $kind;
            const NAME: &'static str = $name;
            fn parse_payload(payload: &[u8]) -> Result<(Self, usize), String> {
                bincode_payload(payload)
            }
        })+
    };
}

messages! {
    // The medium's messages (`etcnet run --loops`), on its own channels, never on a loop's link.
    Request = 7, "medium_request";
    Grant = 8, "medium_grant";
    Go = 9, "medium_go";
    Slot = 10, "medium_slot";
    // The clock checks of a real-time run, between the nodes' shells.
    ClockReply = 12, "clock_reply";
    // A node's last frame, between the shells, on any channel the node publishes.
    Bye = 13, "bye";
}

/// Whether `frame` is a [`Bye`] of this wire version (its header says so; the rest is
/// [`decode`]'s to check).
pub fn is_bye(frame: &[u8]) -> bool {
    frame.len() >= HEADER && frame[..2] == MAGIC && frame[2] == VERSION && frame[3] == Bye::KIND
}

impl Message for ClockAsk {
    const KIND: u8 = 11;
    const NAME: &'static str = "clock_ask";
    fn check(&self, _n: usize) -> Result<(), String> {
        if self.from == crate::NodeId::Plant {
            return Err("the plant asks no one for the time".into());
        }
        Ok(())
    }
    fn parse_payload(payload: &[u8]) -> Result<(Self, usize), String> {
        bincode_payload(payload)
    }
}

impl Message for Output {
    const KIND: u8 = 1;
    const NAME: &'static str = "output";
    #[inline(always)]
    fn parse_payload(payload: &[u8]) -> Result<(Self, usize), String> {
        let mut r = Words(payload);
        let m = Output { k: r.word()?, y: r.float()? };
        Ok((m, r.read(payload)))
    }
    #[inline(always)]
    fn write_payload(&self, out: &mut Vec<u8>) {
        let mut bytes = [0; 16];
        words(&mut bytes, [self.k, self.y.to_bits()]);
        out.extend_from_slice(&bytes);
    }
}

impl Message for Control {
    const KIND: u8 = 3;
    const NAME: &'static str = "control";
    #[inline(always)]
    fn parse_payload(payload: &[u8]) -> Result<(Self, usize), String> {
        let mut r = Words(payload);
        let (k, u, w_next) = (r.word()?, r.float()?, r.float()?);
        let ack = match r.byte()? {
            0 => None,
            1 => Some(r.word()?),
            tag => return Err(format!("ack: an option's tag is 0 or 1, got {tag}")),
        };
        Ok((Control { k, u, w_next, ack }, r.read(payload)))
    }
    #[inline(always)]
    fn write_payload(&self, out: &mut Vec<u8>) {
        let mut bytes = [0; 33];
        words(&mut bytes, [self.k, self.u.to_bits(), self.w_next.to_bits()]);
        match self.ack {
            None => out.extend_from_slice(&bytes[..25]),
            Some(ack) => {
                bytes[24] = 1;
                bytes[25..].copy_from_slice(&ack.to_le_bytes());
                out.extend_from_slice(&bytes);
            }
        }
    }
}

impl Message for Tick {
    const KIND: u8 = 4;
    const NAME: &'static str = "sim_clock";
    #[inline(always)]
    fn parse_payload(payload: &[u8]) -> Result<(Self, usize), String> {
        let mut r = Words(payload);
        let k = r.word()?;
        let (events, rest) = r.0.split_first_chunk::<4>().ok_or("unexpected end")?;
        Ok((Tick { k, events: u32::from_le_bytes(*events) }, payload.len() - rest.len()))
    }
    #[inline(always)]
    fn write_payload(&self, out: &mut Vec<u8>) {
        let mut bytes = [0; 12];
        words(&mut bytes, [self.k]);
        bytes[8..].copy_from_slice(&self.events.to_le_bytes());
        out.extend_from_slice(&bytes);
    }
}

impl Message for Gap {
    const KIND: u8 = 6;
    const NAME: &'static str = "gap";
    #[inline]
    fn parse_payload(payload: &[u8]) -> Result<(Self, usize), String> {
        let mut r = Words(payload);
        let m = Gap { k: r.word()? };
        Ok((m, r.read(payload)))
    }
    #[inline]
    fn write_payload(&self, out: &mut Vec<u8>) {
        put(out, self.k);
    }
}

impl Message for Event {
    const KIND: u8 = 2;
    const NAME: &'static str = "event";
    fn check(&self, n: usize) -> Result<(), String> {
        if self.xhat.len() != n || self.chi.len() != n {
            return Err(format!(
                "xhat has {} and chi {} values, expected n = {n}",
                self.xhat.len(),
                self.chi.len()
            ));
        }
        Ok(())
    }
    fn parse_payload(payload: &[u8]) -> Result<(Self, usize), String> {
        let mut e = Event::default();
        read_event(payload, &mut e)?;
        Ok((e, payload.len()))
    }
    fn write_payload(&self, out: &mut Vec<u8>) {
        put(out, self.k);
        put_vector(out, &self.xhat);
        put_vector(out, &self.chi);
        if let Some(m) = &self.model {
            put_vector(out, &m.theta);
            put(out, m.lag);
            put(out, m.age);
            put(out, m.z1.to_bits());
        }
    }
}

/// Appends a word, little-endian.
#[inline]
fn put(out: &mut Vec<u8>, word: u64) {
    out.extend_from_slice(&word.to_le_bytes());
}

/// Writes words, little-endian, side by side from the start of `bytes` (a payload built on the
/// stack, then appended at one capacity check).
#[inline(always)]
fn words<const N: usize>(bytes: &mut [u8], w: [u64; N]) {
    for (chunk, w) in bytes[..8 * N].chunks_exact_mut(8).zip(w) {
        chunk.copy_from_slice(&w.to_le_bytes());
    }
}

/// Appends a vector: its length, then its values.
fn put_vector(out: &mut Vec<u8>, v: &[f64]) {
    out.reserve(8 * (v.len() + 1));
    put(out, v.len() as u64);
    for x in v {
        put(out, x.to_bits());
    }
}

impl Message for Start {
    const KIND: u8 = 5;
    const NAME: &'static str = "start";
    fn check(&self, _n: usize) -> Result<(), String> {
        if self.period == 0 {
            return Err("period is 0".into());
        }
        Ok(())
    }
    fn parse_payload(payload: &[u8]) -> Result<(Self, usize), String> {
        bincode_payload(payload)
    }
}

/// Why a frame was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("frame of {0} bytes is shorter than its {HEADER}-byte header")]
    Short(usize),
    #[error("bad magic {0:02x?}")]
    Magic([u8; 2]),
    #[error("wire version {got}, this build speaks {VERSION}")]
    Version { got: u8 },
    #[error("a {want} channel got a frame of kind {got}")]
    Kind { want: &'static str, got: u8 },
    #[error("header says {header} payload bytes, frame has {actual}")]
    Length { header: usize, actual: usize },
    #[error("{what} payload does not decode: {reason}")]
    Payload { what: &'static str, reason: String },
    #[error("{what} message is inconsistent: {reason}")]
    Check { what: &'static str, reason: String },
}

/// Encodes `m` as one frame.
pub fn encode<M: Message>(m: &M) -> Vec<u8> {
    let mut frame = Vec::new();
    encode_into(m, &mut frame);
    frame
}

/// Encodes `m` as one frame into `frame` (cleared first; its capacity is reused).
#[inline(always)]
pub fn encode_into<M: Message>(m: &M, frame: &mut Vec<u8>) {
    frame.clear();
    frame.extend_from_slice(&[MAGIC[0], MAGIC[1], VERSION, M::KIND, 0, 0, 0, 0]);
    m.write_payload(frame);
    let len = frame.len() - HEADER;
    frame[4..HEADER].copy_from_slice(&(len as u32).to_le_bytes());
}

/// Encodes a message of any channel into `frame`.
#[inline(always)]
pub fn encode_msg(m: &Msg, frame: &mut Vec<u8>) {
    match m {
        Msg::Output(m) => encode_into(m, frame),
        Msg::Event(m) => encode_into(&**m, frame),
        Msg::Control(m) => encode_into(m, frame),
        Msg::Tick(m) => encode_into(m, frame),
        Msg::Start(m) => encode_into(m, frame),
        Msg::Gap(_, m) => encode_into(m, frame),
        Msg::ClockAsk(m) => encode_into(m, frame),
        Msg::ClockReply(m) => encode_into(m, frame),
    }
}

/// Whether `channel` may carry a [`Gap`]: the data channels with a frame every step.
#[inline]
pub fn carries_gaps(channel: Channel) -> bool {
    matches!(channel, Channel::Output | Channel::Control)
}

/// The step `k` of a frame of any message but [`Start`]: bytes 8..16 (bincode's fixed-int `u64`
/// right after the header). `None` if the frame is shorter.
pub fn frame_step(frame: &[u8]) -> Option<u64> {
    let bytes: [u8; 8] = frame.get(HEADER..HEADER + 8)?.try_into().ok()?;
    Some(u64::from_le_bytes(bytes))
}

/// Decodes a frame taken off `channel`: it must be that channel's message type, or a [`Gap`] on
/// a channel that [`carries_gaps`].
pub fn decode_msg(channel: Channel, frame: &[u8], n: usize) -> Result<Msg, DecodeError> {
    let mut msg = Msg::Gap(channel, Gap { k: 0 });
    decode_msg_into(channel, frame, n, &mut msg)?;
    Ok(msg)
}

/// [`decode_msg`] into `msg`: an event into the vectors of the event `msg` holds, if it holds
/// one (no allocation once they have the capacity, as [`decode_event_into`]), any other message
/// written over it. On an error `msg` is left as it was, or (an event into one) partly written.
#[inline(always)]
pub fn decode_msg_into(channel: Channel, frame: &[u8], n: usize, msg: &mut Msg) -> Result<(), DecodeError> {
    if carries_gaps(channel) && frame.get(3) == Some(&Gap::KIND) {
        *msg = Msg::Gap(channel, decode(frame, n)?);
        return Ok(());
    }
    match (channel, &mut *msg) {
        (Channel::Event, Msg::Event(e)) => decode_event_into(frame, n, e)?,
        (Channel::Event, _) => *msg = Msg::Event(Box::new(decode(frame, n)?)),
        (Channel::Output, _) => *msg = Msg::Output(decode(frame, n)?),
        (Channel::Control, _) => *msg = Msg::Control(decode(frame, n)?),
        (Channel::SimClock, _) => *msg = Msg::Tick(decode(frame, n)?),
        (Channel::Start, _) => *msg = Msg::Start(decode(frame, n)?),
        (Channel::ClockObserver | Channel::ClockController, _) => *msg = Msg::ClockAsk(decode(frame, n)?),
        (Channel::ClockReply, _) => *msg = Msg::ClockReply(decode(frame, n)?),
    }
    Ok(())
}

/// Decodes a frame taken off `channel` without knowing the system order (a monitor of a run):
/// an event's vectors are checked against each other's length instead.
pub fn decode_msg_any(channel: Channel, frame: &[u8]) -> Result<Msg, DecodeError> {
    let n = match channel {
        Channel::Event => parse::<Event>(frame)?.xhat.len(),
        _ => 0,
    };
    decode_msg(channel, frame, n)
}

/// Decodes one frame of type `M` for a system of order `n`.
#[inline(always)]
pub fn decode<M: Message>(frame: &[u8], n: usize) -> Result<M, DecodeError> {
    let m: M = parse(frame)?;
    m.check(n).map_err(|reason| DecodeError::Check { what: M::NAME, reason })?;
    Ok(m)
}

/// Decodes an event frame into `e` as [`decode`] does (the same checks, the same message), but
/// into `e`'s vectors: no allocation once they have the capacity.
pub fn decode_event_into(frame: &[u8], n: usize, e: &mut Event) -> Result<(), DecodeError> {
    read_event(payload::<Event>(frame)?, e)
        .map_err(|reason| DecodeError::Payload { what: Event::NAME, reason })?;
    e.check(n).map_err(|reason| DecodeError::Check { what: Event::NAME, reason })
}

/// An event's payload, the whole of it, into `e`: bincode's fixed-int little-endian layout of
/// [`Event`]: `k` (u64), then each vector as its length (u64) and its values (f64); then, only
/// if the event has a [`Model`], its `theta` (likewise), `lag` and `age` (u64) and `z1` (f64).
fn read_event(payload: &[u8], e: &mut Event) -> Result<(), String> {
    let mut r = Words(payload);
    e.k = r.word()?;
    r.vector(&mut e.xhat)?;
    r.vector(&mut e.chi)?;
    // A model takes 32 bytes at least (an empty theta, lag, age, z1); fewer are trailing bytes.
    if r.0.len() >= 32 {
        let model = e.model.get_or_insert_with(Model::default);
        r.vector(&mut model.theta)?;
        model.lag = r.word()?;
        model.age = r.word()?;
        model.z1 = f64::from_bits(r.word()?);
    } else {
        e.model = None;
    }
    match r.0.len() {
        0 => Ok(()),
        extra => Err(format!("{extra} trailing bytes")),
    }
}

/// A payload read 8 bytes at a time.
struct Words<'a>(&'a [u8]);

impl Words<'_> {
    #[inline(always)]
    fn word(&mut self) -> Result<u64, String> {
        let (w, rest) = self.0.split_first_chunk::<8>().ok_or("unexpected end")?;
        self.0 = rest;
        Ok(u64::from_le_bytes(*w))
    }

    #[inline(always)]
    fn float(&mut self) -> Result<f64, String> {
        self.word().map(f64::from_bits)
    }

    #[inline(always)]
    fn byte(&mut self) -> Result<u8, String> {
        let (b, rest) = self.0.split_first().ok_or("unexpected end")?;
        self.0 = rest;
        Ok(*b)
    }

    /// The bytes read of `payload`, of which this is the rest.
    #[inline(always)]
    fn read(&self, payload: &[u8]) -> usize {
        payload.len() - self.0.len()
    }

    /// A vector: its length, then its values, into `v` (its capacity reused).
    fn vector(&mut self, v: &mut Vec<f64>) -> Result<(), String> {
        let len = self.word()?;
        v.clear();
        for _ in 0..len {
            v.push(f64::from_bits(self.word()?));
        }
        Ok(())
    }
}

/// A frame's payload, once its header is checked for a message of type `M`.
#[inline(always)]
fn payload<M: Message>(frame: &[u8]) -> Result<&[u8], DecodeError> {
    // The frame as expected, at one comparison of its header; else which field is wrong.
    if let Some((head, payload)) = frame.split_first_chunk::<HEADER>()
        && let Ok(len) = u32::try_from(payload.len())
    {
        let [a, b, c, d] = len.to_le_bytes();
        if *head == [MAGIC[0], MAGIC[1], VERSION, M::KIND, a, b, c, d] {
            return Ok(payload);
        }
    }
    if frame.len() < HEADER {
        return Err(DecodeError::Short(frame.len()));
    }
    let magic = [frame[0], frame[1]];
    if magic != MAGIC {
        return Err(DecodeError::Magic(magic));
    }
    if frame[2] != VERSION {
        return Err(DecodeError::Version { got: frame[2] });
    }
    if frame[3] != M::KIND {
        return Err(DecodeError::Kind { want: M::NAME, got: frame[3] });
    }
    let header = u32::from_le_bytes([frame[4], frame[5], frame[6], frame[7]]) as usize;
    let payload = &frame[HEADER..];
    if header != payload.len() {
        return Err(DecodeError::Length { header, actual: payload.len() });
    }
    Ok(payload)
}

/// Decodes one frame of type `M`, without the checks against `n`.
#[inline(always)]
fn parse<M: Message>(frame: &[u8]) -> Result<M, DecodeError> {
    let payload = payload::<M>(frame)?;
    let (m, used) =
        M::parse_payload(payload).map_err(|reason| DecodeError::Payload { what: M::NAME, reason })?;
    if used != payload.len() {
        return Err(DecodeError::Payload {
            what: M::NAME,
            reason: format!("{} trailing bytes", payload.len() - used),
        });
    }
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn event() -> Event {
        Event { k: 7, xhat: vec![0.25, -1.5], chi: vec![1e-300, f64::MIN_POSITIVE], model: None }
    }

    #[test]
    fn every_message_round_trips_bit_for_bit() {
        let e = event();
        assert_eq!(decode::<Event>(&encode(&e), 2).unwrap(), e);
        let c = Control { k: u64::MAX, u: -0.0, w_next: 0.1 + 0.2, ack: Some(u64::MAX - 1) };
        let back: Control = decode(&encode(&c), 2).unwrap();
        assert_eq!(back.u.to_bits(), c.u.to_bits());
        assert_eq!(back, c);
        let o = Output { k: 3, y: std::f64::consts::PI };
        assert_eq!(decode::<Output>(&encode(&o), 2).unwrap(), o);
        let none = Control { ack: None, ..c.clone() };
        assert_eq!(decode::<Control>(&encode(&none), 2).unwrap(), none);
        let t = Tick { k: 9, events: 2 };
        assert_eq!(decode::<Tick>(&encode(&t), 2).unwrap(), t);
        let st = Start { t0: 1 << 60, period: 2_000_000 };
        assert_eq!(decode::<Start>(&encode(&st), 2).unwrap(), st);
        let gap = Gap { k: 11 };
        assert_eq!(decode::<Gap>(&encode(&gap), 2).unwrap(), gap);
        for margin in [f64::INFINITY, -0.0, -1e-300, 0.1 + 0.2] {
            let r = Request { k: 5, waiting: 3, margin };
            assert_eq!(decode::<Request>(&encode(&r), 0).unwrap().margin.to_bits(), margin.to_bits());
        }
        let g = Grant { k: 5, frames: 2 };
        assert_eq!(decode::<Grant>(&encode(&g), 0).unwrap(), g);
        assert_eq!(decode::<Go>(&encode(&Go { loops: 4 }), 0).unwrap(), Go { loops: 4 });
        for wait_ns in [None, Some(0), Some(u64::MAX)] {
            assert_eq!(decode::<Slot>(&encode(&Slot { k: 5, wait_ns }), 0).unwrap(), Slot { k: 5, wait_ns });
        }
        assert!(decode::<Slot>(&encode(&g), 0).is_err(), "a grant is no slot");
        let long = "é".repeat(Bye::MAX_REASON);
        for bye in [Bye::new(crate::NodeId::Plant, None), Bye::new(crate::NodeId::Observer, Some(&long))] {
            let frame = encode(&bye);
            assert!(is_bye(&frame) && frame.len() <= MAX_FRAME, "{} bytes", frame.len());
            assert_eq!(decode::<Bye>(&frame, 2).unwrap(), bye);
        }
        assert!(Bye::new(crate::NodeId::Plant, Some(&long)).failed.unwrap().len() <= Bye::MAX_REASON);
        assert!(!is_bye(&encode(&o)), "an output is no bye");
        assert!(
            decode::<Grant>(&encode(&Request { k: 5, waiting: 3, margin: 0.0 }), 0).is_err(),
            "a request is no grant"
        );
        for m in [
            Msg::Output(o.clone()),
            Msg::Event(Box::new(e.clone())),
            Msg::Control(c.clone()),
            Msg::Tick(t.clone()),
            Msg::Start(st.clone()),
            Msg::Gap(Channel::Output, gap.clone()),
            Msg::Gap(Channel::Control, gap.clone()),
        ] {
            let mut f = vec![0xAA; 3];
            encode_msg(&m, &mut f);
            assert_eq!(decode_msg(m.channel(), &f, 2).unwrap(), m);
        }
    }

    #[test]
    fn a_message_decoded_into_a_used_one_is_the_message_and_an_event_keeps_the_buffers() {
        let e = Event { model: Some(Model { theta: vec![0.5; 3], lag: 1, age: 2, z1: -0.25 }), ..event() };
        let messages = [
            Msg::Output(Output { k: 3, y: -2.5 }),
            Msg::Event(Box::new(event())),
            Msg::Event(Box::new(e)),
            Msg::Control(Control { k: 4, u: 0.5, w_next: 2.0, ack: Some(1) }),
            Msg::Tick(Tick { k: 9, events: 1 }),
            Msg::Start(Start { t0: 1, period: 2 }),
            Msg::Gap(Channel::Control, Gap { k: 5 }),
        ];
        for m in &messages {
            let mut f = Vec::new();
            encode_msg(m, &mut f);
            for before in &messages {
                let mut slot = before.clone();
                let buffers = match &slot {
                    Msg::Event(b) => Some((b.xhat.as_ptr(), b.chi.as_ptr())),
                    _ => None,
                };
                decode_msg_into(m.channel(), &f, 2, &mut slot).unwrap();
                assert_eq!(&slot, m, "decoded into {before:?}");
                if let (Msg::Event(after), Some(buffers)) = (&slot, buffers) {
                    assert_eq!((after.xhat.as_ptr(), after.chi.as_ptr()), buffers, "into {before:?}");
                }
            }
        }
        let mut slot = messages[0].clone();
        assert!(decode_msg_into(Channel::Output, &[0; 4], 2, &mut slot).is_err());
        assert_eq!(slot, messages[0], "a frame that does not decode leaves the message as it was");
    }

    #[test]
    fn header_fields_are_checked() {
        let good = encode(&event());
        assert_eq!(decode::<Event>(&good[..5], 2), Err(DecodeError::Short(5)));
        let mut f = good.clone();
        f[0] = b'X';
        assert!(matches!(decode::<Event>(&f, 2), Err(DecodeError::Magic(_))));
        let mut f = good.clone();
        f[2] = VERSION + 1;
        assert_eq!(decode::<Event>(&f, 2), Err(DecodeError::Version { got: VERSION + 1 }));
        assert!(matches!(decode::<Control>(&good, 2), Err(DecodeError::Kind { want: "control", got: 2 })));
        let mut f = good.clone();
        f.push(0);
        assert!(matches!(decode::<Event>(&f, 2), Err(DecodeError::Length { .. })));
        assert!(matches!(decode::<Event>(&good[..good.len() - 1], 2), Err(DecodeError::Length { .. })));
    }

    #[test]
    fn a_frame_on_the_wrong_channel_is_refused() {
        let f = encode(&Output { k: 1, y: 0.5 });
        assert!(matches!(
            decode_msg(Channel::Control, &f, 2),
            Err(DecodeError::Kind { want: "control", got: 1 })
        ));
        let zero = encode(&Start { t0: 5, period: 0 });
        assert!(matches!(
            decode_msg(Channel::Start, &zero, 2),
            Err(DecodeError::Check { what: "start", .. })
        ));
    }

    #[test]
    fn a_gap_is_taken_only_on_a_channel_with_a_frame_every_step() {
        let gap = encode(&Gap { k: 4 });
        for c in [Channel::Event, Channel::SimClock, Channel::Start] {
            assert!(matches!(decode_msg(c, &gap, 2), Err(DecodeError::Kind { got: 6, .. })), "{c}");
        }
        assert_eq!(decode_msg(Channel::Control, &gap, 2), Ok(Msg::Gap(Channel::Control, Gap { k: 4 })));
        let mut old = gap.clone();
        old[2] = 2;
        assert_eq!(decode_msg(Channel::Output, &old, 2), Err(DecodeError::Version { got: 2 }));
    }

    #[test]
    fn every_step_numbered_frame_has_its_step_at_bytes_8_to_16() {
        let k = 0x0102_0304_0506_0708;
        let frames = [
            encode(&Output { k, y: 1.0 }),
            encode(&Event { k, xhat: vec![0.0; 2], chi: vec![0.0; 2], model: None }),
            encode(&Control { k, u: 1.0, w_next: 2.0, ack: None }),
            encode(&Tick { k, events: 1 }),
            encode(&Gap { k }),
        ];
        for f in &frames {
            assert_eq!(frame_step(f), Some(k));
        }
        assert_eq!(frame_step(&frames[0][..15]), None);
    }

    #[test]
    fn vector_lengths_are_checked_against_n() {
        let f = encode(&event());
        assert!(matches!(decode::<Event>(&f, 3), Err(DecodeError::Check { what: "event", .. })));
        assert_eq!(
            decode_msg_any(Channel::Event, &f),
            Ok(Msg::Event(Box::new(event()))),
            "without n, xhat gives it"
        );
        let odd = encode(&Event { k: 1, xhat: vec![0.0; 2], chi: vec![0.0; 3], model: None });
        assert!(matches!(decode_msg_any(Channel::Event, &odd), Err(DecodeError::Check { .. })));
    }

    #[test]
    fn trailing_payload_bytes_are_refused() {
        let mut f = encode(&Tick { k: 1, events: 0 });
        f.push(0);
        let len = (f.len() - HEADER) as u32;
        f[4..8].copy_from_slice(&len.to_le_bytes());
        assert!(matches!(decode::<Tick>(&f, 2), Err(DecodeError::Payload { .. })));
    }

    /// [`decode_event_into`] against [`decode`]: the same event, or both refuse.
    fn same_as_decode(frame: &[u8], n: usize) -> Result<(), TestCaseError> {
        let mut into = Event { k: 99, xhat: vec![5.0; 7], chi: vec![], model: None };
        match (decode::<Event>(frame, n), decode_event_into(frame, n, &mut into)) {
            (Ok(e), Ok(())) => prop_assert_eq!(encode(&e), encode(&into), "bit for bit"),
            (Err(_), Err(_)) => {}
            (a, b) => prop_assert!(false, "decode {a:?}, decode_event_into {b:?}"),
        }
        Ok(())
    }

    #[test]
    fn an_event_decodes_into_a_used_one_as_decode_gives_it() {
        let mut e = Event { k: 1, xhat: vec![9.0; 5], chi: vec![8.0], model: None };
        decode_event_into(&encode(&event()), 2, &mut e).unwrap();
        assert_eq!(e, event());
        let mut f = encode(&event());
        f.extend_from_slice(&[0; 3]);
        let len = (f.len() - HEADER) as u32;
        f[4..8].copy_from_slice(&len.to_le_bytes());
        assert_eq!(
            decode_event_into(&f, 2, &mut e),
            Err(DecodeError::Payload { what: "event", reason: "3 trailing bytes".into() })
        );
        assert!(matches!(decode_event_into(&encode(&event()), 3, &mut e), Err(DecodeError::Check { .. })));
    }

    #[test]
    fn an_event_without_a_model_is_the_frame_it_always_was_and_one_with_a_model_round_trips() {
        // n = 2: header 8, k 8, two vectors of 8 + 16: 64 bytes, as before models existed.
        let plain = encode(&event());
        assert_eq!(plain.len(), 64);
        let mut with = event();
        with.model = Some(Model { theta: vec![0.5, -0.25, 1e-300], lag: 3, age: 2, z1: -0.0 });
        let f = encode(&with);
        assert_eq!(f.len(), 64 + 8 + 24 + 24);
        assert_eq!(&f[HEADER..64], &plain[HEADER..64], "the model follows the event's fields");
        assert_eq!(decode::<Event>(&f, 2).unwrap(), with);
        assert_eq!(decode_msg(Channel::Event, &f, 2).unwrap(), Msg::Event(Box::new(with.clone())));
        let mut into = event();
        decode_event_into(&f, 2, &mut into).unwrap();
        assert_eq!(into, with);
        decode_event_into(&plain, 2, &mut into).unwrap();
        assert_eq!(into, event(), "a model held from before is dropped");
        let empty = Event { model: Some(Model::default()), ..event() };
        assert_eq!(decode::<Event>(&encode(&empty), 2).unwrap(), empty);
    }

    /// A message's payload as bincode writes it.
    fn by_bincode<M: Serialize>(m: &M) -> Vec<u8> {
        bincode::serde::encode_to_vec(m, config()).unwrap()
    }

    /// Written by hand.
    fn by_hand<M: Message>(m: &M) -> Vec<u8> {
        let mut out = Vec::new();
        m.write_payload(&mut out);
        out
    }

    /// `payload` read by hand and by bincode: the same message (as bincode writes it) and the same
    /// bytes taken, or both refuse.
    fn read_alike<M: Message + DeserializeOwned>(payload: &[u8]) -> Result<(), TestCaseError> {
        match (M::parse_payload(payload), bincode_payload::<M>(payload)) {
            (Ok((a, used_a)), Ok((b, used_b))) => {
                prop_assert_eq!(by_bincode(&a), by_bincode(&b));
                prop_assert_eq!(used_a, used_b);
            }
            (Err(_), Err(_)) => {}
            (a, b) => prop_assert!(
                false,
                "by hand {:?}, bincode {:?}",
                a.map(|m| by_bincode(&m.0)),
                b.map(|m| by_bincode(&m.0))
            ),
        }
        Ok(())
    }

    proptest! {
        #[test]
        fn the_messages_of_every_step_are_written_and_read_as_bincode_does(
            k in any::<u64>(), a in any::<f64>(), b in any::<f64>(), ack in any::<Option<u64>>(),
            events in any::<u32>(), xhat in proptest::collection::vec(any::<f64>(), 0..4),
            theta in proptest::option::of(proptest::collection::vec(any::<f64>(), 0..4)),
            bytes in proptest::collection::vec(any::<u8>(), 0..48),
        ) {
            let output = Output { k, y: a };
            let control = Control { k, u: a, w_next: b, ack };
            let tick = Tick { k, events };
            let model = theta.map(|theta| Model { theta, lag: k / 3, age: k / 5, z1: b });
            let event = Event { k, xhat: xhat.clone(), chi: xhat.iter().map(|x| -x).collect(), model };
            prop_assert_eq!(by_hand(&output), by_bincode(&output));
            prop_assert_eq!(by_hand(&control), by_bincode(&control));
            prop_assert_eq!(by_hand(&tick), by_bincode(&tick));
            prop_assert_eq!(by_hand(&Gap { k }), by_bincode(&Gap { k }));
            prop_assert_eq!(by_hand(&event), by_bincode(&event));
            let mut bad_tag = by_hand(&control);
            bad_tag[24] = 2;
            for payload in [by_hand(&output), by_hand(&control), by_hand(&tick), bad_tag, bytes] {
                for cut in [0, 1, 9] {
                    let p = &payload[..payload.len().saturating_sub(cut)];
                    read_alike::<Output>(p)?;
                    read_alike::<Control>(p)?;
                    read_alike::<Tick>(p)?;
                    read_alike::<Gap>(p)?;
                }
            }
        }

        #[test]
        fn decoding_into_an_event_agrees_with_decode_with_a_model_too(
            cut in 0usize..64, flip in 0usize..128, bit in 0u8..8,
            theta in proptest::collection::vec(-1e9f64..1e9, 0..6), lag in any::<u64>(), z1 in any::<f64>(),
        ) {
            let mut f = encode(&Event { model: Some(Model { theta, lag, age: lag / 3, z1 }), ..event() });
            same_as_decode(&f, 2)?;
            let i = flip % f.len();
            f[i] ^= 1 << bit;
            f.truncate(f.len() - cut.min(f.len()));
            same_as_decode(&f, 2)?;
        }

        #[test]
        fn decoding_into_an_event_agrees_with_decode(
            cut in 0usize..64, flip in 0usize..64, bit in 0u8..8, n in 1usize..4,
            xhat in proptest::collection::vec(-1e9f64..1e9, 0..4),
            chi in proptest::collection::vec(-1e9f64..1e9, 0..4),
        ) {
            let mut f = encode(&Event { k: 3, xhat, chi, model: None });
            same_as_decode(&f, n)?;
            let i = flip % f.len();
            f[i] ^= 1 << bit;
            f.truncate(f.len() - cut.min(f.len()));
            same_as_decode(&f, n)?;
        }

        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..256)) {
            let _ = decode::<Event>(&bytes, 2);
            let _ = decode::<Control>(&bytes, 2);
            let _ = decode::<Output>(&bytes, 2);
            let _ = decode::<Tick>(&bytes, 2);
            let _ = decode_msg(Channel::Control, &bytes, 2);
            same_as_decode(&bytes, 2)?;
        }

        #[test]
        fn corrupted_valid_frames_are_rejected_or_well_formed(
            cut in 0usize..64, flip in 0usize..64, bit in 0u8..8,
        ) {
            let mut f = encode(&event());
            let i = flip % f.len();
            f[i] ^= 1 << bit;
            f.truncate(f.len() - cut.min(f.len()));
            if let Ok(e) = decode::<Event>(&f, 2) {
                prop_assert_eq!(e.xhat.len(), 2);
                prop_assert_eq!(e.chi.len(), 2);
            }
        }

        #[test]
        fn truncated_frames_are_always_rejected(cut in 1usize..40) {
            let f = encode(&event());
            let cut = cut.min(f.len());
            prop_assert!(decode::<Event>(&f[..f.len() - cut], 2).is_err());
        }
    }
}
