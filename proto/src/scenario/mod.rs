//! Scenario files: the plant, the reference, and every parameter of the scheme, as TOML.
//!
//! A scenario is named (one of the files shipped in `scenarios/`, compiled into the binaries) or
//! given by path. Loading applies `--set KEY=VALUE` overrides by dotted TOML path, then validates:
//! dimensions against `n`, neuron counts and rates positive, the observer matrix `A` Schur, every
//! number finite, every count under its cap (`validate`; the ranges are in `docs/SCENARIOS.md`).
//! A file is read up to [`MAX_FILE`] bytes. Each failure is one [`ScenarioError`] that names the
//! key (or file) and the reason, quoting the input at most 200 characters a line.

use std::path::Path;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::link::LinkConfig;
use crate::medium::MediumConfig;

mod overrides;
mod types;
pub mod validate;

pub use overrides::{MAX_KEY_PARTS, Override};
pub use types::*;

/// Everything a run needs, shared by every node.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name, used in summaries and file names.
    pub name: String,
    /// One line for humans.
    #[serde(default)]
    pub description: String,
    /// System order `n >= 2`.
    pub n: usize,
    /// Number of steps `K`.
    pub steps: u64,
    /// Sampling period `Ts` in seconds (used by the reference).
    pub ts: f64,
    pub plant: PlantConfig,
    pub reference: Reference,
    pub observer: ObserverConfig,
    pub critic: CriticConfig,
    pub action: ActionConfig,
    pub trigger: TriggerConfig,
    /// The link model (`crate::link`): absent, every link is perfect.
    #[serde(default, skip_serializing_if = "LinkConfig::is_default")]
    pub link: LinkConfig,
    /// The medium a fleet's loops share (`crate::medium`): absent, unlimited.
    #[serde(default, skip_serializing_if = "MediumConfig::is_default")]
    pub medium: MediumConfig,
}

/// The nodes hold their scenario shared (the three machines of a loop, and a fleet's loops of one
/// scenario, one copy): from a `&Scenario`, a copy of it.
impl From<&Scenario> for Arc<Scenario> {
    fn from(s: &Scenario) -> Self {
        Arc::new(s.clone())
    }
}

impl Scenario {
    /// `yd(k)`.
    pub fn yd(&self, k: u64) -> f64 {
        let t = k as f64 * self.ts;
        self.reference.offset
            + self
                .reference
                .sine
                .iter()
                .map(|s| s.amplitude * (s.omega_pi * std::f64::consts::PI * t).sin())
                .sum::<f64>()
    }

    /// A capacity for per-step buffers: `K`, but no more than a million up front (the buffer
    /// grows past it; a huge `K` must not be one huge allocation before the first step).
    pub fn step_capacity(&self) -> usize {
        self.steps.min(1 << 20) as usize
    }

    /// `w(0) = |Wa(0)|^2`, the trigger's `w` before the controller has said anything.
    pub fn initial_w(&self) -> f64 {
        (0..self.action.neurons).map(|_| self.action.w0 * self.action.w0).sum()
    }

    /// This scenario with the trigger switched to the time-triggered baseline.
    pub fn time_triggered(&self) -> Scenario {
        let mut s = self.clone();
        s.trigger.mode = TriggerMode::Time;
        s
    }

    /// Parses and validates a scenario from TOML text, after applying `overrides`.
    /// `origin` names the text in errors (a scenario name or a path).
    pub fn from_toml(origin: &str, text: &str, overrides: &[Override]) -> Result<Scenario, ScenarioError> {
        let origin = &clip(origin);
        let parse_err =
            |message: String| ScenarioError::Parse { origin: origin.clone(), message: clip(&message) };
        let mut table: toml::Table =
            text.parse().map_err(|e: toml::de::Error| parse_err(e.to_string().trim_end().to_string()))?;
        for o in overrides {
            o.apply(&mut table).map_err(|reason| ScenarioError::BadOverride {
                arg: clip(&o.to_string()),
                reason: clip(&reason),
            })?;
        }
        let text = toml::to_string(&table).map_err(|e| parse_err(e.to_string()))?;
        let de = toml::Deserializer::parse(&text).map_err(|e| parse_err(e.message().into()))?;
        let scenario: Scenario = serde_path_to_error::deserialize(de).map_err(|e| {
            let key = e.path().to_string();
            ScenarioError::Invalid {
                origin: origin.clone(),
                key: if key == "." { "(top level)".into() } else { clip(&key) },
                reason: clip(e.into_inner().message()),
            }
        })?;
        validate::scenario(&scenario).map_err(|(key, reason)| ScenarioError::Invalid {
            origin: origin.clone(),
            key,
            reason,
        })?;
        Ok(scenario)
    }

