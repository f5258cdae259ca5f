//! `fidvr simulate --policy ...`: one FIDVR episode (composite loads, load shedding, reward)
//! under a baseline or a trained policy, with the dynamics outputs plus actions and rewards; and
//! `fidvr env-info`.

use std::io::Write;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{anyhow, Context};
use es_core::evaluation::{check_fits, check_shape, LearnedPolicy};
use es_core::train::TrainedPolicy;
use serde::Serialize;
use sim_core::env::{
    record_episode, Controller, EnvConfig, EnvInfo, EpisodeEnd, EpisodeError, FidvrEnv, Policy,
    StepRecord, BASELINES,
};
use sim_core::scenario::FaultScenario;

use crate::plot::{plot_voltages, Envelope};
use crate::simulate::{write_machines, write_voltages, Args};
use crate::Failure;

/// Loads a config by built-in name or TOML path.
pub(crate) fn load_config(name: Option<&str>) -> Result<EnvConfig, Failure> {
    let name = name.unwrap_or("rlgc");
    if sim_core::env::config::BUILTIN_CONFIGS.contains(&name) {
        return EnvConfig::builtin(name).map_err(|e| Failure::Input(anyhow!(e)));
    }
    let path = Path::new(name);
    if !path.exists() {
        return Err(Failure::Input(anyhow!(
            "no environment config {name:?}: built in are rlgc and paper, or give a .toml file"
        )));
    }
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    EnvConfig::from_toml(&text, &path.display().to_string()).map_err(|e| Failure::Input(anyhow!(e)))
}

/// Reads a trained policy (`policy.json` of `fidvr train`) and checks that it fits the
/// environment and was trained for it; with `other_environment`, one trained for another
/// environment (name, case or settings) is used with a warning instead of refused.
pub(crate) fn read_trained_policy(
    path: &Path,
    info: &EnvInfo,
    other_environment: bool,
) -> Result<TrainedPolicy, Failure> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| anyhow!("cannot read {}: {e}", path.display()))?;
    let tp: TrainedPolicy = serde_json::from_str(&text)
        .map_err(|e| anyhow!("{} is not a trained policy: {e}", path.display()))?;
    if !other_environment {
        check_fits(&tp, info)
            .map_err(|e| anyhow!("{} is not a usable trained policy: {e}", path.display()))?;
        return Ok(tp);
    }
    check_shape(&tp, info)
        .map_err(|e| anyhow!("{} is not a usable trained policy: {e}", path.display()))?;
    if let Err(e) = tp.check_environment(&info.config, &info.case_digest, &info.settings) {
        tracing::warn!("{}: {e}; used anyway (--other-environment)", path.display());
    }
    Ok(tp)
}

/// A trained policy for an episode of `scenario`: its training latent, or the mean training
/// latent on an unseen scenario (`fidvr evaluate` may search one instead).
fn load_learned(
    path: &Path,
    info: &EnvInfo,
    scenario: &FaultScenario,
) -> Result<Box<dyn Policy + Send>, Failure> {
    let tp = read_trained_policy(path, info, false)?;
    let policy = LearnedPolicy::for_scenario(Arc::new(tp), info, scenario)
        .map_err(|e| Failure::Input(anyhow!(e)))?;
    Ok(Box::new(policy))
}

/// The config of `--env-config` (built-in name or TOML file) with `--case`/`--dyr` applied:
/// the RAW becomes the base operating point (pf1, and the others scaled from it).
pub(crate) fn config_for(
    name: Option<&str>,
    case: Option<&Path>,
    dyr: Option<&Path>,
) -> Result<EnvConfig, Failure> {
    let mut config = load_config(name)?;
    for p in case.iter().chain(dyr.iter()) {
        if !p.is_file() {
            return Err(Failure::Input(anyhow!("no such file: {}", p.display())));
        }
    }
    // A file given here replaces whatever case the config carried, text included.
    if let Some(c) = case {
        config.raw = Some(c.to_path_buf());
        config.raw_text = None;
    }
    if let Some(d) = dyr {
        config.dyr = Some(d.to_path_buf());
        config.dyr_text = None;
    }
    Ok(config)
}

