//! The three nodes over Zenoh, tested by spawning the real processes: on loopback, and each in
//! its own network namespace (`--hosts netns`, or made here with `launch::netns` for nodes
//! started by hand). Namespaces need root (CI runs as root); elsewhere those tests print why
//! they cannot run and pass without running.

use crate::common::{
    Live, both, etcnet, namespaces_of, namespaces_or_skip, pid_alive, scenario, sim_trace_bytes,
    stderr_lines, tmp,
};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use launch::netns::{self, Hosts};
use proto::report::NodeReport;
use proto::{NodeId, Scenario};

/// `etcnet run --transport zenoh` with `args`, its trace and summary in files tagged `tag`.
fn run(tag: &str, args: &[&str]) -> (Output, PathBuf, serde_json::Value) {
    let (trace, summary) = (tmp(&format!("{tag}.csv")), tmp(&format!("{tag}.json")));
    let child = etcnet()
        .args(["run", "--transport", "zenoh"])
        .args(args)
        .arg("--trace")
        .arg(&trace)
        .arg("--summary")
        .arg(&summary)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id();
    let out = child.wait_with_output().unwrap();
    assert_eq!(namespaces_of(pid), Vec::<String>::new(), "{tag}: namespaces left behind");
    let j = std::fs::read(&summary).map(|b| serde_json::from_slice(&b).unwrap()).unwrap_or_default();
    (out, trace, j)
}

fn assert_no_shared_memory(run_id: &str) {
    let scope = transport::RunScope::new(run_id).unwrap();
    assert_eq!(scope.leftovers(), Vec::<PathBuf>::new(), "run {run_id} left files behind");
}

/// (sent frames, received frames) of the link `from -> to` in a summary's `links`.
fn link(links: &serde_json::Value, from: &str, to: &str) -> (u64, u64) {
    let l = links.as_array().unwrap().iter().find(|l| l["from"] == from && l["to"] == to).unwrap();
    (l["sent"]["messages"].as_u64().unwrap(), l["received"]["messages"].as_u64().unwrap())
}

fn assert_equals_the_sim(tag: &str, out: &Output, trace: &Path, j: &serde_json::Value, s: &Scenario) {
    assert!(out.status.success(), "{tag}: {}", both(out));
    // Zenoh's errors about frames still arriving while a node closes its session are left out.
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(!log.lines().any(|l| l.contains(" ERROR ")), "{tag}: a clean run logged an error:\n{log}");
    assert_eq!(std::fs::read(trace).unwrap(), sim_trace_bytes(s), "{tag}: traces differ");
    let events = j["events"].as_u64().unwrap();
    assert!(events > 1 && events < s.steps, "{tag}: {events} events");
    assert_eq!(
        link(&j["links"], "observer", "controller"),
        (events, events),
        "{tag}: event-link frames = events"
    );
    assert_no_shared_memory(j["run_id"].as_str().unwrap());
}

#[test]
fn lockstep_over_zenoh_on_loopback_equals_the_in_process_networked_sim_bit_for_bit() {
    let set = ["steps=600"];
    let (out, trace, j) = run("loopback", &["--set", set[0], "--no-baseline"]);
    assert_equals_the_sim("loopback", &out, &trace, &j, &scenario("paper_kmax", &set));
    assert!(j.get("hosts").is_none(), "no namespaces, no wire counters");
}

