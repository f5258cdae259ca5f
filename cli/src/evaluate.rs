//! `fidvr evaluate`: runs a policy over a scenario set and counts the failures, by the
//! reference environment's rule and by the paper's.

use std::time::Instant;

use anyhow::anyhow;
use serde::Serialize;
use sim_core::env::{EnvInfo, Environment, EpisodeEnd, FidvrEnv};
use sim_core::scenario::{FaultScenario, ScenarioSet};

use crate::episode::{load_config, make_policy};
use crate::Failure;

/// The paper's failure rule (eq. 3): a voltage below this level ...
const PAPER_LEVEL_PU: f64 = 0.95;
/// ... later than this after clearing.
const PAPER_DELAY_S: f64 = 4.0;

/// Arguments of `fidvr evaluate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The policy: none, uvls, or a trained policy file (`policy.json` of `fidvr train`).
    #[arg(long, value_name = "POLICY", default_value = "none")]
    policy: String,
    /// For a trained policy with latents: rollouts spent searching the latent of a scenario it
    /// was not trained on (weights frozen; 0: use the mean training latent).
    #[arg(long, value_name = "N", default_value_t = 24)]
    adapt_budget: usize,
    /// Scenario set: train or test; or one scenario id.
    #[arg(long, value_name = "SET|ID", default_value = "train")]
    set: String,
    /// The environment config: rlgc (default), paper, or a TOML file.
    #[arg(long, value_name = "NAME|FILE")]
    env_config: Option<String>,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
    /// Print per-scenario results as JSON.
    #[arg(long)]
    json: bool,
}

/// One scenario's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct Outcome {
    /// Scenario id.
    pub id: String,
    /// Total reward.
    pub reward: f64,
    /// Control steps taken.
    pub steps: usize,
    /// How it ended.
    pub end: Option<EpisodeEnd>,
    /// The reference rule fired (below the failure level after the failure delay), or the
    /// simulation diverged.
    pub failed: bool,
    /// The paper's rule: any observed voltage below 0.95 pu later than 4 s after clearing.
    pub failed_paper_rule: bool,
    /// Lowest observed voltage later than 4 s after clearing, pu.
    pub min_voltage_late_pu: Option<f64>,
    /// Load shed, MW.
    pub shed_mw: f64,
    /// Rollouts spent adapting the latent (trained policies on unseen scenarios).
    pub adaptation_rollouts: usize,
}

#[derive(Serialize)]
struct Report<'a> {
    config: &'a str,
    policy: &'a str,
    set: &'a str,
    scenarios: usize,
    failed: usize,
    failed_paper_rule: usize,
    mean_reward: f64,
    wall_time_s: f64,
    outcomes: &'a [Outcome],
}

/// Runs one episode of `scenario` under the named policy.
///
/// # Errors
/// A scenario the environment cannot run.
pub fn episode(
    env: &mut FidvrEnv,
    info: &EnvInfo,
    policy_name: &str,
    scenario: &FaultScenario,
) -> Result<Outcome, Failure> {
    let mut policy = make_policy(policy_name, info)?;
    let mut obs = env
        .reset(scenario)
        .map_err(|e| Failure::Input(anyhow!(e)))?;
    policy.reset();
    let t_clear = scenario.fault_start_s + scenario.fault_duration_s;
    let n_v = info.observed_buses.len();
    let mut action = vec![1.0; info.action_size];
    let (mut reward, mut shed, mut steps) = (0.0, 0.0, 0usize);
    let mut late: Option<f64> = None;
    loop {
        policy.act(&obs, &mut action);
        let st = env.step(&action);
        reward += st.reward;
        shed += st.info.shed_mw.iter().sum::<f64>();
        steps += 1;
        if st.info.time_s > t_clear + PAPER_DELAY_S + 1e-9 {
            let m = st.obs[..n_v].iter().copied().fold(f64::INFINITY, f64::min);
            late = Some(late.map_or(m, |x: f64| x.min(m)));
        }
        if st.done {
            return Ok(Outcome {
                id: scenario.id.clone(),
                reward,
                steps,
                end: st.info.end,
                failed: st.info.failed,
                failed_paper_rule: st.info.diverged.is_some()
                    || late.is_some_and(|m| m < PAPER_LEVEL_PU),
                min_voltage_late_pu: late,
                shed_mw: shed,
                adaptation_rollouts: 0,
            });
        }
        obs = st.obs;
    }
}