/// Builds the environment, printing once what it did with limits violated at the initial
/// condition.
pub(crate) fn build_env(config: &EnvConfig) -> Result<FidvrEnv, Failure> {
    let env = FidvrEnv::new(config).map_err(|e| Failure::Input(anyhow!(e)))?;
    if let Some(line) = env.info().initial_limit_summary() {
        tracing::warn!("{line}");
    }
    Ok(env)
}

#[derive(Serialize)]
struct Summary<'a> {
    config: &'a EnvConfig,
    policy: &'a str,
    scenario: &'a FaultScenario,
    total_reward: f64,
    control_steps: usize,
    end: Option<EpisodeEnd>,
    failed: bool,
    /// The simulation diverged (`divergence` says where).
    diverged: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    divergence: Option<String>,
    shed_mw: f64,
    final_time_s: f64,
    wall_time_s: f64,
    steps: usize,
    newton_iterations: usize,
    network_solves: usize,
    refactorizations: usize,
    stats: sim_core::dynamics::RunStats,
    /// Lowest observed voltage 5 s after clearing and later (the failure rule's window).
    min_observed_voltage_late_pu: Option<f64>,
    /// The sustained check (every observed voltage at or above the failure level from 5 s
    /// after clearing to the end): only for a run to the end (`--no-fault`).
    failed_sustained: Option<bool>,
    min_voltage_pu: f64,
    min_voltage_bus: u32,
    min_voltage_time_s: f64,
    n_buses: usize,
    n_motors: usize,
    /// Largest change from t = 0 of an observed voltage (pu) and of a machine speed (pu).
    drift: Drift,
    /// What the MPC baseline spent deciding (only with `--policy mpc`).
    mpc: Option<sim_core::env::MpcStats>,
}

/// Largest change from t = 0 of an observed voltage (pu) and of a machine speed (pu).
#[derive(Debug, Default, Clone, Serialize)]
struct Drift {
    max_observed_voltage_change_pu: f64,
    voltage_bus: u32,
    max_speed_change_pu: f64,
    speed_machine: String,
}

/// The scenario of `simulate --policy`: a fault scenario id, or with `--no-fault` an
/// operating point (or a scenario's operating point) without a fault.
fn scenario_for(id: &str, no_fault: bool) -> Result<FaultScenario, Failure> {
    if no_fault {
        let op = FaultScenario::by_id(id).map_or(id.to_string(), |s| s.operating_point);
        return FaultScenario::no_fault(&op).ok_or_else(|| {
            Failure::Input(anyhow!(
                "unknown operating point {id:?}; expected pf1 ... pf4 or a scenario id"
            ))
        });
    }
    if sim_core::scenario::OperatingPoint::by_name(id).is_some() {
        return Err(Failure::Input(anyhow!(
            "{id} is an operating point: give a fault scenario (`fidvr scenarios --set train|test`), or add --no-fault to run it without one"
        )));
    }
    FaultScenario::by_id(id).ok_or_else(|| {
        Failure::Input(anyhow!(
            "unknown scenario {id:?}; `fidvr scenarios --set train|test` lists them"
        ))
    })
}

