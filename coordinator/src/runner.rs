//! Running jobs: one at a time, in submission order (a job interrupted by a restart first).
//!
//! A job runner owns the job's [`Trainer`] and loops: take the trainer's next batch, publish
//! the parameter version it runs against (once per version), open the batch in the pool, await
//! its outcomes, hand them back in task order. A closed iteration is appended to
//! `metrics.jsonl`; every `checkpoint_every` iterations, at the end and on shutdown the last
//! closed iteration is checkpointed. A restarted coordinator resumes from that checkpoint and
//! runs the interrupted iteration again: it is a pure function of the checkpoint, so the final
//! parameters are the same bits.

use std::sync::Arc;
use std::time::Instant;

use es_core::train::{Checkpoint, Progress, Trainer};
use proto::job::JobSpec;
use proto::v1;
use sim_core::env::{EnvInfo, FidvrEnv};
use tokio::sync::watch;

use crate::pool::BatchFailure;
use crate::store::{
    lock, open_checkpoint, seal_checkpoint, write_atomic, Job, State, CHECKPOINT_POLICY,
};
use crate::Shared;

/// Builds the job's environment once, for its sizes, action map and case digest, from the
/// case texts the spec carries (never a file it names).
///
/// # Errors
/// The environment cannot be built, or an action bus is not observed.
pub fn environment_info(spec: &JobSpec) -> Result<(EnvInfo, Vec<usize>), String> {
    let env = FidvrEnv::from_inline(&spec.env).map_err(|e| e.to_string())?;
    let info = env.info().clone();
    let index = info.action_voltage_index()?;
    Ok((info, index))
}

/// Runs jobs until shutdown.
pub async fn scheduler(shared: Arc<Shared>, mut shutdown: watch::Receiver<bool>) {
    loop {
        if *shutdown.borrow() {
            return;
        }
        let Some(job) = shared.store.next_runnable() else {
            tokio::select! {
                _ = shared.new_job.notified() => {}
                _ = shutdown.changed() => {}
            }
            continue;
        };
        let id = job.snapshot().id;
        // Its own task, so that a panic while preparing or running the job fails that job
        // alone (the scheduler, and every later job, go on).
        let result = {
            let (shared, job, shutdown) = (shared.clone(), job.clone(), shutdown.clone());
            tokio::spawn(async move { run_job(&shared, &job, shutdown).await })
                .await
                .unwrap_or_else(|e| Err(format!("internal error: {}", panic_message(e))))
        };
        shared.pool.withdraw(&id);
        // Its parameter versions are no longer leased (hundreds of MB for a large policy,
        // kept until a restart otherwise); a succeeded job's policy is its file.
        job.release_versions();
        if job.snapshot().state == State::Succeeded {
            *lock(&job.policy) = None;
        }
        match result {
            Ok(Ended::Finished) => tracing::info!(job = %id, "job succeeded"),
            Ok(Ended::Cancelled) => tracing::info!(job = %id, "job cancelled"),
            Ok(Ended::Shutdown) => {
                tracing::info!(job = %id, "checkpointed for shutdown; a restart resumes it");
                return;
            }
            Err(message) => {
                tracing::error!(job = %id, "job failed: {message}");
                if let Err(e) = job.update(|r| {
                    r.state = State::Failed;
                    r.message = message;
                }) {
                    tracing::error!(job = %id, "cannot record the failure: {e}");
                }
            }
        }
    }
}

