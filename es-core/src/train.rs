//! The local trainer: the paper's training loop on the local cores, for any environment
//! behind `sim_core::env::Environment`.
//!
//! One iteration (Algorithm 3 for the meta methods):
//! 1. sample `scenarios_per_direction` training scenarios (seeded by job seed and iteration);
//! 2. every `mso.inner_iterations` iterations (meta methods), re-optimize every training
//!    scenario's latent for the current policy (CMA-ES over the latent, weights frozen);
//! 3. for every direction and sign, roll the perturbed policy out on every sampled scenario
//!    (with its latent) and average: the `(r+, r-)` pairs;
//! 4. `tell` the optimizer; merge the rollouts' observation statistics in task order and freeze
//!    the new normalization for the next iteration;
//! 5. every `eval_every` iterations, evaluate the current policy on every training scenario.
//!
//! Rollouts run on `threads` worker threads, each with its own environment; results are stored
//! by task index and reduced in that order, so the parameters are the same bits whatever the
//! number of threads.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use serde::{Deserialize, Serialize};
use sim_core::env::{EnvError, Environment};
use sim_core::scenario::FaultScenario;

use crate::cmaes::Cmaes;
use crate::mask::MaskKind;
use crate::mso::{search_stream, LatentTable, MsoConfig};
use crate::noise::{self, Domain};
use crate::normalizer::{Normalizer, RunningStat};
use crate::optimizer::{Method, Optimizer, OptimizerConfig, TellReport};
use crate::policy::{LstmPolicy, PolicyShape};
use crate::work::{RolloutSettings, RolloutTask, TaskOutcome, TaskRunner, VersionContext};

/// The training methods of the paper's comparison.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TrainMethod {
    /// ARS V2-t (the baseline).
    Ars,
    /// Guided ES.
    GuidedEs,
    /// Guided meta ES (MSO latents).
    GuidedMetaEs,
    /// Guided meta ES with the fixed action mask.
    GuidedMetaEsMask,
    /// Guided meta ES with the trainable action mask.
    GuidedMetaEsTam,
}

impl TrainMethod {
    /// The optimizer behind it.
    pub fn optimizer(self) -> Method {
        match self {
            TrainMethod::Ars => Method::Ars,
            TrainMethod::GuidedEs => Method::GuidedEs,
            _ => Method::GuidedMetaEs,
        }
    }

    /// The mask.
    pub fn mask(self) -> MaskKind {
        match self {
            TrainMethod::GuidedMetaEsMask => MaskKind::Fixed,
            TrainMethod::GuidedMetaEsTam => MaskKind::Trainable,
            _ => MaskKind::None,
        }
    }

    /// Whether it uses MSO latents.
    pub fn meta(self) -> bool {
        matches!(
            self,
            TrainMethod::GuidedMetaEs
                | TrainMethod::GuidedMetaEsMask
                | TrainMethod::GuidedMetaEsTam
        )
    }
}

/// How the policy starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PolicyInit {
    /// All parameters zero (ARS's choice): every action is 0, shedding half the maximum.
    Zeros,
    /// Zero weights, action biases at +3: starts from shedding (almost) nothing.
    NoShedding,
}

/// Policy sizes and start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyConfig {
    /// LSTM size.
    pub lstm: usize,
    /// Fully connected size.
    pub fc: usize,
    /// Start.
    pub init: PolicyInit,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        PolicyConfig {
            lstm: 32,
            fc: 32,
            init: PolicyInit::Zeros,
        }
    }
}

/// A training run's settings (the TOML of `fidvr train --config`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Method.
    pub method: TrainMethod,
    /// Iterations.
    pub iterations: u64,
    /// Training scenarios rolled out per direction and sign (m); the paper's reference code
    /// used 12.
    pub scenarios_per_direction: usize,
    /// Control steps per rollout (the reference: 90; 0: to the end).
    #[serde(default)]
    pub rollout_length: usize,
    /// Replace each perturbation rollout's reward by its centered rank among the rollouts of
    /// the same scenario in the iteration (in `[-0.5, 0.5]`) before the per-direction means:
    /// the -10000 failure penalty then counts as one rank, not as most of the variance, and
    /// scenarios of different difficulty weigh alike (see results/learning-diagnosis).
    #[serde(default)]
    pub scenario_ranks: bool,
    /// Evaluate the current policy on every training scenario every this many iterations.
    #[serde(default = "default_every")]
    pub eval_every: u64,
    /// Checkpoint every this many iterations.
    #[serde(default = "default_every")]
    pub checkpoint_every: u64,
    /// Policy.
    #[serde(default)]
    pub policy: PolicyConfig,
    /// Optimizer (its `method` is set from `method`).
    #[serde(default)]
    pub optimizer: OptimizerConfig,
    /// MSO (meta methods).
    #[serde(default)]
    pub mso: MsoConfig,
    /// The job's environment (a built-in config name or a table). Carried so that one file is
    /// both a training config and a job spec (`proto::job` interprets it); the trainer never
    /// reads it, and a job spec clears it once resolved.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub environment: Option<toml::Value>,
    /// The job's scenario set name, carried likewise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scenarios: Option<String>,
}

fn default_every() -> u64 {
    10
}

/// A config that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("training config field `{field}`: {message}")]
pub struct TrainConfigError {
    /// Field.
    pub field: String,
    /// Expected.
    pub message: String,
}

impl TrainConfig {
    /// Parses and validates TOML.
    ///
    /// # Errors
    /// Bad TOML (with its line) or a value out of range (by field).
    pub fn from_toml(text: &str) -> Result<TrainConfig, TrainConfigError> {
        let mut c: TrainConfig = toml::from_str(text).map_err(|e| TrainConfigError {
            field: "(file)".into(),
            message: e.to_string(),
        })?;
        c.optimizer.method = c.method.optimizer();
        c.validate()?;
        Ok(c)
    }

