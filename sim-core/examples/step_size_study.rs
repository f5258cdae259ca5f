//! The integration step-size study (issue 19, item 3): how far the trajectories move when the
//! fixed step grows from the reference's 1/240 s to 1/120 s and 1/60 s, whether the pass/fail
//! outcome of any scenario changes, and what the larger step saves.
//!
//! 1. The plain 300-bus case (`IEEE300_dyn_v2.dyr`, constant-impedance loads) with the bus-3
//!    fault, compared with ANDES as `sim-core/tests/dynamics_reference.rs` compares it (ANDES's
//!    GENROU forms; the ten voltages, five speeds and five relative rotor angles of the CSV
//!    after 1.15 s), and with our own run at 1/960 s (every bus and machine, every sample).
//! 2. The FIDVR environment in full-length mode (10 s): every training and test scenario under
//!    `none`, `uvls` and `threshold` at 240, 120, 60 and 960 steps per second. The observed
//!    voltages of every control step are compared with the 960 and 240 runs, and the outcomes
//!    are judged as `fidvr evaluate` judges them. Every 7th scenario is rerun under `none` at
//!    1920 steps per second, to see how converged the 960 run is.
//! 3. The wall time of every episode, single thread. The four step sizes of a scenario and
//!    policy run back to back, so the load of a shared machine falls on all of them alike.
//!
//! `cargo run --release -p sim-core --example step_size_study -- --out results/step-size`
//! (options: `--env-config rlgc|paper|FILE`, `--andes DIR`, `--scenarios N` for a quick run on
//! N scenarios spread over both sets).

use std::collections::HashMap;
use std::error::Error;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use sim_core::case::dyr::{read_dyr_file, DyrOptions};
use sim_core::case::raw::read_raw_file;
use sim_core::dynamics::{DynamicOptions, Event, Simulator};
use sim_core::env::policy::DEFAULT_UVLS_STAGES;
use sim_core::env::{
    EnvConfig, EnvInfo, Environment, EpisodeJudge, EpisodeOutcome, FidvrEnv, NoControl, Policy,
    Threshold, Uvls,
};
use sim_core::models::genrou::GenrouForm;
use sim_core::network::{Network, NetworkOptions};
use sim_core::powerflow::{PowerFlow, PowerFlowOptions};
use sim_core::scenario::{FaultScenario, ScenarioSet};

type Result<T> = std::result::Result<T, Box<dyn Error>>;

/// Steps per second studied; the reference's first, the near-converged run last.
const STEPS_PER_SECOND: [u32; 4] = [240, 120, 60, 960];
/// The reference's step (the environment's default): what outcomes are compared with.
const REFERENCE: u32 = 240;
/// Our own scheme near convergence (4 times finer; its grid holds every other grid).
const FINEST: u32 = 960;
/// How converged the finest run is: a step half as long again, on every `TRUTH_CHECK_EVERY`-th
/// scenario under `none` (no controller, so every difference is the simulation's own).
const TRUTH_CHECK: u32 = 1920;
const TRUTH_CHECK_EVERY: usize = 7;
/// The acceptance level for the trajectory error, pu RMS.
const RMS_LIMIT_PU: f64 = 0.002;

const POLICIES: [&str; 3] = ["none", "uvls", "threshold"];

/// The buses and units of the ANDES CSV (its README section 5).
const ANDES_BUSES: [u32; 10] = [1, 3, 5, 10, 23, 38, 61, 108, 320, 9021];
const ANDES_UNITS: [u32; 5] = [10047, 10045, 10051, 10010, 10005];
const SWING_UNIT: u32 = 10055;
/// As the test: compare after clearing, leaving out ANDES's micro-steps around the events.
const ANDES_FROM_S: f64 = 1.15;

const USAGE: &str = "usage: step_size_study [--out DIR] [--env-config rlgc|paper|FILE] \
                     [--andes DIR] [--scenarios N]";

struct Args {
    out: PathBuf,
    env_config: String,
    andes: PathBuf,
    /// Run only this many scenarios (spread over both sets): a quick check of the program.
    limit: Option<usize>,
}

fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn parse_args() -> Result<Args> {
    let mut args = Args {
        out: PathBuf::from("results/step-size"),
        env_config: "rlgc".into(),
        andes: repo_root().join("data/reference/andes300"),
        limit: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        let mut value = || {
            it.next()
                .ok_or_else(|| format!("{a} needs a value\n{USAGE}"))
        };
        match a.as_str() {
            "--out" => args.out = value()?.into(),
            "--env-config" => args.env_config = value()?,
            "--andes" => args.andes = value()?.into(),
            "--scenarios" => {
                let n: usize = value()?.parse().map_err(|e| format!("--scenarios: {e}"))?;
                if n == 0 {
                    return Err("--scenarios must be at least 1".into());
                }
                args.limit = Some(n);
            }
            "-h" | "--help" => {
                println!("{USAGE}");
                std::process::exit(0);
            }
            other => return Err(format!("unknown argument {other:?}\n{USAGE}").into()),
        }
    }
    Ok(args)
}

fn main() -> Result<()> {
    let args = parse_args()?;
    let started = Instant::now();
    std::fs::create_dir_all(&args.out)?;
    let andes = andes_study(&args.andes)?;
    write_andes_csv(&args.out.join("andes.csv"), &andes)?;
    let config = load_config(&args.env_config)?;
    let study = fidvr_study(&config, args.limit)?;
    write_episode_csv(&args.out.join("episodes.csv"), &study)?;
    let summary = summarize(&study);
    write_summary_csv(&args.out.join("summary.csv"), &summary)?;
    let truth = truth_check(&config, args.limit)?;
    write_truth_csv(&args.out.join("truth_check.csv"), &truth)?;
    let total_s = started.elapsed().as_secs_f64();
    let readme = report(&config, &andes, &study, &summary, &truth, total_s);
    std::fs::write(args.out.join("README.md"), &readme)?;
    println!("{readme}");
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Part 1: the plain 300-bus case against ANDES and against our own finest step.

/// A plain 300-bus run, sample after sample (t = 0 and the end of every step).
struct PlainRun {
    t: Vec<f64>,
    /// |V| of every bus, `n_bus` per sample.
    v: Vec<f64>,
    /// Rotor angle of every machine relative to the swing unit, deg, `n_machines` per sample.
    ang: Vec<f64>,
    /// Speed of every machine, pu, `n_machines` per sample.
    w: Vec<f64>,
    n_bus: usize,
    n_machines: usize,
    /// Median wall time of three unrecorded 10 s runs, s.
    wall_s: f64,
}

struct AndesRow {
    steps_per_second: u32,
    /// Against ANDES after 1.15 s: the CSV's ten buses, five speeds, five relative angles.
    vs_andes: Gap,
    w_max_vs_andes: f64,
    ang_max_vs_andes_deg: f64,
    /// Against our 1/960 s run at every sample both have: every bus and machine.
    vs_finest: Gap,
    w_max_vs_finest: f64,
    ang_max_vs_finest_deg: f64,
    wall_s: f64,
    n_bus: usize,
}

/// Squared-error sum, count and largest absolute difference of two sampled signals.
#[derive(Debug, Clone, Copy, Default)]
struct Gap {
    se: f64,
    n: usize,
    max: f64,
}

impl Gap {
    fn add(&mut self, d: f64) {
        self.se += d * d;
        self.n += 1;
        self.max = self.max.max(d.abs());
    }

    fn merge(&mut self, o: &Gap) {
        self.se += o.se;
        self.n += o.n;
        self.max = self.max.max(o.max);
    }

    fn rms(&self) -> f64 {
        if self.n == 0 {
            f64::NAN
        } else {
            (self.se / self.n as f64).sqrt()
        }
    }
}

/// Columns of a CSV with a header (non-numeric cells are left out).
fn read_columns(path: &Path) -> Result<HashMap<String, Vec<f64>>> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .ok_or_else(|| format!("{} is empty", path.display()))?
        .split(',')
        .map(str::trim)
        .collect();
    let mut cols: HashMap<String, Vec<f64>> = HashMap::new();
    for line in lines.filter(|l| !l.trim().is_empty()) {
        for (name, cell) in header.iter().zip(line.split(',')) {
            if let Ok(x) = cell.trim().parse::<f64>() {
                cols.entry((*name).to_string()).or_default().push(x);
            }
        }
    }
    Ok(cols)
}

