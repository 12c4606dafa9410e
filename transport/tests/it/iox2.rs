//! Integration tests of the iceoryx2 backend's ports. Every test uses its own run id (tag + pid),
//! so tests running in parallel, and several `cargo test` runs, are isolated from each other.

use std::os::unix::process::ExitStatusExt;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use transport::iox2::{
    Counters, Error, Ports, QUEUE_DEPTH, RunScope, SEND_TIMEOUT, Wait, max_run_id_len, quiet_iceoryx_logs,
    runtime_dir,
};

const PEER_TIMEOUT: Duration = Duration::from_secs(10);
const RECV_TIMEOUT: Duration = Duration::from_secs(5);
/// Selects the role of a re-executed test binary: `<role>:<run id>`.
const CHILD_ENV: &str = "TRANSPORT_TEST_CHILD";

/// A fresh scope `<tag>-<pid>`, with leftovers of an earlier crashed run removed.
fn scope(tag: &str) -> RunScope {
    quiet_iceoryx_logs();
    let scope = RunScope::new(&format!("{tag}-{}", std::process::id())).unwrap();
    scope.cleanup().unwrap();
    scope
}

fn frame(len: usize, seed: u8) -> Vec<u8> {
    (0..len).map(|i| (i as u8).wrapping_mul(31).wrapping_add(seed)).collect()
}

#[test]
fn frames_arrive_byte_identical_and_counters_agree() {
    for (tag, wait) in [("rt-b", Wait::Blocking), ("rt-p", Wait::BusyPoll)] {
        let scope = scope(tag);
        let t = Ports::open(&scope, "node").unwrap();
        let mut publisher = t.publisher("output", 4096).unwrap();
        let mut subscriber = t.subscriber("output", 4096, wait).unwrap();
        publisher.wait_for_subscribers(1, PEER_TIMEOUT).unwrap();

        let lengths = [0, 1, 7, 64, 255, 1000, 4095, 4096];
        for (i, &len) in lengths.iter().enumerate() {
            let sent = frame(len, i as u8);
            publisher.send(&sent).unwrap();
            let got = subscriber.recv_timeout(RECV_TIMEOUT).unwrap();
            assert_eq!(got.as_deref(), Some(&sent[..]), "{wait:?}, frame {i}");
        }
        assert_eq!(subscriber.try_recv().unwrap(), None);

        let expected =
            Counters { messages: lengths.len() as u64, bytes: lengths.iter().sum::<usize>() as u64 };
        assert_eq!(publisher.counters(), expected);
        assert_eq!(subscriber.counters(), expected);
        drop((publisher, subscriber, t));
        scope.cleanup().unwrap();
    }
}

#[test]
fn recv_timeout_returns_none_after_the_timeout() {
    for (tag, wait) in [("to-b", Wait::Blocking), ("to-p", Wait::BusyPoll)] {
        let scope = scope(tag);
        let t = Ports::open(&scope, "node").unwrap();
        let mut publisher = t.publisher("event", 64).unwrap();
        let mut subscriber = t.subscriber("event", 64, wait).unwrap();
        publisher.wait_for_subscribers(1, PEER_TIMEOUT).unwrap();
        subscriber.wait_for_publisher(PEER_TIMEOUT).unwrap();
        assert_eq!(subscriber.publishers(), 1);

        let timeout = Duration::from_millis(200);
        let start = Instant::now();
        assert_eq!(subscriber.recv_timeout(timeout).unwrap(), None, "{wait:?}");
        let elapsed = start.elapsed();
        // A lower bound only: how long past its timeout a loaded machine lets it return is a
        // measurement, not a property.
        assert!(elapsed >= timeout, "{wait:?}: returned early after {elapsed:?}");
        assert_eq!(subscriber.counters(), Counters::default());
        drop((publisher, subscriber, t));
        scope.cleanup().unwrap();
    }
}