#[test]
fn lockstep_across_namespaces_equals_the_sim_and_counts_every_host_on_the_wire() {
    if !namespaces_or_skip("lockstep_across_namespaces") {
        return;
    }
    let set = ["steps=500", "trigger.kmax=4"];
    let (out, trace, j) =
        run("netns", &["--hosts", "netns", "--scenario", "third_order", "--set", set[0], "--set", set[1]]);
    assert_equals_the_sim("netns", &out, &trace, &j, &scenario("third_order", &set));
    // What a node's frames took, as many copies as subscribers (one TCP connection each); both
    // runs have the same ticks.
    let frames_bytes = |run: &serde_json::Value, node: &str| -> u64 {
        let links = run["links"].as_array().unwrap();
        let ticks = if node == "observer" { j["pacing"]["sent"]["bytes"].as_u64().unwrap() } else { 0 };
        links.iter().filter(|l| l["from"] == node).map(|l| l["sent"]["bytes"].as_u64().unwrap()).sum::<u64>()
            + ticks
    };
    for (label, run) in [("event-triggered", &j), ("time-triggered", &j["time_triggered"])] {
        let hosts = run["hosts"].as_array().unwrap_or_else(|| panic!("{label}: no hosts in {run}"));
        assert_eq!(hosts.len(), 3, "{label}");
        for (h, node) in hosts.iter().zip(["plant", "observer", "controller"]) {
            assert_eq!(h["node"], node);
            assert_eq!(h["interface"], "eth0");
            let tx = h["tx_bytes"].as_u64().unwrap();
            // The wire carries every frame the node sent, and TCP/IP and Zenoh around them.
            assert!(tx > frames_bytes(run, node), "{label} {node}: {tx} bytes on the wire");
            assert!(h["rx_packets"].as_u64().unwrap() > 0);
        }
    }
    let w = &j["observer_host_savings"];
    let tx = |run: &serde_json::Value| run["hosts"][1]["tx_bytes"].as_u64().unwrap();
    assert_eq!(w["event_triggered_bytes"].as_u64(), Some(tx(&j)));
    assert_eq!(w["time_triggered_bytes"].as_u64(), Some(tx(&j["time_triggered"])));
    assert_eq!(w["bytes"].as_f64(), Some(1.0 - tx(&j) as f64 / tx(&j["time_triggered"]) as f64));
    // Fewer events, fewer bytes from the observer's host.
    assert!(j["events"].as_u64() < j["time_triggered"]["events"].as_u64());
    assert!(tx(&j) < tx(&j["time_triggered"]), "{}", both(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("on the wire, the observer host sent"), "{stdout}");
    assert!(stdout.contains("10.77.0.2"), "{stdout}");
}

/// A long real-time run across namespaces.
const ACROSS: &[&str] = &[
    "--transport",
    "zenoh",
    "--hosts",
    "netns",
    "--clock",
    "realtime",
    "--period-ms",
    "2",
    "--set",
    "steps=100000",
];

/// Starts a real-time run across namespaces, does `fault` to it, and checks that it ends with
/// `expect` in its log and leaves nothing; its log (none if it could not run).
fn fault_test(test: &str, more: &[&str], fault: impl FnOnce(&Live), expect: &[&str]) -> Option<String> {
    if !namespaces_or_skip(test) {
        return None;
    }
    let live = Live::run(&[ACROSS, more].concat());
    let launcher = live.child.id();
    let pids: Vec<i32> = ["plant", "observer", "controller"].iter().map(|n| live.node_pid(n)).collect();
    assert_eq!(namespaces_of(launcher).len(), 4, "three hosts and the switch");
    fault(&live);
    let (status, stdout, stderr) = live.finish();
    assert_eq!(status.code(), Some(1), "{stderr}");
    for e in expect {
        assert!(stderr.contains(e), "expected `{e}` in:\n{stderr}");
    }
    let error = stderr.lines().skip_while(|l| !l.starts_with("error: ")).collect::<Vec<_>>().join("\n");
    for node in ["plant-node", "observer-node", "controller-node"] {
        assert!(error.contains(node), "the launcher's error names every node: {error}");
    }
    assert!(!stderr.contains("panicked"), "{stderr}");
    for pid in pids {
        assert!(!pid_alive(pid), "node process {pid} outlived the run");
    }
    assert_eq!(namespaces_of(launcher), Vec::<String>::new(), "namespaces left behind");
    let id = stdout.lines().find_map(|l| l.strip_prefix("run ")).and_then(|l| l.split(':').next()).unwrap();
    assert_no_shared_memory(id);
    Some(stderr)
}

#[test]
fn a_node_killed_across_namespaces_is_named_by_its_peers_and_the_launcher() {
    let log = fault_test(
        "a_node_killed_across_namespaces",
        NEVER,
        |live| {
            let pid = live.node_pid("controller");
            nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid), nix::sys::signal::Signal::SIGKILL)
                .unwrap();
        },
        // Its peers see its session end (its TCP connections close with its process), not a
        // deadline pass: they wait 600 s for a frame.
        &[
            "controller-node failed: it was killed by signal 9",
            "observer-node: controller-node ended: its session ended without a last word",
        ],
    );
    // The plant sees it itself, or first hears it in the observer's last word.
    if let Some(log) = log {
        let plant = log.lines().find(|l| l.contains("ERROR plant-node: ")).unwrap_or_else(|| panic!("{log}"));
        assert!(plant.contains("controller-node ended: its session ended without a last word"), "{plant}");
    }
}

