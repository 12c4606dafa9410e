//! The Zenoh backend in one process: three nodes' transports on loopback addresses, each in its
//! own thread, started in reverse order.

use std::str::FromStr;
use std::thread;
use std::time::{Duration, Instant};

use proto::Clock;
use proto::{Channel, NodeId};
use transport::zenoh::{EndPoint, Options, Zenoh};
use transport::{RunScope, Transport};

const WAIT: Duration = Duration::from_secs(30);

/// `node`'s options at `127.<net>.<pid>.<1..3>`: each listens, and connects to the earlier ones.
fn options(net: u8, node: NodeId) -> Options {
    let pid = (std::process::id() % 250) as u8;
    let at = |n: NodeId| {
        EndPoint::from_str(&format!(
            "tcp/127.{net}.{pid}.{}:7447",
            1 + NodeId::ALL.iter().position(|&m| m == n).unwrap()
        ))
        .unwrap()
    };
    let i = NodeId::ALL.iter().position(|&m| m == node).unwrap();
    Options {
        listen: vec![at(node)],
        connect: NodeId::ALL[..i].iter().map(|&n| at(n)).collect(),
        config: None,
        tls: None,
    }
}

/// The three transports of run `id`, connected, opened controller first.
fn three(net: u8, id: &str) -> Vec<Zenoh> {
    let scope = RunScope::new(id).unwrap();
    let threads: Vec<_> = [NodeId::Controller, NodeId::Observer, NodeId::Plant]
        .into_iter()
        .map(|node| {
            let scope = scope.clone();
            thread::spawn(move || {
                let mut t =
                    Zenoh::open(&scope, node, Clock::Lockstep, &options(net, node), Duration::from_secs(1))
                        .unwrap();
                t.connect(WAIT, &|| false).unwrap();
                t
            })
        })
        .collect();
    let mut ts: Vec<Zenoh> = threads.into_iter().map(|t| t.join().unwrap()).collect();
    ts.reverse();
    ts
}

fn recv(t: &mut Zenoh) -> (Channel, Vec<u8>) {
    let until = Instant::now() + WAIT;
    let mut buf = Vec::new();
    loop {
        if let Some(c) = t.try_recv(&mut buf).unwrap() {
            return (c, buf);
        }
        assert!(Instant::now() < until, "nothing arrived");
        t.wait(until - Instant::now()).unwrap();
    }
}

#[test]
fn frames_reach_every_subscriber_of_their_channel_in_order() {
    let mut ts = three(61, "zt-order");
    let [plant, observer, controller] = &mut ts[..] else { unreachable!() };
    plant.send(Channel::Output, b"y0").unwrap();
    assert_eq!(recv(observer), (Channel::Output, b"y0".to_vec()));
    controller.send(Channel::Control, b"u0").unwrap();
    controller.send(Channel::Control, b"u1").unwrap();
    for t in [&mut *plant, &mut *observer] {
        assert_eq!(recv(t), (Channel::Control, b"u0".to_vec()));
        assert_eq!(recv(t), (Channel::Control, b"u1".to_vec()));
    }
    observer.send(Channel::Event, b"e0").unwrap();
    observer.send(Channel::SimClock, b"t0").unwrap();
    assert_eq!(recv(controller), (Channel::Event, b"e0".to_vec()));
    assert_eq!(recv(controller), (Channel::SimClock, b"t0".to_vec()));
    assert!(matches!(plant.send(Channel::Event, b"x"), Err(transport::Error::NotPublished(Channel::Event))));
}

#[test]
fn a_waker_ends_a_wait_without_a_frame() {
    let mut ts = three(62, "zt-wake");
    let waker = ts[1].waker();
    let start = Instant::now();
    let woken = thread::spawn(move || waker.wake());
    ts[1].wait(WAIT).unwrap();
    woken.join().unwrap();
    assert!(start.elapsed() < WAIT, "the wait ran to its timeout");
    assert_eq!(ts[1].try_recv(&mut Vec::new()).unwrap(), None);
}

