//! The MPC baseline: receding-horizon load shedding with the simulator itself as the model.
//!
//! At each decision the controller saves the running episode ([`FidvrEnv::save`]), rolls
//! candidate plans out from that state over the horizon (restoring before each), scores each
//! by the environment's own reward over the rollout (reference semantics: a rollout ends where
//! the episode would) plus a terminal term for a horizon that cut it short, restores, and
//! commits the best plan, which it then applies at every control step until the next decision.
//! The model is perfect, so this is the best the plan family and the search can reach: what a
//! learned policy can be compared with.
//!
//! Plans ([`crate::env::config::MpcConfig`] explains the choice): per-bus shed targets, searched
//! by the cross-entropy method and warm-started from where the last committed plan's rollout
//! ended; threshold rules run closed-loop; and "shed nothing more". Sampling is seeded by
//! (seed, decision index), so the same seed gives the same decisions on any thread.

use std::time::Instant;

use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;

use super::config::MpcConfig;
use super::policy::{action_positions, shed_action};
use super::{EnvConfig, EnvInfo, EnvSnapshot, Environment, FidvrEnv};
use crate::dynamics::DynamicError;
use crate::scenario::FaultScenario;

/// A plan over the horizon.
#[derive(Debug, Clone, PartialEq)]
enum Plan {
    /// Share of each action bus's initial load shed by the end of the plan, reached at the
    /// full rate.
    Targets(Vec<f64>),
    /// After clearing, every bus below `level` sheds at the full rate up to `cap` in all.
    Rule { level: f64, cap: f64 },
}

/// What the controller spent, for the time comparison with learned policies.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct MpcStats {
    /// Decisions taken (plans optimized).
    pub decisions: usize,
    /// Rollouts simulated.
    pub rollouts: usize,
    /// Control steps simulated in rollouts.
    pub rollout_steps: usize,
    /// Wall time spent deciding, s.
    pub solve_s: f64,
    /// Longest decision, s.
    pub max_decision_s: f64,
}

/// The MPC controller. Unlike a [`super::Policy`] it needs the environment itself: the
/// running episode is its model.
#[derive(Debug)]
pub struct Mpc {
    cfg: MpcConfig,
    buses: ActionBuses,
    interval_steps: usize,
    horizon_steps: usize,
    failure_level: f64,
    n_voltages: usize,
    fault_start: f64,
    /// The committed plan and control steps since it was chosen.
    plan: Option<Plan>,
    since_plan: usize,
    /// Warm start: the shed shares where the committed plan's rollout ended.
    warm: Vec<f64>,
    snap: EnvSnapshot,
    stats: MpcStats,
    action: Vec<f64>,
}

impl Mpc {
    /// A controller for the environment described by `info` with `config`'s `[mpc]` settings.
    ///
    /// # Errors
    /// An action bus whose voltage is not observed.
    pub fn new(info: &EnvInfo, config: &EnvConfig) -> Result<Mpc, String> {
        let (obs_index, remaining_index) =
            action_positions(info).map_err(|e| format!("mpc: {e}"))?;
        let cfg = config.mpc.clone();
        let steps = |s: f64| (s / info.control_step_s).round().max(1.0) as usize;
        Ok(Mpc {
            interval_steps: steps(cfg.decision_interval_s),
            horizon_steps: steps(cfg.horizon_s),
            cfg,
            buses: ActionBuses {
                voltage: obs_index,
                remaining: remaining_index,
                max_shed: info.max_shed_fraction,
                t_clear: 0.0,
            },
            failure_level: info.reward.failure_level_pu,
            n_voltages: info.observed_buses.len(),
            fault_start: 0.0,
            plan: None,
            since_plan: 0,
            warm: vec![0.0; info.action_size],
            snap: EnvSnapshot::default(),
            stats: MpcStats::default(),
            action: vec![1.0; info.action_size],
        })
    }

