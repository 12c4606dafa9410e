//! The three-process system, tested by spawning the real processes (`etcnet run`, or one node
//! with the test playing its peers over iceoryx2).

use crate::common::{
    Live, assert_nothing_left, both, etcnet, pid_alive, run_id, scenario, sim_trace_bytes, tmp,
};
use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// `etcnet run` with `args`, writing its trace and summary to files tagged `tag`.
fn run(tag: &str, args: &[&str]) -> (Output, PathBuf, PathBuf) {
    let (trace, summary) = (tmp(&format!("{tag}.csv")), tmp(&format!("{tag}.json")));
    let out = etcnet()
        .arg("run")
        .args(args)
        .arg("--trace")
        .arg(&trace)
        .arg("--summary")
        .arg(&summary)
        .output()
        .unwrap();
    (out, trace, summary)
}

#[test]
fn lockstep_equals_the_in_process_networked_sim_bit_for_bit() {
    for (tag, name, set) in [
        ("eq-paper", "paper_kmax", vec!["steps=800"]),
        ("eq-third", "third_order", vec!["steps=500", "trigger.kmax=4"]),
    ] {
        let mut args = vec!["--scenario", name, "--no-baseline"];
        for s in &set {
            args.extend(["--set", s]);
        }
        let (out, trace, _) = run(tag, &args);
        assert!(out.status.success(), "{tag}: {}", both(&out));
        let got = std::fs::read(&trace).unwrap();
        assert_eq!(got, sim_trace_bytes(&scenario(name, &set)), "{tag}: traces differ");
        assert_nothing_left(&run_id(&out.stdout));
    }
}

