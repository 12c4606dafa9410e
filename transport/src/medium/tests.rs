use proto::Clock;
use proto::codec::{decode_msg, encode};
use proto::{Event, Msg, NodeId};

use super::*;
use crate::memory::{Hub, Memory};

fn event(k: u64) -> Vec<u8> {
    encode(&Event { k, xhat: vec![k as f64, 0.0], chi: vec![0.0; 2], model: None })
}

fn tick(k: u64, events: u32) -> Vec<u8> {
    encode(&Tick { k, events })
}

/// What the controller got: event steps and tick `(k, events)`, in order.
fn drain(at: &mut Memory) -> Vec<String> {
    let mut buf = Vec::new();
    std::iter::from_fn(|| at.try_recv(&mut buf).unwrap().map(|c| decode_msg(c, &buf, 2).unwrap()))
        .map(|m| match m {
            Msg::Event(e) => format!("e{}", e.k),
            Msg::Tick(t) => format!("t{}:{}", t.k, t.events),
            other => format!("{other:?}"),
        })
        .collect()
}

fn gate() -> (Gate<Memory>, Memory) {
    let hub = Hub::new();
    (
        Gate::new(hub.attach(NodeId::Observer, Clock::Lockstep)),
        hub.attach(NodeId::Controller, Clock::Lockstep),
    )
}

fn claims(waiting: &[usize], margins: &[f64]) -> Vec<Claim> {
    waiting.iter().zip(margins).map(|(&waiting, &margin)| Claim { waiting, margin }).collect()
}

#[test]
fn a_gate_holds_frames_and_tick_until_granted_then_announces_what_it_sent() {
    let (mut g, mut controller) = gate();
    g.send(Channel::Event, &event(0)).unwrap();
    g.send(Channel::SimClock, &tick(0, 1)).unwrap();
    assert!(drain(&mut controller).is_empty());
    assert!(g.ticked() && g.waiting() == 1);
    g.grant(1, Overflow::Drop).unwrap();
    assert_eq!(drain(&mut controller), ["e0", "t0:1"]);
    g.send(Channel::Event, &event(1)).unwrap();
    g.send(Channel::SimClock, &tick(1, 1)).unwrap();
    g.grant(0, Overflow::Drop).unwrap();
    assert_eq!(drain(&mut controller), ["t1:0"]);
    assert_eq!(g.counts(), Counts { offered: 2, delivered: 1, dropped: 1, delayed: 0 });
}

#[test]
fn a_delayed_frame_goes_out_oldest_first_at_a_later_step_and_is_counted_once() {
    let (mut g, mut controller) = gate();
    let mut got = Vec::new();
    for k in 0..3 {
        g.send(Channel::Event, &event(k)).unwrap();
        g.send(Channel::SimClock, &tick(k, 1)).unwrap();
        g.grant(usize::from(k == 2), Overflow::Delay).unwrap();
        got.push(drain(&mut controller).join(" "));
    }
    assert_eq!(got, ["t0:0", "t1:0", "e0 t2:1"]);
    let c = g.counts();
    assert_eq!(c, Counts { offered: 3, delivered: 1, dropped: 0, delayed: 3 });
    assert_eq!(c.offered, c.delivered + c.dropped + g.waiting() as u64);
}

#[test]
fn a_sender_holds_at_most_max_held_frames() {
    let (mut g, _controller) = gate();
    for k in 0..(MAX_HELD as u64 + 5) {
        g.send(Channel::Event, &event(k)).unwrap();
    }
    assert_eq!(g.waiting(), MAX_HELD);
    assert_eq!(g.counts().dropped, 5);
}

#[test]
fn everything_fits_an_unlimited_or_large_enough_medium() {
    let c = claims(&[1, 0, 2, 1], &[0.0; 4]);
    let mut grants = Vec::new();
    for capacity in [None, Some(4), Some(100)] {
        Arbiter::new(Protocol::RoundRobin, capacity).arbitrate(&c, &mut grants);
        assert_eq!(grants, [1, 0, 2, 1], "{capacity:?}");
    }
}

#[test]
fn round_robin_serves_every_loop_in_turn() {
    let m = 7;
    let c = claims(&vec![1; m], &vec![0.0; m]);
    let mut arbiter = Arbiter::new(Protocol::RoundRobin, Some(3));
    let mut grants = Vec::new();
    let mut served = vec![0; m];
    for _ in 0..70 {
        arbiter.arbitrate(&c, &mut grants);
        assert_eq!(grants.iter().sum::<usize>(), 3);
        served.iter_mut().zip(&grants).for_each(|(s, g)| *s += g);
    }
    assert_eq!(served, vec![30; m]);
    // The turn passes over loops with nothing to send.
    let c = claims(&[1, 0, 1, 0, 1], &[0.0; 5]);
    let mut arbiter = Arbiter::new(Protocol::RoundRobin, Some(1));
    let firsts: Vec<usize> = (0..6)
        .map(|_| {
            arbiter.arbitrate(&c, &mut grants);
            grants.iter().position(|&g| g == 1).unwrap()
        })
        .collect();
    assert_eq!(firsts, [0, 2, 4, 0, 2, 4]);
}

#[test]
fn priority_grants_the_largest_margins_then_a_second_frame_each() {
    let c = claims(&[1, 2, 1, 1], &[0.5, 2.0, f64::INFINITY, -1.0]);
    let mut grants = Vec::new();
    let mut arbiter = Arbiter::new(Protocol::Priority, Some(2));
    arbiter.arbitrate(&c, &mut grants);
    assert_eq!(grants, [0, 1, 1, 0]);
    Arbiter::new(Protocol::Priority, Some(4)).arbitrate(&c, &mut grants);
    assert_eq!(grants, [1, 1, 1, 1]);
    // Ties go to the lower index.
    Arbiter::new(Protocol::Priority, Some(1)).arbitrate(&claims(&[1, 1], &[1.0, 1.0]), &mut grants);
    assert_eq!(grants, [1, 0]);
}
