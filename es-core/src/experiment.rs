//! The paper's comparison as data: which methods and seeds are trained with what settings,
//! which baselines run beside them, and how per-scenario test results become Table II (mean
//! and spread over seeds). Running the trainings and evaluations is the caller's (the CLI's
//! `fidvr experiment` wires the coordinator and the environment); this module only says what
//! to run and how to summarize it, so the same summary follows from the same CSVs anywhere.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::evaluation::MAX_ADAPTATION_BUDGET;
use crate::train::{TrainConfig, TrainMethod};

/// The paper's Table II: average test reward and failed cases over the 136 test scenarios.
pub const PAPER_TABLE_II: [(&str, f64, u32); 6] = [
    ("ars", -1.27e4, 72),
    ("guided-es", -5.6e3, 17),
    ("guided-meta-es", -4.3e3, 12),
    ("guided-meta-es-mask", -2.8e3, 8),
    ("guided-meta-es-tam", -1.89e3, 3),
    ("mpc", -1.82e3, 3),
];

/// The paper's Table III: the computation time of the 100 control decisions of a test
/// episode, s (ARS is not listed).
pub const PAPER_TABLE_III: [(&str, f64); 5] = [
    ("guided-es", 0.51),
    ("guided-meta-es", 0.49),
    ("guided-meta-es-mask", 0.62),
    ("guided-meta-es-tam", 0.63),
    ("mpc", 64.34),
];

/// An experiment (the TOML of `fidvr experiment --config`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    /// Name (the report's title).
    pub name: String,
    /// What the budget is and why it keeps the comparison fair (printed in the report).
    #[serde(default)]
    pub description: String,
    /// The environment config: a built-in name or a TOML file.
    #[serde(default = "default_environment")]
    pub environment: String,
    /// Methods, in the report's order.
    pub methods: Vec<TrainMethod>,
    /// Seeds: each method trains once per seed (the optimizer's seed).
    pub seeds: Vec<u64>,
    /// Baselines evaluated beside the trained policies (`none`, `uvls`, `threshold`, `mpc`).
    #[serde(default)]
    pub baselines: Vec<String>,
    /// The evaluation scenario set.
    #[serde(default = "default_test_set")]
    pub test_set: String,
    /// Test-time MSO adaptation: CMA-ES rollouts per unseen scenario for the meta methods
    /// (0: the mean training latent). Counted in Table III.
    #[serde(default)]
    pub adaptation_budget: usize,
    /// The training settings every method shares (a `fidvr train` config without `method`):
    /// the same iterations, directions, scenarios per direction and rollout length, so every
    /// method gets the same episodes.
    pub training: toml::Table,
    /// Per-method changes to `training` (e.g. `[overrides.ars.optimizer] step_size = 0.02`),
    /// merged table by table.
    #[serde(default)]
    pub overrides: BTreeMap<String, toml::Table>,
}

fn default_environment() -> String {
    "rlgc".into()
}

fn default_test_set() -> String {
    "test".into()
}

/// An experiment config that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("experiment config {field}: {message}")]
pub struct ExperimentError {
    /// The field.
    pub field: String,
    /// What is wrong.
    pub message: String,
}

fn err(field: impl Into<String>, message: impl Into<String>) -> ExperimentError {
    ExperimentError {
        field: field.into(),
        message: message.into(),
    }
}

/// Merges `over` into `base`: tables merge key by key, anything else replaces.
fn merge(base: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}

/// The kebab-case name of a method (as in configs and file names).
pub fn method_name(m: TrainMethod) -> String {
    match toml::Value::try_from(m) {
        Ok(toml::Value::String(s)) => s,
        _ => format!("{m:?}"),
    }
}

