//! Recordings: written through the in-memory backend and by the three processes, read back,
//! replayed node by node, inspected, and checked by the Python `mcap` reader.

use crate::common::{etcnet, scenario, tmp};
use proto::{Channel, NodeId, Pattern, Scenario};
use record::file::{self, Recording};
use record::log::Item;
use record::replay::replay;
use sim::simulate::simulate;
use std::sync::atomic::AtomicBool;

fn sim_recording(s: &Scenario) -> Recording {
    let (net, rec) = record::sim::record(s, "test".into());
    assert_eq!(net.run.records, simulate(s, Pattern::Networked).records, "recording does not change the run");
    rec
}

#[test]
fn a_simulated_recording_reads_back_whole_and_every_node_replays_identical() {
    let s = scenario("paper_kmax", &["steps=300"]);
    let rec = sim_recording(&s);
    let bytes = file::to_bytes(&rec).unwrap();
    let back = file::read(&bytes).unwrap().recording().unwrap();
    assert_eq!(back, rec);
    for node in NodeId::ALL {
        let r = replay(&back, node, &[], &AtomicBool::new(false)).unwrap().expect("not stopped");
        assert_eq!(r.first_difference(), None, "{node}");
        assert!(!r.recorded.is_empty());
        assert_eq!(r.recorded.len(), r.replayed.len());
    }
}

#[test]
fn a_flipped_byte_in_a_sent_frame_is_named() {
    let s = scenario("paper_kmax", &["steps=50"]);
    let mut rec = sim_recording(&s);
    let log = rec.nodes.iter_mut().find(|l| l.node == NodeId::Controller).unwrap();
    let frame = log
        .items
        .iter_mut()
        .filter_map(|i| match i {
            Item::Sent { channel: Channel::Control, frame, .. } => Some(frame),
            _ => None,
        })
        .nth(7)
        .unwrap();
    // Byte 16 is the lowest byte of u (after the header and k).
    frame[16] ^= 0x01;
    let back = file::read(&file::to_bytes(&rec).unwrap()).unwrap().recording().unwrap();
    let d = replay(&back, NodeId::Controller, &[], &AtomicBool::new(false))
        .unwrap()
        .expect("not stopped")
        .first_difference()
        .expect("a difference");
    assert_eq!((d.number, d.channel, d.k), (8, Channel::Control, Some(7)), "{d}");
    assert!(d.what.starts_with("field u: recorded"), "{d}");
}

// ---- The command line and the three processes.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

