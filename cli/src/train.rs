//! `fidvr train`: local training through the same path as a cluster. It starts a coordinator
//! on loopback (state in `OUT/state`) and in-process workers, submits the job over gRPC,
//! follows its progress and fetches the policy: a laptop and a cluster run the same code, and
//! the same spec gives the same policy bytes.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{anyhow, Context};
use es_core::train::TrainConfig;
use proto::v1;

use crate::cluster::{follow, jobs_client, read_spec, runtime, state_name};
use crate::episode::load_config;
use crate::Failure;

/// Arguments of `fidvr train`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Training config (TOML): `configs/train/<method>.toml`.
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    /// Output directory: metrics.jsonl, checkpoint.json, policy.json, training.png. A
    /// directory that already holds a run is refused unless `--resume` or `--force`.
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
    #[arg(long, conflicts_with = "force")]
    resume: bool,
    /// Replace the run already in DIR.
    #[arg(long)]
    force: bool,
    /// Simulation threads in all (default: all cores). Results do not depend on it.
    #[arg(long, value_name = "N", value_parser = crate::simulate::parse_count)]
    threads: Option<usize>,
    /// In-process workers the threads are split over (default 1). Results do not depend on it.
    #[arg(long, value_name = "N", default_value_t = 1)]
    workers: usize,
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

/// What a training run writes into its output directory.
pub(crate) const RUN_FILES: [&str; 4] = [
    "metrics.jsonl",
    "checkpoint.json",
    "policy.json",
    "training.png",
];

/// Refuses to train into a directory that holds a run, unless it is continued (`resume`) or
/// replaced (`force`: its run files and state go first).
pub(crate) fn claim_output(out: &Path, resume: bool, force: bool) -> Result<(), Failure> {
    let present: Vec<&str> = RUN_FILES
        .iter()
        .copied()
        .filter(|f| out.join(f).exists())
        .collect();
    if present.is_empty() || resume {
        return Ok(());
    }
    if !force {
        return Err(Failure::Input(anyhow!(
            "{} already holds a training run ({}): continue it with --resume or replace it with --force",
            out.display(),
            present.join(", ")
        )));
    }
    for f in present {
        std::fs::remove_file(out.join(f))
            .with_context(|| format!("cannot remove {}", out.join(f).display()))?;
    }
    Ok(())
}

/// Draws `training.png` from `metrics.jsonl` in `out`.
pub(crate) fn draw_training_curve(out: &Path, title: &str) -> anyhow::Result<()> {
    let text =
        std::fs::read_to_string(out.join("metrics.jsonl")).context("cannot read metrics.jsonl")?;
    let points = crate::plot::TrainingPoint::read_jsonl(&text);
    crate::plot::plot_training(&out.join("training.png"), &points, title)
}

fn copy_atomic(from: &Path, to: &Path) -> anyhow::Result<()> {
    // Copy to a temporary file and rename: a crash never leaves a torn checkpoint.
    let tmp = to.with_extension("json.tmp");
    std::fs::copy(from, &tmp).with_context(|| format!("cannot copy {}", from.display()))?;
    std::fs::rename(&tmp, to).with_context(|| format!("cannot write {}", to.display()))?;
    Ok(())
}

