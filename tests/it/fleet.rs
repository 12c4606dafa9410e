//! `etcnet fleet`: many loops on one medium. A fleet of one on an unlimited medium is `etcnet sim
//! --pattern networked` bit for bit; a limited medium drops or delays frames and the counts add
//! up; round robin shares the medium evenly; `--vary` is a function of the seed; bad settings
//! exit 2 naming the key.

use crate::common::{etcnet_output, scenario};

use std::sync::atomic::AtomicBool;

use proto::medium::{MediumConfig, Overflow, Protocol};
use proto::{Pattern, Scenario};
use sim::fleet::{self, LoopResult, Vary};
use sim::simulate::simulate;
use sim::summary::Figures;

fn medium(capacity: Option<u64>, protocol: Protocol, overflow: Overflow) -> MediumConfig {
    MediumConfig { capacity, protocol, overflow }
}

fn run(scenarios: &[impl std::borrow::Borrow<Scenario> + Sync], m: &MediumConfig) -> Vec<LoopResult> {
    fleet::run(scenarios, m, true, |_| {}, &AtomicBool::new(false)).expect("not stopped")
}

/// Every record, written out to the last bit (Debug prints the shortest exact form, and -0).
fn bits(records: &[sim::trace::Record]) -> String {
    format!("{records:?}")
}

#[test]
fn a_fleet_of_one_on_an_unlimited_medium_is_the_networked_sim_bit_for_bit() {
    for (name, set) in [
        ("paper_watch", &["steps=800"][..]),
        ("paper_kmax", &["steps=800"][..]),
        ("paper_watch", &["steps=800", "trigger.ack=true", "link.event.loss=0.05", "link.event.delay=1"][..]),
        (
            "paper_watch",
            &[
                "steps=800",
                "trigger.ack=true",
                "link.event.loss=0.2",
                "link.event.delay=2",
                "link.control.loss=0.1",
            ][..],
        ),
        // A fast action network diverges (at step 93): in the fleet too, at the same step.
        ("paper_watch", &["steps=800", "action.gamma_a=1.5"][..]),
        ("paper", &["steps=400", "trigger.mode=time"][..]),
    ] {
        let s = scenario(name, set);
        let sim = simulate(&s, Pattern::Networked);
        let results = run(std::slice::from_ref(&s), &MediumConfig::default());
        let [one] = &results[..] else { panic!("one loop, {} results", results.len()) };
        assert_eq!(bits(&one.records), bits(&sim.records), "{name} {set:?}");
        let diverged = sim.divergence.is_some();
        assert_eq!(diverged, set.contains(&"action.gamma_a=1.5"), "{name} {set:?}");
        assert_eq!(one.records.len() as u64 == s.steps, !diverged, "{name} {set:?}");
        assert_eq!(one.figures, Figures::of(&sim), "{name} {set:?}");
        assert_eq!((one.medium.dropped, one.medium.delayed), (0, 0));
        assert_eq!(one.medium.offered, one.medium.delivered + one.medium.held);
    }
}

#[test]
fn loops_on_an_unlimited_medium_do_not_interact() {
    let base = scenario("paper_watch", &["steps=500"]);
    let vary: Vec<Vary> = vec!["plant.x0.0=linspace(-0.2,0.2)".parse().unwrap()];
    let scenarios =
        fleet::loops("paper_watch", &["steps=500".parse().unwrap()], &vary, 3, 0).unwrap().scenarios;
    assert_ne!(scenarios[0], scenarios[2]);
    assert_eq!(scenarios[1].plant.x0[0], 0.0);
    assert_eq!(scenarios[1].plant.x0[1], base.plant.x0[1]);
    let results = run(&scenarios, &MediumConfig::default());
    assert_eq!(results.len(), scenarios.len(), "a result per loop");
    for (s, r) in scenarios.iter().zip(&results) {
        assert_eq!(bits(&r.records), bits(&simulate(s, Pattern::Networked).records));
    }
    assert_ne!(results[0].figures.mste, results[2].figures.mste);
}