/// Runs one episode.
pub fn run(args: Args) -> Result<(), Failure> {
    let config = config_for(
        args.env_config.as_deref(),
        args.case.as_deref(),
        args.dyr.as_deref(),
    )?;
    let id = args.scenario.as_deref().ok_or_else(|| {
        anyhow!("--policy needs --scenario <id> (see `fidvr scenarios --set train|test`), or --scenario pf1 ... pf4 with --no-fault")
    })?;
    let scenario = scenario_for(id, args.no_fault)?;
    if args.fault_bus.is_some() {
        return Err(Failure::Input(anyhow!(
            "--scenario {id} sets the fault; do not also give --fault-bus"
        )));
    }
    let ignored = plain_simulation_flags(&args);
    if !ignored.is_empty() {
        return Err(Failure::Input(anyhow!(
            "{} only apply to a plain simulation (--case and --dyr without --policy or --env-config); an environment episode takes its step, length, fault and models from the environment config",
            ignored.join(", ")
        )));
    }
    let policy_name = args.policy.as_deref().unwrap_or("none");
    if !BASELINES.contains(&policy_name) && !Path::new(policy_name).is_file() {
        return Err(Failure::Input(anyhow!(
            "unknown policy {policy_name:?}: not a built-in policy (none, uvls, threshold, mpc) and no such file"
        )));
    }
    let mut env = build_env(&config)?;
    let info = env.info().clone();
    let mut controller = if BASELINES.contains(&policy_name) {
        Controller::baseline(policy_name, &info, &config).map_err(|e| Failure::Input(anyhow!(e)))?
    } else {
        Controller::Policy(load_learned(Path::new(policy_name), &info, &scenario)?)
    };
    check_episode_record_size(&env)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    // An equilibrium check wants the whole run, not the reference's early stop.
    env.set_full_length(args.no_fault);
    let bar = indicatif::ProgressBar::new(info.steps_per_episode as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} control steps, {msg}")
            .map_err(|e| anyhow!(e))?,
    );
    let started = Instant::now();
    let (outcome, record) = record_episode(&mut env, &mut controller, &scenario, |st| {
        bar.inc(1);
        bar.set_message(format!("t = {:.1} s", st.info.time_s));
    })
    .map_err(|e| match e {
        EpisodeError::Env(e) => Failure::Input(anyhow!(e)),
        e => Failure::Computation(anyhow!(e)),
    })?;
    let wall = started.elapsed().as_secs_f64();
    bar.finish_and_clear();
    let sim = env.simulator();
    let net = sim.network();
    let stats = sim.stats();
    let rec = &record.trajectory;
    write_voltages(&args.out.join("voltages.csv"), net, rec)?;
    write_machines(&args.out.join("machines.csv"), sim, rec)?;
    write_actions(&args.out.join("actions.csv"), &info, &record.steps)?;
    write_rewards(&args.out.join("reward.csv"), &record.steps)?;
    let observed: Vec<usize> = info
        .observed_buses
        .iter()
        .filter_map(|b| net.bus_index(*b))
        .collect();
    let t_clear = scenario.fault_start_s + scenario.fault_duration_s;
    plot_voltages(
        &args.out.join("voltages.png"),
        rec.times(),
        rec.voltages(),
        net.n_buses(),
        &observed,
        Some(&Envelope::from_reward(t_clear, &info.reward)),
        &format!(
            "{} under {policy_name} ({} config): observed voltages",
            scenario.id, config.name
        ),
    )
    .context("cannot draw voltages.png")?;
    let (dv, dv_bus) = rec.largest_voltage_change(&observed).unwrap_or_default();
    let (dw, dw_machine) = rec.largest_speed_change().unwrap_or_default();
    let drift = Drift {
        max_observed_voltage_change_pu: dv,
        voltage_bus: net.buses.get(dv_bus).map_or(0, |b| b.number),
        max_speed_change_pu: dw,
        speed_machine: sim
            .machine_names()
            .nth(dw_machine)
            .unwrap_or("")
            .to_string(),
    };
    let lowest = rec.lowest_voltage();
    let (total, shed) = (outcome.reward, outcome.shed_mw);
    let final_time_s = record.steps.last().map_or(0.0, |s| s.end_s);
    let summary = Summary {
        config: &config,
        policy: policy_name,
        scenario: &scenario,
        total_reward: total,
        control_steps: outcome.steps,
        end: outcome.end,
        failed: outcome.failed,
        diverged: outcome.diverged.is_some(),
        divergence: outcome.diverged.clone(),
        shed_mw: shed,
        final_time_s,
        wall_time_s: wall,
        steps: stats.steps,
        newton_iterations: 0,
        network_solves: stats.network_solves,
        refactorizations: stats.factorizations,
        stats,
        min_observed_voltage_late_pu: outcome.min_voltage_sustained_pu,
        failed_sustained: outcome.failed_sustained,
        min_voltage_pu: lowest.pu,
        min_voltage_bus: net.buses.get(lowest.bus_idx).map_or(0, |b| b.number),
        min_voltage_time_s: lowest.time_s,
        n_buses: net.n_buses(),
        n_motors: sim.n_motors(),
        drift: drift.clone(),
        mpc: controller.mpc_stats(),
    };
    let f = std::fs::File::create(args.out.join("summary.json"))
        .context("cannot write summary.json")?;
    serde_json::to_writer_pretty(f, &summary).context("cannot write summary.json")?;
    if args.no_fault {
        let first = &rec.voltages()[..rec.n_buses()];
        println!(
            "no fault: largest change from t = 0 over {final_time_s:.1} s: observed voltage {:.2e} pu (bus {}), machine speed {:.2e} pu ({}); lowest observed voltage {:.4} pu",
            drift.max_observed_voltage_change_pu,
            drift.voltage_bus,
            drift.max_speed_change_pu,
            drift.speed_machine,
            observed
                .iter()
                .map(|&i| f64::from(first[i]))
                .fold(f64::INFINITY, f64::min)
        );
    }
    println!(
        "{} under {policy_name} ({} config): reward {total:.1} over {} control steps, {} at {:.1} s, shed {shed:.1} MW ({:.1} ms wall); outputs in {}",
        scenario.id,
        config.name,
        outcome.steps,
        match outcome.end {
            Some(EpisodeEnd::Failed) => "failed",
            Some(EpisodeEnd::Stopped) => "stopped (below the stop level)",
            Some(EpisodeEnd::Diverged) => "diverged",
            Some(EpisodeEnd::TimeUp) | None => "ran to the end",
        },
        record
            .steps
            .get(outcome.steps.saturating_sub(1))
            .map_or(0.0, |s| s.end_s),
        wall * 1e3,
        args.out.display()
    );
    if let Some(d) = &outcome.diverged {
        return Err(Failure::Computation(anyhow!(
            "the simulation diverged: {d} (outputs up to then are in {})",
            args.out.display()
        )));
    }
    Ok(())
}

