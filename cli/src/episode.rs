//! `fidvr simulate --policy ...`: one FIDVR episode (composite loads, load shedding, reward)
//! under a baseline policy, with the dynamics outputs plus actions and rewards; and
//! `fidvr env-info`.

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use anyhow::{anyhow, Context};
use serde::Serialize;
use sim_core::env::policy::DEFAULT_UVLS_STAGES;
use sim_core::env::{
    EnvConfig, EnvInfo, Environment, EpisodeEnd, FidvrEnv, NoControl, Policy, Threshold, Uvls,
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

/// A trained policy (`policy.json` of `fidvr train`) behind the baseline interface: it counts
/// control steps to know the time after clearing for its mask, and uses the scenario's
/// training latent (or the mean training latent on an unseen scenario; `fidvr evaluate`
/// searches one instead).
struct Learned {
    tp: es_core::train::TrainedPolicy,
    policy: es_core::LstmPolicy,
    state: es_core::PolicyState,
    latent: Vec<f64>,
    index: Vec<usize>,
    normalized: Vec<f64>,
    criteria: Vec<f64>,
    voltages: Vec<f64>,
    steps: usize,
    control_step_s: f64,
    t_clear: f64,
}

impl Policy for Learned {
    fn reset(&mut self, _scenario: &FaultScenario) {
        self.state.reset();
        self.steps = 0;
    }

    fn act(&mut self, obs: &[f64], action: &mut [f64]) {
        self.tp.normalizer.apply(obs, &mut self.normalized);
        self.policy.step(
            &self.tp.params,
            &self.normalized,
            &self.latent,
            &mut self.state,
            action,
            &mut self.criteria,
        );
        for (v, &i) in self.voltages.iter_mut().zip(&self.index) {
            *v = obs[i];
        }
        let dt = self.steps as f64 * self.control_step_s - self.t_clear;
        es_core::mask::apply(self.tp.mask, &self.criteria, &self.voltages, dt, action);
        self.steps += 1;
    }
}

/// Reads a trained policy and checks that it fits the environment.
pub(crate) fn read_trained_policy(
    path: &Path,
    info: &EnvInfo,
) -> Result<es_core::train::TrainedPolicy, Failure> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| anyhow!("cannot read {}: {e}", path.display()))?;
    let tp: es_core::train::TrainedPolicy = serde_json::from_str(&text)
        .map_err(|e| anyhow!("{} is not a trained policy: {e}", path.display()))?;
    tp.check()
        .map_err(|e| anyhow!("{} is not a usable trained policy: {e}", path.display()))?;
    if tp.shape.observation != info.observation_size || tp.shape.actions != info.action_size {
        return Err(Failure::Input(anyhow!(
            "{} was trained for {} observations and {} actions; this environment has {} and {}",
            path.display(),
            tp.shape.observation,
            tp.shape.actions,
            info.observation_size,
            info.action_size
        )));
    }
    Ok(tp)
}

/// Loads a trained policy for `scenario`.
pub(crate) fn load_learned(
    path: &Path,
    info: &EnvInfo,
    scenario: &FaultScenario,
) -> Result<Box<dyn Policy>, Failure> {
    let tp = read_trained_policy(path, info)?;
    let index = info.action_voltage_index().map_err(|e| anyhow!(e))?;
    let latent = tp
        .latents
        .latents
        .get(&scenario.id)
        .cloned()
        .unwrap_or_else(|| tp.latents.mean());
    let policy = es_core::LstmPolicy::new(tp.shape);
    Ok(Box::new(Learned {
        state: es_core::PolicyState::new(&tp.shape),
        normalized: vec![0.0; tp.shape.observation],
        criteria: vec![0.0; tp.shape.criteria],
        voltages: vec![0.0; tp.shape.actions],
        policy,
        latent,
        index,
        steps: 0,
        control_step_s: info.control_step_s,
        t_clear: scenario.fault_start_s + scenario.fault_duration_s,
        tp,
    }))
}

