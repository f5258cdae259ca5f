//! One evaluation of a trained policy on a scenario, the same wherever it runs: `fidvr
//! evaluate` calls [`evaluate_scenario`] on its threads, the coordinator's `Evaluate` plans
//! each scenario's latent with [`latent_plan`] and its workers run [`evaluate_planned`]. The
//! same policy, scenario and adaptation budget give the same bits everywhere.
//!
//! **The latent rule** ([`latent_plan`]): a scenario the policy was trained on uses its
//! training latent; any other scenario, when the policy reads a latent (MSO) and the budget is
//! positive, the latent that a CMA-ES search (weights frozen) finds within exactly `budget`
//! rollouts, starting from the mean training latent, with the seed
//! [`adaptation_seed`]`(scenario id)` and stream 0 (so the result does not depend on the
//! scenario set, its order or the thread) and the CMA-ES step and box the policy was trained
//! with (its provenance's `[mso] sigma` and `bounds`; the defaults without provenance);
//! otherwise the mean training latent. Never a zero latent (unless the policy has no training
//! latents at all). The search scores each candidate by the reward of its reference episode
//! (early end, the reward training uses).
//!
//! **The judged run**: the chosen latent, one full-length episode
//! (`Environment::set_full_length`), judged by `sim_core::env::EpisodeJudge` as every
//! baseline is (`sim_core::env::run_episode`): the reward, steps and end are the reference
//! episode's (the run's prefix), and a divergence gives its step the failure reward, ends the
//! run and fails the reference rule, the sustained check and the paper's rule alike.
//!
//! The learned policy acts through [`LearnedPolicy`], a `sim_core::env::Policy`, with the
//! mask timed by the environment's clock exactly as in training rollouts.

use std::sync::Arc;

use serde::{Deserialize, Serialize};
use sim_core::env::{EnvError, EnvInfo, Environment, EpisodeJudge, EpisodeOutcome, Policy};
use sim_core::scenario::FaultScenario;

use crate::mask::MaskKind;
use crate::mso::{search_latent, MsoConfig};
use crate::policy::LstmPolicy;
use crate::rollout::{RolloutBuffers, RolloutSpec};
use crate::train::TrainedPolicy;

/// The largest adaptation budget (rollouts per scenario) an evaluation accepts.
pub const MAX_ADAPTATION_BUDGET: usize = 1000;

/// Why an evaluation could not run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EvaluationError {
    /// The policy does not fit the environment (or itself).
    #[error("the policy does not fit: {0}")]
    Mismatch(String),
    /// The environment refused the scenario.
    #[error(transparent)]
    Env(#[from] EnvError),
}

/// Checks that `tp` is consistent, fits the environment described by `info` and was trained
/// for it ([`TrainedPolicy::check_environment`]): what a policy read from a file must pass.
///
/// # Errors
/// The first part that does not fit.
pub fn check_fits(tp: &TrainedPolicy, info: &EnvInfo) -> Result<(), EvaluationError> {
    check_shape(tp, info)?;
    tp.check_environment(&info.config, &info.case_digest, &info.settings)
        .map_err(EvaluationError::Mismatch)
}

/// Checks that `tp` is consistent and fits the environment described by `info` (sizes and
/// action buses), whatever environment it was trained for: what acting needs. A policy
/// deliberately evaluated on another environment (`fidvr evaluate --other-environment`)
/// passes this and not [`check_fits`].
///
/// # Errors
/// The first part that does not fit.
pub fn check_shape(tp: &TrainedPolicy, info: &EnvInfo) -> Result<(), EvaluationError> {
    tp.check().map_err(EvaluationError::Mismatch)?;
    if tp.shape.observation != info.observation_size || tp.shape.actions != info.action_size {
        return Err(EvaluationError::Mismatch(format!(
            "the policy was trained for {} observations and {} actions; this environment has {} and {}",
            tp.shape.observation, tp.shape.actions, info.observation_size, info.action_size
        )));
    }
    info.action_voltage_index()
        .map_err(EvaluationError::Mismatch)?;
    if tp.shape.latent > 0 {
        search_config(tp, 1)?;
    }
    Ok(())
}

