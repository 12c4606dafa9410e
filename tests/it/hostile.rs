//! Hostile inputs and output paths (issue 22): the real binary on crafted files, planted links,
//! FIFOs and absurd counts, each refused with the right exit code and a message naming what is
//! wrong. The cases that need another user run as root; elsewhere they say they skipped (and fail
//! under `CI=true`). A child that could hang (a FIFO) runs under a deadline and is killed at it.

use std::io::Write;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use crate::common::{both, etcnet, tmp, tmp_dir};

/// How long any of these commands may take: each is refused up front, or is a short run.
const LIMIT: Duration = Duration::from_secs(120);

/// `etcnet ARGS` to its end, killed (and the test failed) if it is still running after [`LIMIT`].
fn bounded(args: &[&str]) -> Output {
    bounded_cmd(etcnet().args(args))
}

fn bounded_cmd(cmd: &mut Command) -> Output {
    let child = cmd.stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    let pid = child.id() as i32;
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(child.wait_with_output());
    });
    match rx.recv_timeout(LIMIT) {
        Ok(out) => out.unwrap(),
        Err(_) => {
            // SAFETY: kill takes a pid and a signal; the child is ours and not yet reaped.
            unsafe { libc::kill(pid, libc::SIGKILL) };
            panic!("etcnet {:?} did not end within {LIMIT:?} (killed)", cmd.get_args().collect::<Vec<_>>());
        }
    }
}

/// Asserts that `out` exited with `code` and said every one of `words`.
fn assert_refused(out: &Output, code: i32, words: &[&str]) {
    let text = both(out);
    assert_eq!(out.status.code(), Some(code), "{text}");
    for w in words {
        assert!(text.contains(w), "no `{w}` in: {text}");
    }
}

/// Whether this test may act as another user (root only); if not, says it skipped, or fails
/// under `CI=true`.
fn root_or_skip(test: &str) -> bool {
    if crate::common::is_root() {
        return true;
    }
    crate::common::skip(test, "needs root (to make a file another user's)");
    false
}

fn mkfifo(path: &Path) {
    let c = std::ffi::CString::new(path.as_os_str().as_encoded_bytes()).unwrap();
    // SAFETY: c is a NUL-terminated path that lives across the call.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0, "mkfifo {}", path.display());
}

fn chown_nobody(path: &Path) {
    let ok = Command::new("chown").arg("-h").arg("nobody").arg(path).status().unwrap().success();
    assert!(ok, "chown -h nobody {}", path.display());
}

/// A short in-process run writing to `flag PATH`.
fn sim_writing(flag: &str, path: &Path) -> Output {
    bounded(&["sim", "--set", "steps=20", flag, path.to_str().unwrap()])
}

#[test]
fn a_symlink_of_another_user_in_a_sticky_directory_is_not_followed() {
    if !root_or_skip("a_symlink_of_another_user_in_a_sticky_directory_is_not_followed") {
        return;
    }
    let sticky = Path::new("/tmp");
    assert_eq!(
        std::fs::metadata(sticky).unwrap().mode() & 0o1002,
        0o1002,
        "/tmp is sticky and world-writable"
    );
    let target = tmp("precious.txt");
    std::fs::write(&target, "precious\n").unwrap();
    for (name, to) in [("file", target.as_path()), ("device", Path::new("/dev/null"))] {
        let link = sticky.join(format!("etcnet-hostile-{}-{name}.csv", std::process::id()));
        let _ = std::fs::remove_file(&link);
        std::os::unix::fs::symlink(to, &link).unwrap();
        chown_nobody(&link);
        let out = sim_writing("--trace", &link);
        let kept = std::fs::symlink_metadata(&link).map(|m| m.file_type().is_symlink());
        let _ = std::fs::remove_file(&link);
        assert_refused(&out, 1, &[link.to_str().unwrap(), "symlink of another user", "refusing to follow"]);
        assert!(kept.unwrap(), "{name}: the link is left as it was");
    }
    assert_eq!(std::fs::read_to_string(&target).unwrap(), "precious\n");
}

