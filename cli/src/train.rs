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
    /// The two-core comparison's settings for 40 iterations (about three minutes on two
    /// cores): a run that shows learning, not the paper's budget.
    #[arg(long)]
    quick: bool,
    /// Continue from DIR/checkpoint.json.
    #[arg(long, conflicts_with = "force")]
    resume: bool,
    /// Replace the run already in DIR.
    #[arg(long)]
    force: bool,
    #[command(flatten)]
    local: LocalWorkers,
    /// Override the config's iteration count.
    #[arg(long, value_name = "N")]
    iterations: Option<u64>,
}

/// The in-process workers of a local training run.
#[derive(Debug, Clone, clap::Args)]
pub(crate) struct LocalWorkers {
    /// Simulation threads in all, 1 to 1024 (default: all cores, and at least one per
    /// worker). Results do not depend on it.
    #[arg(long, value_name = "N", value_parser = crate::simulate::parse_threads)]
    threads: Option<usize>,
    /// In-process workers the threads are split over, 1 to 1024 and at most --threads
    /// (default 1). Results do not depend on it.
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = crate::simulate::parse_workers)]
    workers: usize,
}

impl LocalWorkers {
    /// The threads in all and the workers they are split over. Without `--threads`, every
    /// core (at most 1024), or one thread per worker where there are more workers.
    ///
    /// # Errors
    /// `--workers` above `--threads`: a worker would have no thread.
    pub(crate) fn counts(&self) -> Result<(usize, usize), Failure> {
        match self.threads {
            Some(t) if self.workers > t => Err(Failure::Input(anyhow!(
                "--workers {} is more than --threads {t}: every worker needs at least one thread",
                self.workers
            ))),
            Some(t) => Ok((t, self.workers)),
            None => {
                let threads = crate::simulate::all_cores().max(self.workers);
                Ok((threads, self.workers))
            }
        }
    }
}

/// Iterations of the `--quick` preset: about three minutes of training on two cores for the
/// meta methods (about 4 s an iteration). The two-core comparison's TAM run (seed 1, the
/// same settings) evaluates every 10 iterations at -7108 (6 of 36 failed) at the start, then
/// -6517 (6), -6355 (6), -6823 (7), -6028 (5), -6730 (7), -6403 (6): every point is better
/// than the start, by 5 to 15 %; 40 is the one under five minutes that is clearly so (15 %,
/// and one failure fewer). The curve is that noisy: see the README.
pub(crate) const QUICK_ITERATIONS: u64 = 40;

