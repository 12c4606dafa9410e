//! `etcnet run --loops M`: the fleet as processes (three a loop, over iceoryx2, or Zenoh on
//! loopback or across namespaces, the arbiter in the launcher). In lock-step every loop's trace
//! is `etcnet fleet`'s bit for bit, under both protocols and both overflows, on a medium that
//! drops or delays; a node killed in one loop ends the whole fleet naming loop and node, and
//! leaves nothing behind (processes, shared memory, namespaces); bad combinations exit 2 naming
//! the flag or key. In real time the medium is a bus of so many frames a second, and the loops'
//! clocks are checked. Across namespaces the loops spread over `--host-count` hosts, and a kill
//! or a cut host link names the loop, its nodes and their hosts; `--record` and `--tls` work per
//! loop. Namespaces need root; elsewhere those tests say why and pass without running.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

#[cfg(feature = "zenoh")]
use crate::common::namespaces_or_skip;
use crate::common::{etcnet, namespaces_of, stderr_lines, tmp};
use proto::Override;
use sim::fleet::{self, Vary};

const VARY: &str = "plant.x0.0=uniform(-0.3,0.3)";

/// The fleet id `etcnet run --loops` prints first.
fn fleet_id(stdout: &str) -> String {
    let line = stdout
        .lines()
        .find(|l| l.starts_with("fleet r"))
        .unwrap_or_else(|| panic!("no fleet id in {stdout}"));
    line.split_whitespace().nth(1).unwrap().to_string()
}

fn assert_nothing_left(fleet: &str, loops: usize) {
    for i in 0..loops {
        let id = launch::fleet::loop_run_id(fleet, i);
        let scope = transport::RunScope::new(&id).unwrap();
        assert_eq!(scope.leftovers(), Vec::<PathBuf>::new(), "loop {i} (run {id}) left shared memory behind");
    }
}

