//! The FIDVR load-shedding environment: the IEEE 300-bus case with its composite loads, the
//! paper's operating points and faults, and the reference environment's observation, action
//! and reward (notes section 2). A plain Rust interface ([`Environment`]); the learning code
//! drives it through that trait and knows nothing else of the simulator.
//!
//! One episode: [`Environment::reset`] with a scenario (operating point, fault bus, fault
//! time), then [`Environment::step`] every control step (0.1 s) with one action per action
//! bus in `[-1, 1]` (-1 sheds `max_shed_fraction` of the bus's initial load this step, +1
//! sheds nothing, linear between), until `done`. Every operating point is prepared once at
//! construction (power flow, composite-load expansion, model initialization, symbolic
//! factorization), so a reset only restores states and refactors numerically.

pub mod config;
pub mod episode;
pub mod mpc;
pub mod outcome;
pub mod policy;

use std::collections::HashMap;

use serde::Serialize;

pub use crate::dynamics::EVENT_TIME_TOLERANCE_S;
pub use config::{
    ActionScope, ConfigError, EnvConfig, InitialLimits, MpcConfig, ObservationScope, RewardConfig,
    ThresholdConfig, MAX_CASE_TEXT_BYTES,
};
pub use episode::{
    record_episode, run_episode, Controller, EpisodeError, EpisodeRecord, StepRecord, BASELINES,
};
pub use mpc::{Mpc, MpcStats};
pub use outcome::{EpisodeJudge, EpisodeOutcome};
pub use policy::{NoControl, Policy, Threshold, Uvls, UvlsStage};

use crate::case::dyr::{read_dyr, DynamicData, DyrOptions};
use crate::case::raw::read_raw;
use crate::case::Case;
use crate::composite_load::{expand, CompositeCase, CompositeLoad};
use crate::dynamics::{DynamicError, DynamicOptions, Event, SimSnapshot, Simulator};
use crate::network::{Network, NetworkOptions};
use crate::powerflow::{PowerFlow, PowerFlowOptions, PowerFlowSolution};
use crate::scenario::{FaultScenario, OperatingPoint};

/// The embedded default case (IEEE 300-bus, RLGC's modified RAW).
pub const DEFAULT_RAW: &str =
    include_str!("../../../data/ieee300/IEEE300Bus_modified_noHVDC_v2.raw");
/// The embedded default DYR (generators and the 47 zone-1 composite loads).
pub const DEFAULT_DYR: &str = include_str!("../../../data/ieee300/IEEE300_dyn_cmld_zone1.dyr");

/// The interface the learning code uses.
pub trait Environment {
    /// Length of an observation.
    fn observation_size(&self) -> usize;
    /// Length of an action.
    fn action_size(&self) -> usize;
    /// Starts an episode; returns the first observation.
    ///
    /// # Errors
    /// A scenario this environment cannot run (unknown operating point, absent fault bus).
    fn reset(&mut self, scenario: &FaultScenario) -> Result<Vec<f64>, EnvError>;
    /// Applies an action for one control step. After `done`, call `reset` again.
    fn step(&mut self, action: &[f64]) -> Step;
    /// Full-length mode from the next step on: every episode runs its whole time even after
    /// the failure or stop rule fired (reported in [`StepInfo::end`]), so that
    /// [`EpisodeJudge`] reads the reference episode (the prefix up to that step) and the checks
    /// over the whole run from one run. Off (the reference semantics) is what training uses.
    fn set_full_length(&mut self, on: bool);
}

/// The result of one control step.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Step {
    /// Observation at the end of the step.
    pub obs: Vec<f64>,
    /// Reward of the step.
    pub reward: f64,
    /// The episode has ended.
    pub done: bool,
    /// Details.
    pub info: StepInfo,
}

/// Details of a step.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepInfo {
    /// Simulated time at the end of the step, s.
    pub time_s: f64,
    /// Load remaining at the action buses, MW (of their initial load).
    pub remaining_load_mw: f64,
    /// Load shed this step per action bus, MW.
    pub shed_mw: Vec<f64>,
    /// Invalid actions this step (asked to shed where nothing is left).
    pub invalid_actions: usize,
    /// The failure rule fired (or the simulation diverged): the step's reward is the failure
    /// reward.
    pub failed: bool,
    /// The simulation diverged (reported, penalized as a failure, never a panic).
    pub diverged: Option<String>,
    /// Network solutions in this step whose right-hand-side iteration stopped short of the
    /// tolerance (near collapse a stalling motor's curve can leave no fixed point; the last
    /// iterate is used). Not penalized: a measure of how approximate the step's voltages are.
    pub unconverged_network_solutions: usize,
    /// Why the episode ended, if it did. In full-length mode
    /// ([`FidvrEnv::set_full_length`]) a failure or stop rule that fires is reported here
    /// although the episode goes on (`done` stays false until the time is up).
    pub end: Option<EpisodeEnd>,
}

/// Why an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeEnd {
    /// The episode ran its full length.
    TimeUp,
    /// The failure rule fired.
    Failed,
    /// The early-stop rule fired (voltage below the stop level late after clearing).
    Stopped,
    /// The simulation diverged.
    Diverged,
}

/// Why an environment could not be built or reset.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The config.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A case file.
    #[error("{0}")]
    Case(String),
    /// An operating point has no power-flow solution.
    #[error("operating point {op}: {message}")]
    OperatingPoint {
        /// Operating point.
        op: String,
        /// What failed.
        message: String,
    },
    /// The dynamic models. The message includes the cause, which is therefore not also
    /// given as the error's `source` (a chain printer would show it twice).
    #[error("operating point {op}: {cause}")]
    Dynamics {
        /// Operating point.
        op: String,
        /// Cause.
        cause: Box<DynamicError>,
    },
    /// A scenario that cannot run here.
    #[error("scenario {id}: {message}")]
    Scenario {
        /// Scenario id.
        id: String,
        /// What is wrong.
        message: String,
    },
}

