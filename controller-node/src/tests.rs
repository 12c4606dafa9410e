//! The controller's steps against values worked out by hand, on a basis small enough to write
//! down: critic over `chi` with `(1, tanh chi1, tanh chi2)`, action over `xi` with
//! `(1, tanh xi1, tanh xi2)`, every initial weight `0.001`.

use super::*;

const W0: f64 = 0.001;

fn scenario() -> Scenario {
    let mut s = Scenario::load("paper", &[]).unwrap();
    s.critic.neurons = 3;
    s.action.neurons = 3;
    s
}

fn event(k: u64, xhat: [f64; 2], chi: [f64; 2]) -> Event {
    Event { k, xhat: xhat.to_vec(), chi: chi.to_vec(), model: None }
}

fn close(a: f64, b: f64) {
    assert!((a - b).abs() <= 1e-15 * b.abs().max(1.0), "{a} != {b}");
}

/// `J`, `Wc` after the update and `u` of step 0 with the event `e0`.
fn step0_by_hand() -> (f64, [f64; 3], f64) {
    let phi_c = [1.0, 0.5_f64.tanh(), 0.0];
    let j0 = W0 * (phi_c[0] + phi_c[1]);
    let td = j0 - 0.65 * 0.0 + 0.65_f64.powi(11) * 1.0;
    let wc = phi_c.map(|p| W0 - 0.21 * p * td);
    let u0 = W0 * (1.0 + 0.1_f64.tanh() + 0.2_f64.tanh());
    (j0, wc, u0)
}

#[test]
fn step_zero_critic_and_action_by_hand() {
    let s = scenario();
    let mut c = Controller::new(&s, Pattern::Networked);
    let out = c.act(0, Some(&event(0, [0.1, 0.2], [0.5, 0.0])));
    let (j0, wc, u0) = step0_by_hand();
    close(out.j, j0);
    close(c.critic_norm(), wc.iter().map(|w| w * w).sum::<f64>().sqrt());
    close(out.control.u, u0);
    // w(1) = |Wa(1 - n)|^2: the initial vector's.
    assert_eq!(out.control.w_next, 3.0 * W0 * W0);
}

#[test]
fn the_critic_is_not_updated_without_an_event_and_p_is_zero_inside_tau() {
    let s = scenario();
    let mut c = Controller::new(&s, Pattern::Networked);
    c.act(0, Some(&event(0, [0.0, 0.0], [0.005, 0.0])));
    // |z1| = 0.005 <= tau: p = 0, td = J(0) - 0.
    let phi1 = 0.005_f64.tanh();
    let j0 = W0 * (1.0 + phi1);
    let wc = [W0 - 0.21 * j0, W0 - 0.21 * phi1 * j0, W0];
    let norm = wc.iter().map(|w| w * w).sum::<f64>().sqrt();
    close(c.critic_norm(), norm);
    let out = c.act(1, None);
    close(c.critic_norm(), norm);
    // J(1) uses the held chi(0) and the updated Wc.
    close(out.j, wc[0] + wc[1] * phi1);
}

#[test]
fn networked_action_update_is_due_at_an_event_and_uses_k_minus_n() {
    let s = scenario();
    let mut c = Controller::new(&s, Pattern::Networked);
    c.act(0, Some(&event(0, [0.1, 0.2], [0.5, 0.0])));
    c.act(1, None);
    let (j0, _, _) = step0_by_hand();
    let phi_a0 = [1.0, 0.1_f64.tanh(), 0.2_f64.tanh()];
    let z2 = -0.3;
    let out = c.act(2, Some(&event(2, [0.4, -0.2], [z2, 0.7])));
    let wa2 = phi_a0.map(|p| W0 - 0.28 * p * (z2 + j0));
    close(c.action_norm(2), wa2.iter().map(|w| w * w).sum::<f64>().sqrt());
    let u2 = wa2[0] + wa2[1] * 0.4_f64.tanh() + wa2[2] * (-0.2_f64).tanh();
    close(out.control.u, u2);
    // w(3) = |Wa(1)|^2, never updated.
    assert_eq!(out.control.w_next, 3.0 * W0 * W0);
}

