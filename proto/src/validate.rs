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
}