/// Names, sizes and reward parameters: what `fidvr env-info` prints.
#[derive(Debug, Clone, Serialize)]
pub struct EnvInfo {
    /// Config name.
    pub config: String,
    /// SHA-256 (hex) of the RAW and DYR texts the environment was built from: processes that
    /// must simulate the same grid (coordinator and workers) compare it.
    pub case_digest: String,
    /// The config's settings that shape an episode ([`EnvConfig::episode_settings`]), which
    /// trained policies and checkpoints are checked against.
    pub settings: toml::Table,
    /// Observation size.
    pub observation_size: usize,
    /// Action size.
    pub action_size: usize,
    /// Observation names: `v_<bus>` for the voltages, then `remaining_<load bus>`.
    pub observation_names: Vec<String>,
    /// Observed bus numbers (the voltages, in order).
    pub observed_buses: Vec<u32>,
    /// Action bus numbers (the composite loads' high-voltage buses, in action order).
    pub action_buses: Vec<u32>,
    /// Action load-bus names (`<bus>_loadBus`, the shedding targets).
    pub action_load_buses: Vec<String>,
    /// Initial load of each action bus at each operating point, MW.
    pub action_initial_mw: Vec<(String, Vec<f64>)>,
    /// Per action bus, the position of its high-voltage bus in the observation, if observed.
    pub action_observation_index: Vec<Option<usize>>,
    /// Control step, s.
    pub control_step_s: f64,
    /// Control steps per episode.
    pub steps_per_episode: usize,
    /// Shed fraction of an action of -1.
    pub max_shed_fraction: f64,
    /// Reward parameters.
    pub reward: RewardConfig,
    /// Composite loads (47 in the default case), with their split.
    pub composite_loads: Vec<CompositeLoad>,
    /// What the config does with controller limits that the initial condition violates.
    pub initial_limits: InitialLimits,
    /// Every such limit, per operating point.
    pub initial_limit_violations: Vec<InitialLimitViolation>,
}

/// A controller limit that an operating point's initial condition violates.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InitialLimitViolation {
    /// Operating point.
    pub operating_point: String,
    /// Unit, `<bus>_<id>`.
    pub unit: String,
    /// Model (`IEEET1`, `TGOV1`, ...).
    pub model: String,
    /// Limit (`VRMAX`, ...).
    pub parameter: String,
    /// Initial value of the limited signal.
    pub initial: f64,
    /// The limit in the DYR.
    pub given: f64,
    /// Moved to the initial value.
    pub relaxed: bool,
}

impl EnvInfo {
    /// One line naming every controller limit that an initial condition violates, with the
    /// amounts, and what was done (`None` when there are none): what a front end prints once.
    pub fn initial_limit_summary(&self) -> Option<String> {
        let v = &self.initial_limit_violations;
        if v.is_empty() {
            return None;
        }
        let units: std::collections::BTreeSet<&str> = v.iter().map(|x| x.unit.as_str()).collect();
        let list: Vec<String> = v
            .iter()
            .map(|x| {
                format!(
                    "{} {} {} {} (initial {:.4})",
                    x.operating_point, x.unit, x.model, x.parameter, x.initial
                ) + &if x.relaxed {
                    format!(" {:.4} -> {:.4}", x.given, x.initial)
                } else {
                    format!(" {:.4} kept", x.given)
                }
            })
            .collect();
        Some(format!(
            "{} controller limits of {} units are violated by the initial condition and were {} (initial_limits = \"{}\"): {}",
            v.len(),
            units.len(),
            match self.initial_limits {
                InitialLimits::Relax => "moved to their initial values",
                InitialLimits::Keep => "kept as given: those units leave the power-flow point from t = 0",
            },
            match self.initial_limits {
                InitialLimits::Relax => "relax",
                InitialLimits::Keep => "keep",
            },
            list.join("; ")
        ))
    }

    /// Per action, the position of its bus voltage in the observation (what the masks and
    /// UVLS read).
    ///
    /// # Errors
    /// The first action bus whose voltage is not observed.
    pub fn action_voltage_index(&self) -> Result<Vec<usize>, String> {
        self.action_observation_index
            .iter()
            .zip(&self.action_buses)
            .map(|(i, b)| i.ok_or_else(|| format!("action bus {b} is not observed")))
            .collect()
    }
}

/// An operating point's grid before the dynamic models: the scaled case, its composite-load
/// expansion, and the network and power flow of the expanded case (what the simulator is
/// initialized from).
#[derive(Debug, Clone)]
pub struct OperatingCase {
    /// The scaled case (composite loads not expanded).
    pub case: Case,
    /// The expansion.
    pub composite: CompositeCase,
    /// Network of the expanded case.
    pub network: Network,
    /// Power flow of the expanded case (generator reactive limits enforced).
    pub power_flow: PowerFlowSolution,
}

/// Power-flow options of the environment's operating points.
pub const OPERATING_POINT_POWER_FLOW: PowerFlowOptions = PowerFlowOptions {
    enforce_q_limits: true,
    ..PowerFlowOptions::DEFAULT
};

/// Builds an operating point of `base`: scaling, power flow, composite-load expansion, power
/// flow of the expanded case.
///
/// # Errors
/// No power-flow solution, or composite-load data that do not fit the case.
pub fn prepare_operating_case(
    base: &Case,
    dyn_data: &DynamicData,
    config: &EnvConfig,
    op: &OperatingPoint,
) -> Result<OperatingCase, EnvError> {
    let op_err = |message: String| EnvError::OperatingPoint {
        op: op.name.clone(),
        message,
    };
    let case = op.build(base).map_err(|e| op_err(e.to_string()))?;
    let (net, pf) = solve(&case, OPERATING_POINT_POWER_FLOW).map_err(op_err)?;
    let composite =
        expand(&case, &net, &pf, dyn_data, &config.composite).map_err(|e| op_err(e.to_string()))?;
    let (network, power_flow) = solve(&composite.case, OPERATING_POINT_POWER_FLOW)
        .map_err(|e| op_err(format!("with the composite loads expanded: {e}")))?;
    Ok(OperatingCase {
        case,
        composite,
        network,
        power_flow,
    })
}

