//! The two gRPC services: `Jobs` for users, `Workers` for workers.

use std::pin::Pin;
use std::sync::Arc;

use es_core::evaluation::{latent_plan, MAX_ADAPTATION_BUDGET};
use es_core::train::{Checkpoint, TrainedPolicy, Trainer};
use proto::job::JobSpec;
use proto::v1;
use proto::v1::jobs_server::Jobs;
use proto::v1::workers_server::Workers;
use sim_core::env::EpisodeOutcome;
use sim_core::scenario::{FaultScenario, ScenarioSet};
use tokio_stream::Stream;
use tonic::{Request, Response, Status};

use crate::pool::{BatchFailure, LeaseOutcome};
use crate::runner::environment_info;
use crate::store::{lock, open_checkpoint, Job, State};
use crate::Shared;

/// Longest job name, bytes.
pub const MAX_NAME_BYTES: usize = 256;

/// Jobs per `List` page when the request names no size, and the most it may name.
pub const DEFAULT_PAGE_SIZE: usize = 100;
/// The most jobs per `List` page.
pub const MAX_PAGE_SIZE: usize = 1000;

/// Evaluations running at once on one coordinator.
pub const MAX_EVALUATIONS: usize = 16;

/// The user-facing service.
#[derive(Debug, Clone)]
pub struct JobsService(pub Arc<Shared>);

/// The worker-facing service.
#[derive(Debug, Clone)]
pub struct WorkersService(pub Arc<Shared>);

fn job(shared: &Shared, id: &str) -> Result<Arc<Job>, Status> {
    if id.is_empty() {
        return Err(Status::invalid_argument("job_id: empty"));
    }
    shared
        .store
        .get(id)
        .ok_or_else(|| Status::not_found(format!("no job '{id}'")))
}

fn internal(e: impl std::fmt::Display) -> Status {
    Status::internal(e.to_string())
}

/// The policy bytes of a job and their iteration: the final file once it succeeded, the last
/// closed iteration's while it runs.
fn policy_of(job: &Job) -> Result<(u64, Vec<u8>, bool), Status> {
    let rec = job.snapshot();
    if rec.state == State::Succeeded {
        let bytes = std::fs::read(job.dir.join("policy.json")).map_err(internal)?;
        return Ok((rec.iteration, bytes, true));
    }
    if let Some((it, bytes)) = &*lock(&job.policy) {
        return Ok((*it, bytes.to_vec(), false));
    }
    // Not trained in this coordinator's life (resumed, failed or cancelled before it closed
    // an iteration): the last checkpoint's policy.
    match job.checkpoint_policy().map_err(internal)? {
        Some((it, bytes)) => Ok((it, bytes, false)),
        None => Err(Status::failed_precondition(format!(
            "job {} has no checkpoint or closed iteration yet",
            rec.id
        ))),
    }
}