    /// Starts an episode of `scenario`.
    pub fn reset(&mut self, scenario: &FaultScenario) {
        self.fault_start = scenario.fault_start_s;
        self.buses.t_clear = scenario.fault_start_s + scenario.fault_duration_s;
        self.plan = None;
        self.since_plan = 0;
        self.warm.iter_mut().for_each(|w| *w = 0.0);
        self.stats = MpcStats::default();
    }

    /// What the controller spent in this episode.
    pub fn stats(&self) -> MpcStats {
        self.stats
    }

    /// Writes the action for the running episode's present state (`env` between two control
    /// steps), deciding first when a decision is due. `env` is left exactly as it was.
    ///
    /// # Errors
    /// A snapshot that cannot be restored (the network of its events no longer factorizes),
    /// which does not happen in practice.
    pub fn act(&mut self, env: &mut FidvrEnv, action: &mut [f64]) -> Result<(), DynamicError> {
        let t = env.simulator().time();
        if t < self.fault_start - 1e-9 {
            // The environment refuses shedding before the fault.
            action.iter_mut().for_each(|a| *a = 1.0);
            return Ok(());
        }
        if self.plan.is_none() || self.since_plan >= self.interval_steps {
            let started = Instant::now();
            let plan = self.decide(env)?;
            self.plan = Some(plan);
            self.since_plan = 0;
            let dt = started.elapsed().as_secs_f64();
            self.stats.decisions += 1;
            self.stats.solve_s += dt;
            self.stats.max_decision_s = self.stats.max_decision_s.max(dt);
        }
        self.since_plan += 1;
        let plan = self.plan.as_ref().expect("decided");
        self.buses.action(plan, env.observation(), t, action);
        Ok(())
    }

    /// One decision: the best plan from the present state.
    fn decide(&mut self, env: &mut FidvrEnv) -> Result<Plan, DynamicError> {
        env.save(&mut self.snap);
        let full_length = env.full_length();
        env.set_full_length(false);
        let n = self.buses.voltage.len();
        // Shed shares so far: the floor of any target.
        let shed = self.buses.shed(env.observation());
        // The best plan so far: its score, and the shed shares where its rollout ended.
        let mut best: Option<(f64, Plan, Vec<f64>)> = None;
        let try_plan = |this: &mut Mpc,
                        env: &mut FidvrEnv,
                        best: &mut Option<(f64, Plan, Vec<f64>)>,
                        plan: Plan|
         -> Result<f64, DynamicError> {
            let (score, end) = this.rollout(env, &plan)?;
            if best.as_ref().is_none_or(|b| score > b.0) {
                *best = Some((score, plan, end));
            }
            Ok(score)
        };
        // The fixed candidates: shed nothing more, the warm start, the rules.
        try_plan(self, env, &mut best, Plan::Targets(shed.clone()))?;
        let warm: Vec<f64> = self
            .warm
            .iter()
            .zip(&shed)
            .map(|(w, s)| w.max(*s))
            .collect();
        if warm != shed {
            try_plan(self, env, &mut best, Plan::Targets(warm.clone()))?;
        }
        for r in self.cfg.rules.clone() {
            let rule = Plan::Rule {
                level: r[0],
                cap: r[1],
            };
            try_plan(self, env, &mut best, rule)?;
        }
        // The cross-entropy search over targets, from the warm start.
        let mut mean = warm;
        let mut std = vec![self.cfg.initial_std; n];
        let mut rng = ChaCha8Rng::seed_from_u64(self.cfg.seed);
        rng.set_stream(self.stats.decisions as u64);
        let n_elite = ((self.cfg.elite_fraction * self.cfg.candidates as f64).ceil() as usize)
            .clamp(1, self.cfg.candidates.max(1));
        let mut scored: Vec<(f64, Vec<f64>)> = Vec::with_capacity(self.cfg.candidates + 1);
        for _ in 0..self.cfg.iterations {
            scored.clear();
            for _ in 0..self.cfg.candidates {
                let targets: Vec<f64> = (0..n)
                    .map(|j| {
                        let z: f64 = StandardNormal.sample(&mut rng);
                        (mean[j] + std[j] * z).clamp(shed[j], 1.0)
                    })
                    .collect();
                let score = try_plan(self, env, &mut best, Plan::Targets(targets.clone()))?;
                scored.push((score, targets));
            }
            // Elitism: the best target plan so far joins the elites.
            if let Some((s, Plan::Targets(t), _)) = &best {
                scored.push((*s, t.clone()));
            }
            scored.sort_by(|a, b| b.0.total_cmp(&a.0));
            let elites = &scored[..n_elite.min(scored.len())];
            for j in 0..n {
                let m = elites.iter().map(|e| e.1[j]).sum::<f64>() / elites.len() as f64;
                let v =
                    elites.iter().map(|e| (e.1[j] - m).powi(2)).sum::<f64>() / elites.len() as f64;
                mean[j] = m;
                std[j] = v.sqrt().max(0.02);
            }
        }
        env.restore(&self.snap)?;
        env.set_full_length(full_length);
        let (_, plan, end) = best.expect("at least one candidate");
        self.warm = end;
        Ok(plan)
    }

