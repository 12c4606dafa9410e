//! A fleet's nodes started by hand on several hosts, as docs/FLEET.md shows for real machines:
//! each node with `etcnet node ... --medium --medium-connect`, the arbiter with `etcnet arbiter`
//! on one of the hosts, across network namespaces (root); every loop's trace is the in-process
//! fleet's bit for bit.

use std::process::{Child, Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use launch::netns::{self, Hosts};
use proto::{NodeId, Override};
use sim::fleet::{self, Vary};

use crate::common::{assert_nothing_left, namespaces_or_skip, tmp_dir};

/// The children, killed if the test ends before they do.
struct Started(Vec<(String, Child)>);

impl Drop for Started {
    fn drop(&mut self) {
        for (_, c) in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// `etcnet ARGS` in `node`'s host (`ip netns exec`).
fn on(hosts: &Hosts, node: NodeId, args: &[String]) -> Child {
    Command::new("ip")
        .args(["netns", "exec", &hosts.namespace(node), env!("CARGO_BIN_EXE_etcnet")])
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

#[test]
fn a_fleet_started_by_hand_on_three_hosts_is_the_in_process_fleet_loop_by_loop() {
    if !namespaces_or_skip("a_fleet_started_by_hand_on_three_hosts") {
        return;
    }
    // Three hosts, as three machines A, B, C: every plant on A, every observer on B, every
    // controller and the arbiter on C; loop i's nodes listen on port 7447 + i of their host.
    let id = format!("r{}-bh", std::process::id());
    let hosts = Hosts::create(&id).unwrap();
    let (fleet_id, loops, x0) = (format!("{id}-f"), 2, ["0.1", "-0.2"]);
    let common = ["steps=300", "medium.capacity=1", "medium.protocol=priority"];
    let arbiter = format!("tcp/{}:7500", netns::address(NodeId::Controller));
    let set = |extra: &[String]| -> Vec<String> {
        // Lock-step results do not depend on the peer timeout; a long one spares a loaded
        // machine's slow start (fleet_processes.rs, `assert_equals_the_in_process_fleet`).
        let mut v =
            vec!["--scenario".to_string(), "paper_kmax".into(), "--peer-timeout-ms".into(), "30000".into()];
        for s in common.iter().map(|s| s.to_string()).chain(extra.iter().cloned()) {
            v.extend(["--set".to_string(), s]);
        }
        v
    };
    let dir = tmp_dir("by-hand");
    let mut started = Started(Vec::new());
    let mut args = vec!["arbiter".to_string(), "--fleet-id".into(), fleet_id.clone()];
    args.extend(["--loops".to_string(), loops.to_string(), "--listen".into(), arbiter.clone()]);
    args.extend(set(&[]));
    started.0.push(("arbiter".into(), on(&hosts, NodeId::Controller, &args)));
    for (i, x) in x0.iter().enumerate() {
        let endpoint = |n: NodeId| format!("tcp/{}:{}", netns::address(n), 7447 + i);
        for (r, &node) in NodeId::ALL.iter().enumerate() {
            let mut args = vec!["node".to_string(), node.name().into()];
            args.extend(["--run-id".to_string(), launch::fleet::loop_run_id(&fleet_id, i)]);
            args.extend(set(&[format!("plant.x0.0={x}")]));
            args.extend(["--transport".to_string(), "zenoh".into(), "--listen".into(), endpoint(node)]);
            for &earlier in &NodeId::ALL[..r] {
                args.extend(["--connect".to_string(), endpoint(earlier)]);
            }
            args.extend(["--medium".to_string(), "--medium-connect".into(), arbiter.clone()]);
            args.extend(["--out".to_string(), dir.join(format!("l{i}")).to_string_lossy().into_owned()]);
            started.0.push((format!("loop {i} {node}"), on(&hosts, node, &args)));
        }
    }
    let until = Instant::now() + Duration::from_secs(120);
    let mut outputs = Vec::new();
    for (name, child) in std::mem::take(&mut started.0) {
        let mut child = child;
        while child.try_wait().unwrap().is_none() {
            assert!(Instant::now() < until, "{name} did not end within 120 s");
            std::thread::sleep(Duration::from_millis(50));
        }
        let out = child.wait_with_output().unwrap();
        let text =
            format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        assert!(out.status.success(), "{name}: {text}");
        outputs.push(text);
    }
    let granted =
        format!("fleet {fleet_id}: the arbiter at {arbiter} granted 300 steps to each of its 2 loops");
    assert!(outputs[0].contains(&granted), "{}", outputs[0]);

    let o: Vec<Override> = common.iter().map(|s| s.parse().unwrap()).collect();
    let vary: Vec<Vary> = vec!["plant.x0.0=list(0.1,-0.2)".parse().unwrap()];
    let scenarios = fleet::loops("paper_kmax", &o, &vary, loops, 0).unwrap().scenarios;
    let results = fleet::run(&scenarios, &scenarios[0].medium, true, |_| {}, &AtomicBool::new(false))
        .expect("not stopped");
    assert!(
        results.iter().any(|r| r.medium.dropped > 0),
        "the medium must drop frames for the test to mean anything"
    );
    for (i, r) in results.iter().enumerate() {
        let joined: Vec<_> = launch::stream::Streams::open(&dir.join(format!("l{i}"))).unwrap().collect();
        let (mut got, mut want) = (Vec::new(), Vec::new());
        sim::trace::write(&mut got, scenarios[i].n, &joined).unwrap();
        sim::trace::write(&mut want, scenarios[i].n, &r.records).unwrap();
        assert!(got == want, "loop {i}'s trace differs from etcnet fleet's");
        assert_nothing_left(&launch::fleet::loop_run_id(&fleet_id, i));
    }
    drop(hosts);
    assert_eq!(netns::leftovers(&id), Vec::<String>::new());
}

#[test]
fn the_arbiter_refuses_bad_input_naming_the_flag() {
    for (args, named) in [
        (&["--fleet-id", "lab", "--loops", "0"][..], "--loops"),
        (&["--fleet-id", "lab", "--loops", "65"][..], "--loops"),
        (&["--fleet-id", "a/b", "--loops", "2"][..], "--fleet-id"),
        (&["--fleet-id", "lab", "--loops", "2", "--set", "medium.capacity=0"][..], "medium.capacity"),
    ] {
        let out = crate::common::etcnet()
            .arg("arbiter")
            .args(args)
            .args(["--listen", "tcp/127.0.0.1:7500"])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(named), "{args:?}: expected `{named}` in {stderr}");
    }
}