/// The spec as it is stored and sent to workers, with the environment built once: every case
/// file it names is read from the data directory (the only files a coordinator reads for a
/// client) and carried inline, so workers never open one either.
fn self_contained(
    shared: &Shared,
    mut spec: JobSpec,
) -> Result<(JobSpec, sim_core::env::EnvInfo, String), Status> {
    let from_data: Vec<&'static str> = spec
        .env
        .unread_case_files()
        .iter()
        .map(|(field, _)| *field)
        .collect();
    if let Some(data) = &shared.data_dir {
        spec.inline_case_files(|_, path| data.read(path).map_err(|e| e.to_string()))
            .map_err(|e| Status::invalid_argument(e.to_string()))?;
    }
    // A data file is not the client's to see: a reader's error about one names the place and
    // what was expected, never the text found there.
    for field in from_data {
        let env = &spec.env;
        let name = |p: &Option<std::path::PathBuf>| {
            p.as_ref()
                .map(|p| p.display().to_string())
                .unwrap_or_default()
        };
        let checked = match field {
            "raw" => sim_core::case::raw::read_raw(
                env.raw_text.as_deref().unwrap_or_default(),
                &name(&env.raw),
            )
            .map(|_| ()),
            _ => sim_core::case::dyr::read_dyr(
                env.dyr_text.as_deref().unwrap_or_default(),
                &name(&env.dyr),
                sim_core::case::dyr::DyrOptions::default(),
            )
            .map(|_| ()),
        };
        checked.map_err(|e| {
            Status::invalid_argument(format!(
                "job spec field `environment.{field}`: {}",
                e.redacted()
            ))
        })?;
    }
    let (info, _) = environment_info(&spec)
        .map_err(|e| Status::invalid_argument(format!("environment: {e}")))?;
    let text = spec.to_toml();
    match JobSpec::from_toml(&text, None) {
        Ok(back) if back == spec => Ok((spec, info, text)),
        // NaN never equals itself: a NaN that no check refused is named, not an internal error.
        Ok(_) => Err(match nan_field(&text) {
            Some(field) => Status::invalid_argument(format!(
                "job spec field `{field}`: NaN is not a value a job can use"
            )),
            None => Status::internal("the stored spec does not parse back to the submitted one"),
        }),
        Err(e) => Err(Status::invalid_argument(format!(
            "with its case files inline, {e}"
        ))),
    }
}

/// The dotted name of the first NaN in a spec's TOML (as `JobSpec::to_toml` writes it: one
/// key per line under its `[table]` header), if any.
fn nan_field(text: &str) -> Option<String> {
    let mut table = String::new();
    for line in text.lines() {
        let line = line.trim();
        if line.starts_with('[') && line.ends_with(']') {
            table = line.trim_matches(['[', ']']).trim().to_string();
            continue;
        }
        let Some((key, value)) = line.split_once('=') else {
            continue;
        };
        let nan = value
            .split([',', '[', ']', '{', '}', ' ', '='])
            .any(|t| matches!(t, "nan" | "+nan" | "-nan"));
        if nan {
            let key = key.trim().trim_matches('"');
            return Some(if table.is_empty() {
                key.to_string()
            } else {
                format!("{table}.{key}")
            });
        }
    }
    None
}

