//! The unit of training work, as every executor sees it: a rollout task, the per-version
//! context it runs against, and the runner that turns the two into an outcome.
//!
//! A task never carries a parameter vector: it names a direction and a sign, and the runner
//! rebuilds `theta + sign sigma eps` from the version's seed, noise scale and guided basis. The
//! local threads of [`crate::train::Trainer::step`] and a remote `fidvr worker` call the same
//! [`TaskRunner::run`], so a laptop and a cluster compute the same bits.

use serde::{Deserialize, Serialize};
use sim_core::env::{EnvError, Environment, EpisodeOutcome};
use sim_core::scenario::FaultScenario;

use crate::mask::MaskKind;
use crate::noise::perturbation_in_basis;
use crate::normalizer::{Normalizer, RunningStat};
use crate::policy::{LstmPolicy, PolicyShape};
use crate::rollout::{rollout, RolloutBuffers, RolloutSpec};

/// One rollout to run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RolloutTask {
    /// `(direction, sign)` of a perturbation rollout (`sign` = +1 or -1); `None` runs the
    /// version's parameters unperturbed (latent searches, evaluations).
    pub perturbation: Option<(u32, f64)>,
    /// Index of the scenario in the job's scenario list.
    pub scenario: usize,
    /// The latent the policy reads (empty without MSO).
    pub latent: Vec<f64>,
    /// Return the rollout's observation statistics (perturbation rollouts feed the
    /// normalization).
    pub record_stats: bool,
}

/// What a rollout gave.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskOutcome {
    /// Sum of the rewards.
    pub reward: f64,
    /// The episode failed the environment's recovery rule (or diverged).
    pub failed: bool,
    /// Control steps taken.
    pub steps: u32,
    /// Load shed, MW.
    pub shed_mw: f64,
    /// Observation statistics, when the task asked for them.
    pub stats: Option<RunningStat>,
    /// The whole evaluation, for an evaluation task (`reward`, `failed`, `steps` and
    /// `shed_mw` are then its reference episode's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub evaluation: Option<ScenarioEvaluation>,
}

/// What an evaluation of one scenario came to (see `crate::evaluation`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScenarioEvaluation {
    /// The judged full-length run: `reward`, `steps`, `end`, `failed` (reference rule) and
    /// `shed_mw` of the reference episode; `failed_sustained`, `failed_paper_rule` and
    /// `diverged` over the whole run.
    #[serde(flatten)]
    pub outcome: EpisodeOutcome,
    /// Rollouts the latent search spent on this scenario (0 without one); the judged run is
    /// not counted.
    pub adaptation_rollouts: usize,
}

/// Everything a rollout of one parameter version needs; the coordinator publishes it once per
/// version (`version` = optimizer iterations completed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VersionContext {
    /// Parameter version.
    pub version: u64,
    /// Job seed (of the perturbation streams).
    pub seed: u64,
    /// Noise scale in force.
    pub sigma: f64,
    /// Weight of the isotropic part (1 when unguided).
    pub alpha: f64,
    /// Columns of the guided basis (0: isotropic perturbations).
    pub basis_k: usize,
    /// The guided basis, column-major `n x basis_k`.
    pub basis: Vec<f64>,
    /// The parameters.
    pub params: Vec<f64>,
    /// The frozen observation normalization.
    pub normalizer: Normalizer,
}

impl VersionContext {
    /// `theta + sign sigma eps(direction)` into `out`.
    pub fn perturbed(&self, direction: u32, sign: f64, out: &mut [f64]) {
        perturbation_in_basis(
            self.seed,
            self.version,
            direction,
            &self.basis,
            self.basis_k,
            self.alpha,
            out,
        );
        for (o, p) in out.iter_mut().zip(&self.params) {
            *o = p + sign * self.sigma * *o;
        }
    }

