//! The checks a scenario must pass before anything runs. Each failure is `(key, reason)`.
//!
//! Every value has a range (the table in `docs/SCENARIOS.md`). The caps below are what keeps a
//! scenario that passes from asking for more than a run can have: they are checked before any
//! node allocates by them.

use nalgebra::DMatrix;

use crate::divergence;
use crate::scenario::Scenario;

/// The largest system order `n`. The shipped scenarios go to 6; 32 leaves room for chains of
/// order 10 and beyond. What grows with `n`: the `n + 2` HONN bases each store up to `n + 1`
/// exponents per neuron (see [`MAX_NEURONS`]), the controller keeps `n` copies of `Wa` and
/// `PhiA`, and an event frame is `32 + 16 n` bytes (it fits the codec's 4096 up to `n = 254`).
pub const MAX_ORDER: usize = 32;

/// The most neurons of one HONN basis (each `observer.neurons[i]`, `critic.neurons`,
/// `action.neurons`); the shipped scenarios use at most 120 (chain6, 389 in all), a full quartic
/// over 11 inputs (n = 10's action NN) is 1365. `honn::Basis::new(m, l)` keeps one exponent
/// vector of `m` entries per neuron, about `24 + 8 m` bytes, and each node one weight and one
/// regressor value per neuron (8 bytes each; the controller `n` of each for the action NN). At
/// `n = MAX_ORDER` and every basis at this cap that is about 60 MB in all (`etcnet sim` peaks at
/// 80 MB resident on such a scenario), and a step evaluates a few hundred thousand monomials.
pub const MAX_NEURONS: usize = 10_000;

/// The largest number of steps `K`: 1e9, 116 days at a 10 ms period. Per-step buffers do not
/// start this long ([`Scenario::step_capacity`]).
pub const MAX_STEPS: u64 = 1_000_000_000;

/// The most terms of the reference: `yd` sums them at every step.
pub const MAX_SINES: usize = 64;

/// The longest scenario name, in characters (it is printed in tables and titles).
pub const MAX_NAME: usize = 64;

/// The longest scenario description, in characters.
pub const MAX_DESCRIPTION: usize = 500;

type Check = Result<(), (String, String)>;

fn fail(key: &str, reason: impl Into<String>) -> Check {
    Err((key.to_string(), reason.into()))
}

fn finite(key: &str, v: f64) -> Check {
    if v.is_finite() { Ok(()) } else { fail(key, format!("must be a finite number, got {v}")) }
}

fn positive(key: &str, v: f64) -> Check {
    finite(key, v)?;
    if v > 0.0 { Ok(()) } else { fail(key, format!("must be > 0, got {v}")) }
}

fn non_negative(key: &str, v: f64) -> Check {
    finite(key, v)?;
    if v >= 0.0 { Ok(()) } else { fail(key, format!("must be >= 0, got {v}")) }
}

fn in_unit(key: &str, v: f64, closed_at_zero: bool) -> Check {
    finite(key, v)?;
    let ok = v < 1.0 && if closed_at_zero { v >= 0.0 } else { v > 0.0 };
    let range = if closed_at_zero { "[0, 1)" } else { "(0, 1)" };
    if ok { Ok(()) } else { fail(key, format!("must be in {range}, got {v}")) }
}

fn at_most_bound(key: &str, v: f64) -> Check {
    finite(key, v)?;
    if v.abs() <= divergence::BOUND {
        Ok(())
    } else {
        fail(
            key,
            format!(
                "must be in [-{b:e}, {b:e}] (beyond it a signal counts as diverged), got {v:e}",
                b = divergence::BOUND
            ),
        )
    }
}

fn neurons(key: &str, l: usize) -> Check {
    if (1..=MAX_NEURONS).contains(&l) {
        Ok(())
    } else {
        fail(key, format!("must be in [1, {MAX_NEURONS}] (neurons of one HONN basis), got {l}"))
    }
}