/// The `--quick` preset applied to a config: the settings of the two-core comparison
/// (`configs/experiments/two-core.toml`, where results/learning-diagnosis explains each) for
/// [`QUICK_ITERATIONS`] iterations. It starts, as the paper does, from a zero-initialized
/// network (which with the trainable mask already saves most scenarios), explores with sigma
/// 0.1, ranks rewards within each scenario so that a failure counts as one rank rather than
/// most of the variance, and takes the method's step that keeps an update's norm near 5.
fn quick(mut c: TrainConfig) -> TrainConfig {
    use es_core::train::TrainMethod;
    c.iterations = QUICK_ITERATIONS;
    c.scenarios_per_direction = 4;
    c.rollout_length = 0;
    c.scenario_ranks = true;
    c.eval_every = 10;
    c.checkpoint_every = 10;
    c.policy.lstm = 32;
    c.policy.fc = 32;
    c.policy.init = es_core::train::PolicyInit::Zeros;
    c.optimizer.directions = 16;
    c.optimizer.top_directions = 8;
    c.optimizer.sigma = 0.1;
    c.optimizer.step_size = match c.method {
        TrainMethod::Ars => 0.05,
        TrainMethod::GuidedEs => 0.1,
        TrainMethod::GuidedMetaEs
        | TrainMethod::GuidedMetaEsMask
        | TrainMethod::GuidedMetaEsTam => 0.004,
    };
    c.optimizer.alpha = 0.5;
    c.optimizer.subspace = 8;
    c.optimizer.decay = 0.998;
    c.mso.latent_dim = 16;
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

/// Drops the lines of `metrics.jsonl` past `iteration` (a missing file is left missing).
fn keep_metrics_through(path: &Path, iteration: u64) -> Result<(), Failure> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(());
    };
    let kept: String = text
        .lines()
        .filter(|l| {
            serde_json::from_str::<serde_json::Value>(l)
                .ok()
                .and_then(|v| v["iteration"].as_u64())
                .is_some_and(|i| i <= iteration)
        })
        .map(|l| format!("{l}\n"))
        .collect();
    if kept.len() != text.len() {
        std::fs::write(path, kept).with_context(|| format!("cannot rewrite {}", path.display()))?;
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
    let (threads, workers) = args.local.counts()?;
    claim_output(&args.out, args.resume, args.force)?;
    let name = args
        .config
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let place = Place {
        threads,
        workers,
        remote: None,
    };
    let method = spec.train.method;
    let total = spec.train.iterations;
    let title = format!("{method:?}, {} ({total} iterations)", args.config.display());
    let Some(t) = train_into(spec, &name, &title, &args.out, args.resume, &place)? else {
        return Ok(());
    };
    match t.last_eval {
        Some((r, f)) => println!(
            "trained {method:?} for {total} iterations in {:.1} s: mean reward over the 36 training scenarios {r:.1} ({f} failed){}; outputs in {}",
            t.wall_s,
            t.first_eval
                .map(|(r0, f0)| format!(", from {r0:.1} ({f0} failed) at the start"))
                .unwrap_or_default(),
            args.out.display()
        ),
        None => println!(
            "trained {method:?} for {total} iterations in {:.1} s; outputs in {}",
            t.wall_s,
            args.out.display()
        ),
    }
    Ok(())
}

/// Where a training job runs: an in-process coordinator with local workers, or a remote
/// coordinator (its own workers).
#[derive(Debug, Clone)]
pub(crate) struct Place {
    /// Simulation threads in all, split over `workers` in-process workers (local only).
    pub(crate) threads: usize,
    pub(crate) workers: usize,
    pub(crate) remote: Option<Remote>,
}

/// A coordinator elsewhere.
#[derive(Debug, Clone)]
pub(crate) struct Remote {
    pub(crate) url: String,
    pub(crate) ca: Option<Vec<u8>>,
    pub(crate) domain: Option<String>,
    pub(crate) token: Option<String>,
}

/// How a training job went.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Trained {
    /// The starting and the final policy's mean reward and failures on the training set.
    pub(crate) first_eval: Option<(f64, u64)>,
    pub(crate) last_eval: Option<(f64, u64)>,
    /// Wall time of this call, s.
    pub(crate) wall_s: f64,
}

/// Largest `Submit` the in-process coordinator of a local run decodes: its client is this
/// process, and the checkpoint it resumes from is the run's own (a guided run's, about 20 x 2k
/// bytes per policy parameter, can outgrow a cluster coordinator's default).
const LOCAL_MAX_SUBMIT_BYTES: usize = 1 << 30;

/// Reads the checkpoint at `path` that a run is to continue from: refused, naming the file,
/// when it is not a checkpoint (or its seal does not match).
pub(crate) fn open_resume_checkpoint(
    path: &Path,
) -> Result<(Vec<u8>, es_core::train::Checkpoint), Failure> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let cp = coordinator::store::open_checkpoint(&bytes)
        .map_err(|e| anyhow!("{} is not a checkpoint: {e}", path.display()))?;
    Ok((bytes, cp))
}