/// Regression pin: README.md's first figures, `etcnet run` on its defaults (`paper_kmax`,
/// lock-step, then its time-triggered baseline), as printed. A deliberate change of the scheme
/// updates them here and in README.md and docs/HOSTS.md together (the in-process figures:
/// `sim::headline_figures_and_shipped_traces_regression`).
#[test]
fn the_default_run_prints_the_readme_figures() {
    let out = etcnet().arg("run").output().unwrap();
    assert!(out.status.success(), "{}", both(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let second = stdout.lines().nth(1).unwrap_or_else(|| panic!("{}", both(&out)));
    let (head, tail) = second.split_once("(time-triggered run ").unwrap_or_else(|| panic!("{second}"));
    assert_eq!(head, "steps 3000   events 1352   trigger rate 45.1 %   MSTE 0.007622   ", "{stdout}");
    assert!(tail.ends_with(": MSTE 0.002827)"), "{stdout}");
    let table = "\
savings on the observer -> controller link: 54.9 % of frames (1352 instead of 3000), 54.9 % of bytes (86528 instead of 192000)

channel  link                         sent      bytes  dropped  delayed  received  rejected  stale
output   plant -> observer            3000      72000        0        0      3000         0      0
event    observer -> controller       1352      86528        0        0      1352         0      0
control  controller -> plant          3000     123000        0        0      3000         0      0
control  controller -> observer       3000     123000        0        0      3000         0      0
simulation clock (lock-step pacing, not link traffic): 3000 ticks, 60000 bytes
";
    assert!(stdout.contains(table), "{stdout}");
    assert_nothing_left(&run_id(&out.stdout));
}

/// `links[]` of a summary: (sent frames, sent bytes, received frames) of the link `from -> to`.
fn link(links: &serde_json::Value, from: &str, to: &str) -> (u64, u64, u64) {
    let l = links
        .as_array()
        .unwrap()
        .iter()
        .find(|l| l["from"] == from && l["to"] == to)
        .unwrap_or_else(|| panic!("no link {from} -> {to} in {links}"));
    let n = |v: &serde_json::Value| v.as_u64().unwrap();
    (n(&l["sent"]["messages"]), n(&l["sent"]["bytes"]), n(&l["received"]["messages"]))
}

#[test]
fn link_counts_match_the_events_and_the_steps_and_savings_compare_two_real_runs() {
    let (out, trace, summary) = run("counts", &["--set", "steps=700", "--set", "trigger.kmax=5"]);
    assert!(out.status.success(), "{}", both(&out));
    let (_, records) = sim::trace::read(std::fs::File::open(&trace).unwrap()).unwrap();
    let events = records.iter().filter(|r| r.event).count() as u64;
    assert!(events > 1 && events < 700);
    let j: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    assert_eq!(j["events"].as_u64(), Some(events));
    let frame = proto::codec::encode(&proto::Event {
        k: 0,
        xhat: vec![0.0; 2],
        chi: vec![0.0; 2],
        model: None,
    })
    .len() as u64;
    // One event frame per event and nothing else on the observer -> controller link.
    assert_eq!(link(&j["links"], "observer", "controller"), (events, events * frame, events));
    assert_eq!(link(&j["links"], "plant", "observer").0, 700);
    assert_eq!(link(&j["links"], "controller", "plant").2, 700);
    assert_eq!(link(&j["links"], "controller", "observer").2, 700);
    // The lock-step pacing is reported apart, as the simulation clock.
    assert_eq!(j["pacing"]["channel"], "sim_clock");
    assert_eq!(j["pacing"]["sent"]["messages"].as_u64(), Some(700));
    // The baseline is a second three-process run with the trigger off: an event every step.
    let tt = &j["time_triggered"];
    assert_ne!(tt["run_id"], j["run_id"]);
    assert_eq!(tt["events"].as_u64(), Some(700));
    assert_eq!(link(&tt["links"], "observer", "controller"), (700, 700 * frame, 700));
    assert_eq!(j["event_link_savings"]["frames"].as_f64(), Some(1.0 - events as f64 / 700.0));
    assert_eq!(
        j["event_link_savings"]["bytes"].as_f64(),
        Some(1.0 - (events * frame) as f64 / (700 * frame) as f64)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains(&format!("({events} instead of 700)")), "{stdout}");
}

#[test]
fn real_time_carries_nothing_but_events_from_observer_to_controller() {
    let (out, _, summary) =
        run("rt-links", &["--clock", "realtime", "--period-ms", "2", "--set", "steps=300", "--no-baseline"]);
    assert!(out.status.success(), "{}", both(&out));
    let j: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    let (trace, _) =
        sim::trace::read(std::fs::File::open(tmp("rt-links.csv")).unwrap()).map(|(_, r)| (r, ())).unwrap();
    let (sent, bytes, received) = link(&j["links"], "observer", "controller");
    // Every event frame reached the controller, but one of the last step may land after the
    // controller's run has ended (at t0 + K T) on a loaded machine.
    assert!(received <= sent && sent - received <= 1, "{received} of {sent} event frames received");
    let frame = proto::codec::encode(&proto::Event {
        k: 0,
        xhat: vec![0.0; 2],
        chi: vec![0.0; 2],
        model: None,
    })
    .len() as u64;
    assert_eq!(bytes, sent * frame, "nothing but event frames");
    // The trace leaves out the steps a node skipped (woken too late), and the events among them.
    let events = trace.iter().filter(|r| r.event).count() as u64;
    let skipped = j["realtime"]["skipped_steps"].as_u64().unwrap();
    assert!(
        events <= sent && sent - events <= skipped,
        "{events} events in the trace, {sent} sent, {skipped} steps skipped"
    );
    assert_eq!(j["pacing"]["channel"], "start");
    assert_eq!(
        j["pacing"]["sent"]["messages"].as_u64(),
        Some(1),
        "one start handshake, then no clock traffic"
    );
    assert!(j.get("event_link_savings").is_none(), "no baseline, no savings");
}

#[test]
fn sched_fifo_nodes_that_would_share_a_cpu_are_refused() {
    for cpus in ["0", "0,1", "1,1,1"] {
        let out = etcnet()
            .args(["run", "--clock", "realtime", "--rt-priority", "10", "--cpus", cpus, "--no-baseline"])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "--cpus {cpus}: {stderr}");
        assert!(
            stderr.contains(&format!("--rt-priority with --cpus {cpus} puts two nodes on one CPU")),
            "{stderr}"
        );
    }
}

#[test]
fn real_time_knobs_are_applied_after_start_up_or_reported_as_refused() {
    // SCHED_FIFO is tested on its own (src/rt.rs): three FIFO nodes sharing one of this VM's two
    // vCPUs have been seen to hang it, so a test must not risk that on a CI machine.
    let args = [
        "--clock",
        "realtime",
        "--period-ms",
        "2",
        "--set",
        "steps=200",
        "--no-baseline",
        "--cpus",
        "0",
        "--lock-memory",
    ];
    let (out, _, summary) = run("knobs", &args);
    assert!(out.status.success(), "{}", both(&out));
    let j: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    let root = crate::common::is_root();
    for node in ["plant", "observer", "controller"] {
        let knobs: Vec<&str> =
            j["knobs"][node].as_array().unwrap().iter().map(|k| k.as_str().unwrap()).collect();
        assert_eq!(knobs.len(), 2, "{node}: {knobs:?}");
        for (knob, name) in knobs.iter().zip(["mlockall ", "cpus 0 "]) {
            assert!(knob.starts_with(name), "{node}: {knob}");
            // As root every knob takes effect (and is read back); otherwise a refusal says so.
            assert!(
                if root {
                    knob.contains(" applied (")
                } else {
                    knob.contains(" applied (") || knob.contains(" REFUSED (")
                },
                "{node}: {knob}"
            );
        }
        if root {
            assert!(knobs[1].contains("allowed now: 0"), "{knobs:?}");
        }
    }
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("real-time knobs, plant: mlockall applied"),
        "{}",
        both(&out)
    );
}

