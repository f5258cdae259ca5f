//! The environment config: which case, which operating points, the composite-load overrides,
//! the observation and action scopes and the reward. Two are built in: `rlgc` (the reference
//! environment as it ran) and `paper` (the load model the paper states); both are the TOML
//! files in `configs/env/`, embedded.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Deserializer, Serialize};

use crate::composite_load::CompositeOptions;

/// Names of the built-in configs.
pub const BUILTIN_CONFIGS: [&str; 2] = ["rlgc", "paper"];

/// Largest case text (RAW or DYR) a config carries inline, bytes: the shipped 300-bus RAW is
/// 166 kB and its largest DYR 237 kB, so this leaves room for grids ten times that size while
/// bounding what a job spec makes a coordinator hold.
pub const MAX_CASE_TEXT_BYTES: usize = 2 << 20;

/// Longest episode, s: FIDVR is judged seconds after clearing (the shipped configs run 10 s),
/// and an episode's trajectory is recorded at every integration step.
pub const MAX_EPISODE_S: f64 = 600.0;

/// Highest voltage level a config may give (envelope, final, failure, stop), pu.
pub const MAX_LEVEL_PU: f64 = 1.5;

/// Largest reward weight or penalty (`voltage_weight`, `shed_weight`, `invalid_action_penalty`,
/// `pre_fault_penalty`, `mpc.terminal_weight`): the shipped ones are 3 to 1000, and a weight
/// this size keeps an episode's reward (some 300 buses x 100 steps x 1.5 pu) far inside f64.
pub const MAX_REWARD_WEIGHT: f64 = 1e6;

/// Largest magnitude of `reward.failure_reward` (the shipped one is -10000).
pub const MAX_FAILURE_REWARD: f64 = 1e9;

/// Smallest `network_tolerance_pu`: below it the network iteration cannot converge in f64.
pub const MIN_NETWORK_TOLERANCE_PU: f64 = 1e-12;

/// Most integration steps per second (`steps_per_second`; dt at least 10 µs). The integrator
/// tells event times and step boundaries apart within [`crate::dynamics::EVENT_TIME_TOLERANCE_S`]
/// (1 ns), and a step this short still leaves that tolerance 10^4 times below it; the longest
/// episode ([`MAX_EPISODE_S`]) is then 6e7 steps, inside the 2e8 that `fidvr simulate` allows a
/// plain run. The shipped configs take 240, and the step-size study's finest check 1920; the
/// models' shortest time constants (0.02 s) gain nothing from steps this small, so more is a
/// typo (a u32 up to 4e9 would make one episode hours of integration).
pub const MAX_STEPS_PER_SECOND: u32 = 100_000;

const RLGC_TOML: &str = include_str!("../../../configs/env/rlgc.toml");
const PAPER_TOML: &str = include_str!("../../../configs/env/paper.toml");

/// A FIDVR environment config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvConfig {
    /// Name (reported with every result).
    pub name: String,
    /// RAW case file; `None`: the embedded IEEE 300-bus case
    /// (`data/ieee300/IEEE300Bus_modified_noHVDC_v2.raw`). With `raw_text` it is only the
    /// text's name in messages and is never opened.
    #[serde(default)]
    pub raw: Option<PathBuf>,
    /// The RAW case itself (at most [`MAX_CASE_TEXT_BYTES`]): how a job spec carries a case
    /// file, so that no coordinator or worker opens a path a client names.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub raw_text: Option<String>,
    /// DYR file with the CMLDBLU2 records; `None`: the embedded
    /// `data/ieee300/IEEE300_dyn_cmld_zone1.dyr`. With `dyr_text`, only its name.
    #[serde(default)]
    pub dyr: Option<PathBuf>,
    /// The DYR text itself (at most [`MAX_CASE_TEXT_BYTES`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dyr_text: Option<String>,
    /// Operating points prepared (`pf1` to `pf4`, see [`crate::scenario::OperatingPoint`]).
    pub operating_points: Vec<String>,
    /// Integration steps per second (240: dt = 1/240 s), at most [`MAX_STEPS_PER_SECOND`].
    pub steps_per_second: u32,
    /// Control step: the time between two actions, s.
    pub control_step_s: f64,
    /// Episode length, s (at most [`MAX_EPISODE_S`]). A reset refuses a scenario whose
    /// clearing time plus `reward.failure_delay_s` is not within it: such an episode could
    /// never fail.
    pub episode_s: f64,
    /// Convergence of the network iteration with the motors, pu voltage (PSS/E's usual
    /// network tolerance is 1e-4).
    pub network_tolerance_pu: f64,
    /// Fault impedance `[r, x]`, pu on the system base (essentially a bolted fault): exactly
    /// two finite values.
    #[serde(deserialize_with = "exact_pair")]
    pub fault_impedance_pu: [f64; 2],
    /// Controller limits (exciter VRMAX/VRMIN and the like, governor valve and power limits)
    /// that an operating point's initial condition violates: `relax` (default) moves each to
    /// its initial value, so every operating point starts at equilibrium; `keep` leaves the
    /// data as given (the limiter then drives the unit away from the power flow from t = 0).
    #[serde(default)]
    pub initial_limits: InitialLimits,
    /// Composite-load overrides.
    #[serde(default)]
    pub composite: CompositeOptions,
    /// Observed buses.
    pub observation: ObservationScope,
    /// Action buses.
    pub action: ActionScope,
    /// Reward.
    pub reward: RewardConfig,
    /// The `threshold` baseline policy.
    #[serde(default)]
    pub threshold: ThresholdConfig,
    /// The `mpc` baseline (receding-horizon control with the simulator as its model).
    #[serde(default)]
    pub mpc: MpcConfig,
}

