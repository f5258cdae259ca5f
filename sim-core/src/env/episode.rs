//! Running one episode of the FIDVR environment under a controller: the built-in controllers
//! by name ([`Controller::baseline`]), the loop that runs and judges an episode
//! ([`run_episode`]), and the same loop recording the trajectory, actions and rewards
//! ([`record_episode`], what `fidvr simulate --policy` writes).
//!
//! The loop judges every episode with [`EpisodeJudge`], whatever the controller, so a
//! divergence counts the same way for every policy: the diverging step gets the failure reward
//! and ends the run, and the episode fails the reference rule, the sustained check and the
//! paper's rule ([`EpisodeJudge::finish`]). A learned policy (`es-core`) is a [`Policy`] like
//! the baselines and runs through the same loop.

use super::policy::DEFAULT_UVLS_STAGES;
use super::{
    EnvConfig, EnvError, EnvInfo, Environment, EpisodeJudge, EpisodeOutcome, FidvrEnv, Mpc,
    MpcStats, NoControl, Policy, Step, Threshold, Uvls,
};
use crate::dynamics::{DynamicError, Recorder};
use crate::scenario::FaultScenario;

/// The built-in controllers' names.
pub const BASELINES: [&str; 4] = ["none", "uvls", "threshold", "mpc"];

/// The controller of an episode: a policy that sees the observation, or the MPC baseline,
/// which needs the environment itself (its model).
pub enum Controller {
    /// A policy (a baseline or a learned one).
    Policy(Box<dyn Policy + Send>),
    /// Receding-horizon control on the simulator.
    Mpc(Box<Mpc>),
}

impl std::fmt::Debug for Controller {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Controller::Policy(_) => f.write_str("Controller::Policy"),
            Controller::Mpc(m) => f.debug_tuple("Controller::Mpc").field(m).finish(),
        }
    }
}

/// Why an episode could not be run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EpisodeError {
    /// The environment refused the scenario.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The MPC baseline could not restore its snapshot of the episode.
    /// (The cause is in the message, not the error's `source`: a chain printer would show it
    /// twice.)
    #[error("MPC: {0}")]
    Mpc(DynamicError),
}

impl Controller {
    /// A built-in controller by name (one of [`BASELINES`]): no control, the UVLS relays
    /// with their default stages, the config's threshold rule, or its MPC.
    ///
    /// # Errors
    /// An unknown name, or an environment the controller cannot work with.
    pub fn baseline(name: &str, info: &EnvInfo, config: &EnvConfig) -> Result<Controller, String> {
        Ok(match name {
            "none" => Controller::Policy(Box::new(NoControl)),
            "uvls" => Controller::Policy(Box::new(Uvls::new(info, &DEFAULT_UVLS_STAGES)?)),
            "threshold" => Controller::Policy(Box::new(Threshold::new(info, config.threshold)?)),
            "mpc" => Controller::Mpc(Box::new(Mpc::new(info, config)?)),
            _ => {
                return Err(format!(
                    "unknown policy {name:?}; expected none, uvls, threshold, mpc or a policy.json of `fidvr train`"
                ))
            }
        })
    }

    /// Starts an episode of `scenario`.
    pub fn reset(&mut self, scenario: &FaultScenario) {
        match self {
            Controller::Policy(p) => p.reset(scenario),
            Controller::Mpc(m) => m.reset(scenario),
        }
    }

    /// The action for the running episode's present state (`obs` is its observation).
    ///
    /// # Errors
    /// MPC could not restore its snapshot.
    pub fn act(
        &mut self,
        env: &mut FidvrEnv,
        obs: &[f64],
        action: &mut [f64],
    ) -> Result<(), EpisodeError> {
        match self {
            Controller::Policy(p) => {
                p.act_at(env.simulator().time(), obs, action);
                Ok(())
            }
            Controller::Mpc(m) => m.act(env, action).map_err(EpisodeError::Mpc),
        }
    }

    /// What the MPC spent in this episode (`None` for a policy).
    pub fn mpc_stats(&self) -> Option<MpcStats> {
        match self {
            Controller::Mpc(m) => Some(m.stats()),
            Controller::Policy(_) => None,
        }
    }
}