#[test]
fn blocked_receiver_is_woken_by_a_sender_in_another_thread() {
    let scope = scope("wake");
    let t = Ports::open(&scope, "receiver").unwrap();
    let mut subscriber = t.subscriber("clock", 64, Wait::Blocking).unwrap();
    let sender_scope = scope.clone();
    let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
    let sender = std::thread::spawn(move || {
        let t = Ports::open(&sender_scope, "sender").unwrap();
        let mut publisher = t.publisher("clock", 64).unwrap();
        publisher.wait_for_subscribers(1, PEER_TIMEOUT).unwrap();
        publisher.send(b"tick").unwrap();
        // Keep the publisher (which owns the frame's memory) until the frame was taken.
        done_rx.recv().unwrap();
    });
    // Woken by the frame: the timeout is only a guard against a hang.
    let got = subscriber.recv_timeout(Duration::from_secs(60)).unwrap();
    done_tx.send(()).unwrap();
    sender.join().unwrap();
    assert_eq!(got.as_deref(), Some(&b"tick"[..]), "woken by the frame, not by the timeout");
    drop((subscriber, t));
    scope.cleanup().unwrap();
}

#[test]
fn runs_with_different_ids_do_not_cross_talk() {
    let scopes = [scope("iso-a"), scope("iso-b")];
    let transports = scopes.each_ref().map(|s| Ports::open(s, "node").unwrap());
    let mut publishers = transports.each_ref().map(|t| t.publisher("output", 64).unwrap());
    let mut subscribers = transports.each_ref().map(|t| t.subscriber("output", 64, Wait::Blocking).unwrap());

    for (i, publisher) in publishers.iter_mut().enumerate() {
        publisher.wait_for_subscribers(1, PEER_TIMEOUT).unwrap();
        // Each run sees exactly its own subscriber, not the other run's.
        match publisher.wait_for_subscribers(2, Duration::from_millis(100)) {
            Err(Error::PeersMissing { have: 1, want: 2, .. }) => {}
            other => panic!("run {i}: expected PeersMissing(have 1, want 2), got {other:?}"),
        }
        publisher.send(format!("from run {i}").as_bytes()).unwrap();
    }
    for (i, subscriber) in subscribers.iter_mut().enumerate() {
        let got = subscriber.recv_timeout(RECV_TIMEOUT).unwrap();
        assert_eq!(got, Some(format!("from run {i}").into_bytes()));
        assert_eq!(subscriber.recv_timeout(Duration::from_millis(50)).unwrap(), None);
        assert_eq!(subscriber.counters().messages, 1);
    }
    drop((publishers, subscribers, transports));
    for s in &scopes {
        s.cleanup().unwrap();
    }
}

#[test]
fn cleanup_removes_all_leftovers() {
    let scope = scope("clean");
    let t = Ports::open(&scope, "node").unwrap();
    let mut publisher = t.publisher("output", 64).unwrap();
    let mut subscriber = t.subscriber("output", 64, Wait::Blocking).unwrap();
    publisher.wait_for_subscribers(1, PEER_TIMEOUT).unwrap();
    publisher.send(b"x").unwrap();
    assert!(subscriber.recv_timeout(RECV_TIMEOUT).unwrap().is_some());

    let alive = scope.leftovers();
    assert!(alive.iter().any(|p| p.starts_with("/dev/shm")), "{alive:#?}");
    assert!(alive.contains(&scope.root_path()), "{alive:#?}");

    drop((publisher, subscriber, t));
    let left = scope.leftovers();
    assert!(!left.is_empty(), "iceoryx2 leaves its global segment and directories");
    assert_eq!(scope.cleanup().unwrap(), left.len());
    assert_eq!(scope.leftovers(), Vec::<std::path::PathBuf>::new());
    assert_eq!(scope.cleanup().unwrap(), 0, "cleanup is idempotent");
}

