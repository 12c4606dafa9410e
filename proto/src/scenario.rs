//! Scenario files: the plant, the reference, and every parameter of the scheme, as TOML.
//!
//! A scenario is named (one of the files shipped in `scenarios/`, compiled into the binaries) or
//! given by path. Loading applies `--set KEY=VALUE` overrides by dotted TOML path, then validates:
//! dimensions against `n`, neuron counts and rates positive, the observer matrix `A` Schur, every
//! number finite. Each failure is one [`ScenarioError`] that names the key and the reason.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::validate;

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
}

/// The plant (1), one of the built-in pure-feedback models.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantConfig {
    pub model: PlantModel,
    /// `x(0)`, `n` values.
    pub x0: Vec<f64>,
    /// Amplitude `D` of the disturbance `d(k) = D cos(0.01 k) cos(x1(k))` on the last state.
    pub disturbance: f64,
}

/// The built-in plants. Each fixes its own order, except [`PlantModel::Chain`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlantModel {
    /// The paper's example (81), `n = 2`.
    Paper,
    /// A third-order pure-feedback plant of this project's, `n = 3` (see `plant-node`).
    ThirdOrder,
    /// A pure-feedback chain of any order `n >= 2` (see `plant-node`), for cost benchmarks.
    Chain,
}

impl PlantModel {
    /// The system order the model has, or `None` if it takes any `n >= 2`.
    pub fn order(self) -> Option<usize> {
        match self {
            PlantModel::Paper => Some(2),
            PlantModel::ThirdOrder => Some(3),
            PlantModel::Chain => None,
        }
    }
}

/// `yd(k) = offset + sum_i amplitude_i sin(omega_pi_i * pi * k * Ts)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Reference {
    pub offset: f64,
    #[serde(default)]
    pub sine: Vec<Sine>,
}

/// One term of the reference: `amplitude sin(omega_pi pi t)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sine {
    pub amplitude: f64,
    /// Angular frequency in units of pi rad/s.
    pub omega_pi: f64,
}

/// The NN state observer (10), (13).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObserverConfig {
    /// `l_o1 .. l_on`.
    pub neurons: Vec<usize>,
    /// `kappa_1 .. kappa_n`: the first column of `A`.
    pub kappa: Vec<f64>,
    /// `g_1 .. g_{n-1}`: the superdiagonal of `A`.
    pub g: Vec<f64>,
    /// `rho_1 .. rho_n`: learning rates.
    pub rho: Vec<f64>,
    /// `sigma_1 .. sigma_n`: leakage, in `[0, 1)`.
    pub sigma: Vec<f64>,
    /// Every initial weight of `Theta_i(0)`.
    pub theta0: f64,
    /// `xhat(0)`, `n` values.
    pub xhat0: Vec<f64>,
}

/// The critic NN (45), (56).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CriticConfig {
    /// `l_c`.
    pub neurons: usize,
    /// `gamma_c`, learning rate.
    pub gamma_c: f64,
    /// `gamma`, discount factor in `(0, 1)`.
    pub gamma: f64,
    /// `tau`, the utility threshold of (47).
    pub tau: f64,
    /// `N`, the horizon.
    pub horizon: u32,
    /// Every initial weight of `Wc(0)`.
    pub w0: f64,
    /// `false` switches the critic off (`J = 0`, no critic update): the comparison controller
    /// that stands in for the paper's reference [44], not [44] itself.
    #[serde(default = "yes")]
    pub enabled: bool,
}

fn yes() -> bool {
    true
}

/// The action NN (51), (65).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionConfig {
    /// `l_a`.
    pub neurons: usize,
    /// `gamma_a`, learning rate.
    pub gamma_a: f64,
    /// Every initial weight of `Wa(0)`.
    pub w0: f64,
}

/// When the sensor side sends its estimate to the controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TriggerMode {
    /// The event trigger (67).
    #[default]
    Event,
    /// The time-triggered baseline: an event at every step.
    Time,
}