/// Linear interpolation of `y(t)` at `at` (exact at the samples, held beyond the ends).
fn interp(t: &[f64], y: &[f64], at: f64) -> f64 {
    let k = t.partition_point(|&x| x < at - 1e-12);
    if k == 0 {
        return y[0];
    }
    if k >= t.len() {
        return y[t.len() - 1];
    }
    if (t[k] - at).abs() < 1e-12 {
        return y[k];
    }
    let w = (at - t[k - 1]) / (t[k] - t[k - 1]);
    y[k - 1] * (1.0 - w) + y[k] * w
}

fn andes_study(dir: &Path) -> Result<Vec<AndesRow>> {
    let reference = read_columns(&dir.join("fault_bus3.csv"))?;
    let column = |name: &str| -> Result<&Vec<f64>> {
        reference
            .get(name)
            .ok_or_else(|| format!("fault_bus3.csv has no column {name}").into())
    };
    let t_ref = column("t")?;
    let root = repo_root().join("data");
    let case = read_raw_file(&root.join("ieee300/IEEE300Bus_modified_noHVDC_v2.raw"))?;
    let net = Network::from_case(&case, &NetworkOptions::default())?;
    // As the reference: generator reactive limits enforced (its README section 2).
    let pf = PowerFlow::new(
        &net,
        PowerFlowOptions {
            enforce_q_limits: true,
            ..Default::default()
        },
    )?
    .solve();
    if !pf.converged {
        return Err("the 300-bus power flow did not converge".into());
    }
    let dyr = read_dyr_file(
        &root.join("ieee300/IEEE300_dyn_v2.dyr"),
        DyrOptions::default(),
    )?;
    let bus_index = |b: u32| net.bus_index(b).ok_or(format!("no bus {b} in the case"));
    let buses: Vec<usize> = ANDES_BUSES
        .iter()
        .map(|&b| bus_index(b))
        .collect::<std::result::Result<_, _>>()?;
    let mut runs = Vec::new();
    for sps in STEPS_PER_SECOND {
        // ANDES's GENROU forms, so that what is left against ANDES is the integration (the
        // PSS/E forms differ from ANDES by up to 2.1 deg through the torque conversion alone).
        let options = DynamicOptions {
            dt: 1.0 / f64::from(sps),
            genrou_form: GenrouForm::ANDES,
            ..Default::default()
        };
        let mut sim = Simulator::new(&net, &pf, &dyr, options)?;
        let machine = |u: u32| {
            sim.machine_index(u, "1")
                .ok_or(format!("no machine {u} '1' in the case"))
        };
        let units: Vec<usize> = ANDES_UNITS
            .iter()
            .map(|&u| machine(u))
            .collect::<std::result::Result<_, _>>()?;
        let swing = machine(SWING_UNIT)?;
        let mut times = Vec::new();
        for _ in 0..3 {
            sim.reset()?;
            sim.schedule(&Event::fault(3, 1.0, 0.1, 0.0, 1e-4))?;
            let t0 = Instant::now();
            sim.run(10.0, |_| {})?;
            times.push(t0.elapsed().as_secs_f64());
        }
        sim.reset()?;
        sim.schedule(&Event::fault(3, 1.0, 0.1, 0.0, 1e-4))?;
        let n_machines = sim.n_machines();
        let mut run = PlainRun {
            t: Vec::new(),
            v: Vec::new(),
            ang: Vec::new(),
            w: Vec::new(),
            n_bus: net.buses.len(),
            n_machines,
            wall_s: median(&mut times),
        };
        sim.run(10.0, |s| {
            run.t.push(s.time());
            run.v.extend(s.voltages().iter().map(|v| v.norm()));
            let d0 = s.machine_speed_angle(swing).1;
            for k in 0..n_machines {
                let (w, d) = s.machine_speed_angle(k);
                run.w.push(w);
                run.ang.push((d - d0).to_degrees());
            }
        })?;
        runs.push((sps, run, units));
    }
    let (_, finest, _) = runs
        .iter()
        .find(|(sps, _, _)| *sps == FINEST)
        .expect("the finest step is studied");
    let finest_sample = grid_index(&finest.t);
    let mut rows = Vec::new();
    for (sps, run, units) in &runs {
        let mut row = AndesRow {
            steps_per_second: *sps,
            vs_andes: Gap::default(),
            w_max_vs_andes: 0.0,
            ang_max_vs_andes_deg: 0.0,
            vs_finest: Gap::default(),
            w_max_vs_finest: 0.0,
            ang_max_vs_finest_deg: 0.0,
            wall_s: run.wall_s,
            n_bus: run.n_bus,
        };
        for (k, &t) in run.t.iter().enumerate() {
            let v = &run.v[k * run.n_bus..(k + 1) * run.n_bus];
            let ang = &run.ang[k * run.n_machines..(k + 1) * run.n_machines];
            let w = &run.w[k * run.n_machines..(k + 1) * run.n_machines];
            if t > ANDES_FROM_S {
                for (b, &i) in ANDES_BUSES.iter().zip(&buses) {
                    row.vs_andes
                        .add(v[i] - interp(t_ref, column(&format!("v_{b}"))?, t));
                }
                for (u, &m) in ANDES_UNITS.iter().zip(units) {
                    let dw = w[m] - interp(t_ref, column(&format!("w_{u}"))?, t);
                    let da = ang[m] - interp(t_ref, column(&format!("ang_{u}_rel10055_deg"))?, t);
                    row.w_max_vs_andes = row.w_max_vs_andes.max(dw.abs());
                    row.ang_max_vs_andes_deg = row.ang_max_vs_andes_deg.max(da.abs());
                }
            }
            // Every sample on the finest grid (all of them here: the fault times are grid
            // points of every step studied).
            if let Some(&j) = grid_key(t).and_then(|g| finest_sample.get(&g)) {
                let vf = &finest.v[j * finest.n_bus..(j + 1) * finest.n_bus];
                let af = &finest.ang[j * finest.n_machines..(j + 1) * finest.n_machines];
                let wf = &finest.w[j * finest.n_machines..(j + 1) * finest.n_machines];
                for (a, b) in v.iter().zip(vf) {
                    row.vs_finest.add(a - b);
                }
                for m in 0..run.n_machines {
                    row.ang_max_vs_finest_deg =
                        row.ang_max_vs_finest_deg.max((ang[m] - af[m]).abs());
                    row.w_max_vs_finest = row.w_max_vs_finest.max((w[m] - wf[m]).abs());
                }
            }
        }
        rows.push(row);
    }
    Ok(rows)
}