    /// Checks that the context fits a policy with `n_params` parameters and `observation`
    /// inputs (what a worker checks before running anything with it).
    ///
    /// # Errors
    /// The first size that does not fit.
    pub fn check(&self, n_params: usize, observation: usize) -> Result<(), String> {
        if self.params.len() != n_params {
            return Err(format!(
                "{} parameters, the policy has {n_params}",
                self.params.len()
            ));
        }
        if self.basis.len() != self.basis_k * n_params {
            return Err(format!(
                "basis of {} values for {} columns of {n_params}",
                self.basis.len(),
                self.basis_k
            ));
        }
        if self.normalizer.mean.len() != observation || self.normalizer.inv_std.len() != observation
        {
            return Err(format!(
                "normalization of {} inputs, the observation has {observation}",
                self.normalizer.mean.len()
            ));
        }
        if !(self.sigma.is_finite() && self.alpha.is_finite()) {
            return Err("sigma and alpha must be finite".into());
        }
        Ok(())
    }
}

/// What stays fixed for a whole job: the mask, the rollout length, and where each action's
/// voltage is in the observation.
#[derive(Debug, Clone, PartialEq)]
pub struct RolloutSettings {
    /// Mask.
    pub mask: MaskKind,
    /// Control steps per rollout (0: to the end).
    pub max_steps: usize,
    /// Per action, the position of its bus voltage in the observation.
    pub action_voltage_index: Vec<usize>,
}

/// Runs tasks on one environment (one per thread): holds the policy buffers and the perturbed
/// parameter vector, so a run allocates only its result.
#[derive(Debug)]
pub struct TaskRunner {
    policy: LstmPolicy,
    buffers: RolloutBuffers,
    theta: Vec<f64>,
    /// `(version, direction, sign bits)` that `theta` holds: consecutive tasks often share one.
    built: Option<(u64, u32, u64)>,
}

impl TaskRunner {
    /// A runner for policies of `shape`.
    pub fn new(shape: PolicyShape) -> TaskRunner {
        let policy = LstmPolicy::new(shape);
        TaskRunner {
            buffers: RolloutBuffers::new(&policy),
            theta: vec![0.0; shape.n_params()],
            built: None,
            policy,
        }
    }

    /// The policy shape.
    pub fn shape(&self) -> PolicyShape {
        self.policy.shape
    }

    /// Runs `task` on `scenario` with the parameters of `context`, in reference mode (the
    /// episode ends where the reference's rules end it).
    ///
    /// # Errors
    /// A scenario the environment cannot run.
    pub fn run<E: Environment>(
        &mut self,
        env: &mut E,
        context: &VersionContext,
        settings: &RolloutSettings,
        scenario: &FaultScenario,
        task: &RolloutTask,
    ) -> Result<TaskOutcome, EnvError> {
        // Rollout tasks run under the reference semantics, whatever ran on `env` before.
        env.set_full_length(false);
        let params: &[f64] = match task.perturbation {
            None => &context.params,
            Some((d, sign)) => {
                let key = (context.version, d, sign.to_bits());
                if self.built != Some(key) {
                    context.perturbed(d, sign, &mut self.theta);
                    self.built = Some(key);
                }
                &self.theta
            }
        };
        let spec = RolloutSpec {
            policy: &self.policy,
            params,
            normalizer: &context.normalizer,
            latent: &task.latent,
            mask: settings.mask,
            action_voltage_index: &settings.action_voltage_index,
            max_steps: settings.max_steps,
        };
        let mut stats = task
            .record_stats
            .then(|| RunningStat::new(self.policy.shape.observation));
        let r = rollout(
            env,
            scenario,
            &spec,
            &mut self.buffers,
            stats.as_mut(),
            |_| {},
        )?;
        Ok(TaskOutcome {
            reward: r.reward,
            failed: r.failed,
            steps: r.steps as u32,
            shed_mw: r.shed_mw,
            stats,
            evaluation: None,
        })
    }
}