fn text(key: &str, v: &str, min: usize, max: usize) -> Check {
    let len = v.chars().count();
    if !(min..=max).contains(&len) {
        return fail(key, format!("must be {min} to {max} characters long, got {len}"));
    }
    if let Some(c) = v.chars().find(|c| c.is_control()) {
        return fail(key, format!("must not contain control characters, got {c:?}"));
    }
    Ok(())
}

fn length<T>(key: &str, v: &[T], want: usize, what: &str) -> Check {
    if v.len() == want {
        Ok(())
    } else {
        fail(key, format!("expected {want} values ({what}), got {}", v.len()))
    }
}

fn each(key: &str, v: &[f64], check: impl Fn(&str, f64) -> Check) -> Check {
    v.iter().enumerate().try_for_each(|(i, x)| check(&format!("{key}[{i}]"), *x))
}

/// The observer matrix `A` of the error system (12): first column `kappa`, superdiagonal `g`, zeros elsewhere.
pub fn observer_matrix(kappa: &[f64], g: &[f64]) -> DMatrix<f64> {
    let n = kappa.len();
    DMatrix::from_fn(n, n, |r, c| {
        if c == 0 {
            kappa[r]
        } else if c == r + 1 {
            g[r]
        } else {
            0.0
        }
    })
}

/// The spectral radius of a square matrix; NaN if an eigenvalue is (entries too large for the
/// computation), where `f64::max` would quietly drop it.
pub fn spectral_radius(a: &DMatrix<f64>) -> f64 {
    a.complex_eigenvalues().iter().map(|l| l.norm()).fold(0.0, |r, l| if l > r || l.is_nan() { l } else { r })
}

