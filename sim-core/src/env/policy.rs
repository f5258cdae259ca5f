//! Control policies: the interface every controller implements (the learned policies of the
//! learning code too), and the three baselines: no control, a conventional under-voltage
//! load-shedding relay scheme, and a voltage threshold rule.

use serde::{Deserialize, Serialize};

use super::{EnvInfo, ThresholdConfig};
use crate::scenario::FaultScenario;

/// A controller acting once per control step on the environment's observation. The episode
/// starts at t = 0 and `act` is called at the start of every control step, so a policy that
/// needs the time can count its calls; episode loops call [`Policy::act_at`], which also
/// tells it the environment's own clock.
pub trait Policy {
    /// Forgets everything of the previous episode and learns the scenario's fault times
    /// (what a protection scheme would be told by the fault's detection).
    fn reset(&mut self, scenario: &FaultScenario);
    /// Writes the action (one value in `[-1, 1]` per action bus) for this observation.
    fn act(&mut self, obs: &[f64], action: &mut [f64]);
    /// As [`Policy::act`], told the simulated time at the start of the control step (the
    /// previous step's [`super::StepInfo::time_s`], 0 after a reset). The default ignores it
    /// (the baselines count their calls). A learned policy overrides it: its mask was trained
    /// on the environment's clock, and `k` control steps of 0.1 s differ from the
    /// simulator's `24 k` steps of 1/240 s in the last bits, which decides a mask's boundary.
    fn act_at(&mut self, time_s: f64, obs: &[f64], action: &mut [f64]) {
        let _ = time_s;
        self.act(obs, action);
    }
}

/// The action that sheds `fraction` of a bus's initial load in one step, given the shed
/// fraction of an action of -1 (`+1` sheds nothing, linear between).
pub(crate) fn shed_action(fraction: f64, max_shed_fraction: f64) -> f64 {
    (1.0 - 2.0 * fraction / max_shed_fraction).clamp(-1.0, 1.0)
}

/// Per action bus: the position of its voltage in the observation, and of its remaining load
/// fraction (the environment's own account of what has really been shed).
pub(crate) fn action_positions(info: &EnvInfo) -> Result<(Vec<usize>, Vec<usize>), String> {
    let voltage = info.action_voltage_index()?;
    let n_v = info.observed_buses.len();
    let remaining = (0..info.action_size).map(|j| n_v + j).collect();
    Ok((voltage, remaining))
}

/// Never sheds (every action +1).
#[derive(Debug, Clone, Copy, Default)]
pub struct NoControl;

impl Policy for NoControl {
    fn reset(&mut self, _scenario: &FaultScenario) {}

    fn act(&mut self, _obs: &[f64], action: &mut [f64]) {
        action.iter_mut().for_each(|a| *a = 1.0);
    }
}

/// One stage of an under-voltage relay: when the voltage stays below `level_pu` for
/// `delay_s`, shed `shed_fraction` of the bus's initial load, once.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UvlsStage {
    /// Pickup, pu.
    pub level_pu: f64,
    /// Time delay, s.
    pub delay_s: f64,
    /// Block shed, fraction of the initial load.
    pub shed_fraction: f64,
}

/// The default stages. UVLS schemes in utility practice are multi-stage, with pickups a
/// little below the lowest normal operating voltage (about 0.9 pu) and time delays of seconds
/// so that they ride through faults and act on sustained depressions (the design
/// considerations of the WSCC *Undervoltage Load Shedding Guidelines*, July 1999, section 3;
/// NERC PRC-010 covers such programs). The delays here are at the short end of that
/// practice, because the recovery criterion of this problem is judged 5 s after clearing:
/// a 0.5 s first stage at 0.88 pu, then 1.5 s at 0.90 pu and 3 s at 0.92 pu, 10 % each
/// (30 % in all). They are a starting point to tune per system, not a published setting.
pub const DEFAULT_UVLS_STAGES: [UvlsStage; 3] = [
    UvlsStage {
        level_pu: 0.88,
        delay_s: 0.5,
        shed_fraction: 0.1,
    },
    UvlsStage {
        level_pu: 0.90,
        delay_s: 1.5,
        shed_fraction: 0.1,
    },
    UvlsStage {
        level_pu: 0.92,
        delay_s: 3.0,
        shed_fraction: 0.1,
    },
];

