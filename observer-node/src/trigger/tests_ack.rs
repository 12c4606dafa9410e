//! `ack = true`: `Delta` against the last acknowledged estimate, at its boundary.

use super::*;
use proto::Scenario;

/// The paper's trigger with `Gamma = 0` and `a = c`: the threshold is 1 whenever `w = 0`.
fn unit(ack: bool) -> Trigger {
    let mut cfg = Scenario::load("paper", &[]).unwrap().trigger;
    cfg.gamma = 0.0;
    cfg.a = cfg.c;
    cfg.ack = ack;
    Trigger::new(&cfg).holding(&[0.0, 0.0])
}

fn v(a: f64, b: f64) -> [f64; 2] {
    [a, b]
}

const ABOVE: f64 = 1.0 + 4.0 * f64::EPSILON;

#[test]
fn an_unacknowledged_event_leaves_delta_measured_from_what_the_controller_holds() {
    // The event of step 0 at xhat = (2, 0) is lost: no acknowledgement. The controller still
    // holds xhat(0) = (0, 0), and |Delta|^2 is measured from it: 1 exactly is no event, just
    // above 1 fires (again), although from the last sent (2, 0) it is below 1.
    let mut t = unit(true);
    assert!(t.decide(0, &v(2.0, 0.0), 0.0, 0.0));
    t.acknowledge(None);
    assert!(!t.decide(1, &v(1.0, 0.0), 0.0, 0.0));
    assert!(t.decide(2, &v(ABOVE, 0.0), 0.0, 0.0), "a lost event is followed by another");
    // Without ack the same steps fire nothing: Delta is from the last sent (2, 0).
    let mut t = unit(false);
    assert!(t.decide(0, &v(2.0, 0.0), 0.0, 0.0));
    assert!(!t.decide(1, &v(1.0, 0.0), 0.0, 0.0));
    assert!(!t.decide(2, &v(ABOVE, 0.0), 0.0, 0.0));
}

#[test]
fn an_acknowledgement_moves_the_reference_to_that_event_not_to_a_later_one() {
    let mut t = unit(true);
    assert!(t.decide(0, &v(0.0, 0.0), 0.0, 0.0));
    t.acknowledge(Some(0));
    assert!(t.decide(1, &v(ABOVE, 0.0), 0.0, 0.0));
    // Event 1 is not acknowledged (the controller still holds event 0): at (1, 0) Delta is 1
    // from event 0, no event; just above, an event, though it is close to event 1's estimate.
    t.acknowledge(Some(0));
    assert!(!t.decide(2, &v(1.0, 0.0), 0.0, 0.0));
    assert!(t.decide(3, &v(ABOVE, 1e-9), 0.0, 0.0));
    // Both are acknowledged at once by the newer step: the reference is event 3.
    t.acknowledge(Some(3));
    assert!(!t.decide(4, &v(ABOVE + 1.0, 1e-9), 0.0, 0.0));
    assert!(t.decide(5, &v(ABOVE + 1.0 + 1e-6, 1e-9), 0.0, 0.0));
}

#[test]
fn stale_unknown_and_absent_acknowledgements_change_nothing() {
    let mut t = unit(true);
    assert!(t.decide(0, &v(0.0, 0.0), 0.0, 0.0));
    t.acknowledge(Some(0));
    assert!(t.decide(1, &v(3.0, 0.0), 0.0, 0.0));
    // An acknowledgement of a step that was no event, of an older one, or none at all.
    for ack in [Some(2), Some(0), None] {
        t.acknowledge(ack);
        assert!(!t.decide(2, &v(1.0, 0.0), 0.0, 0.0), "{ack:?}: still measured from event 0");
    }
    // Without ack, acknowledgements are ignored: Delta is from the last sent.
    let mut t = unit(false);
    assert!(t.decide(0, &v(0.0, 0.0), 0.0, 0.0));
    assert!(t.decide(1, &v(3.0, 0.0), 0.0, 0.0));
    t.acknowledge(Some(0));
    assert!(!t.decide(2, &v(3.0 + 1.0, 0.0), 0.0, 0.0));
}

#[test]
fn acknowledged_before_the_next_step_ack_decides_as_without_it() {
    // A perfect link: each event is acknowledged before the next decision.
    let xs: Vec<f64> = (0..40).map(|k| (k as f64 * 0.37).sin() * 3.0).collect();
    let mut with = unit(true);
    let mut without = unit(false);
    for (k, &x) in xs.iter().enumerate() {
        let (a, b) =
            (with.decide(k as u64, &v(x, 0.0), 0.0, 0.0), without.decide(k as u64, &v(x, 0.0), 0.0, 0.0));
        assert_eq!(a, b, "step {k}");
        with.acknowledge(with.last_event());
    }
}

#[test]
fn the_heartbeat_counts_from_the_last_sent_and_the_watch_from_the_acknowledged() {
    let mut cfg = Scenario::load("paper", &[]).unwrap().trigger;
    cfg.ack = true;
    cfg.delta_test = false;
    cfg.kmax = Some(3);
    cfg.track = Some(proto::scenario::TrackTrigger { level: None, change: Some(0.25) });
    let mut t = Trigger::new(&cfg).holding(&[0.0, 0.0]);
    let x = v(0.0, 0.0);
    assert!(t.decide(0, &x, 0.5, 0.0));
    // Not acknowledged: the watch's change is from the held z1 = 0, |0.25| is not above 0.25.
    assert!(!t.decide(1, &x, 0.25, 0.0));
    assert!(t.decide(2, &x, 0.25 + 2f64.powi(-40), 0.0), "watch, from the held z1 = 0");
    t.acknowledge(Some(2));
    // The heartbeat: 3 steps after the last sent (2), with nothing else.
    assert!(!t.decide(3, &x, 0.25, 0.0));
    assert!(!t.decide(4, &x, 0.25, 0.0));
    assert!(t.decide(5, &x, 0.25, 0.0));
}