    /// Checks every value.
    ///
    /// # Errors
    /// The first field out of range.
    pub fn validate(&self) -> Result<(), TrainConfigError> {
        let bad = |field: &str, message: String| {
            Err(TrainConfigError {
                field: field.into(),
                message,
            })
        };
        if self.iterations == 0 {
            return bad("iterations", "at least 1".into());
        }
        if self.scenarios_per_direction == 0 {
            return bad("scenarios_per_direction", "at least 1".into());
        }
        if self.eval_every == 0 || self.checkpoint_every == 0 {
            return bad("eval_every / checkpoint_every", "at least 1".into());
        }
        if self.policy.lstm == 0 || self.policy.fc == 0 {
            return bad("policy.lstm / policy.fc", "at least 1".into());
        }
        if self.method.meta() && (self.mso.latent_dim == 0 || self.mso.inner_iterations == 0) {
            return bad(
                "mso.latent_dim / mso.inner_iterations",
                "at least 1 for a meta method".into(),
            );
        }
        if self.mso.evaluations == 0 {
            return bad("mso.evaluations", "at least 1".into());
        }
        if let Err((field, message)) = self.mso.check_search() {
            return bad(&format!("mso.{field}"), message);
        }
        // Upper bounds: far beyond the paper's settings, low enough that no accepted config
        // makes a coordinator or worker allocate without limit.
        let o = &self.optimizer;
        let limits: [(&str, u64, u64); 11] = [
            ("iterations", self.iterations, limits::ITERATIONS),
            (
                "scenarios_per_direction",
                self.scenarios_per_direction as u64,
                limits::SCENARIOS_PER_DIRECTION,
            ),
            (
                "rollout_length",
                self.rollout_length as u64,
                limits::ROLLOUT_LENGTH,
            ),
            ("eval_every", self.eval_every, limits::ITERATIONS),
            (
                "checkpoint_every",
                self.checkpoint_every,
                limits::ITERATIONS,
            ),
            ("policy.lstm", self.policy.lstm as u64, limits::HIDDEN),
            ("policy.fc", self.policy.fc as u64, limits::HIDDEN),
            (
                "mso.latent_dim",
                self.mso.latent_dim as u64,
                limits::LATENT_DIM,
            ),
            (
                "mso.evaluations",
                self.mso.evaluations as u64,
                limits::MSO_EVALUATIONS,
            ),
            (
                "optimizer.directions",
                u64::from(o.directions),
                limits::DIRECTIONS,
            ),
            ("optimizer.subspace", o.subspace as u64, limits::SUBSPACE),
        ];
        for (field, value, max) in limits {
            if value > max {
                return bad(field, format!("at most {max}, got {value}"));
            }
        }
        let tasks = 2 * u64::from(o.directions) * self.scenarios_per_direction as u64;
        if tasks > limits::TASKS_PER_BATCH {
            return bad(
                "optimizer.directions",
                format!(
                    "2 x directions x scenarios_per_direction = {tasks} rollouts per iteration, at \
                     most {}",
                    limits::TASKS_PER_BATCH
                ),
            );
        }
        self.optimizer.validate().map_err(|e| TrainConfigError {
            field: format!("optimizer.{}", e.field),
            message: e.message,
        })
    }

    /// About how many bytes a coordinator holds for a job with this config on an environment
    /// of `observation` values, `actions` actions and `scenarios` training scenarios: the
    /// parameters with the guided subspace, counted in every copy that lives at once (the
    /// trainer's, the last closed iteration's, four published versions, a version being sent,
    /// the checkpoint's JSON at about 24 bytes a number), the largest batch's tasks and
    /// results, and the MSO searches. An estimate to refuse what cannot fit, not an account.
    pub fn memory_estimate(&self, observation: usize, actions: usize, scenarios: usize) -> u64 {
        let p = self.policy_shape(observation, actions).n_params() as u64;
        let k = self.guided_vectors() as u64;
        // The subspace keeps its gradients and an orthonormal basis of them.
        let rows = 1 + 2 * k;
        let parameters = p.saturating_mul(rows).saturating_mul(8 * 8 + 24);
        let latent = self.latent_dim() as u64;
        let scenarios = scenarios as u64;
        let rollouts =
            2 * u64::from(self.optimizer.directions) * self.scenarios_per_direction as u64;
        let searches = if self.method.meta() {
            scenarios * self.mso.evaluations as u64
        } else {
            0
        };
        // A task, its result and the observation statistics a result may carry.
        let per_task = 256 + 16 * latent + 16 * observation as u64;
        let tasks = rollouts
            .max(searches)
            .max(scenarios)
            .saturating_mul(per_task);
        // CMA-ES per scenario: mean, covariance, eigenvectors, a generation's samples.
        let mso = scenarios
            .saturating_mul(8 * (3 * latent * latent + (self.mso.evaluations as u64 + 4) * latent));
        parameters.saturating_add(tasks).saturating_add(mso)
    }

    /// The fields that drive [`TrainConfig::memory_estimate`], for messages.
    pub fn memory_driver(&self) -> &'static str {
        "policy.lstm / policy.fc / optimizer.subspace / optimizer.directions / \
         scenarios_per_direction / mso.latent_dim"
    }

    /// The policy shape for an environment with these observation and action sizes.
    pub fn policy_shape(&self, observation: usize, actions: usize) -> PolicyShape {
        PolicyShape {
            observation,
            latent: self.latent_dim(),
            lstm: self.policy.lstm,
            fc: self.policy.fc,
            actions,
            criteria: if self.method.mask() == MaskKind::Trainable {
                5
            } else {
                0
            },
        }
    }

    /// What every rollout of this run shares.
    pub fn rollout_settings(&self, action_voltage_index: Vec<usize>) -> RolloutSettings {
        RolloutSettings {
            mask: self.method.mask(),
            max_steps: self.rollout_length,
            action_voltage_index,
        }
    }

    /// Vectors of the guided subspace in force: `optimizer.subspace` for the guided methods,
    /// 0 for ES and ARS (which keep and send no basis whatever `optimizer.subspace` says).
    pub fn guided_vectors(&self) -> usize {
        match self.method.optimizer() {
            Method::GuidedEs | Method::GuidedMetaEs => self.optimizer.subspace,
            Method::Es | Method::Ars => 0,
        }
    }

    /// Latent length in force (0 for the non-meta methods).
    pub fn latent_dim(&self) -> usize {
        if self.method.meta() {
            self.mso.latent_dim
        } else {
            0
        }
    }
}