/// Runs `fidvr train`.
pub fn run(args: Args) -> Result<(), Failure> {
    let mut spec = read_spec(&args.config)?;
    if let Some(env) = &args.env_config {
        spec.env = load_config(Some(env))?;
    }
    if args.quick {
        spec.train = quick(spec.train);
    }
    if let Some(n) = args.iterations {
        spec.train.iterations = n;
    }
    spec.validate()
        .map_err(|e| Failure::Input(anyhow!("{}: {e}", args.config.display())))?;
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    let n_workers = args.workers.clamp(1, threads);
    claim_output(&args.out, args.resume, args.force)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let checkpoint_path = args.out.join("checkpoint.json");
    let resume = if args.resume {
        let bytes = std::fs::read(&checkpoint_path)
            .with_context(|| format!("cannot read {}", checkpoint_path.display()))?;
        let cp: es_core::train::Checkpoint = serde_json::from_slice(&bytes)
            .with_context(|| format!("{} is not a checkpoint", checkpoint_path.display()))?;
        if cp.optimizer.iteration() >= spec.train.iterations {
            println!(
                "nothing to do: the checkpoint already has {} iterations",
                cp.optimizer.iteration()
            );
            return Ok(());
        }
        // The checkpoint carries its own config; only the iteration count follows the
        // command line.
        let iterations = spec.train.iterations;
        spec.train = cp.config.clone();
        spec.train.iterations = iterations;
        bytes
    } else {
        Vec::new()
    };
    // A fresh coordinator state every run: the job's checkpoint lives in OUT.
    let state = args.out.join("state");
    if state.exists() {
        std::fs::remove_dir_all(&state)
            .with_context(|| format!("cannot clear {}", state.display()))?;
    }
    let mut metrics = std::fs::OpenOptions::new()
        .create(true)
        .append(args.resume)
        .write(true)
        .truncate(!args.resume)
        .open(args.out.join("metrics.jsonl"))
        .context("cannot open metrics.jsonl")?;
    let method = spec.train.method;
    let total = spec.train.iterations;
    let every = spec.train.checkpoint_every;
    let started = Instant::now();
    let rt = runtime()?;
    let outcome = rt.block_on(async {
        let running = coordinator::start(coordinator::CoordinatorConfig::local(state.clone()))
            .await
            .map_err(|e| Failure::Computation(anyhow!(e)))?;
        let url = format!("http://{}", running.grpc_addr);
        let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
        let mut workers = Vec::new();
        for k in 0..n_workers {
            // Threads split as evenly as possible.
            let t = threads / n_workers + usize::from(k < threads % n_workers);
            let cfg = worker::WorkerConfig::new(url.clone(), t);
            workers.push(tokio::spawn(worker::run(cfg, stop_rx.clone())));
        }
        tracing::info!(
            "training {method:?} for {total} iterations on {threads} threads ({n_workers} local workers, {} config)",
            spec.env.name
        );
        let mut client = jobs_client(&url, None, None, None).await?;
        let id = client
            .submit(v1::SubmitRequest {
                spec_toml: spec.to_toml(),
                name: args
                    .config
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                resume_checkpoint: resume,
            })
            .await
            .map_err(|s| Failure::Input(anyhow!("{}: {}", args.config.display(), s.message())))?
            .into_inner()
            .job_id;
        let job_dir = state.join("jobs").join(&id);
        let bar = crate::cluster::iteration_bar(total, std::io::stderr().is_terminal())?;
        let mut first_eval = None;
        let mut last_eval = None;
        let mut write_error = None;
        let follow_job = follow(&mut client, &id, |p| {
            let m: serde_json::Value = serde_json::from_str(&p.metrics_json).unwrap_or_default();
            if let Err(e) = writeln!(metrics, "{}", p.metrics_json) {
                write_error.get_or_insert(e);
            }
            if let (Some(r), Some(f)) = (m["eval_reward"].as_f64(), m["eval_failed"].as_u64()) {
                if p.iteration == 0 {
                    first_eval = Some((r, f));
                }
                last_eval = Some((r, f));
            }
            if p.iteration > 0 && (p.iteration % every == 0 || p.iteration == total) {
                if let Err(e) = copy_atomic(&job_dir.join("checkpoint.json"), &checkpoint_path) {
                    tracing::error!("{e:#}");
                }
            }
            let line = crate::cluster::progress_line(p);
            if bar.is_hidden() {
                eprintln!("{line}");
            } else {
                bar.set_position(p.iteration);
                bar.set_message(line);
            }
        });
        let status = tokio::select! {
            s = follow_job => s?,
            _ = crate::cluster::termination() => {
                eprintln!("interrupted: checkpointing");
                stop_tx.send_replace(true);
                running.shutdown().await;
                let _ = copy_atomic(&job_dir.join("checkpoint.json"), &checkpoint_path);
                return Err(Failure::Computation(anyhow!(
                    "interrupted; continue with --resume from {}",
                    checkpoint_path.display()
                )));
            }
        };
        bar.finish_and_clear();
        if let Some(e) = write_error {
            return Err(Failure::Computation(anyhow!("cannot write metrics.jsonl: {e}")));
        }
        if status.state != v1::JobState::Succeeded as i32 {
            stop_tx.send_replace(true);
            running.shutdown().await;
            return Err(Failure::Computation(anyhow!(
                "training {}: {}",
                state_name(status.state),
                status.message
            )));
        }
        let policy = client
            .get_policy(v1::JobRef { job_id: id.clone() })
            .await
            .map_err(|s| Failure::Computation(anyhow!(s.message().to_string())))?
            .into_inner();
        std::fs::write(args.out.join("policy.json"), &policy.policy_json)
            .context("cannot write policy.json")?;
        copy_atomic(&job_dir.join("checkpoint.json"), &checkpoint_path)?;
        stop_tx.send_replace(true);
        for w in workers {
            if let Ok(Err(e)) = w.await {
                tracing::warn!("local worker: {e}");
            }
        }
        running.shutdown().await;
        Ok((first_eval, last_eval))
    })?;
    let (first_eval, last_eval) = outcome;
    let title = format!(
        "{method:?}, {} ({} iterations)",
        args.config.display(),
        total
    );
    if let Err(e) = draw_training_curve(&args.out, &title) {
        tracing::warn!("no training.png: {e:#}");
    }
    match last_eval {
        Some((r, f)) => println!(
            "trained {method:?} for {total} iterations in {:.1} s: mean reward over the 36 training scenarios {r:.1} ({f} failed){}; outputs in {}",
            started.elapsed().as_secs_f64(),
            first_eval
                .map(|(r0, f0)| format!(", from {r0:.1} ({f0} failed) at the start"))
                .unwrap_or_default(),
            args.out.display()
        ),
        None => println!(
            "trained {method:?} for {total} iterations in {:.1} s; outputs in {}",
            started.elapsed().as_secs_f64(),
            args.out.display()
        ),
    }
    Ok(())
}
