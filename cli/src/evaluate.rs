//! `fidvr evaluate`: runs a policy over a scenario set and counts the failures, by the
//! reference environment's rule and by the paper's.

use std::time::Instant;

use anyhow::anyhow;
use es_core::evaluation::{evaluate_scenario, ScenarioEvaluation, MAX_ADAPTATION_BUDGET};
use serde::Serialize;
use sim_core::env::{
    run_episode, Controller, EnvConfig, EpisodeError, EpisodeOutcome, FidvrEnv, BASELINES,
};
use sim_core::scenario::{FaultScenario, ScenarioSet};

use crate::episode::{build_env, config_for};
use crate::Failure;

/// Arguments of `fidvr evaluate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The policy: none, uvls, threshold, mpc (model-predictive control, `[mpc]` of the
    /// environment config), or a trained policy file (`policy.json` of `fidvr train`).
    #[arg(long, value_name = "POLICY", default_value = "none")]
    policy: String,
    /// For a trained policy with latents: rollouts spent searching the latent of a scenario it
    /// was not trained on, weights frozen (0: use the mean training latent; at most 1000).
    #[arg(long, visible_alias = "adapt-budget", value_name = "N", default_value_t = 24,
          value_parser = parse_adaptation_budget)]
    adaptation_budget: usize,
    /// Scenario set: train or test; or one scenario id.
    #[arg(long, value_name = "SET|ID", default_value = "train")]
    set: String,
    /// The environment config: rlgc (default), paper, or a TOML file.
    #[arg(long, value_name = "NAME|FILE")]
    env_config: Option<String>,
    /// A PSS/E RAW file to use as the base operating point (pf1; pf2 to pf4 scaled from it)
    /// instead of the config's case.
    #[arg(long, value_name = "RAW")]
    case: Option<std::path::PathBuf>,
    /// A DYR file with the composite loads (and machines) instead of the config's.
    #[arg(long, value_name = "DYR")]
    dyr: Option<std::path::PathBuf>,
    /// Evaluate a trained policy on an environment other than the one it was trained for
    /// (another config name, case files or episode settings: a robustness study), with a
    /// warning naming what differs, instead of refusing it. Its sizes must still fit.
    #[arg(long)]
    other_environment: bool,
    /// Worker threads, 1 to 1024 (default: all cores). Results do not depend on it.
    #[arg(long, value_name = "N", value_parser = crate::simulate::parse_threads)]
    threads: Option<usize>,
    /// Print per-scenario results as JSON.
    #[arg(long)]
    json: bool,
    /// Also write the per-scenario results to this CSV file.
    #[arg(long, value_name = "FILE")]
    csv: Option<std::path::PathBuf>,
}

/// An adaptation budget: 0 to [`MAX_ADAPTATION_BUDGET`] rollouts.
fn parse_adaptation_budget(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(n) if n <= MAX_ADAPTATION_BUDGET => Ok(n),
        _ => Err(format!(
            "expected 0 to {MAX_ADAPTATION_BUDGET} rollouts, got {s:?}"
        )),
    }
}

/// One scenario's outcome.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct Outcome {
    /// Scenario id.
    pub id: String,
    /// What the episode came to (the reference outcome and the checks over the whole run) and
    /// the rollouts spent adapting the latent (trained policies on unseen scenarios).
    #[serde(flatten)]
    pub evaluation: ScenarioEvaluation,
    /// What the MPC baseline spent deciding (`--policy mpc` only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mpc: Option<sim_core::env::MpcStats>,
}

#[derive(Serialize)]
struct Report<'a> {
    config: &'a str,
    policy: &'a str,
    set: &'a str,
    scenarios: usize,
    failed: usize,
    failed_sustained: usize,
    failed_paper_rule: usize,
    mean_reward: f64,
    mean_shed_mw: f64,
    /// Network solutions short of the tolerance, in all, and the scenarios that had any.
    unconverged_network_solutions: usize,
    scenarios_with_unconverged_network_solutions: usize,
    /// Trained policies: the adaptation budget per unseen scenario and the rollouts spent in
    /// all (the judged runs not counted).
    #[serde(skip_serializing_if = "Option::is_none")]
    adaptation_budget: Option<usize>,
    adaptation_rollouts: usize,
    wall_time_s: f64,
    by_operating_point: Vec<OperatingPointSummary>,
    outcomes: &'a [Outcome],
}

