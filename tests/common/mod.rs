//! What the integration tests share: the binary under test, scratch paths, scenarios, and
//! reading what a run printed. Each test binary uses its own part of it.
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Command, Output};

use etcnet::sim::simulate;
use proto::{Override, Pattern, Scenario};

/// The `etcnet` binary.
pub fn etcnet() -> Command {
    Command::new(env!("CARGO_BIN_EXE_etcnet"))
}

/// `etcnet ARGS`, run to its end.
pub fn etcnet_output(args: &[&str]) -> Output {
    etcnet().args(args).output().unwrap()
}

/// `name` in this test binary's scratch directory (made if missing).
pub fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("etcnet-{}-{}", env!("CARGO_CRATE_NAME"), std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// A fresh, empty scratch directory called `name`.
pub fn tmp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("etcnet-{}-{}-{name}", env!("CARGO_CRATE_NAME"), std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Scenario `name` with the overrides `set` (`KEY=VALUE`).
pub fn scenario(name: &str, set: &[&str]) -> Scenario {
    let o: Vec<Override> = set.iter().map(|s| s.parse().unwrap()).collect();
    Scenario::load(name, &o).unwrap()
}

/// A process's stdout and stderr, for an assertion's message.
pub fn both(out: &Output) -> String {
    format!("{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

/// The trace file the in-process networked simulation of `s` writes.
pub fn sim_trace_bytes(s: &Scenario) -> Vec<u8> {
    let mut buf = Vec::new();
    etcnet::trace::write(&mut buf, s.n, &simulate(s, Pattern::Networked).records).unwrap();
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