impl ExperimentConfig {
    /// Parses and checks a config (every method's training config is built once).
    ///
    /// # Errors
    /// TOML syntax, unknown fields, empty lists, a method or seed given twice, an adaptation
    /// budget above [`MAX_ADAPTATION_BUDGET`], a training config that does not validate.
    pub fn from_toml(text: &str, source: &str) -> Result<ExperimentConfig, ExperimentError> {
        let c: ExperimentConfig = toml::from_str(text).map_err(|e| err(source, e.to_string()))?;
        if c.methods.is_empty() {
            return Err(err("methods", "at least one method"));
        }
        let mut seen_methods = std::collections::BTreeSet::new();
        if let Some(m) = c
            .methods
            .iter()
            .find(|m| !seen_methods.insert(method_name(**m)))
        {
            return Err(err(
                "methods",
                format!("method '{}' is given twice", method_name(*m)),
            ));
        }
        if c.seeds.is_empty() {
            return Err(err("seeds", "at least one seed"));
        }
        let mut seen = std::collections::BTreeSet::new();
        if let Some(s) = c.seeds.iter().find(|s| !seen.insert(**s)) {
            return Err(err("seeds", format!("seed {s} is given twice")));
        }
        // The bound `fidvr evaluate --adaptation-budget` and the coordinator's `Evaluate`
        // apply: the experiment evaluates through the same code.
        if c.adaptation_budget > MAX_ADAPTATION_BUDGET {
            return Err(err(
                "adaptation_budget",
                format!(
                    "expected 0 to {MAX_ADAPTATION_BUDGET} rollouts per scenario, got {}",
                    c.adaptation_budget
                ),
            ));
        }
        if c.training.contains_key("method") {
            return Err(err(
                "training.method",
                "the method comes from `methods`, not from the shared settings",
            ));
        }
        for name in c.overrides.keys() {
            if !c.methods.iter().any(|m| &method_name(*m) == name) {
                return Err(err(
                    format!("overrides.{name}"),
                    "not one of the experiment's methods",
                ));
            }
        }
        for b in &c.baselines {
            if !["none", "uvls", "threshold", "mpc"].contains(&b.as_str()) {
                return Err(err(
                    "baselines",
                    format!("unknown baseline '{b}' (none, uvls, threshold, mpc)"),
                ));
            }
        }
        for &m in &c.methods {
            c.train_config(m, c.seeds[0])?;
        }
        Ok(c)
    }

    /// The training config of one run: the shared settings, the method's overrides, the
    /// method and the seed.
    ///
    /// # Errors
    /// The merged settings are not a valid training config.
    pub fn train_config(
        &self,
        method: TrainMethod,
        seed: u64,
    ) -> Result<TrainConfig, ExperimentError> {
        let name = method_name(method);
        let mut t = self.training.clone();
        if let Some(o) = self.overrides.get(&name) {
            merge(&mut t, o);
        }
        t.insert("method".into(), toml::Value::String(name.clone()));
        let mut seed_table = toml::Table::new();
        seed_table.insert("seed".into(), toml::Value::Integer(seed as i64));
        let mut opt = toml::Table::new();
        opt.insert("optimizer".into(), toml::Value::Table(seed_table));
        merge(&mut t, &opt);
        let config: TrainConfig = toml::Value::Table(t)
            .try_into()
            .map_err(|e: toml::de::Error| err(format!("training ({name})"), e.to_string()))?;
        config
            .validate()
            .map_err(|e| err(format!("training ({name})"), e.to_string()))?;
        Ok(config)
    }

    /// Every run, in the order they are trained: (method, seed).
    pub fn runs(&self) -> Vec<(TrainMethod, u64)> {
        // Seed-major: an interrupted experiment has every method at its first seeds.
        self.seeds
            .iter()
            .flat_map(|&s| self.methods.iter().map(move |&m| (m, s)))
            .collect()
    }
}

/// One evaluated episode, as the per-scenario CSVs hold it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScenarioResult {
    /// The scenario.
    pub scenario: String,
    /// The reference episode's reward.
    pub reward: f64,
    /// Failed by the reference environment's rule.
    pub failed: bool,
    /// Failed by the sustained check (every observed voltage at least 0.9 pu from 5 s after
    /// clearing to the end).
    pub failed_sustained: bool,
    /// Load shed, MW.
    pub shed_mw: f64,
    /// Computation time of the controller's decisions over the episode, s.
    pub decision_s: f64,
    /// Control decisions taken.
    pub decisions: u32,
    /// Rollouts spent adapting to the scenario (test-time MSO).
    pub adaptation_rollouts: u32,
    /// Network solutions of the episode that stopped short of the tolerance (near voltage
    /// collapse; see `sim_core::env::EpisodeOutcome::unconverged_network_solutions`). `None`
    /// for a result file written before it was recorded.
    #[serde(default)]
    pub unconverged_network_solutions: Option<usize>,
}

