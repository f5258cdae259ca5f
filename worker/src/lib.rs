//! # worker: runs rollout tasks for a coordinator
//!
//! A worker registers, leases tasks (enough for every thread to have one running and one
//! waiting, so a thread never idles through the report and lease round trips between two
//! episodes), rebuilds each task's
//! perturbed parameters from the published version (seed, noise scale, guided basis: fetched
//! once per version, not per task), runs the full episode on its own copy of the environment,
//! and reports the outcome. Simulation runs on plain OS threads, one episode per thread and
//! one environment per thread; the async runtime only moves messages, so it never blocks.
//!
//! Case files are read from the worker's own working directory (or the embedded defaults);
//! before it gets any task of a job, the worker declares their digest and the coordinator
//! refuses a mismatch. When the coordinator goes away the worker reconnects with backoff and
//! registers again; results it could not deliver are delivered then. On shutdown it stops
//! leasing, takes the waiting tasks off its queue unstarted, finishes what it runs (up to a
//! drain timeout), reports, and gives back any lease left (the unstarted ones included).
//!
//! Architecture invariant: the worker knows the coordinator only through `proto`.

use std::collections::{HashMap, HashSet, VecDeque};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use es_core::evaluation::{evaluate_planned, LatentPlan, MAX_ADAPTATION_BUDGET};
use es_core::mso::LatentTable;
use es_core::policy::PolicyShape;
use es_core::train::TrainedPolicy;
use es_core::work::{RolloutSettings, RolloutTask, TaskOutcome, TaskRunner, VersionContext};
use proto::auth::BearerToken;
use proto::job::JobSpec;
use proto::v1;
use proto::v1::workers_client::WorkersClient;
use sim_core::env::{Environment, FidvrEnv};
use sim_core::scenario::{FaultScenario, ScenarioSet};
use tokio::sync::watch;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity};
use tonic::{Code, Status};

/// How a worker runs.
#[derive(Debug, Clone)]
pub struct WorkerConfig {
    /// Coordinator URL (`http://host:port`, or `https://` with TLS).
    pub coordinator: String,
    /// Simulation threads (one episode each); 0 is taken as 1.
    pub threads: usize,
    /// CA (PEM) to verify the coordinator's certificate.
    pub ca: Option<Vec<u8>>,
    /// Client certificate and key (PEM).
    pub identity: Option<(Vec<u8>, Vec<u8>)>,
    /// Server name to verify (default: the URL's host).
    pub domain: Option<String>,
    /// Bearer token of the worker API.
    pub token: Option<String>,
    /// On shutdown, wait at most this long for running episodes.
    pub drain_timeout: Duration,
    /// Give up when the coordinator has been unreachable this long (none: never).
    pub give_up_after: Option<Duration>,
}

impl WorkerConfig {
    /// Defaults for a coordinator URL.
    pub fn new(coordinator: impl Into<String>, threads: usize) -> WorkerConfig {
        WorkerConfig {
            coordinator: coordinator.into(),
            threads: threads.max(1),
            ca: None,
            identity: None,
            domain: None,
            token: None,
            drain_timeout: Duration::from_secs(30),
            give_up_after: None,
        }
    }
}

/// A worker that cannot go on.
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    /// Bad settings (URL, TLS material).
    #[error("{0}")]
    Config(String),
    /// The coordinator refused the worker for good.
    #[error("refused by the coordinator: {0}")]
    Refused(String),
    /// Shut down while the coordinator was unreachable (not an error for `run`).
    #[error("stopped while the coordinator was unreachable")]
    Stopped,
    /// The coordinator stayed unreachable.
    #[error("the coordinator at {url} has been unreachable for {seconds:.0} s: {message}")]
    Unreachable {
        /// URL.
        url: String,
        /// How long.
        seconds: f64,
        /// Last error.
        message: String,
    },
}

type Client = WorkersClient<InterceptedService<Channel, BearerToken>>;

/// Everything a worker knows of one job.
struct JobData {
    id: String,
    digest: String,
    shape: PolicyShape,
    settings: RolloutSettings,
    env: sim_core::env::EnvConfig,
    /// The environment's description (what evaluation tasks judge episodes by).
    info: sim_core::env::EnvInfo,
    /// The training and test sets, looked up by id (any other id `FaultScenario::by_id`
    /// knows, such as `pf1/no-fault`, is resolved when a task names it).
    scenarios: HashMap<String, FaultScenario>,
}

