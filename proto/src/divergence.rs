//! What counts as a diverged run, the same for the simulator and the nodes: a signal that is
//! not finite, or whose magnitude exceeds [`BOUND`]. Signals are named by their trace columns.

/// Beyond this magnitude a signal counts as diverged.
pub const BOUND: f64 = 1e6;

/// A signal's trace name (`u`, or `x2` as `x` and component 2), written out only when a
/// divergence is reported: the check runs every step, the report at most once.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Name<'a> {
    prefix: &'a str,
    component: Option<usize>,
}

impl std::fmt::Display for Name<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.component {
            Some(i) => write!(f, "{}{i}", self.prefix),
            None => f.write_str(self.prefix),
        }
    }
}

/// A scalar signal under its trace name, e.g. `u` or `J`.
pub fn scalar(name: &str, v: f64) -> (Name<'_>, f64) {
    (Name { prefix: name, component: None }, v)
}

/// `(prefix1, v[0]), (prefix2, v[1]), ...`: a vector's components under their trace names, e.g.
/// `x1, x2` or `xhat1, xhat2`.
pub fn components<'a>(prefix: &'a str, v: &'a [f64]) -> impl Iterator<Item = (Name<'a>, f64)> + 'a {
    v.iter().enumerate().map(move |(i, x)| (Name { prefix, component: Some(i + 1) }, *x))
}

/// The first of `named` that has diverged, by its name.
#[inline]
pub fn first<'a>(named: impl IntoIterator<Item = (Name<'a>, f64)>) -> Option<(String, f64)> {
    named.into_iter().find(|(_, v)| !v.is_finite() || v.abs() > BOUND).map(|(n, v)| (n.to_string(), v))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_non_finite_or_too_large_signal_is_named() {
        let x = [1.0, -2e6, f64::NAN];
        assert_eq!(first(components("x", &x)), Some(("x2".to_string(), -2e6)));
        assert_eq!(first(components("x", &[BOUND, -BOUND])), None);
        let (name, v) = first([scalar("u", 0.0), scalar("J", f64::INFINITY)]).unwrap();
        assert_eq!((name.as_str(), v), ("J", f64::INFINITY));
    }
}