/// The built-in policies.
pub(crate) const BASELINES: [&str; 4] = ["none", "uvls", "threshold", "mpc"];

/// A controller of an episode: a policy that sees the observation, or the MPC baseline,
/// which needs the environment itself (its model).
pub(crate) enum Controller {
    Policy(Box<dyn Policy>),
    Mpc(Box<sim_core::env::Mpc>),
}

impl Controller {
    /// A built-in controller by name.
    pub(crate) fn builtin(
        name: &str,
        info: &EnvInfo,
        config: &EnvConfig,
    ) -> Result<Controller, Failure> {
        if name == "mpc" {
            return sim_core::env::Mpc::new(info, config)
                .map(|m| Controller::Mpc(Box::new(m)))
                .map_err(|e| Failure::Input(anyhow!(e)));
        }
        make_policy(name, info, config).map(Controller::Policy)
    }

    pub(crate) fn reset(&mut self, scenario: &FaultScenario) {
        match self {
            Controller::Policy(p) => p.reset(scenario),
            Controller::Mpc(m) => m.reset(scenario),
        }
    }

    /// The action for the running episode's present state.
    pub(crate) fn act(
        &mut self,
        env: &mut FidvrEnv,
        obs: &[f64],
        action: &mut [f64],
    ) -> Result<(), Failure> {
        match self {
            Controller::Policy(p) => {
                p.act(obs, action);
                Ok(())
            }
            Controller::Mpc(m) => m
                .act(env, action)
                .map_err(|e| Failure::Computation(anyhow!("MPC: {e}"))),
        }
    }

    /// What the MPC spent (None for a policy).
    pub(crate) fn mpc_stats(&self) -> Option<sim_core::env::MpcStats> {
        match self {
            Controller::Mpc(m) => Some(m.stats()),
            Controller::Policy(_) => None,
        }
    }
}