#[test]
fn a_loop_that_does_not_track_is_said_so() {
    let (out, _, summary) = run("deadlock", &["--scenario", "paper", "--set", "steps=400"]);
    assert!(out.status.success(), "{}", both(&out));
    let j: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    assert_eq!(j["events"].as_u64(), Some(1));
    assert!(j["warning"].as_str().unwrap().contains("deadlocked"), "{j}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("WARNING: the loop deadlocked"));
}

#[test]
fn parallel_runs_stay_apart() {
    let kmax = ["2", "3", "7"];
    let children: Vec<(Child, PathBuf, String)> = kmax
        .iter()
        .map(|k| {
            let trace = tmp(&format!("par-{k}.csv"));
            let set = format!("trigger.kmax={k}");
            let child = etcnet()
                .args(["run", "--no-baseline", "--set", "steps=1500", "--set", &set, "--trace"])
                .arg(&trace)
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap();
            (child, trace, set)
        })
        .collect();
    let mut ids = Vec::new();
    for (child, trace, set) in children {
        let out = child.wait_with_output().unwrap();
        assert!(out.status.success(), "{set}: {}", both(&out));
        let s = scenario("paper_kmax", &["steps=1500", &set]);
        assert_eq!(std::fs::read(&trace).unwrap(), sim_trace_bytes(&s), "{set}: cross-talk?");
        ids.push(run_id(&out.stdout));
    }
    ids.sort();
    ids.dedup();
    assert_eq!(ids.len(), 3, "every run has its own id");
}

/// A long real-time run.
const LONG_REALTIME: &[&str] = &["--clock", "realtime", "--period-ms", "2", "--set", "steps=100000"];

fn fault_test(victim: &str, sig: &str, expect: &[&str]) {
    fault_test_in(Live::run(LONG_REALTIME), victim, sig, expect);
}

fn fault_test_in(live: Live, victim: &str, sig: &str, expect: &[&str]) {
    let pids: Vec<i32> = ["plant", "observer", "controller"].iter().map(|n| live.node_pid(n)).collect();
    let target = live.node_pid(victim);
    let killed = Command::new("kill").args([sig, &target.to_string()]).status().unwrap();
    assert!(killed.success(), "{victim} had ended before its {sig}: {:#?}", live.seen);
    let (status, stdout, stderr) = live.finish();
    assert_eq!(status.code(), Some(1), "{stderr}");
    // A failed run says so, and claims no savings.
    assert!(stdout.contains("FAILED at step") && !stdout.contains("savings on"), "{stdout}");
    for e in expect {
        assert!(stderr.contains(e), "expected `{e}` in:\n{stderr}");
    }
    assert!(!stderr.contains("panicked"), "{stderr}");
    for pid in pids {
        assert!(!pid_alive(pid), "node process {pid} outlived the run");
    }
    assert_nothing_left(&run_id(stdout.as_bytes()));
}

#[test]
fn a_killed_node_ends_the_run_with_a_clear_error_and_leaves_nothing() {
    fault_test(
        "controller",
        "-KILL",
        &["controller-node failed: it was killed by signal 9", "controller-node ended: its process ended"],
    );
}

#[test]
fn a_hung_node_is_noticed_by_its_peers() {
    // SIGSTOP: alive but silent. The others time out after the 1 s peer timeout, the launcher
    // kills the stopped one.
    fault_test("observer", "-STOP", &["observer-node is not answering", "within 1.0s"]);
}

/// A peer timeout no run here waits out: only a peer's end seen at once ends a node.
const NEVER: &[&str] = &["--peer-timeout-ms", "600000"];

/// `[node] ... ERROR ...` lines of `log`: what each node said as it ended.
fn node_error<'a>(log: &'a str, node: &str) -> Option<&'a str> {
    log.lines().find(|l| l.starts_with(&format!("[{node}] ")) && l.contains("ERROR"))
}

