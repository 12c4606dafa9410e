//! Events that reach the controller late, or stale: which hold and which update (65) they feed.

use super::*;

fn scenario() -> Scenario {
    let mut s = Scenario::load("paper", &[]).unwrap();
    s.critic.neurons = 3;
    s.action.neurons = 3;
    s
}

fn event(k: u64, z1: f64) -> Event {
    Event { k, xhat: vec![0.1 + 0.01 * k as f64, -0.2], chi: vec![z1, 0.3], model: None }
}

/// Both controllers through steps `0..until` with the same events (at 0 and 1).
fn twins(late: u64, until: u64) -> (Controller, Controller) {
    let s = scenario();
    let mut on_time = Controller::with_lateness(&s, Pattern::Networked, late);
    let mut delayed = on_time.clone();
    for k in 0..until {
        let e = (k < 2).then(|| event(k, 0.4 - 0.1 * k as f64));
        on_time.act(k, e.as_ref());
        delayed.act(k, e.as_ref());
    }
    (on_time, delayed)
}

#[test]
fn a_late_event_feeds_the_update_of_its_own_step_with_phi_a_and_j_of_j_minus_n() {
    // n = 2: the event of step 4, on time in one controller, one step late in the other.
    let (mut on_time, mut delayed) = twins(1, 4);
    let e4 = event(4, -0.25);
    on_time.act(4, Some(&e4));
    let held_before = delayed.act(4, None).control.ack;
    assert_eq!(held_before, Some(1));
    on_time.act(5, None);
    assert_eq!(delayed.receive(5, &e4), Receipt::Late);
    let step = delayed.decide(5, true);
    // Wa of residue 0 is now what the on-time controller formed at step 4: PhiA(2), J(2), z1(4).
    assert_eq!(delayed.action_norm(4), on_time.action_norm(4));
    assert_eq!(step.control.ack, Some(4));
    assert_eq!(delayed.held_event(), Some(4));
}

#[test]
fn an_event_late_by_n_or_more_updates_the_weights_of_its_residue_as_they_stand() {
    // The event of step 2 comes at step 4 (n = 2 late): residue 0 then holds Wa(2) = Wa(0); (65)
    // of step 2 turns it into what the on-time controller had since step 2, and Wa(4) is that.
    let (mut on_time, mut delayed) = twins(2, 2);
    let e2 = event(2, 0.6);
    on_time.act(2, Some(&e2));
    delayed.act(2, None);
    on_time.act(3, None);
    delayed.act(3, None);
    on_time.act(4, None);
    assert_eq!(delayed.receive(4, &e2), Receipt::Late);
    delayed.decide(4, true);
    assert_eq!(delayed.action_norm(4), on_time.action_norm(4));
    assert_ne!(delayed.action_norm(4), (3.0f64 * 1e-6).sqrt(), "the update was applied");
}

#[test]
fn an_event_later_than_the_history_is_held_but_feeds_no_update() {
    let (_, mut delayed) = twins(0, 3);
    let j3 = delayed.act(3, None).j;
    delayed.act(4, None);
    let mut reference = delayed.clone();
    let e4 = event(4, -0.25);
    assert_eq!(delayed.receive(5, &e4), Receipt::Late);
    let got = delayed.decide(5, true);
    // The same estimate on time at step 5, with z1 = -J(3): its update (65) is exactly zero, so
    // u(5) is the held xhat(4) under unchanged weights.
    let as_if = Event { k: 5, xhat: e4.xhat.clone(), chi: vec![-j3, e4.chi[1]], model: None };
    let want = reference.act(5, Some(&as_if));
    assert_eq!(got.control.u, want.control.u);
    assert_eq!(
        (delayed.action_norm(4), delayed.action_norm(5)),
        (reference.action_norm(4), reference.action_norm(5))
    );
    assert_eq!(delayed.held_event(), Some(4));
}

#[test]
fn an_event_no_newer_than_the_one_held_is_stale_and_changes_nothing() {
    let (mut a, _) = twins(3, 4);
    let mut b = a.clone();
    assert_eq!(a.receive(4, &event(1, 9.0)), Receipt::Stale);
    assert_eq!(a.receive(4, &event(0, 9.0)), Receipt::Stale);
    let sa = a.decide(4, false);
    let sb = b.act(4, None);
    assert_eq!(sa, sb);
    assert_eq!(a.critic_norm(), b.critic_norm());
}

#[test]
fn the_ack_is_the_step_of_the_newest_event_held() {
    let s = scenario();
    let mut c = Controller::new(&s, Pattern::Networked);
    assert_eq!(c.act(0, None).control.ack, None, "nothing held before the first event");
    assert_eq!(c.act(1, Some(&event(1, 0.2))).control.ack, Some(1));
    assert_eq!(c.act(2, None).control.ack, Some(1));
}