/// The largest values a training config may hold ([`TrainConfig::validate`]).
pub mod limits {
    /// Iterations (and `eval_every`, `checkpoint_every`).
    pub const ITERATIONS: u64 = 1_000_000;
    /// Scenarios per direction and sign.
    pub const SCENARIOS_PER_DIRECTION: u64 = 10_000;
    /// Control steps per rollout.
    pub const ROLLOUT_LENGTH: u64 = 1_000_000;
    /// LSTM and FC widths.
    pub const HIDDEN: u64 = 1024;
    /// MSO latent length.
    pub const LATENT_DIM: u64 = 256;
    /// MSO rollouts per scenario and generation.
    pub const MSO_EVALUATIONS: u64 = 4096;
    /// Directions per iteration.
    pub const DIRECTIONS: u64 = 65_536;
    /// Guided subspace size.
    pub const SUBSPACE: u64 = 1024;
    /// Rollouts per iteration (`2 x directions x scenarios_per_direction`).
    pub const TASKS_PER_BATCH: u64 = 1_000_000;
}

/// One line of `metrics.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IterationMetrics {
    /// Iteration (1-based: iterations completed).
    pub iteration: u64,
    /// Mean, max and min of the `2N` direction rewards (each a mean over its scenarios), as
    /// the environment scored them: before any shaping (`scenario_ranks`, normalization),
    /// which `update` reports.
    pub mean_reward: f64,
    /// Max.
    pub max_reward: f64,
    /// Min.
    pub min_reward: f64,
    /// Mean reward of the current policy over the training scenarios (evaluation
    /// iterations only).
    pub eval_reward: Option<f64>,
    /// Failed training scenarios of the current policy (evaluation iterations only).
    pub eval_failed: Option<usize>,
    /// Episodes run so far (all rollouts, latent searches and evaluations included).
    pub episodes: u64,
    /// Control steps of those episodes (the simulation work: episodes end at different
    /// times, so throughput is compared in steps).
    #[serde(default)]
    pub control_steps: u64,
    /// Wall time so far, s.
    pub wall_s: f64,
    /// The optimizer's report.
    pub update: TellReport,
}

/// What a checkpoint holds: everything to continue on the same bits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// The run's config.
    pub config: TrainConfig,
    /// Optimizer state (parameters included).
    pub optimizer: Optimizer,
    /// Observation statistics so far.
    pub stats: RunningStat,
    /// Latents.
    pub latents: LatentTable,
    /// Episodes so far.
    pub episodes: u64,
    /// Their control steps.
    #[serde(default)]
    pub control_steps: u64,
    /// The environment the run trains for (absent in checkpoints written before it was
    /// recorded, and in runs that never named one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub environment: Option<EnvIdentity>,
}

/// A trained policy: what evaluation and deployment need.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainedPolicy {
    /// Shape.
    pub shape: PolicyShape,
    /// Parameters.
    pub params: Vec<f64>,
    /// Observation normalization.
    pub normalizer: Normalizer,
    /// Mask.
    pub mask: MaskKind,
    /// Training scenarios' latents.
    pub latents: LatentTable,
    /// How it was trained (absent in files written before it was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provenance: Option<Provenance>,
}

/// Where a trained policy comes from: enough to rerun its training and to refuse using it on
/// an environment it was not trained for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// Method.
    pub method: TrainMethod,
    /// The optimizer's seed.
    pub seed: u64,
    /// Iterations completed when the policy was taken.
    pub iteration: u64,
    /// The environment config's name (`EnvInfo::config`).
    pub environment: String,
    /// SHA-256 of the case files the environment was built from (`EnvInfo::case_digest`).
    pub case_digest: String,
    /// The environment config's settings that shape an episode (`EnvInfo::settings`) as TOML
    /// text, which keeps integers, infinities and NaN exact where JSON would not; absent in
    /// files written before they were recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub environment_settings: Option<String>,
    /// The fidvr version that trained it.
    pub fidvr_version: String,
    /// The whole training config.
    pub training: TrainConfig,
}

/// The environment a run trains for, as checkpoints record it: resuming under another
/// environment is refused rather than continued on a grid or settings the run did not start
/// with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvIdentity {
    /// The environment config's name (`EnvInfo::config`).
    pub environment: String,
    /// SHA-256 of the case files (`EnvInfo::case_digest`).
    pub case_digest: String,
    /// The settings that shape an episode (`EnvInfo::settings`) as TOML text; `None`: not
    /// recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub settings: Option<String>,
}

impl EnvIdentity {
    /// The identity of a config name, case digest and episode settings table.
    pub fn new(environment: &str, case_digest: &str, settings: &toml::Table) -> EnvIdentity {
        EnvIdentity {
            environment: environment.to_string(),
            case_digest: case_digest.to_string(),
            // A table of plain values always writes (`None` would leave it unchecked).
            settings: toml::to_string(settings).ok(),
        }
    }