    /// Rolls `plan` out from the saved state: the reward until the episode ends or the horizon
    /// does, plus the terminal term for a cut-short rollout; and the shed shares at the end.
    fn rollout(
        &mut self,
        env: &mut FidvrEnv,
        plan: &Plan,
    ) -> Result<(f64, Vec<f64>), DynamicError> {
        env.restore(&self.snap)?;
        self.stats.rollouts += 1;
        let mut total = 0.0;
        let mut done = false;
        for _ in 0..self.horizon_steps {
            let t = env.simulator().time();
            self.buses
                .action(plan, env.observation(), t, &mut self.action);
            let st = env.step(&self.action);
            self.stats.rollout_steps += 1;
            total += st.reward;
            if st.done {
                done = true;
                break;
            }
        }
        let obs = env.observation();
        if !done {
            let deficit: f64 = obs[..self.n_voltages]
                .iter()
                .map(|&v| (self.failure_level - v).max(0.0))
                .sum();
            total -= self.cfg.terminal_weight * deficit;
        }
        Ok((total, self.buses.shed(obs)))
    }
}

/// Where the action buses' quantities sit in the observation, and how a plan turns into
/// actions.
#[derive(Debug, Clone)]
struct ActionBuses {
    /// Position of each action bus's voltage and remaining load fraction in the observation.
    voltage: Vec<usize>,
    remaining: Vec<usize>,
    /// Shed share of an action of -1.
    max_shed: f64,
    /// Clearing time of the running episode, s.
    t_clear: f64,
}

impl ActionBuses {
    /// The action of `plan` for observation `obs` at time `t` (start of the control step).
    fn action(&self, plan: &Plan, obs: &[f64], t: f64, action: &mut [f64]) {
        for (j, (&i, &r)) in self.voltage.iter().zip(&self.remaining).enumerate() {
            let remaining = obs[r];
            let shed = 1.0 - remaining;
            let amount = match plan {
                Plan::Targets(target) => (target[j] - shed).min(remaining),
                Plan::Rule { level, cap } => {
                    if super::observed_after_clearing(t - self.t_clear) && obs[i] < *level {
                        (cap - shed).min(remaining)
                    } else {
                        0.0
                    }
                }
            };
            action[j] = if amount > 1e-9 {
                shed_action(amount.min(self.max_shed), self.max_shed)
            } else {
                1.0
            };
        }
    }

    /// Shed shares of the action buses in observation `obs`.
    fn shed(&self, obs: &[f64]) -> Vec<f64> {
        self.remaining.iter().map(|&r| 1.0 - obs[r]).collect()
    }
}
