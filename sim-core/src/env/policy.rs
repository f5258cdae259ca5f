//! Control policies: the interface every controller implements (the learned policies of the
//! learning code too), and the two baselines, no control and a conventional under-voltage
//! load-shedding relay scheme.

use serde::{Deserialize, Serialize};

use super::EnvInfo;

/// A controller acting once per control step on the environment's observation.
pub trait Policy {
    /// Forgets everything of the previous episode.
    fn reset(&mut self);
    /// Writes the action (one value in `[-1, 1]` per action bus) for this observation.
    fn act(&mut self, obs: &[f64], action: &mut [f64]);
}

/// Never sheds (every action +1).
#[derive(Debug, Clone, Copy, Default)]
pub struct NoControl;

impl Policy for NoControl {
    fn reset(&mut self) {}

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
/// (from the observation) once per control step. A stage that has picked up stays tripped;
/// the blocks it sheds go out over as many control steps as the per-step shedding limit
/// needs.
#[derive(Debug, Clone)]
pub struct Uvls {
    stages: Vec<UvlsStage>,
    /// Position of each action bus's voltage in the observation.
    obs_index: Vec<usize>,
    control_step_s: f64,
    max_shed_fraction: f64,
    /// Per action bus and stage: time below the pickup, s; whether it tripped.
    timers: Vec<Vec<f64>>,
    tripped: Vec<Vec<bool>>,
    /// Per action bus: tripped shedding not yet applied, fraction of the initial load.
    owed: Vec<f64>,
}

impl Uvls {
    /// A relay scheme for the environment described by `info`.
    ///
    /// # Errors
    /// An action bus whose voltage is not observed, or stages out of range.
    pub fn new(info: &EnvInfo, stages: &[UvlsStage]) -> Result<Uvls, String> {
        let obs_index = info
            .action_voltage_index()
            .map_err(|e| format!("UVLS: {e}"))?;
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
            control_step_s: info.control_step_s,
            max_shed_fraction: info.max_shed_fraction,
            timers: vec![vec![0.0; stages.len()]; n],
            tripped: vec![vec![false; stages.len()]; n],
            owed: vec![0.0; n],
        })
    }
}

impl Policy for Uvls {
    fn reset(&mut self) {
        self.timers.iter_mut().flatten().for_each(|t| *t = 0.0);
        self.tripped.iter_mut().flatten().for_each(|t| *t = false);
        self.owed.iter_mut().for_each(|o| *o = 0.0);
    }

    fn act(&mut self, obs: &[f64], action: &mut [f64]) {
        for (j, &i) in self.obs_index.iter().enumerate() {
            let v = obs[i];
            for (k, s) in self.stages.iter().enumerate() {
                if self.tripped[j][k] {
                    continue;
                }
                if v < s.level_pu {
                    self.timers[j][k] += self.control_step_s;
                    if self.timers[j][k] >= s.delay_s - 1e-9 {
                        self.tripped[j][k] = true;
                        self.owed[j] += s.shed_fraction;
                    }
                } else {
                    self.timers[j][k] = 0.0;
                }
            }
            let now = self.owed[j].min(self.max_shed_fraction);
            self.owed[j] -= now;
            // -1 sheds max_shed_fraction, +1 nothing.
            action[j] = 1.0 - 2.0 * now / self.max_shed_fraction;
        }
    }
}