/// An operating point's loadability with its composite loads expanded.
#[derive(Debug, Clone, Serialize)]
pub struct OperatingPointLoadability {
    /// Operating point.
    pub operating_point: String,
    /// With generator reactive limits (as the environment solves it).
    pub with_q_limits: crate::loadability::Loadability,
    /// Without them (the network's own nose).
    pub without_q_limits: crate::loadability::Loadability,
}

/// The loadability of each operating point of `config` with its composite loads expanded
/// (see [`crate::loadability`]): steps of 0.05, bracketed to 0.001.
///
/// # Errors
/// Unreadable case files, or an operating point without a solution.
pub fn operating_point_loadability(
    config: &EnvConfig,
) -> Result<Vec<OperatingPointLoadability>, EnvError> {
    let (raw, dyr) = read_case_texts(config, true)?;
    let base = read_raw(&raw.0, &raw.1).map_err(|e| EnvError::Case(e.to_string()))?;
    let dyn_data = read_dyr(&dyr.0, &dyr.1, DyrOptions::default())
        .map_err(|e| EnvError::Case(e.to_string()))?;
    config
        .operating_points
        .iter()
        .map(|name| {
            let op = OperatingPoint::by_name(name).expect("validated");
            let oc = prepare_operating_case(&base, &dyn_data, config, &op)?;
            let search = |q_limits| {
                crate::loadability::loadability(&oc.composite.case, q_limits, 0.05, 0.001).map_err(
                    |e| EnvError::OperatingPoint {
                        op: name.clone(),
                        message: e.to_string(),
                    },
                )
            };
            Ok(OperatingPointLoadability {
                operating_point: name.clone(),
                with_q_limits: search(true)?,
                without_q_limits: search(false)?,
            })
        })
        .collect()
}

/// A case file's text and its name for messages.
type NamedText = (String, String);

/// The RAW and DYR texts of a config with their names: the inline text where it carries one,
/// else the named file (when `files`), else the embedded default.
fn read_case_texts(config: &EnvConfig, files: bool) -> Result<(NamedText, NamedText), EnvError> {
    let read = |field: &'static str,
                path: &Option<std::path::PathBuf>,
                text: &Option<String>,
                default: &str,
                default_name: &str|
     -> Result<(String, String), EnvError> {
        match (path, text) {
            (_, Some(t)) => Ok((
                t.clone(),
                path.as_ref().map_or_else(
                    || format!("environment.{field}_text"),
                    |p| p.display().to_string(),
                ),
            )),
            (None, None) => Ok((default.to_string(), default_name.to_string())),
            (Some(path), None) if files => std::fs::read_to_string(path)
                .map(|t| (t, path.display().to_string()))
                .map_err(|e| EnvError::Case(format!("{}: {e}", path.display()))),
            (Some(_), None) => Err(EnvError::Config(ConfigError::Field {
                config: config.name.clone(),
                field,
                message: format!(
                    "names a case file without its text ({field}_text); here case files are \
                     carried inline, never opened"
                ),
            })),
        }
    };
    Ok((
        read(
            "raw",
            &config.raw,
            &config.raw_text,
            DEFAULT_RAW,
            "data/ieee300/IEEE300Bus_modified_noHVDC_v2.raw",
        )?,
        read(
            "dyr",
            &config.dyr,
            &config.dyr_text,
            DEFAULT_DYR,
            "data/ieee300/IEEE300_dyn_cmld_zone1.dyr",
        )?,
    ))
}

/// Dynamic-simulation options of the environment.
pub fn dynamic_options(config: &EnvConfig) -> DynamicOptions {
    DynamicOptions {
        dt: config.dt(),
        network_tolerance: config.network_tolerance_pu,
        relax_violated_limits: config.initial_limits == InitialLimits::Relax,
        ..Default::default()
    }
}

/// The state of a running episode ([`FidvrEnv::save`], [`FidvrEnv::restore`]).
#[derive(Debug, Clone, Default)]
pub struct EnvSnapshot {
    sim: SimSnapshot,
    active: usize,
    scenario: Option<FaultScenario>,
    remaining: Vec<f64>,
    obs: Vec<f64>,
    steps_taken: usize,
    finished: bool,
}

impl EnvSnapshot {
    /// Control steps taken when the snapshot was taken.
    pub fn steps_taken(&self) -> usize {
        self.steps_taken
    }
}

/// One prepared operating point.
struct Prepared {
    name: String,
    sim: Simulator,
    /// Network indices of the observed buses.
    obs_index: Vec<usize>,
    /// Network indices of the action load buses.
    action_index: Vec<usize>,
    /// Initial load of each action bus (at its high-voltage bus), system pu.
    p0_pu: Vec<f64>,
    /// The pristine run of this operating point at the ends of its first control steps (see
    /// [`PRISTINE_STEPS`]), each with the times its step starts and ends: every episode's
    /// steps before its fault are the same (nothing is shed before a fault), so they are
    /// copied from here.
    pristine: Vec<(f64, f64, SimSnapshot)>,
    /// Per scenario, the first steps of its run with nothing shed that are not pristine (the
    /// fault's step and the next ones; see [`SCHEDULED_STEPS`]), with their start and end
    /// times: every episode of the scenario that has shed nothing yet is that run, so the
    /// steps a policy takes without shedding (the masks shed nothing before clearing) are
    /// copied from here.
    scheduled: HashMap<String, Vec<(f64, f64, SimSnapshot)>>,
}

impl Prepared {
    /// Copies the control step `k` starting at `t0` of the running episode of scenario `id`
    /// instead of simulating it, where a kept step is this episode's too: until something acts
    /// on it, an episode follows the operating point's pristine run (if its fault waits), and
    /// past that, while nothing is shed, its scenario's run with nothing shed. Whether it
    /// copied; an error leaves the simulation half restored (the episode then ends as
    /// diverged), and does not happen with the factors on the resets' pivots.
    fn copy_step(&mut self, id: &str, k: usize, t0: f64) -> Result<bool, String> {
        let same = |start: &f64| start.to_bits() == t0.to_bits();
        if let Some((_, _, snap)) = self.pristine.get(k).filter(|(start, _, _)| same(start)) {
            if self.sim.resume_pristine(snap) {
                return Ok(true);
            }
        }
        let kept = self
            .scheduled
            .get(id)
            .and_then(|steps| steps.iter().find(|(s, _, _)| same(s)));
        match kept {
            Some((_, _, snap)) => self.sim.resume_scheduled(snap).map_err(|e| e.to_string()),
            None => Ok(false),
        }
    }

