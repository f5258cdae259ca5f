//! The trainer on a toy environment (fast): it improves the policy, gives the same bits on
//! any number of threads, and resumes from a checkpoint on the same bits.

use es_core::train::{Checkpoint, TrainConfig, Trainer};
use sim_core::env::{EnvError, Environment, Step, StepInfo};
use sim_core::scenario::FaultScenario;

/// Each scenario (by fault bus) wants the actions near its own target; the observation shows a
/// noisy hint of the target; 10 steps per episode.
struct Toy {
    target: Vec<f64>,
    t: usize,
}

impl Toy {
    fn new() -> Toy {
        Toy {
            target: vec![0.0; 3],
            t: 0,
        }
    }
}

impl Environment for Toy {
    fn observation_size(&self) -> usize {
        4
    }
    fn action_size(&self) -> usize {
        3
    }
    fn reset(&mut self, scenario: &FaultScenario) -> Result<Vec<f64>, EnvError> {
        let k = f64::from(scenario.fault_bus.unwrap_or(0));
        self.target = vec![0.5 * (k * 0.7).sin(), 0.4 * (k * 1.3).cos(), -0.3];
        self.t = 0;
        Ok(self.obs())
    }
    fn step(&mut self, action: &[f64]) -> Step {
        self.t += 1;
        let err: f64 = action
            .iter()
            .zip(&self.target)
            .map(|(a, t)| (a - t).powi(2))
            .sum();
        Step {
            obs: self.obs(),
            reward: -err,
            done: self.t >= 10,
            info: StepInfo {
                time_s: self.t as f64 * 0.1,
                remaining_load_mw: 0.0,
                shed_mw: vec![0.0; 3],
                invalid_actions: 0,
                failed: err > 0.5,
                diverged: None,
                unconverged_network_solutions: 0,
                end: None,
            },
        }
    }
    fn set_full_length(&mut self, _on: bool) {
        // The toy has no early end: every episode is full length.
    }
}

impl Toy {
    fn obs(&self) -> Vec<f64> {
        let mut o = self.target.clone();
        o.push(self.t as f64 / 10.0);
        o
    }
}

fn scenarios() -> Vec<FaultScenario> {
    (1..=6)
        .map(|b| FaultScenario {
            id: format!("toy/bus{b}"),
            operating_point: "pf1".into(),
            fault_bus: Some(b),
            fault_start_s: -1.0,
            fault_duration_s: 0.0,
        })
        .collect()
}

fn config(method: &str) -> TrainConfig {
    TrainConfig::from_toml(&format!(
        r#"
method = "{method}"
iterations = 30
scenarios_per_direction = 3
eval_every = 10
checkpoint_every = 10
[policy]
lstm = 4
fc = 4
[optimizer]
directions = 16
top_directions = 8
sigma = 0.05
step_size = 0.02
subspace = 4
seed = 3
[mso]
latent_dim = 2
inner_iterations = 10
evaluations = 12
"#
    ))
    .unwrap()
}

fn train(method: &str, threads: usize, iterations: u64) -> (Trainer, Vec<f64>) {
    let mut envs: Vec<Toy> = (0..threads).map(|_| Toy::new()).collect();
    let mut c = config(method);
    match method {
        // No reward normalization in guided ES: its step is on the reward scale.
        "guided-es" => c.optimizer.step_size = 0.002,
        // Algorithm 3 divides by sigma too: the same effective step as ARS is eta = 0.001.
        "guided-meta-es" => c.optimizer.step_size = 0.001,
        _ => {}
    }
    let mut t = Trainer::new(c, 4, 3, vec![0, 1, 2], scenarios(), threads).unwrap();
    let mut evals = vec![t.evaluate(&mut envs).unwrap().0];
    for _ in 0..iterations {
        let m = t.step(&mut envs).unwrap();
        if let Some(r) = m.eval_reward {
            evals.push(r);
        }
    }
    (t, evals)
}

#[test]
fn training_improves_and_is_the_same_on_any_number_of_threads() {
    for method in ["ars", "guided-es", "guided-meta-es"] {
        let (a, evals) = train(method, 1, 30);
        let (b, _) = train(method, 3, 30);
        assert_eq!(
            a.trained_policy(),
            b.trained_policy(),
            "{method}: 1 and 3 threads differ"
        );
        assert!(
            evals.last().unwrap() > &(evals[0] * 0.75),
            "{method}: reward {:?}",
            evals
        );
    }
}