impl JobData {
    /// The scenario a task names: every id the coordinator resolves.
    fn scenario(&self, id: &str) -> Option<std::borrow::Cow<'_, FaultScenario>> {
        match self.scenarios.get(id) {
            Some(s) => Some(std::borrow::Cow::Borrowed(s)),
            None => FaultScenario::by_id(id).map(std::borrow::Cow::Owned),
        }
    }
}

impl JobData {
    fn build(ctx: &v1::JobContext) -> Result<JobData, String> {
        let spec = JobSpec::from_toml(&ctx.spec_toml, None).map_err(|e| e.to_string())?;
        // The coordinator sends every case text inline; a path in a spec is never opened here,
        // whoever wrote it.
        let env = FidvrEnv::from_inline(&spec.env).map_err(|e| e.to_string())?;
        let info = env.info();
        let index = info.action_voltage_index()?;
        let shape = spec
            .train
            .policy_shape(env.observation_size(), env.action_size());
        let scenarios = [ScenarioSet::Train, ScenarioSet::Test]
            .iter()
            .flat_map(|s| s.scenarios())
            .map(|s| (s.id.clone(), s))
            .collect();
        Ok(JobData {
            id: ctx.job_id.clone(),
            digest: info.case_digest.clone(),
            shape,
            settings: spec.train.rollout_settings(index),
            env: spec.env,
            info: info.clone(),
            scenarios,
        })
    }
}

struct Work {
    task: v1::Task,
    job: Arc<JobData>,
    version: Arc<VersionContext>,
}

/// One simulation thread: its environment and runner, rebuilt when the job changes.
fn simulation_thread(
    queue: Arc<Mutex<mpsc::Receiver<Work>>>,
    results: tokio::sync::mpsc::UnboundedSender<v1::TaskResult>,
) {
    let mut current: Option<(Arc<JobData>, FidvrEnv, TaskRunner)> = None;
    loop {
        let work = {
            let q = queue.lock().unwrap_or_else(|e| e.into_inner());
            match q.recv() {
                Ok(w) => w,
                Err(_) => return,
            }
        };
        // A panic in the simulation (a bug, or a task no check foresaw) becomes this task's
        // error; the thread, the worker and its other tasks go on. The environment it left
        // behind may be half-stepped, so it is rebuilt for the next task.
        let result = guarded(|| run_one(&mut current, &work)).unwrap_or_else(|panicked| {
            current = None;
            tracing::error!(job = %work.task.job_id, scenario = %work.task.scenario_id, "{panicked}");
            Err(panicked.to_string())
        });
        let r = match result {
            Ok(r) => r,
            Err(message) => v1::TaskResult {
                job_id: work.task.job_id.clone(),
                batch: work.task.batch,
                index: work.task.index,
                error: message,
                ..Default::default()
            },
        };
        if results.send(r).is_err() {
            return;
        }
    }
}

/// A task whose simulation panicked, with the panic's message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("the simulation panicked: {0}")]
struct Panicked(String);

/// Runs one task's work; a panic comes back as [`Panicked`] instead of unwinding the thread.
fn guarded<T>(work: impl FnOnce() -> T) -> Result<T, Panicked> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(work)).map_err(|p| {
        Panicked(
            p.downcast_ref::<&str>()
                .map(|s| (*s).to_string())
                .or_else(|| p.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "no message".into()),
        )
    })
}

fn run_one(
    current: &mut Option<(Arc<JobData>, FidvrEnv, TaskRunner)>,
    work: &Work,
) -> Result<v1::TaskResult, String> {
    // Keyed by the job's data itself, not its id: a worker that registers anew (a restarted
    // or another coordinator) builds its jobs again, and a job id may then be another job.
    if !current
        .as_ref()
        .is_some_and(|c| Arc::ptr_eq(&c.0, &work.job))
    {
        *current = None;
        let env = FidvrEnv::from_inline(&work.job.env).map_err(|e| e.to_string())?;
        *current = Some((work.job.clone(), env, TaskRunner::new(work.job.shape)));
    }
    let (_, env, runner) = current.as_mut().expect("set above");
    let t = &work.task;
    let scenario = work
        .job
        .scenario(&t.scenario_id)
        .ok_or_else(|| format!("unknown scenario '{}'", t.scenario_id))?;
    let scenario = scenario.as_ref();
    if t.latent.len() != work.job.shape.latent {
        return Err(format!(
            "latent of {} values, the policy reads {}",
            t.latent.len(),
            work.job.shape.latent
        ));
    }
    if t.evaluation {
        return evaluate(env, work, scenario).map(|o| proto::convert::outcome_to_wire(t, &o));
    }
    let task = RolloutTask {
        perturbation: t.perturbation.as_ref().map(|p| (p.direction, p.sign)),
        scenario: 0,
        latent: t.latent.clone(),
        record_stats: t.record_stats,
    };
    let outcome = runner
        .run(env, &work.version, &work.job.settings, scenario, &task)
        .map_err(|e| e.to_string())?;
    Ok(proto::convert::outcome_to_wire(t, &outcome))
}