    /// Keeps the control step `k` just simulated from `t0` of scenario `id`, if it is one that
    /// later episodes can copy and there is room: the pristine prefix and each scenario's
    /// steps are kept in order (a step starts where the last kept one ended), so steps off
    /// the control steps (after `step_simulation_only`) cannot take their places.
    fn keep_step(&mut self, id: &str, k: usize, t0: f64, scheduled_entries: &mut usize) {
        let sim = &self.sim;
        let same = |start: f64| start.to_bits() == t0.to_bits();
        if sim.is_pristine() {
            let start = self.pristine.last().map_or(0.0, |(_, end, _)| *end);
            if k == self.pristine.len() && k < PRISTINE_STEPS && same(start) {
                self.pristine.push((t0, sim.time(), sim.snapshot()));
            }
            return;
        }
        if !(sim.is_scheduled_only()
            && sim.on_reset_pivots()
            && *scheduled_entries < SCHEDULED_ENTRIES)
        {
            return;
        }
        let steps = self.scheduled.get(id);
        let start = match steps.and_then(|s| s.last()) {
            Some((_, end, _)) => Some(*end),
            None if k == 0 => Some(0.0),
            None => self.pristine.get(k - 1).map(|(_, end, _)| *end),
        };
        if steps.map_or(0, Vec::len) < SCHEDULED_STEPS && start.is_some_and(same) {
            let steps = self.scheduled.entry(id.to_string()).or_default();
            steps.push((t0, sim.time(), sim.snapshot()));
            *scheduled_entries += 1;
        }
    }
}

/// Steps per scenario kept from its run with nothing shed, from the fault's step on.
pub const SCHEDULED_STEPS: usize = 3;

/// Scenario steps (see [`SCHEDULED_STEPS`]) kept per environment at most, over all its
/// operating points: 192 snapshots, about 15 MB on the 300-bus case with its composite loads
/// (the 36 training scenarios need 108).
pub const SCHEDULED_ENTRIES: usize = 192;

/// Control steps of an operating point's pristine run kept per environment: the steps before
/// the fault (10 for the training faults at 1.0 s, 5 for the test faults at 0.5 s, at 0.1 s
/// a step). Each snapshot holds about 80 kB on the 300-bus case with its composite loads.
pub const PRISTINE_STEPS: usize = 16;

/// The FIDVR environment.
pub struct FidvrEnv {
    config: EnvConfig,
    info: EnvInfo,
    points: Vec<Prepared>,
    /// Episode state.
    active: usize,
    scenario: Option<FaultScenario>,
    remaining: Vec<f64>,
    obs: Vec<f64>,
    /// Shed fraction per action bus in the running step (scratch).
    shed_fraction: Vec<f64>,
    steps_taken: usize,
    finished: bool,
    /// Run every episode to its full length (the failure and stop rules are reported, not
    /// obeyed).
    full_length: bool,
    /// Control steps copied from an operating point's pristine run or a scenario's run with
    /// nothing shed instead of simulated.
    copied_steps: u64,
    /// Scenario steps kept, over all operating points.
    scheduled_entries: usize,
}

impl std::fmt::Debug for FidvrEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FidvrEnv")
            .field("config", &self.config.name)
            .field("observation_size", &self.info.observation_size)
            .field("action_size", &self.info.action_size)
            .finish()
    }
}

/// Whether a state observed `dt` seconds after the fault's clearing time shows the cleared
/// network. At `dt = 0` it does not: the simulator applies the clearing at the start of the
/// next step ([`crate::dynamics::EVENT_TIME_TOLERANCE_S`]), so the observation at the clearing
/// time is the faulted grid. The reward counts voltages only after clearing in this sense (the
/// reference's `t > T_c`), and the controllers that act only after clearing (the masks, the
/// threshold rule, MPC's rules) use the same test, so none of them sheds on the faulted
/// snapshot when a fault clears on a control step's boundary, as the training faults do.
pub fn observed_after_clearing(dt: f64) -> bool {
    dt > crate::dynamics::EVENT_TIME_TOLERANCE_S
}