#[test]
fn a_killed_node_s_peers_end_at_once_naming_it_not_after_their_peer_timeout() {
    let realtime = ["--clock", "realtime", "--period-ms", "2", "--set", "steps=100000"];
    let lockstep = ["--set", "steps=100000000"];
    // In real time at 2 ms the plant and the controller never wait long: they look between steps.
    let runs = [
        ("plant", &realtime[..]),
        ("observer", &realtime[..]),
        ("observer", &lockstep[..]),
        ("controller", &realtime[..]),
    ];
    for (victim, clock) in runs {
        let live = Live::run(&[clock, NEVER].concat());
        let pids: Vec<i32> = ["plant", "observer", "controller"].iter().map(|n| live.node_pid(n)).collect();
        let killed =
            Command::new("kill").args(["-KILL", &live.node_pid(victim).to_string()]).status().unwrap();
        assert!(killed.success(), "{victim} had ended before its kill: {:#?}", live.seen);
        let (status, stdout, stderr) = live.finish();
        assert_eq!(status.code(), Some(1), "{stderr}");
        assert!(
            stderr.contains(&format!("error: {victim}-node failed: it was killed by signal 9")),
            "{stderr}"
        );
        // Each peer saw the process go: none waited for a frame (600 s), none was told to stop.
        for peer in ["plant", "observer", "controller"].into_iter().filter(|&p| p != victim) {
            let said = node_error(&stderr, peer).unwrap_or_else(|| panic!("{peer} said nothing: {stderr}"));
            assert!(
                said.contains(&format!("{victim}-node ended: its process ended without a last word")),
                "{said}"
            );
        }
        assert!(
            !stderr.contains("stopped by a signal") && !stderr.contains("killed by the launcher"),
            "{stderr}"
        );
        for pid in pids {
            assert!(!pid_alive(pid), "node process {pid} outlived the run");
        }
        assert_nothing_left(&run_id(stdout.as_bytes()));
    }
}

#[test]
fn a_node_still_connecting_is_told_to_stop_once_a_peer_has_ended() {
    // The plant is left to someone else and never comes: the observer and the controller wait
    // for it, with the default 30 s connect timeout. The controller is killed meanwhile.
    let mut child = etcnet()
        .args(["run", "--plant", "external", "--no-baseline"])
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let lines = crate::common::stderr_lines(&mut child);
    let mut live = Live { child, lines, seen: Vec::new() };
    for node in ["observer", "controller"] {
        live.wait_for(&format!("{node} node open, waiting for its peers"));
    }
    let observer = live.node_pid("observer");
    let killed =
        Command::new("kill").args(["-KILL", &live.node_pid("controller").to_string()]).status().unwrap();
    assert!(killed.success());
    let (status, _, stderr) = live.finish();
    assert_eq!(status.code(), Some(1), "{stderr}");
    let said =
        node_error(&stderr, "observer").unwrap_or_else(|| panic!("the observer said nothing: {stderr}"));
    assert!(said.contains("told to stop while connecting: another node of the run has ended"), "{said}");
    assert!(!pid_alive(observer), "the observer outlived the run");
    assert!(!stderr.contains("could not reach") && !stderr.contains("killed by the launcher"), "{stderr}");
}

