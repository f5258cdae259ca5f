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
    /// The policy: none or uvls.
    #[arg(long, value_name = "POLICY", default_value = "none")]
    policy: String,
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
            });
        }
        obs = st.obs;
    }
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
    make_policy(&args.policy, &info)?;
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
            let (next, slots, scenarios, info, policy) =
                (&next, &slots, &scenarios, &info, args.policy.as_str());
            handles.push(scope.spawn(move || {
                let mut env = env;
                loop {
                    let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(sc) = scenarios.get(k) else { break };
                    let r = episode(&mut env, info, policy, sc).map_err(|e| match e {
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