/// The MPC baseline: at every decision it saves the running episode, tries candidate plans on
/// the simulator itself (perfect model) over the horizon, scores each by the environment's
/// reward plus a terminal term, commits the best, and applies it until the next decision.
///
/// A plan is either a per-bus target (the share of each action bus's initial load shed by
/// the end of the plan, reached at the full shedding rate) or a threshold rule (`level`,
/// `cap`) run closed-loop over the horizon. The targets are searched by the cross-entropy
/// method, warm-started from where the last committed plan ended; the rule plans and "shed
/// nothing more" are always candidates, so the committed plan is never worse, on the model,
/// than any of them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MpcConfig {
    /// Look-ahead of a plan, s (a rollout also ends where the episode ends).
    pub horizon_s: f64,
    /// Time between two decisions, s (a multiple of the control step).
    pub decision_interval_s: f64,
    /// Target plans sampled per cross-entropy iteration.
    pub candidates: usize,
    /// Cross-entropy iterations per decision.
    pub iterations: usize,
    /// Share of each iteration's samples that form the next distribution.
    pub elite_fraction: f64,
    /// Initial standard deviation of the targets (shares of the initial load).
    pub initial_std: f64,
    /// Threshold-rule plans tried at every decision: `[level_pu, cap]` pairs.
    #[serde(deserialize_with = "exact_pairs")]
    pub rules: Vec<[f64; 2]>,
    /// Terminal term: reward per pu of observed voltage below the failure level at the end of
    /// a rollout that the horizon cut short (times -1).
    pub terminal_weight: f64,
    /// Seed of the candidate sampling.
    pub seed: u64,
}

impl Default for MpcConfig {
    fn default() -> Self {
        MpcConfig {
            horizon_s: 10.0,
            decision_interval_s: 0.5,
            candidates: 16,
            iterations: 3,
            elite_fraction: 0.25,
            initial_std: 0.3,
            rules: vec![
                [0.90, 0.8],
                [0.92, 0.8],
                [0.94, 0.8],
                [0.92, 1.0],
                [0.95, 1.0],
            ],
            terminal_weight: 1000.0,
            seed: 1,
        }
    }
}

/// What the environment does with controller limits that the initial condition violates.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InitialLimits {
    /// Move each violated limit to its initial value (and warn once, naming them).
    #[default]
    Relax,
    /// Keep the limits as the DYR gives them (and warn once, naming them).
    Keep,
}

/// The `threshold` baseline: after the fault clears, shed at the full rate at every action
/// bus whose own voltage is below `level_pu`, until `max_total_shed_fraction` of its initial
/// load is gone.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThresholdConfig {
    /// Voltage below which a bus sheds, pu.
    pub level_pu: f64,
    /// Most that a bus sheds in all, fraction of its initial load.
    pub max_total_shed_fraction: f64,
}

impl Default for ThresholdConfig {
    fn default() -> Self {
        ThresholdConfig {
            level_pu: 0.92,
            max_total_shed_fraction: 0.8,
        }
    }
}

/// Which buses are observed: every bus of the listed zones at or above a base voltage, in
/// case order (the new composite-load buses are 12.47 kV and never qualify).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObservationScope {
    /// Zones.
    pub zones: Vec<u32>,
    /// Lowest base voltage, kV.
    pub min_base_kv: f64,
}

/// Which composite loads can be shed: those of the listed zones drawing at least
/// `min_load_mw` in the base case, in DYR record order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionScope {
    /// Zones.
    pub zones: Vec<u32>,
    /// Smallest load (base case), MW.
    pub min_load_mw: f64,
    /// Shed fraction of the initial load for an action of -1 in one control step (+1 sheds
    /// nothing, linear between).
    pub max_shed_fraction: f64,
}

/// The reward of the reference environment (notes section 2.4), in its terms.
///
/// Per control step ending at `t`, with `Tc` the fault clearing time:
/// `r = voltage_weight * sum_i dV_i - shed_weight * sum_j P0_j * shed_j - invalid_action_penalty * n_invalid`,
/// where `dV_i = min(V_i - level(t - Tc), 0)` over the observed buses, `level` the envelope
/// (`[[0.33, 0.70], [0.5, 0.80], [1.5, 0.90]]`: 0.70 pu until 0.33 s after clearing, ...;
/// `final_level_pu` after the last entry; no deficit before clearing), `P0_j` the initial
/// load of action bus `j` in system pu and `shed_j` the fraction of it shed this step. An
/// action that asks to shed at a bus with nothing left is invalid. Before the fault every
/// action is set to no shedding, and if any asked to shed, `pre_fault_penalty` replaces the
/// shedding term (the invalid-action term stays, as in the reference). `failure_delay_s` after clearing, any observed voltage
/// below `failure_level_pu` ends the episode with `failure_reward` (a failed episode);
/// `stop_delay_s` after clearing, any below `stop_level_pu` ends it without that penalty.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardConfig {
    /// c1.
    pub voltage_weight: f64,
    /// c2, per system pu of shed load.
    pub shed_weight: f64,
    /// c3, per invalid action.
    pub invalid_action_penalty: f64,
    /// Penalty for asking to shed before the fault.
    pub pre_fault_penalty: f64,
    /// `[seconds after clearing, level pu]`, increasing.
    #[serde(deserialize_with = "exact_pairs")]
    pub envelope: Vec<[f64; 2]>,
    /// Level after the envelope's last entry, pu.
    pub final_level_pu: f64,
    /// Failure: level, pu.
    pub failure_level_pu: f64,
    /// Failure: delay after clearing, s.
    pub failure_delay_s: f64,
    /// Reward of a failed step (replaces the step's reward).
    pub failure_reward: f64,
    /// Early stop: level, pu.
    pub stop_level_pu: f64,
    /// Early stop: delay after clearing, s (at least `failure_delay_s`: an earlier stop would
    /// end failing episodes before the failure rule judges them).
    pub stop_delay_s: f64,
}