/// An under-voltage relay at every action bus, measuring the voltage of its high-voltage bus
/// (from the observation) once per control step. The relays are armed when the fault starts
/// (the environment allows no shedding before it, so a relay that timed out earlier would
/// lose its block). A stage that has picked up stays tripped; the blocks it sheds go out over
/// as many control steps as the per-step shedding limit needs, and a block counts as shed only
/// once the environment's remaining-load observation shows it gone.
#[derive(Debug, Clone)]
pub struct Uvls {
    stages: Vec<UvlsStage>,
    /// Position of each action bus's voltage in the observation.
    obs_index: Vec<usize>,
    /// Position of each action bus's remaining load fraction in the observation.
    remaining_index: Vec<usize>,
    control_step_s: f64,
    max_shed_fraction: f64,
    /// Fault start of the running episode, s.
    armed_from_s: f64,
    /// Control steps taken in the running episode.
    steps: usize,
    /// Per action bus and stage: time below the pickup, s; whether it tripped.
    timers: Vec<Vec<f64>>,
    tripped: Vec<Vec<bool>>,
    /// Per action bus: the fraction of its initial load its tripped stages shed in all.
    tripped_fraction: Vec<f64>,
}

impl Uvls {
    /// A relay scheme for the environment described by `info`.
    ///
    /// # Errors
    /// An action bus whose voltage is not observed, or stages out of range.
    pub fn new(info: &EnvInfo, stages: &[UvlsStage]) -> Result<Uvls, String> {
        let (obs_index, remaining_index) =
            action_positions(info).map_err(|e| format!("UVLS: {e}"))?;
        for (k, s) in stages.iter().enumerate() {
            let usable = s.level_pu > 0.0
                && s.level_pu < 1.5
                && s.delay_s >= 0.0
                && s.shed_fraction > 0.0
                && s.shed_fraction <= 1.0;
            if !usable {
                return Err(format!("UVLS stage {}: {s:?} out of range", k + 1));
            }
        }
        let n = obs_index.len();
        Ok(Uvls {
            stages: stages.to_vec(),
            obs_index,
            remaining_index,
            control_step_s: info.control_step_s,
            max_shed_fraction: info.max_shed_fraction,
            armed_from_s: 0.0,
            steps: 0,
            timers: vec![vec![0.0; stages.len()]; n],
            tripped: vec![vec![false; stages.len()]; n],
            tripped_fraction: vec![0.0; n],
        })
    }
}

impl Policy for Uvls {
    fn reset(&mut self, scenario: &FaultScenario) {
        self.timers.iter_mut().flatten().for_each(|t| *t = 0.0);
        self.tripped.iter_mut().flatten().for_each(|t| *t = false);
        self.tripped_fraction.iter_mut().for_each(|o| *o = 0.0);
        self.armed_from_s = scenario.fault_start_s;
        self.steps = 0;
    }

