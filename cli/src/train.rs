//! `fidvr train`: the local trainer (in-process, all local cores) on the FIDVR environment.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{anyhow, Context};
use es_core::train::{Checkpoint, TrainConfig, Trainer};
use sim_core::env::{Environment, FidvrEnv};
use sim_core::scenario::ScenarioSet;

use crate::episode::load_config;
use crate::Failure;

/// Arguments of `fidvr train`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Training config (TOML): `configs/train/<method>.toml`.
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    /// Output directory: metrics.jsonl, checkpoint.json, policy.json.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// The environment config: rlgc (default), paper, or a TOML file.
    #[arg(long, value_name = "NAME|FILE")]
    env_config: Option<String>,
    /// A small run that finishes in minutes on two cores (fewer directions, scenarios,
    /// iterations), for trying things out.
    #[arg(long)]
    quick: bool,
    /// Continue from DIR/checkpoint.json.
    #[arg(long)]
    resume: bool,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
    /// Override the config's iteration count.
    #[arg(long, value_name = "N")]
    iterations: Option<u64>,
}

/// The `--quick` preset applied to a config: a small policy (LSTM 8, FC 8) that starts from
/// shedding nothing, 16 directions on 2 scenarios each, 30 iterations.
fn quick(mut c: TrainConfig) -> TrainConfig {
    c.iterations = 30;
    c.scenarios_per_direction = 2;
    c.rollout_length = 0;
    c.eval_every = 1;
    c.checkpoint_every = 10;
    c.policy.lstm = 8;
    c.policy.fc = 8;
    c.policy.init = es_core::train::PolicyInit::NoShedding;
    c.optimizer.directions = 16;
    c.optimizer.top_directions = 8;
    // The paper's sigma = 2 and eta = 1 suit 128 directions; with 16 they make steps far
    // larger than the signal supports.
    c.optimizer.sigma = 0.5;
    c.optimizer.step_size = 0.05;
    c.mso.inner_iterations = 20;
    c.mso.evaluations = 12;
    c
}