/// Which controller an evaluation runs.
#[derive(Debug, Clone)]
enum Controller {
    Baseline(String),
    Learned(std::sync::Arc<es_core::train::TrainedPolicy>),
}

/// One episode of a trained policy: the scenario's training latent, or one searched within
/// `budget` rollouts (weights frozen), or the mean training latent.
fn learned_episode(
    env: &mut FidvrEnv,
    info: &EnvInfo,
    tp: &es_core::train::TrainedPolicy,
    scenario: &FaultScenario,
    budget: usize,
) -> Result<Outcome, Failure> {
    use es_core::rollout::{rollout, RolloutBuffers, RolloutSpec};
    let policy = es_core::LstmPolicy::new(tp.shape);
    let index = info.action_voltage_index().map_err(|e| anyhow!(e))?;
    let dim = tp.latents.dim;
    let mean_latent: Vec<f64> = if tp.latents.latents.is_empty() {
        vec![0.0; dim]
    } else {
        let n = tp.latents.latents.len() as f64;
        (0..dim)
            .map(|k| tp.latents.latents.values().map(|l| l[k]).sum::<f64>() / n)
            .collect()
    };
    let mut buffers = RolloutBuffers::new(&policy);
    fn spec<'a>(
        policy: &'a es_core::LstmPolicy,
        tp: &'a es_core::train::TrainedPolicy,
        index: &'a [usize],
        latent: &'a [f64],
    ) -> RolloutSpec<'a> {
        RolloutSpec {
            policy,
            params: &tp.params,
            normalizer: &tp.normalizer,
            latent,
            mask: tp.mask,
            action_voltage_index: index,
            max_steps: 0,
        }
    }
    let mut adaptation = 0;
    let latent = if let Some(l) = tp.latents.latents.get(&scenario.id) {
        l.clone()
    } else if dim > 0 && budget > 0 {
        let cfg = es_core::mso::MsoConfig {
            latent_dim: dim,
            evaluations: budget,
            ..Default::default()
        };
        let mut err = None;
        let (best, _) = es_core::mso::search_latent(
            |cands| {
                cands
                    .iter()
                    .map(|c| {
                        adaptation += 1;
                        match rollout(
                            env,
                            scenario,
                            &spec(&policy, tp, &index, c),
                            &mut buffers,
                            None,
                            |_| {},
                        ) {
                            Ok(r) => r.reward,
                            Err(e) => {
                                err = Some(e);
                                f64::NEG_INFINITY
                            }
                        }
                    })
                    .collect()
            },
            mean_latent,
            &cfg,
            0,
            0,
        );
        if let Some(e) = err {
            return Err(Failure::Input(anyhow!(e)));
        }
        best
    } else {
        mean_latent
    };
    let t_clear = scenario.fault_start_s + scenario.fault_duration_s;
    let n_v = info.observed_buses.len();
    let mut late: Option<f64> = None;
    let mut end = None;
    let r = rollout(
        env,
        scenario,
        &spec(&policy, tp, &index, &latent),
        &mut buffers,
        None,
        |v| {
            if v.info.time_s > t_clear + PAPER_DELAY_S + 1e-9 {
                let m = v.observation[..n_v]
                    .iter()
                    .copied()
                    .fold(f64::INFINITY, f64::min);
                late = Some(late.map_or(m, |x: f64| x.min(m)));
            }
            end = v.info.end;
        },
    )
    .map_err(|e| Failure::Input(anyhow!(e)))?;
    Ok(Outcome {
        id: scenario.id.clone(),
        reward: r.reward,
        steps: r.steps,
        end,
        failed: r.failed,
        failed_paper_rule: late.is_some_and(|m| m < PAPER_LEVEL_PU),
        min_voltage_late_pu: late,
        shed_mw: r.shed_mw,
        adaptation_rollouts: adaptation,
    })
}