/// An evaluation task: the version's parameters with the job's mask, the coordinator's plan
/// for the latent, and `es_core::evaluation`, as `fidvr evaluate` runs it.
fn evaluate(
    env: &mut FidvrEnv,
    work: &Work,
    scenario: &FaultScenario,
) -> Result<TaskOutcome, String> {
    let t = &work.task;
    let budget = t.adaptation_budget as usize;
    if budget > MAX_ADAPTATION_BUDGET {
        return Err(format!(
            "adaptation budget {budget}: at most {MAX_ADAPTATION_BUDGET}"
        ));
    }
    let shape = work.job.shape;
    let policy = Arc::new(TrainedPolicy {
        shape,
        params: work.version.params.clone(),
        normalizer: work.version.normalizer.clone(),
        mask: work.job.settings.mask,
        latents: LatentTable::new(shape.latent, []),
        provenance: None,
    });
    let plan = LatentPlan {
        latent: t.latent.clone(),
        search_budget: budget,
    };
    let e = evaluate_planned(env, &work.job.info, policy, scenario, &plan)
        .map_err(|e| e.to_string())?;
    let o = &e.outcome;
    Ok(TaskOutcome {
        reward: o.reward,
        failed: o.failed,
        steps: o.steps as u32,
        shed_mw: o.shed_mw,
        stats: None,
        evaluation: Some(e),
    })
}

async fn connect(
    config: &WorkerConfig,
    stop: &watch::Receiver<bool>,
) -> Result<Client, WorkerError> {
    let mut stop = stop.clone();
    let mut endpoint = Endpoint::from_shared(config.coordinator.clone())
        .map_err(|e| WorkerError::Config(format!("coordinator URL: {e}")))?
        .connect_timeout(Duration::from_secs(5))
        .tcp_nodelay(true)
        .initial_stream_window_size(Some(8 << 20))
        .initial_connection_window_size(Some(32 << 20));
    if config.coordinator.starts_with("https://") || config.ca.is_some() {
        let mut tls = ClientTlsConfig::new();
        if let Some(ca) = &config.ca {
            tls = tls.ca_certificate(Certificate::from_pem(ca));
        }
        if let Some((cert, key)) = &config.identity {
            tls = tls.identity(Identity::from_pem(cert, key));
        }
        if let Some(d) = &config.domain {
            tls = tls.domain_name(d.clone());
        }
        endpoint = endpoint
            .tls_config(tls)
            .map_err(|e| WorkerError::Config(format!("TLS: {e}")))?;
    }
    let token = BearerToken::new(config.token.as_deref()).map_err(WorkerError::Config)?;
    let first_failure = Instant::now();
    let mut delay = Duration::from_millis(100);
    loop {
        match endpoint.connect().await {
            Ok(ch) => {
                return Ok(WorkersClient::with_interceptor(ch, token)
                    .max_decoding_message_size(proto::MAX_MESSAGE_BYTES)
                    .max_encoding_message_size(proto::MAX_MESSAGE_BYTES))
            }
            Err(e) => {
                let waited = first_failure.elapsed();
                if config.give_up_after.is_some_and(|g| waited > g) {
                    return Err(WorkerError::Unreachable {
                        url: config.coordinator.clone(),
                        seconds: waited.as_secs_f64(),
                        message: format!("{e:?}"),
                    });
                }
                if *stop.borrow() {
                    return Err(WorkerError::Stopped);
                }
                tracing::warn!(
                    "cannot reach the coordinator at {} ({e}); retrying in {delay:?}",
                    config.coordinator
                );
                // A shutdown while the coordinator is away ends the wait (and the worker).
                tokio::select! {
                    _ = tokio::time::sleep(delay) => {}
                    _ = stop.changed() => {}
                }
                delay = (delay * 2).min(Duration::from_secs(5));
            }
        }
    }
}

fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_string())
        .unwrap_or_else(|_| "unknown".into())
}