/// A peer timeout no run here waits out: only a peer's end seen at once ends a node.
const NEVER: &[&str] = &["--peer-timeout-ms", "600000"];

#[test]
fn a_killed_node_s_peers_over_zenoh_end_at_once_naming_it() {
    let live = Live::run(&[&["--transport", "zenoh", "--set", "steps=100000000"], NEVER].concat());
    let pids: Vec<i32> = ["plant", "observer", "controller"].iter().map(|n| live.node_pid(n)).collect();
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(live.node_pid("observer")),
        nix::sys::signal::Signal::SIGKILL,
    )
    .unwrap();
    let (status, stdout, stderr) = live.finish();
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("error: observer-node failed: it was killed by signal 9"), "{stderr}");
    for peer in ["plant", "controller"] {
        let said = stderr
            .lines()
            .find(|l| l.starts_with(&format!("[{peer}] ")) && l.contains(&format!("ERROR {peer}-node:")));
        let said = said.unwrap_or_else(|| panic!("{peer} said nothing: {stderr}"));
        assert!(said.contains("observer-node ended: its session ended without a last word"), "{said}");
    }
    for pid in pids {
        assert!(!pid_alive(pid), "node process {pid} outlived the run");
    }
    let id = stdout.lines().find_map(|l| l.strip_prefix("run ")).and_then(|l| l.split(':').next()).unwrap();
    assert_no_shared_memory(id);
}

#[test]
fn a_cut_link_is_named_by_the_peers_of_the_host_cut_off() {
    fault_test(
        "a_cut_link",
        &[],
        |live| {
            let ns = namespaces_of(live.child.id()).into_iter().find(|n| n.ends_with("-observer")).unwrap();
            let down =
                Command::new("ip").args(["-n", &ns, "link", "set", netns::IFACE, "down"]).status().unwrap();
            assert!(down.success());
        },
        // The controller names the host cut off; whichever node ends first, the launcher's error
        // gives every node's reason.
        &["controller-node: observer-node is not answering", "within 1.0s"],
    );
}

#[test]
fn ctrl_c_to_the_launcher_removes_its_namespaces() {
    if !namespaces_or_skip("ctrl_c_to_the_launcher") {
        return;
    }
    let live = Live::run(ACROSS);
    let launcher = live.child.id();
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(launcher as i32), nix::sys::signal::Signal::SIGINT)
        .unwrap();
    let (status, _, stderr) = live.finish();
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("interrupted (SIGINT)"), "{stderr}");
    // Each node ended on its own, saying so, rather than being killed.
    for node in ["plant", "observer", "controller"] {
        assert!(
            stderr.lines().any(|l| l.starts_with(&format!("[{node}] ")) && l.contains("stopped by a signal")),
            "{node}: {stderr}"
        );
    }
    assert!(!stderr.contains("killed by signal"), "{stderr}");
    assert_eq!(namespaces_of(launcher), Vec::<String>::new());
}

