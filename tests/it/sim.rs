//! The in-process simulator: the `paper` scenario's summary pinned in both patterns, and the
//! relations between patterns and trigger modes that must hold whatever the numbers.

use proto::{Override, Pattern, Scenario};
use sim::simulate::simulate;
use sim::summary::Figures;

fn paper(overrides: &[&str]) -> Scenario {
    let o: Vec<Override> = overrides.iter().map(|s| s.parse().unwrap()).collect();
    Scenario::load("paper", &o).unwrap()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * b.abs()
}

/// Regression: the figures this reading of the spec gives for `paper`, measured with
/// `etcnet sim --scenario paper --pattern P --summary s.json`. A change here is a change of the
/// scheme, to be explained, not a test to update blindly.
#[test]
fn paper_summary_regression_in_both_patterns() {
    let s = paper(&[]);
    let c = Figures::of(&simulate(&s, Pattern::Centralized));
    assert_eq!((c.steps, c.events), (3000, 27));
    assert!(close(c.mste, 0.42305518324608654), "centralized MSTE {}", c.mste);
    let n = Figures::of(&simulate(&s, Pattern::Networked));
    assert_eq!((n.steps, n.events), (3000, 1));
    assert!(close(n.mste, 0.47531537978318394), "networked MSTE {}", n.mste);
    let t = Figures::of(&simulate(&s.time_triggered(), Pattern::Networked));
    assert_eq!(t.events, 3000);
    assert!(close(t.mste, 0.0028274398236249805), "time-triggered MSTE {}", t.mste);
}

#[test]
fn time_triggered_runs_are_the_same_in_both_patterns() {
    // With an event at every step, "due at k" and "due at k - n" coincide, and w is unused.
    let s = paper(&["trigger.mode=time", "steps=400"]);
    let c = simulate(&s, Pattern::Centralized);
    let n = simulate(&s, Pattern::Networked);
    assert!(c.records.iter().all(|r| r.event));
    assert_eq!(c.records, n.records);
}

#[test]
fn kmax_bounds_the_interval_between_events() {
    let s = paper(&["trigger.kmax=4"]);
    for pattern in [Pattern::Centralized, Pattern::Networked] {
        let run = simulate(&s, pattern);
        let ks: Vec<u64> = run.records.iter().filter(|r| r.event).map(|r| r.k).collect();
        assert_eq!(ks[0], 0);
        assert!(ks.windows(2).all(|w| w[1] - w[0] <= 4), "{pattern}: an interval above kmax");
        assert!(2999 - ks.last().unwrap() < 4);
    }
}

#[test]
fn the_trace_follows_the_plant_and_the_reference() {
    let s = paper(&["steps=50"]);
    let run = simulate(&s, Pattern::Networked);
    assert_eq!(run.records.len(), 50);
    for r in &run.records {
        assert_eq!(r.y, r.x[0]);
        assert_eq!(r.yd, s.yd(r.k));
        assert_eq!(r.z1, r.y - r.yd);
    }
    assert_eq!(run.records[0].xhat, s.observer.xhat0);
}

#[test]
fn a_run_that_fires_only_at_k_0_is_deadlocked() {
    let figures = |sets: &[&str]| Figures::of(&simulate(&paper(sets), Pattern::Networked));
    let stuck = figures(&["steps=300"]);
    assert_eq!((stuck.events, stuck.deadlocked()), (1, true));
    let fed = figures(&["steps=300", "trigger.kmax=5"]);
    assert!(fed.events > 1 && !fed.deadlocked());
    let one = figures(&["steps=1"]);
    assert_eq!((one.events, one.deadlocked()), (1, false), "one step: every step an event");
}

#[test]
fn a_third_order_scenario_runs_generically_in_n() {
    let s = Scenario::load("third_order", &[]).unwrap();
    assert_eq!(s.n, 3);
    let run = simulate(&s.time_triggered(), Pattern::Networked);
    assert!(run.divergence.is_none());
    assert!(run.records.iter().all(|r| r.x.len() == 3 && r.xhat.len() == 3 && r.theta.len() == 3));
}

#[test]
fn divergence_stops_the_run_and_names_the_step_and_signal() {
    let s = paper(&["trigger.mode=time", "action.gamma_a=50"]);
    let run = simulate(&s, Pattern::Centralized);
    let d = run.divergence.expect("this setting diverges");
    assert_eq!(run.records.len() as u64, d.k + 1);
    assert!(d.value.abs() > 1e6 || !d.value.is_finite());
    let last = run.records.last().unwrap();
    let column = match d.signal.as_str() {
        "u" => last.u,
        "J" => last.j,
        s if s.starts_with("xhat") => last.xhat[s[4..].parse::<usize>().unwrap() - 1],
        s => last.x[s[1..].parse::<usize>().unwrap() - 1],
    };
    assert_eq!(column, d.value);
}

