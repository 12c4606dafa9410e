//! With a delay bound: a late event predicted through the observer's model, (65) paired with the
//! input that produced its `z1`, (56) with the cost of the step before its own; and with every
//! delay 0, the controller without a bound, bit for bit.

use super::*;

fn scenario() -> Scenario {
    Scenario::load("paper", &[]).unwrap()
}

/// An event of step `k` with the model of `o` and the given control lag.
fn event(o: &Observer, k: u64, z1: f64, lag: u64) -> Event {
    let mut theta = Vec::new();
    o.weights_into(&mut theta);
    let model = Some(Model { theta, lag, age: 0, z1 });
    Event { k, xhat: o.estimate().to_vec(), chi: vec![z1, 0.02], model }
}

/// An observer that has run a few steps, so that its weights are no longer all alike.
fn observer(s: &Scenario) -> Observer {
    let mut o = Observer::new(&s.observer);
    for (y, u) in [(0.3, 0.1), (0.5, -0.2), (0.45, 0.3)] {
        o.step(y, u);
    }
    o
}

#[test]
fn with_every_delay_0_a_bound_changes_nothing_bit_for_bit() {
    let s = scenario();
    let o = observer(&s);
    let mut plain = Controller::new(&s, Pattern::Networked);
    let mut bounded = Controller::delay_tolerant(&s, Pattern::Networked, 0, 3);
    for k in 0..40 {
        let e = (k % 3 == 0).then(|| event(&o, k, 0.1 - 0.004 * k as f64, 0));
        let without = e.clone().map(|e| Event { model: None, ..e });
        let (a, b) = (plain.act(k, without.as_ref()), bounded.act(k, e.as_ref()));
        assert_eq!(a, b, "step {k}");
        assert_eq!(plain.critic_norm().to_bits(), bounded.critic_norm().to_bits());
    }
}

#[test]
fn a_late_event_is_predicted_through_the_observer_s_model_to_the_step_it_is_used_at() {
    let s = scenario();
    let o = observer(&s);
    let mut c = Controller::delay_tolerant(&s, Pattern::Networked, 0, 3);
    let us: Vec<f64> = (0..5).map(|k| c.act(k, None).control.u).collect();
    let (mut on_time, mut far) = (c.clone(), Controller::delay_tolerant(&s, Pattern::Networked, 0, 1));
    for k in 0..5 {
        far.act(k, None);
    }
    // The event of step 3, taken at 5: from xhat(3) with y(3) = z1(3) + yd(3), then a step
    // without an output, with the controls u(3), u(4) (lag 0).
    let e = event(&o, 3, 0.07, 0);
    let mut want = o.clone();
    want.step(0.07 + s.yd(3), us[3]);
    want.predict(us[4]);
    assert_eq!(c.receive(5, &e), Receipt::Late);
    assert_eq!(c.held_estimate(), want.estimate());
    // On time it is used as it came.
    assert_eq!(on_time.receive(5, &Event { k: 5, ..e.clone() }), Receipt::Fresh);
    assert_eq!(on_time.held_estimate(), e.xhat.as_slice());
    // Beyond the bound (2 late, bound 1): held as it came, not predicted.
    assert_eq!(far.receive(5, &e), Receipt::Late);
    assert_eq!(far.held_estimate(), e.xhat.as_slice());
}

#[test]
fn under_a_control_lag_the_estimate_is_carried_to_where_the_control_lands_and_65_pairs_its_input() {
    let s = scenario();
    let o = observer(&s);
    let mut c = Controller::delay_tolerant(&s, Pattern::Networked, 0, 3);
    let us: Vec<f64> =
        (0..7).map(|k| c.act(k, Some(&event(&o, k, 0.1, 0)).filter(|_| k == 0)).control.u).collect();
    // Controls 1 step old at the plant: the event of step 7 taken on time at 7 is carried to 8,
    // the plant's inputs at 7 being u(6).
    let mut twin = c.clone();
    let e = event(&o, 7, 0.09, 1);
    let mut want = o.clone();
    want.step(0.09 + s.yd(7), us[6]);
    assert_eq!(c.receive(7, &e), Receipt::Fresh);
    assert_eq!(c.held_estimate(), want.estimate());
    // (65) of step 7 under lag 1: z1(7) came from u(4) = Wa(4)^T PhiA(4) (n = 2): residue 0 is
    // updated with PhiA(4), J(4), as an event of step 6 without lag would update it.
    let (r0, r1) = (twin.action_norm(4), twin.action_norm(5));
    twin.receive(7, &Event { k: 6, model: None, ..e.clone() });
    assert_ne!(twin.action_norm(4), r0);
    assert_eq!(c.action_norm(4), twin.action_norm(4));
    assert_eq!(c.action_norm(5), r1, "residue 1 untouched");
}