    /// Checks this identity against an environment's; `what` starts the message ("it was
    /// trained").
    ///
    /// # Errors
    /// The first of name, case digest and settings that differs, with both values.
    pub fn check(
        &self,
        what: &str,
        environment: &str,
        case_digest: &str,
        settings: &toml::Table,
    ) -> Result<(), String> {
        if self.environment != environment {
            return Err(format!(
                "{what} for the environment config '{}', not '{environment}'",
                self.environment
            ));
        }
        if self.case_digest != case_digest {
            return Err(format!(
                "{what} on other case files (digest {}, this environment's is {case_digest})",
                short(&self.case_digest)
            ));
        }
        if let Some(text) = &self.settings {
            let recorded: toml::Table = toml::from_str(text).map_err(|e| {
                format!("{what} under environment settings that no longer read ({e})")
            })?;
            let differ = sim_core::env::config::settings_differences(&recorded, settings, 4);
            if !differ.is_empty() {
                return Err(format!(
                    "{what} under other settings of the environment '{environment}' (recorded \
                     value, then this environment's): {}",
                    differ.join("; ")
                ));
            }
        }
        Ok(())
    }
}

impl TrainedPolicy {
    /// Checks that the policy was trained for this environment: the environment config's
    /// name, the case files' digest and the settings that shape an episode. A policy without
    /// provenance (an older file) passes: there is nothing to check it against.
    ///
    /// # Errors
    /// The first of the three that differs, with both values (the settings by field).
    pub fn check_environment(
        &self,
        environment: &str,
        case_digest: &str,
        settings: &toml::Table,
    ) -> Result<(), String> {
        let Some(p) = &self.provenance else {
            return Ok(());
        };
        EnvIdentity {
            environment: p.environment.clone(),
            case_digest: p.case_digest.clone(),
            settings: p.environment_settings.clone(),
        }
        .check("it was trained", environment, case_digest, settings)
    }

    /// Checks that the parts fit the shape (a file edited by hand, or written for another
    /// shape, is refused here rather than failing deep inside a policy step).
    ///
    /// # Errors
    /// The first part whose size does not match, or a non-finite parameter.
    pub fn check(&self) -> Result<(), String> {
        let s = &self.shape;
        let want = s.n_params();
        if self.params.len() != want {
            return Err(format!(
                "{} parameters for a policy of shape {s:?}, which has {want}",
                self.params.len()
            ));
        }
        if let Some(k) = self.params.iter().position(|p| !p.is_finite()) {
            return Err(format!("parameter {k} is not finite ({})", self.params[k]));
        }
        let n = &self.normalizer;
        if n.mean.len() != s.observation || n.inv_std.len() != s.observation {
            return Err(format!(
                "the observation normalization has {} means and {} scales for {} observations",
                n.mean.len(),
                n.inv_std.len(),
                s.observation
            ));
        }
        if self.latents.dim != s.latent {
            return Err(format!(
                "latents of length {} for a policy with a latent input of {}",
                self.latents.dim, s.latent
            ));
        }
        if let Some((id, l)) = self
            .latents
            .latents
            .iter()
            .find(|(_, l)| l.len() != s.latent)
        {
            return Err(format!(
                "the latent of {id} has {} values, not {}",
                l.len(),
                s.latent
            ));
        }
        let needed = crate::mask::FIXED_CRITERION.len();
        if self.mask == MaskKind::Trainable && s.criteria < needed {
            return Err(format!(
                "a trainable mask reads {needed} criterion outputs, the shape has {}",
                s.criteria
            ));
        }
        Ok(())
    }
}

/// What a completed batch reports.
#[derive(Debug, Clone, PartialEq)]
pub enum Progress {
    /// The starting policy evaluated on every training scenario (before iteration 1).
    Start {
        /// Mean reward.
        eval_reward: f64,
        /// Failed scenarios.
        eval_failed: usize,
        /// Episodes so far.
        episodes: u64,
    },
    /// An iteration closed.
    Iteration(IterationMetrics),
}

/// A batch of rollouts to run, all against one parameter version.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    /// The parameter version (see [`Trainer::context`]).
    pub version: u64,
    /// The tasks; outcomes come back in this order.
    pub tasks: Vec<RolloutTask>,
}

/// A batch that cannot be taken.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BatchError {
    /// No batch is out.
    #[error("no batch is outstanding")]
    NoBatch,
    /// The wrong number of outcomes.
    #[error("{got} outcomes for a batch of {expected} tasks")]
    Count {
        /// Outcomes given.
        got: usize,
        /// Tasks in the batch.
        expected: usize,
    },
}

/// Where the trainer is within an iteration. Nothing here is checkpointed: a checkpoint is
/// taken between iterations, and an interrupted iteration is run again from its start (it is
/// a pure function of the checkpoint, so the bits do not change).
#[derive(Debug, Clone)]
enum Phase {
    /// Evaluate the starting policy.
    StartEvaluation,
    /// Between iterations.
    Idle,
    /// MSO: one CMA-ES per training scenario, all advanced one generation per batch.
    Latents {
        chosen: Vec<usize>,
        searches: Vec<Cmaes>,
        /// Generations told so far and in all.
        generation: usize,
        generations: usize,
        /// The raw (unclipped) candidates of the outstanding generation, per search.
        asked: Vec<Vec<Vec<f64>>>,
    },
    /// The perturbation rollouts, with the latents they use.
    Directions {
        chosen: Vec<usize>,
        latents: LatentTable,
    },
    /// The end-of-iteration evaluation of the updated policy.
    Evaluation { metrics: Box<IterationMetrics> },
}

/// The trainer: a state machine that hands out batches of rollouts and takes their outcomes.
/// It runs nothing itself; [`Trainer::step`] runs batches on local threads, the coordinator
/// leases them to workers. Either way the outcomes are reduced in task order, so the
/// parameters are the same bits whoever ran what.
#[derive(Debug)]
pub struct Trainer {
    /// State at the last closed iteration.
    pub checkpoint: Checkpoint,
    policy: LstmPolicy,
    scenarios: Vec<FaultScenario>,
    settings: RolloutSettings,
    threads: usize,
    phase: Phase,
    /// A batch is out and its outcomes are awaited.
    outstanding: Option<usize>,
    /// Episodes run in the open iteration (committed when it closes).
    open_episodes: u64,
    open_steps: u64,
    started: Instant,
}