    fn act(&mut self, obs: &[f64], action: &mut [f64]) {
        let t = self.steps as f64 * self.control_step_s;
        self.steps += 1;
        let armed = t >= self.armed_from_s - 1e-9;
        for (j, (&i, &r)) in self.obs_index.iter().zip(&self.remaining_index).enumerate() {
            action[j] = 1.0;
            if !armed {
                continue;
            }
            let v = obs[i];
            for (k, s) in self.stages.iter().enumerate() {
                if self.tripped[j][k] {
                    continue;
                }
                if v < s.level_pu {
                    self.timers[j][k] += self.control_step_s;
                    if self.timers[j][k] >= s.delay_s - 1e-9 {
                        self.tripped[j][k] = true;
                        self.tripped_fraction[j] += s.shed_fraction;
                    }
                } else {
                    self.timers[j][k] = 0.0;
                }
            }
            let remaining = obs[r];
            let owed = (self.tripped_fraction[j] - (1.0 - remaining)).min(remaining);
            if owed > 1e-9 {
                action[j] = shed_action(owed.min(self.max_shed_fraction), self.max_shed_fraction);
            }
        }
    }
}

/// The simplest rule a learned policy must clearly beat: once the fault has cleared, every
/// action bus whose own voltage is below a level sheds at the full rate, until a cap of its
/// initial load is gone (both in the environment config's `[threshold]`).
#[derive(Debug, Clone)]
pub struct Threshold {
    settings: ThresholdConfig,
    obs_index: Vec<usize>,
    remaining_index: Vec<usize>,
    control_step_s: f64,
    max_shed_fraction: f64,
    /// Clearing time of the running episode, s.
    t_clear: f64,
    steps: usize,
}

impl Threshold {
    /// The rule for the environment described by `info`.
    ///
    /// # Errors
    /// An action bus whose voltage is not observed.
    pub fn new(info: &EnvInfo, settings: ThresholdConfig) -> Result<Threshold, String> {
        let (obs_index, remaining_index) =
            action_positions(info).map_err(|e| format!("threshold policy: {e}"))?;
        Ok(Threshold {
            settings,
            obs_index,
            remaining_index,
            control_step_s: info.control_step_s,
            max_shed_fraction: info.max_shed_fraction,
            t_clear: 0.0,
            steps: 0,
        })
    }
}

impl Policy for Threshold {
    fn reset(&mut self, scenario: &FaultScenario) {
        self.t_clear = scenario.fault_start_s + scenario.fault_duration_s;
        self.steps = 0;
    }