    /// Loads a shipped scenario by name, or a file by path (anything with a `/` or ending in
    /// `.toml`), and applies `overrides`.
    pub fn load(name_or_path: &str, overrides: &[Override]) -> Result<Scenario, ScenarioError> {
        if name_or_path.contains('/') || name_or_path.ends_with(".toml") {
            let text = read_capped(Path::new(name_or_path))
                .map_err(|reason| ScenarioError::Read { path: clip(name_or_path), reason })?;
            return Self::from_toml(name_or_path, &text, overrides);
        }
        let text = builtin(name_or_path).ok_or_else(|| ScenarioError::Unknown {
            name: clip(name_or_path),
            available: BUILTIN.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", "),
        })?;
        Self::from_toml(name_or_path, text, overrides)
    }

    /// The scenario as TOML, so that a node process can be handed exactly what the launcher loaded.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a scenario always serialises")
    }

    /// The scenario as TOML with every default written out: [`Scenario::to_toml`] leaves out
    /// `trigger.gamma_term` and `trigger.delta_test` at their defaults; here they are written
    /// (after `trigger.c` and at the end of the trigger's values). The optional keys that are
    /// absent have no value to write: [`Scenario::absent_options`] names them. Loads back to the
    /// same scenario.
    pub fn to_toml_resolved(&self) -> String {
        let mut table = toml::Table::try_from(self).expect("a scenario always serialises");
        let old = match table.get_mut("trigger") {
            Some(toml::Value::Table(t)) => std::mem::take(t),
            _ => unreachable!("a scenario always has a trigger table"),
        };
        let mut trigger = toml::Table::new();
        for (k, v) in old {
            let after_c = k == "c";
            trigger.insert(k, v);
            if after_c {
                let term = toml::Value::try_from(self.trigger.gamma_term).expect("a unit variant");
                trigger.insert("gamma_term".into(), term);
            }
        }
        trigger.insert("delta_test".into(), toml::Value::Boolean(self.trigger.delta_test));
        trigger.insert("ack".into(), toml::Value::Boolean(self.trigger.ack));
        table.insert("trigger".into(), toml::Value::Table(trigger));
        toml::to_string(&table).expect("a scenario always serialises")
    }

    /// The optional keys this scenario leaves out (the options that are off), by dotted path.
    pub fn absent_options(&self) -> Vec<&'static str> {
        let t = &self.trigger;
        let mut absent = Vec::new();
        let mut off = |key, is_off: bool| {
            if is_off {
                absent.push(key)
            }
        };
        off("trigger.kmax", t.kmax.is_none());
        off("trigger.min_interval", t.min_interval.is_none());
        off("trigger.dynamic", t.dynamic.is_none());
        off("trigger.track", t.track.is_none());
        if let Some(w) = &t.track {
            off("trigger.track.level", w.level.is_none());
            off("trigger.track.change", w.change.is_none());
        }
        off("link", self.link.is_default());
        off("medium", self.medium.is_default());
        absent
    }
}

/// The largest scenario file, in bytes (1 MiB; the shipped ones are under 3 KiB). A file is
/// read no further than this, so a device or a huge file fails fast.
pub const MAX_FILE: u64 = 1 << 20;

/// The text of the file at `path`, or why not: missing, unreadable, over [`MAX_FILE`], not UTF-8.
fn read_capped(path: &Path) -> Result<String, String> {
    use std::io::Read;
    let too_big = || format!("larger than the {MAX_FILE}-byte (1 MiB) cap on scenario files");
    use std::os::unix::fs::OpenOptionsExt;
    // A device named as one (`/dev/stdin`, `/dev/fd/63` of `<(...)`) is read as it is; any other
    // path must be a regular file, opened without blocking so that a FIFO is refused, not
    // waited on.
    let named_device = path
        .parent()
        .and_then(Path::to_str)
        .is_some_and(|d| matches!(d, "/dev" | "/dev/fd" | "/proc/self/fd"));
    let flags = if named_device { 0 } else { libc::O_NONBLOCK };
    let file =
        std::fs::OpenOptions::new().read(true).custom_flags(flags).open(path).map_err(|e| e.to_string())?;
    if !named_device && file.metadata().is_ok_and(|m| !m.is_file()) {
        return Err("not a regular file".into());
    }
    if file.metadata().is_ok_and(|m| m.len() > MAX_FILE) {
        return Err(too_big());
    }
    let mut bytes = Vec::new();
    file.take(MAX_FILE + 1).read_to_end(&mut bytes).map_err(|e| e.to_string())?;
    if bytes.len() as u64 > MAX_FILE {
        return Err(too_big());
    }
    String::from_utf8(bytes).map_err(|e| format!("not UTF-8 text ({e})"))
}