/// The event trigger (6), (67): an event fires when
/// `|xhat(k) - xhat(k_s)|^2 > (Gamma z1(k)^2 + a) / (b w(k) + c)`.
///
/// The laws beyond the paper (`docs/TRIGGERS.md`) are options, all off by default: the heartbeat
/// `kmax`, the minimum inter-event time `min_interval`, the dynamic form of (67) `dynamic`, the
/// tracking-error watch `track`, and `delta_test = false` to drop the test on `Delta` altogether.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TriggerConfig {
    #[serde(default)]
    pub mode: TriggerMode,
    /// `Gamma`.
    pub gamma: f64,
    pub a: f64,
    pub b: f64,
    pub c: f64,
    /// Heartbeat: an event also fires when `k - k_s >= kmax`. Absent in the paper.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kmax: Option<u64>,
    /// Time regularisation: no event fires while `k - k_s < min_interval` (`k = 0` excepted),
    /// whatever the other conditions say. Absent in the paper.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_interval: Option<u64>,
    /// `false` drops the test on `|Delta(k)|^2` ((67), or its dynamic form), leaving the other
    /// conditions. The paper's `true`.
    #[serde(default = "yes", skip_serializing_if = "is_yes")]
    pub delta_test: bool,
    /// The dynamic (Girard-type) form of (67) in place of the static test. Absent in the paper.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dynamic: Option<DynamicTrigger>,
    /// The tracking-error watch: an event also fires when `z1` leaves a band. Absent in the paper.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub track: Option<TrackTrigger>,
}

fn is_yes(b: &bool) -> bool {
    *b
}

/// The dynamic form of (67), with `T(k) = (Gamma z1(k)^2 + a) / (b w(k) + c)` and
/// `D(k) = |Delta(k)|^2`: an event fires when `eta(k) + theta (sigma T(k) - D(k)) < 0`, and
/// `eta(k+1) = lambda eta(k) + sigma T(k) - D(k)`, with `D(k) = 0` when `k` is an event.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DynamicTrigger {
    /// `lambda`, in `[0, 1)`: how fast the internal variable forgets.
    #[serde(default = "DynamicTrigger::default_lambda")]
    pub lambda: f64,
    /// `sigma`, in `(0, 1]`: the share of the threshold `T` that the budget earns per step.
    #[serde(default = "DynamicTrigger::default_sigma")]
    pub sigma: f64,
    /// `theta > 0`: the weight of this step's margin against the budget `eta`.
    #[serde(default = "DynamicTrigger::default_theta")]
    pub theta: f64,
    /// `eta(0) >= 0`.
    #[serde(default)]
    pub eta0: f64,
}

impl DynamicTrigger {
    fn default_lambda() -> f64 {
        0.9
    }
    fn default_sigma() -> f64 {
        1.0
    }
    fn default_theta() -> f64 {
        10.0
    }
}

/// The tracking-error watch: an event fires when `|z1(k)| > level` or `|z1(k) - z1(k_s)| > change`
/// (either may be left out, not both).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackTrigger {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub level: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub change: Option<f64>,
}

/// Who knows which signal when (see the spec's "Information patterns").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pattern {
    /// The paper's idealisation: every signal known everywhere on time.
    Centralized,
    /// What three processes can do: the controller knows only what event messages carry.
    Networked,
}

impl Pattern {
    pub fn as_str(self) -> &'static str {
        match self {
            Pattern::Centralized => "centralized",
            Pattern::Networked => "networked",
        }
    }
}

impl std::fmt::Display for Pattern {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Pattern {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "centralized" => Ok(Pattern::Centralized),
            "networked" => Ok(Pattern::Networked),
            _ => Err(format!("unknown pattern `{s}` (expected centralized or networked)")),
        }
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
    pub fn from_toml(
        origin: &str,
        text: &str,
        overrides: &[Override],
    ) -> Result<Scenario, ScenarioError> {
        let parse_err = |message: String| ScenarioError::Parse {
            origin: origin.to_string(),
            message,
        };
        let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
            parse_err(e.to_string().trim_end().to_string())
        })?;
        for o in overrides {
            o.apply(&mut table)
                .map_err(|reason| ScenarioError::BadOverride {
                    arg: o.to_string(),
                    reason,
                })?;
        }
        let text = toml::to_string(&table).map_err(|e| parse_err(e.to_string()))?;
        let de = toml::Deserializer::parse(&text).map_err(|e| parse_err(e.message().into()))?;
        let scenario: Scenario = serde_path_to_error::deserialize(de).map_err(|e| {
            let key = e.path().to_string();
            ScenarioError::Invalid {
                origin: origin.to_string(),
                key: if key == "." { "(top level)".into() } else { key },
                reason: e.into_inner().message().to_string(),
            }
        })?;
        validate::scenario(&scenario).map_err(|(key, reason)| ScenarioError::Invalid {
            origin: origin.to_string(),
            key,
            reason,
        })?;
        Ok(scenario)
    }

    /// Loads a shipped scenario by name, or a file by path (anything with a `/` or ending in
    /// `.toml`), and applies `overrides`.
    pub fn load(name_or_path: &str, overrides: &[Override]) -> Result<Scenario, ScenarioError> {
        if name_or_path.contains('/') || name_or_path.ends_with(".toml") {
            let text = std::fs::read_to_string(Path::new(name_or_path)).map_err(|e| {
                ScenarioError::Read {
                    path: name_or_path.to_string(),
                    reason: e.to_string(),
                }
            })?;
            return Self::from_toml(name_or_path, &text, overrides);
        }
        let text = builtin(name_or_path).ok_or_else(|| ScenarioError::Unknown {
            name: name_or_path.to_string(),
            available: BUILTIN.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", "),
        })?;
        Self::from_toml(name_or_path, text, overrides)
    }

    /// The scenario as TOML, so that a node process can be handed exactly what the launcher loaded.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a scenario always serialises")
    }
}