fn write_actions(path: &Path, info: &EnvInfo, steps: &[StepRecord]) -> anyhow::Result<()> {
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?,
    );
    write!(f, "time")?;
    for b in &info.action_buses {
        write!(f, ",shed_mw_{b}")?;
    }
    writeln!(f)?;
    for s in steps {
        write!(f, "{:.6}", s.start_s)?;
        for mw in &s.shed_mw {
            write!(f, ",{mw:.6}")?;
        }
        writeln!(f)?;
    }
    f.flush()?;
    Ok(())
}

/// Refuses an episode whose recording (every integration step, `record_episode`) would not
/// fit in memory: the environment config bounds `episode_s` and `steps_per_second` one by one,
/// and 600 s at 100,000 steps per second of the 300-bus case would be 178 GB.
pub(crate) fn check_episode_record_size(env: &FidvrEnv) -> Result<(), Failure> {
    // `check_record_size` counts one sample more than the steps it is given.
    let steps = sim_core::env::episode::record_samples(env) as u64 - 1;
    let sim = env.simulator();
    crate::simulate::check_record_size(
        steps,
        sim.network().n_buses(),
        sim.n_machines(),
        "lower episode_s or steps_per_second in the environment config",
    )
}

fn write_rewards(path: &Path, steps: &[StepRecord]) -> anyhow::Result<()> {
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?,
    );
    writeln!(f, "time,reward,cumulative,unconverged_network_solutions")?;
    let mut c = 0.0;
    for s in steps {
        c += s.reward;
        writeln!(
            f,
            "{:.6},{:.6},{c:.6},{}",
            s.end_s, s.reward, s.unconverged_network_solutions
        )?;
    }
    f.flush()?;
    Ok(())
}

/// Arguments of `fidvr env-info`.
#[derive(Debug, clap::Args)]
pub struct InfoArgs {
    /// The environment config: `rlgc` (default), `paper`, or a TOML file.
    #[arg(long, value_name = "NAME|FILE")]
    env_config: Option<String>,
    /// A PSS/E RAW file as the base operating point instead of the config's case.
    #[arg(long, value_name = "RAW")]
    case: Option<std::path::PathBuf>,
    /// A DYR file with the composite loads instead of the config's.
    #[arg(long, value_name = "DYR")]
    dyr: Option<std::path::PathBuf>,
    /// Instead, measure each operating point's loadability with the composite loads
    /// expanded: the largest uniform factor on load and non-swing generation with a power-flow
    /// solution, with and without reactive limits.
    #[arg(long)]
    loadability: bool,
    /// Print everything as JSON.
    #[arg(long)]
    json: bool,
}