/// A sample time as a point of the finest grid, if it is one.
fn grid_key(t: f64) -> Option<i64> {
    let x = t * f64::from(FINEST);
    let k = x.round();
    ((x - k).abs() < 1e-6).then_some(k as i64)
}

/// Sample index by finest-grid point.
fn grid_index(t: &[f64]) -> HashMap<i64, usize> {
    t.iter()
        .enumerate()
        .filter_map(|(k, &t)| grid_key(t).map(|g| (g, k)))
        .collect()
}

fn median(x: &mut [f64]) -> f64 {
    if x.is_empty() {
        return f64::NAN;
    }
    x.sort_by(f64::total_cmp);
    let n = x.len();
    if n % 2 == 1 {
        x[n / 2]
    } else {
        0.5 * (x[n / 2 - 1] + x[n / 2])
    }
}

// ---------------------------------------------------------------------------------------------
// Part 2: FIDVR episodes.

fn load_config(name: &str) -> Result<EnvConfig> {
    if sim_core::env::config::BUILTIN_CONFIGS.contains(&name) {
        return Ok(EnvConfig::builtin(name)?);
    }
    let text =
        std::fs::read_to_string(name).map_err(|e| format!("cannot read config {name}: {e}"))?;
    Ok(EnvConfig::from_toml(&text, name)?)
}

/// An environment at one step size with its three baseline policies.
struct StudyEnv {
    env: FidvrEnv,
    info: EnvInfo,
    policies: Vec<Box<dyn Policy>>,
}

impl StudyEnv {
    fn new(config: &EnvConfig, steps_per_second: u32) -> Result<StudyEnv> {
        let mut config = config.clone();
        config.steps_per_second = steps_per_second;
        // Rejects a step that does not divide the control step.
        config.validate()?;
        let mut env = FidvrEnv::new(&config)?;
        // As `fidvr evaluate`: every episode runs 10 s; the reference episode is its prefix.
        env.set_full_length(true);
        let info = env.info().clone();
        // The same policies as `fidvr evaluate --policy none|uvls|threshold`.
        let policies: Vec<Box<dyn Policy>> = vec![
            Box::new(NoControl),
            Box::new(Uvls::new(&info, &DEFAULT_UVLS_STAGES)?),
            Box::new(Threshold::new(&info, config.threshold)?),
        ];
        Ok(StudyEnv {
            env,
            info,
            policies,
        })
    }

    /// One full-length episode: its outcome, the observed voltages of every control step,
    /// its wall time.
    fn episode(&mut self, policy: usize, scenario: &FaultScenario) -> Result<Episode> {
        let n_v = self.info.observed_buses.len();
        let policy = &mut self.policies[policy];
        let t0 = Instant::now();
        let mut obs = self.env.reset(scenario)?;
        policy.reset(scenario);
        let mut judge = EpisodeJudge::new(&self.info, scenario);
        let mut action = vec![1.0; self.info.action_size];
        let mut volts = Vec::with_capacity(self.info.steps_per_episode * n_v);
        loop {
            policy.act(&obs, &mut action);
            let st = self.env.step(&action);
            judge.push(&st);
            volts.extend_from_slice(&st.obs[..n_v]);
            if st.done {
                break;
            }
            obs = st.obs;
        }
        let wall_s = t0.elapsed().as_secs_f64();
        Ok(Episode {
            outcome: judge.finish(),
            volts,
            wall_s,
            unconverged: self.env.simulator().stats().unconverged_network_solutions,
        })
    }
}

struct Episode {
    outcome: EpisodeOutcome,
    /// Observed voltages, control step after control step.
    volts: Vec<f64>,
    wall_s: f64,
    unconverged: usize,
}

/// Parts of an episode, by the end time of a control step: up to 1 s after clearing (the
/// fault, the motors stalling or not), from then to the failure delay, and the sustained
/// check's window (from the failure delay after clearing to the end), which decides outcomes.
const WINDOWS: [&str; 3] = ["to Tc+1 s", "Tc+1 s to Tc+5 s", "from Tc+5 s"];

/// Gaps by window ([`WINDOWS`]).
#[derive(Debug, Clone, Copy, Default)]
struct Windows([Gap; 3]);

impl Windows {
    fn total(&self) -> Gap {
        let mut g = Gap::default();
        for w in &self.0 {
            g.merge(w);
        }
        g
    }

    fn merge(&mut self, o: &Windows) {
        for (a, b) in self.0.iter_mut().zip(&o.0) {
            a.merge(b);
        }
    }
}

/// The window of every control step of an episode of `scenario`.
fn step_windows(scenario: &FaultScenario, info: &EnvInfo) -> Vec<usize> {
    let tc = scenario.fault_start_s + scenario.fault_duration_s;
    let late = tc + info.reward.failure_delay_s;
    (0..info.steps_per_episode)
        .map(|k| {
            // The judge's comparisons: the sustained window starts at `late - 1e-9`.
            let t = (k + 1) as f64 * info.control_step_s;
            if t <= tc + 1.0 + 1e-9 {
                0
            } else if t < late - 1e-9 {
                1
            } else {
                2
            }
        })
        .collect()
}

/// The gap between two episodes' observed voltages (`n_v` a control step) by window, over the
/// control steps both reached (a diverged episode stops early).
fn gap(a: &[f64], b: &[f64], n_v: usize, windows: &[usize]) -> Windows {
    let mut g = Windows::default();
    for ((x, y), &w) in a.chunks(n_v).zip(b.chunks(n_v)).zip(windows) {
        for (p, q) in x.iter().zip(y) {
            g.0[w].add(p - q);
        }
    }
    g
}

/// One scenario, policy and step size.
struct Row {
    id: String,
    policy: &'static str,
    steps_per_second: u32,
    outcome: EpisodeOutcome,
    wall_s: f64,
    unconverged: usize,
    vs_finest: Windows,
    vs_reference: Windows,
}