/// Refuses a checkpoint (read from `path`) trained with another config than `train`: only
/// the iteration count may differ, and a different config is not silently replaced by the
/// checkpoint's (which would train one method and report another). The differences are
/// listed, the checkpoint's value first, and `remedy` ends the message.
pub(crate) fn check_resume_config(
    path: &Path,
    cp: &es_core::train::Checkpoint,
    train: &TrainConfig,
    remedy: &str,
) -> Result<(), Failure> {
    let mut given = train.clone();
    given.iterations = cp.config.iterations;
    if given == cp.config {
        return Ok(());
    }
    let as_table = |c: &TrainConfig| toml::Table::try_from(c).unwrap_or_default();
    let differences =
        sim_core::env::config::settings_differences(&as_table(&cp.config), &as_table(&given), 5);
    Err(Failure::Input(anyhow!(
        "{} was trained with another config than the one given (the checkpoint's value, then the given one): {}; {remedy}",
        path.display(),
        if differences.is_empty() {
            "they differ".to_string()
        } else {
            differences.join("; ")
        }
    )))
}

/// Trains `spec` as a job into `out` (metrics.jsonl, checkpoint.json, policy.json,
/// training.png), continuing from `out/checkpoint.json` when `resume`. Returns `None` when
/// the checkpoint already has every iteration.
pub(crate) fn train_into(
    mut spec: proto::job::JobSpec,
    name: &str,
    title: &str,
    out: &Path,
    resume: bool,
    place: &Place,
) -> Result<Option<Trained>, Failure> {
    // The coordinator, in-process or remote, reads no case file for the job: it gets the texts.
    crate::cluster::inline_case_files(&mut spec)?;
    let (threads, n_workers) = (place.threads, place.workers);
    if n_workers == 0 || n_workers > threads {
        // LocalWorkers::counts checked the flags; a caller that did not is a bug, not input.
        return Err(Failure::Computation(anyhow!(
            "{n_workers} local workers for {threads} threads"
        )));
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let checkpoint_path = out.join("checkpoint.json");
    let resume_bytes = if resume {
        let (bytes, cp) = open_resume_checkpoint(&checkpoint_path)?;
        if cp.optimizer.iteration() >= spec.train.iterations {
            println!(
                "nothing to do: the checkpoint already has {} iterations",
                cp.optimizer.iteration()
            );
            return Ok(None);
        }
        check_resume_config(
            &checkpoint_path,
            &cp,
            &spec.train,
            "resume with the config the run started from, or start afresh with --force",
        )?;
        // The request carries the spec and the checkpoint (a remote coordinator applies its
        // own --max-submit-mib and names it).
        let room = LOCAL_MAX_SUBMIT_BYTES.saturating_sub(spec.to_toml().len() + name.len() + 1024);
        if place.remote.is_none() && bytes.len() > room {
            return Err(Failure::Input(anyhow!(
                "{}: {} bytes, more than the {room} a local run's submission has room for",
                checkpoint_path.display(),
                bytes.len()
            )));
        }
        let iterations = spec.train.iterations;
        spec.train = cp.config.clone();
        spec.train.iterations = iterations;
        // Iterations logged after the checkpoint by the interrupted process are run again:
        // their lines go, so that every iteration appears once.
        keep_metrics_through(&out.join("metrics.jsonl"), cp.optimizer.iteration())?;
        bytes
    } else {
        Vec::new()
    };
    // A fresh coordinator state every run: the job's checkpoint lives in OUT.
    let state = out.join("state");
    if state.exists() {
        std::fs::remove_dir_all(&state)
            .with_context(|| format!("cannot clear {}", state.display()))?;
    }
    let mut metrics = std::fs::OpenOptions::new()
        .create(true)
        .append(resume)
        .write(true)
        .truncate(!resume)
        .open(out.join("metrics.jsonl"))
        .context("cannot open metrics.jsonl")?;
    let method = spec.train.method;
    let total = spec.train.iterations;
    let every = spec.train.checkpoint_every;
    let started = Instant::now();
    let rt = runtime()?;
    let outcome = rt.block_on(async {
        // Local: an in-process coordinator on loopback and workers; remote: the given one.
        let (local, url) = match &place.remote {
            None => {
                let mut config = coordinator::CoordinatorConfig::local(state.clone());
                config.max_submit_bytes = LOCAL_MAX_SUBMIT_BYTES;
                let running = coordinator::start(config)
                    .await
                    .map_err(|e| Failure::Computation(anyhow!(e)))?;
                let url = format!("http://{}", running.grpc_addr);
                (Some(running), url)
            }
            Some(r) => (None, r.url.clone()),
        };
        let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
        let mut workers = Vec::new();
        if local.is_some() {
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
        } else {
            tracing::info!("training {method:?} for {total} iterations on {url}");
        }
        let stop = |local: Option<coordinator::Running>| async {
            stop_tx.send_replace(true);
            if let Some(r) = local {
                r.shutdown().await;
            }
        };
        let (ca, domain, token) = match &place.remote {
            Some(r) => (r.ca.clone(), r.domain.clone(), r.token.clone()),
            None => (None, None, None),
        };
        let mut client = jobs_client(&url, ca, domain, token).await?;
        let id = client
            .submit(v1::SubmitRequest {
                spec_toml: spec.to_toml(),
                name: name.to_string(),
                resume_checkpoint: resume_bytes,
            })
            .await
            .map_err(|s| Failure::Input(anyhow!("{name}: {}", s.message())))?
            .into_inner()
            .job_id;
        // The job's own checkpoint is readable only from an in-process coordinator.
        let job_dir = local.as_ref().map(|_| state.join("jobs").join(&id));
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
            if let Some(dir) = &job_dir {
                if p.iteration > 0 && (p.iteration % every == 0 || p.iteration == total) {
                    if let Err(e) = copy_atomic(&dir.join("checkpoint.json"), &checkpoint_path) {
                        tracing::error!("{e:#}");
                    }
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
                let dir = job_dir.clone();
                stop(local).await;
                if let Some(dir) = dir {
                    let _ = copy_atomic(&dir.join("checkpoint.json"), &checkpoint_path);
                }
                return Err(Failure::Computation(anyhow!(
                    "interrupted; continue with --resume from {}",
                    checkpoint_path.display()
                )));
            }
        };
        bar.finish_and_clear();
        if let Some(e) = write_error {
            stop(local).await;
            return Err(Failure::Computation(anyhow!("cannot write metrics.jsonl: {e}")));
        }
        if status.state != v1::JobState::Succeeded as i32 {
            stop(local).await;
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
        std::fs::write(out.join("policy.json"), &policy.policy_json)
            .context("cannot write policy.json")?;
        if let Some(dir) = &job_dir {
            copy_atomic(&dir.join("checkpoint.json"), &checkpoint_path)?;
        }
        stop_tx.send_replace(true);
        for w in workers {
            if let Ok(Err(e)) = w.await {
                tracing::warn!("local worker: {e}");
            }
        }
        if let Some(r) = local {
            r.shutdown().await;
        }
        Ok((first_eval, last_eval))
    })?;
    let (first_eval, last_eval) = outcome;
    if let Err(e) = draw_training_curve(out, title) {
        tracing::warn!("no training.png: {e:#}");
    }
    Ok(Some(Trained {
        first_eval,
        last_eval,
        wall_s: started.elapsed().as_secs_f64(),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_resume_drops_the_metrics_lines_past_the_checkpoint() {
        let dir = std::env::temp_dir().join(format!("fidvr-keep-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("metrics.jsonl");
        let lines: String = (0..=13)
            .map(|i| format!("{{\"iteration\":{i},\"wall_s\":{i}.5}}\n"))
            .collect();
        std::fs::write(&path, &lines).unwrap();
        keep_metrics_through(&path, 10).unwrap();
        let kept = std::fs::read_to_string(&path).unwrap();
        assert_eq!(kept.lines().count(), 11);
        assert!(
            kept.ends_with("{\"iteration\":10,\"wall_s\":10.5}\n"),
            "{kept}"
        );
        keep_metrics_through(&dir.join("none.jsonl"), 3).unwrap();
        assert!(!dir.join("none.jsonl").exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
