//! The clock checks of real-time runs (`--clock-budget-ms`, `--clock-offset-ms`), over
//! iceoryx2 on this host: its processes share one clock, so a node's clock is shifted by hand.

use crate::common::{assert_nothing_left, both, etcnet, run_id, tmp};

/// `etcnet run` in real time (at 2 ms unless `args` say) with `args`; its output and summary.
fn realtime(tag: &str, args: &[&str]) -> (std::process::Output, Option<serde_json::Value>) {
    let summary = tmp(&format!("{tag}.json"));
    let out = etcnet()
        .args(["run", "--clock", "realtime", "--no-baseline", "--summary"])
        .arg(&summary)
        .args(if args.contains(&"--period-ms") { &[][..] } else { &["--period-ms", "2"][..] })
        .args(args)
        .output()
        .unwrap();
    let j = std::fs::read(&summary).ok().map(|b| serde_json::from_slice(&b).unwrap());
    (out, j)
}

/// The summary's clock checks of `node`.
fn clock<'a>(j: &'a serde_json::Value, node: &str) -> &'a serde_json::Value {
    let clocks = j["clocks"].as_array().expect("the summary has the clock checks");
    clocks.iter().find(|c| c["node"] == node).unwrap_or_else(|| panic!("no clock of the {node}: {j}"))
}

/// `offset_ns` of a sample is within its own round trip of `ms`.
fn within_round_trip(sample: &serde_json::Value, ms: f64) -> bool {
    let (offset, rtt) = (sample["offset_ns"].as_i64().unwrap(), sample["rtt_ns"].as_u64().unwrap());
    (offset as f64 - ms * 1e6).abs() <= rtt as f64
}

#[test]
fn a_node_off_within_the_budget_runs_and_its_offset_is_measured_within_the_round_trip() {
    // 3 s of steps: the start check, then one every 2 s. The controller acts 1.5 ms late of
    // the 5 ms the period leaves it (a controller ahead acts before the event is there: at
    // 3 ms ahead, at 2 ms, the loop diverges). Recorded: every round is in the recording.
    let recording = tmp("within.mcap");
    let (out, j) = realtime(
        "within",
        &[
            "--period-ms",
            "10",
            "--set",
            "steps=300",
            "--clock-budget-ms",
            "10",
            "--clock-offset-ms",
            "controller=-1.5",
            "--record",
            recording.to_str().unwrap(),
        ],
    );
    assert!(out.status.success(), "{}", both(&out));
    let j = j.unwrap();
    let controller = clock(&j, "controller");
    assert_eq!(controller["budget_ns"], 10_000_000);
    assert!(within_round_trip(&controller["start"], -1.5), "{controller}");
    assert!(controller["samples"].as_u64().unwrap() >= 1, "a check during the run: {controller}");
    assert!(within_round_trip(&controller["worst"], -1.5), "{controller}");
    assert_eq!(controller["beyond_budget"], 0);
    let observer = clock(&j, "observer");
    assert!(within_round_trip(&observer["start"], 0.0), "{observer}");
    assert!(
        j["clocks"].as_array().unwrap().iter().all(|c| c["node"] != "plant"),
        "the plant's is the reference"
    );
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        table.contains("clock of the controller against the plant's (budget 10 ms): at the start -"),
        "{table}"
    );
    assert_nothing_left(&run_id(&out.stdout));
    recorded_rounds(&recording, &j);
}

/// The recording's `/clock/<node>` topics hold every round the summary counts (the start
/// check's and those during the run), each within its round trip of the node's shift.
fn recorded_rounds(recording: &std::path::Path, summary: &serde_json::Value) {
    let bytes = std::fs::read(recording).unwrap();
    let contents = record::file::read(&bytes).unwrap();
    for (node, shift_ms) in [("observer", 0.0), ("controller", -1.5)] {
        let name = format!("/clock/{node}");
        let topic =
            contents.topics.iter().position(|t| t.name == name).unwrap_or_else(|| panic!("no {name}"));
        let rounds: Vec<record::file::ClockRound> = contents
            .messages
            .iter()
            .filter(|m| m.topic == topic)
            .map(|m| serde_json::from_slice(&m.data).unwrap())
            .collect();
        let check = clock(summary, node);
        let during = rounds.iter().filter(|r| !r.start).count() as u64;
        assert_eq!(during, check["samples"].as_u64().unwrap(), "{name}: {check}");
        assert_eq!(rounds.len() as u64 - during, u64::from(proto::clock_sync::START_ROUNDS), "{name}");
        for r in &rounds {
            let sample = serde_json::json!({"offset_ns": r.offset_ns, "rtt_ns": r.rtt_ns});
            assert!(within_round_trip(&sample, shift_ms), "{name}: {r:?}");
        }
        let best = rounds.iter().filter(|r| r.start).min_by_key(|r| r.rtt_ns).unwrap();
        assert_eq!(check["start"]["offset_ns"], best.offset_ns, "{name}: the start check's best round");
    }
}

#[test]
fn a_node_off_beyond_the_budget_is_refused_at_the_start_naming_it_and_its_offset() {
    let (out, _) = realtime("beyond", &["--set", "steps=200", "--clock-offset-ms", "observer=-20"]);
    assert_eq!(out.status.code(), Some(2), "{}", both(&out));
    let text = both(&out);
    assert!(text.contains("the observer's clock is -"), "{text}");
    assert!(text.contains("beyond --clock-budget-ms 1"), "{text}");
    assert!(!text.contains("the controller's clock is"), "the controller is within: {text}");
    assert_nothing_left(&run_id(&out.stdout));
}

#[test]
fn bad_clock_flags_are_refused_naming_the_flag() {
    for (args, flag) in [
        (&["--clock-budget-ms", "-1"][..], "--clock-budget-ms"),
        (&["--clock-budget-ms", "nan"][..], "--clock-budget-ms"),
        (&["--clock-offset-ms", "controller=86400001"][..], "--clock-offset-ms"),
        (&["--clock-offset-ms", "sensor=3"][..], "--clock-offset-ms"),
        (&["--clock-offset-ms", "3ms"][..], "--clock-offset-ms"),
    ] {
        let (out, _) = realtime("bad", args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", both(&out));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(flag), "{args:?}: {err}");
    }
}
