//! `fidvr experiment`: the paper's comparison from one command. Every method trains once per
//! seed through the coordinator (like `fidvr train`: in-process by default, a cluster with
//! `--coordinator`), every trained policy and every baseline runs the test scenarios, and the
//! report puts Table II and Table III beside the paper's, with the figures and the CSVs behind
//! them. Each run is checkpointed; `--resume` skips what is finished and continues the rest.
//!
//! Layout of `--out`: `experiment.toml` (the config, to check a resume against),
//! `runs/<method>/seed-<s>/` (a `fidvr train` output each), `eval/<controller>.csv` (one row
//! per test scenario), `trajectories/` (the hard scenario under each controller), `report.md`,
//! the figures and the table CSVs.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{anyhow, Context};
use es_core::experiment::{
    method_name, summarize, ExperimentConfig, ScenarioResult, TableRow, Verdict, PAPER_TABLE_II,
    PAPER_TABLE_III,
};
use es_core::train::{EnvIdentity, TrainMethod, TrainedPolicy};
use sim_core::env::episode::{record_episode, run_episode, Controller};
use sim_core::env::{EnvConfig, EnvInfo, FidvrEnv, Policy};
use sim_core::scenario::{FaultScenario, ScenarioSet};

use crate::episode::load_config;
use crate::plot::{
    plot_series, plot_voltage_panels, Envelope, Series, TrainingPoint, VoltagePanel,
};
use crate::train::{train_into, LocalWorkers, Place, Remote};
use crate::Failure;

/// Arguments of `fidvr experiment`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Experiment config (TOML): `configs/experiments/<preset>.toml`.
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    /// Output directory: runs/, eval/, trajectories/, figures/, report.md and the table CSVs.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Continue an experiment in DIR: finished runs and evaluations are kept.
    #[arg(long, conflicts_with = "force")]
    resume: bool,
    /// Replace the experiment in DIR.
    #[arg(long)]
    force: bool,
    #[command(flatten)]
    local: LocalWorkers,
    /// Train on this coordinator (its workers) instead of an in-process one.
    #[arg(long, value_name = "URL")]
    coordinator: Option<String>,
    /// File with the coordinator's job-API token (default: $FIDVR_JOB_TOKEN).
    #[arg(long, value_name = "FILE", requires = "coordinator")]
    token_file: Option<PathBuf>,
    /// CA certificate (PEM) of the coordinator's TLS certificate.
    #[arg(long, value_name = "FILE", requires = "coordinator")]
    ca: Option<PathBuf>,
}

/// What an experiment writes into its output directory (removed by `--force`; nothing else
/// there is touched).
const OUTPUT_DIRS: [&str; 4] = ["runs", "eval", "trajectories", "figures"];
const OUTPUT_FILES: [&str; 7] = [
    "environment.json",
    "report.md",
    "ranking.csv",
    "table2.csv",
    "table3.csv",
    "training-curves.csv",
    "test-rewards.csv",
];

/// A controller of the comparison: a trained run or a baseline.
#[derive(Debug, Clone)]
enum Subject {
    Run {
        method: TrainMethod,
        seed: u64,
        policy: Arc<TrainedPolicy>,
    },
    Baseline(String),
}

impl Subject {
    /// The name of its CSV (and of its trajectory).
    fn file_name(&self) -> String {
        match self {
            Subject::Run { method, seed, .. } => format!("{}-seed-{seed}", method_name(*method)),
            Subject::Baseline(b) => b.clone(),
        }
    }
}

fn run_dir(out: &Path, method: TrainMethod, seed: u64) -> PathBuf {
    out.join("runs")
        .join(method_name(method))
        .join(format!("seed-{seed}"))
}

/// Whether a run has its final policy: `policy.json` whose provenance has every iteration.
fn finished(dir: &Path, iterations: u64) -> bool {
    std::fs::read(dir.join("policy.json"))
        .ok()
        .and_then(|b| serde_json::from_slice::<TrainedPolicy>(&b).ok())
        .and_then(|tp| tp.provenance)
        .is_some_and(|p| p.iteration >= iterations)
}

/// A run's training wall time, s, from its `metrics.jsonl`: each line's `wall_s` counts from
/// the start of the process that ran it, so a run resumed after an interruption has several
/// segments, and its time is the sum of each segment's last `wall_s` (the `wall_s` file holds
/// only the last segment's). A resume drops the interrupted process's lines past the
/// checkpoint (they are run again), so the sum is the time of the iterations kept.
fn training_wall(dir: &Path) -> Option<f64> {
    let text = std::fs::read_to_string(dir.join("metrics.jsonl")).ok()?;
    let walls: Vec<f64> = text
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| v["wall_s"].as_f64())
        .collect();
    if walls.is_empty() {
        return None;
    }
    let mut total = 0.0;
    for (k, w) in walls.iter().enumerate() {
        if walls.get(k + 1).is_none_or(|next| next < w) {
            total += w;
        }
    }
    Some(total)
}