struct Study {
    n_scenarios: usize,
    n_observed: usize,
    rows: Vec<Row>,
}

fn scenarios(limit: Option<usize>) -> Vec<FaultScenario> {
    let all: Vec<FaultScenario> = [ScenarioSet::Train, ScenarioSet::Test]
        .into_iter()
        .flat_map(ScenarioSet::scenarios)
        .collect();
    match limit {
        Some(n) if n < all.len() => (0..n).map(|i| all[i * all.len() / n].clone()).collect(),
        _ => all,
    }
}

fn position(sps: u32) -> usize {
    STEPS_PER_SECOND
        .iter()
        .position(|&s| s == sps)
        .expect("a studied step")
}

fn fidvr_study(config: &EnvConfig, limit: Option<usize>) -> Result<Study> {
    let mut envs: Vec<StudyEnv> = STEPS_PER_SECOND
        .iter()
        .map(|&sps| StudyEnv::new(config, sps))
        .collect::<Result<_>>()?;
    let scenarios = scenarios(limit);
    let info = envs[0].info.clone();
    let n_v = info.observed_buses.len();
    let mut rows = Vec::new();
    for (k, sc) in scenarios.iter().enumerate() {
        let windows = step_windows(sc, &info);
        for (p, &policy) in POLICIES.iter().enumerate() {
            let episodes: Vec<Episode> = envs
                .iter_mut()
                .map(|e| e.episode(p, sc))
                .collect::<Result<_>>()?;
            let finest = &episodes[position(FINEST)].volts;
            let reference = &episodes[position(REFERENCE)].volts;
            for (e, &sps) in episodes.iter().zip(&STEPS_PER_SECOND) {
                rows.push(Row {
                    id: sc.id.clone(),
                    policy,
                    steps_per_second: sps,
                    outcome: e.outcome.clone(),
                    wall_s: e.wall_s,
                    unconverged: e.unconverged,
                    vs_finest: gap(&e.volts, finest, n_v, &windows),
                    vs_reference: gap(&e.volts, reference, n_v, &windows),
                });
            }
        }
        if (k + 1) % 20 == 0 || k + 1 == scenarios.len() {
            eprintln!("{} of {} scenarios", k + 1, scenarios.len());
        }
    }
    Ok(Study {
        n_scenarios: scenarios.len(),
        n_observed: n_v,
        rows,
    })
}

/// One scenario of the convergence check: per-episode RMS of the observed voltages between
/// the step pairs, and the outcomes (reference rule, sustained) at 240, 960 and 1920.
struct TruthRow {
    id: String,
    /// By [`TRUTH_PAIRS`].
    rms: [f64; 3],
    outcomes: [(bool, bool); 3],
}

/// The compared runs of the convergence check: name, and the two runs' positions in
/// [`TruthRow::outcomes`] (240, 960, 1920).
const TRUTH_PAIRS: [(&str, usize, usize); 3] = [
    ("1/240 s vs 1/960 s", 0, 1),
    ("1/960 s vs 1/1920 s", 1, 2),
    ("1/240 s vs 1/1920 s", 0, 2),
];

/// Reruns every `TRUTH_CHECK_EVERY`-th scenario under `none` at 240, 960 and 1920 steps per
/// second (episodes repeat bit for bit, so the 240 and 960 runs are those of the study).
fn truth_check(config: &EnvConfig, limit: Option<usize>) -> Result<Vec<TruthRow>> {
    let mut envs: Vec<StudyEnv> = [REFERENCE, FINEST, TRUTH_CHECK]
        .iter()
        .map(|&sps| StudyEnv::new(config, sps))
        .collect::<Result<_>>()?;
    let rms = |a: &Episode, b: &Episode| {
        let mut g = Gap::default();
        for (x, y) in a.volts.iter().zip(&b.volts) {
            g.add(x - y);
        }
        g.rms()
    };
    let mut rows = Vec::new();
    for sc in scenarios(limit).iter().step_by(TRUTH_CHECK_EVERY) {
        let e: Vec<Episode> = envs
            .iter_mut()
            .map(|env| env.episode(0, sc))
            .collect::<Result<_>>()?;
        let judged = |e: &Episode| (e.outcome.failed, failed_sustained(&e.outcome));
        rows.push(TruthRow {
            id: sc.id.clone(),
            rms: TRUTH_PAIRS.map(|(_, a, b)| rms(&e[a], &e[b])),
            outcomes: [judged(&e[0]), judged(&e[1]), judged(&e[2])],
        });
    }
    Ok(rows)
}

fn failed_sustained(o: &EpisodeOutcome) -> bool {
    o.failed_sustained == Some(true)
}

/// The spread of per-episode RMS errors.
#[derive(Debug, Clone, Default)]
struct Spread {
    median: f64,
    worst: f64,
    worst_id: String,
    above_limit: usize,
}

fn spread(mut values: Vec<(f64, String)>) -> Spread {
    let mut rms: Vec<f64> = values.iter().map(|v| v.0).collect();
    values.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (worst, worst_id) = values.first().cloned().unwrap_or((f64::NAN, String::new()));
    Spread {
        median: median(&mut rms),
        worst,
        worst_id,
        above_limit: rms.iter().filter(|&&r| r >= RMS_LIMIT_PU).count(),
    }
}

/// One policy (or all three) at one step size, against the reference step and the finest.
struct Summary {
    policy: &'static str,
    steps_per_second: u32,
    episodes: usize,
    failed: usize,
    failed_sustained: usize,
    vs_finest: Windows,
    finest_spread: Spread,
    vs_reference: Windows,
    reference_spread: Spread,
    /// Episodes that the reference step resolves: its own RMS against 1/960 s under the
    /// limit (the others, voltage collapses mostly, are not converged at 1/240 s either).
    resolved: usize,
    vs_finest_resolved: Gap,
    /// Scenarios whose reference-rule / sustained / paper-rule outcome differs from 1/240 s.
    changed_reference_rule: Vec<String>,
    changed_sustained: Vec<String>,
    changed_paper_rule: Vec<String>,
    /// Largest difference of the lowest observed voltage in the sustained window, pu.
    max_late_vmin_difference: f64,
    mean_reward_difference: f64,
    max_abs_reward_difference: f64,
    /// Total load shed over the scenarios minus that at 1/240 s, MW: in the reference episode,
    /// and over the whole 10 s run.
    shed_difference_mw: f64,
    shed_full_difference_mw: f64,
    median_wall_s: f64,
    /// Median over episodes of (wall time at 1/240 s) / (wall time here).
    median_speedup: f64,
    unconverged: usize,
    diverged: usize,
}