/// The scenarios shipped in `scenarios/`.
pub const BUILTIN: &[(&str, &str)] = &[
    ("paper", include_str!("../../scenarios/paper.toml")),
    ("paper_kmax", include_str!("../../scenarios/paper_kmax.toml")),
    ("paper_watch", include_str!("../../scenarios/paper_watch.toml")),
    ("third_order", include_str!("../../scenarios/third_order.toml")),
    ("chain6", include_str!("../../scenarios/chain6.toml")),
    ("chain10", include_str!("../../scenarios/chain10.toml")),
];

/// The TOML text of a shipped scenario.
pub fn builtin(name: &str) -> Option<&'static str> {
    BUILTIN.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

/// One `--set KEY=VALUE`: `KEY` a dotted TOML path (array elements by index), `VALUE` a TOML
/// value, a bare word taken as a string, or `none` to remove an optional key.
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    pub path: Vec<String>,
    pub value: Option<toml::Value>,
    raw: String,
}

impl std::fmt::Display for Override {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.raw)
    }
}

impl std::str::FromStr for Override {
    type Err = String;
    fn from_str(raw: &str) -> Result<Self, String> {
        let (key, value) = raw
            .split_once('=')
            .ok_or_else(|| format!("`{raw}`: expected KEY=VALUE"))?;
        let key = key.trim();
        let path: Vec<String> = key.split('.').map(|p| p.trim().to_string()).collect();
        if path.iter().any(|p| p.is_empty()) {
            return Err(format!("`{raw}`: empty part in key `{key}`"));
        }
        let value = value.trim();
        let value = if value == "none" {
            None
        } else {
            let parsed = format!("v = {value}")
                .parse::<toml::Table>()
                .ok()
                .and_then(|mut t| t.remove("v"));
            Some(parsed.unwrap_or_else(|| toml::Value::String(value.to_string())))
        };
        Ok(Override {
            path,
            value,
            raw: raw.to_string(),
        })
    }
}

impl Override {
    fn apply(&self, root: &mut toml::Table) -> Result<(), String> {
        let mut doc = toml::Value::Table(std::mem::take(root));
        let result = set_path(&mut doc, &self.path, "", &self.value);
        if let toml::Value::Table(t) = doc {
            *root = t;
        }
        result
    }
}

/// Sets (or with `None` removes) the value at `path` below `node`, whose own path is `at`.
fn set_path(
    node: &mut toml::Value,
    path: &[String],
    at: &str,
    value: &Option<toml::Value>,
) -> Result<(), String> {
    let (head, rest) = path.split_first().expect("a key has at least one part");
    let here = if at.is_empty() { head.clone() } else { format!("{at}.{head}") };
    match node {
        toml::Value::Table(t) => {
            if rest.is_empty() {
                match value {
                    Some(v) => t.insert(head.clone(), v.clone()),
                    None => t.remove(head),
                };
                return Ok(());
            }
            let child = t
                .entry(head.clone())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            set_path(child, rest, &here, value)
        }
        toml::Value::Array(items) => {
            let len = items.len();
            let item = head
                .parse::<usize>()
                .ok()
                .and_then(|i| items.get_mut(i))
                .ok_or_else(|| format!("`{at}` is an array of {len}: `{head}` is not an index in it"))?;
            if rest.is_empty() {
                *item = value.clone().ok_or_else(|| format!("`{here}` cannot be removed"))?;
                return Ok(());
            }
            set_path(item, rest, &here, value)
        }
        _ => Err(format!("`{at}` is a value, not a table")),
    }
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
    Invalid {
        origin: String,
        key: String,
        reason: String,
    },
    #[error("--set {arg}: {reason}")]
    BadOverride { arg: String, reason: String },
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
        let s = set(&["trigger.kmax=3", "critic.horizon=4", "trigger.mode=time", "reference.sine.1.amplitude=0.25"]).unwrap();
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

    #[test]
    fn a_scenario_round_trips_through_toml() {
        let s = set(&["trigger.kmax=7"]).unwrap();
        assert_eq!(Scenario::from_toml("copy", &s.to_toml(), &[]).unwrap(), s);
    }
}
