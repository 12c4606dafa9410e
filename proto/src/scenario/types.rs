//! The parts of a [`super::Scenario`]: plant, reference, observer, critic, action, trigger, pattern.

use serde::{Deserialize, Serialize};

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

/// The critic NN (51), (56).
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

/// The action NN (45), (65).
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
/// tracking-error watch `track`, `delta_test = false` to drop the test on `Delta` altogether, and
/// `gamma_term = "denominator"`, another reading of (67)'s threshold.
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
    /// Where `Gamma z1^2` sits in the threshold: in the numerator, (67) as printed and the spec's
    /// reading (the default), or in the denominator. See [`GammaTerm`].
    #[serde(default, skip_serializing_if = "GammaTerm::is_numerator")]
    pub gamma_term: GammaTerm,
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
    /// `true` measures `Delta(k)` (and the watch's change) against the last estimate the
    /// controller acknowledged, not the last one sent (`docs/NETWORK.md`). The paper's `false`.
    #[serde(default, skip_serializing_if = "is_no")]
    pub ack: bool,
}

fn is_no(b: &bool) -> bool {
    !*b
}

fn is_yes(b: &bool) -> bool {
    *b
}

/// Where the term `Gamma z1(k)^2` sits in the threshold `T(k)` of the test on `Delta`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GammaTerm {
    /// (67) as printed, and the proof's (80): `T = (Gamma z1^2 + a) / (b w + c)`. A large
    /// tracking error raises the threshold: fewer events.
    #[default]
    Numerator,
    /// `T = a / (b w + c + Gamma z1^2)`: not (67) nor (80), but what the prose of the paper's
    /// contribution 1 describes ("improves transient control performance and reduces unnecessary
    /// triggered events in steady state"): a large tracking error lowers the threshold, more events.
    Denominator,
}

impl GammaTerm {
    fn is_numerator(&self) -> bool {
        *self == GammaTerm::Numerator
    }
}

/// The dynamic form of (67), with `T(k) = (Gamma z1(k)^2 + a) / (b w(k) + c)` (or the reading
/// [`GammaTerm::Denominator`] of it) and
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