/// The settings of a test-time latent search of `tp` with `evaluations` rollouts: the CMA-ES
/// step and box it was trained with (its provenance's `[mso] sigma` and `bounds`), the
/// defaults for a policy without provenance (an older file).
///
/// # Errors
/// A recorded step or box a search cannot use (a file edited by hand).
fn search_config(tp: &TrainedPolicy, evaluations: usize) -> Result<MsoConfig, EvaluationError> {
    let default = MsoConfig::default();
    let (sigma, bounds) = match &tp.provenance {
        Some(p) => (p.training.mso.sigma, p.training.mso.bounds),
        None => (default.sigma, default.bounds),
    };
    let config = MsoConfig {
        latent_dim: tp.shape.latent,
        evaluations,
        sigma,
        bounds,
        ..default
    };
    config.check_search().map_err(|(field, message)| {
        EvaluationError::Mismatch(format!(
            "its provenance's training config mso.{field}: {message}"
        ))
    })?;
    Ok(config)
}

/// A trained policy behind the baselines' interface: normalization, LSTM with the latent,
/// mask, exactly as a training rollout acts (the same code).
#[derive(Debug, Clone)]
pub struct LearnedPolicy {
    tp: Arc<TrainedPolicy>,
    policy: LstmPolicy,
    buffers: RolloutBuffers,
    index: Vec<usize>,
    latent: Vec<f64>,
    control_step_s: f64,
    t_clear: f64,
    steps: usize,
}

impl LearnedPolicy {
    /// The policy `tp` with `latent`, for the environment described by `info`.
    ///
    /// # Errors
    /// The policy does not fit the environment, or the latent the policy. Whether it was
    /// trained for this environment is checked where it is read ([`check_fits`]).
    pub fn new(
        tp: Arc<TrainedPolicy>,
        info: &EnvInfo,
        latent: Vec<f64>,
    ) -> Result<LearnedPolicy, EvaluationError> {
        check_shape(&tp, info)?;
        check_latent(&tp, &latent)?;
        let policy = LstmPolicy::new(tp.shape);
        Ok(LearnedPolicy {
            buffers: RolloutBuffers::new(&policy),
            index: info
                .action_voltage_index()
                .map_err(EvaluationError::Mismatch)?,
            policy,
            latent,
            control_step_s: info.control_step_s,
            t_clear: 0.0,
            steps: 0,
            tp,
        })
    }

    /// The policy with the latent that [`latent_plan`] gives `scenario` without a search.
    ///
    /// # Errors
    /// As [`LearnedPolicy::new`].
    pub fn for_scenario(
        tp: Arc<TrainedPolicy>,
        info: &EnvInfo,
        scenario: &FaultScenario,
    ) -> Result<LearnedPolicy, EvaluationError> {
        let latent = latent_plan(&tp, &scenario.id, 0).latent;
        LearnedPolicy::new(tp, info, latent)
    }

    /// The latent it reads.
    pub fn latent(&self) -> &[f64] {
        &self.latent
    }

    /// The mask it acts under.
    pub fn mask(&self) -> MaskKind {
        self.tp.mask
    }

    /// The trainable mask's criterion `[Vth1, Vth2, Vth3, t1, t2]` of the last decision (the
    /// policy's own outputs; empty for a policy without one).
    pub fn criteria(&self) -> &[f64] {
        self.buffers.criteria()
    }

    /// Reads `latent` from the next episode on.
    ///
    /// # Errors
    /// A latent of the wrong length or with non-finite values.
    pub fn set_latent(&mut self, latent: Vec<f64>) -> Result<(), EvaluationError> {
        check_latent(&self.tp, &latent)?;
        self.latent = latent;
        Ok(())
    }
}

fn check_latent(tp: &TrainedPolicy, latent: &[f64]) -> Result<(), EvaluationError> {
    if latent.len() != tp.shape.latent {
        return Err(EvaluationError::Mismatch(format!(
            "a latent of {} values for a policy that reads {}",
            latent.len(),
            tp.shape.latent
        )));
    }
    if latent.iter().any(|v| !v.is_finite()) {
        return Err(EvaluationError::Mismatch(
            "a latent with non-finite values".into(),
        ));
    }
    Ok(())
}

