//! A loop that takes late frames (`link.bound`, `docs/DELAY.md`) end to end, in real time: three
//! processes over iceoryx2 with a link held back one and two periods (`delay_ms`) on each
//! channel, `paper_watch` (whose fast learning diverged within 220 steps under one period of
//! event delay before the delay compensation) tracks. The lock-step runs equal the sim bit for
//! bit (`links.rs`). The period is 10 ms: at 5 ms, with the rest of the suite on this 2-vCPU
//! machine, a run skipped 129 of its 600 steps (its nodes woken too late for them) and its MSTE
//! was 0.085, the machine's load and not the delay's.

use crate::common::{both, etcnet_output, tmp};

#[test]
fn real_time_runs_with_a_link_one_and_two_periods_late_track() {
    for channel in ["event", "control", "output"] {
        for periods in [1, 2] {
            let tag = format!("{channel}-{periods}");
            let summary = tmp(&format!("delay-rt-{tag}.json"));
            let delay = format!("link.{channel}.delay_ms={}", 10 * periods);
            let args = [
                "run",
                "--clock",
                "realtime",
                "--period-ms",
                "10",
                "--scenario",
                "paper_watch",
                "--no-baseline",
                "--set",
                "steps=400",
                "--set",
                &delay,
                "--summary",
                summary.to_str().unwrap(),
            ];
            let out = etcnet_output(&args);
            assert!(out.status.success(), "{tag}: {}", both(&out));
            let j: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
            let mste = j["mste"].as_f64().unwrap();
            // Without delay about 0.003 over these 400 steps; diverged or above 30 before.
            assert!(mste < 0.05, "{tag}: MSTE {mste}: {}", both(&out));
            // The delay was there: the frames of the channel were held back.
            let held: u64 = j["links"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|l| l["channel"] == channel)
                .map(|l| l["delayed"].as_u64().unwrap())
                .sum();
            assert!(held > 0, "{tag}: nothing held back: {}", j["links"]);
        }
    }
}

#[test]
fn a_real_time_delay_beyond_the_bound_exits_2_naming_the_key() {
    let sets = ["--set", "link.event.delay_ms=20", "--set", "link.bound=2"];
    for cmd in [
        vec!["run", "--clock", "realtime", "--period-ms", "5", "--no-baseline"],
        vec!["node", "observer", "--run-id", "badbound", "--clock", "realtime", "--period-ms", "5"],
    ] {
        let mut args = cmd.clone();
        args.extend(sets);
        let o = etcnet_output(&args);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{cmd:?}: {}", both(&o));
        assert!(e.contains("link.event.delay_ms") && e.contains("beyond link.bound = 2"), "{cmd:?}: {e}");
        assert!(!e.contains("panicked"), "{e}");
    }
    // 20 ms is 2 periods of 10 ms: within the bound.
    let o = etcnet_output(&[
        "run",
        "--clock",
        "realtime",
        "--period-ms",
        "10",
        "--no-baseline",
        "--set",
        "steps=20",
        sets[0],
        sets[1],
        sets[2],
        sets[3],
    ]);
    assert!(o.status.success(), "{}", both(&o));
}