/// One control step as recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct StepRecord {
    /// Time at the start of the step, s.
    pub start_s: f64,
    /// Time at its end, s.
    pub end_s: f64,
    /// Its reward.
    pub reward: f64,
    /// Load shed per action bus, MW.
    pub shed_mw: Vec<f64>,
    /// Wall time the controller took to decide the step's action, s.
    pub decision_s: f64,
    /// Network solutions in the step that stopped short of the tolerance
    /// ([`super::StepInfo::unconverged_network_solutions`]).
    pub unconverged_network_solutions: usize,
}

/// A recorded episode: the trajectory at every integration step from the reset on, and every
/// control step.
#[derive(Debug, Clone)]
pub struct EpisodeRecord {
    /// Bus voltages and machines.
    pub trajectory: Recorder,
    /// The control steps.
    pub steps: Vec<StepRecord>,
}

/// Runs one episode of `scenario` under `controller` and judges it. In full-length mode
/// ([`FidvrEnv::set_full_length`]) the run goes on to the end of the episode and the outcome
/// has the checks over the whole run as well as the reference episode (its prefix); otherwise
/// it ends where the reference ends it.
///
/// # Errors
/// A scenario the environment cannot run; MPC could not restore its snapshot.
pub fn run_episode(
    env: &mut FidvrEnv,
    controller: &mut Controller,
    scenario: &FaultScenario,
) -> Result<EpisodeOutcome, EpisodeError> {
    episode(env, controller, scenario, None, |_| {})
}

/// As [`run_episode`], recording the trajectory and the control steps; `progress` sees every
/// step.
///
/// # Errors
/// As [`run_episode`].
pub fn record_episode(
    env: &mut FidvrEnv,
    controller: &mut Controller,
    scenario: &FaultScenario,
    progress: impl FnMut(&Step),
) -> Result<(EpisodeOutcome, EpisodeRecord), EpisodeError> {
    let mut record = None;
    let outcome = episode(env, controller, scenario, Some(&mut record), progress)?;
    Ok((outcome, record.expect("recorded from the reset on")))
}

/// Samples the recording of one episode of `env` reserves: the reset's state, one per
/// integration step of the full run, and a few more for the partial steps that events between
/// grid points add (the test faults clear at 0.58 s), so that the recording never outgrows
/// its reserve and doubles.
pub fn record_samples(env: &FidvrEnv) -> usize {
    /// Partial steps an episode may add: a fault's start and its clearing, each off the grid,
    /// with room to spare.
    const PARTIAL_STEPS: usize = 8;
    let info = env.info();
    let episode_s = info.control_step_s * info.steps_per_episode as f64;
    (episode_s * f64::from(env.config().steps_per_second)).ceil() as usize + 1 + PARTIAL_STEPS
}

/// The episode loop. With `record`, the recording starts at the state after the reset.
fn episode(
    env: &mut FidvrEnv,
    controller: &mut Controller,
    scenario: &FaultScenario,
    mut record: Option<&mut Option<EpisodeRecord>>,
    mut progress: impl FnMut(&Step),
) -> Result<EpisodeOutcome, EpisodeError> {
    let mut obs = env.reset(scenario)?;
    controller.reset(scenario);
    let info = env.info();
    let mut judge = EpisodeJudge::new(info, scenario);
    let mut action = vec![1.0; info.action_size];
    if let Some(slot) = record.as_deref_mut() {
        let sim = env.simulator();
        let mut trajectory = Recorder::new(sim, record_samples(env));
        trajectory.record(sim);
        *slot = Some(EpisodeRecord {
            trajectory,
            steps: Vec::with_capacity(info.steps_per_episode),
        });
    }
    loop {
        let start_s = env.simulator().time();
        let decided = record.is_some().then(std::time::Instant::now);
        controller.act(env, &obs, &mut action)?;
        let decision_s = decided.map_or(0.0, |t| t.elapsed().as_secs_f64());
        let st = match record.as_deref_mut().and_then(Option::as_mut) {
            Some(r) => {
                let st = env.step_observed(&action, |s| r.trajectory.record(s));
                r.steps.push(StepRecord {
                    start_s,
                    end_s: st.info.time_s,
                    reward: st.reward,
                    shed_mw: st.info.shed_mw.clone(),
                    decision_s,
                    unconverged_network_solutions: st.info.unconverged_network_solutions,
                });
                st
            }
            None => env.step(&action),
        };
        judge.push(&st);
        progress(&st);
        if st.done {
            return Ok(judge.finish());
        }
        obs = st.obs;
    }
}