/// Runs one episode of `scenario` under a built-in controller, to the end of the run (the
/// reference outcome is its prefix).
///
/// # Errors
/// A scenario the environment cannot run.
fn baseline_episode(
    env: &mut FidvrEnv,
    controller: &mut Controller,
    scenario: &FaultScenario,
) -> Result<Outcome, Failure> {
    env.set_full_length(true);
    let outcome = run_episode(env, controller, scenario).map_err(|e| match e {
        EpisodeError::Env(e) => Failure::Input(anyhow!(e)),
        e => Failure::Computation(anyhow!(e)),
    })?;
    Ok(Outcome {
        id: scenario.id.clone(),
        evaluation: ScenarioEvaluation {
            outcome,
            adaptation_rollouts: 0,
        },
        mpc: controller.mpc_stats(),
    })
}

/// Which policy an evaluation runs.
#[derive(Debug, Clone)]
enum Evaluated {
    Baseline(String),
    Learned(std::sync::Arc<es_core::train::TrainedPolicy>),
}

/// Runs `fidvr evaluate`.
pub fn run(args: Args) -> Result<(), Failure> {
    let config = config_for(
        args.env_config.as_deref(),
        args.case.as_deref(),
        args.dyr.as_deref(),
    )?;
    let scenarios = match ScenarioSet::from_name(&args.set) {
        Some(set) => set.scenarios(),
        None => vec![FaultScenario::by_id(&args.set).ok_or_else(|| {
            anyhow!(
                "unknown scenario set or id {:?}; expected train, test or an id",
                args.set
            )
        })?],
    };
    let path = std::path::Path::new(&args.policy);
    let baseline = BASELINES.contains(&args.policy.as_str());
    if !baseline && !path.is_file() {
        return Err(Failure::Input(anyhow!(
            "unknown policy {:?}: not a built-in policy (none, uvls, threshold) and no such file",
            args.policy
        )));
    }
    let probe = build_env(&config)?;
    let info = probe.info().clone();
    check_fault_buses(&probe, &scenarios, &config)?;
    let evaluated = if baseline {
        Controller::baseline(&args.policy, &info, &config)
            .map_err(|e| Failure::Input(anyhow!(e)))?;
        Evaluated::Baseline(args.policy.clone())
    } else {
        let tp = crate::episode::read_trained_policy(path, &info, args.other_environment)?;
        Evaluated::Learned(std::sync::Arc::new(tp))
    };
    let threads = args
        .threads
        .unwrap_or_else(crate::simulate::all_cores)
        .clamp(1, scenarios.len().max(1));
    let started = Instant::now();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut results: Vec<Option<Result<Outcome, String>>> = vec![None; scenarios.len()];
    let slots = std::sync::Mutex::new(&mut results);
    let mut first_env = Some(probe);
    // Hidden when stderr is not a terminal.
    let bar = indicatif::ProgressBar::new(scenarios.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} scenarios, {elapsed} elapsed, ETA {eta}",
        )
        .map_err(|e| anyhow!(e))?,
    );
    std::thread::scope(|scope| -> Result<(), Failure> {
        let mut handles = Vec::new();
        for _ in 0..threads {
            let env = match first_env.take() {
                Some(e) => e,
                None => FidvrEnv::new(&config).map_err(|e| Failure::Input(anyhow!(e)))?,
            };
            let (next, slots, scenarios, info, evaluated, budget, config, bar) = (
                &next,
                &slots,
                &scenarios,
                &info,
                &evaluated,
                args.adaptation_budget,
                &config,
                &bar,
            );
            handles.push(scope.spawn(move || {
                let mut env = env;
                loop {
                    let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(sc) = scenarios.get(k) else { break };
                    let r = match evaluated {
                        Evaluated::Baseline(name) => Controller::baseline(name, info, config)
                            .map_err(|e| Failure::Input(anyhow!(e)))
                            .and_then(|mut c| baseline_episode(&mut env, &mut c, sc)),
                        Evaluated::Learned(tp) => evaluate_scenario(&mut env, info, tp, sc, budget)
                            .map(|evaluation| Outcome {
                                id: sc.id.clone(),
                                evaluation,
                                mpc: None,
                            })
                            .map_err(|e| Failure::Input(anyhow!(e))),
                    }
                    .map_err(|e| match e {
                        Failure::Input(e) | Failure::Computation(e) => format!("{e:#}"),
                    });
                    slots.lock().unwrap_or_else(|e| e.into_inner())[k] = Some(r);
                    bar.inc(1);
                }
            }));
        }
        for h in handles {
            h.join()
                .map_err(|_| anyhow!("an evaluation thread panicked"))?;
        }
        Ok(())
    })?;
    bar.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();
    let mut outcomes = Vec::with_capacity(scenarios.len());
    for r in results {
        match r {
            Some(Ok(o)) => outcomes.push(o),
            Some(Err(e)) => return Err(Failure::Input(anyhow!(e))),
            None => return Err(Failure::Computation(anyhow!("a scenario was not run"))),
        }
    }
    if let Some(path) = &args.csv {
        write_csv(path, &scenarios, &outcomes)?;
    }
    let count = |f: fn(&EpisodeOutcome) -> bool| {
        outcomes.iter().filter(|o| f(&o.evaluation.outcome)).count()
    };
    let failed = count(|o| o.failed);
    let failed_sustained = count(|o| o.failed_sustained == Some(true));
    let failed_paper = count(|o| o.failed_paper_rule);
    let n = outcomes.len().max(1) as f64;
    let mean = outcomes
        .iter()
        .map(|o| o.evaluation.outcome.reward)
        .sum::<f64>()
        / n;
    let mean_shed = outcomes
        .iter()
        .map(|o| o.evaluation.outcome.shed_mw)
        .sum::<f64>()
        / n;
    let adaptation_rollouts: usize = outcomes
        .iter()
        .map(|o| o.evaluation.adaptation_rollouts)
        .sum();
    let (unconverged, with_unconverged) = unconverged_totals(&outcomes);
    if args.json {
        let report = Report {
            config: &config.name,
            policy: &args.policy,
            set: &args.set,
            scenarios: outcomes.len(),
            failed,
            failed_sustained,
            failed_paper_rule: failed_paper,
            mean_reward: mean,
            mean_shed_mw: mean_shed,
            unconverged_network_solutions: unconverged,
            scenarios_with_unconverged_network_solutions: with_unconverged,
            adaptation_budget: (!baseline).then_some(args.adaptation_budget),
            adaptation_rollouts,
            wall_time_s: wall,
            by_operating_point: by_operating_point(&scenarios, &outcomes),
            outcomes: &outcomes,
        };
        println!(
            "{}",
            serde_json::to_string_pretty(&report).map_err(anyhow::Error::from)?
        );
    } else {
        println!(
            "{:<20} {:>10} {:>5} {:>9} {:>7} {:>9} {:>7} {:>9} {:>8}",
            "scenario",
            "reward",
            "steps",
            "end",
            "failed",
            "sustained",
            "paper",
            "late Vmin",
            "shed MW"
        );
        for o in &outcomes {
            let e = &o.evaluation.outcome;
            println!(
                "{:<20} {:>10.1} {:>5} {:>9} {:>7} {:>9} {:>7} {:>9} {:>8.1}",
                o.id,
                e.reward,
                e.steps,
                e.end
                    .map_or("-".into(), |e| format!("{e:?}").to_lowercase()),
                e.failed,
                e.failed_sustained.map_or("-".into(), |f| f.to_string()),
                e.failed_paper_rule,
                e.min_voltage_sustained_pu
                    .map_or("-".into(), |v| format!("{v:.3}")),
                e.shed_mw
            );
        }
        println!(
            "{} config, policy {}, set {}: {failed} of {} fail the reference rule (below {} pu {} s after clearing), {failed_sustained} the sustained check (below {} pu at any control step from {} s after clearing to the end), {failed_paper} the paper's (below 0.95 pu later than 4 s after clearing); mean reward {mean:.1}, mean shed {mean_shed:.1} MW; {wall:.2} s wall on {threads} threads",
            config.name,
            args.policy,
            args.set,
            outcomes.len(),
            info.reward.failure_level_pu,
            info.reward.failure_delay_s,
            info.reward.failure_level_pu,
            info.reward.failure_delay_s,
        );
        if let Some(line) = unconverged_line(&outcomes) {
            println!("{line}");
        }
        if !baseline {
            println!(
                "test-time adaptation: {adaptation_rollouts} rollouts in all (budget {} per scenario without a training latent, if the policy reads a latent)",
                args.adaptation_budget
            );
        }
        let mpc: Vec<sim_core::env::MpcStats> = outcomes.iter().filter_map(|o| o.mpc).collect();
        if !mpc.is_empty() {
            let decisions: usize = mpc.iter().map(|m| m.decisions).sum();
            let rollouts: usize = mpc.iter().map(|m| m.rollouts).sum();
            let solve: f64 = mpc.iter().map(|m| m.solve_s).sum();
            let longest = mpc.iter().map(|m| m.max_decision_s).fold(0.0, f64::max);
            println!(
                "MPC: {decisions} decisions, {rollouts} rollouts; {:.0} ms per decision on average (longest {:.0} ms), {:.1} s per scenario",
                1e3 * solve / decisions.max(1) as f64,
                1e3 * longest,
                solve / mpc.len() as f64
            );
        }
        let by_op = by_operating_point(&scenarios, &outcomes);
        if by_op.len() > 1 {
            println!(
                "{:<16} {:>9} {:>7} {:>9} {:>7} {:>11} {:>12}",
                "operating point",
                "scenarios",
                "failed",
                "sustained",
                "paper",
                "mean reward",
                "mean shed MW"
            );
            for g in &by_op {
                println!(
                    "{:<16} {:>9} {:>7} {:>9} {:>7} {:>11.1} {:>12.1}",
                    g.operating_point,
                    g.scenarios,
                    g.failed,
                    g.failed_sustained,
                    g.failed_paper_rule,
                    g.mean_reward,
                    g.mean_shed_mw
                );
            }
        }
    }
    Ok(())
}