/// `etcnet run --loops LOOPS --scenario SCENARIO --seed 7 ARGS` with `set` (300 steps) and
/// `vary`: every loop's trace is `etcnet fleet`'s of the same loops bit for bit, and so are its
/// events, MSTE and medium counts in `--summary` (returned); the medium dropped or delayed
/// frames; the fleet left nothing behind.
fn assert_equals_the_in_process_fleet(
    tag: &str,
    loops: usize,
    scenario: &str,
    medium: &[&str],
    vary: &[&str],
    args: &[&str],
) -> serde_json::Value {
    let (trace, summary) = (tmp(&format!("{tag}.csv")), tmp(&format!("{tag}.json")));
    let mut set = vec!["steps=300"];
    set.extend(medium);
    let mut cmd = etcnet();
    cmd.args(["run", "--loops", &loops.to_string(), "--scenario", scenario, "--seed", "7"]).args(args);
    // Lock-step results do not depend on the peer timeout; a long one spares a loaded machine's
    // slow start. A fleet's go comes once every node has subscribed to it, not once every node
    // has connected to its peers, so the loop's first peers to connect wait for the last within
    // this timeout: in CI a controller over Zenoh was still connecting after 10 s (a stalled
    // handshake waits out Zenoh's open timeout, 10 s).
    cmd.args(["--peer-timeout-ms", "30000"]);
    for s in &set {
        cmd.args(["--set", s]);
    }
    for v in vary {
        cmd.args(["--vary", v]);
    }
    let child = cmd
        .arg("--trace")
        .arg(&trace)
        .arg("--summary")
        .arg(&summary)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let launcher = child.id();
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{tag}: {stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert_nothing_left(&fleet_id(&stdout), loops);
    assert_eq!(namespaces_of(launcher), Vec::<String>::new(), "{tag}: namespaces left behind");

    let o: Vec<Override> = set.iter().map(|s| s.parse().unwrap()).collect();
    let vary: Vec<Vary> = vary.iter().map(|v| v.parse().unwrap()).collect();
    let scenarios = fleet::loops(scenario, &o, &vary, loops, 7).unwrap().scenarios;
    let results = fleet::run(&scenarios, &scenarios[0].medium, true, |_| {}, &AtomicBool::new(false))
        .expect("not stopped");
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    let mut squeezed = 0;
    for (i, r) in results.iter().enumerate() {
        let mut want = Vec::new();
        sim::trace::write(&mut want, scenarios[i].n, &r.records).unwrap();
        let file = trace.with_file_name(format!("{tag}-l{i}.csv"));
        assert!(std::fs::read(&file).unwrap() == want, "{tag}: loop {i}'s trace differs from etcnet fleet's");
        let line = &json["per_loop"][i];
        assert_eq!(line["events"], r.figures.events, "{tag} loop {i}");
        assert_eq!(line["mste"].as_f64().unwrap().to_bits(), r.figures.mste.to_bits(), "{tag} loop {i}");
        assert_eq!(line["medium"], serde_json::to_value(r.medium).unwrap(), "{tag} loop {i}");
        squeezed += r.medium.dropped + r.medium.delayed;
    }
    assert!(squeezed > 0, "{tag}: the medium must drop or delay frames for the test to mean anything");
    json
}

#[test]
fn every_loop_of_the_process_fleet_is_the_in_process_fleet_bit_for_bit() {
    // The last: loops of different lengths (a loop that has ended claims nothing).
    for (scenario, medium, steps) in [
        ("paper_kmax", ["medium.capacity=2", "medium.protocol=round_robin", "medium.overflow=drop"], None),
        ("paper_kmax", ["medium.capacity=2", "medium.protocol=priority", "medium.overflow=drop"], None),
        ("paper_watch", ["medium.capacity=2", "medium.protocol=priority", "medium.overflow=delay"], None),
        ("paper_kmax", ["medium.capacity=1", "medium.protocol=round_robin", "medium.overflow=delay"], None),
        (
            "paper_kmax",
            ["medium.capacity=1", "medium.protocol=priority", "medium.overflow=delay"],
            Some("steps=list(100,300,180,240)"),
        ),
    ] {
        let tag = format!("{scenario}-{}{}", medium.join("-"), if steps.is_some() { "-steps" } else { "" });
        let mut vary = vec![VARY];
        vary.extend(steps);
        let json = assert_equals_the_in_process_fleet(&tag, 4, scenario, &medium, &vary, &[]);
        assert!(json.get("hosts").is_none(), "{tag}: one host, no wire counters");
    }
}

#[cfg(feature = "zenoh")]
#[test]
fn over_zenoh_on_loopback_every_loop_is_the_in_process_fleet_bit_for_bit() {
    for medium in [
        ["medium.capacity=1", "medium.protocol=round_robin", "medium.overflow=drop"],
        ["medium.capacity=1", "medium.protocol=priority", "medium.overflow=delay"],
    ] {
        let tag = format!("zenoh-{}", medium.join("-"));
        let json = assert_equals_the_in_process_fleet(
            &tag,
            3,
            "paper_kmax",
            &medium,
            &[VARY],
            &["--transport", "zenoh"],
        );
        assert!(json.get("hosts").is_none(), "{tag}: loopback, no wire counters");
    }
}

#[cfg(feature = "zenoh")]
#[test]
fn across_namespaces_every_loop_is_the_in_process_fleet_and_each_host_counts_the_loops_links() {
    if !namespaces_or_skip("across_namespaces_every_loop_is_the_in_process_fleet") {
        return;
    }
    let medium = ["medium.capacity=1", "medium.protocol=priority", "medium.overflow=drop"];
    let args = ["--transport", "zenoh", "--hosts", "netns"];
    let json = assert_equals_the_in_process_fleet(
        "netns",
        3,
        "paper_kmax",
        &medium,
        &[VARY, "steps=list(300,200,250)"],
        &args,
    );
    let hosts = json["hosts"].as_array().unwrap_or_else(|| panic!("no hosts in {json}"));
    assert_eq!(hosts.len(), 3, "{json}");
    for (h, node) in hosts.iter().zip(["plant", "observer", "controller"]) {
        assert_eq!((h["node"].as_str(), h["interface"].as_str()), (Some(node), Some("eth0")), "{json}");
        // In lock-step every loop's node of this role sends at least one packet a step (the
        // plant its output, the observer its tick, the controller its control), all from this
        // one host: 300 + 200 + 250 steps.
        let packets = h["tx_packets"].as_u64().unwrap();
        assert!(packets >= 750, "{node} host: {packets} packets, fewer than its loops' 750 steps");
    }
}

#[test]
fn thirty_six_processes_begin_together_and_equal_the_in_process_fleet() {
    // Start-up of 36 processes on a loaded machine takes longer than the 1 s peer timeout: the
    // fleet's go holds every node until all are connected, so that none times out on step 0.
    let summary = tmp("twelve.json");
    let set = ["steps=100", "medium.capacity=4"];
    let mut cmd = etcnet();
    cmd.args(["run", "--loops", "12", "--scenario", "paper_kmax", "--vary", VARY, "--seed", "2"]);
    for s in set {
        cmd.args(["--set", s]);
    }
    let out = cmd.arg("--summary").arg(&summary).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert_nothing_left(&fleet_id(&stdout), 12);
    let o: Vec<Override> = set.iter().map(|s| s.parse().unwrap()).collect();
    let scenarios = fleet::loops("paper_kmax", &o, &[VARY.parse().unwrap()], 12, 2).unwrap().scenarios;
    let results = fleet::run(&scenarios, &scenarios[0].medium, false, |_| {}, &AtomicBool::new(false))
        .expect("not stopped");
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    let want = fleet::summary::FleetSummary::of(&results);
    assert_eq!(json["per_loop"], serde_json::to_value(&want.per_loop).unwrap());
    assert!(want.medium.dropped > 0, "the medium must drop frames for the test to mean anything");
}

/// The pids of the launcher's node processes, with their command lines.
fn nodes(launcher: u32) -> Vec<(i32, String)> {
    let children = std::fs::read_to_string(format!("/proc/{launcher}/task/{launcher}/children")).unwrap();
    children
        .split_whitespace()
        .map(|p| {
            let cmd = std::fs::read(format!("/proc/{p}/cmdline")).unwrap_or_default();
            (p.parse().unwrap(), String::from_utf8_lossy(&cmd).replace('\0', " "))
        })
        .collect()
}

/// Starts `etcnet run --loops 4 ARGS` (a medium of capacity 2, long), kills loop `i`'s `node`
/// once all 12 nodes are connected, and checks that the fleet ends within 30 s, exit 1, naming
/// loop and node (and, on namespaced hosts, `host`: where the node ran), its row marked, with no
/// process, shared memory or namespace left. The peer timeout is one no run here waits out: the
/// kill is seen at once, and a loaded machine's slow first steps end nothing (with the default
/// second, twelve debug Zenoh nodes on five hosts once missed step 0 in CI).
fn kill_one_node(args: &[&str], i: usize, node: &str, host: Option<&str>) {
    let mut child = etcnet()
        .args([
            "run",
            "--loops",
            "4",
            "--scenario",
            "paper_kmax",
            "--set",
            "steps=1000000",
            "--set",
            "medium.capacity=2",
            "--peer-timeout-ms",
            "600000",
        ])
        .args(args)
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let launcher = child.id();
    let lines = stderr_lines(&mut child);
    let mut seen = until_said(&lines, "node connected", 12);
    let nodes = nodes(launcher);
    assert_eq!(nodes.len(), 12, "{nodes:?}");
    let (victim, _) = nodes
        .iter()
        .find(|(_, cmd)| cmd.contains(&format!("node {node} ")) && cmd.contains(&format!("-l{i} ")))
        .unwrap_or_else(|| panic!("no {node} of loop {i} among {nodes:?}"));
    assert!(
        Command::new("kill").args(["-9", &victim.to_string()]).status().unwrap().success(),
        "{node} of loop {i} had ended before its kill: {seen:#?}"
    );
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(start.elapsed() < Duration::from_secs(30), "the fleet did not end within 30 s of the kill");
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut stdout = String::new();
    std::io::Read::read_to_string(child.stdout.as_mut().unwrap(), &mut stdout).unwrap();
    seen.extend(lines.iter());
    let stderr = seen.join("\n");
    assert_eq!(status.code(), Some(1), "{stderr}");
    let named = format!("{node}-node failed: it was killed by signal 9");
    let error = stderr.lines().find(|l| l.starts_with("error: ")).unwrap_or_else(|| panic!("{stderr}"));
    assert!(error.starts_with(&format!("error: loop {i} (run ")) && error.contains(&named), "{stderr}");
    if let Some(host) = host {
        assert!(error.contains(&format!("{node} on host {host}")), "the host named: {error}");
    }
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(
        stdout.lines().any(|l| l.starts_with(&format!("{i} ")) && l.ends_with("ended early")),
        "loop {i}'s row says it ended early: {stdout}"
    );
    for (pid, cmd) in &nodes {
        assert!(std::fs::metadata(format!("/proc/{pid}")).is_err(), "{cmd} outlived the fleet");
    }
    assert_nothing_left(&fleet_id(&stdout), 4);
    assert_eq!(namespaces_of(launcher), Vec::<String>::new(), "namespaces left behind");
}

#[test]
fn a_node_killed_in_one_loop_ends_the_fleet_naming_loop_and_node_and_leaves_nothing() {
    kill_one_node(&[], 2, "observer", None);
}

#[cfg(feature = "zenoh")]
#[test]
fn a_node_killed_in_a_fleet_across_namespaces_ends_it_naming_loop_and_node_and_leaves_nothing() {
    if !namespaces_or_skip("a_node_killed_in_a_fleet_across_namespaces") {
        return;
    }
    // On five hosts loop 1's plant is on host 3 (3i mod 5).
    kill_one_node(
        &["--transport", "zenoh", "--hosts", "netns", "--host-count", "5"],
        1,
        "plant",
        Some("h3 (10.77.0.4)"),
    );
}

#[test]
fn bad_combinations_exit_2_naming_the_flag_or_key() {
    for (args, named) in [
        (&["--loops", "0"][..], "--loops"),
        (&["--loops", "65"][..], "--loops"),
        (
            &[
                "--loops",
                "2",
                "--clock",
                "realtime",
                "--set",
                "medium.capacity=3",
                "--set",
                "medium.protocol=priority",
            ][..],
            "medium.protocol",
        ),
        (
            &["--loops", "2", "--clock", "realtime", "--set", "medium.capacity=3", "--transport", "zenoh"][..],
            "--transport zenoh",
        ),
        (&["--loops", "2", "--hosts", "netns"][..], "--hosts netns needs --transport zenoh"),
        (&["--loops", "2", "--host-count", "2"][..], "--host-count needs --hosts netns"),
        (&["--host-count", "2"][..], "--loops"),
        (&["--loops", "2", "--plots", "figures"][..], "--plots"),
        (&["--loops", "2", "--set", "medium.capacity=0"][..], "medium.capacity"),
        (&["--loops", "2", "--vary", "medium.capacity=list(1,2)"][..], "medium.capacity"),
        (&["--loops", "2", "--vary", "plant.x0.0=gauss(0,1)"][..], "gauss"),
        (&["--vary", VARY][..], "--loops"),
    ] {
        assert_refused(args, named);
    }
}

fn assert_refused(args: &[&str], named: &str) {
    let out = etcnet().arg("run").args(args).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
    assert!(stderr.contains(named), "{args:?}: expected `{named}` in {stderr}");
}

#[cfg(feature = "zenoh")]
#[test]
fn a_host_count_out_of_range_or_a_rate_for_one_host_exits_2_naming_the_flag() {
    // Refused before any namespace is made (so also without root).
    let netns = ["--loops", "2", "--transport", "zenoh", "--hosts", "netns"];
    for (extra, named) in [
        (&["--host-count", "0"][..], "--host-count must be in [1, 6]"),
        (&["--host-count", "7"][..], "--host-count must be in [1, 6]"),
        (&["--link-rate", "observer=1mbit"][..], "--link-rate HOST=RATE"),
    ] {
        let args: Vec<&str> = netns.iter().chain(extra).copied().collect();
        assert_refused(&args, named);
    }
}

#[test]
fn in_real_time_every_loop_goes_through_the_bus_and_finds_it_busy() {
    // Three loops of paper_kmax every 4 ms offer about 450 event frames in their 1.6 s (the
    // heartbeat alone: 400); the medium carries 100 a second. The loops sample together, so
    // with drops the same loops may lose for long: a long peer timeout keeps their controllers
    // from taking the starved observers for lost (docs/FLEET.md).
    // How many frames a second the bus carries is the arbiter's `Bus` on instants of its own
    // (`transport::medium::bus` tests, exact); here, that the three processes of each loop go
    // through it: every frame counted once, and frames late. Not timed: a wall-clock bound on
    // the frames delivered holds for a bus that limits nothing as well (timings: BENCHMARKS.md).
    let (capacity, steps, period) = (100.0, 400.0, 0.004);
    for overflow in ["drop", "delay"] {
        let summary = tmp(&format!("realtime-medium-{overflow}.json"));
        let out = etcnet()
            .args([
                "run",
                "--loops",
                "3",
                "--clock",
                "realtime",
                "--period-ms",
                "4",
                "--peer-timeout-ms",
                "3000",
                "--seed",
                "3",
                "--vary",
                VARY,
            ])
            .args([
                "--set",
                "steps=400",
                "--set",
                "medium.capacity=100",
                "--set",
                &format!("medium.overflow={overflow}"),
            ])
            .arg("--summary")
            .arg(&summary)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{overflow}: {stdout}\n{}", String::from_utf8_lossy(&out.stderr));
        assert!(stdout.contains("medium capacity 100 frames/s, first_come"), "{stdout}");
        assert_nothing_left(&fleet_id(&stdout), 3);
        let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
        let count =
            |m: &serde_json::Value, key: &str| m[key].as_u64().unwrap_or_else(|| panic!("no {key} in {m}"));
        for m in json["per_loop"].as_array().unwrap().iter().map(|l| &l["medium"]).chain([&json["medium"]]) {
            assert_eq!(
                count(m, "offered"),
                count(m, "delivered") + count(m, "dropped") + count(m, "held"),
                "{overflow}: {m}"
            );
        }
        let m = &json["medium"];
        // Real time on a shared machine: how many events the loops offer varies with what the
        // scheduler gave them, so the precondition is only that they offer more than the bus
        // carries in their run.
        assert!(
            count(m, "offered") as f64 > capacity * steps * period,
            "{overflow}: the loops offer more than it carries in their run: {m}"
        );
        // Offered more than it carries, the bus was busy for some: dropped, or held for their
        // slot (of those only the ones past MAX_HELD are dropped); a bus that limits nothing
        // has none.
        if overflow == "drop" {
            assert!(count(m, "dropped") > 0 && count(m, "delayed") == 0, "{overflow}: {m}");
        } else {
            assert!(count(m, "delayed") > 0, "{overflow}: {m}");
        }
    }
}

#[test]
fn a_loop_that_diverges_ends_alone_and_the_others_run_to_their_end() {
    // Loop 1's actor learns 100 times too fast and diverges near step 18; loops 0 and 2 go on.
    // (They are not compared with `etcnet fleet` bit for bit: in process the diverged loop claims
    // nothing from the step after its divergence, as processes its observer, which learns of a
    // controller's divergence only from the data that stops coming, still offers that step's
    // frames, and round robin's turns shift from there.)
    let (set, vary) = (["steps=400", "medium.capacity=2"], "action.gamma_a=list(0.28,30,0.28)");
    let summary = tmp("diverging.json");
    let mut cmd = etcnet();
    // The other loops' observers wait for their grants while the launcher stops the diverged
    // loop's nodes: a peer timeout of 3 s leaves a loaded machine room for that.
    cmd.args([
        "run",
        "--loops",
        "3",
        "--scenario",
        "paper_kmax",
        "--peer-timeout-ms",
        "3000",
        "--vary",
        vary,
    ]);
    for s in set {
        cmd.args(["--set", s]);
    }
    let out = cmd.arg("--summary").arg(&summary).output().unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert_eq!(out.status.code(), Some(1), "a divergence is an error of the run: {stdout}\n{stderr}");
    assert!(stderr.contains("error: loop 1 (run ") && stderr.contains("diverged at step"), "{stderr}");
    assert!(
        !stderr.contains("stopped with its fleet") && !stderr.contains("arbiter"),
        "no other loop was stopped: {stderr}"
    );
    assert_nothing_left(&fleet_id(&stdout), 3);
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    let lines = json["per_loop"].as_array().unwrap();
    assert!(lines[1]["failed"].as_str().is_some_and(|f| f.contains("diverged")), "{}", lines[1]);
    for i in [0, 2] {
        assert!(lines[i].get("failed").is_none(), "loop {i}: {}", lines[i]);
        assert!(lines[i]["mste"].as_f64().unwrap() < 0.1, "loop {i} tracks: {}", lines[i]);
    }
    assert!(json["steps"].as_u64().unwrap() >= 800, "loops 0 and 2 ran their 400 steps: {json}");
}

#[test]
fn in_real_time_a_fleet_node_beyond_the_clock_budget_is_refused_naming_loop_and_node() {
    // Every loop's observer 20 ms behind (the default budget is 1 ms), on a bus: each is refused
    // at its clock check, before the fleet's go; the fleet exits 2 naming a loop and the node.
    let out = etcnet()
        .args(["run", "--loops", "2", "--clock", "realtime", "--period-ms", "4", "--seed", "3"])
        .args(["--vary", VARY, "--set", "steps=200", "--set", "medium.capacity=100"])
        .args(["--clock-offset-ms", "observer=-20"])
        .output()
        .unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert_eq!(out.status.code(), Some(2), "{stdout}\n{stderr}");
    let error = stderr.lines().find(|l| l.starts_with("error: ")).unwrap_or_else(|| panic!("{stderr}"));
    assert!(error.starts_with("error: loop ") && error.contains("observer-node failed"), "{stderr}");
    assert!(
        stderr.contains("the observer's clock is -") && stderr.contains("beyond --clock-budget-ms 1"),
        "{stderr}"
    );
    assert!(!stderr.contains("the controller's clock is"), "the controllers are within: {stderr}");
    assert_nothing_left(&fleet_id(&stdout), 2);
}

#[cfg(feature = "zenoh")]
#[test]
fn on_four_hosts_every_loop_is_the_in_process_fleet_and_each_host_counts_what_it_holds() {
    if !namespaces_or_skip("on_four_hosts_every_loop_is_the_in_process_fleet") {
        return;
    }
    let medium = ["medium.capacity=1", "medium.protocol=round_robin", "medium.overflow=delay"];
    let args = ["--transport", "zenoh", "--hosts", "netns", "--host-count", "4"];
    let steps = [300, 200, 250];
    let json = assert_equals_the_in_process_fleet(
        "four-hosts",
        3,
        "paper_kmax",
        &medium,
        &[VARY, "steps=list(300,200,250)"],
        &args,
    );
    let hosts = json["hosts"].as_array().unwrap_or_else(|| panic!("no hosts in {json}"));
    assert_eq!(hosts.len(), 4, "{json}");
    // Loop i's plant, observer and controller on hosts 3i, 3i + 1, 3i + 2 (mod 4).
    let want: [&[&str]; 4] = [
        &["l0 plant", "l1 observer", "l2 controller"],
        &["l0 observer", "l1 controller"],
        &["l0 controller", "l2 plant"],
        &["l1 plant", "l2 observer"],
    ];
    for (j, (h, held)) in hosts.iter().zip(want).enumerate() {
        assert_eq!(
            (h["host"].as_str(), h["interface"].as_str()),
            (Some(&*format!("h{j}")), Some("eth0")),
            "{h}"
        );
        assert_eq!(h["address"], format!("10.77.0.{}", j + 1), "{h}");
        let holds: Vec<&str> = h["holds"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
        assert_eq!(holds, held, "host h{j}");
        assert!(h.get("node").is_none(), "h{j} holds nodes of several roles: {h}");
        // On three hosts or more every link of a loop crosses hosts: each node held sends at
        // least one packet a step of its loop (the plant its output, the observer its tick, the
        // controller its control) out of this host's eth0.
        let at_least: u64 = held.iter().map(|n| steps[n[1..2].parse::<usize>().unwrap()]).sum();
        let packets = h["tx_packets"].as_u64().unwrap();
        assert!(packets >= at_least, "h{j}: {packets} packets, fewer than its nodes' {at_least} steps");
    }
}

#[cfg(feature = "zenoh")]
#[test]
fn a_cut_host_link_ends_the_fleet_naming_the_loop_its_nodes_and_their_hosts() {
    if !namespaces_or_skip("a_cut_host_link_ends_the_fleet") {
        return;
    }
    // Two loops on two hosts: loop 0's observer and loop 1's plant and controller on h1.
    let mut child = etcnet()
        .args(["run", "--loops", "2", "--scenario", "paper_kmax", "--set", "steps=1000000"])
        .args(["--set", "medium.capacity=1", "--transport", "zenoh", "--hosts", "netns", "--host-count", "2"])
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let launcher = child.id();
    let lines = stderr_lines(&mut child);
    let mut seen = until_said(&lines, "node connected", 6);
    let nodes = nodes(launcher);
    let ns = namespaces_of(launcher).into_iter().find(|n| n.ends_with("-h1")).expect("host h1");
    let down = Command::new("ip").args(["-n", &ns, "link", "set", "eth0", "down"]).status().unwrap();
    assert!(down.success());
    let out = child.wait_with_output().unwrap();
    seen.extend(lines.iter());
    let stderr = seen.join("\n");
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    let error = stderr.lines().find(|l| l.starts_with("error: loop ")).unwrap_or_else(|| panic!("{stderr}"));
    let i: usize = error["error: loop ".len()..].split(' ').next().unwrap().parse().unwrap();
    let on_h1 = if i == 0 { "observer on host h1 (10.77.0.2)" } else { "plant on host h1 (10.77.0.2)" };
    assert!(error.contains(on_h1) && stderr.contains("is not answering"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    for (pid, cmd) in &nodes {
        assert!(std::fs::metadata(format!("/proc/{pid}")).is_err(), "{cmd} outlived the fleet");
    }
    assert_nothing_left(&fleet_id(&String::from_utf8_lossy(&out.stdout)), 2);
    assert_eq!(namespaces_of(launcher), Vec::<String>::new(), "namespaces left behind");
}

#[cfg(feature = "zenoh")]
#[test]
fn with_tls_every_loop_talks_tls_and_is_the_in_process_fleet() {
    let (loops, set) = (2, ["steps=300", "medium.capacity=1"]);
    let summary = tmp("tls.json");
    let mut cmd = etcnet();
    cmd.args(["run", "--loops", "2", "--scenario", "paper_kmax", "--vary", VARY, "--seed", "4"]).args([
        "--transport",
        "zenoh",
        "--tls",
        "--peer-timeout-ms",
        "5000",
    ]);
    for s in set {
        cmd.args(["--set", s]);
    }
    let mut child = cmd
        .arg("--summary")
        .arg(&summary)
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let launcher = child.id();
    let lines = stderr_lines(&mut child);
    // Every node's command line, read while the nodes wait for the fleet's go (each is opened
    // and logs "open" before it connects).
    let mut seen = until_said(&lines, "node open", 3 * loops);
    let nodes = nodes(launcher);
    assert_eq!(nodes.len(), 3 * loops, "{nodes:?}");
    for (_, cmd) in &nodes {
        assert!(
            cmd.contains("--listen tls/")
                && cmd.contains("--tls-cert ")
                && !cmd.contains("--listen tcp/")
                && !cmd.contains("--connect tcp/"),
            "{cmd}"
        );
    }
    let out = child.wait_with_output().unwrap();
    seen.extend(lines.iter());
    assert!(out.status.success(), "{}\n{}", String::from_utf8_lossy(&out.stdout), seen.join("\n"));
    assert_nothing_left(&fleet_id(&String::from_utf8_lossy(&out.stdout)), loops);
    let o: Vec<Override> = set.iter().map(|s| s.parse().unwrap()).collect();
    let scenarios = fleet::loops("paper_kmax", &o, &[VARY.parse().unwrap()], loops, 4).unwrap().scenarios;
    let results = fleet::run(&scenarios, &scenarios[0].medium, false, |_| {}, &AtomicBool::new(false))
        .expect("not stopped");
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    let want = fleet::summary::FleetSummary::of(&results);
    assert_eq!(json["per_loop"], serde_json::to_value(&want.per_loop).unwrap());
    assert!(want.medium.dropped > 0, "the medium must drop frames for the test to mean anything");
}

#[test]
fn with_record_each_loop_has_a_recording_every_node_of_which_replays_identical() {
    let file = tmp("fleet.mcap");
    let out = etcnet()
        .args(["run", "--loops", "2", "--scenario", "paper_kmax", "--vary", VARY, "--seed", "5"])
        .args(["--set", "steps=200", "--set", "medium.capacity=1", "--record"])
        .arg(&file)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{}\n{stderr}", String::from_utf8_lossy(&out.stdout));
    let fleet = fleet_id(&String::from_utf8_lossy(&out.stdout));
    assert!(!file.exists(), "one file a loop, none for the fleet");
    for i in 0..2 {
        let loop_file = file.with_file_name(format!("fleet-l{i}.mcap"));
        let id = launch::fleet::loop_run_id(&fleet, i);
        assert!(stderr.contains(&format!("of run {id} into {}", loop_file.display())), "{stderr}");
        for node in ["plant", "observer", "controller"] {
            let replay = etcnet().arg("replay").arg(&loop_file).args(["--node", node]).output().unwrap();
            let text = String::from_utf8_lossy(&replay.stdout);
            assert!(
                replay.status.success(),
                "loop {i} {node}: {text}{}",
                String::from_utf8_lossy(&replay.stderr)
            );
            let frames: u64 = text
                .lines()
                .find_map(|l| l.strip_prefix("identical: ")?.strip_suffix(" frames"))
                .unwrap_or_else(|| panic!("loop {i} {node}: {text}"))
                .parse()
                .unwrap();
            assert!(frames > 0, "loop {i} {node}: {text}");
        }
    }
    assert_nothing_left(&fleet, 2);
}

#[cfg(feature = "zenoh")]
#[test]
fn on_one_host_every_loop_is_the_in_process_fleet_and_its_links_stay_off_the_wire() {
    if !namespaces_or_skip("on_one_host_every_loop_is_the_in_process_fleet") {
        return;
    }
    // Every node on h0, each on a port of its own: the links ride on the host's loopback.
    let medium = ["medium.capacity=1", "medium.protocol=priority", "medium.overflow=drop"];
    let args = ["--transport", "zenoh", "--hosts", "netns", "--host-count", "1"];
    let json = assert_equals_the_in_process_fleet("one-host", 2, "paper_kmax", &medium, &[VARY], &args);
    let hosts = json["hosts"].as_array().unwrap_or_else(|| panic!("no hosts in {json}"));
    assert_eq!(hosts.len(), 1, "{json}");
    assert_eq!(hosts[0]["holds"].as_array().unwrap().len(), 6, "{json}");
    // In lock-step a link crossing hosts sends a packet every step (600 loop-steps here).
    let packets = hosts[0]["tx_packets"].as_u64().unwrap();
    assert!(packets < 60, "h0's eth0 sent {packets} packets: the loops' links crossed it");
}

/// The launcher's log lines until `nodes` of them say `what` (at most a minute).
fn until_said(lines: &std::sync::mpsc::Receiver<String>, what: &str, nodes: usize) -> Vec<String> {
    let mut seen: Vec<String> = Vec::new();
    let until = Instant::now() + Duration::from_secs(60);
    while seen.iter().filter(|l| l.contains(what)).count() < nodes {
        match lines.recv_timeout(until.saturating_duration_since(Instant::now())) {
            Ok(l) => seen.push(l),
            Err(_) => panic!("not {nodes} lines saying {what:?}: {seen:#?}"),
        }
    }
    seen
}