#[tonic::async_trait]
impl Jobs for JobsService {
    async fn submit(
        &self,
        request: Request<v1::SubmitRequest>,
    ) -> Result<Response<v1::SubmitReply>, Status> {
        let mut req = request.into_inner();
        if req.name.len() > MAX_NAME_BYTES {
            return Err(Status::invalid_argument(format!(
                "name: {} bytes, at most {MAX_NAME_BYTES}",
                req.name.len()
            )));
        }
        let spec = JobSpec::from_toml(&req.spec_toml, None)
            .map_err(|e| Status::invalid_argument(e.to_string()))?;
        let mut resume_environment = None;
        let checkpoint = if req.resume_checkpoint.is_empty() {
            None
        } else {
            // Parsing tens of MB of JSON takes a while: off the executor, which also serves
            // the workers' leases and heartbeats.
            let bytes = std::mem::take(&mut req.resume_checkpoint);
            let mut cp: Checkpoint = tokio::task::spawn_blocking(move || open_checkpoint(&bytes))
                .await
                .map_err(internal)?
                .map_err(|e| Status::invalid_argument(format!("resume_checkpoint: {e}")))?;
            let mut want = spec.train.clone();
            want.iterations = cp.config.iterations;
            if cp.config != want {
                return Err(Status::invalid_argument(
                    "resume_checkpoint: its training config differs from the spec's (only the \
                     iteration count may change)",
                ));
            }
            cp.config.iterations = spec.train.iterations;
            resume_environment = cp.environment.clone();
            Some(cp)
        };
        if self.0.data_dir.is_none() {
            if let Some((field, path)) = spec.env.unread_case_files().first() {
                return Err(Status::invalid_argument(format!(
                    "job spec field `environment.{field}`: names the file '{}' without its \
                     text; this coordinator opens no file a job names (it has no --data-dir): \
                     send the text inline as environment.{field}_text (fidvr submit does)",
                    path.display()
                )));
            }
        }
        let shared = self.0.clone();
        let (spec, info, spec_toml) =
            tokio::task::spawn_blocking(move || self_contained(&shared, spec))
                .await
                .map_err(internal)??;
        // A run continues on the environment it started on: same config name, grid and
        // episode settings (a checkpoint written before they were recorded carries none of
        // them, and is not checked).
        if let Some(e) = &resume_environment {
            e.check(
                "resume_checkpoint: it was written",
                &info.config,
                &info.case_digest,
                &info.settings,
            )
            .map_err(Status::invalid_argument)?;
        }
        // Everything in it has the size the spec's (checked) config gives it: its optimizer
        // runs on its own embedded config, and a vector of the wrong length would fail the
        // job later, or abort the coordinator.
        let checkpoint = match checkpoint {
            None => None,
            Some(cp) => {
                Trainer::check_checkpoint(&cp, info.observation_size, info.action_size)
                    .and_then(|()| Trainer::check_checkpoint_scenarios(&cp, &spec.scenario_list()))
                    .map_err(|e| Status::invalid_argument(format!("resume_checkpoint: {e}")))?;
                let sealed =
                    tokio::task::spawn_blocking(move || crate::store::seal_checkpoint(&cp))
                        .await
                        .map_err(internal)?;
                Some(sealed)
            }
        };
        // Before anything is allocated for it: a job the coordinator cannot hold is refused,
        // never accepted to abort the process (then and at every restart).
        let need = spec.train.memory_estimate(
            info.observation_size,
            info.action_size,
            spec.scenario_list().len(),
        );
        let limit = self.0.config.max_job_memory_bytes;
        if need > limit {
            return Err(Status::resource_exhausted(format!(
                "{}: the job needs about {} MiB of coordinator memory, the limit is {} MiB \
                 (--max-job-memory-mib)",
                spec.train.memory_driver(),
                need >> 20,
                limit >> 20
            )));
        }
        // A parameter version must fit one message to the workers, and the policy file one
        // reply.
        VersionSize::of(&spec.train, info.observation_size, info.action_size)
            .check()
            .map_err(Status::resource_exhausted)?;
        let method = serde_json::to_value(spec.train.method)
            .ok()
            .and_then(|v| v.as_str().map(String::from))
            .unwrap_or_default();
        let job = self
            .0
            .store
            .create(
                req.name,
                spec_toml,
                info.case_digest,
                method,
                spec.train.iterations,
                checkpoint.as_deref(),
            )
            .map_err(internal)?;
        let id = job.snapshot().id;
        tracing::info!(job = %id, "job submitted");
        self.0.new_job.notify_one();
        Ok(Response::new(v1::SubmitReply { job_id: id }))
    }

    async fn get(&self, request: Request<v1::JobRef>) -> Result<Response<v1::JobStatus>, Status> {
        let j = job(&self.0, &request.into_inner().job_id)?;
        Ok(Response::new(j.snapshot().to_wire()))
    }

    async fn list(
        &self,
        request: Request<v1::ListRequest>,
    ) -> Result<Response<v1::JobList>, Status> {
        let req = request.into_inner();
        let size = match req.page_size {
            0 => DEFAULT_PAGE_SIZE,
            n if n as usize > MAX_PAGE_SIZE => {
                return Err(Status::invalid_argument(format!(
                    "page_size: at most {MAX_PAGE_SIZE}, got {n}"
                )))
            }
            n => n as usize,
        };
        let after = if req.page_token.is_empty() {
            0
        } else {
            req.page_token.parse::<u64>().map_err(|_| {
                Status::invalid_argument("page_token: not a token this coordinator gave")
            })?
        };
        let (page, more) = self.0.store.page(after, size);
        let next_page_token = match (more, page.last()) {
            (true, Some(j)) => j.snapshot().seq.to_string(),
            _ => String::new(),
        };
        let jobs = page.iter().map(|j| j.snapshot().to_wire()).collect();
        Ok(Response::new(v1::JobList {
            jobs,
            next_page_token,
        }))
    }