#[test]
fn cleanup_after_a_simulated_crash() {
    let scope = scope("crash");
    let t = Ports::open(&scope, "node").unwrap();
    let mut publisher = t.publisher("output", 64).unwrap();
    let subscriber = t.subscriber("output", 64, Wait::Blocking).unwrap();
    publisher.wait_for_subscribers(1, PEER_TIMEOUT).unwrap();
    publisher.send(b"x").unwrap();
    // Leak everything, as if the process had been killed: nothing gets cleaned up by drop.
    std::mem::forget((publisher, subscriber, t));

    let left = scope.leftovers();
    for suffix in [".data", ".connection", ".dynamic", ".event_mgmt"] {
        assert!(left.iter().any(|p| p.to_string_lossy().ends_with(suffix)), "no {suffix} file in {left:#?}");
    }
    assert_eq!(scope.cleanup().unwrap(), left.len());
    assert!(scope.leftovers().is_empty());
}

#[test]
fn oversized_frames_are_errors() {
    let scope = scope("big");
    let t = Ports::open(&scope, "node").unwrap();
    let mut publisher = t.publisher("control", 8).unwrap();
    let mut subscriber = t.subscriber("control", 8, Wait::BusyPoll).unwrap();
    let mut small_subscriber = t.subscriber("control", 4, Wait::BusyPoll).unwrap();
    publisher.wait_for_subscribers(2, PEER_TIMEOUT).unwrap();

    match publisher.send(&[0; 9]) {
        Err(Error::FrameTooLong { len: 9, max_len: 8, service }) => {
            assert_eq!(service, "etcnet/control")
        }
        other => panic!("expected FrameTooLong, got {other:?}"),
    }
    assert_eq!(publisher.counters(), Counters::default());
    publisher.send(&[7; 8]).unwrap();
    assert_eq!(publisher.counters(), Counters { messages: 1, bytes: 8 });

    assert_eq!(subscriber.recv_timeout(RECV_TIMEOUT).unwrap(), Some(vec![7; 8]));
    assert_eq!(subscriber.try_recv().unwrap(), None, "the oversized frame was never sent");
    // A subscriber with a smaller limit rejects the frame instead of passing it on.
    assert!(matches!(small_subscriber.try_recv(), Err(Error::FrameTooLong { len: 8, max_len: 4, .. })));
    assert_eq!(small_subscriber.counters(), Counters::default());
    drop((publisher, subscriber, small_subscriber, t));
    scope.cleanup().unwrap();
}

#[test]
fn full_queue_blocks_the_sender_then_errors_without_losing_queued_frames() {
    let scope = scope("full");
    let t = Ports::open(&scope, "node").unwrap();
    let mut publisher = t.publisher("output", 8).unwrap();
    let mut subscriber = t.subscriber("output", 8, Wait::Blocking).unwrap();
    publisher.wait_for_subscribers(1, PEER_TIMEOUT).unwrap();

    for i in 0..QUEUE_DEPTH {
        publisher.send(&(i as u64).to_le_bytes()).unwrap();
    }
    let start = Instant::now();
    assert!(matches!(publisher.send(b"one more"), Err(Error::SubscriberStalled { .. })));
    assert!(start.elapsed() >= SEND_TIMEOUT, "gave up after {:?}", start.elapsed());
    assert_eq!(publisher.counters().messages, QUEUE_DEPTH as u64);

    for i in 0..QUEUE_DEPTH {
        let got = subscriber.try_recv().unwrap();
        assert_eq!(got, Some((i as u64).to_le_bytes().to_vec()), "frame {i}");
    }
    assert_eq!(subscriber.try_recv().unwrap(), None);
    drop((publisher, subscriber, t));
    scope.cleanup().unwrap();
}

