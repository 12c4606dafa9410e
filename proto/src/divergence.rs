//! What counts as a diverged run, the same for the simulator and the nodes: a signal that is
//! not finite, or whose magnitude exceeds [`BOUND`]. Signals are named by their trace columns.

/// Beyond this magnitude a signal counts as diverged.
pub const BOUND: f64 = 1e6;

/// `(prefix1, v[0]), (prefix2, v[1]), ...`: a vector's components under their trace names, e.g.
/// `x1, x2` or `xhat1, xhat2`.
pub fn components<'a>(prefix: &'a str, v: &'a [f64]) -> impl Iterator<Item = (String, f64)> + 'a {
    v.iter().enumerate().map(move |(i, x)| (format!("{prefix}{}", i + 1), *x))
}

/// The first of `named` that has diverged.
pub fn first(named: impl IntoIterator<Item = (String, f64)>) -> Option<(String, f64)> {
    named.into_iter().find(|(_, v)| !v.is_finite() || v.abs() > BOUND)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_non_finite_or_too_large_signal_is_named() {
        let x = [1.0, -2e6, f64::NAN];
        assert_eq!(first(components("x", &x)), Some(("x2".to_string(), -2e6)));
        assert_eq!(first(components("x", &[BOUND, -BOUND])), None);
        let (name, v) = first([("u".to_string(), 0.0), ("J".to_string(), f64::INFINITY)]).unwrap();
        assert_eq!((name.as_str(), v), ("J", f64::INFINITY));
    }
}