#[test]
fn a_checkpoint_resumes_on_the_same_bits() {
    let (full, _) = train("guided-meta-es", 2, 20);
    let (half, _) = train("guided-meta-es", 2, 10);
    let json = serde_json::to_string(&half.checkpoint).unwrap();
    let cp: Checkpoint = serde_json::from_str(&json).unwrap();
    let mut resumed = Trainer::resume(cp, 4, 3, vec![0, 1, 2], scenarios(), 2).unwrap();
    let mut envs = vec![Toy::new(), Toy::new()];
    for _ in 0..10 {
        resumed.step(&mut envs).unwrap();
    }
    assert!(resumed.trained_policy() == full.trained_policy());
    assert!(resumed.checkpoint == full.checkpoint);
}

#[test]
fn a_checkpoint_continues_only_on_the_scenarios_it_was_trained_on() {
    let (half, _) = train("ars", 1, 2);
    let cp = half.checkpoint.clone();
    let resume = |scenarios: Vec<FaultScenario>| {
        Trainer::resume(cp.clone(), 4, 3, vec![0, 1, 2], scenarios, 1).map(|_| ())
    };
    assert!(resume(scenarios()).is_ok());
    // The same set in another order is the same set.
    assert!(resume(scenarios().into_iter().rev().collect()).is_ok());
    let mut fewer = scenarios();
    fewer.pop();
    let e = resume(fewer).unwrap_err();
    assert_eq!(e.field, "checkpoint.latents");
    assert!(
        e.message
            .contains("trained on 6 scenarios, not on the 5 given")
            && e.message.contains("'toy/bus6' is in the checkpoint's"),
        "{e}"
    );
    let mut more = scenarios();
    more.push(FaultScenario {
        id: "toy/bus7".into(),
        ..more[0].clone()
    });
    let e = resume(more).unwrap_err();
    assert!(e.message.contains("'toy/bus7' is in the given set"), "{e}");
    // A checkpoint without entries records no set.
    let mut unrecorded = cp.clone();
    unrecorded.latents.latents.clear();
    assert!(Trainer::check_checkpoint_scenarios(&unrecorded, &scenarios()[..1]).is_ok());
}

#[test]
fn a_trained_policy_says_what_it_is_and_refuses_another_environment() {
    let (mut t, _) = train("ars", 1, 2);
    let rlgc = sim_core::env::EnvConfig::builtin("rlgc").unwrap();
    let settings = rlgc.episode_settings();
    // Without the environment the provenance is unknown, and nothing is refused.
    let anonymous = t.trained_policy();
    assert!(anonymous.provenance.is_none());
    assert!(anonymous
        .check_environment("rlgc", "abc", &settings)
        .is_ok());
    t.set_environment("rlgc", "0123456789abcdef", &settings);
    let tp = t.trained_policy();
    let p = tp.provenance.as_ref().unwrap();
    assert_eq!(p.method, es_core::train::TrainMethod::Ars);
    assert_eq!(p.seed, config("ars").optimizer.seed);
    assert_eq!(p.iteration, 2);
    assert_eq!(p.fidvr_version, env!("CARGO_PKG_VERSION"));
    assert_eq!(p.training.method, es_core::train::TrainMethod::Ars);
    assert!(tp
        .check_environment("rlgc", "0123456789abcdef", &settings)
        .is_ok());
    let other_config = tp
        .check_environment("paper", "0123456789abcdef", &settings)
        .unwrap_err();
    assert!(
        other_config.contains("'rlgc'") && other_config.contains("'paper'"),
        "{other_config}"
    );
    let other_case = tp
        .check_environment("rlgc", "fedcba", &settings)
        .unwrap_err();
    assert!(other_case.contains("0123456789ab"), "{other_case}");
    // The same name on the same grid, but another integration step and reward: refused by
    // field, with both values.
    let mut changed = rlgc.clone();
    changed.steps_per_second = 120;
    changed.reward.shed_weight *= 2.0;
    let other_settings = tp
        .check_environment("rlgc", "0123456789abcdef", &changed.episode_settings())
        .unwrap_err();
    assert!(
        other_settings.contains("steps_per_second: 240 and 120")
            && other_settings.contains("reward.shed_weight"),
        "{other_settings}"
    );
    // What does not shape an episode may change: the case's file names, the baselines.
    let mut renamed = rlgc.clone();
    renamed.raw = Some("elsewhere/case.raw".into());
    renamed.mpc.candidates += 1;
    renamed.threshold = Default::default();
    assert!(tp
        .check_environment("rlgc", "0123456789abcdef", &renamed.episode_settings())
        .is_ok());
    // A policy written before the settings were recorded is checked by name and case only.
    let mut older = tp.clone();
    older.provenance.as_mut().unwrap().environment_settings = None;
    assert!(older
        .check_environment("rlgc", "0123456789abcdef", &changed.episode_settings())
        .is_ok());
    // It survives the JSON round trip (policy.json).
    let back: es_core::train::TrainedPolicy =
        serde_json::from_str(&serde_json::to_string(&tp).unwrap()).unwrap();
    assert_eq!(back, tp);
}