/// Mean and spread of a quantity over seeds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation (0 for one seed).
    pub std: f64,
    /// Smallest and largest.
    pub min: f64,
    /// Largest.
    pub max: f64,
}

impl Spread {
    /// Of `xs` (empty: all NaN).
    pub fn of(xs: &[f64]) -> Spread {
        let n = xs.len() as f64;
        let mean = xs.iter().sum::<f64>() / n;
        let var = if xs.len() > 1 {
            xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1.0)
        } else {
            0.0
        };
        Spread {
            mean,
            std: var.sqrt(),
            min: xs.iter().copied().fold(f64::INFINITY, f64::min),
            max: xs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    }
}

/// One row of Table II: a controller (a method over its seeds, or a baseline).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TableRow {
    /// Method or baseline name.
    pub name: String,
    /// Seeds (1 for a baseline).
    pub runs: usize,
    /// Average test reward per run, over runs.
    pub reward: Spread,
    /// Failed cases by the reference rule per run, over runs.
    pub failed: Spread,
    /// Failed cases by the sustained check per run, over runs.
    pub failed_sustained: Spread,
    /// Mean decision time per control step, s.
    pub decision_s_per_step: f64,
    /// Mean adaptation rollouts per scenario.
    pub adaptation_rollouts: f64,
}

/// Summarizes the runs of one controller (one result list per seed; every list covers the
/// same scenarios).
pub fn summarize(name: &str, runs: &[Vec<ScenarioResult>]) -> TableRow {
    let per_run =
        |f: &dyn Fn(&[ScenarioResult]) -> f64| -> Vec<f64> { runs.iter().map(|r| f(r)).collect() };
    let mean_reward = per_run(&|r| r.iter().map(|x| x.reward).sum::<f64>() / r.len().max(1) as f64);
    let failed = per_run(&|r| r.iter().filter(|x| x.failed).count() as f64);
    let sustained = per_run(&|r| r.iter().filter(|x| x.failed_sustained).count() as f64);
    let all = runs.iter().flatten();
    let (time, decisions, adapt, n) = all.fold((0.0, 0u64, 0u64, 0u64), |(t, d, a, n), x| {
        (
            t + x.decision_s,
            d + u64::from(x.decisions),
            a + u64::from(x.adaptation_rollouts),
            n + 1,
        )
    });
    TableRow {
        name: name.to_string(),
        runs: runs.len(),
        reward: Spread::of(&mean_reward),
        failed: Spread::of(&failed),
        failed_sustained: Spread::of(&sustained),
        decision_s_per_step: time / decisions.max(1) as f64,
        adaptation_rollouts: adapt as f64 / n.max(1) as f64,
    }
}

/// The paper's ranking by average test reward, worst first (Table II; MPC, its reference,
/// last).
pub const PAPER_ORDER: [&str; 6] = [
    "ars",
    "guided-es",
    "guided-meta-es",
    "guided-meta-es-mask",
    "guided-meta-es-tam",
    "mpc",
];

/// How a difference between two controllers compares with the spread over seeds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// The one the paper ranks higher is better by more than the seeds' spread.
    Agrees,
    /// The difference is within the seeds' spread (the two sample standard deviations added).
    Tie,
    /// The one the paper ranks higher is worse by more than the seeds' spread.
    Reversed,
}

/// One step of the paper's ranking as it came out here.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RankStep {
    /// The controller the paper ranks lower.
    pub lower: String,
    /// The one it ranks next above it.
    pub higher: String,
    /// `higher`'s average test reward minus `lower`'s (positive: as in the paper).
    pub reward_gain: f64,
    /// The two rewards' sample standard deviations over seeds, added.
    pub spread: f64,
    /// `lower`'s failed cases minus `higher`'s (positive: as in the paper).
    pub failures_saved: f64,
    /// The reward's verdict.
    pub verdict: Verdict,
}