/// Refuses an occupied `out` unless resumed (with the same config) or forced.
fn claim(
    out: &Path,
    text: &str,
    cfg: &ExperimentConfig,
    resume: bool,
    force: bool,
) -> Result<(), Failure> {
    let stored = out.join("experiment.toml");
    if stored.exists() {
        if force {
            for d in OUTPUT_DIRS {
                let p = out.join(d);
                if p.exists() {
                    std::fs::remove_dir_all(&p)
                        .with_context(|| format!("cannot remove {}", p.display()))?;
                }
            }
            for f in OUTPUT_FILES {
                let p = out.join(f);
                if p.exists() {
                    std::fs::remove_file(&p)
                        .with_context(|| format!("cannot remove {}", p.display()))?;
                }
            }
        } else if !resume {
            return Err(Failure::Input(anyhow!(
                "{} already holds an experiment: continue it with --resume or replace it with --force",
                out.display()
            )));
        } else {
            let old = std::fs::read_to_string(&stored)
                .with_context(|| format!("cannot read {}", stored.display()))?;
            let stored_cfg = ExperimentConfig::from_toml(&old, &stored.display().to_string())
                .map_err(|e| {
                    Failure::Input(anyhow!(
                        "{} cannot be resumed: its stored config no longer reads ({e}); --force starts it afresh",
                        out.display()
                    ))
                })?;
            if !same_experiment(&stored_cfg, cfg) {
                return Err(Failure::Input(anyhow!(
                    "{} was started with another config ({}); --force starts it afresh",
                    out.display(),
                    stored.display()
                )));
            }
        }
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    std::fs::write(&stored, text).with_context(|| format!("cannot write {}", stored.display()))?;
    Ok(())
}

/// Binds an experiment directory to its environment: `environment.json` records the config's
/// name, case digest and episode settings, and a resumption on another environment is refused
/// before anything runs (its runs and evaluations belong to the recorded one). A directory
/// started before the file existed is bound at its next resumption.
fn claim_environment(out: &Path, info: &EnvInfo) -> Result<(), Failure> {
    let path = out.join("environment.json");
    match std::fs::read(&path) {
        Ok(bytes) => {
            let recorded: EnvIdentity = serde_json::from_slice(&bytes).map_err(|e| {
                Failure::Input(anyhow!(
                    "{} cannot be read ({e}); --force starts the experiment afresh",
                    path.display()
                ))
            })?;
            recorded
                .check(
                    "it was started",
                    &info.config,
                    &info.case_digest,
                    &info.settings,
                )
                .map_err(|e| {
                    Failure::Input(anyhow!("{}: {e}; --force starts it afresh", out.display()))
                })
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            let here = EnvIdentity::new(&info.config, &info.case_digest, &info.settings);
            let text = serde_json::to_string_pretty(&here).context("environment.json")?;
            std::fs::write(&path, text + "\n")
                .with_context(|| format!("cannot write {}", path.display()))?;
            Ok(())
        }
        Err(e) => Err(anyhow!("cannot read {}: {e}", path.display()).into()),
    }
}

/// Whether two experiment configs ask for the same runs and evaluations: their values agree
/// except for `description` (comments, layout and the report's prose may change between a run
/// and its resumption; a setting may not). `name` counts as a setting: it titles the report
/// and names the experiment's jobs on a coordinator.
fn same_experiment(a: &ExperimentConfig, b: &ExperimentConfig) -> bool {
    let without_description = |c: &ExperimentConfig| ExperimentConfig {
        description: String::new(),
        ..c.clone()
    };
    without_description(a) == without_description(b)
}

/// Runs `fidvr experiment`.
pub fn run(args: Args) -> Result<(), Failure> {
    let started = Instant::now();
    let (threads, workers) = args.local.counts()?;
    let text = std::fs::read_to_string(&args.config)
        .with_context(|| format!("cannot read {}", args.config.display()))?;
    let cfg = ExperimentConfig::from_toml(&text, &args.config.display().to_string())
        .map_err(|e| Failure::Input(anyhow!(e)))?;
    let env_config = load_config(Some(&cfg.environment))?;
    // Built once here to report the environment's initial-limit changes once, and to check
    // the trained policies against.
    let env = crate::episode::build_env(&env_config)?;
    // The hard scenario's episode is recorded at the very end: a recording that cannot fit
    // is refused before anything is trained.
    crate::episode::check_episode_record_size(&env)?;
    let env_info = env.info().clone();
    drop(env);
    let test_set = ScenarioSet::from_name(&cfg.test_set).ok_or_else(|| {
        Failure::Input(anyhow!(
            "{}: test_set must be train or test, not {:?}",
            args.config.display(),
            cfg.test_set
        ))
    })?;
    claim(&args.out, &text, &cfg, args.resume, args.force)?;
    claim_environment(&args.out, &env_info)?;
    let remote = match &args.coordinator {
        None => None,
        Some(url) => Some(Remote {
            url: url.clone(),
            ca: args
                .ca
                .as_deref()
                .map(|p| std::fs::read(p).with_context(|| format!("cannot read {}", p.display())))
                .transpose()?,
            domain: None,
            token: crate::cluster::read_token(args.token_file.as_deref(), "FIDVR_JOB_TOKEN")?,
        }),
    };
    let place = Place {
        threads,
        workers,
        remote,
    };

    // 1. Training: every method, every seed.
    let mut train_wall: BTreeMap<String, f64> = BTreeMap::new();
    let mut subjects = Vec::new();
    for (method, seed) in cfg.runs() {
        let train = cfg
            .train_config(method, seed)
            .map_err(|e| Failure::Input(anyhow!(e)))?;
        let dir = run_dir(&args.out, method, seed);
        let name = format!("{}-seed-{seed}", method_name(method));
        if finished(&dir, train.iterations) {
            eprintln!("{name}: trained already");
        } else {
            let resume = dir.join("checkpoint.json").exists();
            if !resume {
                crate::train::claim_output(&dir, false, true)?;
            }
            eprintln!(
                "{name}: {} {} iterations",
                if resume { "continuing to" } else { "training" },
                train.iterations
            );
            let spec = proto::job::JobSpec {
                train,
                env: env_config.clone(),
                scenarios: ScenarioSet::Train,
            };
            let title = format!("{name} ({})", cfg.name);
            let t0 = Instant::now();
            train_into(spec, &name, &title, &dir, resume, &place)?;
            std::fs::write(
                dir.join("wall_s"),
                format!("{}", t0.elapsed().as_secs_f64()),
            )
            .context("cannot record the training time")?;
        }
        let wall = training_wall(&dir).unwrap_or_else(|| {
            std::fs::read_to_string(dir.join("wall_s"))
                .ok()
                .and_then(|s| s.trim().parse::<f64>().ok())
                .unwrap_or(f64::NAN)
        });
        train_wall.insert(name, wall);
        let bytes = std::fs::read(dir.join("policy.json"))
            .with_context(|| format!("cannot read {}", dir.join("policy.json").display()))?;
        let policy: TrainedPolicy = serde_json::from_slice(&bytes)
            .with_context(|| format!("{} is not a trained policy", dir.display()))?;
        // A finished run is reused as it is: it must have been trained for this environment.
        es_core::evaluation::check_fits(&policy, &env_info).map_err(|e| {
            Failure::Input(anyhow!(
                "{}: {e}; --force retrains the experiment",
                dir.join("policy.json").display()
            ))
        })?;
        subjects.push(Subject::Run {
            method,
            seed,
            policy: Arc::new(policy),
        });
    }
    subjects.extend(cfg.baselines.iter().cloned().map(Subject::Baseline));

    // 2. Evaluation on the test scenarios.
    let scenarios = test_set.scenarios();
    std::fs::create_dir_all(args.out.join("eval")).context("cannot create eval/")?;
    let mut results: BTreeMap<String, Vec<ScenarioResult>> = BTreeMap::new();
    for s in &subjects {
        let path = args.out.join("eval").join(format!("{}.csv", s.file_name()));
        let rows = match read_results(&path) {
            Some(rows) if rows.len() == scenarios.len() => {
                eprintln!("{}: evaluated already", s.file_name());
                rows
            }
            _ => {
                eprintln!(
                    "{}: evaluating on {} {} scenarios",
                    s.file_name(),
                    scenarios.len(),
                    cfg.test_set
                );
                let progress = path.with_extension("partial");
                let rows = evaluate(
                    &env_config,
                    s,
                    &scenarios,
                    threads,
                    cfg.adaptation_budget,
                    &progress,
                )?;
                write_results(&path, &rows)?;
                // The whole CSV is in place: the progress file has served.
                let _ = std::fs::remove_file(&progress);
                rows
            }
        };
        results.insert(s.file_name(), rows);
    }

    // 3. The hard scenario under every controller (first seed of each method).
    let hard = hard_scenario(&cfg, &results, &scenarios);
    let traj_dir = args.out.join("trajectories");
    std::fs::create_dir_all(&traj_dir).context("cannot create trajectories/")?;
    let mut trajectories = Vec::new();
    for s in subjects.iter().filter(|s| match s {
        Subject::Run { seed, .. } => *seed == cfg.seeds[0],
        Subject::Baseline(_) => true,
    }) {
        let t = record(&env_config, s, hard, cfg.adaptation_budget)?;
        t.write_csv(&traj_dir.join(format!("{}.csv", s.file_name())))?;
        trajectories.push((s.clone(), t));
    }

    // 4. Tables, figures, report.
    let report = Report {
        cfg: &cfg,
        config_path: &args.config,
        out: &args.out,
        results: &results,
        train_wall: &train_wall,
        trajectories: &trajectories,
        hard,
        env_config: &env_config,
    };
    report.write()?;
    println!(
        "experiment {} done in {:.0} s: {} runs, {} controllers on {} scenarios; report in {}",
        cfg.name,
        started.elapsed().as_secs_f64(),
        cfg.runs().len(),
        subjects.len(),
        scenarios.len(),
        args.out.join("report.md").display()
    );
    Ok(())
}

/// The environment of one evaluation thread (its initial-limit warning was printed once, at
/// the start of the experiment).
fn build_env(config: &EnvConfig) -> Result<FidvrEnv, Failure> {
    FidvrEnv::new(config).map_err(|e| Failure::Input(anyhow!(e)))
}

/// A duration, s, in the unit that shows it best.
fn fmt_time(s: f64) -> String {
    if !s.is_finite() {
        "-".into()
    } else if s >= 1.0 {
        format!("{s:.2} s")
    } else if s >= 1e-3 {
        format!("{:.2} ms", s * 1e3)
    } else {
        format!("{:.1} µs", s * 1e6)
    }
}

/// The per-scenario CSV's header.
const RESULT_HEADER: &str =
    "scenario,reward,failed,failed_sustained,shed_mw,decision_s,decisions,adaptation_rollouts,unconverged_network_solutions";

/// The header before the unconverged count was recorded: such files are still read (a report
/// of an older experiment, a resumed one), their counts unknown.
const LEGACY_RESULT_HEADER: &str =
    "scenario,reward,failed,failed_sustained,shed_mw,decision_s,decisions,adaptation_rollouts";

fn known_header(line: &str) -> bool {
    line == RESULT_HEADER || line == LEGACY_RESULT_HEADER
}

/// One row of the per-scenario CSV, with its newline (`{}` prints an `f64` so that it parses
/// back to the same bits).
fn result_line(r: &ScenarioResult) -> String {
    format!(
        "{},{},{},{},{},{},{},{},{}\n",
        r.scenario,
        r.reward,
        r.failed,
        r.failed_sustained,
        r.shed_mw,
        r.decision_s,
        r.decisions,
        r.adaptation_rollouts,
        // Empty: not recorded (a row carried over from a legacy file).
        r.unconverged_network_solutions
            .map_or(String::new(), |n| n.to_string())
    )
}

/// A row of either header's layout (a legacy row has no unconverged count).
fn parse_result(line: &str) -> Option<ScenarioResult> {
    let f: Vec<&str> = line.split(',').collect();
    let unconverged_network_solutions = match f.len() {
        8 => None,
        9 if f[8].is_empty() => None,
        9 => Some(f[8].parse().ok()?),
        _ => return None,
    };
    Some(ScenarioResult {
        scenario: f[0].to_string(),
        reward: f[1].parse().ok()?,
        failed: f[2].parse().ok()?,
        failed_sustained: f[3].parse().ok()?,
        shed_mw: f[4].parse().ok()?,
        decision_s: f[5].parse().ok()?,
        decisions: f[6].parse().ok()?,
        adaptation_rollouts: f[7].parse().ok()?,
        unconverged_network_solutions,
    })
}

fn write_results(path: &Path, rows: &[ScenarioResult]) -> Result<(), Failure> {
    let mut text = String::from(RESULT_HEADER);
    text.push('\n');
    for r in rows {
        text.push_str(&result_line(r));
    }
    // Written whole and renamed: an interrupted evaluation leaves no partial CSV behind.
    let tmp = path.with_extension("csv.tmp");
    std::fs::write(&tmp, text).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

fn read_results(path: &Path) -> Option<Vec<ScenarioResult>> {
    let text = std::fs::read_to_string(path).ok()?;
    let mut lines = text.lines();
    if !known_header(lines.next()?) {
        return None;
    }
    lines.map(parse_result).collect()
}

/// The scenarios an interrupted evaluation finished, from its progress file (`<name>.partial`):
/// only whole lines (a line cut by the interruption has no newline) of scenarios in `wanted`,
/// the first of any repeated one.
fn read_progress(path: &Path, wanted: &[FaultScenario]) -> BTreeMap<String, ScenarioResult> {
    let mut done = BTreeMap::new();
    let Ok(text) = std::fs::read_to_string(path) else {
        return done;
    };
    let mut lines = text.split_inclusive('\n');
    if !lines.next().map(str::trim_end).is_some_and(known_header) {
        return done;
    }
    for line in lines {
        let Some(line) = line.strip_suffix('\n') else {
            break;
        };
        if let Some(r) = parse_result(line) {
            if wanted.iter().any(|s| s.id == r.scenario) {
                done.entry(r.scenario.clone()).or_insert(r);
            }
        }
    }
    done
}

/// Appends finished scenarios to an evaluation's progress file, one whole line per write, so
/// that an interrupted evaluation (a 40-minute MPC run) resumes where it stopped.
struct Progress {
    file: std::sync::Mutex<std::fs::File>,
    path: PathBuf,
}

impl Progress {
    /// Opens `path` for appending, rewritten to hold `done` only (a torn last line or rows of
    /// other scenarios are dropped).
    fn open(path: &Path, done: &BTreeMap<String, ScenarioResult>) -> Result<Progress, Failure> {
        let mut text = String::from(RESULT_HEADER);
        text.push('\n');
        for r in done.values() {
            text.push_str(&result_line(r));
        }
        // Rewritten aside and renamed: a kill here keeps the rows already there.
        let tmp = path.with_extension("partial.tmp");
        std::fs::write(&tmp, text).with_context(|| format!("cannot write {}", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .with_context(|| format!("cannot open {}", path.display()))?;
        Ok(Progress {
            file: std::sync::Mutex::new(file),
            path: path.to_path_buf(),
        })
    }

    fn push(&self, r: &ScenarioResult) -> Result<(), Failure> {
        let mut f = self.file.lock().unwrap_or_else(|e| e.into_inner());
        f.write_all(result_line(r).as_bytes())
            .and_then(|()| f.flush())
            .with_context(|| format!("cannot write {}", self.path.display()))?;
        Ok(())
    }
}

/// Evaluates one controller on `scenarios` over `threads` environments (results in scenario
/// order whatever the threads do): a trained policy through `es_core::evaluation` (the one
/// evaluation `fidvr evaluate` and the coordinator use), a baseline judged the same way.
/// Each finished scenario is appended to the progress file `progress`; scenarios already
/// there are taken from it, not run again (every scenario's result depends on the scenario
/// alone, not on the thread or what ran before it, so a resumed evaluation gives the same
/// rows).
fn evaluate(
    config: &EnvConfig,
    subject: &Subject,
    scenarios: &[FaultScenario],
    threads: usize,
    budget: usize,
    progress: &Path,
) -> Result<Vec<ScenarioResult>, Failure> {
    let mut done = read_progress(progress, scenarios);
    if !done.is_empty() {
        eprintln!(
            "{}: {} of {} scenarios taken from {}",
            subject.file_name(),
            done.len(),
            scenarios.len(),
            progress.display()
        );
    }
    let log = Progress::open(progress, &done)?;
    let todo: Vec<(usize, &FaultScenario)> = scenarios
        .iter()
        .enumerate()
        .filter(|(_, sc)| !done.contains_key(&sc.id))
        .collect();
    let threads = threads.clamp(1, todo.len().max(1));
    let chunks: Vec<Vec<(usize, &FaultScenario)>> = (0..threads)
        .map(|t| {
            todo.iter()
                .enumerate()
                .filter(|(k, _)| k % threads == t)
                .map(|(_, &job)| job)
                .collect()
        })
        .collect();
    let log = &log;
    let outcomes: Vec<Result<Vec<(usize, ScenarioResult)>, Failure>> = std::thread::scope(|s| {
        let handles: Vec<_> = chunks
            .into_iter()
            .filter(|chunk| !chunk.is_empty())
            .map(|chunk| {
                s.spawn(move || -> Result<Vec<(usize, ScenarioResult)>, Failure> {
                    let mut env = build_env(config)?;
                    let info = env.info().clone();
                    let mut baseline = match subject {
                        Subject::Baseline(name) => Some(
                            Controller::baseline(name, &info, config)
                                .map_err(|e| Failure::Input(anyhow!(e)))?,
                        ),
                        Subject::Run { .. } => None,
                    };
                    chunk
                        .into_iter()
                        .map(|(i, sc)| {
                            let r = match (subject, &mut baseline) {
                                (Subject::Run { policy, .. }, _) => {
                                    learned_result(&mut env, &info, policy, sc, budget)?
                                }
                                (Subject::Baseline(_), Some(c)) => {
                                    baseline_result(&mut env, c, sc)?
                                }
                                (Subject::Baseline(_), None) => unreachable!("built above"),
                            };
                            log.push(&r)?;
                            Ok((i, r))
                        })
                        .collect()
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("an evaluation thread panicked"))
            .collect()
    });
    let mut all: Vec<(usize, ScenarioResult)> = Vec::with_capacity(scenarios.len());
    for o in outcomes {
        all.extend(o?);
    }
    for (i, sc) in scenarios.iter().enumerate() {
        if let Some(r) = done.remove(&sc.id) {
            all.push((i, r));
        }
    }
    all.sort_by_key(|(i, _)| *i);
    Ok(all.into_iter().map(|(_, r)| r).collect())
}

fn learned_result(
    env: &mut FidvrEnv,
    info: &EnvInfo,
    tp: &Arc<TrainedPolicy>,
    scenario: &FaultScenario,
    budget: usize,
) -> Result<ScenarioResult, Failure> {
    let e = es_core::evaluation::evaluate_scenario(env, info, tp, scenario, budget)
        .map_err(|e| Failure::Input(anyhow!("{}: {e}", scenario.id)))?;
    Ok(ScenarioResult {
        scenario: scenario.id.clone(),
        reward: e.outcome.reward,
        failed: e.outcome.failed,
        failed_sustained: e.outcome.failed_sustained.unwrap_or(e.outcome.failed),
        shed_mw: e.outcome.shed_mw,
        // Decision times come from the timed run of the hard scenario (`record`).
        decision_s: 0.0,
        decisions: 0,
        adaptation_rollouts: e.adaptation_rollouts as u32,
        unconverged_network_solutions: Some(e.outcome.unconverged_network_solutions),
    })
}

fn baseline_result(
    env: &mut FidvrEnv,
    controller: &mut Controller,
    scenario: &FaultScenario,
) -> Result<ScenarioResult, Failure> {
    env.set_full_length(true);
    let o = run_episode(env, controller, scenario)
        .map_err(|e| Failure::Computation(anyhow!("{}: {e}", scenario.id)))?;
    let mpc = controller.mpc_stats();
    Ok(ScenarioResult {
        scenario: scenario.id.clone(),
        reward: o.reward,
        failed: o.failed,
        failed_sustained: o.failed_sustained.unwrap_or(o.failed),
        shed_mw: o.shed_mw,
        // MPC reports its own solve time; the policies' decision times come from the timed
        // run of the hard scenario (`record`).
        decision_s: mpc.map_or(0.0, |m| m.solve_s),
        decisions: mpc.map_or(0, |m| m.decisions as u32),
        adaptation_rollouts: 0,
        unconverged_network_solutions: Some(o.unconverged_network_solutions),
    })
}

/// The scenario of the voltage figures: the one the most trained runs fail, ties broken by
/// the lowest mean reward over the runs (with no runs: the lowest mean over the baselines).
fn hard_scenario<'a>(
    cfg: &ExperimentConfig,
    results: &BTreeMap<String, Vec<ScenarioResult>>,
    scenarios: &'a [FaultScenario],
) -> &'a FaultScenario {
    let learned: Vec<&Vec<ScenarioResult>> = cfg
        .runs()
        .iter()
        .filter_map(|(m, s)| results.get(&format!("{}-seed-{s}", method_name(*m))))
        .collect();
    let pool: Vec<&Vec<ScenarioResult>> = if learned.is_empty() {
        results.values().collect()
    } else {
        learned
    };
    let score = |k: usize| {
        let failed = pool.iter().filter(|r| r[k].failed).count();
        let mean = pool.iter().map(|r| r[k].reward).sum::<f64>() / pool.len().max(1) as f64;
        (failed, -mean)
    };
    let best = (0..scenarios.len())
        .max_by(|&a, &b| {
            let (fa, ma) = score(a);
            let (fb, mb) = score(b);
            fa.cmp(&fb).then(ma.total_cmp(&mb))
        })
        .unwrap_or(0);
    &scenarios[best]
}

/// One controller on one scenario, step by step.
#[derive(Debug, Clone, Default)]
struct Trajectory {
    /// Time at the end of each control step, s.
    times: Vec<f64>,
    /// The observed voltages after each step.
    voltages: Vec<Vec<f64>>,
    /// Load remaining at the action buses, MW.
    remaining_mw: Vec<f64>,
    /// The trainable mask's voltage threshold in force at each decision (NaN: none).
    tam_threshold: Vec<f64>,
    /// Time of each decision, s.
    decision_s: Vec<f64>,
    reward: f64,
    failed: bool,
}

impl Trajectory {
    fn write_csv(&self, path: &Path) -> Result<(), Failure> {
        let n = self.voltages.first().map_or(0, Vec::len);
        let mut f = std::io::BufWriter::new(
            std::fs::File::create(path)
                .with_context(|| format!("cannot write {}", path.display()))?,
        );
        let mut header = String::from("time_s,remaining_mw,tam_threshold_pu,decision_s");
        for b in 0..n {
            header.push_str(&format!(",v{b}"));
        }
        writeln!(f, "{header}").context("cannot write a trajectory")?;
        // Voltages to 1e-5 pu and load to 1 kW: far finer than anything the figures or the
        // reward resolve, and a third of the size of shortest round-trip digits. Times to
        // 0.1 ms, for any control step.
        for k in 0..self.times.len() {
            write!(
                f,
                "{:.4},{:.3},{:.5},{:.3e}",
                self.times[k], self.remaining_mw[k], self.tam_threshold[k], self.decision_s[k]
            )
            .context("cannot write a trajectory")?;
            for v in &self.voltages[k] {
                write!(f, ",{v:.5}").context("cannot write a trajectory")?;
            }
            writeln!(f).context("cannot write a trajectory")?;
        }
        f.flush().context("cannot write a trajectory")?;
        Ok(())
    }
}

/// Runs `subject` on `scenario` for the whole 10 s, recording what the figures show and
/// timing every decision (the episode loop of `fidvr simulate` and `fidvr evaluate`). A
/// trained policy gets the latent its evaluation gets; the trainable mask's criterion is
/// read back by replaying the policy on the recorded observations (a policy's decisions
/// depend on nothing else).
fn record(
    config: &EnvConfig,
    subject: &Subject,
    scenario: &FaultScenario,
    budget: usize,
) -> Result<Trajectory, Failure> {
    let mut env = build_env(config)?;
    let info = env.info().clone();
    let n_v = info.observed_buses.len();
    let t_clear = scenario.fault_start_s + scenario.fault_duration_s;
    let learned = match subject {
        Subject::Run { policy, .. } => {
            let (latent, _) =
                es_core::evaluation::latent_for(&mut env, &info, policy, scenario, budget)
                    .map_err(|e| Failure::Input(anyhow!("{}: {e}", scenario.id)))?;
            Some(
                es_core::evaluation::LearnedPolicy::new(Arc::clone(policy), &info, latent)
                    .map_err(|e| Failure::Input(anyhow!(e)))?,
            )
        }
        Subject::Baseline(_) => None,
    };
    let mut controller = match (subject, &learned) {
        (_, Some(l)) => Controller::Policy(Box::new(l.clone())),
        (Subject::Baseline(name), None) => {
            Controller::baseline(name, &info, config).map_err(|e| Failure::Input(anyhow!(e)))?
        }
        (Subject::Run { .. }, None) => unreachable!("a run has its policy"),
    };
    env.set_full_length(true);
    let mut t = Trajectory::default();
    let mut step_obs = Vec::new();
    let (outcome, rec) = record_episode(&mut env, &mut controller, scenario, |st| {
        t.times.push(st.info.time_s);
        t.voltages.push(st.obs[..n_v].to_vec());
        t.remaining_mw.push(st.info.remaining_load_mw);
        step_obs.push(st.obs.clone());
    })
    .map_err(|e| Failure::Computation(anyhow!("{}: {e}", scenario.id)))?;
    t.decision_s = rec.steps.iter().map(|s| s.decision_s).collect();
    t.reward = outcome.reward;
    t.failed = outcome.failed;
    // The criterion in force at each decision: replay the policy on the observations it saw
    // (the first is the reset's, the others those the steps returned).
    t.tam_threshold = vec![f64::NAN; rec.steps.len()];
    if let Some(mut l) = learned.filter(|l| l.mask() == es_core::mask::MaskKind::Trainable) {
        env.set_full_length(true);
        let obs0 = sim_core::env::Environment::reset(&mut env, scenario)
            .map_err(|e| Failure::Input(anyhow!(e)))?;
        l.reset(scenario);
        let mut action = vec![0.0; info.action_size];
        for (k, step) in rec.steps.iter().enumerate() {
            let obs = if k == 0 { &obs0 } else { &step_obs[k - 1] };
            l.act_at(step.start_s, obs, &mut action);
            t.tam_threshold[k] = es_core::mask::level(
                es_core::mask::MaskKind::Trainable,
                l.criteria(),
                step.start_s - t_clear,
            )
            .unwrap_or(f64::NAN);
        }
    }
    Ok(t)
}

/// Everything the report is made of.
struct Report<'a> {
    cfg: &'a ExperimentConfig,
    config_path: &'a Path,
    out: &'a Path,
    results: &'a BTreeMap<String, Vec<ScenarioResult>>,
    train_wall: &'a BTreeMap<String, f64>,
    trajectories: &'a [(Subject, Trajectory)],
    hard: &'a FaultScenario,
    env_config: &'a EnvConfig,
}

/// A method's per-seed training curves from the runs' `metrics.jsonl`.
fn curves(out: &Path, method: TrainMethod, seeds: &[u64]) -> Vec<(u64, Vec<TrainingPoint>)> {
    seeds
        .iter()
        .map(|&s| {
            let text = std::fs::read_to_string(run_dir(out, method, s).join("metrics.jsonl"))
                .unwrap_or_default();
            (s, TrainingPoint::read_jsonl(&text))
        })
        .collect()
}

/// The last episode count a run's metrics report.
fn episodes(points: &Path) -> Option<u64> {
    let text = std::fs::read_to_string(points).ok()?;
    text.lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|m| m["episodes"].as_u64())
        .next_back()
}

/// One controller's part of the report's "approximate" line: over its runs, the scenarios per
/// run whose episode had network solutions short of the tolerance, and how many such
/// solutions there were in all. A run whose rows lack the count (written before it was kept)
/// is left out and said to be; `None` when no run has it.
fn approximate_summary(name: &str, runs: &[&Vec<ScenarioResult>]) -> Option<String> {
    // (scenarios with any, solutions) of each run whose every row has the count.
    let counts: Vec<(usize, usize)> = runs
        .iter()
        .filter_map(|rows| {
            rows.iter().try_fold((0, 0), |(with, total), r| {
                let n = r.unconverged_network_solutions?;
                Some((with + usize::from(n > 0), total + n))
            })
        })
        .collect();
    let total: usize = counts.iter().map(|&(_, t)| t).sum();
    let mut part = match counts.len() {
        0 => return None,
        1 => format!("{name} {} ({total} solutions", counts[0].0),
        k => {
            let with: Vec<f64> = counts.iter().map(|&(w, _)| w as f64).collect();
            let spread = es_core::experiment::Spread::of(&with);
            format!(
                "{name} {} ({total} solutions over {k} runs",
                fmt_spread(&spread, 1)
            )
        }
    };
    if counts.len() < runs.len() {
        part.push_str(&format!(
            "; {} of its {} runs written before the count was kept",
            runs.len() - counts.len(),
            runs.len()
        ));
    }
    part.push(')');
    Some(part)
}

fn fmt_spread(s: &es_core::experiment::Spread, digits: usize) -> String {
    if s.std == 0.0 {
        format!("{:.*}", digits, s.mean)
    } else {
        format!("{:.*} ± {:.*}", digits, s.mean, digits, s.std)
    }
}

fn commit() -> String {
    std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".into())
}

impl Report<'_> {
    /// The per-scenario results of a method's evaluated seeds, in seed order.
    fn method_runs(&self, m: TrainMethod) -> Vec<Vec<ScenarioResult>> {
        self.cfg
            .seeds
            .iter()
            .filter_map(|s| self.results.get(&format!("{}-seed-{s}", method_name(m))))
            .cloned()
            .collect()
    }

    /// The Table II rows: each method over its seeds, then each baseline.
    fn table_rows(&self) -> Vec<TableRow> {
        let mut rows = Vec::new();
        for &m in &self.cfg.methods {
            rows.push(summarize(&method_name(m), &self.method_runs(m)));
        }
        for b in &self.cfg.baselines {
            if let Some(r) = self.results.get(b) {
                rows.push(summarize(b, std::slice::from_ref(r)));
            }
        }
        rows
    }

    /// Decision time per control step on the hard scenario, by controller name (methods: the
    /// first seed's run).
    fn decision_times(&self) -> BTreeMap<String, f64> {
        self.trajectories
            .iter()
            .map(|(s, t)| {
                let name = match s {
                    Subject::Run { method, .. } => method_name(*method),
                    Subject::Baseline(b) => b.clone(),
                };
                let per_step = t.decision_s.iter().sum::<f64>() / t.decision_s.len().max(1) as f64;
                (name, per_step)
            })
            .collect()
    }

    /// The paper's ranking step by step, as it came out here (`ranking.csv` beside it).
    fn ranking_section(&self, rows: &[TableRow]) -> Result<String, Failure> {
        let steps = es_core::experiment::paper_ranking(rows);
        if steps.is_empty() {
            return Ok(String::new());
        }
        let mut md = String::from(
            "\n### The paper's ranking, step by step\n\nEach line compares a controller with the next one up in the paper's order (ARS < guided ES < guided meta ES < + fixed mask < + TAM, MPC last). \"Spread\": the two rewards' standard deviations over seeds, added; a difference within it is a tie.\n\n| paper: lower | paper: higher | reward gain here | spread | failures saved here | verdict |\n|---|---|---|---|---|---|\n",
        );
        for s in &steps {
            md.push_str(&format!(
                "| {} | {} | {:+.0} | {:.0} | {:+.1} | {} |\n",
                s.lower,
                s.higher,
                s.reward_gain,
                s.spread,
                s.failures_saved,
                match s.verdict {
                    Verdict::Agrees => "as in the paper",
                    Verdict::Tie => "tie (within the spread)",
                    Verdict::Reversed => "reversed",
                }
            ));
        }
        let mut csv = String::from("lower,higher,reward_gain,spread,failures_saved,verdict\n");
        for s in &steps {
            let verdict = match s.verdict {
                Verdict::Agrees => "agrees",
                Verdict::Tie => "tie",
                Verdict::Reversed => "reversed",
            };
            csv.push_str(&format!(
                "{},{},{},{},{},{verdict}\n",
                s.lower, s.higher, s.reward_gain, s.spread, s.failures_saved
            ));
        }
        std::fs::write(self.out.join("ranking.csv"), csv).context("cannot write ranking.csv")?;
        Ok(md)
    }

    /// Where the results are approximate: scenarios whose episode had network solutions
    /// short of the tolerance (near voltage collapse; README, step-size study), per
    /// controller, over its runs.
    fn approximate_section(&self) -> String {
        let mut parts = Vec::new();
        let mut unknown = Vec::new();
        let mut add =
            |name: String, runs: &[&Vec<ScenarioResult>]| match approximate_summary(&name, runs) {
                Some(part) => parts.push(part),
                None => unknown.push(name),
            };
        for &m in &self.cfg.methods {
            let seeds = self.method_runs(m);
            if !seeds.is_empty() {
                add(method_name(m), &seeds.iter().collect::<Vec<_>>());
            }
        }
        for b in &self.cfg.baselines {
            if let Some(r) = self.results.get(b) {
                add(b.clone(), &[r]);
            }
        }
        let n = self.results.values().map(Vec::len).max().unwrap_or(0);
        let mut md = format!(
            "\n### Where the simulation is approximate\n\nOf the {n} {} scenarios, those per run whose episode had network solutions that stopped short of the tolerance (near voltage collapse a stalling motor can leave the network iteration no fixed point; the last iterate is used, unpenalized; see the README's step-size study):",
            self.cfg.test_set
        );
        if parts.is_empty() {
            md.push_str(" -");
        } else {
            md.push(' ');
            md.push_str(&parts.join("; "));
        }
        md.push_str(".\n");
        if !unknown.is_empty() {
            md.push_str(&format!(
                "Not recorded for {} (results written before the count was kept).\n",
                unknown.join(", ")
            ));
        }
        md
    }

    /// How hard the test scenarios are across every controller.
    fn difficulty_section(&self) -> String {
        let mut runs: BTreeMap<String, Vec<Vec<ScenarioResult>>> = BTreeMap::new();
        for &m in &self.cfg.methods {
            let seeds = self.method_runs(m);
            if !seeds.is_empty() {
                runs.insert(method_name(m), seeds);
            }
        }
        let baselines: BTreeMap<String, Vec<ScenarioResult>> = self
            .cfg
            .baselines
            .iter()
            .filter_map(|b| self.results.get(b).map(|r| (b.clone(), r.clone())))
            .collect();
        let d = es_core::experiment::difficulty(&runs, &baselines);
        let saved: Vec<String> = d
            .every_run_fails_but_saved_by
            .iter()
            .map(|(b, n)| format!("{b} {n}"))
            .collect();
        let mut md = format!(
            "\n### How hard the test scenarios are\n\nOf the {} test scenarios (reference rule): {} fail under every trained run and every baseline (nothing here saves them); {} fail under every trained run, and of those the baselines save: {}; {} are saved by every controller.\n\nSeed agreement (scenarios failed by every seed / by at least one):",
            d.scenarios,
            d.failed_by_all,
            d.failed_by_every_run,
            if saved.is_empty() {
                "-".to_string()
            } else {
                saved.join(", ")
            },
            d.saved_by_all
        );
        for &m in &self.cfg.methods {
            if let Some((every, any)) = d.seed_agreement.get(&method_name(m)) {
                md.push_str(&format!(" {} {every} / {any};", method_name(m)));
            }
        }
        md.pop();
        md.push_str(".\n");
        md
    }

    fn write(&self) -> Result<(), Failure> {
        let figures = self.out.join("figures");
        std::fs::create_dir_all(&figures).context("cannot create figures/")?;
        let rows = self.table_rows();
        let times = self.decision_times();
        let paper2: BTreeMap<&str, (f64, u32)> = PAPER_TABLE_II
            .iter()
            .map(|&(n, r, f)| (n, (r, f)))
            .collect();
        let paper3: BTreeMap<&str, f64> = PAPER_TABLE_III.iter().copied().collect();

        // Table II.
        let mut t2 = String::from(
            "controller,runs,mean_test_reward,reward_std,reward_min,reward_max,failed_mean,failed_std,failed_min,failed_max,failed_sustained_mean,failed_sustained_std,paper_reward,paper_failed\n",
        );
        let mut md2 = String::from(
            "| controller | runs | average test reward | failed (reference rule) | failed (sustained) | paper: reward | paper: failed |\n|---|---|---|---|---|---|---|\n",
        );
        for r in &rows {
            let (pr, pf) = paper2
                .get(r.name.as_str())
                .map_or((String::new(), String::new()), |(a, b)| {
                    (format!("{a:.3e}"), b.to_string())
                });
            t2.push_str(&format!(
                "{},{},{},{},{},{},{},{},{},{},{},{},{pr},{pf}\n",
                r.name,
                r.runs,
                r.reward.mean,
                r.reward.std,
                r.reward.min,
                r.reward.max,
                r.failed.mean,
                r.failed.std,
                r.failed.min,
                r.failed.max,
                r.failed_sustained.mean,
                r.failed_sustained.std
            ));
            md2.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {} |\n",
                r.name,
                r.runs,
                fmt_spread(&r.reward, 0),
                fmt_spread(&r.failed, 1),
                fmt_spread(&r.failed_sustained, 1),
                if pr.is_empty() { "-".into() } else { pr },
                if pf.is_empty() { "-".into() } else { pf }
            ));
        }
        std::fs::write(self.out.join("table2.csv"), t2).context("cannot write table2.csv")?;

        // Table III.
        let mut t3 = String::from(
            "controller,decision_s_per_step,decision_s_per_100_steps,paper_s_per_100_steps,training_wall_s_mean,episodes_mean,adaptation_rollouts_per_scenario\n",
        );
        let mut md3 = String::from(
            "| controller | decision per control step | 100 steps | paper: 100 steps | training wall time | training episodes | test adaptation rollouts per scenario |\n|---|---|---|---|---|---|---|\n",
        );
        for r in &rows {
            let per_step = times.get(&r.name).copied().unwrap_or(f64::NAN);
            let (wall, eps) = match self.cfg.methods.iter().find(|m| method_name(**m) == r.name) {
                Some(&m) => {
                    let walls: Vec<f64> = self
                        .cfg
                        .seeds
                        .iter()
                        .filter_map(|s| self.train_wall.get(&format!("{}-seed-{s}", r.name)))
                        .copied()
                        .collect();
                    let eps: Vec<f64> = self
                        .cfg
                        .seeds
                        .iter()
                        .filter_map(|&s| episodes(&run_dir(self.out, m, s).join("metrics.jsonl")))
                        .map(|e| e as f64)
                        .collect();
                    (
                        walls.iter().sum::<f64>() / walls.len().max(1) as f64,
                        eps.iter().sum::<f64>() / eps.len().max(1) as f64,
                    )
                }
                None => (f64::NAN, f64::NAN),
            };
            let paper = paper3.get(r.name.as_str()).copied();
            t3.push_str(&format!(
                "{},{per_step},{},{},{wall},{eps},{}\n",
                r.name,
                per_step * 100.0,
                paper.map_or(String::new(), |p| p.to_string()),
                r.adaptation_rollouts
            ));
            md3.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {:.1} |\n",
                r.name,
                fmt_time(per_step),
                fmt_time(per_step * 100.0),
                paper.map_or("-".into(), |p| format!("{p} s")),
                if wall.is_finite() {
                    format!("{wall:.0} s")
                } else {
                    "-".into()
                },
                if eps.is_finite() {
                    format!("{eps:.0}")
                } else {
                    "-".into()
                },
                r.adaptation_rollouts
            ));
        }
        std::fs::write(self.out.join("table3.csv"), t3).context("cannot write table3.csv")?;

        // Training curves: the policy's reward on the training scenarios, mean and band
        // (smallest to largest) over seeds.
        let mut curve_csv = String::from("method,seed,iteration,eval_reward,eval_failed\n");
        let mut reward_series = Vec::new();
        let mut failed_series = Vec::new();
        for &m in &self.cfg.methods {
            let runs = curves(self.out, m, &self.cfg.seeds);
            let mut by_it: BTreeMap<u64, (Vec<f64>, Vec<f64>)> = BTreeMap::new();
            for (seed, pts) in &runs {
                for p in pts {
                    if let (Some(r), Some(f)) = (p.eval_reward, p.eval_failed) {
                        curve_csv.push_str(&format!(
                            "{},{seed},{},{r},{f}\n",
                            method_name(m),
                            p.iteration
                        ));
                        let e = by_it.entry(p.iteration).or_default();
                        e.0.push(r);
                        e.1.push(f as f64);
                    }
                }
            }
            type Line = Vec<(f64, f64)>;
            type Band = Vec<(f64, f64, f64)>;
            let line = |k: usize| -> (Line, Band) {
                by_it
                    .iter()
                    .map(|(&it, v)| {
                        let xs = if k == 0 { &v.0 } else { &v.1 };
                        let s = es_core::experiment::Spread::of(xs);
                        ((it as f64, s.mean), (it as f64, s.min, s.max))
                    })
                    .unzip()
            };
            let (pts, band) = line(0);
            reward_series.push(Series {
                name: method_name(m),
                points: pts,
                band,
                ..Default::default()
            });
            let (pts, band) = line(1);
            failed_series.push(Series {
                name: method_name(m),
                points: pts,
                band,
                ..Default::default()
            });
        }
        std::fs::write(self.out.join("training-curves.csv"), curve_csv)
            .context("cannot write training-curves.csv")?;
        let seeds = self.cfg.seeds.len();
        plot_series(
            &figures.join("training-reward.png"),
            &format!(
                "Policy reward on the 36 training scenarios (mean and range over {seeds} seeds)"
            ),
            "iteration",
            "mean reward",
            &reward_series,
        )?;
        plot_series(
            &figures.join("training-failed.png"),
            &format!("Failed training scenarios (mean and range over {seeds} seeds)"),
            "iteration",
            "failed scenarios",
            &failed_series,
        )?;

        // Test reward per scenario (methods: mean over seeds).
        let names: Vec<String> = rows.iter().map(|r| r.name.clone()).collect();
        let per_scenario: Vec<(String, Vec<f64>)> = names
            .iter()
            .map(|name| {
                let lists: Vec<&Vec<ScenarioResult>> = if self.results.contains_key(name) {
                    vec![&self.results[name]]
                } else {
                    self.cfg
                        .seeds
                        .iter()
                        .filter_map(|s| self.results.get(&format!("{name}-seed-{s}")))
                        .collect()
                };
                let n = lists.first().map_or(0, |l| l.len());
                let mean = (0..n)
                    .map(|k| lists.iter().map(|l| l[k].reward).sum::<f64>() / lists.len() as f64)
                    .collect();
                (name.clone(), mean)
            })
            .collect();
        let ids: Vec<String> = self
            .results
            .values()
            .next()
            .map(|r| r.iter().map(|x| x.scenario.clone()).collect())
            .unwrap_or_default();
        let mut test_csv = String::from("scenario");
        for n in &names {
            test_csv.push_str(&format!(",{n}"));
        }
        test_csv.push('\n');
        for (k, id) in ids.iter().enumerate() {
            test_csv.push_str(id);
            for (_, v) in &per_scenario {
                test_csv.push_str(&format!(",{}", v.get(k).copied().unwrap_or(f64::NAN)));
            }
            test_csv.push('\n');
        }
        std::fs::write(self.out.join("test-rewards.csv"), test_csv)
            .context("cannot write test-rewards.csv")?;
        let series: Vec<Series> = per_scenario
            .iter()
            .map(|(n, v)| Series {
                name: n.clone(),
                points: v.iter().enumerate().map(|(k, &r)| (k as f64, r)).collect(),
                markers: true,
                ..Default::default()
            })
            .collect();
        plot_series(
            &figures.join("test-rewards.png"),
            &format!(
                "Reward on each of the {} test scenarios (methods: mean over seeds)",
                ids.len()
            ),
            "test scenario (operating point by operating point)",
            "reward",
            &series,
        )?;

        // The hard scenario.
        let label = |s: &Subject| match s {
            Subject::Run { method, seed, .. } => format!("{} (seed {seed})", method_name(*method)),
            Subject::Baseline(b) => b.clone(),
        };
        let panels: Vec<VoltagePanel> = self
            .trajectories
            .iter()
            .map(|(s, t)| VoltagePanel {
                title: format!(
                    "{}: reward {:.0}{}",
                    label(s),
                    t.reward,
                    if t.failed { ", failed" } else { "" }
                ),
                times: t.times.clone(),
                voltages: t.voltages.clone(),
            })
            .collect();
        let t_clear = self.hard.fault_start_s + self.hard.fault_duration_s;
        let envelope = Envelope::from_reward(t_clear, &self.env_config.reward);
        let safe_id = self.hard.id.replace('/', "-");
        plot_voltage_panels(
            &figures.join(format!("voltages-{safe_id}.png")),
            &format!(
                "Observed bus voltages, {} (dashed: the recovery envelope)",
                self.hard.id
            ),
            &panels,
            Some(&envelope),
        )?;
        let remaining: Vec<Series> = self
            .trajectories
            .iter()
            .map(|(s, t)| Series {
                name: label(s),
                points: t
                    .times
                    .iter()
                    .copied()
                    .zip(t.remaining_mw.iter().copied())
                    .collect(),
                ..Default::default()
            })
            .collect();
        plot_series(
            &figures.join("remaining-load.png"),
            &format!("Load remaining at the 46 action buses, {}", self.hard.id),
            "time (s)",
            "remaining load (MW)",
            &remaining,
        )?;
        let mut criterion: Vec<Series> = self
            .trajectories
            .iter()
            .filter(|(_, t)| t.tam_threshold.iter().any(|v| v.is_finite()))
            .map(|(s, t)| Series {
                name: format!("{}: learned criterion", label(s)),
                points: t
                    .decision_s
                    .iter()
                    .enumerate()
                    .map(|(k, _)| (k as f64 * 0.1, t.tam_threshold[k]))
                    .collect(),
                ..Default::default()
            })
            .collect();
        let fixed: Vec<(f64, f64)> = (0..100)
            .map(|k| k as f64 * 0.1)
            .map(|t| {
                (
                    t,
                    es_core::mask::level(es_core::mask::MaskKind::Fixed, &[], t - t_clear)
                        .unwrap_or(f64::NAN),
                )
            })
            .collect();
        criterion.push(Series {
            name: "fixed criterion".into(),
            points: fixed,
            dashed: true,
            ..Default::default()
        });
        plot_series(
            &figures.join("mask-criterion.png"),
            &format!(
                "Voltage criterion of the action mask at each decision, {} (shedding allowed below it)",
                self.hard.id
            ),
            "time (s)",
            "criterion (pu)",
            &criterion,
        )?;

        // report.md
        let mut md = format!(
            "# {}\n\n{}\n\nCommand: `fidvr experiment --config {}`; commit `{}`; environment `{}`; \
             evaluation on the {} set; test-time adaptation budget {} rollouts per unseen scenario \
             (meta methods).\n\n",
            self.cfg.name,
            self.cfg.description.trim(),
            self.config_path.display(),
            commit(),
            self.cfg.environment,
            self.cfg.test_set,
            self.cfg.adaptation_budget
        );
        md.push_str("## Table II: test results\n\nMean ± sample standard deviation over seeds (baselines: one run). \"Reference rule\": a voltage below 0.9 pu 5 s after clearing (what training optimizes); \"sustained\": below 0.9 pu at any control step from 5 s after clearing to the end of the 10 s. The paper counts a case as failed when its reward is below -10^4.\n\n");
        md.push_str(&md2);
        md.push_str(&self.ranking_section(&rows)?);
        md.push_str(&self.difficulty_section());
        md.push_str(&self.approximate_section());
        md.push_str("\n## Table III: computation time\n\nDecision time per control step on the hard scenario below (100 steps of 0.1 s; the paper's column is its total for 100 steps), training wall time per run (mean over seeds) and the episodes each run simulated.\n\n");
        md.push_str(&md3);
        md.push_str(&format!(
            "\n## Figures\n\n- `figures/training-reward.png`, `figures/training-failed.png`: the policy's reward and failed scenarios on the training set against the iteration (`training-curves.csv`).\n- `figures/test-rewards.png`: the reward on every test scenario (`test-rewards.csv`).\n- `figures/voltages-{safe_id}.png`: the observed voltages of the hard scenario {} (the one the most trained runs fail) under each controller; `figures/remaining-load.png`: the load left over time; `figures/mask-criterion.png`: the trainable mask's criterion against the fixed one (`trajectories/*.csv`).\n- Per-scenario results of every run and baseline: `eval/*.csv`; training outputs: `runs/<method>/seed-<s>/`.\n",
            self.hard.id
        ));
        std::fs::write(self.out.join("report.md"), md).context("cannot write report.md")?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_approximate_line_counts_recorded_runs_and_names_the_others() {
        let row = |n: Option<usize>| ScenarioResult {
            scenario: "s".into(),
            reward: -1.0,
            failed: false,
            failed_sustained: false,
            shed_mw: 0.0,
            decision_s: 0.0,
            decisions: 1,
            adaptation_rollouts: 0,
            unconverged_network_solutions: n,
        };
        // Three seeds: two recorded (2 and 4 scenarios with any, 3 + 10 solutions), one in the
        // old layout; a run with one row missing its count counts as not recorded.
        let a = vec![row(Some(1)), row(Some(2)), row(Some(0))];
        let b = vec![row(Some(4)), row(Some(3)), row(Some(2)), row(Some(1))];
        let old = vec![row(None), row(None)];
        let torn = vec![row(Some(5)), row(None)];
        assert_eq!(
            approximate_summary("ars", &[&a, &b, &old]).as_deref(),
            Some("ars 3.0 ± 1.4 (13 solutions over 2 runs; 1 of its 3 runs written before the count was kept)")
        );
        assert_eq!(
            approximate_summary("ars", &[&a, &torn]).as_deref(),
            Some("ars 2 (3 solutions; 1 of its 2 runs written before the count was kept)")
        );
        assert_eq!(
            approximate_summary("mpc", &[&b]).as_deref(),
            Some("mpc 4 (10 solutions)")
        );
        assert_eq!(approximate_summary("none", &[&old, &torn]), None);
    }

    #[test]
    fn a_resumed_runs_training_time_is_the_sum_of_its_segments() {
        let dir = std::env::temp_dir().join(format!("fidvr-wall-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let line = |i: u64, w: f64| format!("{{\"iteration\":{i},\"wall_s\":{w}}}\n");
        // 0..=20 in one process (20 s at iteration 20), then resumed from 20 in another.
        let text = [line(0, 1.0), line(10, 11.0), line(20, 20.5)].concat()
            + &[line(21, 2.0), line(30, 9.5)].concat();
        std::fs::write(dir.join("metrics.jsonl"), text).unwrap();
        assert_eq!(training_wall(&dir), Some(30.0));
        std::fs::write(dir.join("metrics.jsonl"), line(5, 4.0)).unwrap();
        assert_eq!(training_wall(&dir), Some(4.0));
        std::fs::remove_file(dir.join("metrics.jsonl")).unwrap();
        assert_eq!(training_wall(&dir), None);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn an_experiment_directory_is_bound_to_its_environment() {
        let dir = std::env::temp_dir().join(format!("fidvr-exp-env-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        std::fs::create_dir_all(&dir).unwrap();
        let rlgc = load_config(Some("rlgc")).unwrap();
        let info = FidvrEnv::new(&rlgc).unwrap().info().clone();
        // The first claim records it, a second on the same environment passes.
        claim_environment(&dir, &info).unwrap();
        assert!(dir.join("environment.json").is_file());
        claim_environment(&dir, &info).unwrap();
        // Another integration step under the same name is refused, by field.
        let mut coarse = rlgc.clone();
        coarse.steps_per_second = 120;
        let mut other = info.clone();
        other.settings = coarse.episode_settings();
        let Err(Failure::Input(e)) = claim_environment(&dir, &other) else {
            panic!("another environment must be refused as bad input");
        };
        let shown = format!("{e:#}");
        assert!(
            shown.contains("steps_per_second: 240 and 120") && shown.contains("--force"),
            "{shown}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_resumption_ignores_comments_and_the_description_but_not_a_setting() {
        let preset = include_str!("../../configs/experiments/two-core.toml");
        let same = |a: &str, b: &str| {
            same_experiment(
                &ExperimentConfig::from_toml(a, "a").unwrap(),
                &ExperimentConfig::from_toml(b, "b").unwrap(),
            )
        };
        assert!(same(preset, preset));
        let reworded = format!(
            "# a new comment\n{}",
            preset.replace("About 1 %", "Roughly 1 %")
        );
        assert!(reworded.contains("Roughly 1 %"));
        assert!(same(preset, &reworded));
        let relaid = preset.replace("seeds = [1, 2, 3]", "seeds = [\n  1,\n  2,\n  3,\n]");
        assert_ne!(relaid, preset);
        assert!(same(preset, &relaid));
        let other_sigma = preset.replace("sigma = 0.1", "sigma = 0.2");
        assert_ne!(other_sigma, preset);
        assert!(!same(preset, &other_sigma));
        let fewer_seeds = preset.replace("seeds = [1, 2, 3]", "seeds = [1, 2]");
        assert_ne!(fewer_seeds, preset);
        assert!(!same(preset, &fewer_seeds));
    }

    #[test]
    fn result_rows_of_both_layouts_parse_and_others_do_not() {
        let old = "test/pf1/bus3,-12.5,true,false,40.5,0,0,24";
        let r = parse_result(old).unwrap();
        assert_eq!(
            (r.scenario.as_str(), r.reward, r.adaptation_rollouts),
            ("test/pf1/bus3", -12.5, 24)
        );
        assert_eq!(r.unconverged_network_solutions, None);
        assert_eq!(
            parse_result(&format!("{old},")).unwrap(),
            r,
            "empty ninth field"
        );
        let new = parse_result(&format!("{old},7")).unwrap();
        assert_eq!(new.unconverged_network_solutions, Some(7));
        // Written and read back, in either case.
        for row in [&r, &new] {
            let line = result_line(row);
            assert_eq!(&parse_result(line.trim_end()).unwrap(), row);
        }
        for bad in [
            format!("{old},7,8"),
            format!("{old},x"),
            "a,b".to_string(),
            old.replace("true", "yes"),
        ] {
            assert!(parse_result(&bad).is_none(), "{bad}");
        }
        assert!(known_header(RESULT_HEADER) && known_header(LEGACY_RESULT_HEADER));
        assert!(!known_header("scenario,reward"));
    }

    #[test]
    fn a_progress_file_in_the_old_layout_is_resumed_and_rewritten_in_the_new() {
        let dir = std::env::temp_dir().join(format!("fidvr-legacy-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        std::fs::create_dir_all(&dir).unwrap();
        let scenarios: Vec<FaultScenario> = ScenarioSet::Test.scenarios()[..3].to_vec();
        let row = |k: usize| format!("{},-{k}00.5,false,false,1{k}.5,0,0,0", scenarios[k].id);
        // Two whole old-layout rows and a torn third.
        let path = dir.join("old.partial");
        let torn = row(2);
        let text = format!(
            "{LEGACY_RESULT_HEADER}\n{}\n{}\n{}",
            row(0),
            row(1),
            &torn[..torn.len() - 4]
        );
        std::fs::write(&path, text).unwrap();
        let done = read_progress(&path, &scenarios);
        assert_eq!(done.len(), 2);
        assert!(done
            .values()
            .all(|r| r.unconverged_network_solutions.is_none()));
        // Opened to go on, it is rewritten under the new header, the unknown counts empty,
        // and reads back the same.
        let progress = Progress::open(&path, &done).unwrap();
        let mut third = parse_result(&row(2)).unwrap();
        third.unconverged_network_solutions = Some(3);
        progress.push(&third).unwrap();
        drop(progress);
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.starts_with(&format!("{RESULT_HEADER}\n")), "{text}");
        assert_eq!(
            text.lines().filter(|l| l.ends_with(",0,0,0,")).count(),
            2,
            "{text}"
        );
        let again = read_progress(&path, &scenarios);
        assert_eq!(again.len(), 3);
        assert_eq!(
            again[&scenarios[2].id].unconverged_network_solutions,
            Some(3)
        );
        assert_eq!(again[&scenarios[0].id], done[&scenarios[0].id]);
        // A whole CSV mixing both kinds of row is read as it is.
        let rows: Vec<ScenarioResult> = again.values().cloned().collect();
        let csv = dir.join("mixed.csv");
        write_results(&csv, &rows).unwrap();
        assert_eq!(read_results(&csv).unwrap(), rows);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn an_interrupted_evaluation_resumes_from_its_progress_file_with_the_same_rows() {
        let dir = std::env::temp_dir().join(format!("fidvr-progress-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        std::fs::create_dir_all(&dir).unwrap();
        let config = load_config(Some("rlgc")).unwrap();
        let scenarios: Vec<FaultScenario> = ScenarioSet::Test.scenarios()[..5].to_vec();
        let subject = Subject::Baseline("threshold".into());
        let fresh_path = dir.join("fresh.partial");
        let fresh = evaluate(&config, &subject, &scenarios, 2, 0, &fresh_path).unwrap();
        assert_eq!(fresh.len(), 5);
        // Every finished scenario reached the progress file, in whichever order.
        assert_eq!(read_progress(&fresh_path, &scenarios).len(), 5);

        // Interrupted after two scenarios, the second line cut short, plus a row of a
        // scenario that is not in the set and a repeated row.
        let path = dir.join("resumed.partial");
        let mut stranger = fresh[0].clone();
        stranger.scenario = "not/a/scenario".into();
        let torn = result_line(&fresh[3]);
        let text = format!(
            "{RESULT_HEADER}\n{}{}{}{}",
            result_line(&fresh[1]),
            result_line(&stranger),
            result_line(&fresh[1]),
            &torn[..torn.len() - 3]
        );
        std::fs::write(&path, text).unwrap();
        let done = read_progress(&path, &scenarios);
        assert_eq!(done.keys().collect::<Vec<_>>(), vec![&fresh[1].scenario]);
        let resumed = evaluate(&config, &subject, &scenarios, 2, 0, &path).unwrap();
        let key = |r: &ScenarioResult| (r.scenario.clone(), r.reward.to_bits(), r.failed);
        assert_eq!(
            resumed.iter().map(key).collect::<Vec<_>>(),
            fresh.iter().map(key).collect::<Vec<_>>()
        );
        // The resumed file holds each scenario once.
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().count(), 1 + 5);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