pub(crate) fn make_policy(
    name: &str,
    info: &EnvInfo,
    config: &EnvConfig,
) -> Result<Box<dyn Policy>, Failure> {
    match name {
        "none" => Ok(Box::new(NoControl)),
        "uvls" => Ok(Box::new(
            Uvls::new(info, &DEFAULT_UVLS_STAGES).map_err(|e| Failure::Input(anyhow!(e)))?,
        )),
        "threshold" => Ok(Box::new(
            Threshold::new(info, config.threshold).map_err(|e| Failure::Input(anyhow!(e)))?,
        )),
        _ => Err(Failure::Input(anyhow!(
            "unknown policy {name:?}; expected none, uvls, threshold, mpc or a policy.json of `fidvr train`"
        ))),
    }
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
    if let Some(c) = case {
        config.raw = Some(c.to_path_buf());
    }
    if let Some(d) = dyr {
        config.dyr = Some(d.to_path_buf());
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

#[derive(Debug, Default, Clone, Serialize)]
struct Drift {
    max_observed_voltage_change_pu: f64,
    voltage_bus: u32,
    max_speed_change_pu: f64,
    speed_machine: String,
}

impl Drift {
    fn observe(
        &mut self,
        s: &sim_core::dynamics::Simulator,
        observed: &[usize],
        v_start: &[f64],
        w_start: &[f64],
    ) {
        let v = s.voltages();
        for (&i, &v0) in observed.iter().zip(v_start) {
            let d = (v[i].norm() - v0).abs();
            if d > self.max_observed_voltage_change_pu {
                self.max_observed_voltage_change_pu = d;
                self.voltage_bus = s.network().buses[i].number;
            }
        }
        for (k, &w0) in w_start.iter().enumerate() {
            let d = (s.machine_speed_angle(k).0 - w0).abs();
            if d > self.max_speed_change_pu {
                self.max_speed_change_pu = d;
                self.speed_machine = s.machine_names().nth(k).unwrap_or("").to_string();
            }
        }
    }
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
    let policy_name = args.policy.as_deref().unwrap_or("none");
    if !BASELINES.contains(&policy_name) && !Path::new(policy_name).is_file() {
        return Err(Failure::Input(anyhow!(
            "unknown policy {policy_name:?}: not a built-in policy (none, uvls, threshold, mpc) and no such file"
        )));
    }
    let mut env = build_env(&config)?;
    let info = env.info().clone();
    let mut policy = if BASELINES.contains(&policy_name) {
        Controller::builtin(policy_name, &info, &config)?
    } else {
        Controller::Policy(load_learned(Path::new(policy_name), &info, &scenario)?)
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;

    let started = Instant::now();
    let mut obs = env
        .reset(&scenario)
        .map_err(|e| Failure::Input(anyhow!(e)))?;
    policy.reset(&scenario);
    if args.no_fault {
        // An equilibrium check wants the whole run, not the reference's early stop.
        env.set_full_length(true);
    }
    let net = env.simulator().network().clone();
    let n = net.n_buses();
    let n_m = env.simulator().n_machines();
    let mut times = vec![env.simulator().time()];
    let mut vm: Vec<f32> = env
        .simulator()
        .voltages()
        .iter()
        .map(|v| v.norm() as f32)
        .collect();
    let mut machines = Vec::new();
    let record_machines = |s: &sim_core::dynamics::Simulator, out: &mut Vec<f64>| {
        for k in 0..s.n_machines() {
            let (w, d) = s.machine_speed_angle(k);
            out.push(w);
            out.push(d.to_degrees());
        }
    };
    record_machines(env.simulator(), &mut machines);
    let mut min_v = (f64::INFINITY, 0usize, 0.0);
    // Drift from t = 0: largest change of an observed voltage and of a machine speed.
    let observed_index: Vec<usize> = info
        .observed_buses
        .iter()
        .filter_map(|b| net.bus_index(*b))
        .collect();
    let v_start: Vec<f64> = observed_index
        .iter()
        .map(|&i| env.simulator().voltages()[i].norm())
        .collect();
    let w_start: Vec<f64> = (0..n_m)
        .map(|k| env.simulator().machine_speed_angle(k).0)
        .collect();
    let mut drift = Drift::default();
    let mut actions_rows: Vec<(f64, Vec<f64>)> = Vec::new();
    let mut reward_rows: Vec<(f64, f64)> = Vec::new();
    let mut action = vec![1.0; info.action_size];
    let bar = indicatif::ProgressBar::new(info.steps_per_episode as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} control steps, {msg}")
            .map_err(|e| anyhow!(e))?,
    );
    let t_clear = scenario.fault_start_s + scenario.fault_duration_s;
    let mut judge = sim_core::env::EpisodeJudge::new(&info, &scenario);
    let last = loop {
        let t0 = env.simulator().time();
        policy.act(&mut env, &obs, &mut action)?;
        let st = env.step_observed(&action, |s| {
            let t = s.time();
            times.push(t);
            for (i, v) in s.voltages().iter().enumerate() {
                let m = v.norm();
                vm.push(m as f32);
                if m < min_v.0 && s.network().is_energized(i) {
                    min_v = (m, i, t);
                }
            }
            record_machines(s, &mut machines);
            drift.observe(s, &observed_index, &v_start, &w_start);
        });
        judge.push(&st);
        actions_rows.push((t0, st.info.shed_mw.clone()));
        reward_rows.push((st.info.time_s, st.reward));
        bar.inc(1);
        bar.set_message(format!("t = {:.1} s", st.info.time_s));
        obs = st.obs.clone();
        if st.done {
            break st;
        }
    };
    let wall = started.elapsed().as_secs_f64();
    bar.finish_and_clear();
    let sim = env.simulator();
    let stats = sim.stats();
    write_voltages(&args.out.join("voltages.csv"), &net, &times, &vm)?;
    write_machines(&args.out.join("machines.csv"), sim, &times, &machines)?;
    write_actions(&args.out.join("actions.csv"), &info, &actions_rows)?;
    write_rewards(&args.out.join("reward.csv"), &reward_rows)?;
    let observed: Vec<usize> = info
        .observed_buses
        .iter()
        .filter_map(|b| net.bus_index(*b))
        .collect();
    plot_voltages(
        &args.out.join("voltages.png"),
        &times,
        &vm,
        n,
        &observed,
        Some(&Envelope::from_reward(t_clear, &info.reward)),
        &format!(
            "{} under {policy_name} ({} config): observed voltages",
            scenario.id, config.name
        ),
    )
    .context("cannot draw voltages.png")?;
    let outcome = judge.finish();
    let (total, shed) = (outcome.reward, outcome.shed_mw);
    let summary = Summary {
        config: &config,
        policy: policy_name,
        scenario: &scenario,
        total_reward: total,
        control_steps: outcome.steps,
        end: outcome.end,
        failed: outcome.failed,
        diverged: last.info.diverged.is_some(),
        divergence: last.info.diverged.clone(),
        shed_mw: shed,
        final_time_s: last.info.time_s,
        wall_time_s: wall,
        steps: stats.steps,
        newton_iterations: 0,
        network_solves: stats.network_solves,
        refactorizations: stats.factorizations,
        stats,
        min_observed_voltage_late_pu: outcome.min_voltage_sustained_pu,
        failed_sustained: outcome.failed_sustained,
        min_voltage_pu: min_v.0,
        min_voltage_bus: net.buses.get(min_v.1).map_or(0, |b| b.number),
        min_voltage_time_s: min_v.2,
        n_buses: n,
        n_motors: sim.n_motors(),
        drift: drift.clone(),
        mpc: policy.mpc_stats(),
    };
    let f = std::fs::File::create(args.out.join("summary.json"))
        .context("cannot write summary.json")?;
    serde_json::to_writer_pretty(f, &summary).context("cannot write summary.json")?;
    if args.no_fault {
        println!(
            "no fault: largest change from t = 0 over {:.1} s: observed voltage {:.2e} pu (bus {}), machine speed {:.2e} pu ({}); lowest observed voltage {:.4} pu",
            last.info.time_s,
            drift.max_observed_voltage_change_pu,
            drift.voltage_bus,
            drift.max_speed_change_pu,
            drift.speed_machine,
            v_start.iter().copied().fold(f64::INFINITY, f64::min)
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
        reward_rows
            .get(outcome.steps.saturating_sub(1))
            .map_or(0.0, |r| r.0),
        wall * 1e3,
        args.out.display()
    );
    if let Some(d) = &last.info.diverged {
        return Err(Failure::Computation(anyhow!(
            "the simulation diverged: {d} (outputs up to then are in {})",
            args.out.display()
        )));
    }
    Ok(())
}

fn write_actions(path: &Path, info: &EnvInfo, rows: &[(f64, Vec<f64>)]) -> anyhow::Result<()> {
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?,
    );
    write!(f, "time")?;
    for b in &info.action_buses {
        write!(f, ",shed_mw_{b}")?;
    }
    writeln!(f)?;
    for (t, shed) in rows {
        write!(f, "{t:.6}")?;
        for s in shed {
            write!(f, ",{s:.6}")?;
        }
        writeln!(f)?;
    }
    f.flush()?;
    Ok(())
}

fn write_rewards(path: &Path, rows: &[(f64, f64)]) -> anyhow::Result<()> {
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?,
    );
    writeln!(f, "time,reward,cumulative")?;
    let mut c = 0.0;
    for (t, r) in rows {
        c += r;
        writeln!(f, "{t:.6},{r:.6},{c:.6}")?;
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
    /// Also measure each operating point's loadability with the composite loads expanded:
    /// the largest uniform factor on load and non-swing generation with a power-flow solution.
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