#[test]
fn the_headline_names_the_node_that_failed_first_not_the_peer_that_noticed() {
    // A hung observer in lock-step: plant and controller notice; the observer is to blame.
    let lockstep = Live::run(&["--set", "steps=100000000"]);
    fault_test_in(
        lockstep,
        "observer",
        "-STOP",
        &["error: observer-node failed: it stopped answering and was killed by the launcher"],
    );
    // A divergence: the controller's u diverges first, then the plant's state; the observer only
    // loses the plant. The headline names the controller, however the three happen to end.
    for _ in 0..3 {
        let (out, _, _) = run(
            "diverges",
            &[
                "--no-baseline",
                "--peer-timeout-ms",
                "600000",
                "--timeout-s",
                "30",
                "--scenario",
                "paper",
                "--set",
                "trigger.mode=time",
                "--set",
                "action.gamma_a=50",
            ],
        );
        let log = both(&out);
        assert_eq!(out.status.code(), Some(1), "{log}");
        assert!(
            log.contains("error: controller-node failed: it exited with code 1: diverged at step 8: u = "),
            "{log}"
        );
        // Its peers did not wait out their 600 s peer timeout, nor the run its 30 s: the
        // observer, which diverges on nothing of its own, ended on a peer's last word.
        assert!(!log.contains("timed out after"), "{log}");
        let said = node_error(&log, "observer").unwrap_or_else(|| panic!("the observer said nothing: {log}"));
        assert!(said.contains("ended: it failed: "), "{said}");
    }
}

/// The run id of `live`, from its plant's command line.
fn live_run_id(live: &Live) -> String {
    let cmdline = std::fs::read(format!("/proc/{}/cmdline", live.node_pid("plant"))).unwrap();
    let args: Vec<String> =
        cmdline.split(|&b| b == 0).map(|a| String::from_utf8_lossy(a).into_owned()).collect();
    args[args.iter().position(|a| a == "--run-id").expect("a node is given its run id") + 1].clone()
}

#[test]
fn a_pause_shorter_than_the_peer_timeout_is_survived_and_tracking_recovers() {
    for victim in ["plant", "observer", "controller"] {
        let (trace, summary) = (tmp(&format!("pause-{victim}.csv")), tmp(&format!("pause-{victim}.json")));
        let trace_s = trace.to_str().unwrap().to_string();
        let summary_s = summary.to_str().unwrap().to_string();
        let live = Live::run(&[
            "--clock",
            "realtime",
            "--period-ms",
            "2",
            "--set",
            "steps=2000",
            "--trace",
            &trace_s,
            "--summary",
            &summary_s,
        ]);
        let pid = nix::unistd::Pid::from_raw(live.node_pid(victim));
        // The fault: once the plant has sent the output of step 500 (seen by a read-only
        // monitor), the node stops for half a second (250 periods).
        let scope = transport::RunScope::new(&live_run_id(&live)).unwrap();
        let mut output = transport::iox2::Monitor::attach(
            &scope,
            proto::Channel::Output.service(),
            Duration::from_secs(30),
            &|| false,
        )
        .unwrap();
        loop {
            let frame = output.recv_timeout(Duration::from_secs(30)).unwrap();
            let frame =
                frame.unwrap_or_else(|| panic!("{victim}: no output frame in 30 s: {:#?}", live.seen));
            if proto::codec::frame_step(&frame).expect("an output frame has its step") >= 500 {
                break;
            }
        }
        drop(output);
        let ended = |e| panic!("{victim} had ended before its pause ({e}): {:#?}", live.seen);
        nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGSTOP).unwrap_or_else(ended);
        std::thread::sleep(Duration::from_millis(500));
        nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGCONT).unwrap_or_else(ended);
        let (status, stdout, stderr) = live.finish();
        assert_eq!(status.code(), Some(0), "{victim}: {stdout}\n{stderr}");
        let j: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
        let skipped = j["realtime"]["skipped_steps"].as_u64().unwrap();
        assert!(skipped >= 200, "{victim}: {skipped} steps skipped: {j}");
        // Undisturbed the loop tracks at MSTE 0.0105 (release); a replayed backlog diverged.
        let mste = j["mste"].as_f64().unwrap();
        assert!(mste < 0.05, "{victim}: MSTE {mste}");
        // Recovery: after the gap, the tracking error's RMS over 100 records is back within twice
        // its RMS over the 300 records before the gap.
        let (_, records) = sim::trace::read(std::fs::File::open(&trace).unwrap()).unwrap();
        let at = records.windows(2).enumerate().max_by_key(|(_, w)| w[1].k - w[0].k).unwrap().0 + 1;
        let rms =
            |r: &[sim::trace::Record]| (r.iter().map(|r| r.z1 * r.z1).sum::<f64>() / r.len() as f64).sqrt();
        let before = rms(&records[at.saturating_sub(300)..at]);
        let recovered =
            (at..records.len().saturating_sub(100)).position(|i| rms(&records[i..i + 100]) < 2.0 * before);
        assert!(
            recovered.is_some_and(|n| n < 300),
            "{victim}: recovered {recovered:?} records after the gap at k = {}",
            records[at].k
        );
        eprintln!(
            "{victim}: {skipped} steps skipped, MSTE {mste:.6}, RMS z1 back within 2x of {before:.4} {} steps after the gap at k = {}",
            recovered.unwrap(),
            records[at].k
        );
    }
}