impl RewardConfig {
    /// The envelope level `dt` seconds after clearing (`None` before clearing, and at the
    /// clearing time itself, whose observation is still the faulted grid: see
    /// [`super::observed_after_clearing`]).
    pub fn level(&self, dt: f64) -> Option<f64> {
        if !super::observed_after_clearing(dt) {
            return None;
        }
        Some(
            self.envelope
                .iter()
                .find(|e| dt < e[0])
                .map_or(self.final_level_pu, |e| e[1]),
        )
    }
}

/// `[a, b]` from exactly two numbers: serde's own `[f64; 2]` takes the first two of a longer
/// TOML array and drops the rest.
fn exact_pair<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 2], D::Error> {
    let v = Vec::<f64>::deserialize(d)?;
    <[f64; 2]>::try_from(v.as_slice())
        .map_err(|_| serde::de::Error::invalid_length(v.len(), &"exactly 2 numbers"))
}

/// A list of [`exact_pair`]s.
fn exact_pairs<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<[f64; 2]>, D::Error> {
    #[derive(Deserialize)]
    struct Pair(#[serde(deserialize_with = "exact_pair")] [f64; 2]);
    Ok(Vec::<Pair>::deserialize(d)?
        .into_iter()
        .map(|p| p.0)
        .collect())
}

/// A config that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// Not valid TOML for this schema.
    #[error("{source_name}: {message}")]
    Parse {
        /// Where the text came from.
        source_name: String,
        /// The parser's message (with line and column).
        message: String,
    },
    /// A field with an unusable value.
    #[error("environment config '{config}': field `{field}`: {message}")]
    Field {
        /// Config name.
        config: String,
        /// Field path.
        field: &'static str,
        /// What was expected.
        message: String,
    },
    /// No built-in config of this name.
    #[error("no built-in environment config '{0}' (built in: rlgc, paper; or give a .toml file)")]
    Unknown(String),
}

impl EnvConfig {
    /// A built-in config by name.
    ///
    /// # Errors
    /// An unknown name.
    pub fn builtin(name: &str) -> Result<EnvConfig, ConfigError> {
        let text = match name {
            "rlgc" => RLGC_TOML,
            "paper" => PAPER_TOML,
            _ => return Err(ConfigError::Unknown(name.into())),
        };
        EnvConfig::from_toml(text, &format!("configs/env/{name}.toml"))
    }