fn text(out: &Output) -> String {
    format!("{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

/// Whether the Python `mcap` reader is there to check files with.
fn python_mcap() -> bool {
    Command::new("python3").args(["-c", "import mcap"]).output().is_ok_and(|o| o.status.success())
}

/// Checks `file` with the Python `mcap` reader (tests/it/mcap_check.py), if it is installed.
fn python_check(file: &Path) {
    if !python_mcap() {
        let why =
            format!("python3 with the mcap package is not installed: {} not checked by it", file.display());
        crate::common::skip("the Python mcap check", &why);
        return;
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/it/mcap_check.py");
    let out = Command::new("python3").arg(script).arg(file).output().unwrap();
    assert!(out.status.success(), "the Python mcap reader refuses {}: {}", file.display(), text(&out));
    assert!(String::from_utf8_lossy(&out.stdout).contains("ok: "), "{}", text(&out));
}

fn replay_cli(file: &Path, node: &str, set: &[&str]) -> Output {
    let mut cmd = etcnet();
    cmd.arg("replay").arg(file).args(["--node", node]);
    for s in set {
        cmd.args(["--set", s]);
    }
    cmd.output().unwrap()
}

fn assert_identical(file: &Path) {
    for node in ["plant", "observer", "controller"] {
        let out = replay_cli(file, node, &[]);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{node}: {}", text(&out));
        let frames: u64 = stdout
            .lines()
            .find_map(|l| l.strip_prefix("identical: "))
            .and_then(|l| l.strip_suffix(" frames"))
            .unwrap_or_else(|| panic!("{node}: {stdout}"))
            .parse()
            .unwrap();
        assert!(frames > 0, "{node}: {stdout}");
    }
}

fn inspect_json(file: &Path) -> serde_json::Value {
    let out = etcnet().arg("inspect").arg(file).arg("--json").output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    serde_json::from_slice(&out.stdout).unwrap()
}

fn topic<'a>(inspection: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    inspection["topics"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["topic"] == name)
        .unwrap_or_else(|| panic!("no {name}"))
}

#[test]
fn a_recorded_run_replays_identical_node_by_node_in_lock_step_and_real_time() {
    for (tag, args) in [
        ("rec-ls", vec!["--set", "steps=300"]),
        ("rec-rt", vec!["--clock", "realtime", "--period-ms", "2", "--set", "steps=200"]),
    ] {
        let (file, summary) = (tmp(&format!("{tag}.mcap")), tmp(&format!("{tag}.json")));
        let out = etcnet()
            .arg("run")
            .args(&args)
            .arg("--no-baseline")
            .arg("--record")
            .arg(&file)
            .arg("--summary")
            .arg(&summary)
            .output()
            .unwrap();
        assert!(out.status.success(), "{tag}: {}", text(&out));
        assert!(String::from_utf8_lossy(&out.stderr).contains("recorded "), "{tag}: {}", text(&out));
        assert_identical(&file);
        python_check(&file);
        // Every frame the nodes counted is in the recording, once per receiver.
        let summary: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
        let inspection = inspect_json(&file);
        for link in summary["links"].as_array().unwrap() {
            let t = topic(
                &inspection,
                &format!("/{}/{}", link["channel"].as_str().unwrap(), link["to"].as_str().unwrap()),
            );
            assert_eq!(t["messages"], link["sent"]["messages"], "{tag}: {t}");
            assert_eq!(t["bytes"], link["sent"]["bytes"], "{tag}: {t}");
            assert_eq!(t["received"], link["received"]["messages"], "{tag}: {t}");
        }
        assert_eq!(inspection["run_id"], summary["run_id"]);
        assert_nothing_left(summary["run_id"].as_str().unwrap());
    }
}

/// `rec` with one byte of the controller's 8th control frame flipped, written to a file.
fn with_a_flipped_byte(rec: &Recording, name: &str) -> PathBuf {
    let mut rec = rec.clone();
    let log = rec.nodes.iter_mut().find(|l| l.node == NodeId::Controller).unwrap();
    let mut controls = log.items.iter_mut().filter_map(|i| match i {
        Item::Sent { channel: Channel::Control, frame, .. } => Some(frame),
        _ => None,
    });
    controls.nth(7).unwrap()[16] ^= 0x01;
    let path = tmp(name);
    std::fs::write(&path, file::to_bytes(&rec).unwrap()).unwrap();
    path
}

#[test]
fn replay_names_the_frame_that_differs_and_exits_1() {
    let good = tmp("flip-good.mcap");
    let out =
        etcnet().args(["run", "--set", "steps=40", "--no-baseline", "--record"]).arg(&good).output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let rec = file::read(&std::fs::read(&good).unwrap()).unwrap().recording().unwrap();
    let bad = with_a_flipped_byte(&rec, "flip-bad.mcap");
    let out = replay_cli(&bad, "controller", &[]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("frame 8 differs: control k = 7: field u: recorded "), "{err}");
    assert!(err.contains(", replayed "), "{err}");
    // The others did not send it: the plant and the observer received it, as recorded.
    assert_eq!(replay_cli(&bad, "plant", &[]).status.code(), Some(0));
}

/// The MCAP file `bytes` with byte `i` of its first chunk's (compressed) records flipped and the
/// data section's CRC made right again, so that only the chunk's own CRC can tell; `None` past
/// the chunk's records.
fn flipped_in_a_chunk(bytes: &[u8], i: usize) -> Option<Vec<u8>> {
    let u64_at = |at: usize| u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize;
    let (mut at, mut records) = (8, None);
    // Records after the magic: opcode, length, body; a chunk (0x06) is start and end time,
    // uncompressed size and CRC, compression, then its records' length and bytes.
    let data_end = loop {
        let (op, body) = (bytes[at], at + 9);
        if op == 0x06 && records.is_none() {
            let compression = u32::from_le_bytes(bytes[body + 28..body + 32].try_into().unwrap()) as usize;
            let len_at = body + 32 + compression;
            records = Some((len_at + 8, u64_at(len_at)));
        }
        if op == 0x0f {
            break at;
        }
        at = body + u64_at(at + 1);
    };
    let crc_at = data_end + 9;
    assert_eq!(
        crc32fast::hash(&bytes[..data_end]).to_le_bytes(),
        bytes[crc_at..crc_at + 4],
        "the data section's CRC, as this test computes it"
    );
    let (start, len) = records.expect("a chunk");
    let mut out = bytes.to_vec();
    *out.get_mut(start + i).filter(|_| i < len)? ^= 0x5a;
    let crc = crc32fast::hash(&out[..data_end]);
    out[crc_at..crc_at + 4].copy_from_slice(&crc.to_le_bytes());
    Some(out)
}

#[test]
fn inspect_of_a_truncated_or_corrupt_file_says_what_is_wrong_and_exits_2() {
    let s = scenario("paper_kmax", &["steps=60"]);
    let bytes = file::to_bytes(&sim_recording(&s)).unwrap();
    for cut in (0..bytes.len()).step_by((bytes.len() / 400).max(1)).chain(bytes.len() - 16..bytes.len()) {
        assert!(file::read(&bytes[..cut]).is_err(), "a file cut at {cut} of {} bytes was read", bytes.len());
    }
    // Every flipped byte is refused, never read as a recording that differs: the CRCs of the
    // chunks (of what they decompress to), of the data section and of the summary cover every
    // byte but the magic, which is checked as well. Most are caught by a CRC alone: a flip in a
    // message's bytes decompresses and parses.
    let mut by_crc = Vec::new();
    for at in (0..bytes.len()).step_by((bytes.len() / 400).max(1)) {
        let mut flipped = bytes.clone();
        flipped[at] ^= 0x5a;
        match file::read(&flipped) {
            Ok(_) => panic!("a file with byte {at} of {} flipped was read", bytes.len()),
            Err(e) if e.contains("CRC failed") => by_crc.push(flipped),
            Err(_) => {}
        }
    }
    assert!(!by_crc.is_empty(), "no flip was caught by a CRC");
    // The chunks' own CRCs, with the data section's made right: every flip in a chunk refused.
    let mut by_chunk_crc = 0;
    let step = (bytes.len() / 400).max(1);
    for (i, flipped) in (0..).step_by(step).map_while(|i| flipped_in_a_chunk(&bytes, i).map(|f| (i, f))) {
        match file::read(&flipped) {
            Ok(_) => panic!("a file with byte {i} of its first chunk flipped was read"),
            Err(e) => by_chunk_crc += usize::from(e.contains("Chunk CRC failed")),
        }
    }
    assert!(by_chunk_crc > 0, "no flip in a chunk was caught by its CRC");
    let cut = tmp("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let not = tmp("not.mcap");
    std::fs::write(&not, b"name = \"paper\"\n").unwrap();
    let crc = tmp("crc.mcap");
    std::fs::write(&crc, &by_crc[by_crc.len() / 2]).unwrap();
    for (path, says) in [
        (&cut, "truncated"),
        (&not, "not an MCAP file"),
        (&crc, "CRC failed"),
        (&tmp("none.mcap"), "cannot read"),
    ] {
        for cmd in [vec!["inspect"], vec!["replay", "--node", "plant"]] {
            let out = etcnet().args(&cmd[..1]).arg(path).args(&cmd[1..]).output().unwrap();
            assert_eq!(out.status.code(), Some(2), "{cmd:?} {}: {}", path.display(), text(&out));
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(err.contains(says) && err.contains(&path.display().to_string()), "{err}");
        }
    }
}

#[test]
fn replay_with_a_changed_parameter_says_how_the_outputs_diverge() {
    let file = tmp("set.mcap");
    let out = etcnet()
        .args(["sim", "--pattern", "networked", "--scenario", "paper_kmax", "--set", "steps=200", "--record"])
        .arg(&file)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    python_check(&file);
    let out = replay_cli(&file, "controller", &["action.gamma_a=0.5"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", text(&out));
    assert!(stdout.contains("with action.gamma_a=0.5:"), "{stdout}");
    let line = stdout
        .lines()
        .find(|l| l.trim_start().starts_with("control: "))
        .unwrap_or_else(|| panic!("{stdout}"));
    assert!(
        line.contains("200 recorded, 200 replayed;")
            && line.contains("the first at k = ")
            && line.contains("largest difference"),
        "{line}"
    );
    // Unchanged, the same command says nothing differs.
    let same = replay_cli(&file, "controller", &["action.gamma_a=0.28"]);
    assert!(
        String::from_utf8_lossy(&same.stdout).contains("control: 200 recorded, 200 replayed, all identical"),
        "{}",
        text(&same)
    );
    let out = replay_cli(&file, "controller", &["n=3"]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(String::from_utf8_lossy(&out.stderr).contains("n = 3"), "{}", text(&out));
}

/// Waits for `child` to exit, at most `limit`.
fn wait(child: &mut Child, limit: Duration, what: &str) -> std::process::ExitStatus {
    let until = Instant::now() + limit;
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        if Instant::now() > until {
            let _ = child.kill();
            panic!("{what} did not end within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Starts node `node` of run `id` by hand, its report and recording into `dir`, its log into
/// `dir/NODE.log` (for [`wait`]'s message).
fn node_by_hand(id: &str, node: &str, set: &[&str], dir: &Path) -> Child {
    let mut cmd = etcnet();
    cmd.args(["node", node, "--run-id", id, "--scenario", "paper_kmax", "--out"])
        .arg(dir)
        .arg("--record-dir")
        .arg(dir);
    for s in set {
        cmd.args(["--set", s]);
    }
    let log = std::fs::File::create(dir.join(format!("{node}.log"))).unwrap();
    cmd.stderr(log).spawn().unwrap()
}

/// Waits for the nodes started by [`nodes_by_hand`] (in its order) to end, each successfully,
/// else shows its log.
fn wait_nodes(nodes: &mut [Child], dir: &Path) {
    for (child, node) in nodes.iter_mut().zip(["plant", "observer", "controller"]) {
        let status = wait(child, Duration::from_secs(60), node);
        let log = std::fs::read_to_string(dir.join(format!("{node}.log"))).unwrap_or_default();
        assert!(status.success(), "{node}: {status}\n{log}");
    }
}

/// Starts the three nodes of run `id` by hand, reports and recordings into `dir`.
fn nodes_by_hand(id: &str, set: &[&str], dir: &Path) -> Vec<Child> {
    ["plant", "observer", "controller"].iter().map(|node| node_by_hand(id, node, set, dir)).collect()
}

/// The node reports and row streams in `dir` against the in-process run's: trace rows and
/// counts bit for bit.
fn assert_same_as_sim(dir: &Path, s: &Scenario) {
    let sim = sim::simulate::networked_reports(s).reports;
    let got = launch::reports::read_dir(dir).unwrap();
    assert_eq!(got.len(), sim.len(), "a report per node");
    for (g, w) in got.iter().zip(&sim) {
        assert_eq!(g.error, None, "{}", g.node);
        let (rows, _) = launch::stream::read_rows(dir, g.node).unwrap();
        assert!(g.rows.is_empty(), "{}: the report holds no rows, its stream does", g.node);
        assert_eq!((g.steps, &rows), (w.steps, &w.rows), "{}: trace differs", g.node);
        assert_eq!(
            (&g.sent, &g.received, &g.rejected, &g.stale),
            (&w.sent, &w.received, &w.rejected, &w.stale),
            "{}: counts differ",
            g.node
        );
    }
}

fn assert_nothing_left(id: &str) {
    let scope = transport::RunScope::new(id).unwrap();
    let until = Instant::now() + Duration::from_secs(10);
    while !scope.leftovers().is_empty() && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(scope.leftovers(), Vec::<PathBuf>::new(), "run {id} left files behind");
}

#[test]
fn topic_echo_on_a_live_run_leaves_it_bit_for_bit_unchanged_and_report_prints_its_table() {
    let id = format!("echo{}", std::process::id());
    let set = ["steps=300"];
    let s = scenario("paper_kmax", &set);
    let dir = tmp("echo-out");
    std::fs::create_dir_all(&dir).unwrap();
    // The echo comes first and waits for the run. The plant makes the output channel, then
    // waits for the observer before it sends a frame; the observer is started once the echo
    // says it is attached: it sees every frame.
    let mut echo = etcnet()
        .args(["topic", "echo", "output", "--json", "--run-id", &id])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let echo_lines = crate::common::stderr_lines(&mut echo);
    let mut nodes = vec![node_by_hand(&id, "plant", &set, &dir)];
    // (The echo gives up 30 s after its start, and its lines end.)
    let attached = echo_lines.iter().find(|l| l.starts_with("attached to"));
    assert_eq!(attached, Some(format!("attached to etcnet/output of run {id}")), "{:?}", echo.try_wait());
    nodes.extend(["observer", "controller"].map(|node| node_by_hand(&id, node, &set, &dir)));
    wait_nodes(&mut nodes, &dir);
    let mut out = echo.wait_with_output().unwrap();
    out.stderr = echo_lines.iter().collect::<Vec<_>>().join("\n").into_bytes();
    assert!(out.status.success(), "{}", text(&out));
    let plant = sim::simulate::networked_reports(&s).reports[0].clone();
    let proto::report::Rows::Plant(rows) = &plant.rows else { panic!() };
    let echoed: Vec<(u64, f64)> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| {
            let json = l.strip_prefix("output ").unwrap_or_else(|| panic!("not an output frame: {l}"));
            let v: serde_json::Value = serde_json::from_str(json).unwrap_or_else(|e| panic!("{e}: {l}"));
            (v["k"].as_u64().unwrap(), v["y"].as_f64().unwrap())
        })
        .collect();
    let want: Vec<(u64, f64)> = rows.rows().map(|(r, _)| (r.k, r.y)).collect();
    // Attached before the plant could send: every output frame, as sent.
    assert_eq!(echoed, want, "the echo shows every output frame as sent");
    assert!(
        String::from_utf8_lossy(&out.stderr)
            .contains(&format!("{} frames of etcnet/output (the run's publisher has left)", echoed.len())),
        "{}",
        text(&out)
    );
    assert_same_as_sim(&dir, &s);
    assert_nothing_left(&id);

    let out = etcnet().arg("report").arg(&dir).output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let table = String::from_utf8_lossy(&out.stdout);
    let sim = simulate(&s, Pattern::Networked);
    let events = sim.records.iter().filter(|r| r.event).count();
    assert!(
        table.starts_with(&format!("run {id}: scenario paper_kmax, networked pattern, lock-step clock\n")),
        "{table}"
    );
    assert!(table.contains(&format!("steps 300   events {events}   ")), "{table}");
    assert!(table.contains(&format!("MSTE {:.6}", sim::summary::Figures::of(&sim).mste)), "{table}");
    assert!(
        table.lines().any(
            |l| l.starts_with("output   plant -> observer") && l.split_whitespace().nth(4) == Some("300")
        ),
        "{table}"
    );
    // What the nodes recorded meanwhile, merged, replays identical.
    let file = tmp("by-hand.mcap");
    let out = etcnet().arg("merge").arg(&dir).arg("--out").arg(&file).output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    assert_identical(&file);
    python_check(&file);
    let missing = etcnet().arg("report").arg(tmp("no-such-dir")).output().unwrap();
    assert_eq!(missing.status.code(), Some(2), "{}", text(&missing));
    assert!(String::from_utf8_lossy(&missing.stderr).contains("plant.report"), "{}", text(&missing));
}

#[test]
fn a_monitor_that_never_reads_neither_holds_up_nor_changes_a_run() {
    use transport::iox2::{MONITOR_DEPTH, Monitor};
    let id = format!("stall{}", std::process::id());
    let set = ["steps=1500"];
    let s = scenario("paper_kmax", &set);
    let dir = tmp("stall-out");
    std::fs::create_dir_all(&dir).unwrap();
    let scope = transport::RunScope::new(&id).unwrap();
    let mut nodes = nodes_by_hand(&id, &set, &dir);
    // Attached as soon as the controller publishes control, then never read: its queue fills
    // after MONITOR_DEPTH frames, and the controller must go on regardless.
    let mut stalled = Monitor::attach(&scope, "control", Duration::from_secs(30), &|| false).unwrap();
    wait_nodes(&mut nodes, &dir);
    assert_same_as_sim(&dir, &s);
    let held = std::iter::from_fn(|| stalled.try_recv().unwrap()).count();
    assert_eq!(held, MONITOR_DEPTH, "the monitor's queue was full");
    drop(stalled);
    // The nodes left the run's files to the last one out: the monitor's owner.
    scope.cleanup().unwrap();
    assert_nothing_left(&id);
}