/// All of a scenario's checks, in file order; the first failure is returned.
pub fn scenario(s: &Scenario) -> Check {
    text("name", &s.name, 1, MAX_NAME)?;
    text("description", &s.description, 0, MAX_DESCRIPTION)?;
    let n = s.n;
    if !(2..=MAX_ORDER).contains(&n) {
        return fail("n", format!("the system order must be in [2, {MAX_ORDER}], got {n}"));
    }
    if let Some(order) = s.plant.model.order().filter(|&o| o != n) {
        return fail("plant.model", format!("{:?} is of order {order}, but n = {n}", s.plant.model));
    }
    if !(1..=MAX_STEPS).contains(&s.steps) {
        return fail("steps", format!("must be in [1, {MAX_STEPS}], got {}", s.steps));
    }
    positive("ts", s.ts)?;
    // yd is evaluated up to k = K - 1 + n.
    let t_end = (s.steps + n as u64) as f64 * s.ts;
    if !t_end.is_finite() {
        return fail("ts", format!("(steps + n) * ts must be finite, got {t_end}"));
    }
    let with_n = format!("n = {n}");
    length("plant.x0", &s.plant.x0, n, &with_n)?;
    each("plant.x0", &s.plant.x0, at_most_bound)?;
    finite("plant.disturbance", s.plant.disturbance)?;

    finite("reference.offset", s.reference.offset)?;
    if s.reference.sine.len() > MAX_SINES {
        return fail("reference.sine", format!("at most {MAX_SINES} terms, got {}", s.reference.sine.len()));
    }
    for (i, sine) in s.reference.sine.iter().enumerate() {
        finite(&format!("reference.sine[{i}].amplitude"), sine.amplitude)?;
        let key = format!("reference.sine[{i}].omega_pi");
        finite(&key, sine.omega_pi)?;
        let phase = sine.omega_pi * std::f64::consts::PI * t_end;
        if !phase.is_finite() {
            return fail(&key, format!("omega_pi * pi * (steps + n) * ts must be finite, got {phase}"));
        }
    }
    let reach = s.reference.offset.abs() + s.reference.sine.iter().map(|t| t.amplitude.abs()).sum::<f64>();
    // The terms are finite and non-negative: the sum can overflow to infinity, never be NaN.
    if reach > divergence::BOUND {
        return fail(
            "reference",
            format!(
                "|offset| + the sum of |amplitude| is {reach:e}: yd must stay within the divergence bound {:e}",
                divergence::BOUND
            ),
        );
    }

    let o = &s.observer;
    length("observer.neurons", &o.neurons, n, &with_n)?;
    for (i, &l) in o.neurons.iter().enumerate() {
        neurons(&format!("observer.neurons[{i}]"), l)?;
    }
    length("observer.kappa", &o.kappa, n, &with_n)?;
    each("observer.kappa", &o.kappa, finite)?;
    length("observer.g", &o.g, n - 1, &format!("n - 1 = {}", n - 1))?;
    each("observer.g", &o.g, finite)?;
    length("observer.rho", &o.rho, n, &with_n)?;
    each("observer.rho", &o.rho, positive)?;
    length("observer.sigma", &o.sigma, n, &with_n)?;
    each("observer.sigma", &o.sigma, |k, v| in_unit(k, v, true))?;
    finite("observer.theta0", o.theta0)?;
    length("observer.xhat0", &o.xhat0, n, &with_n)?;
    each("observer.xhat0", &o.xhat0, at_most_bound)?;
    let radius = spectral_radius(&observer_matrix(&o.kappa, &o.g));
    // Entries too large for the eigenvalue computation give NaN: refused too.
    if radius.is_nan() || radius >= 1.0 {
        let shown = match radius {
            r if r.is_nan() => "not a number (entries too large)".to_string(),
            r if r < 1e6 => format!("{r:.4} >= 1"),
            r => format!("{r:.4e} >= 1"),
        };
        return fail(
            "observer.kappa",
            format!(
                "the observer matrix A (first column kappa, superdiagonal g) must be Schur, but its spectral radius is {shown}"
            ),
        );
    }

    let c = &s.critic;
    neurons("critic.neurons", c.neurons)?;
    positive("critic.gamma_c", c.gamma_c)?;
    in_unit("critic.gamma", c.gamma, false)?;
    non_negative("critic.tau", c.tau)?;
    if c.horizon == 0 {
        return fail("critic.horizon", "must be >= 1");
    }
    finite("critic.w0", c.w0)?;

    let a = &s.action;
    neurons("action.neurons", a.neurons)?;
    positive("action.gamma_a", a.gamma_a)?;
    finite("action.w0", a.w0)?;

    let t = &s.trigger;
    non_negative("trigger.gamma", t.gamma)?;
    non_negative("trigger.a", t.a)?;
    non_negative("trigger.b", t.b)?;
    positive("trigger.c", t.c)?;
    if t.kmax == Some(0) {
        return fail("trigger.kmax", "must be >= 1 (or none)");
    }
    if let Some(m) = t.min_interval {
        if m == 0 {
            return fail("trigger.min_interval", "must be >= 1 (or none)");
        }
        if let Some(kmax) = t.kmax.filter(|&kmax| kmax < m) {
            return fail("trigger.kmax", format!("must be >= trigger.min_interval = {m}, got {kmax}"));
        }
    }
    if let Some(d) = &t.dynamic {
        if !t.delta_test {
            return fail(
                "trigger.dynamic",
                "is the dynamic form of the test on Delta, but trigger.delta_test = false",
            );
        }
        in_unit("trigger.dynamic.lambda", d.lambda, true)?;
        positive("trigger.dynamic.sigma", d.sigma)?;
        if d.sigma > 1.0 {
            return fail("trigger.dynamic.sigma", format!("must be in (0, 1], got {}", d.sigma));
        }
        positive("trigger.dynamic.theta", d.theta)?;
        non_negative("trigger.dynamic.eta0", d.eta0)?;
    }
    if let Some(w) = &t.track {
        if w.level.is_none() && w.change.is_none() {
            return fail("trigger.track", "give level, change or both");
        }
        if let Some(v) = w.level {
            non_negative("trigger.track.level", v)?;
        }
        if let Some(v) = w.change {
            non_negative("trigger.track.change", v)?;
        }
    }
    if !t.delta_test && t.track.is_none() && t.kmax.is_none() {
        return fail(
            "trigger.delta_test",
            "is false, and neither trigger.track nor trigger.kmax is given: only k = 0 would fire",
        );
    }
    crate::link::validate(&s.link)?;
    model_fits(s)?;
    crate::medium::validate(&s.medium)
}