fn summarize(study: &Study) -> Vec<Summary> {
    let mut reference: HashMap<(&str, &str), &Row> = HashMap::new();
    for r in &study.rows {
        if r.steps_per_second == REFERENCE {
            reference.insert((r.id.as_str(), r.policy), r);
        }
    }
    let groups = POLICIES
        .iter()
        .map(|&p| (p, Some(p)))
        .chain([("all", None)]);
    let mut out = Vec::new();
    for (name, policy) in groups {
        for sps in STEPS_PER_SECOND {
            let rows: Vec<&Row> = study
                .rows
                .iter()
                .filter(|r| r.steps_per_second == sps && policy.is_none_or(|p| p == r.policy))
                .collect();
            let label = |r: &Row| {
                if policy.is_some() {
                    r.id.clone()
                } else {
                    format!("{} ({})", r.id, r.policy)
                }
            };
            let mut s = Summary {
                policy: name,
                steps_per_second: sps,
                episodes: rows.len(),
                failed: rows.iter().filter(|r| r.outcome.failed).count(),
                failed_sustained: rows.iter().filter(|r| failed_sustained(&r.outcome)).count(),
                vs_finest: Windows::default(),
                finest_spread: spread(
                    rows.iter()
                        .map(|r| (r.vs_finest.total().rms(), label(r)))
                        .collect(),
                ),
                vs_reference: Windows::default(),
                reference_spread: spread(
                    rows.iter()
                        .map(|r| (r.vs_reference.total().rms(), label(r)))
                        .collect(),
                ),
                resolved: 0,
                vs_finest_resolved: Gap::default(),
                changed_reference_rule: Vec::new(),
                changed_sustained: Vec::new(),
                changed_paper_rule: Vec::new(),
                max_late_vmin_difference: 0.0,
                mean_reward_difference: 0.0,
                max_abs_reward_difference: 0.0,
                shed_difference_mw: 0.0,
                shed_full_difference_mw: 0.0,
                median_wall_s: median(&mut rows.iter().map(|r| r.wall_s).collect::<Vec<_>>()),
                median_speedup: f64::NAN,
                unconverged: rows.iter().map(|r| r.unconverged).sum(),
                diverged: rows.iter().filter(|r| r.outcome.diverged.is_some()).count(),
            };
            let mut ratios = Vec::new();
            for r in &rows {
                let base = reference[&(r.id.as_str(), r.policy)];
                s.vs_finest.merge(&r.vs_finest);
                s.vs_reference.merge(&r.vs_reference);
                if base.vs_finest.total().rms() < RMS_LIMIT_PU {
                    s.resolved += 1;
                    s.vs_finest_resolved.merge(&r.vs_finest.total());
                }
                let (o, b) = (&r.outcome, &base.outcome);
                if o.failed != b.failed {
                    s.changed_reference_rule.push(label(r));
                }
                if failed_sustained(o) != failed_sustained(b) {
                    s.changed_sustained.push(label(r));
                }
                if o.failed_paper_rule != b.failed_paper_rule {
                    s.changed_paper_rule.push(label(r));
                }
                if let (Some(x), Some(y)) = (o.min_voltage_sustained_pu, b.min_voltage_sustained_pu)
                {
                    s.max_late_vmin_difference = s.max_late_vmin_difference.max((x - y).abs());
                }
                let dr = o.reward - b.reward;
                s.mean_reward_difference += dr / rows.len() as f64;
                s.max_abs_reward_difference = s.max_abs_reward_difference.max(dr.abs());
                s.shed_difference_mw += o.shed_mw - b.shed_mw;
                s.shed_full_difference_mw += o.shed_full_mw - b.shed_full_mw;
                ratios.push(base.wall_s / r.wall_s);
            }
            s.median_speedup = median(&mut ratios);
            out.push(s);
        }
    }
    out
}

// ---------------------------------------------------------------------------------------------
// Output.

fn write_andes_csv(path: &Path, rows: &[AndesRow]) -> Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(
        f,
        "steps_per_second,dt_s,v_rms_vs_andes_pu,v_max_vs_andes_pu,w_max_vs_andes_pu,ang_max_vs_andes_deg,v_rms_vs_960_pu,v_max_vs_960_pu,w_max_vs_960_pu,ang_max_vs_960_deg,wall_ms"
    )?;
    for r in rows {
        writeln!(
            f,
            "{},{:.9},{:.4e},{:.4e},{:.4e},{:.4},{:.4e},{:.4e},{:.4e},{:.4},{:.2}",
            r.steps_per_second,
            1.0 / f64::from(r.steps_per_second),
            r.vs_andes.rms(),
            r.vs_andes.max,
            r.w_max_vs_andes,
            r.ang_max_vs_andes_deg,
            r.vs_finest.rms(),
            r.vs_finest.max,
            r.w_max_vs_finest,
            r.ang_max_vs_finest_deg,
            1e3 * r.wall_s
        )?;
    }
    f.flush()?;
    Ok(())
}

fn write_episode_csv(path: &Path, study: &Study) -> Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(
        f,
        "scenario,policy,steps_per_second,failed,failed_sustained,failed_paper_rule,end,reward,shed_mw,shed_full_mw,min_voltage_sustained_pu,diverged,v_rms_vs_960_pu,v_max_vs_960_pu,v_rms_vs_960_late_pu,v_rms_vs_240_pu,v_max_vs_240_pu,v_rms_vs_240_late_pu,wall_ms,unconverged_network_solutions"
    )?;
    for r in &study.rows {
        let o = &r.outcome;
        let (f_all, r_all) = (r.vs_finest.total(), r.vs_reference.total());
        writeln!(
            f,
            "{},{},{},{},{},{},{},{:.4},{:.4},{:.4},{},{},{:.4e},{:.4e},{:.4e},{:.4e},{:.4e},{:.4e},{:.3},{}",
            r.id,
            r.policy,
            r.steps_per_second,
            o.failed,
            failed_sustained(o),
            o.failed_paper_rule,
            o.end
                .map_or("-".into(), |e| format!("{e:?}").to_lowercase()),
            o.reward,
            o.shed_mw,
            o.shed_full_mw,
            o.min_voltage_sustained_pu
                .map_or("-".into(), |v| format!("{v:.5}")),
            o.diverged.is_some(),
            f_all.rms(),
            f_all.max,
            r.vs_finest.0[2].rms(),
            r_all.rms(),
            r_all.max,
            r.vs_reference.0[2].rms(),
            1e3 * r.wall_s,
            r.unconverged
        )?;
    }
    f.flush()?;
    Ok(())
}