    type WatchStream = Pin<Box<dyn Stream<Item = Result<v1::Progress, Status>> + Send>>;

    async fn watch(
        &self,
        request: Request<v1::JobRef>,
    ) -> Result<Response<Self::WatchStream>, Status> {
        let j = job(&self.0, &request.into_inner().job_id)?;
        let (tx, rx) = tokio::sync::mpsc::channel(64);
        let mut changed = j.changed.subscribe();
        let mut stopping = self.0.stopping();
        tokio::spawn(async move {
            let mut sent = 0;
            loop {
                // Read the state before the history: a job that just ended has all its lines.
                let rec = j.snapshot();
                let lines: Vec<(u64, String)> = lock(&j.history)
                    .get(sent..)
                    .map(<[_]>::to_vec)
                    .unwrap_or_default();
                for (it, line) in lines {
                    sent += 1;
                    let p = v1::Progress {
                        iteration: it,
                        iterations: rec.iterations,
                        metrics_json: line,
                        final_status: None,
                    };
                    if tx.send(Ok(p)).await.is_err() {
                        return;
                    }
                }
                if rec.state.terminal() {
                    let _ = tx
                        .send(Ok(v1::Progress {
                            iteration: rec.iteration,
                            iterations: rec.iterations,
                            metrics_json: String::new(),
                            final_status: Some(rec.to_wire()),
                        }))
                        .await;
                    return;
                }
                // A shutdown ends the stream: the job stays running (a restart resumes it), and
                // the server's graceful stop waits for every open stream.
                tokio::select! {
                    r = changed.changed() => if r.is_err() {
                        return;
                    },
                    () = async { drop(stopping.wait_for(|s| *s).await) } => {
                        let _ = tx
                            .send(Err(Status::unavailable(
                                "the coordinator is shutting down (the job goes on when it \
                                 restarts: watch it again then)",
                            )))
                            .await;
                        return;
                    }
                }
            }
        });
        Ok(Response::new(Box::pin(
            tokio_stream::wrappers::ReceiverStream::new(rx),
        )))
    }

    async fn cancel(
        &self,
        request: Request<v1::JobRef>,
    ) -> Result<Response<v1::JobStatus>, Status> {
        let j = job(&self.0, &request.into_inner().job_id)?;
        // Decide under the record's lock: the runner moves Queued to Running under it too.
        let mut running = false;
        j.update(|r| match r.state {
            State::Queued => {
                r.state = State::Cancelled;
                r.message = "cancelled by a user before it ran".into();
            }
            State::Running => running = true,
            _ => {}
        })
        .map_err(internal)?;
        if running {
            j.cancel.send_replace(true);
            self.0.pool.withdraw(&j.snapshot().id);
        }
        Ok(Response::new(j.snapshot().to_wire()))
    }

    async fn get_policy(
        &self,
        request: Request<v1::JobRef>,
    ) -> Result<Response<v1::PolicyFile>, Status> {
        let j = job(&self.0, &request.into_inner().job_id)?;
        let (iteration, policy_json, final_) = policy_of(&j)?;
        Ok(Response::new(v1::PolicyFile {
            policy_json,
            iteration,
            r#final: final_,
        }))
    }