/// The first 12 hex digits of a digest (enough to tell two apart in a message).
fn short(digest: &str) -> &str {
    digest.get(..12).unwrap_or(digest)
}

impl Trainer {
    /// A new run on `scenarios` for an environment with this observation and action size;
    /// `action_voltage_index` maps each action to its voltage in the observation. The first
    /// batch evaluates the starting policy.
    ///
    /// # Errors
    /// An invalid config.
    pub fn new(
        config: TrainConfig,
        observation: usize,
        actions: usize,
        action_voltage_index: Vec<usize>,
        scenarios: Vec<FaultScenario>,
        threads: usize,
    ) -> Result<Trainer, TrainConfigError> {
        let mut config = config;
        config.optimizer.method = config.method.optimizer();
        config.validate()?;
        if action_voltage_index.len() != actions
            || action_voltage_index.iter().any(|&i| i >= observation)
        {
            return Err(TrainConfigError {
                field: "environment".into(),
                message: "every action needs its voltage in the observation".into(),
            });
        }
        if scenarios.is_empty() {
            return Err(TrainConfigError {
                field: "scenarios".into(),
                message: "at least one training scenario".into(),
            });
        }
        let shape = config.policy_shape(observation, actions);
        let policy = LstmPolicy::new(shape);
        let mut params = vec![0.0; shape.n_params()];
        if config.policy.init == PolicyInit::NoShedding {
            params[policy.action_bias_range()]
                .iter_mut()
                .for_each(|b| *b = 3.0);
        }
        let optimizer =
            Optimizer::new(config.optimizer.clone(), params).map_err(|e| TrainConfigError {
                field: format!("optimizer.{}", e.field),
                message: e.message,
            })?;
        let latents =
            LatentTable::new(config.latent_dim(), scenarios.iter().map(|s| s.id.as_str()));
        Ok(Trainer {
            settings: config.rollout_settings(action_voltage_index),
            checkpoint: Checkpoint {
                config,
                optimizer,
                stats: RunningStat::new(observation),
                latents,
                episodes: 0,
                control_steps: 0,
                environment: None,
            },
            policy,
            scenarios,
            threads: threads.max(1),
            phase: Phase::StartEvaluation,
            outstanding: None,
            open_episodes: 0,
            open_steps: 0,
            started: Instant::now(),
        })
    }

    /// Continues from a checkpoint (the next batch opens the next iteration).
    ///
    /// # Errors
    /// A checkpoint that does not fit this environment.
    pub fn resume(
        checkpoint: Checkpoint,
        observation: usize,
        actions: usize,
        action_voltage_index: Vec<usize>,
        scenarios: Vec<FaultScenario>,
        threads: usize,
    ) -> Result<Trainer, TrainConfigError> {
        let mut t = Trainer::new(
            checkpoint.config.clone(),
            observation,
            actions,
            action_voltage_index,
            scenarios,
            threads,
        )?;
        Trainer::check_checkpoint(&checkpoint, observation, actions)?;
        Trainer::check_checkpoint_scenarios(&checkpoint, &t.scenarios)?;
        t.checkpoint = checkpoint;
        t.phase = Phase::Idle;
        Ok(t)
    }

    /// Whether a checkpoint was trained on these scenarios: its latent table has one entry
    /// per training scenario (for every method), and a run continued on another set would
    /// neither repeat the uninterrupted run nor have latents for its scenarios. A checkpoint
    /// with no entries records no set and is not checked.
    ///
    /// # Errors
    /// `checkpoint.latents` (`scenarios` in the message), naming a scenario on one side only.
    pub fn check_checkpoint_scenarios(
        checkpoint: &Checkpoint,
        scenarios: &[FaultScenario],
    ) -> Result<(), TrainConfigError> {
        let trained = &checkpoint.latents.latents;
        if trained.is_empty() {
            return Ok(());
        }
        let given: std::collections::BTreeSet<&str> =
            scenarios.iter().map(|s| s.id.as_str()).collect();
        let only_given = given.iter().find(|id| !trained.contains_key(**id));
        let only_trained = trained.keys().find(|id| !given.contains(id.as_str()));
        if only_given.is_none() && only_trained.is_none() {
            return Ok(());
        }
        let example = match (only_trained, only_given) {
            (Some(id), _) => format!("'{id}' is in the checkpoint's and not in the given set"),
            (None, Some(id)) => format!("'{id}' is in the given set and not in the checkpoint's"),
            (None, None) => unreachable!("checked above"),
        };
        Err(TrainConfigError {
            field: "checkpoint.latents".into(),
            message: format!(
                "trained on {} scenarios, not on the {} given ({example}): continue on the \
                 scenario set the run started with",
                trained.len(),
                given.len()
            ),
        })
    }

