//! A recording as the page plays it (`etcnet view FILE.mcap`): its frames in the order they
//! were sent, each channel's once (from its first link's topic), through the same [`Feed`] as
//! a live run, into the messages a live view would have sent, with the metrics every
//! [`METRICS_STEPS`]-th part of the run. The page plays, pauses and seeks over them itself.

use base64::Engine;
use base64::engine::general_purpose::STANDARD as BASE64;
use proto::{Channel, Clock, Scenario};
use record::Contents;
use record::file::{Delivery, TopicKind};

use crate::feed::{Feed, Out};

/// The metrics go out this many times over the run (and at its end).
pub const METRICS_STEPS: u64 = 200;

/// The scenario and clock of a recording, and its messages as `/recording.json`:
/// `[{"topic": .., "t": ns, "msg": {..}}, ..]` in time order.
pub fn recording(contents: &Contents) -> Result<(Scenario, Clock, Vec<u8>), String> {
    let run = &contents.run;
    let scenario =
        Scenario::from_toml("the recording's scenario", &run.scenario, &[]).map_err(|e| e.to_string())?;
    let mut frames: Vec<(u64, u64, Channel, Vec<u8>)> = Vec::new();
    for m in &contents.messages {
        let Some(TopicKind::Link { channel, to, .. }) = contents.topics.get(m.topic).map(|t| t.kind) else {
            continue;
        };
        if channel.subscribers().first() != Some(&to) {
            continue;
        }
        let d: Delivery =
            serde_json::from_slice(&m.data).map_err(|e| format!("a message of {channel}: {e}"))?;
        let Some(sent) = d.sent_ns.or(d.received_ns) else { continue };
        let frame = BASE64.decode(&d.frame).map_err(|e| format!("a frame of {channel}: {e}"))?;
        frames.push((sent, d.sender_seq.unwrap_or(u64::MAX), channel, frame));
    }
    frames.sort_by_key(|f| (f.0, f.1));
    let mut feed = Feed::new(&scenario, run.clock);
    let every = (scenario.steps / METRICS_STEPS).max(1);
    let mut outs: Vec<Out> = Vec::with_capacity(frames.len() * 2);
    let mut last_k = None;
    for (sent, _, channel, frame) in &frames {
        outs.extend(feed.frame(*channel, frame, *sent));
        let k = proto::codec::frame_step(frame);
        if *channel == Channel::Output && k.is_some_and(|k| k % every == 0) && k != last_k {
            last_k = k;
            outs.push(feed.metrics_out(None, outs.last().map_or(0, |o| o.log_time)));
        }
    }
    outs.push(feed.metrics_out(None, outs.last().map_or(0, |o| o.log_time)));
    let names = feed.topics();
    let mut json = Vec::with_capacity(outs.iter().map(|o| o.data.len() + 64).sum());
    json.push(b'[');
    for (i, o) in outs.iter().enumerate() {
        if i > 0 {
            json.push(b',');
        }
        let head =
            format!(r#"{{"topic":{},"t":{},"msg":"#, serde_json::json!(names[o.topic].name), o.log_time);
        json.extend_from_slice(head.as_bytes());
        json.extend_from_slice(&o.data);
        json.push(b'}');
    }
    json.push(b']');
    Ok((scenario, run.clock, json))
}
