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

use serde::{Deserialize, Serialize};
use sim_core::env::{EnvError, Environment};
use sim_core::scenario::FaultScenario;

use crate::mask::MaskKind;
use crate::mso::{search_latent, LatentTable, MsoConfig};
use crate::noise::{self, Domain};
use crate::normalizer::{Normalizer, RunningStat};
use crate::optimizer::{Method, Optimizer, OptimizerConfig, TellReport};
use crate::policy::{LstmPolicy, PolicyShape};
use crate::rollout::{rollout, RolloutBuffers, RolloutResult, RolloutSpec};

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
        self.optimizer.validate().map_err(|e| TrainConfigError {
            field: format!("optimizer.{}", e.field),
            message: e.message,
        })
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

/// One line of `metrics.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IterationMetrics {
    /// Iteration (1-based: iterations completed).
    pub iteration: u64,
    /// Mean, max and min of the `2N` direction rewards (each a mean over its scenarios).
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
}

/// The trainer.
#[derive(Debug)]
pub struct Trainer {
    /// State.
    pub checkpoint: Checkpoint,
    policy: LstmPolicy,
    scenarios: Vec<FaultScenario>,
    action_voltage_index: Vec<usize>,
    threads: usize,
}

/// A rollout's result and, for perturbation rollouts, its observation statistics.
type TaskOutcome = Result<(RolloutResult, Option<RunningStat>), EnvError>;

/// One rollout task.
#[derive(Debug, Clone)]
struct Task {
    /// `(direction, sign)` of a perturbation rollout; `None` runs the current parameters. The
    /// worker thread rebuilds the perturbed parameters from the seed, as a remote worker does,
    /// so no task carries a parameter vector.
    perturbation: Option<(u32, f64)>,
    scenario: usize,
    latent: Vec<f64>,
    record_stats: bool,
}