/// With a delay bound the event carries the observer's weights ([`crate::Model`]): the frame
/// must hold them.
fn model_fits(s: &Scenario) -> Check {
    let delayed = s.link.bound.map_or_else(
        || {
            [&s.link.output, &s.link.event, &s.link.control]
                .into_iter()
                .flatten()
                .any(|l| l.delay > 0 || l.delay_ms > 0.0)
        },
        |b| b > 0,
    );
    let weights: usize = s.observer.neurons.iter().sum();
    // Header, k, two vectors of n, and the model: theta's length and values, lag, age, z1.
    let bytes = crate::codec::HEADER + 8 + 2 * (8 + 8 * s.n) + 8 + 8 * weights + 24;
    if delayed && bytes > crate::codec::MAX_FRAME {
        return fail(
            "link.bound",
            format!(
                "a delay bound makes every event carry the observer's {weights} weights: {bytes} bytes, more than a frame holds ({}); fewer observer.neurons, or no delay",
                crate::codec::MAX_FRAME
            ),
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn observer_matrix_layout() {
        let a = observer_matrix(&[1.0, 2.0, 3.0], &[4.0, 5.0]);
        assert_eq!(a, DMatrix::from_row_slice(3, 3, &[1.0, 4.0, 0.0, 2.0, 0.0, 5.0, 3.0, 0.0, 0.0]));
    }

    #[test]
    fn spectral_radius_by_hand() {
        // Paper: l^2 + 0.6 l + 0.08 = 0, roots -0.2 and -0.4.
        let r = spectral_radius(&observer_matrix(&[-0.6, -0.2], &[0.4]));
        assert!((r - 0.4).abs() < 1e-12, "{r}");
        // l^2 - 0 l + 0.81 = 0 (kappa = (0, -0.81), g = 1): roots +-0.9i, radius 0.9.
        let r = spectral_radius(&observer_matrix(&[0.0, -0.81], &[1.0]));
        assert!((r - 0.9).abs() < 1e-12, "{r}");
        // kappa = (0, -1.21): radius 1.1, not Schur.
        assert!(spectral_radius(&observer_matrix(&[0.0, -1.21], &[1.0])) > 1.0);
    }

    #[test]
    fn a_marginally_stable_observer_is_refused() {
        let mut s = Scenario::load("paper", &[]).unwrap();
        s.observer.kappa = vec![0.0, -1.0];
        s.observer.g = vec![1.0];
        let (key, reason) = scenario(&s).unwrap_err();
        assert_eq!(key, "observer.kappa");
        assert!(reason.contains("Schur"));
    }

    #[test]
    fn a_fixed_order_model_must_match_n_and_the_chain_takes_any() {
        let mut s = Scenario::load("third_order", &[]).unwrap();
        s.plant.model = crate::scenario::PlantModel::Paper;
        let (key, reason) = scenario(&s).unwrap_err();
        assert_eq!(key, "plant.model");
        assert_eq!(reason, "Paper is of order 2, but n = 3");
        s.plant.model = crate::scenario::PlantModel::Chain;
        assert_eq!(scenario(&s), Ok(()));
    }

    #[test]
    fn the_shipped_scenarios_are_valid() {
        for (name, _) in crate::scenario::BUILTIN {
            let s = Scenario::load(name, &[]).unwrap();
            assert_eq!(&s.name, name);
        }
    }

    fn key_of(sets: &[String]) -> String {
        let o: Vec<crate::Override> = sets.iter().map(|s| s.parse().unwrap()).collect();
        match Scenario::load("paper", &o) {
            Err(crate::ScenarioError::Invalid { key, .. }) => key,
            other => panic!("{sets:?}: expected a validation error, got {other:?}"),
        }
    }

    #[test]
    fn every_count_has_a_cap_named_by_its_key() {
        let one = |set: String| key_of(&[set]);
        assert_eq!(one("critic.neurons=100000000000".into()), "critic.neurons");
        assert_eq!(one(format!("critic.neurons={}", MAX_NEURONS + 1)), "critic.neurons");
        assert_eq!(one(format!("action.neurons={}", MAX_NEURONS + 1)), "action.neurons");
        assert_eq!(one(format!("observer.neurons=[12, {}]", i64::MAX)), "observer.neurons[1]");
        assert_eq!(one(format!("n={}", MAX_ORDER + 1)), "n");
        assert_eq!(one(format!("steps={}", MAX_STEPS + 1)), "steps");
        assert_eq!(one("steps=9223372036854775807".into()), "steps");
        let sines = vec!["{ amplitude = 0.0, omega_pi = 1.0 }"; MAX_SINES + 1].join(", ");
        assert_eq!(one(format!("reference.sine=[{sines}]")), "reference.sine");
        assert_eq!(one(String::from("name=\"\"")), "name");
        assert_eq!(one(format!("name=\"{}\"", "x".repeat(MAX_NAME + 1))), "name");
        assert_eq!(one(String::from("name=\"a\\u001b[2Jb\"")), "name");
        assert_eq!(one(format!("description=\"{}\"", "x".repeat(MAX_DESCRIPTION + 1))), "description");
        // At the caps, accepted (validation only: nothing is built here).
        let at_caps = |sets: &[String]| {
            let o: Vec<crate::Override> = sets.iter().map(|s| s.parse().unwrap()).collect();
            Scenario::load("paper", &o)
        };
        let s = at_caps(&[
            format!("critic.neurons={MAX_NEURONS}"),
            format!("action.neurons={MAX_NEURONS}"),
            format!("observer.neurons=[{MAX_NEURONS}, {MAX_NEURONS}]"),
            format!("steps={MAX_STEPS}"),
            format!("critic.horizon={}", u32::MAX),
            format!("reference.sine=[{}]", vec!["{ amplitude = 0.0, omega_pi = 1.0 }"; MAX_SINES].join(", ")),
            format!("name=\"{}\"", "x".repeat(MAX_NAME)),
        ])
        .unwrap();
        assert_eq!((s.critic.neurons, s.steps, s.critic.horizon), (MAX_NEURONS, MAX_STEPS, u32::MAX));
        // One past u32 is refused by the type, by key.
        assert_eq!(one(format!("critic.horizon={}", u64::from(u32::MAX) + 1)), "critic.horizon");
    }

    #[test]
    fn the_largest_order_is_accepted_and_its_event_fits_a_frame() {
        let n = MAX_ORDER;
        let list = |v: f64, len: usize| format!("[{}]", vec![v.to_string(); len].join(", "));
        let sets: Vec<String> = vec![
            "plant.model=\"chain\"".into(),
            format!("n={n}"),
            format!("plant.x0={}", list(0.0, n)),
            format!("observer.neurons={}", list(3.0, n)),
            format!("observer.kappa={}", list(-0.1, n)),
            format!("observer.g={}", list(0.4, n - 1)),
            format!("observer.rho={}", list(0.1, n)),
            format!("observer.sigma={}", list(0.001, n)),
            format!("observer.xhat0={}", list(0.0, n)),
        ];
        let o: Vec<crate::Override> = sets.iter().map(|s| s.parse().unwrap()).collect();
        let s = Scenario::load("paper", &o).unwrap();
        assert_eq!(s.n, MAX_ORDER);
        let frame = crate::codec::encode(&crate::Event {
            k: u64::MAX,
            xhat: vec![1.0; n],
            chi: vec![1.0; n],
            model: None,
        });
        assert!(frame.len() <= crate::codec::MAX_FRAME, "{} > {}", frame.len(), crate::codec::MAX_FRAME);
        let mut sets = sets;
        sets[1] = format!("n={}", n + 1);
        assert_eq!(key_of(&sets), "n");
    }

    #[test]
    fn values_are_refused_where_the_run_would_break() {
        let one = |set: &str| key_of(&[set.to_string()]);
        // Beyond the divergence bound a start counts as diverged at k = 0.
        assert_eq!(one("plant.x0=[0.0, 2e6]"), "plant.x0[1]");
        assert_eq!(one("observer.xhat0=[-2e6, 0.0]"), "observer.xhat0[0]");
        assert_eq!(one("reference.offset=1e7"), "reference");
        assert_eq!(one("reference.sine.0.amplitude=1e308"), "reference");
        // yd(k) for k up to K - 1 + n must be finite: the time, then each phase.
        assert_eq!(one("ts=1e306"), "ts");
        assert_eq!(one("reference.sine.1.omega_pi=1e307"), "reference.sine[1].omega_pi");
        // Entries too large for the eigenvalues: NaN is not < 1.
        let a = observer_matrix(&[1e308, -1e308], &[0.4]);
        assert!(spectral_radius(&a).is_nan(), "{}", spectral_radius(&a));
        assert_eq!(one("observer.kappa=[1e308, -1e308]"), "observer.kappa");
    }

    #[test]
    fn the_trigger_options_are_checked_by_key() {
        let load = |sets: &[&str]| {
            let o: Vec<crate::Override> = sets.iter().map(|s| s.parse().unwrap()).collect();
            Scenario::load("paper", &o)
        };
        let key_of = |sets: &[&str]| match load(sets) {
            Err(crate::ScenarioError::Invalid { key, .. }) => key,
            other => panic!("{sets:?}: expected a validation error, got {other:?}"),
        };
        assert_eq!(key_of(&["trigger.min_interval=0"]), "trigger.min_interval");
        assert_eq!(key_of(&["trigger.min_interval=3", "trigger.kmax=2"]), "trigger.kmax");
        assert_eq!(key_of(&["trigger.dynamic.lambda=1"]), "trigger.dynamic.lambda");
        assert_eq!(key_of(&["trigger.dynamic.sigma=0"]), "trigger.dynamic.sigma");
        assert_eq!(key_of(&["trigger.dynamic.sigma=1.5"]), "trigger.dynamic.sigma");
        assert_eq!(key_of(&["trigger.dynamic.theta=0"]), "trigger.dynamic.theta");
        assert_eq!(key_of(&["trigger.dynamic.eta0=-1"]), "trigger.dynamic.eta0");
        assert_eq!(
            key_of(&["trigger.dynamic.theta=2", "trigger.delta_test=false", "trigger.kmax=3"]),
            "trigger.dynamic"
        );
        assert_eq!(key_of(&["trigger.track.level=-0.1"]), "trigger.track.level");
        assert_eq!(key_of(&["trigger.track.change=-0.1"]), "trigger.track.change");
        assert_eq!(key_of(&["trigger.track={}"]), "trigger.track");
        assert_eq!(key_of(&["trigger.delta_test=false"]), "trigger.delta_test");
        assert_eq!(key_of(&["trigger.dynamic.lamda=0.5"]), "trigger.dynamic.lamda");
        // Accepted: equal kmax and min_interval; the watch alone; defaults filled in.
        assert!(load(&["trigger.min_interval=3", "trigger.kmax=3"]).is_ok());
        let s = load(&["trigger.delta_test=false", "trigger.track.level=0.03"]).unwrap();
        assert_eq!(s.trigger.track.unwrap().level, Some(0.03));
        let d = load(&["trigger.dynamic.lambda=0.5"]).unwrap().trigger.dynamic.unwrap();
        assert_eq!((d.lambda, d.sigma, d.eta0), (0.5, 1.0, 0.0));
        // Every option set survives the trip through TOML that hands a scenario to a node.
        let all = [
            "trigger.kmax=9",
            "trigger.min_interval=2",
            "trigger.dynamic.theta=3",
            "trigger.track.change=0.1",
            "trigger.track.level=0.2",
        ];
        let s = load(&all).unwrap();
        assert_eq!(Scenario::from_toml("copy", &s.to_toml(), &[]).unwrap(), s);
        let s = load(&["trigger.delta_test=false", "trigger.kmax=4"]).unwrap();
        assert_eq!(Scenario::from_toml("copy", &s.to_toml(), &[]).unwrap(), s);
    }
}
