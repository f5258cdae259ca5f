//! Conversions between wire messages and the learning core's types. Reals travel as `double`,
//! so a conversion there and back is exact.

use es_core::evaluation::ScenarioEvaluation;
use es_core::normalizer::{Normalizer, RunningStat};
use es_core::work::{RolloutTask, TaskOutcome, VersionContext};
use sim_core::env::{EpisodeEnd, EpisodeOutcome};

use prost::Message;

use crate::v1;

/// A parameter version for the wire (its vectors move: with a guided basis they are
/// megabytes).
pub fn version_to_wire(job_id: &str, c: VersionContext) -> v1::VersionData {
    v1::VersionData {
        job_id: job_id.to_string(),
        version: c.version,
        seed: c.seed,
        sigma: c.sigma,
        alpha: c.alpha,
        basis_k: c.basis_k as u32,
        basis: c.basis,
        params: c.params,
        normalizer_mean: c.normalizer.mean,
        normalizer_inv_std: c.normalizer.inv_std,
    }
}

/// A parameter version encoded once for all the workers that fetch it (an `EncodedVersion`'s
/// bytes).
pub fn encode_version(v: &v1::VersionData) -> prost::bytes::Bytes {
    v.encode_to_vec().into()
}

/// A fetched parameter version, decoded (sizes are checked by [`VersionContext::check`]).
///
/// # Errors
/// The bytes are not a `VersionData`.
pub fn decode_version(e: v1::EncodedVersion) -> Result<VersionContext, String> {
    v1::VersionData::decode(e.version_data)
        .map(version_from_wire)
        .map_err(|e| format!("not a parameter version: {e}"))
}

/// A parameter version from the wire (sizes are checked by [`VersionContext::check`]).
pub fn version_from_wire(v: v1::VersionData) -> VersionContext {
    VersionContext {
        version: v.version,
        seed: v.seed,
        sigma: v.sigma,
        alpha: v.alpha,
        basis_k: v.basis_k as usize,
        basis: v.basis,
        params: v.params,
        normalizer: Normalizer {
            mean: v.normalizer_mean,
            inv_std: v.normalizer_inv_std,
        },
    }
}

/// A rollout task for the wire (job, batch and index are set when its batch opens).
pub fn task_to_wire(t: &RolloutTask, version: u64, scenario_id: &str) -> v1::Task {
    v1::Task {
        version,
        perturbation: t
            .perturbation
            .map(|(direction, sign)| v1::Perturbation { direction, sign }),
        scenario_id: scenario_id.to_string(),
        latent: t.latent.clone(),
        record_stats: t.record_stats,
        ..Default::default()
    }
}

/// Observation statistics for the wire.
pub fn stats_to_wire(s: &RunningStat) -> v1::RunningStat {
    v1::RunningStat {
        n: s.n,
        mean: s.mean.clone(),
        m2: s.m2.clone(),
    }
}

/// A task's outcome for the wire.
pub fn outcome_to_wire(task: &v1::Task, o: &TaskOutcome) -> v1::TaskResult {
    v1::TaskResult {
        job_id: task.job_id.clone(),
        batch: task.batch,
        index: task.index,
        reward: o.reward,
        failed: o.failed,
        steps: o.steps,
        shed_mw: o.shed_mw,
        stats: o.stats.as_ref().map(stats_to_wire),
        error: String::new(),
        evaluation: o.evaluation.as_ref().map(evaluation_to_wire),
    }
}

/// A scenario's evaluation for the wire.
pub fn evaluation_to_wire(e: &ScenarioEvaluation) -> v1::ScenarioEvaluation {
    let o = &e.outcome;
    v1::ScenarioEvaluation {
        reward: o.reward,
        steps: o.steps as u32,
        end: match o.end {
            None => v1::EpisodeEnd::Unspecified,
            Some(EpisodeEnd::TimeUp) => v1::EpisodeEnd::TimeUp,
            Some(EpisodeEnd::Failed) => v1::EpisodeEnd::Failed,
            Some(EpisodeEnd::Stopped) => v1::EpisodeEnd::Stopped,
            Some(EpisodeEnd::Diverged) => v1::EpisodeEnd::Diverged,
        } as i32,
        failed: o.failed,
        shed_mw: o.shed_mw,
        failed_sustained: o.failed_sustained,
        failed_paper_rule: o.failed_paper_rule,
        min_voltage_late_pu: o.min_voltage_late_pu,
        min_voltage_sustained_pu: o.min_voltage_sustained_pu,
        shed_full_mw: o.shed_full_mw,
        full_steps: o.full_steps as u32,
        diverged: o.diverged.clone(),
        adaptation_rollouts: e.adaptation_rollouts as u32,
        unconverged_network_solutions: u32::try_from(o.unconverged_network_solutions)
            .unwrap_or(u32::MAX),
    }
}