impl Policy for LearnedPolicy {
    fn reset(&mut self, scenario: &FaultScenario) {
        self.buffers.reset();
        self.steps = 0;
        self.t_clear = scenario.fault_start_s + scenario.fault_duration_s;
    }

    /// Without the environment's clock: the time counted in control steps (which can differ
    /// from the clock in the last bits; episode loops call `act_at`).
    fn act(&mut self, obs: &[f64], action: &mut [f64]) {
        self.act_at(self.steps as f64 * self.control_step_s, obs, action);
    }

    fn act_at(&mut self, time_s: f64, obs: &[f64], action: &mut [f64]) {
        let spec = RolloutSpec {
            policy: &self.policy,
            params: &self.tp.params,
            normalizer: &self.tp.normalizer,
            latent: &self.latent,
            mask: self.tp.mask,
            action_voltage_index: &self.index,
            max_steps: 0,
        };
        self.buffers.act(&spec, obs, time_s - self.t_clear);
        action.copy_from_slice(self.buffers.actions());
        self.steps += 1;
    }
}

/// Where the latent of a scenario's evaluation comes from: this latent, searched from when
/// `search_budget` is positive (see the module's latent rule).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatentPlan {
    /// The training latent, the mean training latent, or the search's start (the mean).
    pub latent: Vec<f64>,
    /// Rollouts of the CMA-ES search (0: use `latent` as it is).
    pub search_budget: usize,
}

/// The latent rule for scenario `scenario_id` with `budget` adaptation rollouts.
pub fn latent_plan(tp: &TrainedPolicy, scenario_id: &str, budget: usize) -> LatentPlan {
    if let Some(l) = tp.latents.latents.get(scenario_id) {
        return LatentPlan {
            latent: l.clone(),
            search_budget: 0,
        };
    }
    LatentPlan {
        latent: tp.latents.mean(),
        search_budget: if tp.shape.latent > 0 { budget } else { 0 },
    }
}

