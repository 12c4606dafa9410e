//! SIGINT and SIGTERM of the commands that work in one process or with helper processes of their
//! own (`fleet`, `fleet-sweep`, `sweep`, `link-sweep`, `replay`, `bench`): each says that it was
//! interrupted, exits 1, writes none of the files it writes whole at its end and leaves nothing
//! behind; SIGINT stops it even when it was started with SIGINT ignored (a background job).
//! (`sim` and `run` have their own tests: `cli.rs`, `processes.rs`.)

use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;

use crate::common::{assert_nothing_left, pid_alive, tmp, tmp_dir};

/// A run that would take minutes: the signal always comes in the middle of it.
const LONG: &str = "steps=10000000";

/// The signals process `pid` catches (its `SigCgt` mask), or `None` once it has ended.
fn caught(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let mask = status.lines().find_map(|l| l.strip_prefix("SigCgt:"))?;
    u64::from_str_radix(mask.trim(), 16).ok()
}

/// Waits (bounded) until `child` catches SIGINT and SIGTERM: from then on a signal is a request
/// to stop, not the end of the process.
fn wait_for_handlers(child: &mut Child) {
    let both = (1 << (Signal::SIGINT as u64 - 1)) | (1 << (Signal::SIGTERM as u64 - 1));
    let start = Instant::now();
    while caught(child.id()).is_none_or(|m| m & both != both) {
        if let Some(status) = child.try_wait().unwrap() {
            panic!("ended before it caught SIGINT and SIGTERM: {status}");
        }
        assert!(start.elapsed() < Duration::from_secs(60), "no handler of SIGINT and SIGTERM in 60 s");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// `etcnet ARGS` (through `sh` with SIGINT ignored if `ignoring`), once it catches the signals.
fn started(args: &[&str], ignoring: bool) -> Child {
    let bin = env!("CARGO_BIN_EXE_etcnet");
    let mut command = match ignoring {
        // `trap '' INT` ignores SIGINT in the shell and in what it execs, as `nohup` and `&` do.
        true => {
            let mut c = Command::new("sh");
            c.args(["-c", "trap '' INT; exec \"$0\" \"$@\"", bin]).args(args);
            c
        }
        false => {
            let mut c = Command::new(bin);
            c.args(args);
            c
        }
    };
    let mut child = command.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    wait_for_handlers(&mut child);
    child
}

/// Sends `signal` to `child` and waits for its end (bounded by the test harness).
fn interrupted(child: Child, signal: Signal) -> Output {
    kill(Pid::from_raw(child.id() as i32), signal).unwrap();
    child.wait_with_output().unwrap()
}

/// Exit 1, the message, no panic.
fn assert_interrupted(out: &Output, what: &str) {
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{what}: {}\n{e}", out.status);
    assert!(e.contains("interrupted by a signal") && e.contains("nothing written"), "{what}: {e}");
    assert!(!e.contains("panicked"), "{what}: {e}");
}

fn entries(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect()
}

#[test]
fn fleet_ends_on_either_signal_and_on_sigint_when_started_ignoring_it() {
    for (signal, ignoring) in [(Signal::SIGINT, false), (Signal::SIGTERM, false), (Signal::SIGINT, true)] {
        let summary = tmp("fleet.json");
        let s = summary.to_str().unwrap();
        let child = started(&["fleet", "--loops", "2", "--set", LONG, "--summary", s], ignoring);
        let out = interrupted(child, signal);
        let what = format!("fleet, {signal}, SIGINT ignored: {ignoring}");
        assert_interrupted(&out, &what);
        assert!(String::from_utf8_lossy(&out.stderr).contains(" loop-steps"), "{what}");
        assert!(!summary.exists(), "{what}: no summary of an unfinished fleet");
        assert!(entries(summary.parent().unwrap()).is_empty(), "{what}: no temporary file left");
    }
}

#[test]
fn the_sweeps_end_on_a_signal_with_nothing_in_their_directories() {
    let runs: [(&str, &[&str]); 3] = [
        ("sweep", &["--grid", "trigger.gamma=0,1,2"]),
        ("link-sweep", &["--axis", "link.event.loss=0,0.1", "--scheme", "paper_watch"]),
        ("fleet-sweep", &["--capacity", "1,2", "--loops", "1"]),
    ];
    for (command, args) in runs {
        for signal in [Signal::SIGINT, Signal::SIGTERM] {
            let dir = tmp_dir(&format!("{command}-{signal}"));
            let mut all = vec![command, "--set", LONG, "--out", dir.to_str().unwrap()];
            all.extend(args);
            let out = interrupted(started(&all, false), signal);
            assert_interrupted(&out, &format!("{command}, {signal}"));
            assert!(out.stdout.is_empty(), "{command}: no table of a sweep that did not end");
            assert_eq!(entries(&dir), Vec::<String>::new(), "{command}, {signal}");
            std::fs::remove_dir_all(&dir).unwrap();
        }
    }
}

/// A recording of a networked simulation of `steps` steps, in the test directory as `name`.
fn recording(name: &str, steps: u64) -> std::path::PathBuf {
    let rec = tmp(name);
    let steps = format!("steps={steps}");
    let made = crate::common::etcnet_output(&[
        "sim",
        "--pattern",
        "networked",
        "--set",
        &steps,
        "--record",
        rec.to_str().unwrap(),
    ]);
    assert!(made.status.success(), "{}", crate::common::both(&made));
    rec
}

/// The signal comes while the recording is read or replayed: either way, the replay does not
/// end with a verdict.
#[test]
fn replay_ends_on_a_signal() {
    let rec = recording("long.mcap", 20_000);
    let out =
        interrupted(started(&["replay", rec.to_str().unwrap(), "--node", "observer"], false), Signal::SIGINT);
    assert_interrupted(&out, "replay");
    assert!(out.stdout.is_empty(), "no verdict on a replay that did not end");
    std::fs::remove_file(&rec).unwrap();
}

#[test]
fn view_of_a_recording_ends_on_either_signal_and_on_sigint_when_started_ignoring_it() {
    let rec = recording("view.mcap", 300);
    for (signal, ignoring) in [(Signal::SIGINT, false), (Signal::SIGTERM, false), (Signal::SIGINT, true)] {
        let view = started(&["view", rec.to_str().unwrap(), "--addr", "127.0.0.1:0"], ignoring);
        let out = interrupted(view, signal);
        let e = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "view, {signal}, SIGINT ignored: {ignoring}: {}\n{e}", out.status);
        assert!(!e.contains("panicked"), "{e}");
    }
    std::fs::remove_file(&rec).unwrap();
}

/// The bench's peer process started with `flag peer` (e.g. `--peer pong`), once the bench has
/// started it: its pid and run id.
fn peer_of(bench: &mut Child, flag: &str, peer: &str) -> (i32, String) {
    let start = Instant::now();
    loop {
        if let Some(status) = bench.try_wait().unwrap() {
            panic!("the bench ended before it started its {flag} {peer} process: {status}");
        }
        let children = std::fs::read_to_string(format!("/proc/{0}/task/{0}/children", bench.id()));
        for pid in children.unwrap_or_default().split_whitespace() {
            let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
            let args: Vec<String> =
                cmd.split(|&b| b == 0).map(|a| String::from_utf8_lossy(a).into_owned()).collect();
            if args.windows(2).any(|w| w == [flag, peer]) {
                let id = args.windows(2).find(|w| w[0] == "--run-id").expect("the peer's run id")[1].clone();
                return (pid.parse().unwrap(), id);
            }
        }
        assert!(start.elapsed() < Duration::from_secs(120), "no {flag} {peer} process in 120 s");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn bench_ends_on_a_signal_with_its_peer_stopped_and_its_files_removed() {
    for signal in [Signal::SIGINT, Signal::SIGTERM] {
        let args = ["bench", "--steps", "300", "--rounds", "100000000", "--repeat", "1", "--no-zenoh"];
        let mut bench = started(&[&args[..], &["--no-realtime"]].concat(), false);
        let (pong, run_id) = peer_of(&mut bench, "--peer", "pong");
        let out = interrupted(bench, signal);
        assert_interrupted(&out, &format!("bench, {signal}"));
        assert!(!pid_alive(pong), "{signal}: the pong peer {pong} is still there");
        assert_nothing_left(&run_id);
    }
}

/// The Zenoh rows: the signal comes while the bench waits for its raw Zenoh ping, whose pong is
/// held stopped (SIGSTOP), so that the ping can never finish on its own: the bench kills both
/// and removes its namespaces on the way out.
#[cfg(feature = "zenoh")]
#[test]
fn bench_ends_on_a_signal_in_its_zenoh_rows_with_its_peers_killed_and_its_namespaces_removed() {
    let args = ["bench", "--steps", "300", "--rounds", "2000", "--repeat", "1", "--no-realtime"];
    let mut bench = started(&args, false);
    let launcher = bench.id();
    let (pong, _) = peer_of(&mut bench, "--zenoh-peer", "zenoh-pong");
    // Whatever happens below, the stopped pong does not outlive the test.
    let _held = crate::common::Stopped(pong);
    kill(Pid::from_raw(pong), Signal::SIGSTOP).unwrap();
    let (ping, _) = peer_of(&mut bench, "--zenoh-peer", "zenoh-ping");
    let out = interrupted(bench, Signal::SIGINT);
    assert_interrupted(&out, "bench, Zenoh rows");
    for (what, pid) in [("pong", pong), ("ping", ping)] {
        assert!(!pid_alive(pid), "the Zenoh {what} process {pid} is still there");
    }
    assert_eq!(crate::common::namespaces_of(launcher), Vec::<String>::new(), "namespaces left behind");
}
