//! The `etcnet` binary as a user meets it: exit codes, error messages, the files it writes.

use crate::common::{etcnet_output, tmp};
use std::process::{Command, Output};

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn bad_scenario_values_exit_2_naming_the_key() {
    for (set, key, reason) in [
        ("trigger.gamma=-1", "trigger.gamma", ">= 0"),
        ("observer.kappa=[1.2, -0.2]", "observer.kappa", "Schur"),
        ("observer.rho=[0.1]", "observer.rho", "expected 2 values"),
        ("critic.neurons=0", "critic.neurons", "[1, 10000]"),
        ("ts=nan", "ts", "finite"),
        ("trigger.bogus=1", "trigger.bogus", "unknown field"),
        ("trigger.kmax=0", "trigger.kmax", ">= 1"),
    ] {
        let o = etcnet_output(&["sim", "--set", set]);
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
    let o = etcnet_output(&["sim", "--scenario", path.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("not valid TOML"), "{}", stderr(&o));
    let o = etcnet_output(&["sim", "--scenario", "no_such_scenario"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("unknown scenario `no_such_scenario`"));
}

#[test]
fn sim_writes_the_trace_and_a_summary_that_agree() {
    let (trace, summary) = (tmp("t.csv"), tmp("s.json"));
    let o = etcnet_output(&[
        "sim",
        "--set",
        "steps=300",
        "--set",
        "trigger.kmax=5",
        "--pattern",
        "networked",
        "--trace",
        trace.to_str().unwrap(),
        "--summary",
        summary.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(table.contains("event-triggered") && table.contains("time-triggered"));
    let (n, records) = sim::trace::read(std::fs::File::open(&trace).unwrap()).unwrap();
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
    let o = etcnet_output(&[
        "sim",
        "--set",
        "trigger.mode=time",
        "--set",
        "action.gamma_a=50",
        "--trace",
        trace.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert!(e.contains("diverged at step"), "{e}");
    let (_, records) = sim::trace::read(std::fs::File::open(&trace).unwrap()).unwrap();
    let k: u64 = e.split("step ").nth(1).unwrap().split(':').next().unwrap().parse().unwrap();
    assert_eq!(records.last().unwrap().k, k);
}

/// A fresh, empty directory for one test.
fn fresh_dir(test: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("etcnet-cli-{}-{test}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn listing(dir: &std::path::Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

#[test]
fn values_past_their_caps_exit_2_naming_the_key_before_anything_is_built() {
    for (set, key, reason) in [
        ("critic.neurons=100000000000", "critic.neurons", "[1, 10000]"),
        ("observer.neurons=[12, 10001]", "observer.neurons[1]", "[1, 10000]"),
        ("n=33", "n", "[2, 32]"),
        ("plant.x0=[0.0, 2e6]", "plant.x0[1]", "diverged"),
        ("observer.kappa=[1e308, -1e308]", "observer.kappa", "Schur"),
        ("ts=1e306", "ts", "finite"),
    ] {
        let o = etcnet_output(&["sim", "--set", set]);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{set}: {e}");
        assert!(e.contains(&format!("`{key}`")) && e.contains(reason), "{set}: {e}");
    }
    // A neuron count in a file that once panicked with "capacity overflow".
    let path = tmp("huge_neurons.toml");
    let text = proto::scenario::builtin("paper")
        .unwrap()
        .replace("neurons = 10\n", &format!("neurons = {}\n", i64::MAX));
    std::fs::write(&path, text).unwrap();
    let o = etcnet_output(&["sim", "--scenario", path.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("key `critic.neurons`"), "{}", stderr(&o));
    // A --set key deep enough to overflow the stack once.
    let deep = format!("{}=1", vec!["a"; 20_000].join("."));
    let o = etcnet_output(&["sim", "--set", &deep]);
    assert_eq!(o.status.code(), Some(2), "{}", &stderr(&o)[..300.min(stderr(&o).len())]);
    assert!(stderr(&o).contains("a scenario key at most 8"), "{}", &stderr(&o)[..300.min(stderr(&o).len())]);
}

#[test]
fn a_device_or_a_huge_line_as_scenario_fails_fast_and_briefly() {
    // Read past the cap, /dev/zero never ends. Run in 1 GiB of address space, a read without
    // the cap aborts when it runs out of it (no bound on the duration here: timings belong in
    // benchmarks).
    let o = Command::new("/bin/sh")
        .arg("-c")
        .arg("ulimit -v 1048576; exec \"$0\" \"$@\"")
        .arg(env!("CARGO_BIN_EXE_etcnet"))
        .args(["sim", "--scenario", "/dev/zero"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("`/dev/zero`") && stderr(&o).contains("1 MiB"), "{}", stderr(&o));
    let path = tmp("nested.toml");
    std::fs::write(&path, format!("a = {}", "[".repeat(200_000))).unwrap();
    let o = etcnet_output(&["sim", "--scenario", path.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(e.contains("not valid TOML") && e.contains("more characters"), "{}", &e[..300.min(e.len())]);
    assert!(e.len() < 2000, "{} bytes of error", e.len());
}

/// `etcnet ARGS` with every file it writes capped at `blocks` of 512 bytes (`ulimit -f` of dash)
/// and SIGXFSZ ignored: a write past the cap fails with EFBIG, as one on a full disk fails.
fn etcnet_on_a_full_disk(blocks: u32, args: &[&str]) -> Output {
    Command::new("/bin/sh")
        .arg("-c")
        .arg(format!("trap '' XFSZ; ulimit -f {blocks}; exec \"$0\" \"$@\""))
        .arg(env!("CARGO_BIN_EXE_etcnet"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn on_a_full_disk_no_partial_file_is_left_and_an_old_one_is_kept() {
    let dir = fresh_dir("full-disk");
    let at = |name: &str| dir.join(name).to_str().unwrap().to_string();
    // The trace of 300 steps and the figures are far over one block; the summary over none.
    for (flag, name, blocks) in [("--trace", "t.csv", 1), ("--plots", "figs", 1), ("--summary", "s.json", 0)]
    {
        let o = etcnet_on_a_full_disk(blocks, &["sim", "--set", "steps=300", flag, &at(name)]);
        assert_eq!(o.status.code(), Some(1), "{flag}: {}", stderr(&o));
        assert!(stderr(&o).contains(name) && stderr(&o).contains("File too large"), "{flag}: {}", stderr(&o));
    }
    assert_eq!(listing(&dir), ["figs"]);
    assert_eq!(listing(&dir.join("figs")), Vec::<String>::new());
    // A summary that was there before stays whole.
    std::fs::write(dir.join("s.json"), "old\n").unwrap();
    let o = etcnet_on_a_full_disk(0, &["sim", "--set", "steps=300", "--summary", &at("s.json")]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(dir.join("s.json")).unwrap(), "old\n");
    assert_eq!(listing(&dir), ["figs", "s.json"]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_run_leaves_exactly_its_files_and_writes_a_device_in_place() {
    let dir = fresh_dir("exact");
    let at = |name: &str| dir.join(name).to_str().unwrap().to_string();
    let o = etcnet_output(&[
        "sim",
        "--set",
        "steps=50",
        "--trace",
        &at("t.csv"),
        "--summary",
        &at("s.json"),
        "--plots",
        &at("figs"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(listing(&dir), ["figs", "s.json", "t.csv"]);
    let figs: Vec<String> = (2..=7).flat_map(|i| [format!("fig{i}.png"), format!("fig{i}.svg")]).collect();
    let mut figs = figs;
    figs.sort();
    assert_eq!(listing(&dir.join("figs")), figs);
    // A device is no file to rename over: the summary goes to stdout as before.
    let o = etcnet_output(&["sim", "--set", "steps=50", "--summary", "/dev/stdout"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    let json = &out[..out.rfind('}').unwrap() + 1];
    let v: serde_json::Value = serde_json::from_str(json).unwrap();
    assert_eq!(v["steps"].as_u64(), Some(50));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn output_directories_are_made_with_their_parents_and_a_file_in_the_way_is_exit_2() {
    let dir = fresh_dir("dirs");
    let at = |name: &str| dir.join(name).to_str().unwrap().to_string();
    let trace = at("t.csv");
    let o = etcnet_output(&["sim", "--set", "steps=50", "--trace", &trace, "--plots", &at("a/b/figs")]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(listing(&dir.join("a/b/figs")).len(), 12, "Figures 2-7, PNG and SVG");
    let o = etcnet_output(&["plot", &trace, "--out", &at("c/d/plots")]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(listing(&dir.join("c/d/plots")).len(), 12);
    let o = etcnet_output(&[
        "sweep",
        "--set",
        "steps=20",
        "--grid",
        "trigger.kmax=2,3",
        "--out",
        &at("e/f/sweep"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(listing(&dir.join("e/f/sweep")).contains(&"sweep.csv".to_string()));
    for args in [
        vec!["sim", "--set", "steps=50", "--plots", &trace],
        vec!["plot", &trace, "--out", &trace],
        vec!["sweep", "--set", "steps=20", "--grid", "trigger.kmax=2,3", "--out", &trace],
    ] {
        let o = etcnet_output(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains("t.csv is not a directory"), "{args:?}: {}", stderr(&o));
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn scenario_list_names_every_shipped_file_with_its_order_and_description() {
    let o = etcnet_output(&["scenario", "list"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    let lines: Vec<&str> = out.lines().skip(1).collect();
    assert_eq!(lines.len(), proto::scenario::BUILTIN.len(), "{out}");
    for ((name, _), line) in proto::scenario::BUILTIN.iter().zip(&lines) {
        let s = proto::Scenario::load(name, &[]).unwrap();
        let words: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(words[..2], [*name, &s.n.to_string()], "{line}");
        assert!(!s.description.is_empty() && line.ends_with(&s.description), "{line}");
    }
}

#[test]
fn scenario_show_writes_a_file_that_loads_back_to_the_same_scenario_and_run() {
    let sets = ["steps=300", "trigger.gamma_term=denominator", "trigger.kmax=7", "trigger.track.level=0.05"];
    fn with_sets<'a>(args: &[&'a str], sets: &[&'a str]) -> Vec<&'a str> {
        let mut all = args.to_vec();
        for s in sets {
            all.extend(["--set", s]);
        }
        all
    }
    let o = etcnet_output(&with_sets(&["scenario", "show", "paper"], &sets));
    assert!(o.status.success(), "{}", stderr(&o));
    let path = tmp("shown.toml");
    std::fs::write(&path, &o.stdout).unwrap();
    let overrides: Vec<proto::Override> = sets.iter().map(|s| s.parse().unwrap()).collect();
    let want = proto::Scenario::load("paper", &overrides).unwrap();
    let file = path.to_str().unwrap();
    assert_eq!(proto::Scenario::load(file, &[]).unwrap(), want);
    // Shown again from the file, the TOML is the same (only the comment naming the origin differs).
    let again = etcnet_output(&["scenario", "show", file]);
    let body = |b: &[u8]| {
        String::from_utf8_lossy(b).lines().filter(|l| !l.starts_with('#')).collect::<Vec<_>>().join("\n")
    };
    assert_eq!(body(&again.stdout), body(&o.stdout));
    // Every default is written out, and the options that are off are named.
    let text = String::from_utf8_lossy(&o.stdout);
    for line in ["mode = \"event\"", "delta_test = true", "gamma_term = \"denominator\"", "enabled = true"] {
        assert!(text.lines().any(|l| l == line), "no `{line}` in\n{text}");
    }
    assert!(text.contains("# off (absent, no value to write): trigger.min_interval, trigger.dynamic, trigger.track.change, link, medium\n"), "{text}");
    // The sim of the file gives the identical summary.
    let (a, b) = (tmp("shown-a.json"), tmp("shown-b.json"));
    for pattern in ["centralized", "networked"] {
        let from_file = etcnet_output(&[
            "sim",
            "--scenario",
            file,
            "--pattern",
            pattern,
            "--summary",
            a.to_str().unwrap(),
        ]);
        let direct = etcnet_output(&with_sets(
            &["sim", "--scenario", "paper", "--pattern", pattern, "--summary", b.to_str().unwrap()],
            &sets,
        ));
        assert!(
            from_file.status.success() && direct.status.success(),
            "{}{}",
            stderr(&from_file),
            stderr(&direct)
        );
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap(), "{pattern}");
        assert_eq!(from_file.stdout, direct.stdout, "{pattern}");
    }
}

#[test]
fn scenario_show_of_a_bad_name_or_key_exits_2_naming_it() {
    for (args, named) in [
        (&["scenario", "show", "no_such_scenario"][..], "unknown scenario `no_such_scenario`"),
        (&["scenario", "show", "missing/dir/x.toml"], "cannot read scenario file `missing/dir/x.toml`"),
        (&["scenario", "show", "paper", "--set", "trigger.gamma_term=middle"], "`trigger.gamma_term`"),
        (&["scenario", "show", "paper", "--set", "trigger.gama=1"], "`trigger.gama`"),
    ] {
        let o = etcnet_output(args);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {e}");
        assert!(e.contains(named), "{args:?}: {e}");
        assert!(!e.contains("panicked") && o.stdout.is_empty(), "{args:?}: {e}");
    }
}

#[test]
fn ctrl_c_ends_a_long_sim_with_a_message_and_its_trace_so_far() {
    let dir = fresh_dir("ctrl-c");
    let trace = dir.join("t.csv");
    let child = Command::new(env!("CARGO_BIN_EXE_etcnet"))
        .args(["sim", "--set", "steps=100000000", "--trace"])
        .arg(&trace)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The run is under way once its trace has its first rows (in the temporary beside it).
    let started = std::time::Instant::now();
    while std::fs::read_dir(&dir).unwrap().flatten().all(|e| e.metadata().map_or(0, |m| m.len()) < 100_000) {
        assert!(started.elapsed() < std::time::Duration::from_secs(60), "the trace never grew");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(child.id() as i32), nix::sys::signal::Signal::SIGINT)
        .unwrap();
    let out = child.wait_with_output().unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{e}");
    let k: u64 = e
        .split("interrupted by a signal at step ")
        .nth(1)
        .expect(&e)
        .split(';')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    let (_, records) = sim::trace::read(std::fs::File::open(&trace).unwrap()).unwrap();
    assert_eq!(records.len() as u64, k, "the trace holds every step done");
    assert_eq!(listing(&dir), ["t.csv"]);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A build without the feature `zenoh` refuses everything that needs Zenoh, naming the feature.
#[cfg(not(feature = "zenoh"))]
#[test]
fn without_the_zenoh_feature_zenoh_is_refused_naming_the_feature() {
    for args in [
        &["run", "--transport", "zenoh"][..],
        &["run", "--transport", "zenoh", "--hosts", "netns", "--tls"],
        &["node", "plant", "--run-id", "nz", "--transport", "zenoh"],
        &["node", "plant", "--run-id", "nz", "--listen", "tcp/127.0.0.1:7447"],
        &["certs", "--out", "nz-certs", "plant=127.0.0.1"],
    ] {
        let o = etcnet_output(args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains("cargo feature `zenoh`"), "{args:?}: {}", stderr(&o));
    }
    assert!(!std::path::Path::new("nz-certs").exists(), "nothing made");
}