#[test]
fn run_ids_are_validated() {
    let max = max_run_id_len(&runtime_dir().unwrap());
    for bad in ["", "a/b", "a b", "ä", "../x", &"x".repeat(max + 1)] {
        match RunScope::new(bad) {
            Err(e @ Error::BadRunId { .. }) => {
                assert!(e.to_string().contains(&format!("{bad:?}")), "{e}")
            }
            other => panic!("{bad:?}: expected BadRunId, got {other:?}"),
        }
    }
    // The longest id must still fit the listener socket path (sun_path, 108 bytes).
    let longest = format!("{:L<max$}", format!("long-{}-", std::process::id()));
    assert_eq!(longest.len(), max);
    let scope = RunScope::new(&longest).unwrap();
    scope.cleanup().unwrap();
    let t = Ports::open(&scope, "node").unwrap();
    let mut publisher = t.publisher("output", 8).unwrap();
    let mut subscriber = t.subscriber("output", 8, Wait::Blocking).unwrap();
    publisher.wait_for_subscribers(1, PEER_TIMEOUT).unwrap();
    publisher.send(b"fits").unwrap();
    assert_eq!(subscriber.recv_timeout(RECV_TIMEOUT).unwrap(), Some(b"fits".to_vec()));
    drop((publisher, subscriber, t));
    scope.cleanup().unwrap();
}

#[test]
fn waiting_for_a_missing_publisher_times_out() {
    let scope = scope("nopub");
    let t = Ports::open(&scope, "node").unwrap();
    let mut subscriber = t.subscriber("output", 8, Wait::Blocking).unwrap();
    let err = subscriber.wait_for_publisher(Duration::from_millis(100)).unwrap_err();
    assert!(matches!(err, Error::PeersMissing { have: 0, want: 1, .. }), "{err:?}");
    assert!(err.to_string().contains("etcnet/output"), "{err}");
    drop((subscriber, t));
    scope.cleanup().unwrap();
}

/// Re-executes this test binary, running only [`child_process`] in role `role`.
fn spawn_child(role: &str, scope: &RunScope) -> Child {
    Command::new(std::env::current_exe().unwrap())
        .args(["--ignored", "--exact", "iox2::child_process", "--nocapture", "--test-threads=1"])
        .env(CHILD_ENV, format!("{role}:{}", scope.run_id()))
        .stdout(Stdio::null()) // the harness chatter; panics go to stderr
        .spawn()
        .unwrap()
}

/// Not a test of its own: the body of the child processes spawned by [`spawn_child`], which
/// runs it with `--ignored --exact` and `TRANSPORT_TEST_CHILD` set. Ignored, so that a normal
/// run does not count it as a pass; run by hand without that variable it fails.
#[test]
#[ignore = "the body of spawn_child's processes, run by them"]
fn child_process() {
    let spec = std::env::var(CHILD_ENV)
        .unwrap_or_else(|_| panic!("run only by spawn_child, with {CHILD_ENV}=ROLE:RUN_ID"));
    quiet_iceoryx_logs();
    let (role, run_id) = spec.split_once(':').unwrap();
    let scope = RunScope::new(run_id).unwrap();
    let t = Ports::open(&scope, role).unwrap();
    match role {
        // Answers every ping with the reversed frame, busy-polling.
        "pong" => {
            let mut pings = t.subscriber("ping", 256, Wait::BusyPoll).unwrap();
            let mut pongs = t.publisher("pong", 256).unwrap();
            pongs.wait_for_subscribers(1, PEER_TIMEOUT).unwrap();
            pings.wait_for_publisher(PEER_TIMEOUT).unwrap();
            for _ in 0..100 {
                let mut frame = pings.recv_timeout(RECV_TIMEOUT).unwrap().expect("ping");
                frame.reverse();
                pongs.send(&frame).unwrap();
            }
            assert_eq!(pings.counters(), pongs.counters());
        }
        // Holds a subscriber until it gets killed (bounded, in case the parent dies).
        "hold" => {
            let mut subscriber = t.subscriber("output", 8, Wait::Blocking).unwrap();
            let start = Instant::now();
            while start.elapsed() < Duration::from_secs(30) {
                let _ = subscriber.recv_timeout(Duration::from_secs(1)).unwrap();
            }
        }
        other => panic!("unknown child role {other:?}"),
    }
}

