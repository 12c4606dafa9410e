//! `etcnet bench`: its pong peer echoes frames byte for byte, and a short bench writes every row
//! (the Zenoh ones too).
//! No timing is asserted: the figures depend on the machine and its load.

use std::process::{Command, Stdio};
use std::time::Duration;

use proto::codec::encode;
use proto::{Control, Event, Output, Tick};
use transport::iox2::Ports;
use transport::{RunScope, Wait};

const T: Duration = Duration::from_secs(10);

#[test]
fn the_pong_peer_echoes_every_frame_byte_identical_and_stops_on_stop() {
    for wait in ["blocking", "busy-poll", "adaptive"] {
        let id = format!("bt{}-{}", std::process::id(), &wait[..2]);
        let scope = RunScope::new(&id).unwrap();
        {
            let t = Ports::open(&scope, "test-ping").unwrap();
            let mut rx = t.subscriber("pong", 4096, Wait::Blocking).unwrap();
            let mut tx = t.publisher("ping", 4096).unwrap();
            let mut child = Command::new(env!("CARGO_BIN_EXE_etcnet"))
                .args(["bench", "--peer", "pong", "--run-id", &id, "--wait", wait])
                .stdin(Stdio::null())
                .spawn()
                .unwrap();
            tx.wait_for_subscribers(1, T).unwrap();
            rx.wait_for_publisher(T).unwrap();
            let frames = [
                encode(&Output { k: 3, y: -0.125 }),
                encode(&Tick { k: u64::MAX, events: 1 }),
                encode(&Control { k: 9, u: f64::MIN_POSITIVE, w_next: 1e300, ack: Some(u64::MAX) }),
                encode(&Event { k: 1, xhat: vec![0.5, -1.5], chi: vec![1e-9, 2.0], model: None }),
                vec![0xff; 4000],
            ];
            for f in &frames {
                tx.send(f).unwrap();
                assert_eq!(&rx.recv_timeout(T).unwrap().expect("an echo"), f);
            }
            tx.send(b"stop").unwrap();
            assert!(child.wait().unwrap().success());
        }
        scope.cleanup().unwrap();
        assert!(scope.leftovers().is_empty());
    }
}

#[test]
fn a_short_bench_writes_every_row() {
    let json = std::env::temp_dir().join(format!("etcnet-bench-{}.json", std::process::id()));
    let out = Command::new(env!("CARGO_BIN_EXE_etcnet"))
        .args(["bench", "--steps", "200", "--rounds", "200", "--repeat", "1", "--no-realtime", "--json"])
        .arg(&json)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let _ = std::fs::remove_file(&json);
    let pp = v["ping_pong"].as_array().unwrap();
    let bytes: Vec<u64> = pp.iter().map(|r| r["bytes"].as_u64().unwrap()).collect();
    assert_eq!(bytes, [24, 20, 41, 64].repeat(3));
    let lock = v["lockstep"].as_array().unwrap();
    assert_eq!(lock.len(), 3);
    for (row, wait) in lock.iter().zip(["blocking", "busy-poll", "adaptive"]) {
        assert_eq!(row["wait"], wait);
        assert_eq!(row["steps"], 200);
        let (step, limit) = (row["step_us"].as_f64().unwrap(), row["transport_limit_us"].as_f64().unwrap());
        assert!(step > 0.0 && limit > 0.0);
        assert!((row["ratio"].as_f64().unwrap() - step / limit).abs() < 1e-9 * step / limit);
    }
    assert_eq!(v["hops"], 3);
    assert!(v["realtime"].as_array().unwrap().is_empty());
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(table.contains("raw ring") && table.contains("busy-poll"), "{table}");
    // Zenoh: ping-pong over Zenoh and plain TCP per place (namespaces only where they can be
    // made, else said why), the lock-step loop over Zenoh per place and over iceoryx2; none in a
    // build without it, which says so.
    let z = &v["zenoh"];
    if !cfg!(feature = "zenoh") {
        assert!(z.is_null(), "{z}");
        assert!(String::from_utf8_lossy(&out.stderr).contains("cargo feature `zenoh`"));
        return;
    }
    let places: &[&str] = if z["no_netns"].is_string() { &["loopback"] } else { &["netns", "loopback"] };
    let hops = z["hops"].as_array().unwrap();
    assert_eq!(hops.len(), places.len() * 2 * 4);
    for h in hops {
        assert!(
            places.contains(&h["hosts"].as_str().unwrap())
                && ["zenoh", "tcp"].contains(&h["stack"].as_str().unwrap())
        );
        assert!(h["one_way_us_p50"].as_f64().unwrap() > 0.0);
        assert!(h["switches_per_round"].as_f64().unwrap() > 0.0 && h["threads"].as_u64().unwrap() >= 1);
    }
    let steps: Vec<(&str, &str)> = z["lockstep"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| (l["transport"].as_str().unwrap(), l["hosts"].as_str().unwrap()))
        .collect();
    let mut want: Vec<(&str, &str)> = places.iter().map(|&p| ("zenoh", p)).collect();
    want.push(("iceoryx2", "one host"));
    assert_eq!(steps, want);
    for l in z["lockstep"].as_array().unwrap() {
        let (step, hops) = (l["step_us"].as_f64().unwrap(), l["hops_us"].as_f64().unwrap());
        assert!((l["ratio"].as_f64().unwrap() - step / hops).abs() < 1e-9 * step / hops);
    }
    if !z["no_netns"].is_string() {
        // Every round trip puts the frame on the wire with its headers: more than the frame.
        for w in z["wire"].as_array().unwrap() {
            assert!(w["bytes_per_round"].as_f64().unwrap() > w["frame_bytes"].as_f64().unwrap(), "{w}");
        }
    }
    assert!(table.contains("raw Zenoh and plain TCP ping-pong"), "{table}");
}