/// Each consecutive pair of [`PAPER_ORDER`] present in `rows`, compared by average test
/// reward against the spread over seeds.
pub fn paper_ranking(rows: &[TableRow]) -> Vec<RankStep> {
    let present: Vec<&TableRow> = PAPER_ORDER
        .iter()
        .filter_map(|n| rows.iter().find(|r| r.name == *n))
        .collect();
    present
        .windows(2)
        .map(|w| {
            let (lo, hi) = (w[0], w[1]);
            let gain = hi.reward.mean - lo.reward.mean;
            let spread = lo.reward.std + hi.reward.std;
            let verdict = if gain > spread {
                Verdict::Agrees
            } else if gain < -spread {
                Verdict::Reversed
            } else {
                Verdict::Tie
            };
            RankStep {
                lower: lo.name.clone(),
                higher: hi.name.clone(),
                reward_gain: gain,
                spread,
                failures_saved: lo.failed.mean - hi.failed.mean,
                verdict,
            }
        })
        .collect()
}

/// How hard the test scenarios are across every evaluated controller (reference rule).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Difficulty {
    /// Test scenarios.
    pub scenarios: usize,
    /// Failed by every trained run and every baseline: nothing here saves them.
    pub failed_by_all: usize,
    /// Failed by every trained run (some baseline may save them).
    pub failed_by_every_run: usize,
    /// Of those, saved by each baseline.
    pub every_run_fails_but_saved_by: BTreeMap<String, usize>,
    /// Saved by every trained run and every baseline.
    pub saved_by_all: usize,
    /// Per method: scenarios failed by every seed, and by at least one seed.
    pub seed_agreement: BTreeMap<String, (usize, usize)>,
}

