//! A monitor on a live service is read-only: publishers neither wait for it nor on it.

use std::time::Duration;

use transport::iox2::{
    Error, MONITOR_DEPTH, Monitor, Ports, QUEUE_DEPTH, RunScope, ServiceSettings, Wait, quiet_iceoryx_logs,
};

const LONG: Duration = Duration::from_secs(10);

#[test]
fn a_monitor_is_not_a_peer_and_a_full_monitor_never_holds_a_publisher_up() {
    quiet_iceoryx_logs();
    let scope = RunScope::new(&format!("mon-{}", std::process::id())).unwrap();
    scope.cleanup().unwrap();
    let mut ports = Ports::open(&scope, "plant-node").unwrap();
    ports.set_service_settings(ServiceSettings::RUN);
    // A publisher that waited on a full queue would fail after this long: every send below
    // must succeed although the monitor takes nothing.
    ports.set_send_timeout(Duration::from_millis(20));
    let mut publisher = ports.publisher("output", 64).unwrap();
    let mut monitor = Monitor::attach(&scope, "output", LONG, &|| false).unwrap();
    assert_eq!(monitor.service(), "etcnet/output");

    let short = Duration::from_millis(50);
    match publisher.wait_for_subscribers(1, short) {
        Err(Error::PeersMissing { have: 0, want: 1, .. }) => {}
        other => panic!("a monitor was taken for a peer: {other:?}"),
    }
    let mut peer_ports = Ports::open(&scope, "observer-node").unwrap();
    peer_ports.set_service_settings(ServiceSettings::RUN);
    let mut peer = peer_ports.subscriber("output", 64, Wait::Blocking).unwrap();
    publisher.wait_for_subscribers(1, LONG).unwrap();
    assert_eq!(publisher.subscribers(), 1);

    let frames = 3 * MONITOR_DEPTH as u16;
    for i in 0..frames {
        publisher.send(&i.to_le_bytes()).unwrap();
        assert_eq!(peer.recv_timeout(LONG).unwrap(), Some(i.to_le_bytes().to_vec()));
    }
    let kept: Vec<Vec<u8>> = std::iter::from_fn(|| monitor.try_recv().unwrap()).collect();
    let newest: Vec<Vec<u8>> =
        (frames - MONITOR_DEPTH as u16..frames).map(|i| i.to_le_bytes().to_vec()).collect();
    assert_eq!(kept, newest, "the monitor's full queue dropped its oldest frames: it holds the newest");
    publisher.send(&frames.to_le_bytes()).unwrap();
    let again = monitor.recv_timeout(LONG).unwrap();
    assert_eq!(again, Some(frames.to_le_bytes().to_vec()), "once drained, it gets frames again");

    // Nor does a peer that takes nothing hold the run's publisher up: its queue drops its
    // oldest frame (the peer is noticed by what it owes, within the peer timeout).
    for i in 0..=QUEUE_DEPTH {
        publisher.send(&[i as u8]).unwrap();
    }
    assert_eq!(peer.try_recv().unwrap(), Some(vec![1]), "the oldest frame (0) was dropped for the newest");

    assert_eq!(monitor.publishers(), 1);
    drop(publisher);
    assert_eq!(monitor.publishers(), 0, "the monitor sees the run's publisher leave");
    drop((monitor, peer, peer_ports, ports));
    scope.cleanup().unwrap();
    assert!(scope.leftovers().is_empty());
}

#[test]
fn a_monitor_waits_for_the_service_and_gives_up_naming_it() {
    quiet_iceoryx_logs();
    let scope = RunScope::new(&format!("mon0-{}", std::process::id())).unwrap();
    scope.cleanup().unwrap();
    let err = Monitor::attach(&scope, "event", Duration::from_millis(30), &|| false).unwrap_err();
    let text = err.to_string();
    assert!(text.contains("etcnet/event") && text.contains("publishers"), "{text}");
    assert!(matches!(Monitor::attach(&scope, "event", LONG, &|| true), Err(Error::Stopped)));
    scope.cleanup().unwrap();
}