    async fn evaluate(
        &self,
        request: Request<v1::EvaluateRequest>,
    ) -> Result<Response<v1::EvaluateReply>, Status> {
        let req = request.into_inner();
        let budget = req.adaptation_budget as usize;
        if budget > MAX_ADAPTATION_BUDGET {
            return Err(Status::invalid_argument(format!(
                "adaptation_budget: at most {MAX_ADAPTATION_BUDGET} rollouts per scenario, got {budget}"
            )));
        }
        let j = job(&self.0, &req.job_id)?;
        let scenarios: Vec<FaultScenario> = match ScenarioSet::from_name(&req.scenarios) {
            Some(set) => set.scenarios(),
            None => vec![FaultScenario::by_id(&req.scenarios).ok_or_else(|| {
                Status::invalid_argument(format!(
                    "scenarios: '{}' is neither a set (train, test) nor a scenario id",
                    req.scenarios
                ))
            })?],
        };
        let (iteration, bytes, _) = policy_of(&j)?;
        let policy: TrainedPolicy = serde_json::from_slice(&bytes).map_err(internal)?;
        // Each evaluation holds its policy's parameters until it ends: bounded in number.
        let _slot = self.0.evaluations.try_acquire().map_err(|_| {
            Status::resource_exhausted(format!(
                "{MAX_EVALUATIONS} evaluations are running; try again when one has ended"
            ))
        })?;
        // An evaluation version: the policy's parameters, unperturbed, under an id no training
        // version uses.
        let version = (1u64 << 63) | self.0.next_eval_version();
        let ctx = es_core::work::VersionContext {
            version,
            seed: 0,
            sigma: 0.0,
            alpha: 1.0,
            basis_k: 0,
            basis: Vec::new(),
            params: policy.params.clone(),
            normalizer: policy.normalizer.clone(),
        };
        // Unpublished when this call ends, however it ends; training versions stay.
        let _published = j.publish_eval(&proto::convert::version_to_wire(&req.job_id, ctx));
        // Each scenario's latent by `fidvr evaluate`'s rule; the workers search where it says.
        let tasks: Vec<v1::Task> = scenarios
            .iter()
            .map(|s| {
                let plan = latent_plan(&policy, &s.id, budget);
                v1::Task {
                    version,
                    scenario_id: s.id.clone(),
                    latent: plan.latent,
                    evaluation: true,
                    adaptation_budget: plan.search_budget as u32,
                    ..Default::default()
                }
            })
            .collect();
        let (batch, rx) = self
            .0
            .pool
            .open(&req.job_id, tasks, policy.shape.observation);
        // A caller that goes away takes its tasks out of the pool with it.
        let _open = OpenEvaluation {
            pool: &self.0.pool,
            batch,
        };
        let outcomes = match rx.await {
            Ok(Ok(o)) => o,
            Ok(Err(BatchFailure::Withdrawn)) | Err(_) => {
                return Err(Status::aborted("the evaluation was withdrawn"))
            }
            Ok(Err(e)) => return Err(Status::internal(e.to_string())),
        };
        // The pool took only results that carry an evaluation.
        let evaluations: Vec<_> = outcomes.into_iter().filter_map(|o| o.evaluation).collect();
        let count = |f: fn(&EpisodeOutcome) -> bool| {
            evaluations.iter().filter(|e| f(&e.outcome)).count() as u32
        };
        let reply = v1::EvaluateReply {
            iteration,
            failed: count(|o| o.failed),
            failed_sustained: count(|o| o.failed_sustained == Some(true)),
            failed_paper_rule: count(|o| o.failed_paper_rule),
            mean_reward: evaluations.iter().map(|e| e.outcome.reward).sum::<f64>()
                / evaluations.len().max(1) as f64,
            adaptation_rollouts: evaluations
                .iter()
                .map(|e| e.adaptation_rollouts as u64)
                .sum(),
            results: scenarios
                .iter()
                .zip(&evaluations)
                .map(|(s, e)| v1::ScenarioResult {
                    scenario_id: s.id.clone(),
                    reward: e.outcome.reward,
                    failed: e.outcome.failed,
                    shed_mw: e.outcome.shed_mw,
                    evaluation: Some(proto::convert::evaluation_to_wire(e)),
                })
                .collect(),
        };
        Ok(Response::new(reply))
    }
}

/// An evaluation's batch, withdrawn when the `Evaluate` call ends (done or dropped).
struct OpenEvaluation<'a> {
    pool: &'a crate::pool::Pool,
    batch: u64,
}

impl Drop for OpenEvaluation<'_> {
    fn drop(&mut self) {
        self.pool.close(self.batch);
    }
}

fn worker_auth<T>(shared: &Shared, request: &Request<T>) -> Result<(), Status> {
    if shared.config.require_worker_cert {
        let has_cert = request.peer_certs().is_some_and(|c| !c.is_empty());
        if !has_cert {
            return Err(Status::unauthenticated(
                "workers must present a client certificate signed by the coordinator's client CA",
            ));
        }
    }
    Ok(())
}

