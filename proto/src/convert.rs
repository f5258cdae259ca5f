//! Conversions between wire messages and the learning core's types. Reals travel as `double`,
//! so a conversion there and back is exact.

use es_core::evaluation::ScenarioEvaluation;
use es_core::normalizer::{Normalizer, RunningStat};
use es_core::work::{RolloutTask, TaskOutcome, VersionContext};
use sim_core::env::{EpisodeEnd, EpisodeOutcome};

use crate::v1;

/// A parameter version for the wire.
pub fn version_to_wire(job_id: &str, c: &VersionContext) -> v1::VersionData {
    v1::VersionData {
        job_id: job_id.to_string(),
        version: c.version,
        seed: c.seed,
        sigma: c.sigma,
        alpha: c.alpha,
        basis_k: c.basis_k as u32,
        basis: c.basis.clone(),
        params: c.params.clone(),
        normalizer_mean: c.normalizer.mean.clone(),
        normalizer_inv_std: c.normalizer.inv_std.clone(),
    }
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
        },
        adaptation_rollouts: e.adaptation_rollouts as usize,
    })
}

/// A task's outcome from the wire; `observation` is the job's observation size, which the
/// statistics must match.
///
/// # Errors
/// The worker reported an error, or statistics of the wrong size or non-finite values.
pub fn outcome_from_wire(r: v1::TaskResult, observation: usize) -> Result<TaskOutcome, String> {
    if !r.error.is_empty() {
        return Err(r.error);
    }
    let stats = match r.stats {
        None => None,
        Some(s) => {
            if s.mean.len() != observation || s.m2.len() != observation {
                return Err(format!(
                    "observation statistics of {} values, the observation has {observation}",
                    s.mean.len()
                ));
            }
            if !s.mean.iter().chain(&s.m2).all(|x| x.is_finite()) {
                return Err("non-finite observation statistics".into());
            }
            Some(RunningStat {
                n: s.n,
                mean: s.mean,
                m2: s.m2,
            })
        }
    };
    if r.reward.is_nan() {
        return Err("a NaN reward".into());
    }
    let evaluation = r.evaluation.map(evaluation_from_wire).transpose()?;
    Ok(TaskOutcome {
        reward: r.reward,
        failed: r.failed,
        steps: r.steps,
        shed_mw: r.shed_mw,
        stats,
        evaluation,
    })
}