#[test]
fn scenario_ranks_are_centered_ranks_within_each_scenario() {
    use es_core::work::TaskOutcome;
    let o = |reward: f64| TaskOutcome {
        reward,
        failed: false,
        steps: 1,
        shed_mw: 0.0,
        stats: None,
        evaluation: None,
    };
    // Two directions, two signs, m = 2 scenarios: rollout (2d + sign) * 2 + j ran scenario j.
    // Scenario 0 gets -10000 (a failure), -5, -7, -6; scenario 1 ties at 3, 3 and has 1, 2.
    let outcomes = [
        o(-10000.0),
        o(3.0),
        o(-5.0),
        o(3.0),
        o(-7.0),
        o(1.0),
        o(-6.0),
        o(2.0),
    ];
    let r = es_core::train::scenario_ranks(&outcomes, 2);
    // Ranks 0..3 over 3 gaps, minus 0.5: the failure is simply the lowest rank.
    let third = 1.0 / 3.0;
    let want = [
        -0.5,
        third - 0.5 + third, // the first of the tied 3s ranks 2 (task order breaks the tie)
        0.5,
        0.5,
        third - 0.5,
        -0.5,
        2.0 * third - 0.5,
        third - 0.5,
    ];
    for (k, (a, b)) in r.iter().zip(want).enumerate() {
        assert!((a - b).abs() < 1e-15, "rollout {k}: {a} vs {b}");
    }
}

#[test]
fn metrics_report_the_environments_rewards_not_the_ranks_the_update_uses() {
    let mut c = config("ars");
    c.scenario_ranks = true;
    let mut envs = vec![Toy::new()];
    let mut t = Trainer::new(c, 4, 3, vec![0, 1, 2], scenarios(), 1).unwrap();
    let m = t.step(&mut envs).unwrap();
    // The toy's rewards are minus a squared error summed over 10 steps: negative, far from
    // the centered ranks in [-0.5, 0.5] (mean exactly 0 up to rounding) the update reports.
    assert!(m.mean_reward < -0.5, "{m:?}");
    assert!(m.min_reward <= m.mean_reward && m.mean_reward <= m.max_reward);
    assert!(m.update.mean_reward.abs() < 1e-12, "{:?}", m.update);
    assert!(m.update.max_reward <= 0.5 && m.update.min_reward >= -0.5);
}

#[test]
fn mso_rounds_past_4096_run_on_streams_of_their_own() {
    // The round is iteration / inner_iterations. Its latent searches' streams were
    // `((round as u32) << 12) | s`: round 4096 (iteration 81,920 at inner_iterations 20, well
    // within the iteration limit) made it 2^24, which `noise` refuses with a panic; masking it
    // back to 24 bits would repeat round 0's draws.
    let mut c = config("guided-meta-es");
    c.iterations = 100_000;
    c.mso.inner_iterations = 20;
    let mut envs = vec![Toy::new()];
    let mut fresh = Trainer::new(c.clone(), 4, 3, vec![0, 1, 2], scenarios(), 1).unwrap();
    fresh.step(&mut envs).unwrap();
    let start = Trainer::new(c, 4, 3, vec![0, 1, 2], scenarios(), 1).unwrap();
    let mut json = serde_json::to_value(&start.checkpoint).unwrap();
    json["optimizer"]["iteration"] = 81_920.into();
    let cp: Checkpoint = serde_json::from_value(json).unwrap();
    let mut late = Trainer::resume(cp, 4, 3, vec![0, 1, 2], scenarios(), 1).unwrap();
    let m = late.step(&mut envs).unwrap();
    assert_eq!(m.iteration, 81_921);
    let (a, b) = (&fresh.checkpoint.latents, &late.checkpoint.latents);
    assert!(b.latents.values().flatten().all(|x| x.is_finite()));
    // The same policy and start latents: only the streams tell the two rounds apart.
    assert_ne!(a, b, "round 4096 drew round 0's candidates");
}
