//! The link model (`[link]`, `docs/NETWORK.md`) end to end: a lock-step three-process run under
//! loss and delay equals the in-process sim bit for bit, a real-time run gets through a lossy
//! and late link, a perfect link changes nothing, and bad settings exit 2 naming the key.

use crate::common::{both, etcnet_output, run_id, scenario, tmp};
use std::path::PathBuf;
use std::process::Command;

use proto::{Pattern, Scenario};
use sim::simulate::{simulate, simulate_with};

fn with_sets<'a>(mut args: Vec<&'a str>, set: &[&'a str]) -> Vec<&'a str> {
    for s in set {
        args.extend(["--set", s]);
    }
    args
}

fn trace_bytes(s: &Scenario) -> Vec<u8> {
    let mut buf = Vec::new();
    sim::trace::write(&mut buf, s.n, &simulate(s, Pattern::Networked).records).unwrap();
    buf
}

/// Every link's `(sent, dropped, delayed, received)` frames, in the summary's order.
fn counts(links: &serde_json::Value) -> Vec<(u64, u64, u64, u64)> {
    let n = |v: &serde_json::Value| v.as_u64().unwrap();
    links
        .as_array()
        .unwrap()
        .iter()
        .map(|l| {
            (n(&l["sent"]["messages"]), n(&l["dropped"]), n(&l["delayed"]), n(&l["received"]["messages"]))
        })
        .collect()
}

#[test]
fn lockstep_run_equals_the_sim_bit_for_bit_under_loss_and_delay() {
    for (tag, name, set) in [
        (
            "all",
            "paper_watch",
            vec![
                "steps=900",
                "link.seed=5",
                "link.event.loss=0.2",
                "link.event.delay=1",
                "link.control.burst={p_gb=0.05, p_bg=0.5, loss=0.8}",
                "link.output.loss=0.05",
                "trigger.ack=true",
            ],
        ),
        (
            "delays",
            "paper_watch",
            vec![
                "steps=600",
                "link.seed=4",
                "link.output.delay=2",
                "link.event.delay=1",
                "link.event.loss=0.1",
                "link.control.delay=1",
                "link.control.loss=0.05",
                "link.bound=3",
            ],
        ),
        (
            "late",
            "paper_kmax",
            vec![
                "steps=700",
                "link.seed=2",
                "link.event.loss=0.3",
                "link.event.delay=2",
                "link.control.loss=0.1",
            ],
        ),
    ] {
        let (trace, summary) = (tmp(&format!("{tag}.csv")), tmp(&format!("{tag}.json")));
        let mut args = with_sets(vec!["run", "--scenario", name, "--no-baseline"], &set);
        args.extend(["--trace", trace.to_str().unwrap(), "--summary", summary.to_str().unwrap()]);
        let out = etcnet_output(&args);
        assert!(out.status.success(), "{tag}: {}", both(&out));
        let s = scenario(name, &set);
        assert_eq!(std::fs::read(&trace).unwrap(), trace_bytes(&s), "{tag}: traces differ");
        // The same counts, link by link, as the in-process nodes counted them.
        let j: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
        let sim = simulate_with(&s, Pattern::Networked, |_| std::ops::ControlFlow::Continue(()));
        let sim_links: serde_json::Value = serde_json::to_value(&sim.links).unwrap();
        assert_eq!(counts(&j["links"]), counts(&sim_links), "{tag}");
        let event = counts(&j["links"])[1];
        assert!(event.1 > 0 && event.2 > 0, "{tag}: the event link lost and delayed frames: {event:?}");
        assert!(event.1 + event.3 <= event.0 && event.0 <= event.1 + event.3 + 3, "{tag}: {event:?}");
        assert!(j["pacing"]["gaps"]["control"].as_u64().unwrap() > 0, "{tag}: {}", j["pacing"]);
        // Outputs held back by the link are replayed into the observer, and the summary counts them.
        let late = j["late_outputs"].as_u64();
        match set.iter().any(|x| x.starts_with("link.output.delay")) {
            true => assert!(late.is_some_and(|n| n > 0), "{tag}: {j}"),
            false => assert_eq!(late, None, "{tag}: no output is late"),
        }
        let scope = transport::RunScope::new(&run_id(&out.stdout)).unwrap();
        assert_eq!(scope.leftovers(), Vec::<PathBuf>::new());
    }
}

#[test]
fn real_time_runs_through_a_lossy_and_late_link() {
    let set = [
        "steps=400",
        "link.seed=3",
        "link.event.loss=0.3",
        "link.event.delay_ms=3",
        "link.control.loss=0.2",
        "link.output.loss=0.1",
    ];
    let summary = tmp("rt.json");
    let mut args = with_sets(vec!["run", "--clock", "realtime", "--period-ms", "2", "--no-baseline"], &set);
    args.extend(["--summary", summary.to_str().unwrap()]);
    let out = etcnet_output(&args);
    assert!(out.status.success(), "{}", both(&out));
    let j: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    let links = counts(&j["links"]);
    for (i, (sent, dropped, delayed, received)) in links.iter().enumerate() {
        assert!(*dropped > 0, "link {i} lost nothing: {links:?}");
        assert!(dropped + received <= *sent, "link {i}: {links:?}");
        if i == 1 {
            assert_eq!(dropped + delayed, *sent, "every event frame not lost is held 3 ms: {links:?}");
        }
    }
    assert!(j.get("pacing").and_then(|p| p.get("gaps")).is_none(), "no gaps in real time: {}", j["pacing"]);
    // A lost output is a step the observer skips: no record of it.
    let skipped = j["realtime"]["skipped_steps"].as_u64().unwrap();
    assert!(skipped >= links[0].1, "{skipped} steps skipped, {} outputs lost", links[0].1);
    assert_eq!(j["steps"].as_u64(), Some(400 - skipped));
}

#[test]
fn a_perfect_link_and_an_ack_over_it_change_nothing() {
    let base = scenario("paper_watch", &["steps=600"]);
    let want = trace_bytes(&base);
    for set in [
        vec!["steps=600", "link.seed=99"],
        vec![
            "steps=600",
            "link.event.loss=0",
            "link.control.delay=0",
            "link.output.burst={p_gb=0, p_bg=1, loss=1}",
        ],
        vec!["steps=600", "trigger.ack=true"],
    ] {
        assert_eq!(trace_bytes(&scenario("paper_watch", &set)), want, "{set:?}");
    }
}

#[test]
fn the_ack_makes_a_lost_event_be_followed_by_another() {
    // The same losses (seed, channel, step) with and without the ack: with it the trigger keeps
    // firing until the controller holds an estimate close to the observer's.
    let set = ["link.seed=4", "link.event.loss=0.3"];
    let plain = scenario("paper_watch", &set);
    let mut ack = plain.clone();
    ack.trigger.ack = true;
    let events = |s: &Scenario| simulate(s, Pattern::Networked).records.iter().filter(|r| r.event).count();
    assert!(
        events(&ack) > events(&plain),
        "{} events with the ack, {} without",
        events(&ack),
        events(&plain)
    );
}

#[test]
fn bad_link_settings_exit_2_naming_the_key() {
    for (cmd, set, key, reason) in [
        ("sim", "link.event.loss=1.5", "link.event.loss", "[0, 1]"),
        ("sim", "link.control.loss=-0.01", "link.control.loss", "[0, 1]"),
        ("sim", "link.output.burst={p_gb=0.1, p_bg=2, loss=1}", "link.output.burst.p_bg", "[0, 1]"),
        ("sim", "link.event.delay=-1", "link.event.delay", "expected u64"),
        ("sim", "link.event.delay=5000", "link.event.delay", "[0, 1000]"),
        ("sim", "link.sim_clock.loss=0.1", "link.sim_clock", "unknown field `sim_clock`"),
        ("sim", "link.start.delay=1", "link.start", "unknown field `start`"),
        ("sim", "link.event.delay_ms=2", "link.event.delay_ms", "real time only"),
        ("run", "link.event.delay_ms=2", "link.event.delay_ms", "real time only"),
        ("run", "link.control.loss=7", "link.control.loss", "[0, 1]"),
    ] {
        let o = etcnet_output(&[cmd, "--set", set]);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{cmd} {set}: {e}");
        assert!(e.contains(&format!("`{key}`")) && e.contains(reason), "{cmd} {set}: {e}");
        assert!(!e.contains("panicked"), "{cmd} {set}: {e}");
    }
    // A delay beyond the bound, a bound beyond memory, a bound whose events would not fit a frame.
    for (sets, key, reason) in [
        (vec!["link.output.delay=4", "link.bound=3"], "link.output.delay", "beyond link.bound = 3"),
        (vec!["link.bound=1001"], "link.bound", "[0, 1000]"),
        (vec!["link.bound=-1"], "link.bound", "u64"),
        (vec!["link.event.delay=1", "observer.neurons=[300, 300]"], "link.bound", "more than a frame holds"),
    ] {
        for cmd in ["sim", "run"] {
            let o = etcnet_output(&with_sets(vec![cmd], &sets));
            let e = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "{cmd} {sets:?}: {e}");
            assert!(e.contains(&format!("`{key}`")) && e.contains(reason), "{cmd} {sets:?}: {e}");
            assert!(!e.contains("panicked"), "{cmd} {sets:?}: {e}");
        }
    }
    // One node by hand: the same refusal before it opens anything.
    let o = etcnet_output(&["node", "plant", "--run-id", "badlink", "--set", "link.output.delay_ms=1"]);
    assert_eq!(o.status.code(), Some(2), "{}", both(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("link.output.delay_ms"), "{}", both(&o));
}

#[test]
fn link_sweep_shows_diverged_points_and_gives_the_same_figures_as_three_processes() {
    let (sim, procs) = (tmp("sweep-sim"), tmp("sweep-processes"));
    let args = |dir: &PathBuf| {
        vec![
            "link-sweep".to_string(),
            "--axis".into(),
            "link.event.delay=0,1".into(),
            "--scheme".into(),
            "paper_kmax".into(),
            "--scheme".into(),
            "watch=paper_watch".into(),
            "--scheme".into(),
            "fast=paper_watch,action.gamma_a=1.5".into(),
            "--set".into(),
            "steps=300".into(),
            "--out".into(),
            dir.to_str().unwrap().into(),
        ]
    };
    let run = |a: Vec<String>| Command::new(env!("CARGO_BIN_EXE_etcnet")).args(a).output().unwrap();
    let a = run(args(&sim));
    assert!(a.status.success(), "{}", both(&a));
    let mut with = args(&procs);
    with.push("--processes".into());
    let b = run(with);
    assert!(b.status.success(), "{}", both(&b));
    let name = "link_event_delay";
    let csv = |d: &PathBuf| std::fs::read_to_string(d.join(format!("{name}.csv"))).unwrap();
    // Three processes give the sim's rows; of a run that diverged, the figures (its frames are
    // those sent until each node stopped: the sim stops all three at the step that diverged, the
    // processes each on its own, a step later at most).
    let (sim_csv, procs_csv) = (csv(&sim), csv(&procs));
    let (sim_lines, procs_lines): (Vec<&str>, Vec<&str>) =
        (sim_csv.lines().collect(), procs_csv.lines().collect());
    // The header and 3 schemes x 2 delays, in both.
    assert_eq!(sim_lines.len(), 7, "{sim_csv}");
    assert_eq!(procs_lines.len(), sim_lines.len(), "sim:\n{sim_csv}\nprocesses:\n{procs_csv}");
    for (s, p) in sim_lines.iter().zip(&procs_lines) {
        let (s, p): (Vec<&str>, Vec<&str>) = (s.split(',').collect(), p.split(',').collect());
        assert_eq!(s.len(), p.len(), "{s:?}\n{p:?}");
        let n = if s[7].is_empty() { s.len() } else { 8 };
        assert_eq!(s[..n], p[..n]);
    }
    for ext in ["png", "svg"] {
        assert!(std::fs::metadata(sim.join(format!("{name}.{ext}"))).unwrap().len() > 1000);
    }
    // paper_watch with a fast action network diverges without delay: its row says so, and so
    // does the table; paper_watch itself tracks under one step of delay (docs/DELAY.md).
    let rows: Vec<Vec<String>> =
        csv(&sim).lines().skip(1).map(|l| l.split(',').map(String::from).collect()).collect();
    let fast = rows.iter().find(|r| r[0] == "fast" && r[1] == "0").unwrap();
    assert!(fast[7].starts_with("diverged at step"), "{fast:?}");
    let watch_late = rows.iter().find(|r| r[0] == "watch" && r[1] == "1").unwrap();
    assert!(watch_late[7].is_empty() && watch_late[6].parse::<f64>().unwrap() < 0.01, "{watch_late:?}");
    let table = String::from_utf8_lossy(&a.stdout);
    let line = table.lines().find(|l| l.starts_with("| 0 |")).unwrap();
    assert!(line.contains("**diverged** at step"), "{table}");
    for (args, named) in [
        (vec!["link-sweep", "--axis", "trigger.mode=time,event"], "not a number"),
        (vec!["link-sweep", "--axis", "link.event.loss=0,2"], "link.event.loss"),
        (vec!["link-sweep", "--axis", "link.event.loss=0", "--scheme", "=paper"], "--scheme"),
    ] {
        let o = etcnet_output(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", both(&o));
        assert!(String::from_utf8_lossy(&o.stderr).contains(named), "{args:?}: {}", both(&o));
    }
}