/// At most this many lines of an error's text are shown, each at most [`CLIP_LINE`] characters:
/// a parser's message quotes the offending line, and a scenario line can be a megabyte long.
const CLIP_LINES: usize = 12;
const CLIP_LINE: usize = 200;

/// `text` cut to [`CLIP_LINES`] lines of [`CLIP_LINE`] characters, saying how much was left out.
fn clip(text: &str) -> String {
    let mut out = String::new();
    let mut lines = text.lines();
    for (i, line) in lines.by_ref().enumerate() {
        if i == CLIP_LINES {
            out.push_str(&format!("\n... ({} more lines)", 1 + lines.count()));
            break;
        }
        if i > 0 {
            out.push('\n');
        }
        match line.char_indices().nth(CLIP_LINE) {
            Some((cut, _)) => {
                out.push_str(&line[..cut]);
                out.push_str(&format!("... ({} more characters)", line[cut..].chars().count()));
            }
            None => out.push_str(line),
        }
    }
    out
}

/// The scenarios shipped in `scenarios/`.
pub const BUILTIN: &[(&str, &str)] = &[
    ("paper", include_str!("../../../scenarios/paper.toml")),
    ("paper_kmax", include_str!("../../../scenarios/paper_kmax.toml")),
    ("paper_watch", include_str!("../../../scenarios/paper_watch.toml")),
    ("third_order", include_str!("../../../scenarios/third_order.toml")),
    ("chain6", include_str!("../../../scenarios/chain6.toml")),
    ("chain10", include_str!("../../../scenarios/chain10.toml")),
];

/// The TOML text of a shipped scenario.
pub fn builtin(name: &str) -> Option<&'static str> {
    BUILTIN.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

/// Why a scenario was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    #[error("cannot read scenario file `{path}`: {reason}")]
    Read { path: String, reason: String },
    #[error("unknown scenario `{name}` (shipped: {available}; or give a path to a .toml file)")]
    Unknown { name: String, available: String },
    #[error("scenario `{origin}` is not valid TOML: {message}")]
    Parse { origin: String, message: String },
    #[error("scenario `{origin}`: key `{key}`: {reason}")]
    Invalid { origin: String, key: String, reason: String },
    #[error("--set {arg}: {reason}")]
    BadOverride { arg: String, reason: String },
}

/// What the tests of the scenario's sections (`crate::link`, `crate::medium`) share.
#[cfg(test)]
pub(crate) mod testing {
    use super::{Scenario, ScenarioError};
    use crate::Override;

    /// The built-in scenario `name` with `set` applied.
    pub(crate) fn load(name: &str, set: &[&str]) -> Result<Scenario, ScenarioError> {
        let o: Vec<Override> = set.iter().map(|s| s.parse().unwrap()).collect();
        Scenario::load(name, &o)
    }