#[test]
fn cross_process_ping_pong() {
    let scope = scope("pp");
    let t = Ports::open(&scope, "ping").unwrap();
    let mut pongs = t.subscriber("pong", 256, Wait::Blocking).unwrap();
    let mut pings = t.publisher("ping", 256).unwrap();
    let mut child = spawn_child("pong", &scope);

    pings.wait_for_subscribers(1, PEER_TIMEOUT).unwrap();
    pongs.wait_for_publisher(PEER_TIMEOUT).unwrap();
    for i in 0..100u8 {
        let ping = frame(1 + usize::from(i) * 2, i);
        pings.send(&ping).unwrap();
        let pong = pongs.recv_timeout(RECV_TIMEOUT).unwrap().expect("pong within timeout");
        assert_eq!(pong, ping.iter().rev().copied().collect::<Vec<_>>(), "round {i}");
    }
    assert!(child.wait().unwrap().success(), "child failed");
    assert_eq!(pings.counters(), pongs.counters());
    assert_eq!(pings.counters().messages, 100);

    drop((pings, pongs, t));
    assert!(!scope.leftovers().is_empty());
    scope.cleanup().unwrap();
    assert!(scope.leftovers().is_empty(), "{:#?}", scope.leftovers());
}

#[test]
fn dead_peer_is_noticed_and_cleaned_up() {
    let scope = scope("dead");
    let t = Ports::open(&scope, "parent").unwrap();
    let mut publisher = t.publisher("output", 8).unwrap();
    let mut child = spawn_child("hold", &scope);
    publisher.wait_for_subscribers(1, PEER_TIMEOUT).unwrap();
    publisher.send(b"hello").unwrap();

    // SIGTERM keeps its default effect (nodes do not install iceoryx2's signal handler).
    let pid = child.id().to_string();
    assert!(Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
    let status = child.wait().unwrap(); // reaped: a zombie would still look alive
    assert_eq!(status.signal(), Some(15), "{status:?}");
    assert_eq!(t.dead_peers_cleanup(), 1);
    assert_eq!(t.dead_peers_cleanup(), 0);
    assert!(matches!(
        publisher.wait_for_subscribers(1, Duration::from_millis(100)),
        Err(Error::PeersMissing { have: 0, .. })
    ));
    publisher.send(b"nobody").unwrap();

    drop((publisher, t));
    scope.cleanup().unwrap();
    assert!(scope.leftovers().is_empty());
}

/// Start-up races: a subscriber and a publisher coming up at the same time, each waiting for
/// the other as the nodes do; the first frame must reach the subscriber every time.
#[test]
fn the_first_frame_after_a_simultaneous_start_always_arrives() {
    let second = Duration::from_secs(10);
    for i in 0..100 {
        let scope = scope(&format!("fa{i}"));
        let theirs = scope.clone();
        let subscriber = std::thread::spawn(move || {
            let t = Ports::open(&theirs, "sub").unwrap();
            let mut sub = t.subscriber("x", 64, Wait::Blocking).unwrap();
            sub.wait_for_publisher(second).unwrap();
            sub.recv_timeout(second).unwrap()
        });
        let t = Ports::open(&scope, "pub").unwrap();
        let mut publisher = t.publisher("x", 64).unwrap();
        publisher.wait_for_subscribers(1, second).unwrap();
        assert_eq!(publisher.send(b"first").unwrap(), 1, "start {i}: the frame reached no subscriber");
        let got = subscriber.join().unwrap();
        assert_eq!(got.as_deref(), Some(&b"first"[..]), "start {i}");
        drop((publisher, t));
        scope.cleanup().unwrap();
    }
}