/// What a failed job task says.
fn panic_message(e: tokio::task::JoinError) -> String {
    if !e.is_panic() {
        return e.to_string();
    }
    let p = e.into_panic();
    p.downcast_ref::<&str>()
        .map(|s| (*s).to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .map_or_else(|| "a panic".to_string(), |m| format!("a panic: {m}"))
}

enum Ended {
    Finished,
    Cancelled,
    Shutdown,
}

fn checkpoint_path(job: &Job) -> std::path::PathBuf {
    job.dir.join("checkpoint.json")
}

/// Writes the checkpoint (sealed) and, beside it, the policy of the same iteration (what
/// `GetPolicy` serves after a restart, a failure or a cancellation).
fn save_checkpoint(job: &Job, cp: &Checkpoint) -> Result<(), String> {
    let policy = lock(&job.policy).clone();
    if let Some((_, bytes)) = policy {
        write_atomic(&job.dir.join(CHECKPOINT_POLICY), &bytes)
            .map_err(|e| format!("cannot checkpoint: {e}"))?;
    }
    write_atomic(&checkpoint_path(job), &seal_checkpoint(cp))
        .map_err(|e| format!("cannot checkpoint: {e}"))
}

/// The policy file's bytes: deterministic (no time, host or job id inside).
pub fn policy_bytes(t: &Trainer) -> Vec<u8> {
    serde_json::to_vec(&t.trained_policy()).expect("a policy serializes")
}

async fn run_job(
    shared: &Arc<Shared>,
    job: &Arc<Job>,
    mut shutdown: watch::Receiver<bool>,
) -> Result<Ended, String> {
    let rec = job.snapshot();
    let spec = JobSpec::from_toml(&rec.spec_toml, None).map_err(|e| e.to_string())?;
    let spec2 = spec.clone();
    let (info, index) = tokio::task::spawn_blocking(move || environment_info(&spec2))
        .await
        .map_err(|e| e.to_string())??;
    if info.case_digest != rec.case_digest {
        return Err(format!(
            "the case files changed since the job was submitted (digest {} then, {} now)",
            rec.case_digest, info.case_digest
        ));
    }
    let scenarios = spec.scenario_list();
    let ids: Vec<String> = scenarios.iter().map(|s| s.id.clone()).collect();
    let (obs, act) = (info.observation_size, info.action_size);
    let cp_path = checkpoint_path(job);
    let mut trainer = if cp_path.exists() {
        let bytes = std::fs::read(&cp_path).map_err(|e| e.to_string())?;
        let mut cp: Checkpoint = open_checkpoint(&bytes).map_err(|e| {
            format!(
                "its checkpoint cannot be resumed ({}: {e})",
                cp_path.file_name().unwrap_or_default().to_string_lossy()
            )
        })?;
        cp.config.iterations = spec.train.iterations;
        let t = Trainer::resume(cp, obs, act, index, scenarios, 1).map_err(|e| e.to_string())?;
        job.truncate_metrics(t.iteration())
            .map_err(|e| e.to_string())?;
        tracing::info!(job = %rec.id, "resuming at iteration {}", t.iteration());
        t
    } else {
        lock(&job.history).clear();
        job.truncate_metrics(0).map_err(|e| e.to_string())?;
        Trainer::new(spec.train.clone(), obs, act, index, scenarios, 1)
            .map_err(|e| e.to_string())?
    };
    trainer.set_environment(&info.config, &info.case_digest, &info.settings);
    // A user may have cancelled the job while it was being prepared (it was still queued
    // then): the state change and that check happen under one lock.
    let mut cancelled_early = false;
    job.update(|r| {
        if r.state.terminal() {
            cancelled_early = true;
        } else {
            r.state = State::Running;
            r.iteration = trainer.iteration();
        }
    })
    .map_err(|e| e.to_string())?;
    if cancelled_early {
        return Ok(Ended::Cancelled);
    }
    let mut safe = trainer.checkpoint.clone();
    let mut cancel = job.cancel.subscribe();
    let started = Instant::now();
    let mut published = None;
    let mut iteration_started = Instant::now();
    let mut iteration_episodes = trainer.checkpoint.episodes;
    loop {
        if *cancel.borrow() {
            save_checkpoint(job, &safe)?;
            job.update(|r| {
                r.state = State::Cancelled;
                r.message = "cancelled by a user".into();
            })
            .map_err(|e| e.to_string())?;
            return Ok(Ended::Cancelled);
        }
        let Some(batch) = trainer.next_batch() else {
            break;
        };
        if published != Some(batch.version) {
            job.publish(&proto::convert::version_to_wire(&rec.id, trainer.context()));
            published = Some(batch.version);
        }
        let tasks: Vec<v1::Task> = batch
            .tasks
            .iter()
            .map(|t| proto::convert::task_to_wire(t, batch.version, &ids[t.scenario]))
            .collect();
        let (_, rx) = shared.pool.open(&rec.id, tasks, obs);
        let outcomes = tokio::select! {
            r = rx => match r {
                Ok(Ok(o)) => o,
                Ok(Err(BatchFailure::Withdrawn)) | Err(_) => continue,
                Ok(Err(e)) => return Err(e.to_string()),
            },
            _ = cancel.changed() => continue,
            _ = shutdown.changed() => {
                save_checkpoint(job, &safe)?;
                return Ok(Ended::Shutdown);
            }
        };
        let progress = tokio::task::block_in_place(|| trainer.complete(&outcomes))
            .map_err(|e| e.to_string())?;
        match progress {
            None => {}
            Some(Progress::Start {
                eval_reward,
                eval_failed,
                episodes,
            }) => {
                let line = serde_json::json!({"iteration": 0, "eval_reward": eval_reward,
                    "eval_failed": eval_failed, "episodes": episodes,
                    "control_steps": trainer.checkpoint.control_steps,
                    "wall_s": started.elapsed().as_secs_f64()});
                job.push_metrics(0, line.to_string())
                    .map_err(|e| e.to_string())?;
                job.update(|r| {
                    r.episodes = episodes;
                    r.eval_reward = Some(eval_reward);
                    r.eval_failed = Some(eval_failed as u32);
                })
                .map_err(|e| e.to_string())?;
                shared.metrics.episodes(episodes - iteration_episodes);
                iteration_episodes = episodes;
                iteration_started = Instant::now();
            }
            Some(Progress::Iteration(mut m)) => {
                // Checked results keep the update finite; should it not be, the job fails
                // here rather than ever ending SUCCEEDED with non-finite parameters.
                if let Some(i) = trainer
                    .checkpoint
                    .optimizer
                    .params()
                    .iter()
                    .position(|x| !x.is_finite())
                {
                    return Err(format!(
                        "iteration {}: parameter {i} is not finite after the update; the last \
                         checkpoint is kept",
                        m.iteration
                    ));
                }
                m.wall_s = started.elapsed().as_secs_f64();
                safe = trainer.checkpoint.clone();
                // The policy first: the checkpoint writes it beside itself.
                *lock(&job.policy) = Some((m.iteration, Arc::new(policy_bytes(&trainer))));
                let every = trainer.checkpoint.config.checkpoint_every;
                if m.iteration.is_multiple_of(every) || trainer.finished() {
                    let cp = safe.clone();
                    let j = job.clone();
                    tokio::task::spawn_blocking(move || save_checkpoint(&j, &cp))
                        .await
                        .map_err(|e| e.to_string())??;
                }
                let line = serde_json::to_string(&m).map_err(|e| e.to_string())?;
                job.push_metrics(m.iteration, line)
                    .map_err(|e| e.to_string())?;
                job.update(|r| {
                    r.iteration = m.iteration;
                    r.episodes = m.episodes;
                    if let Some(e) = m.eval_reward {
                        r.eval_reward = Some(e);
                        r.eval_failed = m.eval_failed.map(|f| f as u32);
                    }
                })
                .map_err(|e| e.to_string())?;
                let dt = iteration_started.elapsed().as_secs_f64();
                shared
                    .metrics
                    .iteration(dt, m.episodes - iteration_episodes);
                iteration_episodes = m.episodes;
                iteration_started = Instant::now();
            }
        }
    }
    write_atomic(&job.dir.join("policy.json"), &policy_bytes(&trainer))
        .map_err(|e| format!("cannot write the policy: {e}"))?;
    job.update(|r| {
        r.state = State::Succeeded;
        r.iteration = trainer.iteration();
    })
    .map_err(|e| e.to_string())?;
    Ok(Ended::Finished)
}