/// A scenario's evaluation from the wire.
///
/// # Errors
/// An unknown episode end.
pub fn evaluation_from_wire(e: v1::ScenarioEvaluation) -> Result<ScenarioEvaluation, String> {
    let end = match v1::EpisodeEnd::try_from(e.end) {
        Ok(v1::EpisodeEnd::Unspecified) => None,
        Ok(v1::EpisodeEnd::TimeUp) => Some(EpisodeEnd::TimeUp),
        Ok(v1::EpisodeEnd::Failed) => Some(EpisodeEnd::Failed),
        Ok(v1::EpisodeEnd::Stopped) => Some(EpisodeEnd::Stopped),
        Ok(v1::EpisodeEnd::Diverged) => Some(EpisodeEnd::Diverged),
        Err(_) => return Err(format!("evaluation: unknown episode end {}", e.end)),
    };
    Ok(ScenarioEvaluation {
        outcome: EpisodeOutcome {
            reward: e.reward,
            steps: e.steps as usize,
            end,
            failed: e.failed,
            shed_mw: e.shed_mw,
            failed_sustained: e.failed_sustained,
            failed_paper_rule: e.failed_paper_rule,
            min_voltage_late_pu: e.min_voltage_late_pu,
            min_voltage_sustained_pu: e.min_voltage_sustained_pu,
            shed_full_mw: e.shed_full_mw,
            full_steps: e.full_steps as usize,
            diverged: e.diverged,
            unconverged_network_solutions: e.unconverged_network_solutions as usize,
        },
        adaptation_rollouts: e.adaptation_rollouts as usize,
    })
}

/// Why a task result was not taken.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ResultError {
    /// The worker says it could not run the task (its `error` field).
    #[error("{0}")]
    Task(String),
    /// The result does not fit its task or holds values no simulation produces.
    #[error("invalid result: {0}")]
    Invalid(String),
}

/// Largest magnitude a result's reward, shed or observation mean may have.
pub const MAX_RESULT_MAGNITUDE: f64 = 1e9;

/// Longest task error kept, bytes (longer ones are cut).
pub const MAX_TASK_ERROR_BYTES: usize = 4096;