/// Counts and means of one operating point's scenarios.
#[derive(Debug, Clone, Serialize)]
struct OperatingPointSummary {
    operating_point: String,
    scenarios: usize,
    failed: usize,
    failed_sustained: usize,
    failed_paper_rule: usize,
    mean_reward: f64,
    mean_shed_mw: f64,
}

/// The outcomes grouped by operating point, in the order they first appear.
fn by_operating_point(
    scenarios: &[FaultScenario],
    outcomes: &[Outcome],
) -> Vec<OperatingPointSummary> {
    let mut groups: Vec<OperatingPointSummary> = Vec::new();
    for (s, o) in scenarios.iter().zip(outcomes) {
        let k = match groups
            .iter()
            .position(|g| g.operating_point == s.operating_point)
        {
            Some(k) => k,
            None => {
                groups.push(OperatingPointSummary {
                    operating_point: s.operating_point.clone(),
                    scenarios: 0,
                    failed: 0,
                    failed_sustained: 0,
                    failed_paper_rule: 0,
                    mean_reward: 0.0,
                    mean_shed_mw: 0.0,
                });
                groups.len() - 1
            }
        };
        let g = &mut groups[k];
        let e = &o.evaluation.outcome;
        g.scenarios += 1;
        g.failed += usize::from(e.failed);
        g.failed_sustained += usize::from(e.failed_sustained == Some(true));
        g.failed_paper_rule += usize::from(e.failed_paper_rule);
        g.mean_reward += e.reward;
        g.mean_shed_mw += e.shed_mw;
    }
    for g in &mut groups {
        g.mean_reward /= g.scenarios as f64;
        g.mean_shed_mw /= g.scenarios as f64;
    }
    groups
}