/// A node started by hand in `hosts`: `ip netns exec <its namespace> etcnet node ...`.
fn node_by_hand(
    hosts: &Hosts,
    node: NodeId,
    run_id: &str,
    set: &[&str],
    dir: &Path,
) -> (Child, mpsc::Receiver<String>) {
    let i = NodeId::ALL.iter().position(|&n| n == node).unwrap();
    let mut cmd = Command::new("ip");
    cmd.args(["netns", "exec", &hosts.namespace(node), env!("CARGO_BIN_EXE_etcnet"), "node", node.name()])
        .args(["--run-id", run_id, "--transport", "zenoh", "--listen", &netns::endpoint(node)]);
    for &earlier in &NodeId::ALL[..i] {
        cmd.args(["--connect", &netns::endpoint(earlier)]);
    }
    for s in set {
        cmd.args(["--set", s]);
    }
    let mut child = cmd.arg("--out").arg(dir).env("RUST_LOG", "info").stderr(Stdio::piped()).spawn().unwrap();
    let rx = stderr_lines(&mut child);
    (child, rx)
}

/// Waits (bounded) for a line containing `text` in `lines`.
fn wait_line(lines: &mpsc::Receiver<String>, text: &str) {
    let until = Instant::now() + Duration::from_secs(30);
    loop {
        match lines.recv_timeout(until.saturating_duration_since(Instant::now())) {
            Ok(l) if l.contains(text) => return,
            Ok(_) => {}
            Err(_) => panic!("no `{text}` in time"),
        }
    }
}

#[test]
fn nodes_started_by_hand_on_three_hosts_in_reverse_order_equal_the_sim() {
    if !namespaces_or_skip("nodes_started_by_hand") {
        return;
    }
    let id = format!("r{}-hand", std::process::id());
    let hosts = Hosts::create(&id).unwrap();
    let dir = tmp("hand");
    std::fs::create_dir_all(&dir).unwrap();
    let set = ["steps=400"];
    // The controller first, the plant last: each waits for the peers started after it.
    let mut nodes = Vec::new();
    for node in [NodeId::Controller, NodeId::Observer, NodeId::Plant] {
        let (child, lines) = node_by_hand(&hosts, node, &id, &set, &dir);
        wait_line(&lines, &format!("{} node open, waiting for its peers", node.name()));
        nodes.push((node, child, lines));
    }
    for (node, child, lines) in &mut nodes {
        let status = child.wait().unwrap();
        let log: Vec<String> = lines.try_iter().collect();
        assert!(status.success(), "{node}: {status}\n{}", log.join("\n"));
    }
    let mut trace = Vec::new();
    let s = scenario("paper", &set);
    let records: Vec<_> = launch::stream::Streams::open(&dir).unwrap().collect();
    sim::trace::write(&mut trace, s.n, &records).unwrap();
    assert_eq!(trace, sim_trace_bytes(&s));
    drop(hosts);
    assert_eq!(netns::leftovers(&id), Vec::<String>::new());
}