fn write_summary_csv(path: &Path, summary: &[Summary]) -> Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(
        f,
        "policy,steps_per_second,episodes,failed,failed_sustained,\
         v_rms_vs_960_pu,v_max_vs_960_pu,v_rms_vs_960_early_pu,v_rms_vs_960_mid_pu,v_rms_vs_960_late_pu,\
         median_episode_rms_vs_960_pu,worst_episode_rms_vs_960_pu,worst_episode_vs_960,episodes_above_limit_vs_960,\
         resolved_episodes,v_rms_vs_960_resolved_pu,\
         v_rms_vs_240_pu,v_max_vs_240_pu,v_rms_vs_240_early_pu,v_rms_vs_240_mid_pu,v_rms_vs_240_late_pu,\
         median_episode_rms_vs_240_pu,worst_episode_rms_vs_240_pu,worst_episode_vs_240,episodes_above_limit_vs_240,\
         changed_reference_rule,changed_sustained,changed_paper_rule,changed_reference_rule_ids,changed_sustained_ids,\
         max_late_vmin_difference_pu,mean_reward_difference,max_abs_reward_difference,shed_difference_mw,shed_full_difference_mw,\
         median_wall_ms,speedup_of_medians,median_speedup,unconverged_network_solutions,diverged"
    )?;
    let reference_wall: HashMap<&str, f64> = summary
        .iter()
        .filter(|s| s.steps_per_second == REFERENCE)
        .map(|s| (s.policy, s.median_wall_s))
        .collect();
    for s in summary {
        let (fa, ra) = (s.vs_finest.total(), s.vs_reference.total());
        let (fs, rs) = (&s.finest_spread, &s.reference_spread);
        writeln!(
            f,
            "{},{},{},{},{},\
             {:.4e},{:.4e},{:.4e},{:.4e},{:.4e},\
             {:.4e},{:.4e},{},{},\
             {},{:.4e},\
             {:.4e},{:.4e},{:.4e},{:.4e},{:.4e},\
             {:.4e},{:.4e},{},{},\
             {},{},{},{},{},\
             {:.4e},{:.4},{:.4},{:.4},{:.4},\
             {:.3},{:.3},{:.3},{},{}",
            s.policy,
            s.steps_per_second,
            s.episodes,
            s.failed,
            s.failed_sustained,
            fa.rms(),
            fa.max,
            s.vs_finest.0[0].rms(),
            s.vs_finest.0[1].rms(),
            s.vs_finest.0[2].rms(),
            fs.median,
            fs.worst,
            fs.worst_id,
            fs.above_limit,
            s.resolved,
            s.vs_finest_resolved.rms(),
            ra.rms(),
            ra.max,
            s.vs_reference.0[0].rms(),
            s.vs_reference.0[1].rms(),
            s.vs_reference.0[2].rms(),
            rs.median,
            rs.worst,
            rs.worst_id,
            rs.above_limit,
            s.changed_reference_rule.len(),
            s.changed_sustained.len(),
            s.changed_paper_rule.len(),
            s.changed_reference_rule.join(";"),
            s.changed_sustained.join(";"),
            s.max_late_vmin_difference,
            s.mean_reward_difference,
            s.max_abs_reward_difference,
            s.shed_difference_mw,
            s.shed_full_difference_mw,
            1e3 * s.median_wall_s,
            reference_wall[s.policy] / s.median_wall_s,
            s.median_speedup,
            s.unconverged,
            s.diverged
        )?;
    }
    f.flush()?;
    Ok(())
}

fn write_truth_csv(path: &Path, rows: &[TruthRow]) -> Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(
        f,
        "scenario,policy,v_rms_240_vs_960_pu,v_rms_960_vs_1920_pu,v_rms_240_vs_1920_pu,failed_240,failed_sustained_240,failed_960,failed_sustained_960,failed_1920,failed_sustained_1920"
    )?;
    for r in rows {
        let [a, b, c] = r.outcomes;
        writeln!(
            f,
            "{},none,{:.4e},{:.4e},{:.4e},{},{},{},{},{},{}",
            r.id, r.rms[0], r.rms[1], r.rms[2], a.0, a.1, b.0, b.1, c.0, c.1
        )?;
    }
    f.flush()?;
    Ok(())
}

fn git_commit() -> String {
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .arg("-C")
            .arg(repo_root())
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let Some(head) = git(&["rev-parse", "HEAD"]) else {
        return "unknown (no git)".into();
    };
    // Only what the numbers depend on: the results folder itself is left out.
    let dirty = git(&[
        "status",
        "--porcelain",
        "--untracked-files=no",
        "--",
        "sim-core",
        "configs",
        "data",
        "Cargo.toml",
        "Cargo.lock",
    ])
    .is_some_and(|s| !s.is_empty());
    if dirty {
        format!("{head} (with uncommitted changes to the sources)")
    } else {
        head
    }
}

fn dt_label(sps: u32) -> String {
    format!("1/{sps} s")
}

fn list(ids: &[String]) -> String {
    if ids.is_empty() {
        "none".into()
    } else {
        ids.join(", ")
    }
}

/// `x` in scientific notation, or a dash where the comparison is with itself.
fn sci(x: f64, itself: bool) -> String {
    if itself {
        "-".into()
    } else {
        format!("{x:.2e}")
    }
}