impl Trainer {
    /// A new run on `scenarios` for an environment with this observation and action size;
    /// `action_voltage_index` maps each action to its voltage in the observation.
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
        let shape = PolicyShape {
            observation,
            latent: config.latent_dim(),
            lstm: config.policy.lstm,
            fc: config.policy.fc,
            actions,
            criteria: if config.method.mask() == MaskKind::Trainable {
                5
            } else {
                0
            },
        };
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
            checkpoint: Checkpoint {
                config,
                optimizer,
                stats: RunningStat::new(observation),
                latents,
                episodes: 0,
            },
            policy,
            scenarios,
            action_voltage_index,
            threads: threads.max(1),
        })
    }

    /// Continues from a checkpoint.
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
        if checkpoint.optimizer.params().len() != t.policy.shape.n_params() {
            return Err(TrainConfigError {
                field: "checkpoint".into(),
                message: "the checkpoint's policy does not fit this environment".into(),
            });
        }
        t.checkpoint = checkpoint;
        Ok(t)
    }

    /// The policy as trained so far.
    pub fn trained_policy(&self) -> TrainedPolicy {
        TrainedPolicy {
            shape: self.policy.shape,
            params: self.checkpoint.optimizer.params().to_vec(),
            normalizer: self.checkpoint.stats.snapshot(),
            mask: self.checkpoint.config.method.mask(),
            latents: self.checkpoint.latents.clone(),
        }
    }

    /// Iterations completed.
    pub fn iteration(&self) -> u64 {
        self.checkpoint.optimizer.iteration()
    }

    /// Runs rollouts on the worker threads; results in task order.
    fn run_tasks<E: Environment + Send>(
        &self,
        envs: &mut [E],
        normalizer: &Normalizer,
        tasks: &[Task],
    ) -> Result<Vec<(RolloutResult, Option<RunningStat>)>, EnvError> {
        let next = AtomicUsize::new(0);
        let results: Mutex<Vec<Option<TaskOutcome>>> =
            Mutex::new((0..tasks.len()).map(|_| None).collect());
        let length = self.checkpoint.config.rollout_length;
        let mask = self.checkpoint.config.method.mask();
        std::thread::scope(|scope| {
            for env in envs.iter_mut() {
                let (next, results, policy) = (&next, &results, &self.policy);
                let (scenarios, index) = (&self.scenarios, &self.action_voltage_index);
                let optimizer = &self.checkpoint.optimizer;
                scope.spawn(move || {
                    let mut buffers = RolloutBuffers::new(policy);
                    let mut theta = vec![0.0; optimizer.params().len()];
                    let mut built: Option<(u32, u64)> = None;
                    loop {
                        let k = next.fetch_add(1, Ordering::Relaxed);
                        let Some(task) = tasks.get(k) else { break };
                        let params: &[f64] = match task.perturbation {
                            None => optimizer.params(),
                            Some((d, sign)) => {
                                // Consecutive tasks often share a direction and sign.
                                if built != Some((d, sign.to_bits())) {
                                    optimizer.perturbed(d, sign, &mut theta);
                                    built = Some((d, sign.to_bits()));
                                }
                                &theta
                            }
                        };
                        let spec = RolloutSpec {
                            policy,
                            params,
                            normalizer,
                            latent: &task.latent,
                            mask,
                            action_voltage_index: index,
                            max_steps: length,
                        };
                        let mut stats = task
                            .record_stats
                            .then(|| RunningStat::new(policy.shape.observation));
                        let r = rollout(
                            env,
                            &scenarios[task.scenario],
                            &spec,
                            &mut buffers,
                            stats.as_mut(),
                            |_| {},
                        )
                        .map(|r| (r, stats));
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

    /// Mean reward and failures of the current policy over every training scenario.
    ///
    /// # Errors
    /// A scenario the environment cannot run.
    pub fn evaluate<E: Environment + Send>(
        &mut self,
        envs: &mut [E],
    ) -> Result<(f64, usize), EnvError> {
        let normalizer = self.checkpoint.stats.snapshot();
        let tasks: Vec<Task> = (0..self.scenarios.len())
            .map(|s| Task {
                perturbation: None,
                scenario: s,
                latent: self.checkpoint.latents.get(&self.scenarios[s].id),
                record_stats: false,
            })
            .collect();
        let out = self.run_tasks(envs, &normalizer, &tasks)?;
        self.checkpoint.episodes += out.len() as u64;
        let mean = out.iter().map(|(r, _)| r.reward).sum::<f64>() / out.len().max(1) as f64;
        let failed = out.iter().filter(|(r, _)| r.failed).count();
        Ok((mean, failed))
    }

    fn optimize_latents<E: Environment + Send>(
        &mut self,
        envs: &mut [E],
        normalizer: &Normalizer,
    ) -> Result<(), EnvError> {
        let cfg = self.checkpoint.config.mso.clone();
        let seed = self.checkpoint.config.optimizer.seed;
        let round = self.iteration() / cfg.inner_iterations;
        for s in 0..self.scenarios.len() {
            let id = self.scenarios[s].id.clone();
            let start = self.checkpoint.latents.get(&id);
            let mut error = None;
            let mut episodes = 0u64;
            let stream = ((round as u32) << 12) | s as u32;
            let (best, _) = search_latent(
                |cands| {
                    let tasks: Vec<Task> = cands
                        .iter()
                        .map(|c| Task {
                            perturbation: None,
                            scenario: s,
                            latent: c.clone(),
                            record_stats: false,
                        })
                        .collect();
                    match self.run_tasks(envs, normalizer, &tasks) {
                        Ok(out) => {
                            episodes += out.len() as u64;
                            out.iter().map(|(r, _)| r.reward).collect()
                        }
                        Err(e) => {
                            error = Some(e);
                            vec![f64::NEG_INFINITY; cands.len()]
                        }
                    }
                },
                start,
                &cfg,
                seed,
                stream,
            );
            if let Some(e) = error {
                return Err(e);
            }
            self.checkpoint.episodes += episodes;
            self.checkpoint.latents.latents.insert(id, best);
        }
        Ok(())
    }

    /// Runs one iteration. `envs` are the worker environments (one per thread).
    ///
    /// # Errors
    /// A scenario the environment cannot run.
    pub fn step<E: Environment + Send>(
        &mut self,
        envs: &mut [E],
        started: std::time::Instant,
    ) -> Result<IterationMetrics, EnvError> {
        let used = self.threads.min(envs.len()).max(1);
        let envs = &mut envs[..used];
        let cfg = self.checkpoint.config.clone();
        let it = self.iteration();
        let normalizer = self.checkpoint.stats.snapshot();
        if cfg.method.meta() && it.is_multiple_of(cfg.mso.inner_iterations) {
            self.optimize_latents(envs, &normalizer)?;
        }
        // The iteration's scenarios.
        let mut rng = noise::stream(cfg.optimizer.seed, Domain::Scenarios, it, 0);
        let m = cfg.scenarios_per_direction.min(self.scenarios.len());
        let mut pool: Vec<usize> = (0..self.scenarios.len()).collect();
        let mut chosen = Vec::with_capacity(m);
        for _ in 0..m {
            let k = noise::below(&mut rng, pool.len() as u64) as usize;
            chosen.push(pool.swap_remove(k));
        }
        // Tasks: direction-major, then sign, then scenario.
        let ask = self.checkpoint.optimizer.ask();
        let mut tasks = Vec::with_capacity(ask.directions as usize * 2 * m);
        for d in 0..ask.directions {
            for sign in [1.0, -1.0] {
                for &s in &chosen {
                    tasks.push(Task {
                        perturbation: Some((d, sign)),
                        scenario: s,
                        latent: self.checkpoint.latents.get(&self.scenarios[s].id),
                        record_stats: true,
                    });
                }
            }
        }
        let out = self.run_tasks(envs, &normalizer, &tasks)?;
        self.checkpoint.episodes += out.len() as u64;
        let mut pairs = Vec::with_capacity(ask.directions as usize);
        for d in 0..ask.directions as usize {
            let mean = |sign: usize| {
                let base = (2 * d + sign) * m;
                out[base..base + m]
                    .iter()
                    .map(|(r, _)| r.reward)
                    .sum::<f64>()
                    / m as f64
            };
            pairs.push((mean(0), mean(1)));
        }
        for (_, stats) in &out {
            if let Some(s) = stats {
                self.checkpoint.stats.merge(s);
            }
        }
        let update = self.checkpoint.optimizer.tell(&pairs);
        let (eval_reward, eval_failed) =
            if (it + 1).is_multiple_of(cfg.eval_every) || it + 1 == cfg.iterations {
                let (r, f) = self.evaluate(envs)?;
                (Some(r), Some(f))
            } else {
                (None, None)
            };
        Ok(IterationMetrics {
            iteration: it + 1,
            mean_reward: update.mean_reward,
            max_reward: update.max_reward,
            min_reward: update.min_reward,
            eval_reward,
            eval_failed,
            episodes: self.checkpoint.episodes,
            wall_s: started.elapsed().as_secs_f64(),
            update,
        })
    }
}