/// Refuses a scenario set with fault buses that the environment's case does not have.
fn check_fault_buses(
    env: &FidvrEnv,
    scenarios: &[FaultScenario],
    config: &EnvConfig,
) -> Result<(), Failure> {
    let net = env.simulator().network();
    let mut absent: Vec<u32> = scenarios
        .iter()
        .filter_map(|s| s.fault_bus)
        .filter(|&b| net.bus_index(b).is_none())
        .collect();
    absent.sort_unstable();
    absent.dedup();
    if absent.is_empty() {
        return Ok(());
    }
    Err(Failure::Input(anyhow!(
        "the case {} has no bus {:?} where the scenarios put their faults",
        config
            .raw
            .as_ref()
            .map_or("(embedded IEEE 300-bus)".into(), |p| p
                .display()
                .to_string()),
        absent
    )))
}

/// Network solutions short of the tolerance over `outcomes`, and the scenarios that had any.
pub(crate) fn unconverged_totals(outcomes: &[Outcome]) -> (usize, usize) {
    let counts = outcomes
        .iter()
        .map(|o| o.evaluation.outcome.unconverged_network_solutions);
    (counts.clone().sum(), counts.filter(|&n| n > 0).count())
}

/// The report's line on them (none when there were none).
pub(crate) fn unconverged_line(outcomes: &[Outcome]) -> Option<String> {
    let (unconverged, with) = unconverged_totals(outcomes);
    (unconverged > 0).then(|| {
        format!(
            "approximate near collapse: {unconverged} network solutions in {with} of {} scenarios stopped short of the tolerance (a stalling motor left no fixed point; the last iterate was used, unpenalized)",
            outcomes.len()
        )
    })
}