    fn act(&mut self, obs: &[f64], action: &mut [f64]) {
        let t = self.steps as f64 * self.control_step_s;
        self.steps += 1;
        let cleared = super::observed_after_clearing(t - self.t_clear);
        for (j, (&i, &r)) in self.obs_index.iter().zip(&self.remaining_index).enumerate() {
            action[j] = 1.0;
            let remaining = obs[r];
            let room = (self.settings.max_total_shed_fraction - (1.0 - remaining)).min(remaining);
            if cleared && obs[i] < self.settings.level_pu && room > 1e-9 {
                action[j] = shed_action(room.min(self.max_shed_fraction), self.max_shed_fraction);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{EnvConfig, InitialLimits};

    /// A two-bus environment description: observation `[v_1, v_2, remaining_1, remaining_2]`.
    fn info() -> EnvInfo {
        EnvInfo {
            config: "test".into(),
            case_digest: String::new(),
            settings: toml::Table::new(),
            observation_size: 4,
            action_size: 2,
            observation_names: vec![],
            observed_buses: vec![1, 2],
            action_buses: vec![1, 2],
            action_load_buses: vec![],
            action_initial_mw: vec![],
            action_observation_index: vec![Some(0), Some(1)],
            control_step_s: 0.1,
            steps_per_episode: 100,
            max_shed_fraction: 0.2,
            reward: EnvConfig::builtin("rlgc").unwrap().reward,
            composite_loads: vec![],
            initial_limits: InitialLimits::Relax,
            initial_limit_violations: vec![],
        }
    }

    fn scenario() -> FaultScenario {
        FaultScenario::by_id("train/pf1/bus3").unwrap()
    }

    /// The fraction an action asks to shed (the environment's mapping: -1 sheds 0.2).
    fn asked(a: f64) -> f64 {
        0.2 * (1.0 - a) / 2.0
    }

    #[test]
    fn uvls_is_armed_at_the_fault_and_counts_a_block_only_once_it_is_gone() {
        // One stage: below 0.9 pu for 0.3 s sheds 10 %.
        let stage = UvlsStage {
            level_pu: 0.9,
            delay_s: 0.3,
            shed_fraction: 0.1,
        };
        let mut p = Uvls::new(&info(), &[stage]).unwrap();
        p.reset(&scenario());
        let mut a = [0.0; 2];
        // Bus 1 depressed from t = 0, bus 2 healthy. The fault starts at 1.0 s: steps at
        // 0.0 ... 0.9 s ask for nothing, however long the voltage has been low.
        for _ in 0..10 {
            p.act(&[0.5, 1.0, 1.0, 1.0], &mut a);
            assert_eq!(a, [1.0, 1.0]);
        }
        // Armed at 1.0 s: the timer reaches 0.3 s on the third step (1.0, 1.1, 1.2 s).
        p.act(&[0.5, 1.0, 1.0, 1.0], &mut a);
        p.act(&[0.5, 1.0, 1.0, 1.0], &mut a);
        assert_eq!(a, [1.0, 1.0]);
        p.act(&[0.5, 1.0, 1.0, 1.0], &mut a);
        assert!((asked(a[0]) - 0.1).abs() < 1e-12 && a[1] == 1.0, "{a:?}");
        // The environment did not apply it (the remaining fraction still reads 1): the block
        // is asked for again, not forgotten.
        p.act(&[0.5, 1.0, 1.0, 1.0], &mut a);
        assert!((asked(a[0]) - 0.1).abs() < 1e-12, "{a:?}");
        // Half of it went: the other half is owed.
        p.act(&[0.5, 1.0, 0.95, 1.0], &mut a);
        assert!((asked(a[0]) - 0.05).abs() < 1e-12, "{a:?}");
        // All of it went: nothing more, the stage stays tripped.
        p.act(&[0.5, 1.0, 0.9, 1.0], &mut a);
        assert_eq!(a, [1.0, 1.0]);
        // A reset forgets the episode.
        p.reset(&scenario());
        p.act(&[0.5, 1.0, 0.9, 1.0], &mut a);
        assert_eq!(a, [1.0, 1.0]);
    }

    #[test]
    fn threshold_sheds_at_the_full_rate_after_clearing_up_to_its_cap() {
        let settings = ThresholdConfig {
            level_pu: 0.92,
            max_total_shed_fraction: 0.5,
        };
        let mut p = Threshold::new(&info(), settings).unwrap();
        p.reset(&scenario());
        let mut a = [0.0; 2];
        // Before clearing (1.1 s) nothing, even during the fault (0 to 1.0 s).
        for _ in 0..11 {
            p.act(&[0.3, 0.3, 1.0, 1.0], &mut a);
            assert_eq!(a, [1.0, 1.0]);
        }
        // At 1.1 s, the clearing time, the observation is still the faulted grid: nothing.
        p.act(&[0.3, 0.3, 1.0, 1.0], &mut a);
        assert_eq!(a, [1.0, 1.0]);
        // At 1.2 s: bus 1 below 0.92 sheds at the full rate (-1: 20 %), bus 2 at 0.95 nothing.
        p.act(&[0.80, 0.95, 1.0, 1.0], &mut a);
        assert_eq!(a, [-1.0, 1.0]);
        // With 40 % gone only the last 10 % up to the 50 % cap.
        p.act(&[0.80, 0.95, 0.6, 1.0], &mut a);
        assert!((asked(a[0]) - 0.1).abs() < 1e-12, "{a:?}");
        // At the cap nothing more; above the level nothing.
        p.act(&[0.80, 0.95, 0.5, 1.0], &mut a);
        assert_eq!(a[0], 1.0);
        p.act(&[0.93, 0.95, 0.9, 1.0], &mut a);
        assert_eq!(a[0], 1.0);
    }
}
