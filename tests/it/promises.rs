//! Promises of the manual that had no test: what `topic hz` counts, `fleet-sweep`'s files against
//! `etcnet fleet`, the text form of `inspect`, `report`'s exit 1, the signals of `topic`, a second
//! signal to `etcnet run`, and (root, Zenoh) the removal of a killed launcher's namespaces by the
//! next namespaced run.

use std::path::Path;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use proto::Pattern;
use serde_json::Value;
use sim::simulate::simulate;

use crate::common::{
    Live, Stopped, assert_nothing_left, both, etcnet, pid_alive, scenario, state, stderr_lines, tmp,
};

/// Starts node `node` of run `id` by hand on `scenario` with `set`, its report into `dir`, its
/// log into `dir/NODE.log`.
fn node_by_hand(id: &str, node: &str, scenario: &str, set: &[&str], dir: &Path) -> Child {
    let mut cmd = etcnet();
    cmd.args(["node", node, "--run-id", id, "--scenario", scenario, "--out"]).arg(dir);
    for s in set {
        cmd.args(["--set", s]);
    }
    let log = std::fs::File::create(dir.join(format!("{node}.log"))).unwrap();
    cmd.stderr(log).spawn().unwrap()
}

/// Waits (bounded) for `child` to end.
fn ended(child: &mut Child, what: &str) -> std::process::ExitStatus {
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        if Instant::now() > until {
            let _ = child.kill();
            panic!("{what} did not end within 60 s");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The number after `label` in `line` (`... label 12.5 ...`).
fn after(line: &str, label: &str) -> f64 {
    let rest = line.split(label).nth(1).unwrap_or_else(|| panic!("no `{label}` in {line}"));
    rest.split_whitespace().next().unwrap().parse().unwrap_or_else(|e| panic!("{e}: {line}"))
}

// ---- topic hz

/// `topic hz` attached before the run's first frame counts every output frame of a lock-step
/// run started by hand: its windows (each begins with the frame that ended the one before, and
/// the last is printed when the run ends) add up to the run's steps, and each window's rate is
/// its mean gap's inverse, between its shortest and longest gap. Fewer steps than a monitor's
/// queue holds (`transport::iox2::MONITOR_DEPTH`, 256): not one frame can be lost, however late
/// the monitor reads.
#[test]
fn topic_hz_counts_every_frame_of_a_run_in_its_windows() {
    const STEPS: u64 = 250;
    let id = format!("hz{}", std::process::id());
    let set = [&*format!("steps={STEPS}")];
    let dir = tmp("hz-out");
    std::fs::create_dir_all(&dir).unwrap();
    let mut hz = etcnet()
        .args(["topic", "hz", "output", "--run-id", &id, "--window-s", "0.25"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let lines = stderr_lines(&mut hz);
    // The plant makes the output channel, then waits for the observer before its first frame.
    let mut nodes = vec![node_by_hand(&id, "plant", "paper_kmax", &set, &dir)];
    let attached = lines.recv_timeout(Duration::from_secs(60)).expect("topic hz attaches");
    assert_eq!(attached, format!("attached to etcnet/output of run {id}"));
    nodes.extend(["observer", "controller"].map(|n| node_by_hand(&id, n, "paper_kmax", &set, &dir)));
    for (node, child) in ["plant", "observer", "controller"].iter().zip(&mut nodes) {
        let status = ended(child, node);
        let log = std::fs::read_to_string(dir.join(format!("{node}.log"))).unwrap_or_default();
        assert!(status.success(), "{node}: {status}\n{log}");
    }
    let out = hz.wait_with_output().unwrap();
    let stderr: Vec<String> = lines.iter().collect();
    assert!(out.status.success(), "{stderr:?}");
    assert_eq!(
        stderr.last(),
        Some(&format!("{STEPS} frames of etcnet/output (the run's publisher has left)")),
        "{stderr:?}"
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let windows: Vec<&str> = stdout.lines().collect();
    assert!(!windows.is_empty(), "no rate printed");
    let mut counted = 0.0;
    for w in &windows {
        assert!(w.starts_with("output: average rate: "), "{w}");
        let (hz, min, max, sd, frames) =
            (after(w, "rate:"), after(w, "min"), after(w, "max"), after(w, "std dev"), after(w, "window:"));
        // The mean gap (1/hz; hz printed to 0.1 Hz, the gaps to 1 us) lies between the extremes.
        let (shortest, longest) = (1e3 / (hz + 0.05), 1e3 / (hz - 0.05).max(1e-9));
        assert!(frames >= 2.0 && min <= longest + 0.001 && shortest <= max + 0.001, "{w}");
        assert!(sd <= (max - min) / 2.0 + 0.001, "a deviation beyond half the range: {w}");
        counted += frames;
    }
    let shared = windows.len() as f64 - 1.0;
    assert_eq!(counted - shared, STEPS as f64, "the windows' frames, less those two windows share: {stdout}");
    assert_nothing_left(&id);
}

// ---- fleet-sweep

/// `fleet-sweep`'s CSV, row by row, is what `etcnet fleet` gives for the same loops on the same
/// medium (offered, delivered, diverged, median MSTE), against the same fleet unlimited (MSTE
/// alone, events per step, loops carried), and its table and figures show those rows.
#[test]
fn fleet_sweep_writes_what_etcnet_fleet_gives_for_the_same_settings() {
    let dir = crate::common::tmp_dir("fleet-sweep");
    let common = ["--loops", "4", "--set", "steps=400", "--vary", "plant.x0.0=linspace(-0.3,0.3)"];
    let out = etcnet()
        .arg("fleet-sweep")
        .args(common)
        .args(["--scheme", "paper_kmax", "--capacity", "1,2,4", "--protocol", "round-robin,priority"])
        .arg("--out")
        .arg(&dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", both(&out));
    let fleet = |set: &[&str]| -> Value {
        let summary = tmp(&format!("fleet{}.json", set.join("_")));
        let mut cmd = etcnet();
        cmd.args(["fleet", "--scenario", "paper_kmax"]).args(common).arg("--summary").arg(&summary);
        for s in set {
            cmd.args(["--set", s]);
        }
        let o = cmd.output().unwrap();
        assert!(o.status.code().is_some_and(|c| c <= 1), "{set:?}: {}", both(&o));
        serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap()
    };
    let alone = fleet(&[]);
    let mste =
        |v: &Value| v["per_loop"].as_array().unwrap().iter().map(|l| l["mste"].as_f64().unwrap()).collect();
    let alone_mste: Vec<f64> = mste(&alone);
    let mut r = csv::Reader::from_path(dir.join("fleet.csv")).unwrap();
    let rows: Vec<csv::StringRecord> = r.records().map(Result::unwrap).collect();
    assert_eq!(rows.len(), 2 * 3, "one row per protocol and capacity: {rows:?}");
    let mut seen = Vec::new();
    for row in &rows {
        let (protocol, capacity) = (&row[1], &row[2]);
        seen.push(format!("{protocol} {capacity}"));
        let f = fleet(&[&format!("medium.capacity={capacity}"), &format!("medium.protocol={protocol}")]);
        assert_eq!(
            (&f["capacity"], &f["protocol"]),
            (&capacity.parse::<u64>().unwrap().into(), &protocol.into())
        );
        let loops = f["per_loop"].as_array().unwrap();
        let carried = loops
            .iter()
            .zip(&alone_mste)
            .filter(|(l, a)| l["diverged"].is_null() && l["mste"].as_f64().unwrap() <= 2.0 * **a)
            .count();
        let want = [
            "paper_kmax".to_string(),
            protocol.to_string(),
            capacity.to_string(),
            "4".into(),
            carried.to_string(),
            f["diverged"].to_string(),
            f["medium"]["offered"].to_string(),
            f["medium"]["delivered"].to_string(),
            format!("{:.6e}", f["mste"]["median"].as_f64().unwrap()),
            format!("{:.6e}", alone["mste"]["median"].as_f64().unwrap()),
            format!("{:.3}", alone["medium"]["offered"].as_f64().unwrap() / 400.0),
        ];
        assert_eq!(row.iter().collect::<Vec<_>>(), want, "{protocol} {capacity}");
    }
    assert_eq!(
        seen,
        ["round_robin 1", "round_robin 2", "round_robin 4", "priority 1", "priority 2", "priority 4"]
    );
    // Not a sweep that carries every loop everywhere, nor none anywhere.
    let carried: Vec<&str> = rows.iter().map(|r| &r[4]).collect();
    assert!(carried.iter().any(|c| *c != "4") && carried.iter().any(|c| *c != "0"), "{carried:?}");
    // The table: a row per scheme and protocol, a column per capacity, the CSV's counts.
    let table = String::from_utf8_lossy(&out.stdout);
    for protocol in ["round_robin", "priority"] {
        let counts: Vec<&str> = rows.iter().filter(|r| &r[1] == protocol).map(|r| &r[4]).collect();
        let line = table
            .lines()
            .skip_while(|l| !l.starts_with(&format!("{protocol},")))
            .find(|l| l.starts_with("| paper_kmax |"))
            .unwrap_or_else(|| panic!("no {protocol} row in\n{table}"));
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        assert_eq!(&cells[3..6], &counts[..], "{line}");
    }
    let png = std::fs::read(dir.join("fleet.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let svg = std::fs::read_to_string(dir.join("fleet.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>") && svg.contains("paper_kmax"));
    std::fs::remove_dir_all(&dir).unwrap();
}

// ---- inspect, text form

/// The table `inspect` prints holds the recording's numbers: the run's id, scenario and steps,
/// and per link the frames the nodes counted (the run's summary), with the `--json` form's
/// rates, first and last `k` and latencies as printed.
#[test]
fn inspect_prints_the_recordings_numbers() {
    let (file, summary) = (tmp("inspect.mcap"), tmp("inspect.json"));
    let out = etcnet()
        .args(["run", "--set", "steps=200", "--no-baseline", "--record"])
        .arg(&file)
        .arg("--summary")
        .arg(&summary)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", both(&out));
    let summary: Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    let json = etcnet().arg("inspect").arg(&file).arg("--json").output().unwrap();
    assert!(json.status.success(), "{}", both(&json));
    let json: Value = serde_json::from_slice(&json.stdout).unwrap();
    let text = etcnet().arg("inspect").arg(&file).output().unwrap();
    assert!(text.status.success(), "{}", both(&text));
    let text = String::from_utf8_lossy(&text.stdout);
    let id = summary["run_id"].as_str().unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some(&*format!("run {id}: scenario paper_kmax (n = 2, 200 steps), lockstep clock, time real_time"))
    );
    assert!(lines.next().is_some_and(|l| l.starts_with("recorded by: ") && l.contains("--record")), "{text}");
    let span =
        format!("{:.3} s from the first message to the last", json["span_ns"].as_f64().unwrap() * 1e-9);
    assert_eq!(lines.next(), Some(&*format!("nodes: plant, observer, controller; {span}")));
    let rows: Vec<Vec<&str>> =
        text.lines().filter(|l| l.starts_with('/')).map(|l| l.split_whitespace().collect()).collect();
    let topics = json["topics"].as_array().unwrap();
    assert_eq!(rows.len(), topics.len(), "{text}");
    let links = summary["links"].as_array().unwrap();
    assert_eq!(links.len(), 4, "{summary}");
    for link in links {
        let name = format!("/{}/{}", link["channel"].as_str().unwrap(), link["to"].as_str().unwrap());
        let row = rows.iter().find(|r| r[0] == name).unwrap_or_else(|| panic!("no {name} in\n{text}"));
        let t = topics.iter().find(|t| t["topic"] == *name).unwrap();
        let us = |q: &str| format!("{:.1}", t["latency"][q].as_f64().unwrap() / 1e3);
        let want = [
            name.clone(),
            link["sent"]["messages"].to_string(),
            link["received"]["messages"].to_string(),
            link["sent"]["bytes"].to_string(),
            format!("{:.1}", t["rate_hz"].as_f64().unwrap()),
            t["first_k"].to_string(),
            t["last_k"].to_string(),
            us("p50_ns"),
            us("p99_ns"),
            us("max_ns"),
        ];
        assert_eq!(row, &want, "{text}");
        if link["channel"] != "event" {
            assert_eq!((&row[5..7], row[1]), (&["0", "199"][..], "200"), "every step's frame: {text}");
        }
    }
    let events = summary["events"].as_u64().unwrap();
    assert!(rows.iter().any(|r| r[0] == "/event/controller" && r[1] == events.to_string()), "{text}");
    assert!(text.contains("\nscenario (resolved):\n  name = \"paper_kmax\"\n"), "{text}");
}

// ---- report

/// Nodes started by hand whose loop diverges: `report` on their directory prints the table,
/// `FAILED at step K` where the in-process run diverges, and exits 1 naming the failure; its
/// `--summary` has the error too.
#[test]
fn report_on_a_failed_run_exits_1_naming_the_failure() {
    let set = ["steps=800", "action.gamma_a=1.5"];
    let s = scenario("paper_watch", &set);
    let d = simulate(&s, Pattern::Networked).divergence.expect("the in-process run diverges");
    let diverged = format!("diverged at step {}: {} = ", d.k, d.signal);
    let id = format!("failed{}", std::process::id());
    let dir = tmp("failed-out");
    std::fs::create_dir_all(&dir).unwrap();
    let mut nodes: Vec<Child> =
        ["plant", "observer", "controller"].map(|n| node_by_hand(&id, n, "paper_watch", &set, &dir)).into();
    let codes: Vec<Option<i32>> = ["plant", "observer", "controller"]
        .iter()
        .zip(&mut nodes)
        .map(|(node, child)| ended(child, node).code())
        .collect();
    assert!(codes.contains(&Some(1)), "a node fails: {codes:?}");
    let summary = tmp("failed.json");
    let out = etcnet().arg("report").arg(&dir).arg("--summary").arg(&summary).output().unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert_eq!(out.status.code(), Some(1), "{stdout}\n{stderr}");
    assert!(stdout.starts_with(&format!("run {id}: scenario paper_watch")), "{stdout}");
    assert!(stdout.lines().any(|l| l.starts_with("FAILED at step ") && l.contains(&diverged)), "{stdout}");
    assert!(stderr.contains(&format!("run {id} failed: ")) && stderr.contains(&diverged), "{stderr}");
    let j: Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    assert!(j["error"].as_str().is_some_and(|e| e.contains(&diverged)), "{j}");
    assert_nothing_left(&id);
}

// ---- topic and signals

/// The lines `child` prints on stdout, read on a thread of their own (so that it never blocks
/// writing them).
fn stdout_lines(child: &mut Child) -> std::sync::mpsc::Receiver<String> {
    use std::io::BufRead;
    let (tx, lines) = std::sync::mpsc::channel();
    let stdout = child.stdout.take().expect("stdout is piped");
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    lines
}

/// The signals pending for process `pid` (its `SigPnd` and `ShdPnd`), `None` once it has ended.
fn pending(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let mask = |key: &str| {
        status.lines().find_map(|l| l.strip_prefix(key)).and_then(|m| u64::from_str_radix(m.trim(), 16).ok())
    };
    Some(mask("SigPnd:")? | mask("ShdPnd:")?)
}

/// Stops `pid` with SIGSTOP and waits (bounded) until it is stopped.
fn sigstop(pid: i32) {
    kill(Pid::from_raw(pid), Signal::SIGSTOP).unwrap();
    let until = Instant::now() + Duration::from_secs(60);
    while state(pid) != "T" {
        assert!(Instant::now() < until, "{pid} never stopped: {}", state(pid));
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// A long lock-step run over iceoryx2: frames come without a pause for minutes.
fn busy_run() -> Live {
    Live::run(&["--set", "steps=10000000"])
}

/// The run's id, from a node's command line.
fn live_run_id(live: &Live) -> String {
    let cmd = std::fs::read(format!("/proc/{}/cmdline", live.node_pid("plant"))).unwrap();
    let args: Vec<String> = cmd.split(|&b| b == 0).map(|a| String::from_utf8_lossy(a).into_owned()).collect();
    args[args.iter().position(|a| a == "--run-id").unwrap() + 1].clone()
}

/// Stops `live` with SIGINT and checks that it ended as a stopped run does, leaving nothing.
fn stop_run(live: Live, id: &str) {
    kill(Pid::from_raw(live.child.id() as i32), Signal::SIGINT).unwrap();
    let (status, _, stderr) = live.finish();
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("interrupted (SIGINT)"), "{stderr}");
    assert_nothing_left(id);
}

/// SIGINT or SIGTERM of `topic echo` on a lock-step run: it detaches, says how many frames it
/// took and that it was stopped, and exits 0, while the run goes on; it also ends so while it
/// waits for a run that never comes.
/// `etcnet topic echo output` of run `id`, its output and log piped.
fn echo_output(id: &str) -> Child {
    etcnet()
        .args(["topic", "echo", "output", "--run-id", id])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

#[test]
fn topic_echo_ends_on_either_signal_while_the_run_goes_on() {
    let live = busy_run();
    let id = live_run_id(&live);
    for signal in [Signal::SIGINT, Signal::SIGTERM] {
        let mut echo = echo_output(&id);
        let (out, err) = (stdout_lines(&mut echo), stderr_lines(&mut echo));
        let first = out.recv_timeout(Duration::from_secs(60)).expect("the echo shows a frame");
        assert!(first.starts_with("output k="), "{first}");
        kill(Pid::from_raw(echo.id() as i32), signal).unwrap();
        let status = ended(&mut echo, "topic echo");
        let said: Vec<String> = err.iter().collect();
        let printed = 1 + out.iter().count();
        assert_eq!(status.code(), Some(0), "{signal}: {said:?}");
        assert_eq!(said.first(), Some(&format!("attached to etcnet/output of run {id}")), "{signal}");
        assert_eq!(said.last(), Some(&format!("{printed} frames of etcnet/output (stopped)")), "{signal}");
        assert!(pid_alive(live.node_pid("plant")), "{signal}: the run goes on");
    }
    stop_run(live, &id);
    // Waiting for a run that does not exist.
    let mut echo = etcnet()
        .args(["topic", "echo", "output", "--run-id", &format!("none{}", std::process::id())])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_for_handlers(&echo);
    kill(Pid::from_raw(echo.id() as i32), Signal::SIGTERM).unwrap();
    let status = ended(&mut echo, "topic echo, waiting");
    let out = echo.wait_with_output().unwrap();
    assert_eq!(status.code(), Some(0), "{}", both(&out));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("0 frames of output of run none"),
        "{}",
        both(&out)
    );
}

/// `k` of an echoed output frame (`output k=12 y=...`).
fn echoed_k(line: &str) -> u64 {
    let k = line.strip_prefix("output k=").unwrap_or_else(|| panic!("not an output frame: {line}"));
    k.split_whitespace().next().unwrap().parse().unwrap()
}

/// Reads what `from` holds now, without waiting (its writer is stopped: nothing more comes).
fn drain(from: &mut std::process::ChildStdout, into: &mut Vec<u8>) {
    use std::io::Read;
    use std::os::fd::AsRawFd;
    let fd = from.as_raw_fd();
    // SAFETY: fcntl of the flags of a pipe this test owns (so too below).
    let flags = unsafe { libc::fcntl(fd, libc::F_GETFL) };
    // SAFETY: as above.
    unsafe { libc::fcntl(fd, libc::F_SETFL, flags | libc::O_NONBLOCK) };
    let mut buf = [0u8; 65536];
    loop {
        match from.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => into.extend_from_slice(&buf[..n]),
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
            Err(e) => panic!("{e}"),
        }
    }
    // SAFETY: as above.
    unsafe { libc::fcntl(fd, libc::F_SETFL, flags) };
}

/// A signal to `topic echo` while frames are queued for it ends it at the next frame, not once
/// the queue is empty (on a channel that never pauses it never would be): the echo is held
/// (SIGSTOP) until a second monitor has seen the run go twice its queue's depth
/// (`transport::iox2::MONITOR_DEPTH`, 256) further, then signalled and let go.
#[test]
fn topic_echo_stops_at_its_next_frame_with_frames_queued() {
    use std::io::Read;
    let live = busy_run();
    let id = live_run_id(&live);
    let echo_of = |id: &str| {
        etcnet()
            .args(["topic", "echo", "output", "--run-id", id])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let mut echo = echo_of(&id);
    let err = stderr_lines(&mut echo);
    let mut stdout = echo.stdout.take().unwrap();
    let mut before = Vec::new();
    while !before.contains(&b'\n') {
        let mut buf = [0u8; 4096];
        let n = stdout.read(&mut buf).unwrap();
        assert!(n > 0, "the echo ended: {:?}", err.try_iter().collect::<Vec<_>>());
        before.extend_from_slice(&buf[..n]);
    }
    let pid = Pid::from_raw(echo.id() as i32);
    sigstop(echo.id() as i32);
    drain(&mut stdout, &mut before);
    let before = String::from_utf8(before).unwrap();
    let lines: Vec<&str> = before.lines().collect();
    assert!(before.ends_with('\n'), "a line cut short: {before}");
    let k0 = echoed_k(lines[lines.len() - 1]);
    let mut other = echo_of(&id);
    let seen = stdout_lines(&mut other);
    while seen
        .recv_timeout(Duration::from_secs(60))
        .map(|l| echoed_k(&l))
        .expect("the second monitor sees frames")
        < k0 + 512
    {}
    kill(Pid::from_raw(other.id() as i32), Signal::SIGINT).unwrap();
    assert_eq!(ended(&mut other, "the second monitor").code(), Some(0));
    kill(pid, Signal::SIGINT).unwrap();
    kill(pid, Signal::SIGCONT).unwrap();
    let mut after = String::new();
    stdout.read_to_string(&mut after).unwrap();
    let status = ended(&mut echo, "topic echo");
    let said: Vec<String> = err.iter().collect();
    let after = after.lines().count();
    assert_eq!(status.code(), Some(0), "{said:?}");
    assert!(after <= 2, "{after} frames printed after the signal, of a queue of 256");
    assert_eq!(said.last(), Some(&format!("{} frames of etcnet/output (stopped)", lines.len() + after)));
    stop_run(live, &id);
}

/// Waits (bounded) until `child` catches SIGINT and SIGTERM (its `SigCgt`).
fn wait_for_handlers(child: &Child) {
    let both = (1 << (Signal::SIGINT as u64 - 1)) | (1 << (Signal::SIGTERM as u64 - 1));
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        let status = std::fs::read_to_string(format!("/proc/{}/status", child.id())).unwrap_or_default();
        let caught = status
            .lines()
            .find_map(|l| l.strip_prefix("SigCgt:"))
            .and_then(|m| u64::from_str_radix(m.trim(), 16).ok());
        if caught.is_some_and(|m| m & both == both) {
            return;
        }
        assert!(Instant::now() < until, "no handler of SIGINT and SIGTERM in 60 s");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// A `topic echo` whose output nobody reads blocks writing it, and cannot act on a first
/// signal; once that signal is taken (no longer pending), a second ends it at once, by the
/// signal. The run is not held up.
#[test]
fn a_second_signal_ends_a_blocked_topic_echo_at_once() {
    let live = busy_run();
    let id = live_run_id(&live);
    let mut echo = echo_output(&id);
    let err = stderr_lines(&mut echo);
    assert_eq!(
        err.recv_timeout(Duration::from_secs(60)).ok(),
        Some(format!("attached to etcnet/output of run {id}"))
    );
    // Blocked: asleep in a write to the full pipe (its `wchan`).
    let until = Instant::now() + Duration::from_secs(60);
    // (`pipe_wait`, `pipe_write` or `anon_pipe_write`, as kernels name it.)
    while !std::fs::read_to_string(format!("/proc/{}/wchan", echo.id()))
        .unwrap_or_default()
        .contains("pipe_w")
    {
        assert!(Instant::now() < until, "the echo never blocked on its output");
        std::thread::sleep(Duration::from_millis(5));
    }
    let pid = echo.id();
    kill(Pid::from_raw(pid as i32), Signal::SIGINT).unwrap();
    let bit = 1 << (Signal::SIGINT as u64 - 1);
    while pending(pid).is_some_and(|p| p & bit != 0) {
        std::thread::sleep(Duration::from_millis(1));
    }
    assert_eq!(echo.try_wait().unwrap(), None, "a first signal does not end a blocked echo");
    kill(Pid::from_raw(pid as i32), Signal::SIGINT).unwrap();
    let status = ended(&mut echo, "topic echo after a second signal");
    use std::os::unix::process::ExitStatusExt;
    assert_eq!(status.signal(), Some(Signal::SIGINT as i32), "{status}");
    assert!(pid_alive(live.node_pid("plant")), "the run goes on");
    stop_run(live, &id);
}

/// `etcnet run`: after a first signal the launcher waits for its nodes to stop; one that cannot
/// (held with SIGSTOP, with a peer timeout of a minute) would hold it up for the grace period. A
/// second signal ends the run at once: the launcher says so, kills the nodes still running (the
/// stopped one too), removes the run's files and exits 1, while the node is still stopped.
#[test]
fn a_second_signal_ends_a_run_at_once() {
    let mut live = Live::run(&[
        "--clock",
        "realtime",
        "--period-ms",
        "2",
        "--set",
        "steps=100000",
        "--peer-timeout-ms",
        "60000",
    ]);
    let id = live_run_id(&live);
    let launcher = Pid::from_raw(live.child.id() as i32);
    let observer = live.node_pid("observer");
    let _held = Stopped(observer);
    sigstop(observer);
    kill(launcher, Signal::SIGINT).unwrap();
    live.wait_for(&format!(
        "run {id} interrupted (SIGINT): stopping its nodes (a second signal kills them at once)"
    ));
    assert_eq!(state(observer), "T", "the observer is still stopped");
    kill(launcher, Signal::SIGINT).unwrap();
    let (status, _, stderr) = live.finish();
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains(&format!("run {id}: a second signal: killing the nodes still running")),
        "{stderr}"
    );
    assert!(
        stderr.contains(&format!(
            "run {id} interrupted (SIGINT); a second signal killed the nodes still running"
        )),
        "{stderr}"
    );
    assert!(!pid_alive(observer), "the stopped observer {observer} outlived the run");
    assert_nothing_left(&id);
}

// ---- stale namespaces (root, Zenoh)

/// A launcher killed with SIGKILL cannot remove its namespaces; the next `--hosts netns` run
/// removes them (their launcher's pid no longer exists), says so, and runs to its end.
#[cfg(feature = "zenoh")]
#[test]
fn the_next_namespaced_run_removes_a_killed_launchers_namespaces() {
    use crate::common::{namespaces_of, namespaces_or_skip};
    if !namespaces_or_skip("the_next_namespaced_run_removes_a_killed_launchers_namespaces") {
        return;
    }
    // The killed launcher's nodes are re-parented to this process, which reaps them.
    nix::sys::prctl::set_child_subreaper(true).unwrap();
    let hosts = ["--transport", "zenoh", "--hosts", "netns"];
    let mut live = Live::run(
        &[&hosts[..], &["--clock", "realtime", "--period-ms", "2", "--set", "steps=100000"]].concat(),
    );
    let launcher = live.child.id();
    let id = live_run_id(&live);
    let nodes: Vec<i32> = ["plant", "observer", "controller"].map(|n| live.node_pid(n)).into();
    assert_eq!(namespaces_of(launcher).len(), 4, "three hosts and the switch");
    live.child.kill().unwrap();
    live.child.wait().unwrap();
    // (Any namespaced run or probe removes them from here on, another test's too: so this test
    // asserts that they are gone once its own run has ended, not which run removed them.)
    let stale = namespaces_of(launcher);
    assert_eq!(stale.len(), 4, "a launcher killed with SIGKILL leaves its namespaces: {stale:?}");
    for pid in nodes {
        assert!(
            crate::processes::reap_within(pid, Duration::from_secs(20)),
            "node {pid} outlived its launcher"
        );
    }
    let out = etcnet()
        .arg("run")
        .args(hosts)
        .args(["--set", "steps=100", "--no-baseline"])
        .env("RUST_LOG", "info")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", both(&out));
    assert_eq!(
        namespaces_of(launcher),
        Vec::<String>::new(),
        "the killed launcher's namespaces are gone: {}",
        both(&out)
    );
    assert_nothing_left(&id);
}