#[test]
fn a_second_publisher_is_refused_and_a_reader_that_never_reads_cannot_stall_the_loop() {
    use transport::iox2::{Ports, ServiceSettings};
    // The intruder's ports open iceoryx2 in this process: its console logging limited as a node's.
    transport::quiet_iceoryx_logs();
    let mut live = Live::run(&["--set", "steps=20000", "--summary", tmp("intruded.json").to_str().unwrap()]);
    let id = live_run_id(&live);
    let scope = transport::RunScope::new(&id).unwrap();
    let mut ports = Ports::open(&scope, "intruder").unwrap();
    ports.set_service_settings(ServiceSettings::RUN);
    // A second publisher on the control channel is refused: it cannot feed the plant.
    let refused = ports.publisher(proto::Channel::Control.service(), 4096).unwrap_err().to_string();
    assert!(refused.contains("\"etcnet/control\" already has its 1 publisher(s)"), "{refused}");
    // A read-only subscriber that never reads: the publisher drops its oldest frame for it.
    let _deaf = ports.subscriber(proto::Channel::Output.service(), 4096, transport::Wait::Blocking).unwrap();
    // A node started twice: the second plant is refused and says why; the run goes on.
    let twice = etcnet().args(["node", "plant", "--run-id", &id]).output().unwrap();
    assert_eq!(twice.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&twice.stderr)
            .contains("\"etcnet/output\" already has its 1 publisher(s): is this node already running"),
        "{}",
        both(&twice)
    );
    live.seen.clear();
    let (status, stdout, stderr) = live.finish();
    assert_eq!(status.code(), Some(0), "{stdout}\n{stderr}");
    let j: serde_json::Value = serde_json::from_slice(&std::fs::read(tmp("intruded.json")).unwrap()).unwrap();
    assert_eq!(j["steps"].as_u64(), Some(20000));
    assert_eq!(
        link(&j["links"], "controller", "plant").2,
        20000,
        "the plant got every control frame, only the run's"
    );
    drop(ports);
}