    /// Parses and validates a TOML config.
    ///
    /// # Errors
    /// Bad TOML, unknown fields, or values out of range (named by field).
    pub fn from_toml(text: &str, source_name: &str) -> Result<EnvConfig, ConfigError> {
        let c: EnvConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            source_name: source_name.into(),
            message: e.to_string(),
        })?;
        c.validate()?;
        Ok(c)
    }

    /// The settings that shape an episode, as a table: every field but the name, where the
    /// case comes from (`raw`, `dyr` and their texts: the case digest stands for the grid)
    /// and the baselines' own settings (`threshold`, `mpc`). Trained policies and checkpoints
    /// record it, so that one trained under other settings is refused, by field, where it
    /// would otherwise run unnoticed on another environment of the same name.
    pub fn episode_settings(&self) -> toml::Table {
        let mut shaping = self.clone();
        (shaping.raw, shaping.dyr) = (None, None);
        (shaping.raw_text, shaping.dyr_text) = (None, None);
        (shaping.threshold, shaping.mpc) = (ThresholdConfig::default(), MpcConfig::default());
        let mut table =
            toml::Table::try_from(&shaping).expect("an environment config is a TOML table");
        for field in ["name", "threshold", "mpc"] {
            table.remove(field);
        }
        // An override left unset is written as "record" (the DYR record's value), not left
        // out: a key missing on one side is skipped as another fidvr version's, and adding
        // or removing an override must count as a difference.
        let CompositeOptions {
            motor_fraction,
            vstall_pu,
            tstall_s,
            load_factor,
        } = self.composite;
        let composite: toml::Table = [
            ("motor_fraction", motor_fraction),
            ("vstall_pu", vstall_pu),
            ("tstall_s", tstall_s),
            ("load_factor", load_factor),
        ]
        .into_iter()
        .map(|(key, v)| {
            let v = v.map_or_else(|| toml::Value::String("record".into()), toml::Value::Float);
            (key.to_string(), v)
        })
        .collect();
        table.insert("composite".into(), composite.into());
        table
    }

    /// The case files the config names without carrying their text, as (field, path): what
    /// building it would open. `raw` before `dyr`.
    pub fn unread_case_files(&self) -> Vec<(&'static str, &Path)> {
        let mut out = Vec::new();
        if let (Some(p), None) = (&self.raw, &self.raw_text) {
            out.push(("raw", p.as_path()));
        }
        if let (Some(p), None) = (&self.dyr, &self.dyr_text) {
            out.push(("dyr", p.as_path()));
        }
        out
    }

    /// Makes the config self-contained: the text of every case file it names without its text
    /// is read with `read(field, path)` and carried inline (the path stays, as its name).
    ///
    /// # Errors
    /// The first error of `read`.
    pub fn inline_case_files<E>(
        &mut self,
        mut read: impl FnMut(&'static str, &Path) -> Result<String, E>,
    ) -> Result<(), E> {
        if let (Some(p), None) = (&self.raw, &self.raw_text) {
            self.raw_text = Some(read("raw", p)?);
        }
        if let (Some(p), None) = (&self.dyr, &self.dyr_text) {
            self.dyr_text = Some(read("dyr", p)?);
        }
        Ok(())
    }

    /// Integration step, s.
    pub fn dt(&self) -> f64 {
        1.0 / f64::from(self.steps_per_second)
    }

    /// Number of control steps in an episode.
    pub fn steps_per_episode(&self) -> usize {
        (self.episode_s / self.control_step_s).round() as usize
    }

    /// Checks every value.
    ///
    /// # Errors
    /// The first field out of range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |field: &'static str, message: String| {
            Err(ConfigError::Field {
                config: self.name.clone(),
                field,
                message,
            })
        };
        for (field, text) in [("raw_text", &self.raw_text), ("dyr_text", &self.dyr_text)] {
            if let Some(t) = text {
                if t.len() > MAX_CASE_TEXT_BYTES {
                    return bad(
                        field,
                        format!("{} bytes, at most {MAX_CASE_TEXT_BYTES}", t.len()),
                    );
                }
            }
        }
        if self.operating_points.is_empty() {
            return bad("operating_points", "at least one operating point".into());
        }
        for op in &self.operating_points {
            if crate::scenario::OperatingPoint::by_name(op).is_none() {
                return bad(
                    "operating_points",
                    format!("unknown operating point '{op}' (pf1 to pf4)"),
                );
            }
        }
        if !(1..=MAX_STEPS_PER_SECOND).contains(&self.steps_per_second) {
            return bad(
                "steps_per_second",
                format!(
                    "a whole number from 1 to {MAX_STEPS_PER_SECOND} (dt at least 10 µs), got {}",
                    self.steps_per_second
                ),
            );
        }
        let per_control = self.control_step_s * f64::from(self.steps_per_second);
        if !(self.control_step_s > 0.0 && self.control_step_s.is_finite())
            || (per_control - per_control.round()).abs() > 1e-9
        {
            return bad(
                "control_step_s",
                format!(
                    "a positive multiple of the step 1/{} s, got {}",
                    self.steps_per_second, self.control_step_s
                ),
            );
        }
        let n = self.episode_s / self.control_step_s;
        if !(self.episode_s > 0.0 && self.episode_s <= MAX_EPISODE_S)
            || (n - n.round()).abs() > 1e-9
        {
            return bad(
                "episode_s",
                format!(
                    "a positive multiple of control_step_s = {}, at most {MAX_EPISODE_S} s, got {}",
                    self.control_step_s, self.episode_s
                ),
            );
        }
        if !(self.network_tolerance_pu >= MIN_NETWORK_TOLERANCE_PU
            && self.network_tolerance_pu < 0.1)
        {
            return bad(
                "network_tolerance_pu",
                format!(
                    "in [{MIN_NETWORK_TOLERANCE_PU:e}, 0.1), got {}",
                    self.network_tolerance_pu
                ),
            );
        }
        let [r, x] = self.fault_impedance_pu;
        if !(r >= 0.0 && x >= 0.0 && r.is_finite() && x.is_finite() && r + x > 0.0) {
            return bad(
                "fault_impedance_pu",
                format!("[r, x], finite, >= 0, not both zero, got [{r}, {x}]"),
            );
        }
        let c = &self.composite;
        if let Some(f) = c.motor_fraction {
            if !(0.0..=1.0).contains(&f) {
                return bad("composite.motor_fraction", format!("in [0, 1], got {f}"));
            }
        }
        if let Some(v) = c.vstall_pu {
            if !(v > 0.0 && v < 1.0) {
                return bad("composite.vstall_pu", format!("in (0, 1) pu, got {v}"));
            }
        }
        if let Some(t) = c.tstall_s {
            if !(t >= 0.0 && t.is_finite()) {
                return bad("composite.tstall_s", format!("finite, >= 0 s, got {t}"));
            }
        }
        if let Some(lf) = c.load_factor {
            if !(lf > 0.0 && lf <= 1.5) {
                return bad("composite.load_factor", format!("in (0, 1.5], got {lf}"));
            }
        }
        if self.observation.zones.is_empty() {
            return bad("observation.zones", "at least one zone".into());
        }
        let kv = self.observation.min_base_kv;
        if !(kv >= 0.0 && kv.is_finite()) {
            return bad(
                "observation.min_base_kv",
                format!("finite, >= 0 kV, got {kv}"),
            );
        }
        if self.action.zones.is_empty() {
            return bad("action.zones", "at least one zone".into());
        }
        let a = &self.action;
        if !(a.max_shed_fraction > 0.0 && a.max_shed_fraction <= 1.0) {
            return bad(
                "action.max_shed_fraction",
                format!("in (0, 1], got {}", a.max_shed_fraction),
            );
        }
        if !(a.min_load_mw >= 0.0 && a.min_load_mw.is_finite()) {
            return bad(
                "action.min_load_mw",
                format!("finite, >= 0 MW, got {}", a.min_load_mw),
            );
        }
        let rw = &self.reward;
        let level = |v: f64| v > 0.0 && v <= MAX_LEVEL_PU;
        if rw.envelope.windows(2).any(|w| !(w[0][0] < w[1][0]))
            || rw
                .envelope
                .iter()
                .any(|e| !(e[0] > 0.0 && e[0].is_finite() && level(e[1])))
        {
            return bad(
                "reward.envelope",
                format!(
                    "[[seconds after clearing, level pu], ...] with finite positive increasing \
                     times and levels in (0, {MAX_LEVEL_PU}], got {:?}",
                    rw.envelope
                ),
            );
        }
        for (field, v) in [
            ("reward.final_level_pu", rw.final_level_pu),
            ("reward.failure_level_pu", rw.failure_level_pu),
            ("reward.stop_level_pu", rw.stop_level_pu),
        ] {
            if !level(v) {
                return bad(field, format!("in (0, {MAX_LEVEL_PU}] pu, got {v}"));
            }
        }
        for (field, v) in [
            ("reward.voltage_weight", rw.voltage_weight),
            ("reward.shed_weight", rw.shed_weight),
            ("reward.invalid_action_penalty", rw.invalid_action_penalty),
            ("reward.pre_fault_penalty", rw.pre_fault_penalty),
        ] {
            if !(0.0..=MAX_REWARD_WEIGHT).contains(&v) {
                return bad(field, format!("in [0, {MAX_REWARD_WEIGHT:e}], got {v}"));
            }
        }
        for (field, v) in [
            ("reward.failure_delay_s", rw.failure_delay_s),
            ("reward.stop_delay_s", rw.stop_delay_s),
        ] {
            if !(0.0..self.episode_s).contains(&v) {
                return bad(
                    field,
                    format!(
                        "in [0, episode_s = {} s) (the rule must be able to fire), got {v}",
                        self.episode_s
                    ),
                );
            }
        }
        // The stop rule is checked only when the failure rule does not fire, so a stop that
        // can fire earlier ends every episode still below `stop_level_pu` by then without the
        // failure penalty: a slow recovery, the very failure judged, would never be seen (and
        // with a stop level below the failure level a deeper collapse would cost less than a
        // failure). The reference stops at max(failure delay, 3 s) and the paper ends the run
        // at 5 s against its failure at 4 s: never before the failure rule can judge.
        if rw.stop_delay_s < rw.failure_delay_s {
            return bad(
                "reward.stop_delay_s",
                format!(
                    "at least reward.failure_delay_s = {} s (an earlier stop would end failing \
                     episodes before the failure rule judges them), got {}",
                    rw.failure_delay_s, rw.stop_delay_s
                ),
            );
        }
        if !(rw.failure_reward.abs() <= MAX_FAILURE_REWARD) {
            return bad(
                "reward.failure_reward",
                format!(
                    "in [-{MAX_FAILURE_REWARD:e}, {MAX_FAILURE_REWARD:e}], got {}",
                    rw.failure_reward
                ),
            );
        }
        let m = &self.mpc;
        if !(m.horizon_s >= self.control_step_s && m.horizon_s.is_finite()) {
            return bad(
                "mpc.horizon_s",
                format!(
                    "at least one control step ({} s), got {}",
                    self.control_step_s, m.horizon_s
                ),
            );
        }
        let k = m.decision_interval_s / self.control_step_s;
        if !(k >= 1.0 - 1e-9 && k.is_finite()) || (k - k.round()).abs() > 1e-9 {
            return bad(
                "mpc.decision_interval_s",
                format!(
                    "a positive multiple of control_step_s = {}, got {}",
                    self.control_step_s, m.decision_interval_s
                ),
            );
        }
        if m.candidates == 0 && m.iterations > 0 {
            return bad("mpc.candidates", "at least 1 when iterations > 0".into());
        }
        if !(m.elite_fraction > 0.0 && m.elite_fraction <= 1.0) {
            return bad(
                "mpc.elite_fraction",
                format!("in (0, 1], got {}", m.elite_fraction),
            );
        }
        if !(m.initial_std > 0.0 && m.initial_std <= 1.0) {
            return bad(
                "mpc.initial_std",
                format!("in (0, 1], got {}", m.initial_std),
            );
        }
        if m.rules
            .iter()
            .any(|r| !(r[0] > 0.0 && r[0] < 1.5 && r[1] > 0.0 && r[1] <= 1.0))
        {
            return bad(
                "mpc.rules",
                "[[level_pu in (0, 1.5), cap in (0, 1]], ...]".into(),
            );
        }
        if !(0.0..=MAX_REWARD_WEIGHT).contains(&m.terminal_weight) {
            return bad(
                "mpc.terminal_weight",
                format!("in [0, {MAX_REWARD_WEIGHT:e}], got {}", m.terminal_weight),
            );
        }
        let th = &self.threshold;
        if !(th.level_pu > 0.0 && th.level_pu < 1.5) {
            return bad(
                "threshold.level_pu",
                format!("in (0, 1.5) pu, got {}", th.level_pu),
            );
        }
        if !(th.max_total_shed_fraction > 0.0 && th.max_total_shed_fraction <= 1.0) {
            return bad(
                "threshold.max_total_shed_fraction",
                format!("in (0, 1], got {}", th.max_total_shed_fraction),
            );
        }
        Ok(())
    }
}