#[test]
fn networked_without_an_event_keeps_wa_k_minus_n() {
    let s = scenario();
    let mut c = Controller::new(&s, Pattern::Networked);
    c.act(0, Some(&event(0, [0.1, 0.2], [0.5, 0.0])));
    c.act(1, None);
    let out = c.act(2, None);
    close(c.action_norm(2), (3.0 * W0 * W0).sqrt());
    // ZOH: xi(2) = [xhat(0), yd(4)] with the held estimate.
    close(out.control.u, W0 * (1.0 + 0.1_f64.tanh() + 0.2_f64.tanh()));
}

#[test]
fn centralized_action_update_is_due_when_an_event_fired_at_k_minus_n() {
    let s = scenario();
    let mut c = Controller::new(&s, Pattern::Centralized);
    assert_eq!(c.prepare(0, 0.5), 3.0 * W0 * W0);
    c.act(0, Some(&event(0, [0.1, 0.2], [0.5, 0.0])));
    c.prepare(1, 0.2);
    c.act(1, None);
    // No event at 2, but one at 0 = 2 - n: due, with z1(2) known everywhere.
    let z2 = -0.3;
    let w2 = c.prepare(2, z2);
    let (j0, _, _) = step0_by_hand();
    let phi_a0 = [1.0, 0.1_f64.tanh(), 0.2_f64.tanh()];
    let wa2 = phi_a0.map(|p| W0 - 0.28 * p * (z2 + j0));
    close(w2, wa2.iter().map(|w| w * w).sum::<f64>());
    let out = c.act(2, None);
    close(out.control.u, wa2[0] + wa2[1] * 0.1_f64.tanh() + wa2[2] * 0.2_f64.tanh());
    // No event at 1 = 3 - n: not due at 3.
    let w3 = c.prepare(3, 0.9);
    assert_eq!(w3, 3.0 * W0 * W0);
}

#[test]
fn a_switched_off_critic_gives_j_zero_and_still_acts() {
    let mut s = scenario();
    s.critic.enabled = false;
    let mut c = Controller::new(&s, Pattern::Networked);
    let out = c.act(0, Some(&event(0, [0.1, 0.2], [0.5, 0.0])));
    assert_eq!(out.j, 0.0);
    close(c.critic_norm(), (3.0 * W0 * W0).sqrt());
    close(out.control.u, W0 * (1.0 + 0.1_f64.tanh() + 0.2_f64.tanh()));
}

#[test]
fn the_critic_update_is_right_up_to_the_largest_horizon() {
    // gamma^(N+1) = exp((N+1) ln gamma): with gamma = 1 - 2^-33, about e^-0.25 at N = 2^31 - 1
    // (one past i32::MAX) and e^-0.5 at N = u32::MAX; N = 10 is the paper's.
    let gamma = 1.0 - 2f64.powi(-33);
    for horizon in [10, i32::MAX as u32, u32::MAX] {
        let mut s = scenario();
        s.critic.gamma = gamma;
        s.critic.horizon = horizon;
        let mut c = Controller::new(&s, Pattern::Networked);
        let out = c.act(0, Some(&event(0, [0.1, 0.2], [0.5, 0.0])));
        let discount = ((f64::from(horizon) + 1.0) * (-(2f64.powi(-33))).ln_1p()).exp();
        let phi_c = [1.0, 0.5_f64.tanh(), 0.0];
        // |z1| = 0.5 > tau: p = 1, and J(-1) = 0.
        let td = out.j + discount;
        let norm = phi_c.map(|p| W0 - 0.21 * p * td).iter().map(|w| w * w).sum::<f64>().sqrt();
        let got = c.critic_norm();
        assert!(
            (got - norm).abs() <= 1e-12 * norm,
            "N = {horizon}: |Wc| = {got}, want {norm} (gamma^(N+1) = {discount})"
        );
    }
}
