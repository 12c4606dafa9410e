use std::time::Instant;

use proto::codec::{decode_msg, encode};
use proto::link::ChannelLink;
use proto::{Control, Event, Msg, Output, Override, Scenario};

use super::*;
use crate::memory::{Hub, Memory};

const MS: u64 = 1_000_000;

fn link(set: &[&str]) -> LinkConfig {
    let o: Vec<Override> = set.iter().map(|s| s.parse().unwrap()).collect();
    Scenario::load("paper", &o).unwrap().link
}

fn control(k: u64) -> Vec<u8> {
    encode(&Control { k, u: k as f64, w_next: 0.0, ack: None })
}

fn event(k: u64) -> Vec<u8> {
    encode(&Event { k, xhat: vec![k as f64, 0.0], chi: vec![0.0; 2], model: None })
}

fn tick(k: u64, events: u32) -> Vec<u8> {
    encode(&Tick { k, events })
}

/// Every message queued for `at`, decoded.
fn drain(at: &mut Memory) -> Vec<Msg> {
    let mut buf = Vec::new();
    std::iter::from_fn(|| at.try_recv(&mut buf).unwrap().map(|c| decode_msg(c, &buf, 2).unwrap())).collect()
}

fn lossy(hub: &Hub, node: NodeId, link: &LinkConfig, pace: Pace) -> Lossy<Memory> {
    Lossy::new(hub.attach(node, pace.clock), link, node, &pace)
}

/// What a lock-step control channel under `set` delivers to the plant over `steps` steps: per
/// step, the messages the plant gets.
fn control_channel(set: &[&str], steps: u64) -> (Vec<Vec<Msg>>, NodeReport) {
    let hub = Hub::new();
    let mut controller = lossy(&hub, NodeId::Controller, &link(set), Pace::lockstep(MS));
    let mut plant = hub.attach(NodeId::Plant, Clock::Lockstep);
    let per_step = (0..steps)
        .map(|k| {
            controller.send(Channel::Control, &control(k)).unwrap();
            drain(&mut plant)
        })
        .collect();
    let mut report = NodeReport::new(NodeId::Controller);
    controller.count_into(&mut report);
    (per_step, report)
}

fn ks(msgs: &[Msg]) -> Vec<String> {
    msgs.iter()
        .map(|m| match m {
            Msg::Control(c) => format!("u{}", c.k),
            Msg::Gap(_, g) => format!("gap{}", g.k),
            Msg::Event(e) => format!("e{}", e.k),
            Msg::Tick(t) => format!("tick{}:{}", t.k, t.events),
            other => format!("{other:?}"),
        })
        .collect()
}

#[test]
fn a_perfect_link_passes_every_frame_through_untouched() {
    for set in [&[][..], &["link.seed=9", "link.control.loss=0", "link.event.delay=0"]] {
        let (steps, report) = control_channel(set, 5);
        for (k, msgs) in steps.iter().enumerate() {
            assert_eq!(ks(msgs), [format!("u{k}")], "{set:?}");
        }
        assert!(report.dropped.is_empty() && report.delayed.is_empty());
    }
}

#[test]
fn lock_step_a_lost_frame_is_replaced_by_a_gap_as_the_model_draws() {
    let l = link(&["link.seed=4", "link.control.loss=0.4"]);
    let (steps, report) = control_channel(&["link.seed=4", "link.control.loss=0.4"], 200);
    let mut m = Losses::new(4, Channel::Control, l.channel(Channel::Control).unwrap());
    let mut lost = 0;
    for (k, msgs) in steps.iter().enumerate() {
        let want = if m.lost(k as u64) {
            lost += 1;
            format!("gap{k}")
        } else {
            format!("u{k}")
        };
        assert_eq!(ks(msgs), [want]);
    }
    assert!(lost > 50 && lost < 110, "{lost}");
    assert_eq!((report.dropped[&Channel::Control], report.delayed[&Channel::Control]), (lost, 0));
}

#[test]
fn lock_step_a_delayed_frame_goes_out_before_the_frame_delay_steps_later() {
    let (steps, report) = control_channel(&["link.control.delay=2"], 6);
    let got: Vec<Vec<String>> = steps.iter().map(|m| ks(m)).collect();
    assert_eq!(
        got,
        [
            vec!["gap0"],
            vec!["gap1"],
            vec!["u0", "gap2"],
            vec!["u1", "gap3"],
            vec!["u2", "gap4"],
            vec!["u3", "gap5"]
        ]
    );
    // u4 and u5 are still held when the run ends: delayed, never delivered.
    assert_eq!((report.dropped[&Channel::Control], report.delayed[&Channel::Control]), (0, 6));
}

#[test]
fn lock_step_loss_and_delay_together_drop_first_then_hold_the_rest() {
    let set = ["link.seed=2", "link.control.loss=0.5", "link.control.delay=1"];
    let l = link(&set);
    let mut m = Losses::new(2, Channel::Control, l.channel(Channel::Control).unwrap());
    let (steps, report) = control_channel(&set, 100);
    let lost: Vec<bool> = (0..100).map(|k| m.lost(k)).collect();
    for k in 1..100 {
        let mut want = Vec::new();
        if !lost[k - 1] {
            want.push(format!("u{}", k - 1));
        }
        want.push(format!("gap{k}"));
        assert_eq!(ks(&steps[k]), want, "step {k}");
    }
    let dropped = lost.iter().filter(|&&x| x).count() as u64;
    assert_eq!(
        (report.dropped[&Channel::Control], report.delayed[&Channel::Control]),
        (dropped, 100 - dropped)
    );
}