/// Runs `fidvr env-info`.
pub fn info(args: InfoArgs) -> Result<(), Failure> {
    let config = config_for(
        args.env_config.as_deref(),
        args.case.as_deref(),
        args.dyr.as_deref(),
    )?;
    if args.loadability {
        let table = sim_core::env::operating_point_loadability(&config)
            .map_err(|e| Failure::Input(anyhow!(e)))?;
        if args.json {
            println!(
                "{}",
                serde_json::to_string_pretty(&table).map_err(anyhow::Error::from)?
            );
        } else {
            println!(
                "largest uniform factor on load and non-swing generation with a power-flow solution (composite loads expanded; the first factor without one in brackets)"
            );
            println!(
                "{:<16} {:>26} {:>26}",
                "operating point", "with Q limits", "without Q limits"
            );
            for l in &table {
                let cell = |x: &sim_core::loadability::Loadability| {
                    format!(
                        "{:.3} ({:.3}) {:+.1} %",
                        x.max_factor,
                        x.first_failure,
                        100.0 * x.margin()
                    )
                };
                println!(
                    "{:<16} {:>26} {:>26}",
                    l.operating_point,
                    cell(&l.with_q_limits),
                    cell(&l.without_q_limits)
                );
            }
        }
        return Ok(());
    }
    let env = build_env(&config)?;
    let info = env.info();
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(info).map_err(anyhow::Error::from)?
        );
        return Ok(());
    }
    println!("config {}", info.config);
    println!(
        "observation {}: {} bus voltages (buses {} ... {}), then {} remaining load fractions",
        info.observation_size,
        info.observed_buses.len(),
        info.observed_buses.first().copied().unwrap_or(0),
        info.observed_buses.last().copied().unwrap_or(0),
        info.action_size
    );
    println!(
        "action {}: one per load bus in [-1, 1]; -1 sheds {} % of the initial load per step",
        info.action_size,
        info.max_shed_fraction * 100.0
    );
    println!("action buses: {:?}", info.action_buses);
    println!(
        "control step {} s, {} steps per episode",
        info.control_step_s, info.steps_per_episode
    );
    let r = &info.reward;
    println!(
        "reward: {} x voltage deficit - {} x shed (system pu) - {} x invalid; pre-fault shedding -{}; failure {} (below {} pu {} s after clearing); stop below {} pu {} s after clearing",
        r.voltage_weight,
        r.shed_weight,
        r.invalid_action_penalty,
        r.pre_fault_penalty,
        r.failure_reward,
        r.failure_level_pu,
        r.failure_delay_s,
        r.stop_level_pu,
        r.stop_delay_s
    );
    println!("{} composite loads", info.composite_loads.len());
    Ok(())
}

/// The plain-simulation flags given with other values than their defaults (an environment
/// episode would ignore them).
fn plain_simulation_flags(args: &Args) -> Vec<&'static str> {
    let defaults = [
        ("--dt", args.dt != 1.0 / 240.0),
        ("--t-end", args.t_end != 10.0),
        ("--fault-start", args.fault_start != 1.0),
        ("--fault-duration", args.fault_duration != 0.1),
        ("--fault-r", args.fault_r != 0.0),
        ("--fault-x", args.fault_x != 1e-6),
        (
            "--genrou-form",
            args.genrou_form != sim_core::models::genrou::GenrouForm::PSSE,
        ),
        ("--motors", args.motors),
        ("--no-q-limits", args.no_q_limits),
        ("--relax-limits", args.relax_limits),
        ("--skip-unknown-models", args.skip_unknown_models),
        ("--allow-off-equilibrium", args.allow_off_equilibrium),
    ];
    defaults
        .into_iter()
        .filter(|(_, given)| *given)
        .map(|(flag, _)| flag)
        .collect()
}