/// Writes one row per scenario.
pub(crate) fn write_csv(
    path: &std::path::Path,
    scenarios: &[FaultScenario],
    outcomes: &[Outcome],
) -> Result<(), Failure> {
    use std::io::Write;
    let write = || -> std::io::Result<()> {
        let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
        writeln!(
            f,
            "id,operating_point,fault_bus,reward,steps,end,failed,failed_sustained,failed_paper_rule,min_voltage_sustained_pu,shed_mw,shed_full_mw,adaptation_rollouts,mpc_decisions,mpc_rollouts,mpc_solve_s,mpc_max_decision_s,unconverged_network_solutions"
        )?;
        for (s, o) in scenarios.iter().zip(outcomes) {
            let e = &o.evaluation.outcome;
            let opt = |v: Option<f64>| v.map_or(String::new(), |x| format!("{x}"));
            let m = o.mpc;
            writeln!(
                f,
                "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                o.id,
                s.operating_point,
                s.fault_bus.map_or(String::new(), |b| b.to_string()),
                e.reward,
                e.steps,
                e.end
                    .map_or(String::new(), |x| format!("{x:?}").to_lowercase()),
                e.failed,
                e.failed_sustained.map_or(String::new(), |x| x.to_string()),
                e.failed_paper_rule,
                opt(e.min_voltage_sustained_pu),
                e.shed_mw,
                e.shed_full_mw,
                o.evaluation.adaptation_rollouts,
                m.map_or(String::new(), |m| m.decisions.to_string()),
                m.map_or(String::new(), |m| m.rollouts.to_string()),
                opt(m.map(|m| m.solve_s)),
                opt(m.map(|m| m.max_decision_s)),
                e.unconverged_network_solutions,
            )?;
        }
        f.flush()
    };
    write().map_err(|e| Failure::Input(anyhow!("cannot write {}: {e}", path.display())))
}
