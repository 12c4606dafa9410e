//! The `etcnet` binary as a user meets it: exit codes, error messages, the files it writes.

use std::process::{Command, Output};

fn etcnet(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_etcnet")).args(args).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("etcnet-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn bad_scenario_values_exit_2_naming_the_key() {
    for (set, key, reason) in [
        ("trigger.gamma=-1", "trigger.gamma", ">= 0"),
        ("observer.kappa=[1.2, -0.2]", "observer.kappa", "Schur"),
        ("observer.rho=[0.1]", "observer.rho", "expected 2 values"),
        ("critic.neurons=0", "critic.neurons", ">= 1"),
        ("ts=nan", "ts", "finite"),
        ("trigger.bogus=1", "trigger.bogus", "unknown field"),
        ("trigger.kmax=0", "trigger.kmax", ">= 1"),
    ] {
        let o = etcnet(&["sim", "--set", set]);
        assert_eq!(o.status.code(), Some(2), "{set}");
        let e = stderr(&o);
        assert!(e.contains(&format!("`{key}`")) && e.contains(reason), "{set}: {e}");
        assert!(!e.contains("panicked"), "{set}: {e}");
    }
}

#[test]
fn a_broken_file_exits_2() {
    let path = tmp("broken.toml");
    std::fs::write(&path, "n = 2\nsteps = [").unwrap();
    let o = etcnet(&["sim", "--scenario", path.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("not valid TOML"), "{}", stderr(&o));
    let o = etcnet(&["sim", "--scenario", "no_such_scenario"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("unknown scenario `no_such_scenario`"));
}

#[test]
fn sim_writes_the_trace_and_a_summary_that_agree() {
    let (trace, summary) = (tmp("t.csv"), tmp("s.json"));
    let o = etcnet(&[
        "sim", "--set", "steps=300", "--set", "trigger.kmax=5", "--pattern", "networked",
        "--trace", trace.to_str().unwrap(), "--summary", summary.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(table.contains("event-triggered") && table.contains("time-triggered"));
    let (n, records) = etcnet::trace::read(std::fs::File::open(&trace).unwrap()).unwrap();
    assert_eq!((n, records.len()), (2, 300));
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    let events = records.iter().filter(|r| r.event).count() as u64;
    assert_eq!(json["events"].as_u64(), Some(events));
    assert_eq!(json["steps"].as_u64(), Some(300));
    assert_eq!(json["pattern"], "networked");
    let mste = records.iter().map(|r| r.z1 * r.z1).sum::<f64>() / 300.0;
    assert_eq!(json["mste"].as_f64(), Some(mste));
    assert_eq!(json["half_mste"].as_f64(), Some(mste / 2.0));
    let tt = &json["time_triggered"];
    assert_eq!(tt["half_mste"].as_f64().unwrap(), tt["mste"].as_f64().unwrap() / 2.0);
    assert!(!table.contains("half"), "half-MSTE is in the JSON only: {table}");
    assert_eq!(json["trigger_rate"].as_f64(), Some(events as f64 / 300.0));
    assert_eq!(json["time_triggered"]["events"].as_u64(), Some(300));
}

#[test]
fn a_diverging_run_exits_1_naming_step_and_signal_and_keeps_its_trace() {
    let trace = tmp("diverged.csv");
    let o = etcnet(&[
        "sim", "--set", "trigger.mode=time", "--set", "action.gamma_a=50",
        "--trace", trace.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert!(e.contains("diverged at step"), "{e}");
    let (_, records) = etcnet::trace::read(std::fs::File::open(&trace).unwrap()).unwrap();
    let k: u64 = e.split("step ").nth(1).unwrap().split(':').next().unwrap().parse().unwrap();
    assert_eq!(records.last().unwrap().k, k);
}