#[tonic::async_trait]
impl Workers for WorkersService {
    async fn register(
        &self,
        request: Request<v1::RegisterRequest>,
    ) -> Result<Response<v1::RegisterReply>, Status> {
        worker_auth(&self.0, &request)?;
        let req = request.into_inner();
        if req.version != proto::VERSION {
            return Err(Status::failed_precondition(format!(
                "worker version {} differs from the coordinator's {}",
                req.version,
                proto::VERSION
            )));
        }
        let id = self.0.pool.register(req.cores, req.hostname.clone());
        tracing::info!(worker = %id, host = %req.hostname, cores = req.cores, "worker registered");
        Ok(Response::new(v1::RegisterReply {
            worker_id: id,
            heartbeat_ms: (self.0.pool.worker_timeout.as_millis() / 4).max(50) as u32,
        }))
    }

    async fn heartbeat(
        &self,
        request: Request<v1::HeartbeatRequest>,
    ) -> Result<Response<v1::HeartbeatReply>, Status> {
        worker_auth(&self.0, &request)?;
        let known = self.0.pool.heartbeat(&request.into_inner().worker_id);
        Ok(Response::new(v1::HeartbeatReply { reregister: !known }))
    }

    async fn lease(
        &self,
        request: Request<v1::LeaseRequest>,
    ) -> Result<Response<v1::LeaseReply>, Status> {
        worker_auth(&self.0, &request)?;
        let req = request.into_inner();
        if req.max_tasks == 0 || req.max_tasks > 4096 {
            return Err(Status::invalid_argument("max_tasks: 1 to 4096"));
        }
        let mut declared = Vec::new();
        let mut refused_jobs = Vec::new();
        for d in &req.ready_jobs {
            let Some(j) = self.0.store.get(&d.job_id) else {
                // Gone (a damaged record set aside): nothing to lease from it.
                continue;
            };
            let expected = j.case_digest();
            if d.case_digest != expected {
                refused_jobs.push(v1::RefusedJob {
                    job_id: d.job_id.clone(),
                    reason: format!(
                        "the worker's case files have digest {}, the coordinator's {}; refusing \
                         to mix them",
                        d.case_digest, expected
                    ),
                });
                continue;
            }
            declared.push((d.job_id.clone(), d.case_digest.clone()));
        }
        self.0.pool.declare(&req.worker_id, &declared);
        let store = &self.0.store;
        let outcome = self
            .0
            .pool
            .lease(&req.worker_id, req.max_tasks as usize, |id| {
                store.get(id).map(|j| j.case_digest())
            });
        let lease_ms = self.0.pool.lease_timeout.as_millis() as u32;
        let mut reply = match outcome {
            LeaseOutcome::Tasks(tasks) => v1::LeaseReply {
                tasks,
                lease_ms,
                ..Default::default()
            },
            LeaseOutcome::Join(job_id) => v1::LeaseReply {
                join_job: job_id,
                ..Default::default()
            },
            LeaseOutcome::Idle => v1::LeaseReply {
                retry_after_ms: 50,
                ..Default::default()
            },
            LeaseOutcome::UnknownWorker => v1::LeaseReply {
                reregister: true,
                ..Default::default()
            },
        };
        reply.refused_jobs = refused_jobs;
        Ok(Response::new(reply))
    }

    async fn report(
        &self,
        request: Request<v1::ReportRequest>,
    ) -> Result<Response<v1::ReportReply>, Status> {
        worker_auth(&self.0, &request)?;
        let req = request.into_inner();
        let r = self.0.pool.report(&req.worker_id, req.results);
        Ok(Response::new(v1::ReportReply {
            accepted: r.accepted,
            ignored: r.ignored,
            rejected: r.rejected,
            dropped: r.dropped,
        }))
    }