/// The settings that differ between two [`EnvConfig::episode_settings`] tables, as
/// `field: a and b` (dotted paths, in key order, at most `limit`). A field only one
/// table has is not compared: a policy written by another fidvr version may lack a setting
/// this one has, or carry one it dropped.
pub fn settings_differences(a: &toml::Table, b: &toml::Table, limit: usize) -> Vec<String> {
    fn walk(path: &str, a: &toml::Table, b: &toml::Table, out: &mut Vec<String>) {
        for (key, va) in a {
            let Some(vb) = b.get(key) else { continue };
            let here = if path.is_empty() {
                key.clone()
            } else {
                format!("{path}.{key}")
            };
            match (va, vb) {
                (toml::Value::Table(ta), toml::Value::Table(tb)) => walk(&here, ta, tb, out),
                _ if !same(va, vb) => out.push(format!("{here}: {va} and {vb}")),
                _ => {}
            }
        }
    }
    /// Equal values, NaN equal to NaN (a setting left NaN is the same setting).
    fn same(a: &toml::Value, b: &toml::Value) -> bool {
        match (a, b) {
            (toml::Value::Float(x), toml::Value::Float(y)) => x == y || (x.is_nan() && y.is_nan()),
            (toml::Value::Array(x), toml::Value::Array(y)) => {
                x.len() == y.len() && x.iter().zip(y).all(|(p, q)| same(p, q))
            }
            _ => a == b,
        }
    }
    let mut out = Vec::new();
    walk("", a, b, &mut out);
    out.truncate(limit);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episode_settings_name_what_differs_and_ignore_what_does_not_shape_an_episode() {
        let rlgc = EnvConfig::builtin("rlgc").unwrap();
        let paper = EnvConfig::builtin("paper").unwrap();
        let base = rlgc.episode_settings();
        // The built-in pair differs in the composite overrides, including ones rlgc leaves
        // to the record: an unset override is compared as "record", not skipped.
        let d = settings_differences(&base, &paper.episode_settings(), 10);
        assert!(
            d.iter()
                .any(|l| l.starts_with("composite.vstall_pu: \"record\" and")),
            "{d:?}"
        );
        // Names, case files and the baselines' settings do not count.
        let mut same = rlgc.clone();
        same.name = "mine".into();
        same.raw = Some("elsewhere.raw".into());
        same.dyr_text = Some("text".into());
        same.mpc.candidates += 1;
        assert!(settings_differences(&base, &same.episode_settings(), 10).is_empty());
        // A NaN setting is the same setting; an infinite one survives the TOML text the
        // records keep.
        let mut odd = rlgc.clone();
        odd.reward.stop_level_pu = f64::NAN;
        odd.reward.failure_delay_s = f64::INFINITY;
        let t = odd.episode_settings();
        let back: toml::Table = toml::from_str(&toml::to_string(&t).unwrap()).unwrap();
        assert!(settings_differences(&t, &back, 10).is_empty());
        let d = settings_differences(&base, &t, 10);
        assert_eq!(d.len(), 2, "{d:?}");
        assert!(d[0].starts_with("reward.failure_delay_s: ") && d[0].ends_with(" and inf"));
        // Keys that only one side has (another fidvr version's) are skipped.
        let mut older = base.clone();
        older.remove("initial_limits");
        assert!(settings_differences(&older, &base, 10).is_empty());
    }

    #[test]
    fn builtin_configs_parse_and_differ_in_the_load_model() {
        let rlgc = EnvConfig::builtin("rlgc").unwrap();
        let paper = EnvConfig::builtin("paper").unwrap();
        assert_eq!(rlgc.composite.motor_fraction, None);
        assert_eq!(paper.composite.motor_fraction, Some(0.33));
        assert_eq!(paper.composite.vstall_pu, Some(0.5));
        assert_eq!(paper.composite.tstall_s, Some(0.05));
        assert_eq!(rlgc.reward, paper.reward);
        assert_eq!(rlgc.steps_per_episode(), 100);
        assert!(matches!(
            EnvConfig::builtin("nope"),
            Err(ConfigError::Unknown(_))
        ));
    }

    #[test]
    fn envelope_levels() {
        let r = EnvConfig::builtin("rlgc").unwrap().reward;
        assert_eq!(r.level(0.0), None);
        assert_eq!(r.level(0.1), Some(0.70));
        assert_eq!(r.level(0.33), Some(0.80));
        assert_eq!(r.level(0.49), Some(0.80));
        assert_eq!(r.level(1.0), Some(0.90));
        assert_eq!(r.level(1.5), Some(0.95));
        assert_eq!(r.level(8.0), Some(0.95));
    }

    #[test]
    fn bad_fields_are_named() {
        let text = EnvConfig::builtin("rlgc")
            .map(|c| toml::to_string(&c).unwrap())
            .unwrap();
        let bad = text.replace("control_step_s = 0.1", "control_step_s = 0.0123");
        let e = EnvConfig::from_toml(&bad, "x.toml").unwrap_err();
        assert!(e.to_string().contains("control_step_s"), "{e}");
        let bad = text.replace("max_shed_fraction = 0.2", "max_shed_fraction = 2.0");
        let e = EnvConfig::from_toml(&bad, "x.toml").unwrap_err();
        assert!(e.to_string().contains("action.max_shed_fraction"), "{e}");
        let e = EnvConfig::from_toml("name = 1", "x.toml").unwrap_err();
        assert!(e.to_string().starts_with("x.toml:"), "{e}");
        let bad = format!("{text}\nsurprise = 1\n");
        assert!(EnvConfig::from_toml(&bad, "x.toml").is_err());
    }

    /// The shipped rlgc config's TOML with `from` (a whole line) replaced by `to`.
    fn rlgc_with(from: &str, to: &str) -> String {
        let text = RLGC_TOML;
        assert!(text.lines().any(|l| l == from), "{from}");
        text.lines()
            .map(|l| if l == from { to } else { l })
            .collect::<Vec<_>>()
            .join("\n")
    }

    fn field_error(from: &str, to: &str) -> String {
        match EnvConfig::from_toml(&rlgc_with(from, to), "x.toml") {
            Ok(_) => panic!("{to}: accepted"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn reward_levels_and_the_envelope_must_be_finite_voltages() {
        for (from, field) in [
            ("failure_level_pu = 0.90", "reward.failure_level_pu"),
            ("stop_level_pu = 0.95", "reward.stop_level_pu"),
            ("final_level_pu = 0.95", "reward.final_level_pu"),
        ] {
            let key = from.split(' ').next().unwrap();
            for v in ["nan", "-5.0", "0.0", "100.0", "inf", "1.51"] {
                let e = field_error(from, &format!("{key} = {v}"));
                assert!(e.contains(&format!("field `{field}`")), "{v}: {e}");
            }
            // The top of the range is allowed.
            EnvConfig::from_toml(&rlgc_with(from, &format!("{key} = 1.5")), "x.toml").unwrap();
        }
        let envelope = "envelope = [[0.33, 0.70], [0.5, 0.80], [1.5, 0.90]]";
        for bad in [
            "envelope = [[0.33, 1e300]]",
            "envelope = [[0.33, nan]]",
            "envelope = [[0.33, -0.7]]",
            "envelope = [[0.33, 0.7], [inf, 0.8]]",
            "envelope = [[0.5, 0.7], [0.33, 0.8]]",
            "envelope = [[0.0, 0.7]]",
            "envelope = [[nan, 0.7]]",
        ] {
            let e = field_error(envelope, bad);
            assert!(e.contains("field `reward.envelope`"), "{bad}: {e}");
        }
        // An entry of other than two numbers is a parse error naming the key.
        for bad in ["envelope = [[0.33]]", "envelope = [[0.33, 0.7, 0.8]]"] {
            let e = field_error(envelope, bad);
            assert!(
                e.contains("envelope") && e.contains("exactly 2"),
                "{bad}: {e}"
            );
        }
        EnvConfig::from_toml(&rlgc_with(envelope, "envelope = []"), "x.toml").unwrap();
    }

    #[test]
    fn the_fault_impedance_is_exactly_two_finite_nonnegative_values() {
        let from = "fault_impedance_pu = [0.0, 1e-6]";
        for bad in [
            "fault_impedance_pu = [0.0, inf]",
            "fault_impedance_pu = [nan, 1e-6]",
            "fault_impedance_pu = [0.0, -1.0]",
            "fault_impedance_pu = [0.0, 0.0]",
        ] {
            let e = field_error(from, bad);
            assert!(e.contains("field `fault_impedance_pu`"), "{bad}: {e}");
        }
        for bad in [
            "fault_impedance_pu = [0.0, 1e-6, 3]",
            "fault_impedance_pu = [1e-6]",
        ] {
            let e = field_error(from, bad);
            assert!(
                e.contains("fault_impedance_pu") && e.contains("exactly 2"),
                "{bad}: {e}"
            );
        }
        let c =
            EnvConfig::from_toml(&rlgc_with(from, "fault_impedance_pu = [1e-3, 0]"), "x").unwrap();
        assert_eq!(c.fault_impedance_pu, [1e-3, 0.0]);
        // The MPC rules are pairs too.
        let mut mpc = RLGC_TOML.to_string();
        mpc.push_str("\n[mpc]\nrules = [[0.9, 0.8, 0.1]]\n");
        let e = EnvConfig::from_toml(&mpc, "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("rules") && e.contains("exactly 2"), "{e}");
    }

    #[test]
    fn weights_and_penalties_are_finite_and_bounded() {
        for (from, field) in [
            ("voltage_weight = 30.0", "reward.voltage_weight"),
            ("shed_weight = 150.0", "reward.shed_weight"),
            (
                "invalid_action_penalty = 3.0",
                "reward.invalid_action_penalty",
            ),
            ("pre_fault_penalty = 100.0", "reward.pre_fault_penalty"),
        ] {
            let key = from.split(' ').next().unwrap();
            for v in ["1e308", "nan", "inf", "-1.0", "1.5e6"] {
                let e = field_error(from, &format!("{key} = {v}"));
                assert!(e.contains(&format!("field `{field}`")), "{v}: {e}");
            }
            EnvConfig::from_toml(&rlgc_with(from, &format!("{key} = 1e6")), "x").unwrap();
        }
        let from = "failure_reward = -10000.0";
        for v in ["-1e300", "nan", "-inf", "2e9"] {
            let e = field_error(from, &format!("failure_reward = {v}"));
            assert!(e.contains("field `reward.failure_reward`"), "{v}: {e}");
        }
        for (from, field) in [
            ("failure_delay_s = 5.0", "reward.failure_delay_s"),
            ("stop_delay_s = 5.0", "reward.stop_delay_s"),
        ] {
            let key = from.split(' ').next().unwrap();
            for v in ["1e300", "nan", "inf", "-1.0", "10.0"] {
                let e = field_error(from, &format!("{key} = {v}"));
                assert!(e.contains(&format!("field `{field}`")), "{v}: {e}");
            }
        }
        let mut mpc = RLGC_TOML.to_string();
        mpc.push_str("\n[mpc]\nterminal_weight = 1e300\n");
        let e = EnvConfig::from_toml(&mpc, "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("field `mpc.terminal_weight`"), "{e}");
    }

    #[test]
    fn an_early_stop_before_the_failure_rule_judges_is_refused_naming_both_delays() {
        let e = field_error("stop_delay_s = 5.0", "stop_delay_s = 4.9");
        assert!(
            e.contains("field `reward.stop_delay_s`")
                && e.contains("at least reward.failure_delay_s = 5 s")
                && e.contains("got 4.9"),
            "{e}"
        );
        let e = field_error("failure_delay_s = 5.0", "failure_delay_s = 6.0");
        assert!(e.contains("reward.failure_delay_s = 6 s"), "{e}");
        // The same delay (the shipped configs) and a later stop are fine: the failure rule is
        // checked first at every step.
        EnvConfig::from_toml(&rlgc_with("stop_delay_s = 5.0", "stop_delay_s = 6.0"), "x").unwrap();
        EnvConfig::from_toml(
            &rlgc_with("failure_delay_s = 5.0", "failure_delay_s = 3.0"),
            "x",
        )
        .unwrap();
    }

    #[test]
    fn steps_per_second_is_bounded() {
        let from = "steps_per_second = 240";
        for v in ["0", "100001", "4294967295"] {
            let e = field_error(from, &format!("steps_per_second = {v}"));
            assert!(
                e.contains("field `steps_per_second`")
                    && e.contains("from 1 to 100000")
                    && e.contains(&format!("got {v}")),
                "{v}: {e}"
            );
        }
        // The largest is accepted (0.1 s is 10,000 of its steps).
        let c = EnvConfig::from_toml(
            &rlgc_with(from, &format!("steps_per_second = {MAX_STEPS_PER_SECOND}")),
            "x",
        )
        .unwrap();
        assert_eq!(c.dt(), 1e-5);
    }

    #[test]
    fn every_step_and_length_is_checked_under_its_own_name() {
        // An infinite control step was reported against mpc.horizon_s.
        for v in ["inf", "nan", "0.0", "-0.1"] {
            let e = field_error("control_step_s = 0.1", &format!("control_step_s = {v}"));
            assert!(e.contains("field `control_step_s`"), "{v}: {e}");
        }
        for v in ["inf", "nan", "0.0", "1e9", "600.1"] {
            let e = field_error("episode_s = 10.0", &format!("episode_s = {v}"));
            assert!(e.contains("field `episode_s`"), "{v}: {e}");
        }
        for v in ["1e-300", "0", "nan", "inf"] {
            let e = field_error(
                "network_tolerance_pu = 1e-4",
                &format!("network_tolerance_pu = {v}"),
            );
            assert!(e.contains("field `network_tolerance_pu`"), "{v}: {e}");
        }
        let mut mpc = RLGC_TOML.to_string();
        mpc.push_str("\n[mpc]\ndecision_interval_s = inf\n");
        let e = EnvConfig::from_toml(&mpc, "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("field `mpc.decision_interval_s`"), "{e}");
        let e = field_error("[composite]", "[composite]\ntstall_s = inf");
        assert!(e.contains("field `composite.tstall_s`"), "{e}");
    }

    #[test]
    fn observation_and_action_scopes_must_be_able_to_select_a_bus() {
        let e = field_error("min_base_kv = 60.0", "min_base_kv = inf");
        assert!(e.contains("field `observation.min_base_kv`"), "{e}");
        let e = field_error("min_load_mw = 50.0", "min_load_mw = inf");
        assert!(e.contains("field `action.min_load_mw`"), "{e}");
        let text = RLGC_TOML.replacen("zones = [1]", "zones = []", 1);
        let e = EnvConfig::from_toml(&text, "x").unwrap_err().to_string();
        assert!(e.contains("field `observation.zones`"), "{e}");
        let i = RLGC_TOML.rfind("zones = [1]").unwrap();
        let text = format!("{}zones = []{}", &RLGC_TOML[..i], &RLGC_TOML[i + 11..]);
        let e = EnvConfig::from_toml(&text, "x").unwrap_err().to_string();
        assert!(e.contains("field `action.zones`"), "{e}");
    }
}
