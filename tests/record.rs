//! Recordings: written through the in-memory backend and by the three processes, read back,
//! replayed node by node, inspected, and checked by the Python `mcap` reader.

use etcnet::record::file::{self, Recording};
use etcnet::record::log::Item;
use etcnet::record::replay::replay;
use etcnet::sim::simulate;
use proto::{Channel, NodeId, Override, Pattern, Scenario};

fn scenario(name: &str, set: &[&str]) -> Scenario {
    let o: Vec<Override> = set.iter().map(|s| s.parse().unwrap()).collect();
    Scenario::load(name, &o).unwrap()
}

fn sim_recording(s: &Scenario) -> Recording {
    let (net, rec) = etcnet::record::sim::record(s, "test".into());
    assert_eq!(net.run.records, simulate(s, Pattern::Networked).records, "recording does not change the run");
    rec
}

#[test]
fn a_simulated_recording_reads_back_whole_and_every_node_replays_identical() {
    let s = scenario("paper_kmax", &["steps=300"]);
    let rec = sim_recording(&s);
    let bytes = file::to_bytes(&rec).unwrap();
    let back = file::read(&bytes).unwrap().recording().unwrap();
    assert_eq!(back, rec);
    for node in NodeId::ALL {
        let r = replay(&back, node, &[]).unwrap();
        assert_eq!(r.first_difference(), None, "{node}");
        assert!(!r.recorded.is_empty());
        assert_eq!(r.recorded.len(), r.replayed.len());
    }
}

#[test]
fn a_flipped_byte_in_a_sent_frame_is_named() {
    let s = scenario("paper_kmax", &["steps=50"]);
    let mut rec = sim_recording(&s);
    let log = rec.nodes.iter_mut().find(|l| l.node == NodeId::Controller).unwrap();
    let frame = log
        .items
        .iter_mut()
        .filter_map(|i| match i {
            Item::Sent { channel: Channel::Control, frame, .. } => Some(frame),
            _ => None,
        })
        .nth(7)
        .unwrap();
    // Byte 16 is the lowest byte of u (after the header and k).
    frame[16] ^= 0x01;
    let back = file::read(&file::to_bytes(&rec).unwrap()).unwrap().recording().unwrap();
    let d = replay(&back, NodeId::Controller, &[]).unwrap().first_difference().expect("a difference");
    assert_eq!((d.number, d.channel, d.k), (8, Channel::Control, Some(7)), "{d}");
    assert!(d.what.starts_with("field u: recorded"), "{d}");
}