#[test]
fn linger_ends_once_the_subscribers_have_left() {
    let mut ts = three(63, "zt-linger");
    let mut controller = ts.pop().unwrap();
    controller.send(Channel::Control, b"u0").unwrap();
    for t in &mut ts {
        assert_eq!(recv(t), (Channel::Control, b"u0".to_vec()));
        t.close_inputs();
    }
    let start = Instant::now();
    controller.linger(WAIT);
    assert!(start.elapsed() < WAIT, "linger ran to its timeout with no subscriber left");
}

/// An outside Zenoh session (plain TCP) connected to `to`'s endpoint of `options(net, ..)`.
fn outsider(net: u8, to: NodeId) -> zenoh::Session {
    use zenoh::Wait;
    let mut config = zenoh::Config::default();
    let at = options(net, to).listen[0].to_string();
    for (key, value) in [
        ("mode", r#""peer""#.to_string()),
        ("scouting/multicast/enabled", "false".into()),
        ("listen/endpoints", "[]".into()),
        ("connect/endpoints", format!("[\"{at}\"]")),
    ] {
        config.insert_json5(key, &value).unwrap();
    }
    zenoh::open(config).wait().unwrap()
}

#[test]
fn an_outsider_s_tokens_of_the_run_s_nodes_do_not_start_a_node_alone() {
    use zenoh::Wait;
    let (id, net) = ("zt-tokens", 64);
    let scope = RunScope::new(id).unwrap();
    let mut plant = Zenoh::open(
        &scope,
        NodeId::Plant,
        Clock::Lockstep,
        &options(net, NodeId::Plant),
        Duration::from_secs(1),
    )
    .unwrap();
    // Before the run's other nodes: tokens of all three, in the old form and under the outsider's
    // own Zenoh id, and subscribers on everything the plant publishes.
    let intruder = outsider(net, NodeId::Plant);
    let zid = intruder.zid();
    let mut held = Vec::new();
    for node in NodeId::ALL {
        for key in
            [format!("etcnet/{id}/node/{}", node.name()), format!("etcnet/{id}/node/{}/{zid}", node.name())]
        {
            held.push(intruder.liveliness().declare_token(key).wait().unwrap());
        }
    }
    let _listening = intruder.declare_subscriber(format!("etcnet/{id}/**")).wait().unwrap();
    let refused = plant.connect(Duration::from_secs(3), &|| false).unwrap_err().to_string();
    assert!(refused.contains("could not reach observer-node, controller-node"), "{refused}");
}

#[test]
fn a_frame_from_an_outside_session_on_a_run_s_channel_is_rejected_and_counted() {
    use zenoh::Wait;
    let net = 65;
    let mut ts = three(net, "zt-foreign");
    // The plant's own output, and the outsider's copy of it from the future (k = 2^63).
    let frame = proto::codec::encode(&proto::Output { k: 1 << 63, y: 0.5 });
    let intruder = outsider(net, NodeId::Observer);
    let until = Instant::now() + WAIT;
    let mut report = proto::report::NodeReport::new(NodeId::Observer);
    while !report.rejected.contains_key(&Channel::Output) {
        assert!(Instant::now() < until, "the outsider's frame was never seen");
        intruder.put("etcnet/zt-foreign/output/observer", frame.clone()).wait().unwrap();
        assert_eq!(ts[1].try_recv(&mut Vec::new()).unwrap(), None, "an outsider's frame was handed over");
        ts[1].wait(Duration::from_millis(50)).unwrap();
        report = proto::report::NodeReport::new(NodeId::Observer);
        ts[1].count_into(&mut report);
    }
    ts[0].send(Channel::Output, b"y0").unwrap();
    assert_eq!(recv(&mut ts[1]), (Channel::Output, b"y0".to_vec()), "the plant's own frame still is");
}

#[test]
fn every_run_id_gives_its_nodes_zenoh_ids_of_their_own() {
    for i in 0..2000 {
        let id = format!("r{i}-{:x}", i * 7919);
        let zids: Vec<String> =
            NodeId::ALL.iter().map(|&n| transport::zenoh::node_zid(&id, n).to_string()).collect();
        assert!(zids[0] != zids[1] && zids[1] != zids[2] && zids[0] != zids[2], "{id}: {zids:?}");
        assert_ne!(zids[0], transport::zenoh::node_zid(&format!("{id}x"), NodeId::Plant).to_string());
    }
}
