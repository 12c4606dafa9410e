//! `--vary KEY=SPEC`: one scenario key spread over a fleet's loops, so that they are not copies of
//! each other. Loop `i` of `M` (from 0) gets, by the rule `SPEC`:
//!
//! - `uniform(A,B)`: `A + (B - A) u_i`, `u_i` in `[0, 1)` the `i`-th draw of a ChaCha8 stream
//!   keyed by `--seed` (8 little-endian bytes, 24 zero bytes) and numbered by the rule's place
//!   among the `--vary` options (0 for the first), `u = (x >> 11) 2^-53` of each raw `u64`: the
//!   same values on every machine for a seed, each key drawn independently of the others;
//! - `linspace(A,B)`: `A + (B - A) i / (M - 1)` (`A` for a fleet of one);
//! - `list(V1,V2,...)`: `V_(i mod len)`, each value as `--set` takes it (a number, an array, a word).
//!
//! The values become `--set KEY=VALUE` overrides of the loop's scenario, after every `--set`: a
//! key that does not exist or a value out of range is refused when the scenarios are loaded,
//! naming it. The medium's keys (`medium.*`) are one for the whole fleet and cannot vary.

use rand_chacha::ChaCha8Rng;
use rand_core::{Rng, SeedableRng};

use crate::sweep::split_top_level;

/// One `--vary`.
#[derive(Debug, Clone, PartialEq)]
pub struct Vary {
    pub key: String,
    rule: Rule,
    raw: String,
}

#[derive(Debug, Clone, PartialEq)]
enum Rule {
    Uniform(f64, f64),
    Linspace(f64, f64),
    List(Vec<String>),
}

impl std::fmt::Display for Vary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.raw)
    }
}

impl std::str::FromStr for Vary {
    type Err = String;
    fn from_str(raw: &str) -> Result<Self, String> {
        let bad = |why: &str| format!("--vary `{raw}`: {why}");
        let (key, spec) = raw.split_once('=').ok_or_else(|| bad("expected KEY=SPEC"))?;
        let (key, spec) = (key.trim(), spec.trim());
        if key.is_empty() || key.split('.').any(|p| p.trim().is_empty()) {
            return Err(bad("the key is empty or has an empty part"));
        }
        if key == "medium" || key.starts_with("medium.") {
            return Err(bad(&format!("key `{key}`: the medium is one for the whole fleet and cannot vary")));
        }
        let expected = "expected uniform(A,B), linspace(A,B) or list(V1,V2,...)";
        let (name, args) = spec
            .strip_suffix(')')
            .and_then(|s| s.split_once('('))
            .ok_or_else(|| bad(&format!("rule `{spec}`: {expected}")))?;
        let args: Vec<String> = split_top_level(args).iter().map(|a| a.trim().to_string()).collect();
        let range = |args: &[String]| -> Result<(f64, f64), String> {
            let [a, b] = args else {
                return Err(bad(&format!("{name}(A,B) takes two numbers, got {}", args.len())));
            };
            let num = |v: &String| {
                v.parse::<f64>()
                    .ok()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| bad(&format!("`{v}` is not a finite number")))
            };
            let (a, b) = (num(a)?, num(b)?);
            if a > b {
                return Err(bad(&format!("{name}({a},{b}): A must not exceed B")));
            }
            Ok((a, b))
        };
        let rule = match name.trim() {
            "uniform" => range(&args).map(|(a, b)| Rule::Uniform(a, b))?,
            "linspace" => range(&args).map(|(a, b)| Rule::Linspace(a, b))?,
            "list" if args.iter().all(|a| !a.is_empty()) => Rule::List(args),
            "list" => return Err(bad("list(V1,V2,...) has an empty value")),
            other => return Err(bad(&format!("unknown rule `{other}`: {expected}"))),
        };
        Ok(Vary { key: key.to_string(), rule, raw: raw.to_string() })
    }
}

impl Vary {
    /// The values of loops `0..m` as `--set` text, the rule being the `place`-th `--vary` under
    /// `seed`.
    pub fn values(&self, m: usize, seed: u64, place: u64) -> Vec<String> {
        match &self.rule {
            Rule::Uniform(a, b) => {
                let mut key = [0u8; 32];
                key[..8].copy_from_slice(&seed.to_le_bytes());
                let mut rng = ChaCha8Rng::from_seed(key);
                rng.set_stream(place);
                (0..m)
                    .map(|_| number(a + (b - a) * ((rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64)))
                    .collect()
            }
            Rule::Linspace(a, b) => (0..m)
                .map(|i| number(if m > 1 { a + (b - a) * i as f64 / (m - 1) as f64 } else { *a }))
                .collect(),
            Rule::List(items) => (0..m).map(|i| items[i % items.len()].clone()).collect(),
        }
    }
}

/// `x` as TOML reads it back exactly (Rust's shortest round-trip form, always with a point or
/// an exponent, so that it stays a float).
fn number(x: f64) -> String {
    format!("{x:?}")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vary(raw: &str) -> Vary {
        raw.parse().unwrap()
    }

    #[test]
    fn uniform_is_a_function_of_the_seed_and_the_place_within_its_range() {
        let v = vary("plant.x0.0=uniform(-0.3,0.3)");
        let a = v.values(50, 7, 0);
        assert_eq!(a, v.values(50, 7, 0));
        assert_ne!(a, v.values(50, 8, 0));
        assert_ne!(a, v.values(50, 7, 1));
        let xs: Vec<f64> = a.iter().map(|s| s.parse().unwrap()).collect();
        assert!(xs.iter().all(|x| (-0.3..0.3).contains(x)), "{xs:?}");
        assert!(xs.iter().any(|&x| x < -0.1) && xs.iter().any(|&x| x > 0.1), "{xs:?}");
        // A longer fleet starts with the same loops.
        assert_eq!(v.values(60, 7, 0)[..50], a[..]);
    }

    #[test]
    fn linspace_and_list_follow_their_rules() {
        assert_eq!(vary("steps=linspace(1,3)").values(3, 0, 0), ["1.0", "2.0", "3.0"]);
        assert_eq!(vary("steps=linspace(1,3)").values(1, 0, 0), ["1.0"]);
        let l = vary("reference.sine.0.omega_pi=list(0.4, 0.5,[1, 2])");
        assert_eq!(l.values(5, 0, 0), ["0.4", "0.5", "[1, 2]", "0.4", "0.5"]);
    }

    #[test]
    fn a_rule_that_does_not_parse_is_refused_naming_it() {
        for (raw, says) in [
            ("plant.x0.0", "KEY=SPEC"),
            ("=uniform(0,1)", "empty"),
            ("plant.x0.0=uniform(0)", "two numbers"),
            ("plant.x0.0=uniform(1,0)", "must not exceed"),
            ("plant.x0.0=uniform(a,1)", "`a`"),
            ("plant.x0.0=uniform(0,inf)", "finite"),
            ("plant.x0.0=gauss(0,1)", "unknown rule `gauss`"),
            ("plant.x0.0=0.3", "expected uniform"),
            ("plant.x0.0=list(1,,2)", "empty value"),
            ("medium.capacity=list(1,2)", "cannot vary"),
        ] {
            let e = raw.parse::<Vary>().unwrap_err();
            assert!(e.contains(raw) && e.contains(says), "{raw}: {e}");
        }
    }
}