async fn register(client: &mut Client, threads: usize) -> Result<(String, Duration), Status> {
    let reply = client
        .register(v1::RegisterRequest {
            cores: threads as u32,
            version: proto::VERSION.into(),
            hostname: hostname(),
        })
        .await?
        .into_inner();
    Ok((
        reply.worker_id,
        Duration::from_millis(u64::from(reply.heartbeat_ms.max(20))),
    ))
}

fn transient(s: &Status) -> bool {
    matches!(
        s.code(),
        Code::Unavailable
            | Code::Unknown
            | Code::Cancelled
            | Code::DeadlineExceeded
            | Code::Internal
    )
}

/// Runs until `shutdown` turns true (then drains) or the coordinator refuses the worker.
///
/// # Errors
/// Bad settings, a refusal, or a coordinator unreachable for longer than allowed.
pub async fn run(config: WorkerConfig, shutdown: watch::Receiver<bool>) -> Result<(), WorkerError> {
    match run_until_stopped(config, shutdown).await {
        Err(WorkerError::Stopped) => Ok(()),
        other => other,
    }
}

/// Why one round of the worker loop ended early.
enum Step {
    /// An RPC failed.
    Rpc(Status),
    /// The coordinator does not know this worker (it restarted, or dropped it).
    Reregister,
    /// The worker gave its leases back while shutting down.
    Left,
}

impl From<Status> for Step {
    fn from(s: Status) -> Step {
        Step::Rpc(s)
    }
}