/// A task's outcome from the wire, checked against the task it answers: finite values within
/// [`MAX_RESULT_MAGNITUDE`], the
/// evaluation exactly when the task was one, observation statistics exactly when asked for,
/// of the job's `observation` size, one sample per control step, with `m2 >= 0`.
///
/// # Errors
/// [`ResultError::Task`] when the worker reported an error; [`ResultError::Invalid`] for a
/// result that cannot be a simulation's.
pub fn outcome_from_wire(
    r: v1::TaskResult,
    task: &v1::Task,
    observation: usize,
) -> Result<TaskOutcome, ResultError> {
    let invalid = |m: String| Err(ResultError::Invalid(m));
    if !r.error.is_empty() {
        // Bounded: it is logged and may end up in the job's record.
        let mut message = r.error;
        if message.len() > MAX_TASK_ERROR_BYTES {
            let mut cut = MAX_TASK_ERROR_BYTES;
            while !message.is_char_boundary(cut) {
                cut -= 1;
            }
            message.truncate(cut);
            message.push_str(" [...]");
        }
        return Err(ResultError::Task(message));
    }
    // Finite is not enough: a reward of 1e308 would make the update's parameters infinite,
    // and statistics near it would overflow when merged. The bounds are far beyond anything an
    // episode produces (rewards of order 1e5, shed in thousands of MW, observations in pu).
    if !(r.reward.is_finite() && r.reward.abs() <= MAX_RESULT_MAGNITUDE) {
        return invalid(format!("reward {}", r.reward));
    }
    if !(r.shed_mw.is_finite() && (0.0..=MAX_RESULT_MAGNITUDE).contains(&r.shed_mw)) {
        return invalid(format!("shed {} MW", r.shed_mw));
    }
    let stats = match (r.stats, task.record_stats) {
        (None, false) => None,
        (None, true) => {
            return invalid("no observation statistics; the task asked for them".into())
        }
        (Some(_), false) => {
            return invalid("observation statistics the task did not ask for".into())
        }
        (Some(s), true) => {
            if s.mean.len() != observation || s.m2.len() != observation {
                return invalid(format!(
                    "observation statistics of {} and {} values, the observation has {observation}",
                    s.mean.len(),
                    s.m2.len()
                ));
            }
            if s.n != u64::from(r.steps) || s.n == 0 {
                return invalid(format!(
                    "observation statistics of {} samples for {} control steps",
                    s.n, r.steps
                ));
            }
            let bound = MAX_RESULT_MAGNITUDE * MAX_RESULT_MAGNITUDE * s.n as f64;
            if !(s
                .mean
                .iter()
                .all(|x| x.is_finite() && x.abs() <= MAX_RESULT_MAGNITUDE)
                && s.m2.iter().all(|x| x.is_finite() && *x <= bound))
            {
                return invalid("non-finite or out-of-range observation statistics".into());
            }
            if s.m2.iter().any(|&x| x < 0.0) {
                return invalid("negative squared deviations (m2) in the statistics".into());
            }
            Some(RunningStat {
                n: s.n,
                mean: s.mean,
                m2: s.m2,
            })
        }
    };
    let evaluation = match (r.evaluation, task.evaluation) {
        (None, false) => None,
        (None, true) => return invalid("a plain rollout for an evaluation task".into()),
        (Some(_), false) => return invalid("an evaluation for a rollout task".into()),
        (Some(e), true) => {
            let e = evaluation_from_wire(e).map_err(ResultError::Invalid)?;
            let o = &e.outcome;
            if !(o.reward.is_finite() && o.shed_mw.is_finite() && o.shed_full_mw.is_finite()) {
                return invalid("non-finite reward or shed load in the evaluation".into());
            }
            if e.adaptation_rollouts > task.adaptation_budget as usize {
                return invalid(format!(
                    "{} adaptation rollouts, the budget was {}",
                    e.adaptation_rollouts, task.adaptation_budget
                ));
            }
            Some(e)
        }
    };
    Ok(TaskOutcome {
        reward: r.reward,
        failed: r.failed,
        steps: r.steps,
        shed_mw: r.shed_mw,
        stats,
        evaluation,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The message a result with these statistics gets (`None`: accepted).
    fn verdict(mean: Vec<f64>, m2: Vec<f64>) -> Option<String> {
        let task = v1::Task {
            record_stats: true,
            ..Default::default()
        };
        let r = v1::TaskResult {
            reward: -1.0,
            steps: 4,
            stats: Some(v1::RunningStat { n: 4, mean, m2 }),
            ..Default::default()
        };
        match outcome_from_wire(r, &task, 2) {
            Ok(_) => None,
            Err(ResultError::Invalid(m) | ResultError::Task(m)) => Some(m),
        }
    }

    #[test]
    fn an_evaluation_goes_there_and_back_whole() {
        let e = ScenarioEvaluation {
            outcome: EpisodeOutcome {
                reward: -1234.5,
                steps: 52,
                end: Some(EpisodeEnd::Stopped),
                failed: false,
                shed_mw: 410.25,
                failed_sustained: Some(true),
                failed_paper_rule: true,
                min_voltage_late_pu: Some(0.87),
                min_voltage_sustained_pu: Some(0.88),
                shed_full_mw: 512.5,
                full_steps: 100,
                diverged: None,
                unconverged_network_solutions: 37,
            },
            adaptation_rollouts: 24,
        };
        let back = evaluation_from_wire(evaluation_to_wire(&e)).unwrap();
        assert_eq!(back, e);
    }

    #[test]
    fn observation_statistics_are_checked_value_by_value() {
        assert_eq!(verdict(vec![1.0, -0.5], vec![0.0, 2.0]), None);
        let out_of_range = Some("non-finite or out-of-range observation statistics".to_string());
        let negative = Some("negative squared deviations (m2) in the statistics".to_string());
        assert_eq!(verdict(vec![f64::NAN, 0.0], vec![0.0, 0.0]), out_of_range);
        assert_eq!(
            verdict(vec![f64::INFINITY, 0.0], vec![0.0, 0.0]),
            out_of_range
        );
        assert_eq!(verdict(vec![2e9, 0.0], vec![0.0, 0.0]), out_of_range);
        assert_eq!(verdict(vec![0.0, 0.0], vec![0.0, f64::NAN]), out_of_range);
        assert_eq!(
            verdict(vec![0.0, 0.0], vec![f64::NEG_INFINITY, 0.0]),
            out_of_range
        );
        assert_eq!(verdict(vec![0.0, 0.0], vec![0.0, 1e30]), out_of_range);
        assert_eq!(verdict(vec![0.0, 0.0], vec![-1.0, 0.0]), negative);
        // A negative m2 beside an out-of-range mean reports the range.
        assert_eq!(verdict(vec![f64::NAN, 0.0], vec![-1.0, 0.0]), out_of_range);
    }
}