/// The observer's side of a lock-step step: the event (if `fired`), then the tick.
fn observer_step(observer: &mut Lossy<Memory>, k: u64, fired: bool) {
    if fired {
        observer.send(Channel::Event, &event(k)).unwrap();
    }
    observer.send(Channel::SimClock, &tick(k, u32::from(fired))).unwrap();
}

#[test]
fn lock_step_the_tick_announces_the_event_frames_the_link_delivers_at_its_step() {
    let hub = Hub::new();
    let mut observer = lossy(&hub, NodeId::Observer, &link(&["link.event.delay=2"]), Pace::lockstep(MS));
    let mut controller = hub.attach(NodeId::Controller, Clock::Lockstep);
    let fired = [true, false, true, true, false, false];
    let got: Vec<Vec<String>> = fired
        .iter()
        .enumerate()
        .map(|(k, &f)| {
            observer_step(&mut observer, k as u64, f);
            let mut msgs = ks(&drain(&mut controller));
            msgs.sort();
            msgs
        })
        .collect();
    assert_eq!(
        got,
        [
            vec!["tick0:0"],
            vec!["tick1:0"],
            vec!["e0", "tick2:1"],
            vec!["tick3:0"],
            vec!["e2", "tick4:1"],
            vec!["e3", "tick5:1"]
        ]
    );
    // A perfect event link leaves the tick as the observer wrote it.
    let hub = Hub::new();
    let mut observer = lossy(&hub, NodeId::Observer, &link(&["link.control.loss=0.5"]), Pace::lockstep(MS));
    let mut controller = hub.attach(NodeId::Controller, Clock::Lockstep);
    observer_step(&mut observer, 0, true);
    let mut msgs = ks(&drain(&mut controller));
    msgs.sort();
    assert_eq!(msgs, ["e0", "tick0:1"]);
}

#[test]
fn lock_step_a_lost_event_is_announced_as_none() {
    let hub = Hub::new();
    let mut observer = lossy(&hub, NodeId::Observer, &link(&["link.event.loss=1"]), Pace::lockstep(MS));
    let mut controller = hub.attach(NodeId::Controller, Clock::Lockstep);
    for k in 0..3 {
        observer_step(&mut observer, k, true);
        assert_eq!(ks(&drain(&mut controller)), [format!("tick{k}:0")]);
    }
    let mut report = NodeReport::new(NodeId::Observer);
    observer.count_into(&mut report);
    assert_eq!(report.dropped[&Channel::Event], 3);
}

#[test]
fn real_time_a_lost_frame_is_not_sent_and_a_delayed_one_comes_after_its_delay() {
    let pace = Pace { clock: Clock::Realtime, period: 2 * MS, offset: MS, peer_timeout: 100 * MS };
    let hub = Hub::new();
    let mut plant = lossy(&hub, NodeId::Plant, &link(&["link.output.loss=1"]), pace);
    let mut observer = hub.attach(NodeId::Observer, Clock::Realtime);
    plant.send(Channel::Output, &encode(&Output { k: 0, y: 1.0 })).unwrap();
    assert!(drain(&mut observer).is_empty(), "no gaps in real time");

    // Held for a minute: not there now. Held for 2 periods + 1 ms: there within a bounded wait.
    let hub = Hub::new();
    let mut slow = lossy(&hub, NodeId::Controller, &link(&["link.control.delay_ms=60000"]), pace);
    let mut plant = hub.attach(NodeId::Plant, Clock::Realtime);
    slow.send(Channel::Control, &control(0)).unwrap();
    slow.wait(Duration::ZERO).unwrap();
    assert!(drain(&mut plant).is_empty());

    let hub = Hub::new();
    let mut controller =
        lossy(&hub, NodeId::Controller, &link(&["link.control.delay=2", "link.control.delay_ms=1"]), pace);
    let mut plant = hub.attach(NodeId::Plant, Clock::Realtime);
    let sent = now();
    controller.send(Channel::Control, &control(0)).unwrap();
    let until = Instant::now() + Duration::from_secs(30);
    let mut got = Vec::new();
    while got.is_empty() && Instant::now() < until {
        controller.wait(Duration::from_millis(50)).unwrap();
        got = drain(&mut plant);
    }
    assert!(now() - sent >= 5 * MS, "released after 2 periods and 1 ms");
    assert_eq!(ks(&got), ["u0"]);
    let mut report = NodeReport::new(NodeId::Controller);
    controller.count_into(&mut report);
    assert_eq!((report.dropped[&Channel::Control], report.delayed[&Channel::Control]), (0, 1));
}

#[test]
fn a_burst_on_one_channel_leaves_the_other_channels_draws_alone() {
    let quiet = ChannelLink { loss: 0.3, ..ChannelLink::default() };
    let mut alone = Losses::new(8, Channel::Event, &quiet);
    let with =
        link(&["link.seed=8", "link.event.loss=0.3", "link.control.burst={p_gb=0.5, p_bg=0.1, loss=1}"]);
    let mut beside = Losses::new(8, Channel::Event, with.channel(Channel::Event).unwrap());
    let mut bursty = Losses::new(8, Channel::Control, with.channel(Channel::Control).unwrap());
    for k in 0..300 {
        bursty.lost(k);
        assert_eq!(alone.lost(k), beside.lost(k));
    }
}