/// The test plays plant and controller for one real observer node, and slips garbage and
/// truncated frames onto its input channels.
#[test]
fn garbage_frames_are_rejected_and_counted_not_a_crash() {
    use proto::codec::{decode, encode};
    use proto::report::NodeReport;
    use proto::{Channel, Control, Event, Output, Tick};
    use transport::iox2::Ports;
    use transport::{RunScope, Wait};

    let id = format!("g{}", std::process::id());
    let scope = RunScope::new(&id).unwrap();
    let mut t = Ports::open(&scope, "peers").unwrap();
    t.set_service_settings(transport::iox2::ServiceSettings::RUN);
    let mut output = t.publisher(Channel::Output.service(), 4096).unwrap();
    let mut control = t.publisher(Channel::Control.service(), 4096).unwrap();
    let mut event = t.subscriber(Channel::Event.service(), 4096, Wait::Blocking).unwrap();
    let mut clock = t.subscriber(Channel::SimClock.service(), 4096, Wait::Blocking).unwrap();
    let dir = tmp("garbage");
    std::fs::create_dir_all(&dir).unwrap();
    let mut observer = etcnet()
        .args(["node", "observer", "--run-id", &id, "--set", "steps=4", "--out"])
        .arg(&dir)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let second = Duration::from_secs(10);
    output.wait_for_subscribers(1, second).unwrap();
    control.wait_for_subscribers(1, second).unwrap();
    event.wait_for_publisher(second).unwrap();
    clock.wait_for_publisher(second).unwrap();

    let valid = encode(&Output { k: 0, y: 0.0 });
    let mut events = 0;
    for k in 0..4u64 {
        output.send(b"not a frame").unwrap();
        output.send(&valid[..valid.len() - 3]).unwrap();
        output.send(&encode(&Output { k, y: 0.1 * k as f64 })).unwrap();
        let frame = clock.recv_timeout(second).unwrap().expect("a tick per step");
        if proto::codec::is_bye(&frame) {
            let _ = observer.kill();
            let mut log = String::new();
            std::io::Read::read_to_string(observer.stderr.as_mut().unwrap(), &mut log).unwrap();
            panic!("the observer ended before its tick of step {k}: {log}");
        }
        let tick = decode::<Tick>(&frame, 2).unwrap();
        assert_eq!(tick.k, k);
        if tick.events == 1 {
            let e: Event =
                decode(&event.recv_timeout(second).unwrap().expect("the event the tick announces"), 2)
                    .unwrap();
            assert_eq!(e.k, k);
            events += 1;
        }
        let mut bad_version = encode(&Control { k, u: 0.0, w_next: 0.0, ack: None });
        bad_version[2] ^= 0xff;
        control.send(&bad_version).unwrap();
        control.send(&encode(&Control { k, u: 0.0, w_next: 0.0, ack: None })).unwrap();
    }
    let status = observer.wait().unwrap();
    let mut log = String::new();
    std::io::Read::read_to_string(observer.stderr.as_mut().unwrap(), &mut log).unwrap();
    assert!(status.success(), "{log}");
    let report = NodeReport::from_bytes(&std::fs::read(dir.join("observer.report")).unwrap()).unwrap();
    assert_eq!(report.steps, 4);
    assert_eq!(report.rejected[&Channel::Output], 8);
    assert_eq!(report.rejected[&Channel::Control], 4);
    assert_eq!(report.received[&Channel::Output].messages, 12);
    assert_eq!(report.sent[&Channel::Event].messages, events);
    assert!(events >= 1, "k = 0 is always an event");
    assert!(log.contains("rejected a frame"), "{log}");
    drop((output, control, event, clock, t));
    scope.cleanup().unwrap();
    assert_nothing_left(&id);
}

#[test]
fn sigterm_to_the_launcher_stops_every_node_cleanly() {
    let live = Live::run(LONG_REALTIME);
    let pids: Vec<i32> = ["plant", "observer", "controller"].iter().map(|n| live.node_pid(n)).collect();
    let launcher = live.child.id() as i32;
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(launcher), nix::sys::signal::Signal::SIGTERM).unwrap();
    let (status, stdout, stderr) = live.finish();
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("terminated (SIGTERM)"), "{stderr}");
    // Each node ended on its own, saying so, rather than being killed.
    for node in ["plant", "observer", "controller"] {
        assert!(
            stderr.lines().any(|l| l.starts_with(&format!("[{node}] ")) && l.contains("stopped by a signal")),
            "{node}: {stderr}"
        );
    }
    assert!(!stderr.contains("killed by signal"), "{stderr}");
    for pid in pids {
        assert!(!pid_alive(pid), "node process {pid} outlived the run");
    }
    assert_nothing_left(&run_id(stdout.as_bytes()));
}