    /// Whether a checkpoint is one this trainer could have written for its own config and
    /// this environment: the optimizer's embedded config is the checkpoint's config (the one
    /// whose bounds were checked), and every vector has the length its config gives it.
    ///
    /// # Errors
    /// The first part that does not fit, by field (`checkpoint.optimizer.config`,
    /// `checkpoint.stats.m2`, ...).
    pub fn check_checkpoint(
        checkpoint: &Checkpoint,
        observation: usize,
        actions: usize,
    ) -> Result<(), TrainConfigError> {
        let bad = |field: &str, message: String| {
            Err(TrainConfigError {
                field: format!("checkpoint.{field}"),
                message,
            })
        };
        let config = &checkpoint.config;
        let optimizer = &checkpoint.optimizer;
        if *optimizer.config() != config.optimizer {
            return bad(
                "optimizer.config",
                "differs from the checkpoint's training config (optimizer)".into(),
            );
        }
        let n = config.policy_shape(observation, actions).n_params();
        let stats = &checkpoint.stats;
        let lengths = [
            ("optimizer.params", optimizer.params().len(), n),
            ("stats.mean", stats.mean.len(), observation),
            ("stats.m2", stats.m2.len(), observation),
            ("latents.dim", checkpoint.latents.dim, config.latent_dim()),
        ];
        for (field, got, want) in lengths {
            if got != want {
                return bad(
                    field,
                    format!("{got} values, this config and environment have {want}"),
                );
            }
        }
        let dim = config.latent_dim();
        if let Some((id, l)) = checkpoint
            .latents
            .latents
            .iter()
            .find(|(_, l)| l.len() != dim)
        {
            return bad(
                "latents",
                format!("the latent of '{id}' has {} values, not {dim}", l.len()),
            );
        }
        let subspace = optimizer.subspace();
        let k_max = match config.optimizer.method {
            Method::GuidedEs | Method::GuidedMetaEs => config.optimizer.subspace,
            Method::Es | Method::Ars => 0,
        };
        if subspace.k() > k_max || Some(subspace.basis().len()) != n.checked_mul(subspace.k()) {
            return bad(
                "optimizer.subspace",
                format!(
                    "a basis of {} values and {} vectors, for {n} parameters and at most \
                     {k_max} vectors",
                    subspace.basis().len(),
                    subspace.k()
                ),
            );
        }
        Ok(())
    }

    /// Records the environment being trained for (its config name, case digest and episode
    /// settings), so that trained policies and checkpoints carry it.
    pub fn set_environment(&mut self, config: &str, case_digest: &str, settings: &toml::Table) {
        self.checkpoint.environment = Some(EnvIdentity::new(config, case_digest, settings));
    }

    /// The policy as trained so far, with its provenance when the environment is known
    /// ([`Trainer::set_environment`], or the checkpoint it resumed from).
    pub fn trained_policy(&self) -> TrainedPolicy {
        let config = &self.checkpoint.config;
        TrainedPolicy {
            shape: self.policy.shape,
            params: self.checkpoint.optimizer.params().to_vec(),
            normalizer: self.checkpoint.stats.snapshot(),
            mask: config.method.mask(),
            latents: self.checkpoint.latents.clone(),
            provenance: self.checkpoint.environment.as_ref().map(|e| Provenance {
                method: config.method,
                seed: config.optimizer.seed,
                iteration: self.iteration(),
                environment: e.environment.clone(),
                case_digest: e.case_digest.clone(),
                environment_settings: e.settings.clone(),
                fidvr_version: env!("CARGO_PKG_VERSION").to_string(),
                training: config.clone(),
            }),
        }
    }

    /// Iterations completed.
    pub fn iteration(&self) -> u64 {
        self.checkpoint.optimizer.iteration()
    }

    /// The training scenarios, in task index order.
    pub fn scenarios(&self) -> &[FaultScenario] {
        &self.scenarios
    }

    /// What every rollout shares.
    pub fn settings(&self) -> &RolloutSettings {
        &self.settings
    }

    /// The policy shape.
    pub fn shape(&self) -> PolicyShape {
        self.policy.shape
    }

    /// The context of the current parameter version: what every task of the next batch runs
    /// against (the version changes when an iteration's update is applied).
    pub fn context(&self) -> VersionContext {
        self.checkpoint
            .optimizer
            .context(self.checkpoint.stats.snapshot())
    }

    /// Whether every iteration has run.
    pub fn finished(&self) -> bool {
        matches!(self.phase, Phase::Idle) && self.iteration() >= self.checkpoint.config.iterations
    }

    /// The next batch to run, or `None` when training is over. Until its outcomes come back
    /// through [`Trainer::complete`], the same batch is returned again.
    pub fn next_batch(&mut self) -> Option<Batch> {
        loop {
            let version = self.iteration();
            let tasks = match &mut self.phase {
                Phase::StartEvaluation => self.evaluation_tasks(),
                Phase::Idle => {
                    if self.iteration() >= self.checkpoint.config.iterations {
                        return None;
                    }
                    self.open_iteration();
                    continue;
                }
                Phase::Latents {
                    searches, asked, ..
                } => {
                    let mut tasks = Vec::new();
                    asked.clear();
                    for (s, es) in searches.iter().enumerate() {
                        let cands = es.ask();
                        for c in &cands {
                            tasks.push(RolloutTask {
                                perturbation: None,
                                scenario: s,
                                latent: es.clip(c),
                                record_stats: false,
                            });
                        }
                        asked.push(cands);
                    }
                    tasks
                }
                Phase::Directions { chosen, latents } => {
                    // Direction-major, then sign, then scenario.
                    let directions = self.checkpoint.optimizer.ask().directions;
                    let mut tasks = Vec::with_capacity(directions as usize * 2 * chosen.len());
                    for d in 0..directions {
                        for sign in [1.0, -1.0] {
                            for &s in chosen.iter() {
                                tasks.push(RolloutTask {
                                    perturbation: Some((d, sign)),
                                    scenario: s,
                                    latent: latents.get(&self.scenarios[s].id),
                                    record_stats: true,
                                });
                            }
                        }
                    }
                    tasks
                }
                Phase::Evaluation { .. } => self.evaluation_tasks(),
            };
            self.outstanding = Some(tasks.len());
            return Some(Batch { version, tasks });
        }
    }

    fn evaluation_tasks(&self) -> Vec<RolloutTask> {
        (0..self.scenarios.len())
            .map(|s| RolloutTask {
                perturbation: None,
                scenario: s,
                latent: self.checkpoint.latents.get(&self.scenarios[s].id),
                record_stats: false,
            })
            .collect()
    }