async fn run_until_stopped(
    config: WorkerConfig,
    mut shutdown: watch::Receiver<bool>,
) -> Result<(), WorkerError> {
    let threads = config.threads.max(1);
    let (work_tx, work_rx) = mpsc::channel::<Work>();
    let work_rx = Arc::new(Mutex::new(work_rx));
    let (result_tx, mut result_rx) = tokio::sync::mpsc::unbounded_channel();
    let mut handles = Vec::new();
    for k in 0..threads {
        let (q, r) = (work_rx.clone(), result_tx.clone());
        handles.push(
            std::thread::Builder::new()
                .name(format!("fidvr-sim-{k}"))
                .spawn(move || simulation_thread(q, r))
                .map_err(|e| WorkerError::Config(format!("cannot start a thread: {e}")))?,
        );
    }
    drop(result_tx);
    let mut client = connect(&config, &shutdown).await?;
    let (mut worker_id, mut heartbeat_every) = loop {
        match register(&mut client, threads).await {
            Ok(r) => break r,
            Err(s) if transient(&s) => {
                tokio::time::sleep(Duration::from_millis(200)).await;
                client = connect(&config, &shutdown).await?;
            }
            Err(s) => return Err(WorkerError::Refused(s.message().to_string())),
        }
    };
    tracing::info!(worker = %worker_id, threads, "registered with {}", config.coordinator);
    let mut jobs: HashMap<String, Arc<JobData>> = HashMap::new();
    let mut refused: HashSet<String> = HashSet::new();
    let mut versions: VecDeque<((String, u64), Arc<VersionContext>)> = VecDeque::new();
    let mut undelivered: Vec<v1::TaskResult> = Vec::new();
    let mut in_flight = 0usize;
    let mut last_heartbeat = Instant::now();
    let mut draining: Option<Instant> = None;
    loop {
        while let Ok(r) = result_rx.try_recv() {
            in_flight -= 1;
            undelivered.push(r);
        }
        if draining.is_none() && *shutdown.borrow() {
            tracing::info!(worker = %worker_id, in_flight, "shutting down: finishing running episodes");
            draining = Some(Instant::now());
        }
        if draining.is_some() {
            // Waiting tasks are not started: `Leave` gives their leases back. An idle thread
            // holds the queue's lock while it waits in `recv`, and then the queue is empty,
            // so a failed `try_lock` leaves nothing behind.
            if let Ok(q) = work_rx.try_lock() {
                while q.try_recv().is_ok() {
                    in_flight -= 1;
                }
            }
        }
        // Every RPC below may find the coordinator gone: reconnect and register again.
        let step: Result<(), Step> = async {
            if !undelivered.is_empty() {
                let r = client
                    .report(v1::ReportRequest {
                        worker_id: worker_id.clone(),
                        results: undelivered.clone(),
                    })
                    .await?
                    .into_inner();
                undelivered.clear();
                last_heartbeat = Instant::now();
                if r.rejected > 0 {
                    tracing::error!(worker = %worker_id, rejected = r.rejected, "the coordinator rejected results of this worker as invalid");
                }
                if r.dropped {
                    return Err(Step::Reregister);
                }
            }
            if last_heartbeat.elapsed() >= heartbeat_every {
                let r = client
                    .heartbeat(v1::HeartbeatRequest {
                        worker_id: worker_id.clone(),
                    })
                    .await?
                    .into_inner();
                last_heartbeat = Instant::now();
                if r.reregister {
                    return Err(Step::Reregister);
                }
            }
            if let Some(since) = draining {
                if in_flight == 0 || since.elapsed() > config.drain_timeout {
                    let r = client
                        .leave(v1::LeaveRequest {
                            worker_id: worker_id.clone(),
                        })
                        .await?
                        .into_inner();
                    tracing::info!(worker = %worker_id, returned = r.returned, "left the coordinator");
                    return Err(Step::Left);
                }
                wait_for_result(&mut result_rx, &mut in_flight, &mut undelivered, heartbeat_every).await;
                return Ok(());
            }
            // One task running and one waiting per thread: the next episode starts as the
            // last ends, not after a report and a lease (a few hundred microseconds each on
            // loopback, a whole round trip across a cluster).
            let free = (2 * threads).saturating_sub(in_flight);
            if free == 0 {
                wait_for_result(&mut result_rx, &mut in_flight, &mut undelivered, heartbeat_every).await;
                return Ok(());
            }
            let ready_jobs = jobs
                .values()
                .map(|j| v1::JobDigest {
                    job_id: j.id.clone(),
                    case_digest: j.digest.clone(),
                })
                .collect();
            let reply = match client
                .lease(v1::LeaseRequest {
                    worker_id: worker_id.clone(),
                    // The coordinator refuses requests for more than 4096.
                    max_tasks: free.min(4096) as u32,
                    ready_jobs,
                })
                .await
            {
                Ok(r) => r.into_inner(),
                Err(s) => return Err(Step::Rpc(s)),
            };
            last_heartbeat = Instant::now();
            if reply.reregister {
                return Err(Step::Reregister);
            }
            if !reply.refused_jobs.is_empty() {
                // Our case files differ for these jobs: never declare them again.
                for r in &reply.refused_jobs {
                    tracing::error!(worker = %worker_id, job = %r.job_id, "{}", r.reason);
                    refused.insert(r.job_id.clone());
                }
                jobs.retain(|id, _| !refused.contains(id));
            }
            if !reply.join_job.is_empty() {
                let id = reply.join_job;
                if refused.contains(&id) {
                    tokio::time::sleep(Duration::from_millis(500)).await;
                    return Ok(());
                }
                let ctx = client
                    .fetch_job(v1::JobRef { job_id: id.clone() })
                    .await?
                    .into_inner();
                let built = tokio::task::spawn_blocking(move || JobData::build(&ctx))
                    .await
                    .map_err(|e| Status::internal(e.to_string()))
                    .map_err(Step::Rpc)?;
                match built {
                    Ok(j) => {
                        tracing::info!(worker = %worker_id, job = %id, "joined job");
                        jobs.insert(id, Arc::new(j));
                    }
                    Err(e) => {
                        tracing::error!(worker = %worker_id, job = %id, "cannot run this job here: {e}");
                        refused.insert(id);
                    }
                }
                return Ok(());
            }
            if reply.tasks.is_empty() {
                let wait = Duration::from_millis(u64::from(reply.retry_after_ms.clamp(10, 1000)));
                wait_for_result(&mut result_rx, &mut in_flight, &mut undelivered, wait).await;
                return Ok(());
            }
            for task in reply.tasks {
                let Some(job) = jobs.get(&task.job_id).cloned() else {
                    continue;
                };
                let key = (task.job_id.clone(), task.version);
                let version = match versions.iter().find(|(k, _)| *k == key) {
                    Some((_, v)) => v.clone(),
                    None => {
                        let data = match client
                            .fetch_version(v1::VersionRef {
                                job_id: task.job_id.clone(),
                                version: task.version,
                            })
                            .await
                        {
                            Ok(d) => d.into_inner(),
                            // A stale task (its iteration closed): drop it.
                            Err(s) if s.code() == Code::NotFound => continue,
                            Err(s) => return Err(Step::Rpc(s)),
                        };
                        let checked = proto::convert::decode_version(data).and_then(|v| {
                            v.check(job.shape.n_params(), job.shape.observation)
                                .map(|()| v)
                                .map_err(|e| e.to_string())
                        });
                        let v = match checked {
                            Ok(v) => Arc::new(v),
                            Err(e) => {
                                undelivered.push(v1::TaskResult {
                                    job_id: task.job_id.clone(),
                                    batch: task.batch,
                                    index: task.index,
                                    error: format!("parameter version {}: {e}", task.version),
                                    ..Default::default()
                                });
                                continue;
                            }
                        };
                        versions.push_back((key, v.clone()));
                        if versions.len() > 8 {
                            versions.pop_front();
                        }
                        v
                    }
                };
                if work_tx.send(Work { task, job, version }).is_err() {
                    return Err(Step::Rpc(Status::internal("the simulation threads stopped")));
                }
                in_flight += 1;
            }
            Ok(())
        }
        .await;
        // A worker that registers anew forgets what it knew of jobs and versions: the
        // coordinator may have restarted (evaluation version ids start again) or be another one
        // (job ids too).
        let forget =
            |jobs: &mut HashMap<String, Arc<JobData>>,
             refused: &mut HashSet<String>,
             versions: &mut VecDeque<((String, u64), Arc<VersionContext>)>| {
                jobs.clear();
                refused.clear();
                versions.clear();
            };
        match step {
            Ok(()) => {}
            Err(Step::Left) => break,
            Err(Step::Reregister) => {
                tracing::warn!(worker = %worker_id, "the coordinator does not know this worker: registering again");
                (worker_id, heartbeat_every) =
                    reregister(&config, &mut client, threads, &shutdown).await?;
                forget(&mut jobs, &mut refused, &mut versions);
            }
            Err(Step::Rpc(s)) if transient(&s) && draining.is_some() => {
                // Nobody to give the leases back to: the coordinator re-issues them when it
                // notices this worker is gone.
                tracing::warn!(worker = %worker_id, "the coordinator is gone while shutting down ({}): exiting", s.message());
                break;
            }
            Err(Step::Rpc(s)) if transient(&s) => {
                tracing::warn!(worker = %worker_id, "lost the coordinator ({}): reconnecting", s.message());
                client = connect(&config, &shutdown).await?;
                (worker_id, heartbeat_every) =
                    reregister(&config, &mut client, threads, &shutdown).await?;
                forget(&mut jobs, &mut refused, &mut versions);
            }
            Err(Step::Rpc(s)) => return Err(WorkerError::Refused(s.message().to_string())),
        }
        if draining.is_none() {
            // Wake promptly on shutdown even while idle.
            if shutdown.has_changed().unwrap_or(false) {
                let _ = shutdown.borrow_and_update();
            }
        }
    }
    drop(work_tx);
    for h in handles {
        if in_flight == 0 {
            let _ = h.join();
        }
    }
    Ok(())
}

