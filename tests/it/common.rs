//! What the integration tests share: the binary under test, scratch paths, scenarios, and
//! reading what a run printed.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use proto::{Override, Pattern, Scenario};
use sim::simulate::simulate;

/// The `etcnet` binary.
pub fn etcnet() -> Command {
    Command::new(env!("CARGO_BIN_EXE_etcnet"))
}

/// `etcnet ARGS`, run to its end.
pub fn etcnet_output(args: &[&str]) -> Output {
    etcnet().args(args).output().unwrap()
}

/// This test's own name, as libtest names its thread (`module::test`), for scratch paths.
fn test_name() -> String {
    std::thread::current().name().unwrap_or("main").replace("::", "-")
}

/// `name` in this test's scratch directory (made if missing).
pub fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("etcnet-{}-{}", std::process::id(), test_name()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// A fresh, empty scratch directory called `name`.
pub fn tmp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("etcnet-{}-{}-{name}", std::process::id(), test_name()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Scenario `name` with the overrides `set` (`KEY=VALUE`).
pub fn scenario(name: &str, set: &[&str]) -> Scenario {
    let o: Vec<Override> = set.iter().map(|s| s.parse().unwrap()).collect();
    Scenario::load(name, &o).unwrap()
}

/// A process's stdout and stderr, and last how it ended (a signal has no message of its own), for
/// an assertion's message.
pub fn both(out: &Output) -> String {
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    format!("{stdout}\n{stderr}\nthe process ended: {}", out.status)
}

/// The trace file the in-process networked simulation of `s` writes.
pub fn sim_trace_bytes(s: &Scenario) -> Vec<u8> {
    let mut buf = Vec::new();
    sim::trace::write(&mut buf, s.n, &simulate(s, Pattern::Networked).records).unwrap();
    buf
}

/// The run id in the first line of `etcnet run`'s table (`run <id>: ...`).
pub fn run_id(stdout: &[u8]) -> String {
    let text = String::from_utf8_lossy(stdout);
    let line = text.lines().find(|l| l.starts_with("run ")).expect("the table names the run");
    line[4..].split(':').next().unwrap().to_string()
}

/// Run `id` left nothing in shared memory or its iceoryx2 root.
pub fn assert_nothing_left(id: &str) {
    let scope = transport::RunScope::new(id).unwrap();
    assert_eq!(scope.leftovers(), Vec::<PathBuf>::new(), "run {id} left shared memory behind");
}

/// The state letter of process `pid` in `/proc/<pid>/stat` (`T` stopped), or `gone`.
pub fn state(pid: i32) -> String {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    stat.rsplit(')').next().and_then(|r| r.split_whitespace().next()).unwrap_or("gone").to_string()
}

/// A process the test stopped with SIGSTOP: killed when the test ends, however it ends, if it is
/// still stopped. (Once it has ended and been reaped its pid may be another process's: this
/// machine's pid_max is 32768, which a full test run goes round.)
pub struct Stopped(pub i32);

impl Drop for Stopped {
    fn drop(&mut self) {
        if state(self.0) == "T" {
            let pid = nix::unistd::Pid::from_raw(self.0);
            let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGKILL);
            let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGCONT);
        }
    }
}

/// The lines a process writes to its (piped) stderr, read on a thread of their own.
pub fn stderr_lines(child: &mut Child) -> mpsc::Receiver<String> {
    let (tx, lines) = mpsc::channel();
    let stderr = child.stderr.take().expect("stderr is piped");
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    lines
}

/// A test that cannot run here (`why`): under `CI=true` that fails it, since CI installs what the
/// tests need; elsewhere it passes without running, and says so on the terminal itself (libtest
/// captures only the print macros of a passing test, not writes to the stream).
pub fn skip(test: &str, why: &str) {
    assert!(std::env::var("CI").as_deref() != Ok("true"), "{test} cannot run: {why} (CI=true does not skip)");
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "SKIPPED {test}: {why}");
}