fn write_json(path: &Path, value: &impl serde::Serialize) -> anyhow::Result<()> {
    // Write to a temporary file and rename: a crash never leaves a torn checkpoint.
    let tmp = path.with_extension("json.tmp");
    let f =
        std::fs::File::create(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    serde_json::to_writer(std::io::BufWriter::new(f), value)?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// Runs `fidvr train`.
pub fn run(args: Args) -> Result<(), Failure> {
    let text = std::fs::read_to_string(&args.config)
        .with_context(|| format!("cannot read {}", args.config.display()))?;
    let mut config = TrainConfig::from_toml(&text)
        .map_err(|e| Failure::Input(anyhow!("{}: {e}", args.config.display())))?;
    if args.quick {
        config = quick(config);
    }
    if let Some(n) = args.iterations {
        config.iterations = n;
    }
    config
        .validate()
        .map_err(|e| Failure::Input(anyhow!("{}: {e}", args.config.display())))?;
    let env_config = load_config(args.env_config.as_deref())?;
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    let mut envs = Vec::with_capacity(threads);
    for _ in 0..threads {
        envs.push(FidvrEnv::new(&env_config).map_err(|e| Failure::Input(anyhow!(e)))?);
    }
    let info = envs[0].info().clone();
    let index: Vec<usize> = info
        .action_observation_index
        .iter()
        .zip(&info.action_buses)
        .map(|(i, b)| i.ok_or_else(|| anyhow!("action bus {b} is not observed; masks need it")))
        .collect::<anyhow::Result<_>>()?;
    let scenarios = ScenarioSet::Train.scenarios();
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let checkpoint_path = args.out.join("checkpoint.json");
    let mut trainer = if args.resume {
        let text = std::fs::read_to_string(&checkpoint_path)
            .with_context(|| format!("cannot read {}", checkpoint_path.display()))?;
        let mut cp: Checkpoint = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a checkpoint", checkpoint_path.display()))?;
        cp.config.iterations = config.iterations;
        Trainer::resume(
            cp,
            envs[0].observation_size(),
            envs[0].action_size(),
            index,
            scenarios,
            threads,
        )
        .map_err(|e| Failure::Input(anyhow!(e)))?
    } else {
        Trainer::new(
            config.clone(),
            envs[0].observation_size(),
            envs[0].action_size(),
            index,
            scenarios,
            threads,
        )
        .map_err(|e| Failure::Input(anyhow!(e)))?
    };
    let total = trainer.checkpoint.config.iterations;
    let mut metrics = std::fs::OpenOptions::new()
        .create(true)
        .append(args.resume)
        .write(true)
        .truncate(!args.resume)
        .open(args.out.join("metrics.jsonl"))
        .context("cannot open metrics.jsonl")?;
    let bar = indicatif::ProgressBar::new(total);
    bar.set_position(trainer.iteration());
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} iteration {pos}/{len}, {msg}, eta {eta}")
            .map_err(|e| anyhow!(e))?,
    );
    tracing::info!(
        "training {:?} for {} iterations on {} threads ({} config, {} parameters)",
        trainer.checkpoint.config.method,
        total,
        threads,
        env_config.name,
        trainer.trained_policy().params.len()
    );
    let started = Instant::now();
    let mut last_eval = None;
    if trainer.iteration() == 0 {
        // The starting policy's score, so the curve shows what training changed.
        let (r, f) = trainer
            .evaluate(&mut envs)
            .map_err(|e| Failure::Computation(anyhow!(e)))?;
        writeln!(
            metrics,
            "{}",
            serde_json::json!({"iteration": 0, "eval_reward": r, "eval_failed": f,
                "episodes": trainer.checkpoint.episodes, "wall_s": started.elapsed().as_secs_f64()})
        )
        .context("cannot write metrics.jsonl")?;
        last_eval = Some((r, f));
        tracing::info!("starting policy: mean reward {r:.1}, {f} failed");
    }
    let first_eval = last_eval;
    while trainer.iteration() < total {
        let m = trainer
            .step(&mut envs, started)
            .map_err(|e| Failure::Computation(anyhow!(e)))?;
        writeln!(
            metrics,
            "{}",
            serde_json::to_string(&m).map_err(anyhow::Error::from)?
        )
        .context("cannot write metrics.jsonl")?;
        if let Some(r) = m.eval_reward {
            last_eval = Some((r, m.eval_failed.unwrap_or(0)));
        }
        bar.set_position(m.iteration);
        bar.set_message(match last_eval {
            Some((r, f)) => format!(
                "mean direction reward {:.0}, policy {r:.0} ({f} failed)",
                m.mean_reward
            ),
            None => format!("mean direction reward {:.0}", m.mean_reward),
        });
        if m.iteration
            .is_multiple_of(trainer.checkpoint.config.checkpoint_every)
            || m.iteration == total
        {
            write_json(&checkpoint_path, &trainer.checkpoint)?;
        }
        if !bar.is_hidden() {
            continue;
        }
        eprintln!(
            "iteration {}: mean direction reward {:.1}{}",
            m.iteration,
            m.mean_reward,
            m.eval_reward
                .map(|r| format!(", policy {r:.1} ({} failed)", m.eval_failed.unwrap_or(0)))
                .unwrap_or_default()
        );
    }
    bar.finish_and_clear();
    write_json(&args.out.join("policy.json"), &trainer.trained_policy())?;
    match last_eval {
        Some((r, f)) => println!(
            "trained {:?} for {total} iterations in {:.1} s: mean reward over the 36 training scenarios {r:.1} ({f} failed){}; outputs in {}",
            trainer.checkpoint.config.method,
            started.elapsed().as_secs_f64(),
            first_eval
                .map(|(r0, f0)| format!(", from {r0:.1} ({f0} failed) at the start"))
                .unwrap_or_default(),
            args.out.display()
        ),
        None => println!("nothing to do: the checkpoint already has {total} iterations"),
    }
    Ok(())
}