#[test]
fn a_device_is_written_only_when_named_and_dev_stdout_still_is() {
    let dir = tmp_dir("devices");
    let link = dir.join("x.csv");
    std::os::unix::fs::symlink("/dev/null", &link).unwrap();
    let out = sim_writing("--trace", &link);
    assert_refused(&out, 1, &["x.csv", "character device", "not a regular file"]);
    let out = sim_writing("--trace", Path::new("/dev/stdout"));
    assert!(out.status.success(), "{}", both(&out));
    assert!(String::from_utf8_lossy(&out.stdout).starts_with("k,"), "{}", both(&out));
}

#[test]
fn a_fifo_at_an_output_path_is_refused_without_hanging() {
    let fifo = tmp("summary.json");
    mkfifo(&fifo);
    let out = sim_writing("--summary", &fifo);
    assert_refused(&out, 1, &["summary.json", "a FIFO"]);
}

#[test]
fn a_file_writable_by_others_is_replaced_with_this_user_s_permissions() {
    let path = tmp("shared.json");
    std::fs::write(&path, "{}").unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o666)).unwrap();
    if crate::common::is_root() {
        chown_nobody(&path);
    }
    let out = sim_writing("--summary", &path);
    assert!(out.status.success(), "{}", both(&out));
    let m = std::fs::metadata(&path).unwrap();
    assert_eq!(m.mode() & 0o022, 0, "0{:o}: the replacement is still writable by others", m.mode() & 0o777);
    // SAFETY: geteuid has no preconditions.
    assert_eq!(m.uid(), unsafe { libc::geteuid() });
}

/// A directory holding `plant.rec` with `bytes`.
fn log_dir(bytes: &[u8]) -> PathBuf {
    let dir = tmp_dir("logs");
    std::fs::write(dir.join("plant.rec"), bytes).unwrap();
    dir
}

#[test]
fn a_node_log_with_a_huge_header_length_is_refused_naming_it() {
    // The magic, the plant's variant, then a string length of i64::MAX (bincode's varint: 0xfd
    // and eight bytes): it used to abort allocating 9223372036854775807 bytes (exit 134).
    let mut bytes = b"ETCNLOG1\x00\xfd".to_vec();
    bytes.extend((i64::MAX as u64).to_le_bytes());
    bytes.extend([0u8; 32]);
    let dir = log_dir(&bytes);
    let out = bounded(&["merge", dir.to_str().unwrap(), "--out", tmp("out.mcap").to_str().unwrap()]);
    assert_refused(&out, 2, &["plant.rec", "bad header"]);
}

#[test]
fn logs_and_reports_that_are_devices_or_fifos_are_refused_at_once() {
    let dir = tmp_dir("zero");
    std::os::unix::fs::symlink("/dev/zero", dir.join("plant.rec")).unwrap();
    let out = bounded(&["merge", dir.to_str().unwrap(), "--out", tmp("a.mcap").to_str().unwrap()]);
    assert_refused(&out, 2, &["plant.rec", "character device"]);

    let fifo_dir = tmp_dir("fifo");
    mkfifo(&fifo_dir.join("plant.rec"));
    let out = bounded(&["merge", fifo_dir.to_str().unwrap(), "--out", tmp("b.mcap").to_str().unwrap()]);
    assert_refused(&out, 2, &["plant.rec", "a FIFO"]);

    let reports = tmp_dir("reports");
    std::os::unix::fs::symlink("/dev/zero", reports.join("plant.report")).unwrap();
    let out = bounded(&["report", reports.to_str().unwrap()]);
    assert_refused(&out, 2, &["plant.report", "character device"]);
}

/// An MCAP record: opcode, length, body.
fn record(opcode: u8, body: &[u8]) -> Vec<u8> {
    let mut r = vec![opcode];
    r.extend((body.len() as u64).to_le_bytes());
    r.extend(body);
    r
}