    /// The key and the reason `set` is refused with, on the built-in scenario `name`.
    pub(crate) fn refused_key(name: &str, set: &[&str]) -> (String, String) {
        match load(name, set) {
            Err(ScenarioError::Invalid { key, reason, .. }) => (key, reason),
            other => panic!("{set:?}: {other:?}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set(items: &[&str]) -> Result<Scenario, ScenarioError> {
        let o: Vec<Override> = items.iter().map(|s| s.parse().unwrap()).collect();
        Scenario::load("paper", &o)
    }

    #[test]
    fn the_paper_scenario_is_the_spec_s_section_6() {
        let s = set(&[]).unwrap();
        assert_eq!((s.n, s.steps, s.ts), (2, 3000, 0.01));
        assert_eq!(s.observer.neurons, [12, 20]);
        assert_eq!((s.critic.neurons, s.action.neurons), (10, 10));
        assert_eq!((s.trigger.gamma, s.trigger.a, s.trigger.b, s.trigger.c), (2.85, 0.0022, 1.0, 1.5));
        assert_eq!(s.trigger.kmax, None);
        assert_eq!(s.critic.horizon, 10);
        let k = 37;
        let t = k as f64 * 0.01;
        let pi = std::f64::consts::PI;
        let want = 0.3 + 0.7 * (t * pi / 2.0).sin() + 0.5 * (t * pi).sin();
        assert!((s.yd(k) - want).abs() < 1e-15);
    }

    #[test]
    fn overrides_reach_nested_keys_arrays_and_optional_keys() {
        let s = set(&[
            "trigger.kmax=3",
            "critic.horizon=4",
            "trigger.mode=time",
            "reference.sine.1.amplitude=0.25",
        ])
        .unwrap();
        assert_eq!(s.trigger.kmax, Some(3));
        assert_eq!(s.critic.horizon, 4);
        assert_eq!(s.trigger.mode, TriggerMode::Time);
        assert_eq!(s.reference.sine[1].amplitude, 0.25);
        let s = set(&["trigger.kmax=3", "trigger.kmax=none"]).unwrap();
        assert_eq!(s.trigger.kmax, None);
        // An integer is accepted where a float is expected.
        assert_eq!(set(&["trigger.gamma=0"]).unwrap().trigger.gamma, 0.0);
    }

    #[test]
    fn unknown_keys_and_bad_values_are_errors() {
        let e = set(&["trigger.gama=1"]).unwrap_err();
        assert!(matches!(&e, ScenarioError::Invalid { key, .. } if key == "trigger.gama"), "{e}");
        let e = set(&["trigger.mode=sometimes"]).unwrap_err();
        assert!(matches!(&e, ScenarioError::Invalid { key, .. } if key == "trigger.mode"), "{e}");
        let e = set(&["steps.x=1"]).unwrap_err();
        assert!(matches!(&e, ScenarioError::BadOverride { .. }), "{e}");
        assert!("novalue".parse::<Override>().is_err());
    }

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("etcnet-proto-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    #[test]
    fn a_scenario_file_is_read_up_to_its_cap_and_no_further() {
        // The paper's scenario padded with a comment to exactly MAX_FILE bytes loads; a byte more not.
        let text = builtin("paper").unwrap();
        let pad = MAX_FILE as usize - text.len() - 2;
        let full = format!("{text}#{}\n", "x".repeat(pad));
        assert_eq!(full.len() as u64, MAX_FILE);
        let path = scratch("at_cap.toml");
        std::fs::write(&path, &full).unwrap();
        assert_eq!(Scenario::load(path.to_str().unwrap(), &[]).unwrap(), set(&[]).unwrap());
        std::fs::write(&path, format!("{full}\n")).unwrap();
        let e = Scenario::load(path.to_str().unwrap(), &[]).unwrap_err();
        assert!(
            matches!(&e, ScenarioError::Read { path: p, reason } if *p == path.to_str().unwrap() && reason.contains("1 MiB")),
            "{e}"
        );
        // A device is never read past the cap, however long it is (read past it, /dev/zero
        // runs out of memory: `tests/it/cli.rs` does so in 1 GiB). Not timed: timings belong in
        // benchmarks.
        let e = Scenario::load("/dev/zero", &[]).unwrap_err();
        assert!(e.to_string().contains("`/dev/zero`") && e.to_string().contains("cap"), "{e}");
        std::fs::remove_file(&path).unwrap();
        let e = Scenario::load(path.to_str().unwrap(), &[]).unwrap_err();
        assert!(matches!(&e, ScenarioError::Read { .. }), "{e}");
    }

    #[test]
    fn errors_quote_a_long_line_only_in_part() {
        let long = 200_000;
        let cases = [
            format!("a = {}", "[".repeat(long)),
            format!("a = {}1{}", "{a=".repeat(long / 3), "}".repeat(long / 3)),
            format!("{} = 1", "k".repeat(long)),
            format!("name = {}", "9".repeat(long)),
        ];
        for (i, text) in cases.iter().enumerate() {
            let e = Scenario::from_toml("long", text, &[]).unwrap_err().to_string();
            assert!(e.len() < 4000, "case {i}: {} bytes of error", e.len());
            assert!(e.contains("more characters"), "case {i}: {e}");
        }
        let e = Scenario::from_toml("long", &cases[2], &[]).unwrap_err();
        assert!(
            matches!(&e, ScenarioError::Invalid { key, .. } if key.starts_with("kkk") && key.len() < 300),
            "{e}"
        );
        // What fits is quoted whole.
        assert_eq!(clip("line one\nline two"), "line one\nline two");
        let many = (0..100).map(|i| i.to_string()).collect::<Vec<_>>().join("\n");
        assert!(clip(&many).ends_with(&format!("({} more lines)", 100 - CLIP_LINES)), "{}", clip(&many));
    }

    #[test]
    fn an_override_key_has_a_depth_cap() {
        let deep = |parts: usize| format!("{}=1", vec!["a"; parts].join("."));
        let e = deep(MAX_KEY_PARTS + 1).parse::<Override>().unwrap_err();
        assert!(e.contains(&format!("at most {MAX_KEY_PARTS}")), "{e}");
        // Far deeper once overflowed the stack.
        assert!(deep(50_000).parse::<Override>().is_err());
        let o: Override = deep(MAX_KEY_PARTS).parse().unwrap();
        let e = Scenario::load("paper", &[o]).unwrap_err();
        assert!(matches!(&e, ScenarioError::Invalid { key, .. } if key == "a"), "{e}");
    }

    #[test]
    fn gamma_term_defaults_to_67_is_left_out_of_the_toml_and_refuses_other_words() {
        let paper = set(&[]).unwrap();
        assert_eq!(paper.trigger.gamma_term, GammaTerm::Numerator);
        assert!(!paper.to_toml().contains("gamma_term"), "the default is not written");
        let s = set(&["trigger.gamma_term=denominator"]).unwrap();
        assert_eq!(s.trigger.gamma_term, GammaTerm::Denominator);
        assert!(s.to_toml().contains("gamma_term = \"denominator\""));
        assert_eq!(Scenario::from_toml("copy", &s.to_toml(), &[]).unwrap(), s);
        let e = set(&["trigger.gamma_term=middle"]).unwrap_err();
        assert!(
            matches!(&e, ScenarioError::Invalid { key, reason, .. } if key == "trigger.gamma_term" && reason.contains("denominator")),
            "{e}"
        );
    }

    /// The trigger's keys in `to_toml` of a scenario with every option on and away from its
    /// default: all the keys a trigger table can have.
    fn every_trigger_key() -> Vec<String> {
        let all = [
            "trigger.gamma_term=denominator",
            "trigger.kmax=9",
            "trigger.min_interval=2",
            "trigger.delta_test=false",
            "trigger.track.level=0.2",
            "trigger.track.change=0.1",
            "trigger.ack=true",
        ];
        let mut s = set(&all).unwrap();
        s.trigger.dynamic = Some(DynamicTrigger { lambda: 0.5, sigma: 1.0, theta: 2.0, eta0: 0.0 });
        let table: toml::Table = s.to_toml().parse().unwrap();
        let mut keys = Vec::new();
        for (k, v) in table["trigger"].as_table().unwrap() {
            keys.push(format!("trigger.{k}"));
            if k == "track" {
                keys.extend(v.as_table().unwrap().keys().map(|k| format!("trigger.track.{k}")));
            }
        }
        keys.sort();
        keys
    }

    #[test]
    fn the_resolved_toml_writes_every_default_names_the_absent_options_and_loads_back() {
        for sets in [
            &[][..],
            &["trigger.track.level=0.03", "trigger.kmax=4"],
            &["trigger.gamma_term=denominator", "trigger.delta_test=false", "trigger.track.change=0.1"],
        ] {
            let s = set(sets).unwrap();
            let text = s.to_toml_resolved();
            assert_eq!(Scenario::from_toml("copy", &text, &[]).unwrap(), s, "{sets:?}");
            let table: toml::Table = text.parse().unwrap();
            let mut keys: Vec<String> = s
                .absent_options()
                .iter()
                .filter(|k| k.starts_with("trigger."))
                .map(|k| k.to_string())
                .collect();
            for (k, v) in table["trigger"].as_table().unwrap() {
                keys.push(format!("trigger.{k}"));
                if k == "track" {
                    keys.extend(v.as_table().unwrap().keys().map(|k| format!("trigger.track.{k}")));
                }
            }
            if s.trigger.track.is_none() {
                // An absent table's keys are absent with it.
                keys.extend(every_trigger_key().into_iter().filter(|k| k.starts_with("trigger.track.")));
            }
            keys.sort();
            assert_eq!(keys, every_trigger_key(), "{sets:?}: written and absent keys are all the keys");
        }
        let paper = set(&[]).unwrap().to_toml_resolved();
        for line in [
            "gamma_term = \"numerator\"",
            "delta_test = true",
            "ack = false",
            "mode = \"event\"",
            "enabled = true",
        ] {
            assert!(paper.lines().any(|l| l == line), "no `{line}` in\n{paper}");
        }
        assert_eq!(
            set(&[]).unwrap().absent_options(),
            ["trigger.kmax", "trigger.min_interval", "trigger.dynamic", "trigger.track", "link", "medium"]
        );
        // Every shipped scenario, too.
        for (name, _) in BUILTIN {
            let s = Scenario::load(name, &[]).unwrap();
            assert_eq!(Scenario::from_toml(name, &s.to_toml_resolved(), &[]).unwrap(), s, "{name}");
        }
    }

    #[test]
    fn a_scenario_round_trips_through_toml() {
        let s = set(&["trigger.kmax=7"]).unwrap();
        assert_eq!(Scenario::from_toml("copy", &s.to_toml(), &[]).unwrap(), s);
    }
}