/// The tuned shipped scenarios track under their own event triggers in the networked pattern.
///
/// `third_order` (measured: 1706 events, MSTE 0.0027; its time-triggered run 0.0015): the bounds
/// are loose on purpose. MSTE 0.0035, below the untuned time-triggered 0.0052, fails a deadlocked
/// trigger (0.23) by two orders of magnitude, and a rate below 75 % is a real saving. The
/// centralized pattern must not diverge either.
///
/// `paper_watch` (measured: 1019 events, 34.0 %, MSTE 0.00161): the bounds are the
/// issue's target itself, the paper's Table 1 claim of MSTE 0.0022 at 51.2 %, so they fail if the
/// scenario stops beating it.
#[test]
fn the_tuned_scenarios_track_under_their_own_event_triggers() {
    let s = Scenario::load("third_order", &[]).unwrap();
    let n = Figures::of(&simulate(&s, Pattern::Networked));
    assert!(n.diverged.is_none(), "networked: {:?}", n.diverged);
    assert!(n.mste < 0.0035, "networked MSTE {}", n.mste);
    assert!(n.trigger_rate < 0.75, "networked trigger rate {}", n.trigger_rate);
    let t = Figures::of(&simulate(&s.time_triggered(), Pattern::Networked));
    assert!(n.mste < 2.5 * t.mste, "networked MSTE {} against time-triggered {}", n.mste, t.mste);
    let c = Figures::of(&simulate(&s, Pattern::Centralized));
    assert!(c.diverged.is_none(), "centralized: {:?}", c.diverged);
    assert!(c.mste < 0.0035, "centralized MSTE {}", c.mste);

    let s = Scenario::load("paper_watch", &[]).unwrap();
    let n = Figures::of(&simulate(&s, Pattern::Networked));
    assert!(n.diverged.is_none(), "paper_watch networked: {:?}", n.diverged);
    assert!(n.mste <= 0.0022, "paper_watch networked MSTE {}", n.mste);
    assert!(n.trigger_rate <= 0.50, "paper_watch networked trigger rate {}", n.trigger_rate);
    // What makes it work: the same scenario without the watch deadlocks from rest.
    let mut off = s.clone();
    off.trigger.track = None;
    let o = Figures::of(&simulate(&off, Pattern::Networked));
    assert!(o.events < 30 && o.mste > 0.1, "without the watch: {} events, MSTE {}", o.events, o.mste);
}

/// FNV-1a, 64 bits: a fingerprint of a trace file that does not depend on the toolchain.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3))
}

/// Regression pins, not properties: the headline figures of the manual and the trace of every
/// shipped scenario, as this reading of the scheme gives them. `paper_kmax`'s are README.md's
/// (`etcnet run` on its defaults is this run, bit for bit: `tests/it/processes.rs`), `paper_watch`'s
/// are docs/TRIGGERS.md's and docs/REPORT.md's (`etcnet sim --scenario paper_watch --pattern
/// networked`); the fingerprints (FNV-1a of the networked trace CSV, as `etcnet sim --trace`
/// writes it) pin docs/NETWORK.md's "bit for bit what they were". A deliberate change of the
/// scheme updates them here and in the docs together; a change that was not meant to be one is a
/// bug.
#[test]
fn headline_figures_and_shipped_traces_regression() {
    for (name, events, rate, mste, time_mste) in [
        ("paper_kmax", 1352, "45.1", "0.007622", "0.002827"),
        ("paper_watch", 1019, "34.0", "0.001611", "0.001084"),
    ] {
        let s = Scenario::load(name, &[]).unwrap();
        let f = Figures::of(&simulate(&s, Pattern::Networked));
        let t = Figures::of(&simulate(&s.time_triggered(), Pattern::Networked));
        assert_eq!(
            (f.steps, f.events, format!("{:.1}", 100.0 * f.trigger_rate), format!("{:.6}", f.mste)),
            (3000, events, rate.to_string(), mste.to_string()),
            "{name}"
        );
        assert_eq!(format!("{:.6}", t.mste), time_mste, "{name}: its time-triggered run");
    }
    let mut got = Vec::new();
    for (name, _) in proto::scenario::BUILTIN {
        let s = Scenario::load(name, &[]).unwrap();
        let mut csv = Vec::new();
        sim::trace::write(&mut csv, s.n, &simulate(&s, Pattern::Networked).records).unwrap();
        got.push((*name, fnv1a(&csv)));
    }
    assert_eq!(
        got,
        [
            ("paper", 0x87639b16c8afbc2d),
            ("paper_kmax", 0x532a82dadb533b9f),
            ("paper_watch", 0x96837fe7a4824d41),
            ("third_order", 0x300c94bf21d67c76),
            ("chain6", 0xeb23ab53a99fd147),
            ("chain10", 0x6610f5a57b5a0348),
        ],
        "the networked traces of the shipped scenarios (FNV-1a of the CSV)"
    );
}
