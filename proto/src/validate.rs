//! The checks a scenario must pass before anything runs. Each failure is `(key, reason)`.

use nalgebra::DMatrix;

use crate::scenario::Scenario;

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

/// The observer matrix `A` of (13): first column `kappa`, superdiagonal `g`, zeros elsewhere.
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

/// The spectral radius of a square matrix.
pub fn spectral_radius(a: &DMatrix<f64>) -> f64 {
    a.complex_eigenvalues().iter().map(|l| l.norm()).fold(0.0, f64::max)
}

/// All of a scenario's checks, in file order; the first failure is returned.
pub fn scenario(s: &Scenario) -> Check {
    let n = s.n;
    if n < 2 {
        return fail("n", format!("the system order must be >= 2, got {n}"));
    }
    if let Some(order) = s.plant.model.order().filter(|&o| o != n) {
        return fail("plant.model", format!("{:?} is of order {order}, but n = {n}", s.plant.model));
    }
    if s.steps == 0 {
        return fail("steps", "must be >= 1");
    }
    positive("ts", s.ts)?;
    let with_n = format!("n = {n}");
    length("plant.x0", &s.plant.x0, n, &with_n)?;
    each("plant.x0", &s.plant.x0, finite)?;
    finite("plant.disturbance", s.plant.disturbance)?;

    finite("reference.offset", s.reference.offset)?;
    for (i, sine) in s.reference.sine.iter().enumerate() {
        finite(&format!("reference.sine[{i}].amplitude"), sine.amplitude)?;
        finite(&format!("reference.sine[{i}].omega_pi"), sine.omega_pi)?;
    }

    let o = &s.observer;
    length("observer.neurons", &o.neurons, n, &with_n)?;
    if let Some(i) = o.neurons.iter().position(|&l| l == 0) {
        return fail(&format!("observer.neurons[{i}]"), "must be >= 1");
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
    each("observer.xhat0", &o.xhat0, finite)?;
    let radius = spectral_radius(&observer_matrix(&o.kappa, &o.g));
    if radius >= 1.0 {
        return fail(
            "observer.kappa",
            format!("the observer matrix A (first column kappa, superdiagonal g) must be Schur, but its spectral radius is {radius:.4} >= 1"),
        );
    }

    let c = &s.critic;
    if c.neurons == 0 {
        return fail("critic.neurons", "must be >= 1");
    }
    positive("critic.gamma_c", c.gamma_c)?;
    in_unit("critic.gamma", c.gamma, false)?;
    non_negative("critic.tau", c.tau)?;
    if c.horizon == 0 {
        return fail("critic.horizon", "must be >= 1");
    }
    finite("critic.w0", c.w0)?;

    let a = &s.action;
    if a.neurons == 0 {
        return fail("action.neurons", "must be >= 1");
    }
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
            return fail("trigger.dynamic", "is the dynamic form of the test on Delta, but trigger.delta_test = false");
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
        return fail("trigger.delta_test", "is false, and neither trigger.track nor trigger.kmax is given: only k = 0 would fire");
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
        let mut s = crate::Scenario::load("paper", &[]).unwrap();
        s.observer.kappa = vec![0.0, -1.0];
        s.observer.g = vec![1.0];
        let (key, reason) = scenario(&s).unwrap_err();
        assert_eq!(key, "observer.kappa");
        assert!(reason.contains("Schur"));
    }

    #[test]
    fn a_fixed_order_model_must_match_n_and_the_chain_takes_any() {
        let mut s = crate::Scenario::load("third_order", &[]).unwrap();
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
            let s = crate::Scenario::load(name, &[]).unwrap();
            assert_eq!(&s.name, name);
        }
    }

    #[test]
    fn the_trigger_options_are_checked_by_key() {
        let load = |sets: &[&str]| {
            let o: Vec<crate::Override> = sets.iter().map(|s| s.parse().unwrap()).collect();
            crate::Scenario::load("paper", &o)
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
        assert_eq!(key_of(&["trigger.dynamic.theta=2", "trigger.delta_test=false", "trigger.kmax=3"]), "trigger.dynamic");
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
        let all = ["trigger.kmax=9", "trigger.min_interval=2", "trigger.dynamic.theta=3", "trigger.track.change=0.1", "trigger.track.level=0.2"];
        let s = load(&all).unwrap();
        assert_eq!(crate::Scenario::from_toml("copy", &s.to_toml(), &[]).unwrap(), s);
        let s = load(&["trigger.delta_test=false", "trigger.kmax=4"]).unwrap();
        assert_eq!(crate::Scenario::from_toml("copy", &s.to_toml(), &[]).unwrap(), s);
    }
}
