//! One episode of a learned policy on an environment: normalize the observation (frozen
//! statistics), append the latent, step the LSTM policy, mask the actions, step the
//! environment; collect the reward and, for perturbation rollouts, the raw observations'
//! statistics.

use sim_core::env::{EnvError, Environment, StepInfo};
use sim_core::scenario::FaultScenario;

use crate::mask::{self, MaskKind};
use crate::normalizer::{Normalizer, RunningStat};
use crate::policy::{LstmPolicy, PolicyState};

/// What a rollout runs.
#[derive(Debug, Clone, Copy)]
pub struct RolloutSpec<'a> {
    /// The policy function.
    pub policy: &'a LstmPolicy,
    /// Its parameters.
    pub params: &'a [f64],
    /// Observation normalization (frozen for the iteration).
    pub normalizer: &'a Normalizer,
    /// The scenario's latent vector (empty without MSO).
    pub latent: &'a [f64],
    /// The mask.
    pub mask: MaskKind,
    /// Per action, the position of its bus voltage in the observation (what the mask reads).
    pub action_voltage_index: &'a [usize],
    /// At most this many control steps (the reference's rollout length is 90; 0: until done).
    pub max_steps: usize,
}

/// Reusable buffers of a rollout (one per worker thread): a step allocates nothing here.
#[derive(Debug, Clone)]
pub struct RolloutBuffers {
    state: PolicyState,
    normalized: Vec<f64>,
    actions: Vec<f64>,
    criteria: Vec<f64>,
    voltages: Vec<f64>,
}

impl RolloutBuffers {
    /// Buffers for `policy`.
    pub fn new(policy: &LstmPolicy) -> RolloutBuffers {
        let s = policy.shape;
        RolloutBuffers {
            state: PolicyState::new(&s),
            normalized: vec![0.0; s.observation],
            actions: vec![0.0; s.actions],
            criteria: vec![0.0; s.criteria],
            voltages: vec![0.0; s.actions],
        }
    }

    /// One control step of `spec`'s policy on observation `obs`, `dt_after_clearing` seconds
    /// after clearing (negative before): normalize, append the latent, step the LSTM, mask.
    /// The actions are left in `self.actions`. Rollouts and the learned-policy adapter
    /// ([`crate::evaluation::LearnedPolicy`]) both act through this.
    pub(crate) fn act(&mut self, spec: &RolloutSpec<'_>, obs: &[f64], dt_after_clearing: f64) {
        spec.normalizer.apply(obs, &mut self.normalized);
        spec.policy.step(
            spec.params,
            &self.normalized,
            spec.latent,
            &mut self.state,
            &mut self.actions,
            &mut self.criteria,
        );
        for (v, &i) in self.voltages.iter_mut().zip(spec.action_voltage_index) {
            *v = obs[i];
        }
        mask::apply(
            spec.mask,
            &self.criteria,
            &self.voltages,
            dt_after_clearing,
            &mut self.actions,
        );
    }

    /// Forgets the recurrent state (a new episode).
    pub(crate) fn reset(&mut self) {
        self.state.reset();
    }

    /// The actions of the last [`RolloutBuffers::act`].
    pub(crate) fn actions(&self) -> &[f64] {
        &self.actions
    }

    /// The policy's criteria of the last [`RolloutBuffers::act`] (the trainable mask's).
    pub(crate) fn criteria(&self) -> &[f64] {
        &self.criteria
    }
}

/// What one control step looked like (for tests and traces).
#[derive(Debug, Clone, Copy)]
pub struct StepView<'a> {
    /// Time of the action after clearing, s.
    pub dt_after_clearing: f64,
    /// Action-bus voltages the mask saw.
    pub voltages: &'a [f64],
    /// The policy's criteria (trainable mask).
    pub criteria: &'a [f64],
    /// The actions sent (after the mask).
    pub actions: &'a [f64],
    /// The environment's report of the step.
    pub info: &'a StepInfo,
    /// The step's reward.
    pub reward: f64,
    /// The observation at the end of the step.
    pub observation: &'a [f64],
}

/// The outcome of a rollout.
#[derive(Debug, Clone, PartialEq)]
pub struct RolloutResult {
    /// Sum of the rewards.
    pub reward: f64,
    /// Control steps taken.
    pub steps: usize,
    /// The environment reported a failure (or a divergence).
    pub failed: bool,
    /// Load shed, MW.
    pub shed_mw: f64,
}

/// Runs one episode. Observations are pushed into `stats` when given (perturbation rollouts
/// feed the normalization; evaluation rollouts do not). `view` sees every step.
///
/// # Errors
/// A scenario the environment cannot run.
pub fn rollout<E: Environment>(
    env: &mut E,
    scenario: &FaultScenario,
    spec: &RolloutSpec<'_>,
    buffers: &mut RolloutBuffers,
    mut stats: Option<&mut RunningStat>,
    mut view: impl FnMut(&StepView<'_>),
) -> Result<RolloutResult, EnvError> {
    let mut obs = env.reset(scenario)?;
    buffers.reset();
    let t_clear = scenario.fault_start_s + scenario.fault_duration_s;
    let mut t = 0.0;
    let mut result = RolloutResult {
        reward: 0.0,
        steps: 0,
        failed: false,
        shed_mw: 0.0,
    };
    loop {
        if let Some(s) = stats.as_deref_mut() {
            s.push(&obs);
        }
        let dt = t - t_clear;
        buffers.act(spec, &obs, dt);
        let st = env.step(&buffers.actions);
        result.reward += st.reward;
        result.steps += 1;
        result.shed_mw += st.info.shed_mw.iter().sum::<f64>();
        view(&StepView {
            dt_after_clearing: dt,
            voltages: &buffers.voltages,
            criteria: &buffers.criteria,
            actions: &buffers.actions,
            info: &st.info,
            reward: st.reward,
            observation: &st.obs,
        });
        t = st.info.time_s;
        obs = st.obs;
        if st.done || (spec.max_steps > 0 && result.steps >= spec.max_steps) {
            result.failed = st.info.failed;
            return Ok(result);
        }
    }
}