async fn reregister(
    config: &WorkerConfig,
    client: &mut Client,
    threads: usize,
    stop: &watch::Receiver<bool>,
) -> Result<(String, Duration), WorkerError> {
    let started = Instant::now();
    loop {
        match register(client, threads).await {
            Ok(r) => {
                tracing::info!(worker = %r.0, "registered again");
                return Ok(r);
            }
            Err(s) if transient(&s) => {
                if config.give_up_after.is_some_and(|g| started.elapsed() > g) {
                    return Err(WorkerError::Unreachable {
                        url: config.coordinator.clone(),
                        seconds: started.elapsed().as_secs_f64(),
                        message: s.message().to_string(),
                    });
                }
                tokio::time::sleep(Duration::from_millis(200)).await;
                *client = connect(config, stop).await?;
            }
            Err(s) => return Err(WorkerError::Refused(s.message().to_string())),
        }
    }
}

async fn wait_for_result(
    rx: &mut tokio::sync::mpsc::UnboundedReceiver<v1::TaskResult>,
    in_flight: &mut usize,
    undelivered: &mut Vec<v1::TaskResult>,
    timeout: Duration,
) {
    if let Ok(Some(r)) = tokio::time::timeout(timeout, rx.recv()).await {
        *in_flight -= 1;
        undelivered.push(r);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panicking_task_becomes_its_error_and_the_thread_goes_on() {
        let r = guarded(|| {
            let v: Vec<u32> = Vec::new();
            v[3]
        });
        let e = r.unwrap_err();
        assert!(e.0.contains("index out of bounds"), "{e}");
        assert!(
            e.to_string().starts_with("the simulation panicked: "),
            "{e}"
        );
        let r: Result<u32, Panicked> = guarded(|| panic!("custom {}", 7));
        assert_eq!(r, Err(Panicked("custom 7".into())));
        assert_eq!(guarded(|| 5), Ok(5));
    }
}