    async fn fetch_job(
        &self,
        request: Request<v1::JobRef>,
    ) -> Result<Response<v1::JobContext>, Status> {
        worker_auth(&self.0, &request)?;
        let j = job(&self.0, &request.into_inner().job_id)?;
        let rec = j.snapshot();
        Ok(Response::new(v1::JobContext {
            job_id: rec.id,
            spec_toml: rec.spec_toml.to_string(),
            case_digest: rec.case_digest,
        }))
    }

    async fn fetch_version(
        &self,
        request: Request<v1::VersionRef>,
    ) -> Result<Response<v1::EncodedVersion>, Status> {
        worker_auth(&self.0, &request)?;
        let req = request.into_inner();
        let j = job(&self.0, &req.job_id)?;
        let v = j.version(req.version).ok_or_else(|| {
            Status::not_found(format!(
                "job {} has no parameter version {} now",
                req.job_id, req.version
            ))
        })?;
        Ok(Response::new(v1::EncodedVersion { version_data: v }))
    }

    async fn leave(
        &self,
        request: Request<v1::LeaveRequest>,
    ) -> Result<Response<v1::LeaveReply>, Status> {
        worker_auth(&self.0, &request)?;
        let id = request.into_inner().worker_id;
        let returned = self.0.pool.leave(&id);
        tracing::info!(worker = %id, returned, "worker left");
        Ok(Response::new(v1::LeaveReply { returned }))
    }
}

/// What a job's parameter version puts in its message to the workers: the parameters, the
/// guided basis of the method (none for ES and ARS, whatever `optimizer.subspace` says) and
/// the frozen observation normalization; and what its policy file (`policy.json`, one
/// `GetPolicy` reply) takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct VersionSize {
    params: u64,
    basis_vectors: u64,
    bytes: u64,
    policy_file_bytes: u64,
}

/// Most bytes one `f64` takes in the policy file's JSON: the shortest round-trip form is at
/// most 24 characters (`-1.2345678901234567e-308`), and a comma.
const JSON_BYTES_PER_F64: u64 = 25;

/// Room in the policy file beyond the parameters and the normalizer: the shape, the mask,
/// the latent table (36 scenarios of a few values each) and the provenance.
const POLICY_FILE_OVERHEAD_BYTES: u64 = 64 << 10;

impl VersionSize {
    fn of(train: &es_core::train::TrainConfig, observation: usize, actions: usize) -> VersionSize {
        let params = train.policy_shape(observation, actions).n_params() as u64;
        let basis_vectors = train.guided_vectors() as u64;
        // f64 values: the parameters and each basis vector, then the normalizer's mean and
        // spread per observation.
        let bytes = params
            .saturating_mul(1 + basis_vectors)
            .saturating_add(2 * observation as u64)
            .saturating_mul(8);
        // The policy file is JSON: the parameters and the normalizer as text.
        let policy_file_bytes = params
            .saturating_add(2 * observation as u64)
            .saturating_mul(JSON_BYTES_PER_F64)
            .saturating_add(POLICY_FILE_OVERHEAD_BYTES);
        VersionSize {
            params,
            basis_vectors,
            bytes,
            policy_file_bytes,
        }
    }

    /// The most a version may take: 7/8 of a message, room for the framing.
    const LIMIT: u64 = (proto::MAX_MESSAGE_BYTES as u64) * 7 / 8;