#[test]
fn a_limited_medium_drops_or_delays_and_the_counts_add_up() {
    let scenarios = vec![scenario("paper_watch", &["steps=600"]); 6];
    let steps = 600;
    let alone = run(&scenarios, &MediumConfig::default());
    for protocol in [Protocol::RoundRobin, Protocol::Priority] {
        for overflow in [Overflow::Drop, Overflow::Delay] {
            let results = run(&scenarios, &medium(Some(1), protocol, overflow));
            let delivered: u64 = results.iter().map(|r| r.medium.delivered).sum();
            assert!(
                delivered <= steps,
                "{protocol} {overflow}: {delivered} frames through a 1-frame medium in {steps} steps"
            );
            for r in &results {
                let m = r.medium;
                assert_eq!(m.offered, m.delivered + m.dropped + m.held, "{protocol} {overflow}: {m:?}");
                assert_eq!(m.offered, r.figures.events, "{protocol} {overflow}: every event is offered");
                match overflow {
                    Overflow::Drop => assert_eq!((m.delayed, m.held), (0, 0)),
                    Overflow::Delay => assert_eq!(m.dropped, 0, "{m:?}"),
                }
            }
            let lost: u64 = results
                .iter()
                .map(|r| if overflow == Overflow::Drop { r.medium.dropped } else { r.medium.delayed })
                .sum();
            assert!(lost > 0, "{protocol} {overflow}: six loops on one frame a step lost nothing");
            // The loops that did not get the medium are not the loops alone.
            assert!(results.iter().zip(&alone).any(|(r, a)| r.figures.mste != a.figures.mste));
        }
    }
}

#[test]
fn round_robin_shares_the_medium_evenly_among_time_triggered_loops() {
    let steps = 400;
    let scenarios = vec![scenario("paper_watch", &["steps=400", "trigger.mode=time"]); 4];
    let results = run(&scenarios, &medium(Some(1), Protocol::RoundRobin, Overflow::Drop));
    let delivered: Vec<u64> = results.iter().map(|r| r.medium.delivered).collect();
    assert_eq!(delivered.iter().sum::<u64>(), steps, "{delivered:?}");
    assert!(delivered.iter().all(|&d| d == steps / 4), "{delivered:?}");
    // Priority does not promise that: what it promises is the arbiter's (transport::medium).
    assert!(results.iter().all(|r| r.medium.offered == steps));
}

#[test]
fn vary_is_a_function_of_the_seed() {
    let vary: Vec<Vary> = vec![
        "plant.x0.0=uniform(-0.3,0.3)".parse().unwrap(),
        "reference.sine.0.omega_pi=list(0.4,0.5,0.6)".parse().unwrap(),
    ];
    let load = |seed| fleet::loops("paper_watch", &[], &vary, 5, seed).unwrap().scenarios;
    let (a, b, c) = (load(1), load(1), load(2));
    assert_eq!(a, b);
    assert_ne!(a, c);
    let x0: Vec<f64> = a.iter().map(|s| s.plant.x0[0]).collect();
    assert!(x0.windows(2).all(|w| w[0] != w[1]) && x0.iter().all(|x| (-0.3..0.3).contains(x)), "{x0:?}");
    let omegas: Vec<f64> = a.iter().map(|s| s.reference.sine[0].omega_pi).collect();
    assert_eq!(omegas, [0.4, 0.5, 0.6, 0.4, 0.5]);
    let e = fleet::loops("paper_watch", &[], &["plant.bogus=list(1,2)".parse().unwrap()], 2, 0).unwrap_err();
    assert!(format!("{e:#}").contains("plant.bogus"), "{e:#}");
}