#[test]
fn a_connect_endpoint_that_never_answers_is_named_within_the_connect_timeout() {
    let out = etcnet()
        .args(["node", "controller", "--run-id", &format!("z{}", std::process::id()), "--transport", "zenoh"])
        .args(["--connect", "tcp/127.0.0.1:9", "--connect-timeout-ms", "1500"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", both(&out));
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(log.contains("could not reach plant-node, observer-node within 1.5s"), "{log}");
    assert!(log.contains("nothing answered at tcp/127.0.0.1:9"), "{log}");
}

#[test]
fn bad_zenoh_flags_are_input_errors() {
    for (args, expect) in [
        (vec!["run", "--hosts", "netns"], "--hosts netns needs --transport zenoh"),
        (vec!["run", "--transport", "zenoh", "--wait", "busy-poll"], "--wait is for --transport iceoryx2"),
        (
            vec!["node", "plant", "--run-id", "x", "--transport", "zenoh", "--wait", "adaptive"],
            "--wait is for --transport iceoryx2",
        ),
        (
            vec!["node", "plant", "--run-id", "x", "--transport", "zenoh", "--listen", "udp/1.2.3.4:5"],
            "only tcp/<host>:<port>",
        ),
        (
            vec!["node", "plant", "--run-id", "x", "--transport", "zenoh", "--connect", "tcp/1.2.3.4"],
            "expected tcp/<host>:<port>",
        ),
        (vec!["node", "plant", "--run-id", "x", "--listen", "tcp/1.2.3.4:5"], "need --transport zenoh"),
        (
            vec![
                "node",
                "plant",
                "--run-id",
                "x",
                "--transport",
                "zenoh",
                "--zenoh-config",
                "/nonexistent.json5",
            ],
            "/nonexistent.json5",
        ),
        (vec!["run", "--tls"], "--tls needs --transport zenoh"),
        (vec!["node", "plant", "--run-id", "x", "--transport", "zenoh", "--tls-ca", "ca.pem"], "--tls-cert"),
        (
            vec!["node", "plant", "--run-id", "x", "--transport", "zenoh", "--listen", "tls/127.0.0.1:5"],
            "needs --tls-ca",
        ),
        (
            vec![
                "node",
                "plant",
                "--run-id",
                "x",
                "--transport",
                "zenoh",
                "--tls-ca",
                "/no/ca.pem",
                "--tls-cert",
                "c",
                "--tls-key",
                "k",
            ],
            "/no/ca.pem",
        ),
    ] {
        let out = etcnet().args(&args).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", both(&out));
        assert!(String::from_utf8_lossy(&out.stderr).contains(expect), "{args:?}: {}", both(&out));
    }
}

#[test]
fn without_the_rights_to_make_namespaces_the_run_is_refused_with_exit_2() {
    // Without rights the run is tried as it is; as root (where namespaces can be made), as
    // nobody: `ip netns add` is then refused as it is for any user.
    let mut cmd = match crate::common::is_root() {
        false => etcnet(),
        true if !namespaces_or_skip("without_the_rights") => return,
        true => {
            let mut c = Command::new("setpriv");
            c.args(["--reuid=65534", "--regid=65534", "--clear-groups", env!("CARGO_BIN_EXE_etcnet")]);
            c
        }
    };
    let out = cmd
        .args(["run", "--transport", "zenoh", "--hosts", "netns"])
        .current_dir(std::env::temp_dir())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", both(&out));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("cannot make network namespaces"),
        "{}",
        both(&out)
    );
}

/// `N` loopback ports free now, below the kernel's ephemeral range (32768 and up here): a port
/// the kernel hands out (`bind` to port 0) can be taken as the source port of any outgoing
/// connection, another test's included, between this call and the node's own bind.
/// Each call has ports of its own, so that tests running at once do not take the same ones.
fn free_ports<const N: usize>() -> [u16; N] {
    static HANDED: std::sync::Mutex<u16> = std::sync::Mutex::new(0);
    let mut handed = HANDED.lock().unwrap();
    let base = 20000 + (std::process::id() % 1000) as u16 * 12 + *handed;
    let free: Vec<u16> =
        (base..32768).filter(|&p| std::net::TcpListener::bind(("127.0.0.1", p)).is_ok()).take(N).collect();
    let free: [u16; N] = free.try_into().expect("free loopback ports below 32768");
    *handed = free[N - 1] + 1 - (base - *handed);
    free
}

/// `etcnet node NODE` over Zenoh with mutual TLS on loopback, the credentials of `name` in `certs`.
fn tls_node(
    node: NodeId,
    name: &str,
    certs: &Path,
    run_id: &str,
    listen: u16,
    connect: &[u16],
    dir: &Path,
) -> (Child, mpsc::Receiver<String>) {
    let file = |f: String| certs.join(f).to_string_lossy().into_owned();
    let mut cmd = etcnet();
    cmd.args(["node", node.name(), "--run-id", run_id, "--transport", "zenoh", "--set", "steps=400"])
        .args(["--listen", &format!("tls/127.0.0.1:{listen}"), "--connect-timeout-ms", "5000"])
        .args([
            "--tls-ca",
            &file("ca.pem".into()),
            "--tls-cert",
            &file(format!("{name}.pem")),
            "--tls-key",
            &file(format!("{name}.key")),
        ]);
    for p in connect {
        cmd.args(["--connect", &format!("tls/127.0.0.1:{p}")]);
    }
    let mut child = cmd.arg("--out").arg(dir).env("RUST_LOG", "info").stderr(Stdio::piped()).spawn().unwrap();
    let rx = stderr_lines(&mut child);
    (child, rx)
}

#[test]
fn lockstep_over_zenoh_with_tls_equals_the_sim_and_leaves_no_credentials() {
    let set = ["steps=600"];
    let (out, trace, j) = run("tls", &["--tls", "--set", set[0], "--no-baseline"]);
    assert_equals_the_sim("tls", &out, &trace, &j, &scenario("paper_kmax", &set));
    let files =
        transport::iox2::runtime_dir().unwrap().join(format!("{}.run", j["run_id"].as_str().unwrap()));
    assert!(!files.exists(), "the run's directory (and its keys) is removed: {}", files.display());
}

/// What a TLS run on loopback by hand gave, a second controller (the intruder) started first.
struct Intruded {
    /// Each node of the run: its status and log.
    ends: Vec<(NodeId, std::process::ExitStatus, String)>,
    /// Whether the nodes' rows are the sim's, bit for bit, and the plant took one control a step.
    as_the_sim: bool,
    intruder: (std::process::ExitStatus, Vec<String>),
}

impl Intruded {
    fn logs(&self) -> String {
        self.ends.iter().map(|(n, s, l)| format!("== {n}: {s}\n{l}")).collect::<Vec<_>>().join("\n")
    }
}

/// The run's nodes with their credentials, and the intruder, a controller, with another
/// authority's for the same address beside the run's three nodes, or with the run's own
/// (`credentials` true) in the run's controller's place: the two would share one Zenoh id.
fn tls_run_with_an_intruder(credentials: bool) -> Intruded {
    let dir = tmp("tls-hand");
    let (ours, theirs) = (dir.join("ours"), dir.join("theirs"));
    let certs = |out: &Path, hosts: &[&str]| {
        let o = etcnet().arg("certs").arg("--out").arg(out).args(hosts).output().unwrap();
        assert!(o.status.success(), "{}", both(&o));
    };
    certs(&ours, &["plant=127.0.0.1", "observer=127.0.0.1", "controller=127.0.0.1"]);
    // Another authority's certificate for the same address: valid, but not the run's. The run's
    // authority's certificate is no secret: the intruder trusts it, so that only the nodes'
    // check of the intruder's certificate (mutual TLS) keeps it out.
    certs(&theirs, &["controller=127.0.0.1"]);
    std::fs::copy(ours.join("ca.pem"), theirs.join("ca.pem")).unwrap();
    let id = format!("z{}-tls{}", std::process::id(), u8::from(credentials));
    let [plant, observer, controller, intruder] = free_ports::<4>();
    std::fs::create_dir_all(dir.join("intruder")).unwrap();
    // The intruder first: a second controller, retrying the plant and the observer all along.
    let intruder_certs = if credentials { &ours } else { &theirs };
    let (mut bad, bad_lines) = tls_node(
        NodeId::Controller,
        "controller",
        intruder_certs,
        &id,
        intruder,
        &[plant, observer],
        &dir.join("intruder"),
    );
    wait_line(&bad_lines, "controller node open, waiting for its peers");
    let mut nodes = Vec::new();
    for (node, listen, connect) in [
        (NodeId::Plant, plant, vec![]),
        (NodeId::Observer, observer, vec![plant]),
        (NodeId::Controller, controller, vec![plant, observer]),
    ] {
        if credentials && node == NodeId::Controller {
            continue;
        }
        nodes.push((node, tls_node(node, node.name(), &ours, &id, listen, &connect, &dir)));
    }
    // Every node's status and log, so that a failure shows all three sides.
    let ends: Vec<(NodeId, std::process::ExitStatus, String)> = nodes
        .iter_mut()
        .map(|(node, (child, lines))| {
            (*node, child.wait().unwrap(), lines.iter().collect::<Vec<_>>().join("\n"))
        })
        .collect();
    let s = scenario("paper", &["steps=400"]);
    let as_the_sim = !credentials && ends.iter().all(|(_, status, _)| status.success()) && {
        let report = |n: NodeId| {
            NodeReport::from_bytes(&std::fs::read(dir.join(format!("{}.report", n.name()))).unwrap()).unwrap()
        };
        let mut trace = Vec::new();
        let records: Vec<_> = launch::stream::Streams::open(&dir).unwrap().collect();
        sim::trace::write(&mut trace, s.n, &records).unwrap();
        let controls = report(NodeId::Plant).received.get(&proto::Channel::Control).map_or(0, |c| c.messages);
        trace == sim_trace_bytes(&s) && controls == s.steps
    };
    // Kept out, the intruder gives up on its own (its connect timeout); let in, it is ended here.
    if credentials {
        let _ = bad.kill();
    }
    let status = bad.wait().unwrap();
    let log: Vec<String> = bad_lines.try_iter().collect();
    let _ = std::fs::remove_dir_all(&dir);
    Intruded { ends, as_the_sim, intruder: (status, log) }
}

#[test]
fn with_tls_a_peer_without_the_runs_credentials_cannot_get_in_and_the_run_goes_on() {
    let run = tls_run_with_an_intruder(false);
    for (node, status, _) in &run.ends {
        assert!(status.success(), "{node}: {status}\n{}", run.logs());
    }
    assert!(run.as_the_sim, "the intruder changed the run:\n{}", run.logs());
    let (status, log) = &run.intruder;
    assert_eq!(status.code(), Some(1), "{}", log.join("\n"));
    assert!(
        log.iter().any(|l| l.contains("could not reach plant-node, observer-node")),
        "{}",
        log.join("\n")
    );
}

/// What TLS does not promise: whoever holds the run's credentials is one of the run. An
/// intruder with them in the controller's place is taken for it, and the run goes on with it
/// to its end.
#[test]
fn with_tls_a_peer_with_the_runs_own_credentials_gets_in() {
    let run = tls_run_with_an_intruder(true);
    let (_, log) = &run.intruder;
    let got_in = log.iter().any(|l| l.contains("controller node connected to plant and observer"));
    assert!(got_in, "it did not get in: {}\nthe run:\n{}", log.join("\n"), run.logs());
    for (node, status, _) in &run.ends {
        assert!(status.success(), "{node} did not run to its end with the intruder: {}", run.logs());
    }
}

#[test]
fn with_tls_a_tcp_endpoint_is_refused() {
    let dir = tmp("tls-tcp");
    let o = etcnet().arg("certs").arg("--out").arg(&dir).arg("plant=127.0.0.1").output().unwrap();
    assert!(o.status.success(), "{}", both(&o));
    let file = |f: &str| dir.join(f).to_string_lossy().into_owned();
    let [port] = free_ports::<1>();
    for flag in ["--listen", "--connect"] {
        let out = etcnet()
            .args(["node", "plant", "--run-id", "tls-tcp", "--transport", "zenoh"])
            .args([
                "--tls-ca",
                &file("ca.pem"),
                "--tls-cert",
                &file("plant.pem"),
                "--tls-key",
                &file("plant.key"),
            ])
            .args([flag, &format!("tcp/127.0.0.1:{port}")])
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{flag}: {}", both(&out));
        assert!(
            String::from_utf8_lossy(&out.stderr).contains("with TLS every endpoint must be tls/"),
            "{flag}: {}",
            both(&out)
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn real_time_across_namespaces_with_a_link_one_and_two_periods_late_tracks() {
    if !namespaces_or_skip("real_time_across_namespaces_late") {
        return;
    }
    for channel in ["event", "control", "output"] {
        for periods in [1, 2] {
            let tag = format!("netns-late-{channel}-{periods}");
            let delay = format!("link.{channel}.delay_ms={}", 10 * periods);
            let args = [
                "--hosts",
                "netns",
                "--clock",
                "realtime",
                "--period-ms",
                "10",
                "--scenario",
                "paper_watch",
                "--no-baseline",
                "--set",
                "steps=400",
                "--set",
                &delay,
            ];
            let (out, _, j) = run(&tag, &args);
            assert!(out.status.success(), "{tag}: {}", both(&out));
            // docs/DELAY.md: about 0.003 without delay; diverged within 220 steps before.
            let mste = j["mste"].as_f64().unwrap();
            assert!(mste < 0.05, "{tag}: MSTE {mste}: {}", both(&out));
        }
    }
}

/// The run's `--connect` endpoints and id, from the line a Zenoh run prints as it starts
/// (`run <id> is live over Zenoh: ... --connect tcp/... --connect tcp/...`).
fn live_over_zenoh(lines: &mpsc::Receiver<String>, seen: &mut Vec<String>) -> (String, Vec<String>) {
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        let line = lines
            .recv_timeout(until.saturating_duration_since(Instant::now()))
            .unwrap_or_else(|_| panic!("no `is live over Zenoh` line: {seen:#?}"));
        seen.push(line.clone());
        if let Some(rest) = line.split_once("is live over Zenoh: ").map(|(_, r)| r) {
            let words: Vec<&str> = rest.split_whitespace().collect();
            let after = |flag: &str| -> Vec<String> {
                words
                    .windows(2)
                    .filter(|w| w[0] == flag)
                    .map(|w| w[1].trim_end_matches('`').to_string())
                    .collect()
            };
            return (after("--run-id").remove(0), after("--connect"));
        }
    }
}

#[test]
fn an_outside_subscriber_that_stops_reading_cannot_stall_the_run() {
    // A real-time run whose every step sends a 352-byte event; `etcnet topic echo` over plain TCP
    // attaches to the observer, the event's publisher, takes a frame and is stopped (SIGSTOP):
    // its TCP window closes, Zenoh's queue to it fills, and its lease runs out mid-run.
    let set = ["steps=8000", "trigger.mode=time", "link.bound=3"];
    let mut run = etcnet()
        .args(["run", "--transport", "zenoh", "--clock", "realtime", "--period-ms", "2", "--no-baseline"])
        .args(set.iter().flat_map(|s| ["--set", s]))
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let lines = stderr_lines(&mut run);
    let mut seen = Vec::new();
    let (id, endpoints) = live_over_zenoh(&lines, &mut seen);
    let mut echo = etcnet()
        .args(["topic", "echo", "event", "--run-id", &id, "--connect", &endpoints[1]])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut frames = std::io::BufRead::lines(std::io::BufReader::new(echo.stdout.take().unwrap()));
    assert!(frames.any(|l| l.unwrap().starts_with("event k=")), "the outsider got no event");
    let stopped = nix::unistd::Pid::from_raw(echo.id() as i32);
    nix::sys::signal::kill(stopped, nix::sys::signal::Signal::SIGSTOP).unwrap();
    let status = run.wait().unwrap();
    seen.extend(lines.iter());
    let _ = echo.kill();
    echo.wait().unwrap();
    let log = seen.join("\n");
    assert!(status.success(), "the run did not end well with a stopped outsider:\n{log}");
    assert!(!log.contains("is not answering") && !log.contains(" ended: "), "{log}");
    assert_no_shared_memory(&id);
}