/// The seed of the test-time latent search of a scenario: FNV-1a (64-bit) of its id.
pub fn adaptation_seed(scenario_id: &str) -> u64 {
    scenario_id.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// The latent the rule gives `scenario` (searching on `env` when it must) and the rollouts
/// spent finding it.
///
/// # Errors
/// The policy does not fit, or the environment cannot run the scenario.
pub fn latent_for<E: Environment + ?Sized>(
    env: &mut E,
    info: &EnvInfo,
    tp: &Arc<TrainedPolicy>,
    scenario: &FaultScenario,
    budget: usize,
) -> Result<(Vec<f64>, usize), EvaluationError> {
    let plan = latent_plan(tp, &scenario.id, budget);
    let mut learned = LearnedPolicy::new(Arc::clone(tp), info, plan.latent.clone())?;
    adapt(env, info, &mut learned, scenario, &plan)
}

// What an evaluation of one scenario came to: defined with the work a worker returns (an
// evaluation task carries it back), so that `work` does not depend on this module.
pub use crate::work::ScenarioEvaluation;

/// Evaluates `tp` on `scenario` with `budget` adaptation rollouts: the latent rule, then the
/// judged full-length run (see the module documentation). Leaves `env` in reference mode
/// (full length off, what training rollouts expect).
///
/// # Errors
/// The policy does not fit, or the environment cannot run the scenario.
pub fn evaluate_scenario<E: Environment + ?Sized>(
    env: &mut E,
    info: &EnvInfo,
    tp: &Arc<TrainedPolicy>,
    scenario: &FaultScenario,
    budget: usize,
) -> Result<ScenarioEvaluation, EvaluationError> {
    let plan = latent_plan(tp, &scenario.id, budget);
    evaluate_planned(env, info, Arc::clone(tp), scenario, &plan)
}

/// As [`evaluate_scenario`], with the latent already planned (what a worker gets).
///
/// # Errors
/// As [`evaluate_scenario`].
pub fn evaluate_planned<E: Environment + ?Sized>(
    env: &mut E,
    info: &EnvInfo,
    tp: Arc<TrainedPolicy>,
    scenario: &FaultScenario,
    plan: &LatentPlan,
) -> Result<ScenarioEvaluation, EvaluationError> {
    let mut learned = LearnedPolicy::new(tp, info, plan.latent.clone())?;
    let (latent, adaptation_rollouts) = adapt(env, info, &mut learned, scenario, plan)?;
    learned.set_latent(latent)?;
    env.set_full_length(true);
    let outcome = judged_episode(env, info, &mut learned, scenario);
    env.set_full_length(false);
    let outcome = outcome?;
    Ok(ScenarioEvaluation {
        outcome,
        adaptation_rollouts,
    })
}

/// Carries out `plan` with `learned`: its latent, or the search's best and the rollouts it
/// spent.
fn adapt<E: Environment + ?Sized>(
    env: &mut E,
    info: &EnvInfo,
    learned: &mut LearnedPolicy,
    scenario: &FaultScenario,
    plan: &LatentPlan,
) -> Result<(Vec<f64>, usize), EvaluationError> {
    if plan.search_budget == 0 {
        return Ok((plan.latent.clone(), 0));
    }
    let config = search_config(learned.tp.as_ref(), plan.search_budget)?;
    env.set_full_length(false);
    let mut rollouts = 0;
    let mut error = None;
    let (best, _) = search_latent(
        |candidates| {
            candidates
                .iter()
                .map(|c| {
                    if error.is_some() {
                        return f64::NEG_INFINITY;
                    }
                    rollouts += 1;
                    let run = match learned.set_latent(c.clone()) {
                        Ok(()) => judged_episode(env, info, learned, scenario).map_err(Into::into),
                        Err(e) => Err(e),
                    };
                    match run {
                        Ok(o) => o.reward,
                        Err(e) => {
                            error = Some(e);
                            f64::NEG_INFINITY
                        }
                    }
                })
                .collect()
        },
        plan.latent.clone(),
        &config,
        adaptation_seed(&scenario.id),
        0,
    );
    match error {
        Some(e) => Err(e),
        None => Ok((best, rollouts)),
    }
}

/// One episode of `policy` in the environment's present mode, judged.
fn judged_episode<E: Environment + ?Sized>(
    env: &mut E,
    info: &EnvInfo,
    policy: &mut dyn Policy,
    scenario: &FaultScenario,
) -> Result<EpisodeOutcome, EnvError> {
    let mut obs = env.reset(scenario)?;
    policy.reset(scenario);
    let mut judge = EpisodeJudge::new(info, scenario);
    let mut action = vec![1.0; info.action_size];
    // The clock after a reset; then each step's end.
    let mut time_s = 0.0;
    loop {
        policy.act_at(time_s, &obs, &mut action);
        let st = env.step(&action);
        judge.push(&st);
        if st.done {
            return Ok(judge.finish());
        }
        time_s = st.info.time_s;
        obs = st.obs;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mask::MaskKind;
    use crate::mso::LatentTable;
    use crate::noise::{fill_normal, Domain};
    use crate::normalizer::Normalizer;
    use crate::policy::PolicyShape;
    use crate::rollout::rollout;
    use sim_core::env::{EnvConfig, FidvrEnv, Step};

    /// The FIDVR environment (pf1 and pf2 only), counting its episodes.
    struct Counting {
        env: FidvrEnv,
        resets: usize,
    }

    impl Environment for Counting {
        fn observation_size(&self) -> usize {
            self.env.observation_size()
        }
        fn action_size(&self) -> usize {
            self.env.action_size()
        }
        fn reset(&mut self, scenario: &FaultScenario) -> Result<Vec<f64>, EnvError> {
            self.resets += 1;
            self.env.reset(scenario)
        }
        fn step(&mut self, action: &[f64]) -> Step {
            Environment::step(&mut self.env, action)
        }
        fn set_full_length(&mut self, on: bool) {
            Environment::set_full_length(&mut self.env, on);
        }
    }

    fn environment() -> (Counting, EnvInfo) {
        let mut config = EnvConfig::builtin("rlgc").unwrap();
        config.operating_points = vec!["pf1".into(), "pf2".into()];
        let env = FidvrEnv::new(&config).unwrap();
        let info = env.info().clone();
        (Counting { env, resets: 0 }, info)
    }

    /// A small trainable-mask policy with random weights (it sheds somewhere) and two-value
    /// latents for two training scenarios.
    fn policy(info: &EnvInfo, latent: usize) -> Arc<TrainedPolicy> {
        let shape = PolicyShape {
            observation: info.observation_size,
            latent,
            lstm: 4,
            fc: 4,
            actions: info.action_size,
            criteria: 5,
        };
        let mut params = vec![0.0; shape.n_params()];
        fill_normal(3, Domain::Init, 0, 0, &mut params);
        params.iter_mut().for_each(|p| *p *= 0.5);
        let mut normalizer = Normalizer::identity(shape.observation);
        let n_v = info.observed_buses.len();
        normalizer.mean[..n_v].iter_mut().for_each(|m| *m = 1.0);
        normalizer.inv_std[..n_v].iter_mut().for_each(|s| *s = 10.0);
        let mut latents = LatentTable::new(latent, []);
        if latent > 0 {
            latents
                .latents
                .insert("train/pf1/bus3".into(), vec![0.6, -0.4]);
            latents
                .latents
                .insert("train/pf2/bus23".into(), vec![-0.2, 0.8]);
        }
        Arc::new(TrainedPolicy {
            shape,
            params,
            normalizer,
            mask: MaskKind::Trainable,
            latents,
            provenance: None,
        })
    }

    fn scenario(id: &str) -> FaultScenario {
        FaultScenario::by_id(id).unwrap()
    }

    #[test]
    fn a_training_scenario_uses_its_training_latent_whatever_the_budget() {
        let (mut env, info) = environment();
        let tp = policy(&info, 2);
        let s = scenario("train/pf1/bus3");
        let (latent, rollouts) = latent_for(&mut env, &info, &tp, &s, 7).unwrap();
        assert_eq!((latent, rollouts, env.resets), (vec![0.6, -0.4], 0, 0));
    }

    #[test]
    fn an_unseen_scenario_without_budget_uses_the_mean_training_latent() {
        let (mut env, info) = environment();
        let tp = policy(&info, 2);
        let s = scenario("test/pf1/bus26");
        let (latent, rollouts) = latent_for(&mut env, &info, &tp, &s, 0).unwrap();
        assert_eq!(latent, tp.latents.mean());
        assert!((latent[0] - 0.2).abs() < 1e-15 && (latent[1] - 0.2).abs() < 1e-15);
        assert_eq!((rollouts, env.resets), (0, 0));
        // A policy without latents never searches.
        let plain = policy(&info, 0);
        let (latent, rollouts) = latent_for(&mut env, &info, &plain, &s, 7).unwrap();
        assert_eq!((latent.len(), rollouts, env.resets), (0, 0, 0));
    }

    #[test]
    fn an_unseen_scenario_with_a_budget_spends_exactly_that_many_rollouts() {
        let (mut env, info) = environment();
        let tp = policy(&info, 2);
        let s = scenario("test/pf2/bus3");
        // A population of 6 at two dimensions: 7 is one generation and one more candidate.
        for budget in [1, 7] {
            env.resets = 0;
            let (latent, rollouts) = latent_for(&mut env, &info, &tp, &s, budget).unwrap();
            assert_eq!((rollouts, env.resets), (budget, budget));
            assert!(
                latent.iter().all(|x| (-1.0..=1.0).contains(x)),
                "{latent:?}"
            );
        }
        // The judged run comes on top, and the same call gives the same bits.
        env.resets = 0;
        let a = evaluate_scenario(&mut env, &info, &tp, &s, 7).unwrap();
        assert_eq!((a.adaptation_rollouts, env.resets), (7, 8));
        let b = evaluate_scenario(&mut env, &info, &tp, &s, 7).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.outcome.full_steps, info.steps_per_episode);
    }

    #[test]
    fn the_adapter_acts_as_a_training_rollout_bit_for_bit() {
        // The reward of the judged run is the reference reward a training rollout with the
        // same latent gets: the adapter masks on the environment's clock as rollouts do.
        let (mut env, info) = environment();
        let tp = policy(&info, 2);
        let s = scenario("train/pf2/bus23");
        let e = evaluate_scenario(&mut env, &info, &tp, &s, 0).unwrap();
        let lstm = LstmPolicy::new(tp.shape);
        let index = info.action_voltage_index().unwrap();
        let spec = RolloutSpec {
            policy: &lstm,
            params: &tp.params,
            normalizer: &tp.normalizer,
            latent: &tp.latents.latents["train/pf2/bus23"],
            mask: tp.mask,
            action_voltage_index: &index,
            max_steps: 0,
        };
        env.set_full_length(false);
        let mut shed = 0.0;
        let r = rollout(
            &mut env,
            &s,
            &spec,
            &mut RolloutBuffers::new(&lstm),
            None,
            |v| shed += v.info.shed_mw.iter().sum::<f64>(),
        )
        .unwrap();
        assert!(shed > 0.0, "the test policy should shed");
        assert_eq!(e.outcome.reward.to_bits(), r.reward.to_bits());
        assert_eq!((e.outcome.steps, e.outcome.failed), (r.steps, r.failed));
    }

    #[test]
    fn a_policy_that_does_not_fit_is_refused_not_run() {
        let (_, info) = environment();
        let good = policy(&info, 2);
        let mut tp = (*good).clone();
        tp.shape.criteria = 0;
        tp.params.truncate(tp.shape.n_params());
        let e = LearnedPolicy::new(Arc::new(tp), &info, vec![0.0; 2]).unwrap_err();
        assert!(e.to_string().contains("trainable mask"), "{e}");
        let e = LearnedPolicy::new(Arc::clone(&good), &info, vec![0.0; 3]).unwrap_err();
        assert!(e.to_string().contains("latent of 3 values"), "{e}");
    }

    /// `tp` with a provenance whose training config has these `[mso] sigma` and `bounds`.
    fn trained_with(tp: &TrainedPolicy, sigma: f64, bounds: (f64, f64)) -> Arc<TrainedPolicy> {
        let mut training = crate::train::TrainConfig::from_toml(
            "method = \"guided-meta-es-tam\"\niterations = 1\nscenarios_per_direction = 1\n\
             [mso]\nlatent_dim = 2\n",
        )
        .unwrap();
        training.mso.sigma = sigma;
        training.mso.bounds = bounds;
        let mut tp = tp.clone();
        tp.provenance = Some(crate::train::Provenance {
            method: training.method,
            seed: 0,
            iteration: 1,
            environment: "rlgc".into(),
            case_digest: String::new(),
            environment_settings: None,
            fidvr_version: String::new(),
            training,
        });
        Arc::new(tp)
    }

    #[test]
    fn the_search_uses_the_step_and_box_the_policy_was_trained_with() {
        let (mut env, info) = environment();
        let plain = policy(&info, 2);
        let s = scenario("test/pf2/bus3");
        let (a, _) = latent_for(&mut env, &info, &plain, &s, 7).unwrap();
        // Trained with the defaults: the same bits as a policy without provenance.
        let defaults = MsoConfig::default();
        let same = trained_with(&plain, defaults.sigma, defaults.bounds);
        assert_eq!(latent_for(&mut env, &info, &same, &s, 7).unwrap().0, a);
        // Trained in a smaller box with a smaller step: the search stays in that box.
        let narrow = trained_with(&plain, 0.05, (-0.1, 0.3));
        let (b, rollouts) = latent_for(&mut env, &info, &narrow, &s, 7).unwrap();
        assert_eq!(rollouts, 7);
        assert_ne!(b, a);
        assert!(b.iter().all(|x| (-0.1..=0.3).contains(x)), "{b:?}");
        // A provenance edited to a box a search cannot use is refused, not a panic.
        for (sigma, bounds) in [
            (0.3, (1.0, -1.0)),
            (f64::NAN, (-1.0, 1.0)),
            (0.0, (-1.0, 1.0)),
        ] {
            let bad = trained_with(&plain, sigma, bounds);
            let e = latent_for(&mut env, &info, &bad, &s, 7).unwrap_err();
            assert!(e.to_string().contains("mso."), "{e}");
            assert!(check_shape(&bad, &info).is_err());
        }
    }

    #[test]
    fn the_search_seed_depends_on_the_scenario_id_only() {
        assert_eq!(adaptation_seed(""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(adaptation_seed("a"), 0xaf63_dc4c_8601_ec8c);
        assert_ne!(
            adaptation_seed("test/pf1/bus3"),
            adaptation_seed("test/pf1/bus4")
        );
    }
}