    /// Opens the next iteration: samples its scenarios and, on MSO rounds, starts the latent
    /// searches.
    fn open_iteration(&mut self) {
        let cfg = &self.checkpoint.config;
        let it = self.iteration();
        let mut rng = noise::stream(cfg.optimizer.seed, Domain::Scenarios, it, 0);
        let m = cfg.scenarios_per_direction.min(self.scenarios.len());
        let mut pool: Vec<usize> = (0..self.scenarios.len()).collect();
        let mut chosen = Vec::with_capacity(m);
        for _ in 0..m {
            let k = noise::below(&mut rng, pool.len() as u64) as usize;
            chosen.push(pool.swap_remove(k));
        }
        self.open_episodes = 0;
        self.open_steps = 0;
        if cfg.method.meta() && it.is_multiple_of(cfg.mso.inner_iterations) {
            let mso = &cfg.mso;
            let round = it / mso.inner_iterations;
            let searches: Vec<Cmaes> = self
                .scenarios
                .iter()
                .enumerate()
                .map(|(s, sc)| {
                    let start: Vec<f64> = self
                        .checkpoint
                        .latents
                        .get(&sc.id)
                        .iter()
                        .map(|x| x.clamp(mso.bounds.0, mso.bounds.1))
                        .collect();
                    let stream = search_stream(round, s as u64);
                    Cmaes::new(start, mso.sigma, mso.bounds, cfg.optimizer.seed, stream)
                })
                .collect();
            // Whole generations within the budget (at least one), as `cmaes::maximize`.
            let pop = searches[0].population();
            let generations = (mso.evaluations / pop).max(1);
            self.phase = Phase::Latents {
                chosen,
                searches,
                generation: 0,
                generations,
                asked: Vec::new(),
            };
        } else {
            self.phase = Phase::Directions {
                chosen,
                latents: self.checkpoint.latents.clone(),
            };
        }
    }

    /// Takes the outcomes of the outstanding batch, in task order. Returns what closed, if
    /// anything did (the start evaluation or an iteration).
    ///
    /// # Errors
    /// No batch is out, or the count is wrong.
    pub fn complete(&mut self, outcomes: &[TaskOutcome]) -> Result<Option<Progress>, BatchError> {
        let expected = self.outstanding.ok_or(BatchError::NoBatch)?;
        if outcomes.len() != expected {
            return Err(BatchError::Count {
                got: outcomes.len(),
                expected,
            });
        }
        self.outstanding = None;
        let n = outcomes.len() as u64;
        let steps: u64 = outcomes.iter().map(|o| u64::from(o.steps)).sum();
        let mean_failed = |o: &[TaskOutcome]| {
            (
                o.iter().map(|r| r.reward).sum::<f64>() / o.len().max(1) as f64,
                o.iter().filter(|r| r.failed).count(),
            )
        };
        match std::mem::replace(&mut self.phase, Phase::Idle) {
            Phase::StartEvaluation => {
                self.checkpoint.episodes += n;
                self.checkpoint.control_steps += steps;
                let (eval_reward, eval_failed) = mean_failed(outcomes);
                Ok(Some(Progress::Start {
                    eval_reward,
                    eval_failed,
                    episodes: self.checkpoint.episodes,
                }))
            }
            Phase::Idle => Err(BatchError::NoBatch),
            Phase::Latents {
                chosen,
                mut searches,
                generation,
                generations,
                asked,
            } => {
                self.open_episodes += n;
                self.open_steps += steps;
                let mut at = 0;
                for (es, cands) in searches.iter_mut().zip(&asked) {
                    let values: Vec<f64> = outcomes[at..at + cands.len()]
                        .iter()
                        .map(|o| o.reward)
                        .collect();
                    at += cands.len();
                    es.tell(cands, &values);
                }
                if generation + 1 < generations {
                    self.phase = Phase::Latents {
                        chosen,
                        searches,
                        generation: generation + 1,
                        generations,
                        asked: Vec::new(),
                    };
                } else {
                    let mut latents = self.checkpoint.latents.clone();
                    for (es, sc) in searches.iter().zip(&self.scenarios) {
                        let (best, _) = es.best().expect("at least one generation ran");
                        latents.latents.insert(sc.id.clone(), best.to_vec());
                    }
                    self.phase = Phase::Directions { chosen, latents };
                }
                Ok(None)
            }
            Phase::Directions { chosen, latents } => {
                let m = chosen.len();
                let directions = self.checkpoint.optimizer.ask().directions as usize;
                let rewards: Vec<f64> = if self.checkpoint.config.scenario_ranks {
                    scenario_ranks(outcomes, m)
                } else {
                    outcomes.iter().map(|o| o.reward).collect()
                };
                let pairs: Vec<(f64, f64)> = (0..directions)
                    .map(|d| {
                        let mean = |sign: usize| {
                            let base = (2 * d + sign) * m;
                            rewards[base..base + m].iter().sum::<f64>() / m as f64
                        };
                        (mean(0), mean(1))
                    })
                    .collect();
                for o in outcomes {
                    if let Some(s) = &o.stats {
                        self.checkpoint.stats.merge(s);
                    }
                }
                // The metrics report the environment's rewards, not the ranks the update uses.
                let raw = raw_direction_rewards(outcomes, m);
                let it = self.iteration();
                let update = self.checkpoint.optimizer.tell(&pairs);
                self.checkpoint.latents = latents;
                self.checkpoint.episodes += self.open_episodes + n;
                self.checkpoint.control_steps += self.open_steps + steps;
                self.open_episodes = 0;
                self.open_steps = 0;
                let cfg = &self.checkpoint.config;
                let metrics = IterationMetrics {
                    iteration: it + 1,
                    mean_reward: raw.0,
                    max_reward: raw.1,
                    min_reward: raw.2,
                    eval_reward: None,
                    eval_failed: None,
                    episodes: self.checkpoint.episodes,
                    control_steps: self.checkpoint.control_steps,
                    wall_s: self.started.elapsed().as_secs_f64(),
                    update,
                };
                if (it + 1).is_multiple_of(cfg.eval_every) || it + 1 == cfg.iterations {
                    self.phase = Phase::Evaluation {
                        metrics: Box::new(metrics),
                    };
                    Ok(None)
                } else {
                    Ok(Some(Progress::Iteration(metrics)))
                }
            }
            Phase::Evaluation { mut metrics } => {
                // The iteration is already in the checkpoint; its evaluation only reports.
                self.checkpoint.episodes += n;
                self.checkpoint.control_steps += steps;
                let (r, f) = mean_failed(outcomes);
                metrics.eval_reward = Some(r);
                metrics.eval_failed = Some(f);
                metrics.episodes = self.checkpoint.episodes;
                metrics.control_steps = self.checkpoint.control_steps;
                metrics.wall_s = self.started.elapsed().as_secs_f64();
                Ok(Some(Progress::Iteration(*metrics)))
            }
        }
    }