/// Runs `fidvr evaluate`.
pub fn run(args: Args) -> Result<(), Failure> {
    let config = load_config(args.env_config.as_deref())?;
    let scenarios = match ScenarioSet::from_name(&args.set) {
        Some(set) => set.scenarios(),
        None => vec![FaultScenario::by_id(&args.set).ok_or_else(|| {
            anyhow!(
                "unknown scenario set or id {:?}; expected train, test or an id",
                args.set
            )
        })?],
    };
    // Fail on a bad policy name before building anything.
    let probe = FidvrEnv::new(&config).map_err(|e| Failure::Input(anyhow!(e)))?;
    let info = probe.info().clone();
    let controller = if args.policy == "none" || args.policy == "uvls" {
        make_policy(&args.policy, &info)?;
        Controller::Baseline(args.policy.clone())
    } else {
        let path = std::path::Path::new(&args.policy);
        if !path.is_file() {
            return Err(Failure::Input(anyhow!(
                "unknown policy {:?}; expected none, uvls or a policy.json of `fidvr train`",
                args.policy
            )));
        }
        let tp = crate::episode::read_trained_policy(path, &info)?;
        Controller::Learned(std::sync::Arc::new(tp))
    };
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, scenarios.len().max(1));
    let started = Instant::now();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut results: Vec<Option<Result<Outcome, String>>> = vec![None; scenarios.len()];
    let slots = std::sync::Mutex::new(&mut results);
    let mut first_env = Some(probe);
    std::thread::scope(|scope| -> Result<(), Failure> {
        let mut handles = Vec::new();
        for _ in 0..threads {
            let env = match first_env.take() {
                Some(e) => e,
                None => FidvrEnv::new(&config).map_err(|e| Failure::Input(anyhow!(e)))?,
            };
            let (next, slots, scenarios, info, controller, budget) = (
                &next,
                &slots,
                &scenarios,
                &info,
                &controller,
                args.adapt_budget,
            );
            handles.push(scope.spawn(move || {
                let mut env = env;
                loop {
                    let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(sc) = scenarios.get(k) else { break };
                    let r = match controller {
                        Controller::Baseline(name) => episode(&mut env, info, name, sc),
                        Controller::Learned(tp) => learned_episode(&mut env, info, tp, sc, budget),
                    }
                    .map_err(|e| match e {
                        Failure::Input(e) | Failure::Computation(e) => format!("{e:#}"),
                    });
                    slots.lock().unwrap_or_else(|e| e.into_inner())[k] = Some(r);
                }
            }));
        }
        for h in handles {
            h.join()
                .map_err(|_| anyhow!("an evaluation thread panicked"))?;
        }
        Ok(())
    })?;
    let wall = started.elapsed().as_secs_f64();
    let mut outcomes = Vec::with_capacity(scenarios.len());
    for r in results {
        match r {
            Some(Ok(o)) => outcomes.push(o),
            Some(Err(e)) => return Err(Failure::Input(anyhow!(e))),
            None => return Err(Failure::Computation(anyhow!("a scenario was not run"))),
        }
    }
    let failed = outcomes.iter().filter(|o| o.failed).count();
    let failed_paper = outcomes.iter().filter(|o| o.failed_paper_rule).count();
    let mean = outcomes.iter().map(|o| o.reward).sum::<f64>() / outcomes.len().max(1) as f64;
    if args.json {
        let report = Report {
            config: &config.name,
            policy: &args.policy,
            set: &args.set,
            scenarios: outcomes.len(),
            failed,
            failed_paper_rule: failed_paper,
            mean_reward: mean,
            wall_time_s: wall,
            outcomes: &outcomes,
        };
        println!(
            "{}",
            serde_json::to_string_pretty(&report).map_err(anyhow::Error::from)?
        );
    } else {
        println!(
            "{:<20} {:>10} {:>5} {:>9} {:>7} {:>7} {:>9}",
            "scenario", "reward", "steps", "end", "failed", "paper", "late Vmin"
        );
        for o in &outcomes {
            println!(
                "{:<20} {:>10.1} {:>5} {:>9} {:>7} {:>7} {:>9}",
                o.id,
                o.reward,
                o.steps,
                o.end
                    .map_or("-".into(), |e| format!("{e:?}").to_lowercase()),
                o.failed,
                o.failed_paper_rule,
                o.min_voltage_late_pu
                    .map_or("-".into(), |v| format!("{v:.3}"))
            );
        }
        println!(
            "{} config, policy {}, set {}: {failed} of {} fail the reference rule (below {} pu {} s after clearing), {failed_paper} the paper's (below 0.95 pu 4 s after clearing); mean reward {mean:.1}; {wall:.2} s wall on {threads} threads",
            config.name,
            args.policy,
            args.set,
            outcomes.len(),
            info.reward.failure_level_pu,
            info.reward.failure_delay_s
        );
    }
    Ok(())
}