/// The markdown report: command, commit, tables, conclusion.
fn report(
    config: &EnvConfig,
    andes: &[AndesRow],
    study: &Study,
    summary: &[Summary],
    truth: &[TruthRow],
    total_s: f64,
) -> String {
    let mut m = String::new();
    let get = |policy: &str, sps: u32| {
        summary
            .iter()
            .find(|s| s.policy == policy && s.steps_per_second == sps)
            .expect("summarized")
    };
    let andes_row = |sps: u32| {
        andes
            .iter()
            .find(|r| r.steps_per_second == sps)
            .expect("studied")
    };
    let _ = writeln!(m, "# Integration step-size study (issue 19, item 3)\n");
    // The arguments as given, so that the line can be pasted back.
    let given: Vec<String> = std::env::args().skip(1).collect();
    let _ = writeln!(
        m,
        "Command: `cargo run --release -p sim-core --example step_size_study{}{}`  ",
        if given.is_empty() { "" } else { " -- " },
        given.join(" ")
    );
    let _ = writeln!(m, "Commit: `{}`  ", git_commit());
    let _ = writeln!(
        m,
        "Environment config: `{}` (control step {} s, {} s episodes in full-length mode); one thread; the whole study took {:.0} s.\n",
        config.name, config.control_step_s, config.episode_s, total_s
    );
    let _ = writeln!(
        m,
        "The simulator's scheme is explicit Heun with the network solved at every stage. An event between grid points (the test set's faults clear at 0.58 s) ends a partial step on it, so every step size sees the same event times. The step is the environment option `steps_per_second` (it must make `control_step_s` a whole number of steps).\n"
    );
    let _ = writeln!(m, "## 1. Plain 300-bus case, bus-3 fault, against ANDES\n");
    let _ = writeln!(
        m,
        "`IEEE300_dyn_v2.dyr`, constant-impedance loads, ANDES's GENROU forms, fault at bus 3 from 1.0 s to 1.1 s (as in `sim-core/tests/dynamics_reference.rs`). Against ANDES (implicit trapezoid, h = 1/240 s): the ten bus voltages, five speeds and five relative rotor angles of its CSV after 1.15 s (ANDES records only those buses). Against our own 1/960 s run: all {} buses and every machine's angle relative to unit 10055, at every sample of the coarser run from t = 0. Wall time: median of three 10 s runs without recording.\n",
        andes_row(REFERENCE).n_bus
    );
    let _ = writeln!(
        m,
        "| dt | V rms vs ANDES | V max vs ANDES | speed max vs ANDES | angle max vs ANDES | V rms vs 1/960 | V max vs 1/960 | angle max vs 1/960 | wall |"
    );
    let _ = writeln!(m, "|---|---|---|---|---|---|---|---|---|");
    for r in andes {
        let itself = r.steps_per_second == FINEST;
        let _ = writeln!(
            m,
            "| {} | {:.2e} pu | {:.2e} pu | {:.2e} pu | {:.3} deg | {} | {} | {} | {:.1} ms |",
            dt_label(r.steps_per_second),
            r.vs_andes.rms(),
            r.vs_andes.max,
            r.w_max_vs_andes,
            r.ang_max_vs_andes_deg,
            sci(r.vs_finest.rms(), itself),
            sci(r.vs_finest.max, itself),
            if itself {
                "-".into()
            } else {
                format!("{:.3} deg", r.ang_max_vs_finest_deg)
            },
            1e3 * r.wall_s
        );
    }
    // Median lowest late voltage (and count) of the reference step's resolved or unresolved
    // episodes.
    let late_vmin = |resolved: bool| {
        let mut v: Vec<f64> = study
            .rows
            .iter()
            .filter(|r| {
                r.steps_per_second == REFERENCE
                    && (r.vs_finest.total().rms() < RMS_LIMIT_PU) == resolved
            })
            .filter_map(|r| r.outcome.min_voltage_sustained_pu)
            .collect();
        let n = v.len();
        (median(&mut v), n)
    };
    let _ = writeln!(m, "\n## 2. FIDVR episodes\n");
    let _ = writeln!(
        m,
        "{} scenarios (training and test) x {} policies x {} step sizes, full-length {} s episodes judged as `fidvr evaluate` judges them. The error is that of the {} observed voltages at every control step ({} s), in pu: RMS over all episodes' control steps and buses, the median and the largest per-episode RMS, and how many episodes are at or above {RMS_LIMIT_PU} pu. \"Resolved\": the episodes whose 1/240 s run is itself within {RMS_LIMIT_PU} pu RMS of its 1/960 s run; the others are not converged at the reference step either. They are mostly deeply depressed ones: the median of the lowest observed voltage in the sustained window is {:.3} pu over the {} unresolved episodes, {:.3} pu over the {} resolved ones (at 1/240 s).\n",
        study.n_scenarios,
        POLICIES.len(),
        STEPS_PER_SECOND.len(),
        config.episode_s,
        study.n_observed,
        config.control_step_s,
        late_vmin(false).0,
        late_vmin(false).1,
        late_vmin(true).0,
        late_vmin(true).1,
    );
    let _ = writeln!(
        m,
        "| policy | dt | RMS vs 1/960 | median episode | worst episode | episodes >= {RMS_LIMIT_PU} | RMS vs 1/960, resolved episodes (n) | RMS vs 1/240 | median episode | worst episode | episodes >= {RMS_LIMIT_PU} |"
    );
    let _ = writeln!(m, "|---|---|---|---|---|---|---|---|---|---|---|");
    for &policy in POLICIES.iter().chain(&["all"]) {
        for sps in STEPS_PER_SECOND {
            let s = get(policy, sps);
            let (f, r) = (sps == FINEST, sps == REFERENCE);
            let _ = writeln!(
                m,
                "| {policy} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                dt_label(sps),
                sci(s.vs_finest.total().rms(), f),
                sci(s.finest_spread.median, f),
                sci(s.finest_spread.worst, f),
                if f {
                    "-".into()
                } else {
                    s.finest_spread.above_limit.to_string()
                },
                if f {
                    "-".into()
                } else {
                    format!("{:.2e} ({})", s.vs_finest_resolved.rms(), s.resolved)
                },
                sci(s.vs_reference.total().rms(), r),
                sci(s.reference_spread.median, r),
                sci(s.reference_spread.worst, r),
                if r {
                    "-".into()
                } else {
                    s.reference_spread.above_limit.to_string()
                },
            );
        }
    }
    let _ = writeln!(
        m,
        "\nWhere in the episode the error is (all policies; RMS over the control steps that end in each window, Tc the clearing time):\n"
    );
    let _ = writeln!(
        m,
        "| dt | vs 1/960: {} | {} | {} | vs 1/240: {} | {} | {} |",
        WINDOWS[0], WINDOWS[1], WINDOWS[2], WINDOWS[0], WINDOWS[1], WINDOWS[2]
    );
    let _ = writeln!(m, "|---|---|---|---|---|---|---|");
    for sps in STEPS_PER_SECOND {
        let s = get("all", sps);
        let (f, r) = (sps == FINEST, sps == REFERENCE);
        let _ = writeln!(
            m,
            "| {} | {} | {} | {} | {} | {} | {} |",
            dt_label(sps),
            sci(s.vs_finest.0[0].rms(), f),
            sci(s.vs_finest.0[1].rms(), f),
            sci(s.vs_finest.0[2].rms(), f),
            sci(s.vs_reference.0[0].rms(), r),
            sci(s.vs_reference.0[1].rms(), r),
            sci(s.vs_reference.0[2].rms(), r),
        );
    }
    let _ = writeln!(
        m,
        "\nOutcomes against 1/240 s: failures by the reference rule (below {} pu {} s after clearing, what training optimizes) and by the sustained check (below {} pu at any control step from {} s after clearing to the end); the scenarios whose pass/fail differs from 1/240 s; the largest change of the lowest observed voltage in the sustained window; reward and shed of the reference episode (its prefix up to the end its rules give; \"full\": shed over the whole 10 s).\n",
        config.reward.failure_level_pu,
        config.reward.failure_delay_s,
        config.reward.failure_level_pu,
        config.reward.failure_delay_s,
    );
    let _ = writeln!(
        m,
        "| policy | dt | fail ref / sustained | ref-rule changes | sustained changes | max change of late Vmin | mean reward diff | largest reward diff | total shed diff (full) |"
    );
    let _ = writeln!(m, "|---|---|---|---|---|---|---|---|---|");
    for &policy in &POLICIES {
        for sps in STEPS_PER_SECOND {
            let s = get(policy, sps);
            let _ = writeln!(
                m,
                "| {policy} | {} | {} / {} | {} | {} | {:.4} pu | {:+.1} | {:.1} | {:+.0} MW ({:+.0}) |",
                dt_label(sps),
                s.failed,
                s.failed_sustained,
                s.changed_reference_rule.len(),
                s.changed_sustained.len(),
                s.max_late_vmin_difference,
                s.mean_reward_difference,
                s.max_abs_reward_difference,
                s.shed_difference_mw,
                s.shed_full_difference_mw,
            );
        }
    }
    let _ = writeln!(m, "\nScenarios whose outcome differs from 1/240 s:\n");
    for &policy in &POLICIES {
        for sps in STEPS_PER_SECOND.into_iter().filter(|&s| s != REFERENCE) {
            let s = get(policy, sps);
            let _ = writeln!(
                m,
                "- {policy}, {}: reference rule: {}; sustained: {}; (paper's rule: {} scenarios)",
                dt_label(sps),
                list(&s.changed_reference_rule),
                list(&s.changed_sustained),
                s.changed_paper_rule.len()
            );
        }
    }
    let _ = writeln!(m, "\nWorst episodes (largest per-episode RMS):\n");
    for &policy in &POLICIES {
        for sps in STEPS_PER_SECOND.into_iter().filter(|&s| s != REFERENCE) {
            let s = get(policy, sps);
            let _ = writeln!(
                m,
                "- {policy}, {}: against 1/240 s {} ({:.2e} pu){}",
                dt_label(sps),
                s.reference_spread.worst_id,
                s.reference_spread.worst,
                if sps == FINEST {
                    String::new()
                } else {
                    format!(
                        "; against 1/960 s {} ({:.2e} pu)",
                        s.finest_spread.worst_id, s.finest_spread.worst
                    )
                }
            );
        }
    }
    let _ = writeln!(
        m,
        "\n### How converged is the 1/960 s run\n\nEvery {TRUTH_CHECK_EVERY}th scenario ({} of them) under `none`, rerun at 1/{TRUTH_CHECK} s. Per-episode RMS of the observed voltages:\n",
        truth.len()
    );
    let _ = writeln!(
        m,
        "| pair | median episode | worst episode | episodes >= {RMS_LIMIT_PU} | outcome changes (ref / sustained) |"
    );
    let _ = writeln!(m, "|---|---|---|---|---|");
    for (k, (name, a, b)) in TRUTH_PAIRS.into_iter().enumerate() {
        let sp = spread(truth.iter().map(|r| (r.rms[k], r.id.clone())).collect());
        let ref_changes = truth
            .iter()
            .filter(|r| r.outcomes[a].0 != r.outcomes[b].0)
            .count();
        let sustained_changes = truth
            .iter()
            .filter(|r| r.outcomes[a].1 != r.outcomes[b].1)
            .count();
        let _ = writeln!(
            m,
            "| {name} | {:.2e} | {:.2e} ({}) | {} | {ref_changes} / {sustained_changes} |",
            sp.median, sp.worst, sp.worst_id, sp.above_limit
        );
    }
    let _ = writeln!(m, "\n## 3. Speed\n");
    let _ = writeln!(
        m,
        "Wall time of a 10 s FIDVR episode (reset included), one thread: median over the episodes of each policy. Speed-up: the median over all episodes of (time at 1/240 s) / (time at dt), the two run back to back.\n"
    );
    let _ = writeln!(
        m,
        "| dt | none | uvls | threshold | all | speed-up vs 1/240 (all) | unconverged network solutions (all) | diverged |"
    );
    let _ = writeln!(m, "|---|---|---|---|---|---|---|---|");
    for sps in STEPS_PER_SECOND {
        let all = get("all", sps);
        let _ = writeln!(
            m,
            "| {} | {:.1} ms | {:.1} ms | {:.1} ms | {:.1} ms | {:.2}x | {} | {} |",
            dt_label(sps),
            1e3 * get("none", sps).median_wall_s,
            1e3 * get("uvls", sps).median_wall_s,
            1e3 * get("threshold", sps).median_wall_s,
            1e3 * all.median_wall_s,
            all.median_speedup,
            all.unconverged,
            all.diverged
        );
    }
    let _ = writeln!(m, "\n## Conclusion (the issue's rule)\n");
    let _ = writeln!(
        m,
        "A larger step is acceptable as an option if the trajectory error stays under {RMS_LIMIT_PU} pu RMS (checked here as: every policy's RMS over its episodes against 1/960 s, also over the resolved episodes only, and the plain case against ANDES) and no scenario's pass/fail outcome changes from 1/240 s under `none`, `uvls` or `threshold` (reference rule and sustained check).\n"
    );
    let worst_over_policies = |f: &dyn Fn(&Summary) -> f64, sps: u32| {
        POLICIES.iter().map(|p| f(get(p, sps))).fold(0.0, f64::max)
    };
    let changes = |sps: u32| -> usize {
        POLICIES
            .iter()
            .map(|p| {
                let s = get(p, sps);
                s.changed_reference_rule.len() + s.changed_sustained.len()
            })
            .sum()
    };
    for sps in STEPS_PER_SECOND
        .into_iter()
        .filter(|&s| s != REFERENCE && s != FINEST)
    {
        let rms_all = worst_over_policies(&|s| s.vs_finest.total().rms(), sps);
        let rms_resolved = worst_over_policies(&|s| s.vs_finest_resolved.rms(), sps);
        let andes_rms = andes_row(sps).vs_andes.rms();
        let n_changes = changes(sps);
        let ok = rms_all < RMS_LIMIT_PU
            && rms_resolved < RMS_LIMIT_PU
            && andes_rms < RMS_LIMIT_PU
            && n_changes == 0;
        let _ = writeln!(
            m,
            "- **{}** (`steps_per_second = {sps}`): largest policy RMS against 1/960 s {:.2e} pu (resolved episodes {:.2e} pu), plain case against ANDES {:.2e} pu; {n_changes} outcome changes; speed-up {:.2}x. {}",
            dt_label(sps),
            rms_all,
            rms_resolved,
            andes_rms,
            get("all", sps).median_speedup,
            if ok {
                "Meets the rule: acceptable as an option."
            } else {
                "Does not meet the rule."
            }
        );
    }
    let _ = writeln!(
        m,
        "- For scale, 1/240 s against 1/960 s: largest policy RMS {:.2e} pu (resolved episodes {:.2e} pu), {} outcome changes.",
        worst_over_policies(&|s| s.vs_reference.total().rms(), FINEST),
        worst_over_policies(&|s| s.vs_finest_resolved.rms(), REFERENCE),
        changes(FINEST)
    );
    let fine = spread(truth.iter().map(|r| (r.rms[1], r.id.clone())).collect());
    let _ = writeln!(
        m,
        "- And 1/960 s against 1/1920 s ({} episodes under `none`): median episode RMS {:.2e} pu, {} episodes at or above {RMS_LIMIT_PU} pu, worst {:.2e} pu.",
        truth.len(),
        fine.median,
        fine.above_limit,
        fine.worst
    );
    let _ = writeln!(
        m,
        "\nThe default stays 1/240 s, the reference's step.\n\nFiles: `andes.csv` (part 1), `episodes.csv` (one row per scenario, policy and step), `summary.csv` (per policy and step; `all` pools the three policies), `truth_check.csv` (the 1/1920 s check)."
    );
    m
}