fn mcap_string(s: &str) -> Vec<u8> {
    let mut b = (s.len() as u32).to_le_bytes().to_vec();
    b.extend(s.as_bytes());
    b
}

#[test]
fn a_small_recording_whose_chunk_claims_too_much_is_refused_before_decompressing() {
    // 17 MiB of zeros (empty records of an unknown opcode) compressed by zstd to a few hundred
    // bytes: one chunk past the 16 MiB a chunk of a recording holds.
    let size = (17usize << 20) / 9 * 9;
    let mut zstd = Command::new("zstd")
        .args(["-q", "-c", "-"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("the zstd command");
    let mut input = zstd.stdin.take().unwrap();
    let writer = std::thread::spawn(move || input.write_all(&vec![0u8; size]).unwrap());
    let compressed = zstd.wait_with_output().unwrap().stdout;
    writer.join().unwrap();
    let mut chunk = Vec::new();
    chunk.extend(0u64.to_le_bytes()); // message start time
    chunk.extend(0u64.to_le_bytes()); // message end time
    chunk.extend((size as u64).to_le_bytes()); // uncompressed size
    chunk.extend(0u32.to_le_bytes()); // no CRC
    chunk.extend(mcap_string("zstd"));
    chunk.extend((compressed.len() as u64).to_le_bytes());
    chunk.extend(&compressed);
    let magic = b"\x89MCAP0\r\n";
    let mut file = magic.to_vec();
    file.extend(record(0x01, &[mcap_string(""), mcap_string("crafted")].concat()));
    file.extend(record(0x06, &chunk));
    file.extend(record(0x0F, &0u32.to_le_bytes()));
    file.extend(record(0x02, &[0u8; 20]));
    file.extend(magic);
    let path = tmp("crafted.mcap");
    std::fs::write(&path, &file).unwrap();
    for cmd in [&["inspect"][..], &["replay", "--node", "plant"]] {
        let out = bounded(&[cmd, &[path.to_str().unwrap()]].concat());
        assert_refused(&out, 2, &["crafted.mcap", "over the limit of 16777216 bytes"]);
    }
}

#[test]
fn absurd_counts_are_refused_up_front() {
    for loops in ["18446744073709551615", "100000000", "4000000"] {
        let out = bounded(&["fleet", "--loops", loops, "--set", "steps=10"]);
        assert_refused(&out, 2, &[&format!("--loops {loops}"), "GiB"]);
    }
    let out = bounded(&["run", "--cpus", "0-4294967295", "--set", "steps=10"]);
    assert_refused(&out, 2, &["CPU 4294967295", "largest CPU"]);
    let out = bounded(&["node", "plant", "--run-id", "x", "--cpus", "0-18446744073709551615"]);
    assert_refused(&out, 2, &["largest CPU"]);
    let dir = tmp_dir("sweep");
    let out = bounded(&["fleet-sweep", "--capacity", "1000000001", "--out", dir.to_str().unwrap()]);
    assert_refused(&out, 2, &["1000000001", "[1, 1000000000]"]);
    // A valid u64 seed is taken (TOML's integers stop at i64::MAX).
    let out = bounded(&["sim", "--set", "steps=20", "--set", "link.seed=18446744073709551615"]);
    assert!(out.status.success(), "{}", both(&out));
}

#[test]
fn a_run_that_measured_nothing_fails_saying_why() {
    let out = bounded(&[
        "run",
        "--clock",
        "realtime",
        "--period-ms",
        "1",
        "--set",
        "steps=50",
        "--set",
        "link.output.loss=1",
        "--no-baseline",
    ]);
    assert_refused(&out, 1, &["nothing was measured", "the observer decided 0 steps"]);
}

#[test]
fn a_bad_run_id_is_bad_input() {
    let long = "a".repeat(300);
    for id in ["*", "a/b", "../../etc/x", "", long.as_str()] {
        let out = bounded(&["node", "plant", "--run-id", id]);
        assert_refused(&out, 2, &["run id"]);
    }
}

/// Runs the three nodes of run `id` by hand into `dir` (lock-step, short), each bounded.
fn nodes_into(id: &str, dir: &Path) {
    let children: Vec<_> = ["plant", "observer", "controller"]
        .iter()
        .map(|node| {
            let mut cmd = etcnet();
            cmd.args([
                "node",
                node,
                "--run-id",
                id,
                "--scenario",
                "paper_kmax",
                "--set",
                "steps=50",
                "--out",
            ])
            .arg(dir);
            std::thread::spawn(move || bounded_cmd(&mut cmd))
        })
        .collect();
    for c in children {
        let out = c.join().unwrap();
        assert!(out.status.success(), "{}", both(&out));
    }
}

#[test]
fn report_names_a_broken_stream_or_report_as_bad_input() {
    let dir = tmp_dir("out");
    nodes_into(&format!("h{}", std::process::id()), &dir);
    let ok = bounded(&["report", dir.to_str().unwrap()]);
    assert!(ok.status.success(), "{}", both(&ok));
    // The observer's stream cut short (as a full disk leaves it): a broken file, not a failed run.
    let rows = dir.join("observer.rows");
    let bytes = std::fs::read(&rows).unwrap();
    std::fs::write(&rows, &bytes[..bytes.len() - 3]).unwrap();
    let out = bounded(&["report", dir.to_str().unwrap()]);
    assert_refused(&out, 2, &["observer.rows", "cut short or corrupt"]);
    // Corrupt in the middle.
    let mut bad = bytes.clone();
    let mid = bad.len() / 2;
    bad[mid..mid + 16].fill(0xff);
    std::fs::write(&rows, &bad).unwrap();
    let out = bounded(&["report", dir.to_str().unwrap()]);
    assert_refused(&out, 2, &["observer.rows"]);
    // An empty report (what a full disk left before reports were written whole).
    std::fs::write(&rows, &bytes).unwrap();
    std::fs::write(dir.join("plant.report"), b"").unwrap();
    let out = bounded(&["report", dir.to_str().unwrap()]);
    assert_refused(&out, 2, &["plant.report"]);
}

#[test]
fn a_full_disk_leaves_no_cut_report() {
    if !root_or_skip("a_full_disk_leaves_no_cut_report") {
        return;
    }
    let dir = tmp_dir("full");
    let mounted = Command::new("mount").args(["-t", "tmpfs", "-o", "size=64k", "tmpfs"]).arg(&dir).status();
    assert!(mounted.unwrap().success(), "mount a 64 KiB tmpfs on {}", dir.display());
    // 3000 steps of rows are more than 64 KiB: the streams fill the disk, and a report would be
    // cut. Whole or nothing: a report there decodes, and `report` names what is wrong.
    let children: Vec<_> = ["plant", "observer", "controller"]
        .iter()
        .map(|node| {
            let mut cmd = etcnet();
            cmd.args(["node", node, "--run-id", &format!("f{}", std::process::id()), "--scenario"])
                .args(["paper_kmax", "--set", "steps=3000", "--out"])
                .arg(&dir);
            std::thread::spawn(move || bounded_cmd(&mut cmd))
        })
        .collect();
    let codes: Vec<Option<i32>> = children.into_iter().map(|c| c.join().unwrap().status.code()).collect();
    let reports: Vec<(PathBuf, u64)> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "report"))
        .map(|p| {
            let len = std::fs::metadata(&p).unwrap().len();
            (p, len)
        })
        .collect();
    let out = bounded(&["report", dir.to_str().unwrap()]);
    let unmounted = Command::new("umount").arg(&dir).status().unwrap().success();
    assert!(unmounted, "umount {}", dir.display());
    assert!(codes.iter().any(|c| *c != Some(0)), "a node saw the full disk: {codes:?}");
    for (path, len) in &reports {
        assert!(*len > 0, "{}: a cut (empty) report", path.display());
    }
    assert_eq!(out.status.code(), Some(2), "{}", both(&out));
    assert!(!both(&out).contains("UnexpectedEnd"), "{}", both(&out));
}