/// SHA-256 (hex) of a RAW and a DYR text, length-prefixed so that no two pairs collide by
/// moving bytes from one to the other.
pub fn case_digest(raw: &str, dyr: &str) -> String {
    use sha2::{Digest, Sha256};
    let mut h = Sha256::new();
    for text in [raw, dyr] {
        h.update((text.len() as u64).to_le_bytes());
        h.update(text.as_bytes());
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

impl FidvrEnv {
    /// Builds the environment from a config: the case texts it carries, else the case files it
    /// names (read here), else the embedded defaults.
    ///
    /// # Errors
    /// Unreadable or invalid files, operating points without a power-flow solution, unusable
    /// model data.
    pub fn new(config: &EnvConfig) -> Result<FidvrEnv, EnvError> {
        let (raw, dyr) = read_case_texts(config, true)?;
        FidvrEnv::from_texts(config, (&raw.0, &raw.1), (&dyr.0, &dyr.1))
    }

    /// As [`FidvrEnv::new`], but never opens a file: a case file named without its inline text
    /// is an error. What a coordinator and its workers build a submitted job's environment
    /// with, so that no path in a job spec reaches their file system.
    ///
    /// # Errors
    /// As [`FidvrEnv::new`], and [`EnvError::Config`] naming `raw` or `dyr` for a case file
    /// without its text.
    pub fn from_inline(config: &EnvConfig) -> Result<FidvrEnv, EnvError> {
        let (raw, dyr) = read_case_texts(config, false)?;
        FidvrEnv::from_texts(config, (&raw.0, &raw.1), (&dyr.0, &dyr.1))
    }

    /// Builds the environment from the texts of a RAW and a DYR file (with their names for
    /// messages).
    ///
    /// # Errors
    /// As [`FidvrEnv::new`].
    pub fn from_texts(
        config: &EnvConfig,
        raw: (&str, &str),
        dyr: (&str, &str),
    ) -> Result<FidvrEnv, EnvError> {
        config.validate()?;
        let base = read_raw(raw.0, raw.1).map_err(|e| EnvError::Case(e.to_string()))?;
        let dyn_data = read_dyr(dyr.0, dyr.1, DyrOptions::default())
            .map_err(|e| EnvError::Case(e.to_string()))?;
        let options = dynamic_options(config);
        let mut points = Vec::new();
        let mut composite_loads = Vec::new();
        let mut action_sets: Vec<Vec<u32>> = Vec::new();
        let mut action_initial_mw = Vec::new();
        let mut observed: Vec<u32> = Vec::new();
        let mut load_bus_names = Vec::new();
        let mut violations = Vec::new();
        for (k, op_name) in config.operating_points.iter().enumerate() {
            let op_err = |message: String| EnvError::OperatingPoint {
                op: op_name.clone(),
                message,
            };
            let op = OperatingPoint::by_name(op_name).expect("validated");
            let OperatingCase {
                case,
                composite: cc,
                network: net2,
                power_flow: pf2,
            } = prepare_operating_case(&base, &dyn_data, config, &op)?;
            let sim = Simulator::with_motors(&net2, &pf2, &dyn_data, options, &cc.motor_specs())
                .map_err(|cause| EnvError::Dynamics {
                    op: op_name.clone(),
                    cause: Box::new(cause),
                })?;
            for w in sim.warnings() {
                if let Some(v) = w.violation {
                    violations.push(InitialLimitViolation {
                        operating_point: op_name.clone(),
                        unit: w.unit.clone(),
                        model: w.model.clone(),
                        parameter: w.parameter.clone(),
                        initial: v.initial,
                        given: v.given,
                        relaxed: v.relaxed,
                    });
                }
            }
            // Observed buses by zone and base voltage; action buses by zone and the load's MW
            // in the base case (so scaling an operating point never changes the set). Every
            // operating point must give the same lists.
            let obs_buses: Vec<u32> = case
                .buses
                .iter()
                .filter(|b| {
                    config.observation.zones.contains(&b.zone)
                        && b.base_kv >= config.observation.min_base_kv
                })
                .map(|b| b.number)
                .collect();
            if obs_buses.is_empty() {
                return Err(EnvError::Case(format!(
                    "no bus qualifies as observed: none in zones {:?} at or above {} kV (check \
                     [observation] zones and min_base_kv)",
                    config.observation.zones, config.observation.min_base_kv
                )));
            }
            let base_p: Vec<f64> = cc
                .loads
                .iter()
                .map(|l| {
                    base.loads
                        .iter()
                        .filter(|x| x.bus == l.bus && x.id.trim() == l.load_id)
                        .map(|x| x.p_mw)
                        .sum()
                })
                .collect();
            let actions: Vec<usize> = (0..cc.loads.len())
                .filter(|&j| {
                    config.action.zones.contains(&cc.loads[j].zone)
                        && base_p[j] >= config.action.min_load_mw
                })
                .collect();
            let action_buses: Vec<u32> = actions.iter().map(|&j| cc.loads[j].bus).collect();
            if k == 0 {
                observed = obs_buses.clone();
                composite_loads = cc.loads.clone();
                load_bus_names = actions
                    .iter()
                    .map(|&j| format!("{}_loadBus", cc.loads[j].bus))
                    .collect();
            } else if obs_buses != observed || action_sets[0] != action_buses {
                return Err(op_err(
                    "the operating points do not share the same observed and action buses".into(),
                ));
            }
            let idx = |b: u32| net2.bus_index(b).expect("bus of the case");
            points.push(Prepared {
                name: op_name.clone(),
                sim,
                obs_index: obs_buses.iter().map(|&b| idx(b)).collect(),
                action_index: actions.iter().map(|&j| idx(cc.loads[j].load_bus)).collect(),
                p0_pu: actions
                    .iter()
                    .map(|&j| cc.loads[j].p_mw / case.id.sbase_mva)
                    .collect(),
                pristine: Vec::new(),
                scheduled: HashMap::new(),
            });
            action_initial_mw.push((
                op_name.clone(),
                actions.iter().map(|&j| cc.loads[j].p_mw).collect(),
            ));
            action_sets.push(action_buses);
        }
        let action_buses = action_sets.swap_remove(0);
        if action_buses.is_empty() {
            return Err(EnvError::Case(
                "no composite load qualifies as an action bus (check [action] and the DYR)".into(),
            ));
        }
        let observation_names = observed
            .iter()
            .map(|b| format!("v_{b}"))
            .chain(load_bus_names.iter().map(|n| format!("remaining_{n}")))
            .collect();
        let action_observation_index = action_buses
            .iter()
            .map(|b| observed.iter().position(|o| o == b))
            .collect();
        let info = EnvInfo {
            config: config.name.clone(),
            case_digest: case_digest(raw.0, dyr.0),
            settings: config.episode_settings(),
            observation_size: observed.len() + action_buses.len(),
            action_size: action_buses.len(),
            observation_names,
            observed_buses: observed,
            action_buses,
            action_load_buses: load_bus_names,
            action_initial_mw,
            action_observation_index,
            control_step_s: config.control_step_s,
            steps_per_episode: config.steps_per_episode(),
            max_shed_fraction: config.action.max_shed_fraction,
            reward: config.reward.clone(),
            composite_loads,
            initial_limits: config.initial_limits,
            initial_limit_violations: violations,
        };
        let n_act = info.action_size;
        Ok(FidvrEnv {
            config: config.clone(),
            points,
            active: 0,
            scenario: None,
            remaining: vec![1.0; n_act],
            obs: vec![0.0; info.observation_size],
            shed_fraction: vec![0.0; n_act],
            steps_taken: 0,
            finished: true,
            full_length: false,
            copied_steps: 0,
            scheduled_entries: 0,
            info,
        })
    }

    /// Names, sizes and parameters.
    pub fn info(&self) -> &EnvInfo {
        &self.info
    }

    /// The config.
    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    /// The simulator of the running episode (for recording trajectories).
    pub fn simulator(&self) -> &Simulator {
        &self.points[self.active].sim
    }

    /// Advances the running episode's simulation by one integration step without the
    /// environment's bookkeeping (no action, reward or episode end): for benchmarks and for
    /// running a scenario past the failure rule.
    ///
    /// # Errors
    /// As [`Simulator::step`].
    pub fn step_simulation_only(&mut self) -> Result<(), DynamicError> {
        self.points[self.active].sim.step()
    }

    /// Full-length mode: every episode runs `episode_s` (unless the simulation diverges); a
    /// failure or stop rule that fires is reported in [`StepInfo::end`] (and a firing failure
    /// rule still gives that step the failure reward) but does not end the episode. The
    /// reference semantics are the prefix up to the first such step; [`EpisodeJudge`] reads
    /// both from one run.
    pub fn set_full_length(&mut self, on: bool) {
        self.full_length = on;
    }

    /// Whether full-length mode is on.
    pub fn full_length(&self) -> bool {
        self.full_length
    }

    /// Saves the running episode (simulation and the environment's own bookkeeping) into
    /// `snap`; allocation-free once `snap` has held a snapshot of this environment.
    pub fn save(&self, snap: &mut EnvSnapshot) {
        self.points[self.active].sim.save(&mut snap.sim);
        snap.active = self.active;
        match (&mut snap.scenario, &self.scenario) {
            (Some(d), Some(s)) => d.clone_from(s),
            (d, s) => d.clone_from(s),
        }
        snap.remaining.clone_from(&self.remaining);
        snap.obs.clone_from(&self.obs);
        snap.steps_taken = self.steps_taken;
        snap.finished = self.finished;
    }

    /// A new snapshot of the running episode.
    pub fn snapshot(&self) -> EnvSnapshot {
        let mut s = EnvSnapshot::default();
        self.save(&mut s);
        s
    }

    /// Returns to a snapshot of this environment: the same actions from here give the same
    /// observations and rewards, bit for bit, as they did from the moment it was taken. No
    /// symbolic work: states are copied, and the network is refactored numerically only if an
    /// event (a fault clearing, say) happened in between.
    ///
    /// # Errors
    /// As [`Simulator::restore`].
    pub fn restore(&mut self, snap: &EnvSnapshot) -> Result<(), DynamicError> {
        self.active = snap.active;
        self.points[self.active].sim.restore(&snap.sim)?;
        match (&mut self.scenario, &snap.scenario) {
            (Some(d), Some(s)) => d.clone_from(s),
            (d, s) => d.clone_from(s),
        }
        self.remaining.copy_from_slice(&snap.remaining);
        self.obs.copy_from_slice(&snap.obs);
        self.steps_taken = snap.steps_taken;
        self.finished = snap.finished;
        Ok(())
    }

    /// The observation of the running episode's present state.
    pub fn observation(&self) -> &[f64] {
        &self.obs
    }

    /// The scenario of the running episode.
    pub fn scenario(&self) -> Option<&FaultScenario> {
        self.scenario.as_ref()
    }

    fn observe(&mut self) {
        observe_into(&self.points[self.active], &self.remaining, &mut self.obs);
    }

    fn clearing_time(&self) -> f64 {
        let s = self.scenario.as_ref().expect("an episode is running");
        s.fault_start_s + s.fault_duration_s
    }
}

fn observe_into(p: &Prepared, remaining: &[f64], obs: &mut [f64]) {
    let v = p.sim.voltages();
    let n_v = p.obs_index.len();
    for (o, &i) in obs[..n_v].iter_mut().zip(&p.obs_index) {
        *o = v[i].norm();
    }
    obs[n_v..].copy_from_slice(remaining);
}

fn solve(
    case: &Case,
    options: PowerFlowOptions,
) -> Result<(Network, crate::powerflow::PowerFlowSolution), String> {
    let net = Network::from_case(case, &NetworkOptions::default()).map_err(|e| e.to_string())?;
    let pf = PowerFlow::new(&net, options)
        .map_err(|e| e.to_string())?
        .solve();
    if !pf.converged {
        return Err(format!(
            "the power flow did not converge ({:?})",
            pf.failure
        ));
    }
    Ok((net, pf))
}

impl Environment for FidvrEnv {
    fn observation_size(&self) -> usize {
        self.info.observation_size
    }

    fn action_size(&self) -> usize {
        self.info.action_size
    }

    fn reset(&mut self, scenario: &FaultScenario) -> Result<Vec<f64>, EnvError> {
        let err = |message: String| EnvError::Scenario {
            id: scenario.id.clone(),
            message,
        };
        let k = self
            .points
            .iter()
            .position(|p| p.name == scenario.operating_point)
            .ok_or_else(|| {
                err(format!(
                    "operating point '{}' is not prepared by config '{}'",
                    scenario.operating_point, self.config.name
                ))
            })?;
        // The failure rule judges from `failure_delay_s` after clearing on: an episode that
        // ends first can never fail (nor, ending before clearing, earn any deficit).
        let clearing = scenario.fault_start_s + scenario.fault_duration_s;
        let judged = clearing + self.config.reward.failure_delay_s;
        if !(self.config.episode_s > judged + 1e-9) {
            return Err(err(format!(
                "episode_s = {} s ends before the failure rule can judge it: the fault clears at \
                 {clearing} s and reward.failure_delay_s is {} s, so episode_s must exceed \
                 {judged} s",
                self.config.episode_s, self.config.reward.failure_delay_s
            )));
        }
        let [r, x] = self.config.fault_impedance_pu;
        let sim = &mut self.points[k].sim;
        sim.reset().map_err(|e| err(e.to_string()))?;
        if let Some(bus) = scenario.fault_bus {
            sim.schedule(&Event::fault(
                bus,
                scenario.fault_start_s,
                scenario.fault_duration_s,
                r,
                x,
            ))
            .map_err(|e| err(e.to_string()))?;
        }
        self.active = k;
        self.scenario = Some(scenario.clone());
        self.remaining.iter_mut().for_each(|f| *f = 1.0);
        self.steps_taken = 0;
        self.finished = false;
        self.observe();
        Ok(self.obs.clone())
    }

    fn step(&mut self, action: &[f64]) -> Step {
        self.step_with(action, true, |_| {})
    }

    fn set_full_length(&mut self, on: bool) {
        // The inherent method of the same name.
        FidvrEnv::set_full_length(self, on);
    }
}

impl FidvrEnv {
    /// As [`Environment::step`], calling `observe` after every integration step (to record
    /// trajectories).
    ///
    /// # Panics
    /// After the episode ended, before a reset, or with an action of the wrong length.
    pub fn step_observed(&mut self, action: &[f64], observe: impl FnMut(&Simulator)) -> Step {
        // The observer sees every integration step, so none is copied.
        self.step_with(action, false, observe)
    }

    /// Control steps copied instead of simulated: from an operating point's pristine run (the
    /// steps before the fault, once an episode of the operating point has taken them) and
    /// from a scenario's run with nothing shed (its fault's step and the next two, for an
    /// episode that has shed nothing yet).
    pub fn copied_steps(&self) -> u64 {
        self.copied_steps
    }

    fn step_with(
        &mut self,
        action: &[f64],
        copy_pristine: bool,
        mut observe: impl FnMut(&Simulator),
    ) -> Step {
        assert!(
            !self.finished,
            "step after the episode ended (or before reset)"
        );
        assert_eq!(action.len(), self.info.action_size, "action length");
        let cfg = &self.config;
        let rw = &cfg.reward;
        let t0 = self.points[self.active].sim.time();
        let fault_start = self.scenario.as_ref().expect("reset").fault_start_s;
        let pre_fault = t0 < fault_start - 1e-9;
        let n_act = self.info.action_size;
        let mut shed_fraction = std::mem::take(&mut self.shed_fraction);
        shed_fraction.iter_mut().for_each(|f| *f = 0.0);
        let mut invalid = 0usize;
        let mut asked_pre_fault = false;
        {
            let p = &mut self.points[self.active];
            for j in 0..n_act {
                // A non-finite action sheds nothing and counts as invalid.
                let a = action[j];
                let mut requested = if a.is_finite() {
                    cfg.action.max_shed_fraction * (1.0 - a.clamp(-1.0, 1.0)) / 2.0
                } else {
                    invalid += 1;
                    0.0
                };
                if pre_fault {
                    if requested > 1e-4 {
                        asked_pre_fault = true;
                    }
                    requested = 0.0;
                }
                let actual = requested.min(self.remaining[j]);
                if requested > 1e-4 && actual < 1e-8 {
                    invalid += 1;
                }
                if actual > 0.0 {
                    self.remaining[j] = (self.remaining[j] - actual).max(0.0);
                    p.sim
                        .set_load_fraction(p.action_index[j], self.remaining[j]);
                    shed_fraction[j] = actual;
                }
            }
        }
        let target = t0 + cfg.control_step_s;
        let mut diverged = None;
        let unconverged_before = self.points[self.active]
            .sim
            .stats()
            .unconverged_network_solutions;
        {
            let p = &mut self.points[self.active];
            let id = self.scenario.as_ref().expect("reset").id.as_str();
            let k = self.steps_taken;
            let copied = if copy_pristine {
                p.copy_step(id, k, t0)
            } else {
                Ok(false)
            };
            match copied {
                Ok(true) => self.copied_steps += 1,
                Err(e) => diverged = Some(e),
                Ok(false) => {
                    let sim = &mut p.sim;
                    while sim.time() < target - 1e-9 {
                        if let Err(e) = sim.step() {
                            diverged = Some(e.to_string());
                            break;
                        }
                        observe(sim);
                    }
                    if diverged.is_none() {
                        p.keep_step(id, k, t0, &mut self.scheduled_entries);
                    }
                }
            }
        }
        self.steps_taken += 1;
        let p = &self.points[self.active];
        let t = p.sim.time();
        let tc = self.clearing_time();
        let unconverged_network_solutions =
            p.sim.stats().unconverged_network_solutions - unconverged_before;
        let shed_mw: Vec<f64> = shed_fraction
            .iter()
            .zip(&p.p0_pu)
            .map(|(f, p0)| f * p0 * 100.0)
            .collect();
        let remaining_load_mw = self
            .remaining
            .iter()
            .zip(&p.p0_pu)
            .map(|(f, p0)| f * p0 * 100.0)
            .sum();
        let shed_pu: f64 = shed_fraction
            .iter()
            .zip(&p.p0_pu)
            .map(|(f, p0)| f * p0)
            .sum();
        self.shed_fraction = shed_fraction;
        if let Some(what) = diverged {
            self.finished = true;
            // The voltages of a diverged network mean nothing: observe the last state anyway
            // (finite where possible) so the caller gets a vector of the right size.
            observe_into(p, &self.remaining, &mut self.obs);
            for o in &mut self.obs {
                if !o.is_finite() {
                    *o = 0.0;
                }
            }
            return Step {
                obs: self.obs.clone(),
                reward: rw.failure_reward,
                done: true,
                info: StepInfo {
                    time_s: t,
                    remaining_load_mw,
                    shed_mw,
                    invalid_actions: invalid,
                    failed: true,
                    diverged: Some(what),
                    unconverged_network_solutions,
                    end: Some(EpisodeEnd::Diverged),
                },
            };
        }
        observe_into(p, &self.remaining, &mut self.obs);
        let n_v = p.obs_index.len();
        let volts = &self.obs[..n_v];
        let deficit: f64 = match rw.level(t - tc) {
            Some(level) => volts.iter().map(|&v| (v - level).min(0.0)).sum(),
            None => 0.0,
        };
        let mut reward = if asked_pre_fault {
            rw.voltage_weight * deficit
                - rw.pre_fault_penalty
                - rw.invalid_action_penalty * invalid as f64
        } else {
            rw.voltage_weight * deficit
                - rw.shed_weight * shed_pu
                - rw.invalid_action_penalty * invalid as f64
        };
        let lowest = volts.iter().copied().fold(f64::INFINITY, f64::min);
        let mut end = None;
        let mut failed = false;
        if t > tc + rw.failure_delay_s + 1e-9 && lowest < rw.failure_level_pu {
            reward = rw.failure_reward;
            failed = true;
            end = Some(EpisodeEnd::Failed);
        } else if t > tc + rw.stop_delay_s + 1e-9 && lowest < rw.stop_level_pu {
            end = Some(EpisodeEnd::Stopped);
        }
        let time_up = self.steps_taken >= self.info.steps_per_episode;
        if time_up && end.is_none() {
            end = Some(EpisodeEnd::TimeUp);
        }
        let done = if self.full_length {
            time_up
        } else {
            end.is_some()
        };
        self.finished = done;
        Step {
            obs: self.obs.clone(),
            reward,
            done,
            info: StepInfo {
                time_s: t,
                remaining_load_mw,
                shed_mw,
                invalid_actions: invalid,
                failed,
                diverged: None,
                unconverged_network_solutions,
                end,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one_point() -> EnvConfig {
        let mut c = EnvConfig::builtin("rlgc").unwrap();
        c.operating_points = vec!["pf1".into()];
        c
    }

    #[test]
    fn inline_texts_build_the_environment_of_the_files_without_opening_them() {
        let dir = std::env::temp_dir().join(format!("fidvr-inline-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (raw, dyr) = (dir.join("case.raw"), dir.join("case.dyr"));
        std::fs::write(&raw, DEFAULT_RAW).unwrap();
        std::fs::write(&dyr, DEFAULT_DYR).unwrap();
        let mut files = one_point();
        files.raw = Some(raw.clone());
        files.dyr = Some(dyr.clone());
        assert_eq!(
            files.unread_case_files(),
            vec![("raw", raw.as_path()), ("dyr", dyr.as_path())]
        );
        // Without the texts, the file-free constructor refuses and names the field.
        let e = FidvrEnv::from_inline(&files).unwrap_err().to_string();
        assert!(e.contains("field `raw`"), "{e}");
        let from_files = FidvrEnv::new(&files).unwrap().info().case_digest.clone();
        let mut inline = files.clone();
        inline
            .inline_case_files(|_, p| std::fs::read_to_string(p))
            .unwrap();
        assert!(inline.unread_case_files().is_empty());
        // The paths are names now: once the files are gone, the texts still build it.
        std::fs::remove_dir_all(&dir).unwrap();
        let env = FidvrEnv::from_inline(&inline).unwrap();
        assert_eq!(env.info().case_digest, from_files);
        assert_eq!(from_files, case_digest(DEFAULT_RAW, DEFAULT_DYR));
        // The embedded defaults need no file either.
        assert_eq!(
            FidvrEnv::from_inline(&one_point())
                .unwrap()
                .info()
                .case_digest,
            from_files
        );
    }

    #[test]
    fn an_observation_scope_that_selects_no_bus_is_refused() {
        let mut c = one_point();
        c.observation.zones = vec![99];
        let e = FidvrEnv::new(&c).unwrap_err().to_string();
        assert!(
            e.contains("no bus qualifies as observed") && e.contains("[99]"),
            "{e}"
        );
        // 1000 kV: no bus of the 300-bus case (the highest is 345 kV).
        let mut c = one_point();
        c.observation.min_base_kv = 1000.0;
        let e = FidvrEnv::new(&c).unwrap_err().to_string();
        assert!(e.contains("at or above 1000 kV"), "{e}");
    }

    #[test]
    fn an_episode_that_ends_before_the_failure_rule_judges_is_refused_at_reset() {
        let mut c = one_point();
        // 0.5 s with a training fault clearing at 1.1 s; a delay short enough to pass the
        // config's own check.
        c.episode_s = 0.5;
        c.reward.failure_delay_s = 0.2;
        c.reward.stop_delay_s = 0.2;
        let mut env = FidvrEnv::new(&c).unwrap();
        let s = crate::scenario::FaultScenario::by_id("train/pf1/bus3").unwrap();
        let e = env.reset(&s).unwrap_err().to_string();
        assert!(
            e.starts_with("scenario train/pf1/bus3: episode_s = 0.5 s")
                && e.contains("clears at 1.1 s")
                && e.contains("failure_delay_s is 0.2 s"),
            "{e}"
        );
        // Long enough: it runs.
        c.episode_s = 1.4;
        let mut env = FidvrEnv::new(&c).unwrap();
        env.reset(&s).unwrap();
        // The shipped config's 10 s covers clearing (1.1 s) plus its 5 s delay.
        let mut env = FidvrEnv::new(&one_point()).unwrap();
        env.reset(&s).unwrap();
    }

    #[test]
    fn a_dynamics_error_prints_its_cause_once() {
        let e = EnvError::Dynamics {
            op: "pf1".into(),
            cause: Box::new(DynamicError::Event {
                t: 1.0,
                message: "X".into(),
            }),
        };
        assert_eq!(e.to_string(), "operating point pf1: event at t = 1 s: X");
        // A chain printer (anyhow's `{:#}`) walks `source()`: nothing more to show.
        assert!(std::error::Error::source(&e).is_none());
    }

    #[test]
    fn an_inline_text_over_the_limit_is_refused_by_field() {
        let mut c = one_point();
        c.dyr_text = Some("x".repeat(MAX_CASE_TEXT_BYTES + 1));
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("field `dyr_text`"), "{e}");
        c.dyr_text = Some(DEFAULT_DYR.into());
        c.validate().unwrap();
    }
}