    /// Whether the version fits one message and the policy file one reply; the refusal names
    /// the fields that size it.
    fn check(&self) -> Result<(), String> {
        if self.policy_file_bytes > Self::LIMIT {
            // Without a basis the JSON policy file, about three times the version, is what
            // outgrows a message first: refused now, not at `GetPolicy` after the training.
            return Err(format!(
                "policy.lstm / policy.fc: the policy file of {} parameters is up to {} MiB of \
                 JSON, more than a reply carries ({} MiB)",
                self.params,
                self.policy_file_bytes >> 20,
                Self::LIMIT >> 20
            ));
        }
        if self.bytes <= Self::LIMIT {
            return Ok(());
        }
        let (fields, what) = if self.basis_vectors == 0 {
            ("policy.lstm / policy.fc", String::new())
        } else {
            (
                "policy.lstm / policy.fc / optimizer.subspace",
                format!(" and a {}-vector subspace", self.basis_vectors),
            )
        };
        Err(format!(
            "{fields}: a parameter version of {} parameters{what} is {} MiB, more than a \
             message carries ({} MiB)",
            self.params,
            self.bytes >> 20,
            Self::LIMIT >> 20
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_version_counts_the_basis_only_for_the_guided_methods() {
        use es_core::train::TrainMethod;
        let mut spec = JobSpec::from_toml(include_str!("../../configs/smoke.toml"), None).unwrap();
        // About 1.4 M parameters: 11 MiB alone, 180 MiB with a 16-vector basis (a message
        // carries 56 MiB).
        spec.train.policy.lstm = 512;
        spec.train.policy.fc = 512;
        spec.train.optimizer.subspace = 16;
        let (obs, actions) = (154, 51);
        spec.train.method = TrainMethod::Ars;
        let ars = VersionSize::of(&spec.train, obs, actions);
        let n = spec.train.policy_shape(obs, actions).n_params() as u64;
        assert_eq!((ars.params, ars.basis_vectors), (n, 0));
        assert_eq!(ars.bytes, (n + 2 * obs as u64) * 8);
        // ARS sends no basis: its version fits, whatever optimizer.subspace says.
        assert_eq!(ars.check(), Ok(()));
        for m in [
            TrainMethod::GuidedEs,
            TrainMethod::GuidedMetaEs,
            TrainMethod::GuidedMetaEsMask,
            TrainMethod::GuidedMetaEsTam,
        ] {
            spec.train.method = m;
            let v = VersionSize::of(&spec.train, obs, actions);
            let n = spec.train.policy_shape(obs, actions).n_params() as u64;
            assert_eq!((v.params, v.basis_vectors), (n, 16), "{m:?}");
            assert_eq!(v.bytes, (17 * n + 2 * obs as u64) * 8, "{m:?}");
            let e = v.check().unwrap_err();
            assert!(
                e.starts_with("policy.lstm / policy.fc / optimizer.subspace: ")
                    && e.contains("and a 16-vector subspace"),
                "{m:?}: {e}"
            );
        }
        // Too large without a basis: the message names only the policy's fields. At
        // lstm = fc = 1024 (5.9 M parameters) the version (45 MiB) would fit a message, but
        // its JSON policy file (up to 141 MiB) would not fit the reply that hands it out.
        spec.train.method = TrainMethod::Ars;
        spec.train.policy.lstm = 1024;
        spec.train.policy.fc = 1024;
        let v = VersionSize::of(&spec.train, obs, actions);
        assert!(v.bytes <= VersionSize::LIMIT, "{v:?}");
        let e = v.check().unwrap_err();
        assert!(
            e.starts_with("policy.lstm / policy.fc: the policy file") && !e.contains("subspace"),
            "{e}"
        );
    }

    #[test]
    fn a_nan_in_a_spec_is_named_by_its_field() {
        // What `JobSpec::to_toml` writes for a NaN the checks let through: the spec does not
        // read back equal to itself, which was an INTERNAL error.
        let mut spec = JobSpec::from_toml(include_str!("../../configs/smoke.toml"), None).unwrap();
        spec.train.optimizer.alpha = f64::NAN;
        let text = spec.to_toml();
        assert!(JobSpec::from_toml(&text, None).ok() != Some(spec));
        assert_eq!(nan_field(&text).as_deref(), Some("optimizer.alpha"));
        let top = "iterations = 4\nrollout_length = -nan\n[policy]\nlstm = 8\n";
        assert_eq!(nan_field(top).as_deref(), Some("rollout_length"));
        let array = "[mso]\nbounds = [nan, 1.0]\n";
        assert_eq!(nan_field(array).as_deref(), Some("mso.bounds"));
        assert_eq!(nan_field("[environment]\nname = \"nano\"\n"), None);
    }
}