#[test]
fn bad_fleet_settings_exit_2_naming_the_key() {
    for (args, says) in [
        (&["--set", "medium.capacity=0"][..], "medium.capacity"),
        (&["--set", "medium.protocol=csma"][..], "medium.protocol"),
        (&["--set", "medium.overflow=retry"][..], "medium.overflow"),
        (&["--vary", "plant.x0.0=uniform(1)"][..], "plant.x0.0=uniform(1)"),
        (&["--vary", "plant.x0.0=gauss(0,1)"][..], "gauss"),
        (&["--vary", "plant.bogus=uniform(0,1)"][..], "plant.bogus"),
        (&["--vary", "plant.x0.7=list(1,2)"][..], "plant.x0"),
        (&["--vary", "medium.capacity=list(1,2)"][..], "medium.capacity"),
        (&["--loops", "0"][..], "--loops 0"),
        // Refused up front, with the estimate, before anything is allocated for the loops.
        (&["--loops", "9000000"][..], "--loops 9000000: the fleet would need about"),
        (&["--loops", "10000001"][..], "at most 10000000 loops"),
    ] {
        let mut full = vec!["fleet", "--set", "steps=10"];
        full.extend_from_slice(args);
        if !args.contains(&"--loops") {
            full.extend(["--loops", "2"]);
        }
        let o = etcnet_output(&full);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {e}");
        assert!(e.contains(says) && !e.contains("panicked"), "{args:?}: {e}");
    }
}

#[test]
fn the_fleet_command_reports_every_loop_and_the_spread() {
    let dir = std::env::temp_dir().join(format!("etcnet-fleet-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("fleet.json");
    let o = etcnet_output(&[
        "fleet",
        "--loops",
        "3",
        "--set",
        "steps=300",
        "--set",
        "medium.capacity=1",
        "--vary",
        "plant.x0.0=uniform(-0.3,0.3)",
        "--seed",
        "4",
        "--summary",
        path.to_str().unwrap(),
    ]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(0), "{out}{}", String::from_utf8_lossy(&o.stderr));
    for word in ["fleet of 3 loops", "median", "p90", "worst", "MSTE", "dropped", "loop-steps/s"] {
        assert!(out.contains(word), "{word}: {out}");
    }
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(json["loops"], 3);
    assert_eq!(json["per_loop"].as_array().unwrap().len(), 3);
    assert_eq!(json["capacity"], 1);
    let worst = json["mste"]["worst"].as_f64().unwrap();
    let per: Vec<f64> =
        json["per_loop"].as_array().unwrap().iter().map(|l| l["mste"].as_f64().unwrap()).collect();
    assert_eq!(worst, per.iter().copied().fold(f64::MIN, f64::max));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `etcnet fleet` of `loops` loops of `scenario` with `set` on a medium that keeps them all in
/// memory (limited): its peak memory and its estimate of a loop's, in KiB.
fn memory(scenario: &str, set: &[&str], loops: usize) -> (f64, f64) {
    let summary = crate::common::tmp(&format!("memory-{scenario}-{loops}.json"));
    let loops = loops.to_string();
    let mut args = vec!["fleet", "--loops", &loops, "--scenario", scenario, "--set", "steps=10"];
    args.extend(["--set", "medium.capacity=1000", "--summary", summary.to_str().unwrap()]);
    for s in set {
        args.extend(["--set", s]);
    }
    let o = etcnet_output(&args);
    assert_eq!(o.status.code(), Some(0), "{}", crate::common::both(&o));
    let j: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    (j["peak_rss_mib"].as_f64().unwrap() * 1024.0, j["estimated_kib_a_loop"].as_f64().unwrap())
}

#[test]
fn the_memory_estimated_up_front_is_what_a_loop_holds() {
    // A loop of paper_watch holds about 10 KiB, of chain6 with an event delay eight times that
    // (its events carry the observer's weights): one figure for both would be wrong for one.
    for (scenario, set) in [("paper_watch", &[][..]), ("chain6", &["link.event.delay=3"][..])] {
        let (alone, _) = memory(scenario, set, 1);
        let (peak, estimated) = memory(scenario, set, 2001);
        let measured = (peak - alone) / 2000.0;
        assert!(
            (0.6 * measured..1.6 * measured).contains(&estimated),
            "{scenario} {set:?}: estimated {estimated:.1} KiB a loop, measured {measured:.1}"
        );
    }
}