    /// Runs a batch on local threads (one environment each); outcomes in task order.
    ///
    /// # Errors
    /// A scenario the environment cannot run.
    pub fn run_local<E: Environment + Send>(
        &self,
        envs: &mut [E],
        batch: &Batch,
    ) -> Result<Vec<TaskOutcome>, EnvError> {
        let context = self.context();
        run_tasks(
            envs,
            self.threads,
            self.policy.shape,
            &context,
            &self.settings,
            &self.scenarios,
            &batch.tasks,
        )
    }

    /// Runs local batches until the next iteration closes (the start evaluation included
    /// when it is due).
    ///
    /// # Errors
    /// A scenario the environment cannot run.
    ///
    /// # Panics
    /// Training is over.
    pub fn step<E: Environment + Send>(
        &mut self,
        envs: &mut [E],
    ) -> Result<IterationMetrics, EnvError> {
        loop {
            let batch = self.next_batch().expect("an iteration is left to run");
            let out = self.run_local(envs, &batch)?;
            if let Some(Progress::Iteration(m)) = self.complete(&out).expect("the batch's outcomes")
            {
                return Ok(m);
            }
        }
    }

    /// Mean reward and failures of the current policy over every training scenario, run
    /// outside the iteration schedule (the episodes count).
    ///
    /// # Errors
    /// A scenario the environment cannot run.
    pub fn evaluate<E: Environment + Send>(
        &mut self,
        envs: &mut [E],
    ) -> Result<(f64, usize), EnvError> {
        let batch = Batch {
            version: self.iteration(),
            tasks: self.evaluation_tasks(),
        };
        let out = self.run_local(envs, &batch)?;
        self.checkpoint.episodes += out.len() as u64;
        self.checkpoint.control_steps += out.iter().map(|o| u64::from(o.steps)).sum::<u64>();
        let mean = out.iter().map(|r| r.reward).sum::<f64>() / out.len().max(1) as f64;
        Ok((mean, out.iter().filter(|r| r.failed).count()))
    }
}

/// Mean, max and min over the direction rewards (each direction and sign: the mean reward over
/// its `m` scenarios), as the environment scored them.
fn raw_direction_rewards(outcomes: &[TaskOutcome], m: usize) -> (f64, f64, f64) {
    let means: Vec<f64> = outcomes
        .chunks(m.max(1))
        .map(|c| c.iter().map(|o| o.reward).sum::<f64>() / c.len() as f64)
        .collect();
    let n = means.len().max(1) as f64;
    let mean = means.iter().sum::<f64>() / n;
    let max = means.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let min = means.iter().copied().fold(f64::INFINITY, f64::min);
    (mean, max, min)
}

/// The rewards of a directions batch (rollout `(2 d + sign) m + j` ran scenario `j` of the
/// iteration) as centered ranks among the rollouts of the same scenario: rank / (count - 1)
/// - 0.5, ties broken by task order, so the same outcomes give the same bits.
pub fn scenario_ranks(outcomes: &[TaskOutcome], m: usize) -> Vec<f64> {
    let mut ranked = vec![0.0; outcomes.len()];
    let mut order: Vec<usize> = Vec::with_capacity(outcomes.len() / m.max(1));
    for j in 0..m {
        order.clear();
        order.extend((j..outcomes.len()).step_by(m));
        order.sort_by(|&a, &b| {
            outcomes[a]
                .reward
                .total_cmp(&outcomes[b].reward)
                .then(a.cmp(&b))
        });
        let den = (order.len().max(2) - 1) as f64;
        for (rank, &i) in order.iter().enumerate() {
            ranked[i] = rank as f64 / den - 0.5;
        }
    }
    ranked
}

/// Runs `tasks` on up to `threads` of `envs` (one thread per environment), outcomes in task
/// order whatever thread ran what.
///
/// # Errors
/// The first task (in task order) whose scenario the environment cannot run.
pub fn run_tasks<E: Environment + Send>(
    envs: &mut [E],
    threads: usize,
    shape: PolicyShape,
    context: &VersionContext,
    settings: &RolloutSettings,
    scenarios: &[FaultScenario],
    tasks: &[RolloutTask],
) -> Result<Vec<TaskOutcome>, EnvError> {
    let used = threads.min(envs.len()).max(1);
    let next = AtomicUsize::new(0);
    type Slot = Option<Result<TaskOutcome, EnvError>>;
    let results: Mutex<Vec<Slot>> = Mutex::new((0..tasks.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for env in envs[..used].iter_mut() {
            let (next, results) = (&next, &results);
            scope.spawn(move || {
                let mut runner = TaskRunner::new(shape);
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(task) = tasks.get(k) else { break };
                    let r = runner.run(env, context, settings, &scenarios[task.scenario], task);
                    results.lock().unwrap_or_else(|e| e.into_inner())[k] = Some(r);
                }
            });
        }
    });
    results
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .into_iter()
        .map(|r| r.expect("every task ran"))
        .collect()
}