/// Reaps `pid` (a child of this process) within `limit`; true if it ended.
pub(crate) fn reap_within(pid: i32, limit: Duration) -> bool {
    use nix::sys::wait::{WaitPidFlag, WaitStatus, waitpid};
    let until = Instant::now() + limit;
    while Instant::now() < until {
        match waitpid(nix::unistd::Pid::from_raw(pid), Some(WaitPidFlag::WNOHANG)) {
            Ok(WaitStatus::StillAlive) => std::thread::sleep(Duration::from_millis(10)),
            Ok(_) => return true,
            Err(_) => return !pid_alive(pid),
        }
    }
    false
}

#[test]
fn a_launcher_killed_by_sigkill_takes_its_nodes_with_it() {
    // Orphaned nodes are re-parented to this test process, which reaps them as init would.
    nix::sys::prctl::set_child_subreaper(true).unwrap();
    let mut live = Live::run(LONG_REALTIME);
    let pids: Vec<i32> = ["plant", "observer", "controller"].iter().map(|n| live.node_pid(n)).collect();
    let cmdline = std::fs::read(format!("/proc/{}/cmdline", pids[0])).unwrap();
    let args: Vec<String> =
        cmdline.split(|b| *b == 0).map(|a| String::from_utf8_lossy(a).into_owned()).collect();
    let id = args[args.iter().position(|a| a == "--run-id").unwrap() + 1].clone();
    // iceoryx2 makes the run's global management segment 0666; the nodes make it owner-only.
    use std::os::unix::fs::PermissionsExt;
    let prefix = transport::RunScope::new(&id).unwrap().prefix();
    let mgmt: Vec<u32> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .filter(|e| {
            e.file_name().to_string_lossy().starts_with(&prefix)
                && e.file_name().to_string_lossy().ends_with(".global_mgmt")
        })
        .map(|e| e.metadata().unwrap().permissions().mode() & 0o777)
        .collect();
    assert_eq!(mgmt, [0o600], "the run's global management segment");
    live.child.kill().unwrap();
    live.child.wait().unwrap();
    for pid in pids {
        assert!(reap_within(pid, Duration::from_secs(20)), "node {pid} outlived its launcher");
    }
    let scope = transport::RunScope::new(&id).unwrap();
    assert_eq!(scope.live_nodes(), 0);
    assert_nothing_left(&id);
    // What the dead launcher could not remove is private: in a 0700 directory of its own, in the
    // user's 0700 runtime directory.
    let runtime = transport::iox2::runtime_dir().unwrap();
    let mode = |p: &std::path::Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode(&runtime), 0o700);
    let files = runtime.join(format!("{id}.run"));
    assert_eq!(mode(&files), 0o700, "{}", files.display());
    // The next run removes them: their launcher is gone.
    let out = etcnet().args(["run", "--set", "steps=5", "--no-baseline"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(!files.exists(), "{} outlived the next run", files.display());
}

#[test]
fn a_run_past_its_timeout_is_stopped_naming_the_timeout_and_leaves_nothing() {
    let mut args = LONG_REALTIME.to_vec();
    args.extend(["--timeout-s", "3"]);
    let mut live = Live::run(&args);
    let pids: Vec<i32> = ["plant", "observer", "controller"].iter().map(|n| live.node_pid(n)).collect();
    live.wait_for("timed out after 3");
    let (status, stdout, stderr) = live.finish();
    assert_eq!(status.code(), Some(1), "{stderr}");
    for node in ["plant", "observer", "controller"] {
        assert!(
            stderr.lines().any(|l| l.starts_with(&format!("[{node}] ")) && l.contains("stopped by a signal")),
            "{node} was not stopped: {stderr}"
        );
    }
    for pid in pids {
        assert!(!pid_alive(pid), "node process {pid} outlived the run");
    }
    assert_nothing_left(&run_id(stdout.as_bytes()));
}