/// The difficulty of the scenarios from the per-scenario results: `runs` by method (one list
/// per seed), `baselines` by name; every list covers the same scenarios in the same order.
pub fn difficulty(
    runs: &BTreeMap<String, Vec<Vec<ScenarioResult>>>,
    baselines: &BTreeMap<String, Vec<ScenarioResult>>,
) -> Difficulty {
    let all_runs: Vec<&Vec<ScenarioResult>> = runs.values().flatten().collect();
    // Every list should cover the same scenarios; the shortest bounds what can be compared.
    let n = all_runs
        .iter()
        .map(|r| r.len())
        .chain(baselines.values().map(Vec::len))
        .min()
        .unwrap_or(0);
    let every_run_fails = |k: usize| !all_runs.is_empty() && all_runs.iter().all(|r| r[k].failed);
    let mut d = Difficulty {
        scenarios: n,
        failed_by_all: 0,
        failed_by_every_run: 0,
        every_run_fails_but_saved_by: baselines.keys().map(|b| (b.clone(), 0)).collect(),
        saved_by_all: 0,
        seed_agreement: BTreeMap::new(),
    };
    for k in 0..n {
        let baseline_fails = baselines.values().all(|r| r[k].failed);
        if every_run_fails(k) {
            d.failed_by_every_run += 1;
            if baseline_fails {
                d.failed_by_all += 1;
            }
            for (b, r) in baselines {
                if !r[k].failed {
                    *d.every_run_fails_but_saved_by.entry(b.clone()).or_default() += 1;
                }
            }
        }
        if all_runs.iter().all(|r| !r[k].failed) && baselines.values().all(|r| !r[k].failed) {
            d.saved_by_all += 1;
        }
    }
    for (m, seeds) in runs.iter().filter(|(_, s)| !s.is_empty()) {
        let every = (0..n)
            .filter(|&k| seeds.iter().all(|r| r[k].failed))
            .count();
        let any = (0..n)
            .filter(|&k| seeds.iter().any(|r| r[k].failed))
            .count();
        d.seed_agreement.insert(m.clone(), (every, any));
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;

    const CONFIG: &str = r#"
name = "t"
methods = ["ars", "guided-meta-es-tam"]
seeds = [1, 2]
baselines = ["none", "uvls"]

[training]
iterations = 3
scenarios_per_direction = 2

[training.policy]
lstm = 4
fc = 4

[training.optimizer]
directions = 4
top_directions = 2
sigma = 0.5
step_size = 0.05

[training.mso]
latent_dim = 2
inner_iterations = 10
evaluations = 4

[overrides.ars.optimizer]
step_size = 0.02
"#;

    #[test]
    fn every_run_gets_the_shared_settings_its_overrides_and_its_seed() {
        let c = ExperimentConfig::from_toml(CONFIG, "t.toml").unwrap();
        assert_eq!(c.runs().len(), 4);
        let ars = c.train_config(TrainMethod::Ars, 2).unwrap();
        assert_eq!(ars.optimizer.step_size, 0.02);
        assert_eq!(ars.optimizer.sigma, 0.5);
        assert_eq!(ars.optimizer.seed, 2);
        assert_eq!(ars.policy.lstm, 4);
        let tam = c.train_config(TrainMethod::GuidedMetaEsTam, 1).unwrap();
        assert_eq!(tam.optimizer.step_size, 0.05, "overrides are per method");
        assert_eq!(tam.optimizer.seed, 1);
        assert_eq!(tam.iterations, 3);
        assert_eq!(
            method_name(TrainMethod::GuidedMetaEsTam),
            "guided-meta-es-tam"
        );
    }

    #[test]
    fn bad_configs_name_the_field() {
        let bad = |from: &str, to: &str| {
            ExperimentConfig::from_toml(&CONFIG.replace(from, to), "t.toml")
                .unwrap_err()
                .field
        };
        assert_eq!(bad("seeds = [1, 2]", "seeds = []"), "seeds");
        assert_eq!(bad("seeds = [1, 2]", "seeds = [1, 1]"), "seeds");
        assert_eq!(bad("\"uvls\"]", "\"pid\"]"), "baselines");
        assert_eq!(
            bad("[overrides.ars.optimizer]", "[overrides.es.optimizer]"),
            "overrides.es"
        );
        assert_eq!(
            bad("top_directions = 2", "top_directions = 9"),
            "training (ars)"
        );
    }

    #[test]
    fn a_method_given_twice_is_refused_naming_it() {
        let e = ExperimentConfig::from_toml(
            &CONFIG.replace(
                "methods = [\"ars\", \"guided-meta-es-tam\"]",
                "methods = [\"ars\", \"guided-meta-es-tam\", \"ars\"]",
            ),
            "t.toml",
        )
        .unwrap_err();
        assert_eq!(e.field, "methods");
        assert!(e.message.contains("'ars' is given twice"), "{e}");
    }

    #[test]
    fn the_adaptation_budget_has_the_bound_of_fidvr_evaluate() {
        let with = |budget: usize| {
            ExperimentConfig::from_toml(
                &CONFIG.replace(
                    "seeds = [1, 2]",
                    &format!("seeds = [1, 2]\nadaptation_budget = {budget}"),
                ),
                "t.toml",
            )
        };
        let c = with(MAX_ADAPTATION_BUDGET).unwrap();
        assert_eq!(c.adaptation_budget, MAX_ADAPTATION_BUDGET);
        let e = with(MAX_ADAPTATION_BUDGET + 1).unwrap_err();
        assert_eq!(e.field, "adaptation_budget");
        assert!(e.message.contains("expected 0 to 1000"), "{e}");
        assert!(e.message.contains("got 1001"), "{e}");
    }

    #[test]
    fn the_shipped_presets_parse_and_give_every_method_the_same_budget() {
        for (name, text) in [
            (
                "smoke",
                include_str!("../../configs/experiments/smoke.toml"),
            ),
            (
                "two-core",
                include_str!("../../configs/experiments/two-core.toml"),
            ),
            (
                "paper",
                include_str!("../../configs/experiments/paper.toml"),
            ),
        ] {
            let c = ExperimentConfig::from_toml(text, name).unwrap();
            assert_eq!(c.methods.len(), 5, "{name}");
            let budgets: Vec<_> = c
                .methods
                .iter()
                .map(|&m| {
                    let t = c.train_config(m, c.seeds[0]).unwrap();
                    (
                        t.iterations,
                        t.optimizer.directions,
                        t.scenarios_per_direction,
                        t.rollout_length,
                        t.policy.lstm,
                    )
                })
                .collect();
            assert!(
                budgets.windows(2).all(|w| w[0] == w[1]),
                "{name}: {budgets:?}"
            );
        }
    }

    #[test]
    fn a_summary_is_the_mean_and_spread_over_seeds() {
        let r = |reward: f64, failed: bool| ScenarioResult {
            scenario: "s".into(),
            reward,
            failed,
            failed_sustained: failed,
            shed_mw: 0.0,
            decision_s: 0.01,
            decisions: 10,
            adaptation_rollouts: 2,
            unconverged_network_solutions: Some(0),
        };
        let row = summarize(
            "m",
            &[
                vec![r(-100.0, false), r(-300.0, true)],
                vec![r(-400.0, true), r(-600.0, true)],
            ],
        );
        // Seed means -200 and -500: mean -350, sample std 212.13.
        assert_eq!(row.reward.mean, -350.0);
        assert!((row.reward.std - 212.132).abs() < 1e-3);
        assert_eq!(
            (row.failed.mean, row.failed.min, row.failed.max),
            (1.5, 1.0, 2.0)
        );
        assert!((row.decision_s_per_step - 0.001).abs() < 1e-15);
        assert_eq!(row.adaptation_rollouts, 2.0);
    }

    fn result(failed: bool) -> ScenarioResult {
        ScenarioResult {
            scenario: "s".into(),
            reward: if failed { -10000.0 } else { -100.0 },
            failed,
            failed_sustained: failed,
            shed_mw: 0.0,
            decision_s: 0.0,
            decisions: 0,
            adaptation_rollouts: 0,
            unconverged_network_solutions: Some(0),
        }
    }

    #[test]
    fn the_paper_ranking_is_judged_against_the_seeds_spread() {
        let row = |name: &str, rewards: &[f64], failed: &[f64]| TableRow {
            name: name.into(),
            runs: rewards.len(),
            reward: Spread::of(rewards),
            failed: Spread::of(failed),
            failed_sustained: Spread::of(failed),
            decision_s_per_step: 0.0,
            adaptation_rollouts: 0.0,
        };
        let rows = [
            // Out of the paper's order on purpose, with a baseline the ranking ignores.
            row("guided-es", &[-900.0, -1100.0], &[9.0, 11.0]),
            row("ars", &[-500.0, -700.0], &[12.0, 14.0]),
            row("none", &[-5000.0], &[100.0]),
            row("guided-meta-es", &[-1000.0, -1010.0], &[5.0, 7.0]),
            row("guided-meta-es-tam", &[-100.0, -110.0], &[1.0, 1.0]),
        ];
        let steps = paper_ranking(&rows);
        let pairs: Vec<(&str, &str, Verdict)> = steps
            .iter()
            .map(|s| (s.lower.as_str(), s.higher.as_str(), s.verdict))
            .collect();
        assert_eq!(
            pairs,
            [
                // -1000 vs -600: 400 worse, beyond 141 + 141.
                ("ars", "guided-es", Verdict::Reversed),
                // -1005 vs -1000: within 141 + 7.
                ("guided-es", "guided-meta-es", Verdict::Tie),
                // The mask is missing: the meta method is compared with TAM.
                ("guided-meta-es", "guided-meta-es-tam", Verdict::Agrees),
            ]
        );
        assert_eq!(steps[0].reward_gain, -400.0);
        assert_eq!(steps[0].failures_saved, 3.0);
        assert!((steps[0].spread - 2.0 * 141.421356).abs() < 1e-4);
    }

    #[test]
    fn difficulty_counts_what_every_controller_fails_and_what_the_seeds_agree_on() {
        let list = |f: &[bool]| f.iter().map(|&x| result(x)).collect::<Vec<_>>();
        // Four scenarios: 0 failed by everyone, 1 by every run but not MPC, 2 by one seed,
        // 3 by nobody.
        let runs = BTreeMap::from([
            (
                "ars".to_string(),
                vec![
                    list(&[true, true, true, false]),
                    list(&[true, true, false, false]),
                ],
            ),
            ("tam".to_string(), vec![list(&[true, true, false, false])]),
        ]);
        let baselines = BTreeMap::from([
            ("mpc".to_string(), list(&[true, false, false, false])),
            ("none".to_string(), list(&[true, true, true, false])),
        ]);
        let d = difficulty(&runs, &baselines);
        assert_eq!(d.scenarios, 4);
        assert_eq!(d.failed_by_all, 1);
        assert_eq!(d.failed_by_every_run, 2);
        assert_eq!(d.every_run_fails_but_saved_by["mpc"], 1);
        assert_eq!(d.every_run_fails_but_saved_by["none"], 0);
        assert_eq!(d.saved_by_all, 1);
        assert_eq!(d.seed_agreement["ars"], (2, 3));
        assert_eq!(d.seed_agreement["tam"], (2, 2));
    }
}