/// Whether this machine lets us make network namespaces; if not, [`skip`]s. Each probe has a run
/// id of its own, so that tests probing at once do not meet.
#[cfg(feature = "zenoh")]
pub fn namespaces_or_skip(test: &str) -> bool {
    static PROBES: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = PROBES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    match launch::netns::Hosts::create(&format!("r{}-p{n}", std::process::id())) {
        Ok(_) => true,
        Err(e) => {
            skip(test, &e.to_string());
            false
        }
    }
}

/// The namespaces of runs started by the launcher `pid` (their ids begin `r<pid>-`).
pub fn namespaces_of(pid: u32) -> Vec<String> {
    let out = Command::new("ip").args(["netns", "list"]).output().unwrap();
    let head = format!("etcnet-r{pid}-");
    String::from_utf8_lossy(&out.stdout).lines().filter(|l| l.starts_with(&head)).map(str::to_owned).collect()
}

/// Whether the tests run as root.
pub fn is_root() -> bool {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() == 0 }
}

/// Whether process `pid` exists (a zombie does).
pub fn pid_alive(pid: i32) -> bool {
    std::fs::metadata(format!("/proc/{pid}")).is_ok()
}

/// A live `etcnet run`, its stderr read line by line.
pub struct Live {
    pub child: Child,
    pub lines: mpsc::Receiver<String>,
    pub seen: Vec<String>,
}

impl Live {
    /// `etcnet run ARGS --no-baseline` at `info`, once its three nodes are connected.
    pub fn run(args: &[&str]) -> Live {
        let mut child = etcnet()
            .arg("run")
            .args(args)
            .arg("--no-baseline")
            .env("RUST_LOG", "info")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let lines = stderr_lines(&mut child);
        let mut live = Live { child, lines, seen: Vec::new() };
        for node in ["plant", "observer", "controller"] {
            live.wait_for(&format!("{node} node connected"));
        }
        live
    }

    /// Waits (bounded) until the run has logged a line containing `text`.
    pub fn wait_for(&mut self, text: &str) {
        let until = Instant::now() + Duration::from_secs(60);
        while !self.seen.iter().any(|l| l.contains(text)) {
            match self.lines.recv_timeout(until.saturating_duration_since(Instant::now())) {
                Ok(l) => self.seen.push(l),
                Err(_) => panic!("no `{text}` in the run's log: {:#?}", self.seen),
            }
        }
    }

    /// The pid of node `name`, a child of the launcher (`ip netns exec` execs it in place).
    pub fn node_pid(&self, name: &str) -> i32 {
        let children = std::fs::read_to_string(format!("/proc/{0}/task/{0}/children", self.child.id()))
            .unwrap_or_else(|e| panic!("the launcher has ended ({e}); its log:\n{}", self.seen.join("\n")));
        children
            .split_whitespace()
            .map(|p| p.parse::<i32>().unwrap())
            .find(|p| {
                let cmd = std::fs::read(format!("/proc/{p}/cmdline")).unwrap_or_default();
                String::from_utf8_lossy(&cmd).contains(&format!("node\0{name}\0"))
            })
            .unwrap_or_else(|| panic!("no {name} node among {children}; the log:\n{}", self.seen.join("\n")))
    }

    /// Waits for the launcher to exit (bounded), then gathers the rest of its output.
    pub fn finish(mut self) -> (std::process::ExitStatus, String, String) {
        let start = Instant::now();
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            if start.elapsed() > Duration::from_secs(30) {
                let _ = self.child.kill();
                self.seen.extend(self.lines.try_iter());
                panic!(
                    "the launcher did not end within 30 s of the fault; its log:\n{}",
                    self.seen.join("\n")
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        let mut stdout = String::new();
        std::io::Read::read_to_string(self.child.stdout.as_mut().unwrap(), &mut stdout).unwrap();
        self.seen.extend(self.lines.iter());
        (status, stdout, self.seen.join("\n"))
    }
}
