//! Judging an episode: the reference environment's outcome (its reward and its failure rule,
//! which end the episode early) and two stricter checks over the whole run, read from one
//! full-length run ([`super::FidvrEnv::set_full_length`]).
//!
//! Why both: the reference stops an episode when any observed voltage is below 0.95 pu 5 s
//! after clearing, on the same control step as its 0.90 pu failure check, so it judges
//! recovery on one sample (T_c + 5.1 s). The sustained check asks for every observed voltage at
//! or above the failure level from T_c + 5 s to the end of the 10 s run; the paper's rule (its
//! eq. 3) for every one at or above 0.95 pu later than 4 s after clearing. The policy acts the
//! same either way up to the reference's end (it only sees the past), so the prefix of the
//! full run is exactly the reference episode.

use serde::{Deserialize, Serialize};

use super::{EnvInfo, EpisodeEnd, Step, StepInfo};
use crate::scenario::FaultScenario;

/// The paper's failure rule (eq. 3): a voltage below this level ...
pub const PAPER_LEVEL_PU: f64 = 0.95;
/// ... later than this after clearing.
pub const PAPER_DELAY_S: f64 = 4.0;

/// What one episode came to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeOutcome {
    /// Total reward under the reference semantics (up to the step where its rules end the
    /// episode).
    pub reward: f64,
    /// Control steps of the reference episode.
    pub steps: usize,
    /// How the reference episode ended.
    pub end: Option<EpisodeEnd>,
    /// The reference failure rule fired, or the simulation diverged.
    pub failed: bool,
    /// Load shed in the reference episode, MW.
    pub shed_mw: f64,
    /// The sustained check failed: an observed voltage below the failure level (0.90 pu) at a
    /// control step from the failure delay (5 s) after clearing to the end of the run, or the
    /// simulation diverged. `None` when the run did not reach its end (an environment not in
    /// full-length mode).
    pub failed_sustained: Option<bool>,
    /// The paper's rule failed: an observed voltage below 0.95 pu at a control step later
    /// than 4 s after clearing (over the whole run observed), or the simulation diverged.
    pub failed_paper_rule: bool,
    /// Lowest observed voltage later than 4 s after clearing, pu.
    pub min_voltage_late_pu: Option<f64>,
    /// Lowest observed voltage in the sustained check's window, pu.
    pub min_voltage_sustained_pu: Option<f64>,
    /// Load shed over the whole run, MW.
    pub shed_full_mw: f64,
    /// Control steps of the whole run.
    pub full_steps: usize,
    /// The simulation diverged (its message).
    pub diverged: Option<String>,
    /// Network solutions over the whole run observed whose iteration stopped short of the
    /// tolerance ([`StepInfo::unconverged_network_solutions`]): where this is not zero, the
    /// run's voltages near collapse are approximate. (Absent in outcomes written before it
    /// was counted: zero.)
    #[serde(default)]
    pub unconverged_network_solutions: usize,
}

/// Accumulates an [`EpisodeOutcome`] from the steps of one episode.
#[derive(Debug, Clone)]
pub struct EpisodeJudge {
    t_clear: f64,
    n_voltages: usize,
    sustained_level: f64,
    sustained_from: f64,
    episode_s: f64,
    reference_over: bool,
    last_time: f64,
    outcome: EpisodeOutcome,
}

impl EpisodeJudge {
    /// A judge for an episode of `scenario` in the environment described by `info`.
    pub fn new(info: &EnvInfo, scenario: &FaultScenario) -> EpisodeJudge {
        let t_clear = scenario.fault_start_s + scenario.fault_duration_s;
        EpisodeJudge {
            t_clear,
            n_voltages: info.observed_buses.len(),
            sustained_level: info.reward.failure_level_pu,
            sustained_from: t_clear + info.reward.failure_delay_s,
            episode_s: info.control_step_s * info.steps_per_episode as f64,
            reference_over: false,
            last_time: 0.0,
            outcome: EpisodeOutcome {
                reward: 0.0,
                steps: 0,
                end: None,
                failed: false,
                shed_mw: 0.0,
                failed_sustained: None,
                failed_paper_rule: false,
                min_voltage_late_pu: None,
                min_voltage_sustained_pu: None,
                shed_full_mw: 0.0,
                full_steps: 0,
                diverged: None,
                unconverged_network_solutions: 0,
            },
        }
    }

    /// Takes one step's result.
    pub fn push(&mut self, step: &Step) {
        self.push_parts(step.reward, &step.info, &step.obs);
    }

    /// Takes one step's reward, details and observation.
    pub fn push_parts(&mut self, reward: f64, info: &StepInfo, obs: &[f64]) {
        let o = &mut self.outcome;
        let shed: f64 = info.shed_mw.iter().sum();
        if !self.reference_over {
            o.reward += reward;
            o.steps += 1;
            o.shed_mw += shed;
            if info.end.is_some() {
                self.reference_over = true;
                o.end = info.end;
                o.failed = info.failed;
            }
        }
        o.full_steps += 1;
        o.shed_full_mw += shed;
        o.unconverged_network_solutions += info.unconverged_network_solutions;
        self.last_time = info.time_s;
        if let Some(d) = &info.diverged {
            o.diverged = Some(d.clone());
            return;
        }
        let lowest = obs[..self.n_voltages]
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        let min_into =
            |slot: &mut Option<f64>| *slot = Some(slot.map_or(lowest, |m| m.min(lowest)));
        if info.time_s > self.t_clear + PAPER_DELAY_S + 1e-9 {
            min_into(&mut o.min_voltage_late_pu);
            if lowest < PAPER_LEVEL_PU {
                o.failed_paper_rule = true;
            }
        }
        if info.time_s >= self.sustained_from - 1e-9 {
            min_into(&mut o.min_voltage_sustained_pu);
        }
    }

    /// The outcome.
    pub fn finish(mut self) -> EpisodeOutcome {
        let o = &mut self.outcome;
        if o.diverged.is_some() {
            o.failed = true;
            o.failed_paper_rule = true;
            o.failed_sustained = Some(true);
        } else if self.last_time >= self.episode_s - 1e-6 {
            o.failed_sustained = Some(
                o.min_voltage_sustained_pu
                    .is_some_and(|m| m < self.sustained_level),
            );
        }
        self.outcome
    }
}
