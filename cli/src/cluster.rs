//! The cluster commands: `coordinator`, `worker`, `submit`, `watch`, `jobs`, `fetch-policy`,
//! `cancel`, and the job-API client they share with local training.

use std::io::IsTerminal;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{anyhow, Context};
use proto::auth::BearerToken;
use proto::v1;
use proto::v1::jobs_client::JobsClient;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint};

use sim_core::scenario::FaultScenario;

use crate::evaluate::{write_csv, Outcome};
use crate::Failure;

fn read_file(path: &Path) -> anyhow::Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))
}

pub(crate) fn read_token(path: Option<&Path>, env: &str) -> anyhow::Result<Option<String>> {
    if let Some(p) = path {
        let t =
            std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
        let t = t.trim().to_string();
        if t.is_empty() {
            return Err(anyhow!("{} is empty", p.display()));
        }
        return Ok(Some(t));
    }
    Ok(std::env::var(env).ok().filter(|t| !t.trim().is_empty()))
}

/// A tokio runtime for a command.
pub(crate) fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")
}

/// Resolves on SIGTERM or Ctrl-C.
pub(crate) async fn termination() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = term.recv() => {}
                    _ = tokio::signal::ctrl_c() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

// ---------------------------------------------------------------------------------------------
// The job API client.

/// How to reach the job API.
#[derive(Debug, Clone, clap::Args)]
pub struct ClientArgs {
    /// Coordinator URL: http://HOST:PORT, or https://HOST:PORT with TLS.
    #[arg(long, value_name = "URL")]
    coordinator: String,
    /// CA certificate (PEM) that signed the coordinator's certificate.
    #[arg(long, value_name = "FILE")]
    ca: Option<PathBuf>,
    /// Server name to verify in its certificate (default: the URL's host).
    #[arg(long, value_name = "NAME")]
    tls_domain: Option<String>,
    /// File with the job API's bearer token (default: $FIDVR_JOB_TOKEN).
    #[arg(long, value_name = "FILE")]
    token_file: Option<PathBuf>,
}

pub(crate) type Jobs = JobsClient<InterceptedService<Channel, BearerToken>>;

/// Connects to the job API.
pub(crate) async fn jobs_client(
    url: &str,
    ca: Option<Vec<u8>>,
    domain: Option<String>,
    token: Option<String>,
) -> anyhow::Result<Jobs> {
    let mut endpoint = Endpoint::from_shared(url.to_string())
        .with_context(|| format!("coordinator URL {url:?}"))?
        .connect_timeout(Duration::from_secs(10));
    if url.starts_with("https://") || ca.is_some() {
        let mut tls = ClientTlsConfig::new();
        if let Some(ca) = ca {
            tls = tls.ca_certificate(Certificate::from_pem(ca));
        }
        if let Some(d) = domain {
            tls = tls.domain_name(d);
        }
        endpoint = endpoint.tls_config(tls).context("TLS")?;
    }
    let channel = endpoint
        .connect()
        .await
        .with_context(|| format!("cannot reach the coordinator at {url}"))?;
    let bearer = BearerToken::new(token.as_deref()).map_err(|e| anyhow!(e))?;
    Ok(JobsClient::with_interceptor(channel, bearer)
        .max_decoding_message_size(proto::MAX_MESSAGE_BYTES))
}

impl ClientArgs {
    async fn connect(&self) -> anyhow::Result<Jobs> {
        let ca = self.ca.as_deref().map(read_file).transpose()?;
        let token = read_token(self.token_file.as_deref(), "FIDVR_JOB_TOKEN")?;
        jobs_client(&self.coordinator, ca, self.tls_domain.clone(), token).await
    }
}

fn status_error(s: tonic::Status) -> Failure {
    let e = anyhow!("{}: {}", code_name(s.code()), s.message());
    match s.code() {
        tonic::Code::InvalidArgument
        | tonic::Code::NotFound
        | tonic::Code::Unauthenticated
        | tonic::Code::PermissionDenied
        | tonic::Code::FailedPrecondition => Failure::Input(e),
        _ => Failure::Computation(e),
    }
}

fn code_name(c: tonic::Code) -> &'static str {
    match c {
        tonic::Code::InvalidArgument => "INVALID_ARGUMENT",
        tonic::Code::NotFound => "NOT_FOUND",
        tonic::Code::Unauthenticated => "UNAUTHENTICATED",
        tonic::Code::PermissionDenied => "PERMISSION_DENIED",
        tonic::Code::FailedPrecondition => "FAILED_PRECONDITION",
        tonic::Code::Unavailable => "UNAVAILABLE",
        tonic::Code::Aborted => "ABORTED",
        _ => "ERROR",
    }
}

/// A job's state as a word.
pub(crate) fn state_name(s: i32) -> &'static str {
    match v1::JobState::try_from(s).unwrap_or(v1::JobState::Unspecified) {
        v1::JobState::Queued => "queued",
        v1::JobState::Running => "running",
        v1::JobState::Succeeded => "succeeded",
        v1::JobState::Failed => "failed",
        v1::JobState::Cancelled => "cancelled",
        v1::JobState::Unspecified => "unknown",
    }
}

// ---------------------------------------------------------------------------------------------
// fidvr coordinator

/// Arguments of `fidvr coordinator`.
#[derive(Debug, clap::Args)]
pub struct CoordinatorArgs {
    /// gRPC address (both services), e.g. 0.0.0.0:7070; port 0 picks a free one (written to
    /// STATE_DIR/endpoints.json).
    #[arg(long, value_name = "ADDR:PORT")]
    listen: SocketAddr,
    /// Jobs, checkpoints and policies; a restart on the same directory resumes running jobs.
    #[arg(long, value_name = "DIR")]
    state_dir: PathBuf,
    /// HTTP address of /metrics, /healthz and /readyz.
    #[arg(long, value_name = "ADDR:PORT")]
    http_listen: Option<SocketAddr>,
    /// A directory whose case files jobs may name by relative path (`fidvr submit
    /// --data-dir-files`); read-only, regular files of at most 2 MiB. Without it the
    /// coordinator opens no file a job names: clients send case texts inline.
    #[arg(long, value_name = "DIR")]
    data_dir: Option<PathBuf>,
    /// Server certificate (PEM): TLS on both services.
    #[arg(long, value_name = "FILE", requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// Server key (PEM).
    #[arg(long, value_name = "FILE", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// CA (PEM) that worker client certificates must chain to.
    #[arg(long, value_name = "FILE", requires = "tls_cert")]
    client_ca: Option<PathBuf>,
    /// Workers must present a client certificate signed by --client-ca.
    #[arg(long, requires = "client_ca")]
    require_worker_cert: bool,
    /// File with the job API's bearer token (default: $FIDVR_JOB_TOKEN).
    #[arg(long, value_name = "FILE")]
    job_token_file: Option<PathBuf>,
    /// File with the worker API's bearer token (default: $FIDVR_WORKER_TOKEN).
    #[arg(long, value_name = "FILE")]
    worker_token_file: Option<PathBuf>,
    /// Serve beyond loopback without TLS, a job token or a worker credential (each missing one
    /// is refused otherwise): only on a network where cleartext tokens and open APIs are
    /// acceptable.
    #[arg(long)]
    allow_insecure: bool,
    /// A leased task is re-issued after this many seconds, whatever the worker's heartbeats
    /// (they keep it registered, not its leases).
    #[arg(long, value_name = "S", default_value_t = 600.0)]
    lease_timeout_s: f64,
    /// A worker silent for this many seconds is lost and its leases re-issued.
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    worker_timeout_s: f64,
    /// Most coordinator memory one job may need (estimated from its policy size, directions,
    /// scenarios and subspace before it is accepted), MiB.
    #[arg(long, value_name = "MIB", default_value_t = coordinator::DEFAULT_MAX_JOB_MEMORY_MIB)]
    max_job_memory_mib: u64,
    /// Largest submission decoded, MiB: a job spec and the checkpoint it resumes from (a
    /// guided run's checkpoint is about 20 x 2k bytes per policy parameter, k the subspace).
    #[arg(long, value_name = "MIB", default_value_t = (proto::MAX_SUBMIT_BYTES >> 20) as u64)]
    max_submit_mib: u64,
}

/// Runs `fidvr coordinator` until SIGTERM or Ctrl-C.
pub fn coordinator(args: CoordinatorArgs) -> Result<(), Failure> {
    let tls = match (&args.tls_cert, &args.tls_key) {
        (Some(c), Some(k)) => Some((read_file(c)?, read_file(k)?)),
        _ => None,
    };
    let positive = |v: f64, name: &str| {
        if v.is_finite() && v > 0.0 {
            Ok(Duration::from_secs_f64(v))
        } else {
            Err(Failure::Input(anyhow!(
                "--{name}: a positive number of seconds"
            )))
        }
    };
    let config = coordinator::CoordinatorConfig {
        listen: args.listen,
        http_listen: args.http_listen,
        state_dir: args.state_dir.clone(),
        data_dir: args.data_dir.clone(),
        tls,
        client_ca: args.client_ca.as_deref().map(read_file).transpose()?,
        require_worker_cert: args.require_worker_cert,
        job_token: read_token(args.job_token_file.as_deref(), "FIDVR_JOB_TOKEN")?,
        worker_token: read_token(args.worker_token_file.as_deref(), "FIDVR_WORKER_TOKEN")?,
        allow_insecure: args.allow_insecure,
        lease_timeout: positive(args.lease_timeout_s, "lease-timeout-s")?,
        worker_timeout: positive(args.worker_timeout_s, "worker-timeout-s")?,
        max_job_memory_bytes: args.max_job_memory_mib.saturating_mul(1 << 20),
        max_submit_bytes: usize::try_from(args.max_submit_mib.saturating_mul(1 << 20))
            .unwrap_or(usize::MAX),
    };
    let rt = runtime()?;
    rt.block_on(async {
        let running = coordinator::start(config)
            .await
            .map_err(|e| Failure::Input(anyhow!(e)))?;
        eprintln!(
            "coordinator listening on {}{}; state in {}",
            running.grpc_addr,
            running
                .http_addr
                .map(|a| format!(", HTTP on {a}"))
                .unwrap_or_default(),
            args.state_dir.display()
        );
        termination().await;
        eprintln!("shutting down: checkpointing the running job");
        running.shutdown().await;
        Ok(())
    })
}

// ---------------------------------------------------------------------------------------------
// fidvr worker

/// Arguments of `fidvr worker`.
#[derive(Debug, clap::Args)]
pub struct WorkerArgs {
    /// Coordinator URL: http://HOST:PORT, or https://HOST:PORT with TLS.
    #[arg(long, value_name = "URL")]
    coordinator: String,
    /// Simulation threads, one episode each, 1 to 1024 (default: all cores).
    #[arg(long, value_name = "N", value_parser = crate::simulate::parse_threads)]
    threads: Option<usize>,
    /// CA certificate (PEM) that signed the coordinator's certificate.
    #[arg(long, value_name = "FILE")]
    ca: Option<PathBuf>,
    /// Client certificate (PEM).
    #[arg(long, value_name = "FILE", requires = "key")]
    cert: Option<PathBuf>,
    /// Client key (PEM).
    #[arg(long, value_name = "FILE", requires = "cert")]
    key: Option<PathBuf>,
    /// Server name to verify in its certificate (default: the URL's host).
    #[arg(long, value_name = "NAME")]
    tls_domain: Option<String>,
    /// File with the worker API's bearer token (default: $FIDVR_WORKER_TOKEN).
    #[arg(long, value_name = "FILE")]
    token_file: Option<PathBuf>,
    /// On SIGTERM, finish running episodes for at most this many seconds, then give the
    /// leases back.
    #[arg(long, value_name = "S", default_value_t = 30.0)]
    drain_timeout_s: f64,
    /// Exit when the coordinator has been unreachable this many seconds (default: never).
    #[arg(long, value_name = "S")]
    give_up_after_s: Option<f64>,
}

/// Runs `fidvr worker` until SIGTERM or Ctrl-C.
pub fn worker(args: WorkerArgs) -> Result<(), Failure> {
    let threads = args.threads.unwrap_or_else(crate::simulate::all_cores);
    let mut config = worker::WorkerConfig::new(args.coordinator.clone(), threads);
    config.ca = args.ca.as_deref().map(read_file).transpose()?;
    config.identity = match (&args.cert, &args.key) {
        (Some(c), Some(k)) => Some((read_file(c)?, read_file(k)?)),
        _ => None,
    };
    config.domain = args.tls_domain.clone();
    config.token = read_token(args.token_file.as_deref(), "FIDVR_WORKER_TOKEN")?;
    config.drain_timeout = Duration::from_secs_f64(args.drain_timeout_s.max(0.0));
    config.give_up_after = args
        .give_up_after_s
        .map(|s| Duration::from_secs_f64(s.max(0.0)));
    let rt = runtime()?;
    rt.block_on(async {
        let (tx, rx) = tokio::sync::watch::channel(false);
        tokio::spawn(async move {
            termination().await;
            tx.send_replace(true);
        });
        eprintln!(
            "worker: {threads} threads, coordinator {}",
            args.coordinator
        );
        worker::run(config, rx)
            .await
            .map_err(|e| Failure::Computation(anyhow!(e)))
    })
}

// ---------------------------------------------------------------------------------------------
// submit, watch, jobs, fetch-policy, cancel

/// Arguments of `fidvr submit`.
#[derive(Debug, clap::Args)]
pub struct SubmitArgs {
    #[command(flatten)]
    client: ClientArgs,
    /// Job spec: a `fidvr train --config` file (e.g. configs/smoke.toml).
    #[arg(value_name = "JOB.toml")]
    spec: PathBuf,
    /// A name shown by `fidvr jobs` (default: the file's name).
    #[arg(long)]
    name: Option<String>,
    /// The case files the environment names are on the coordinator, under its --data-dir:
    /// send their paths (relative to it) instead of reading them here and sending their texts.
    #[arg(long)]
    data_dir_files: bool,
    /// Continue from this checkpoint (a `checkpoint.json` of `fidvr train`, or of a job in a
    /// coordinator's state directory, e.g. one that failed): the spec must be the one it was
    /// trained with, except for a larger `iterations`.
    #[arg(long, value_name = "FILE")]
    resume_checkpoint: Option<PathBuf>,
}

/// Carries the text of every case file the spec's environment names inline (read here, from
/// this process's working directory): a coordinator opens no file a client names.
pub(crate) fn inline_case_files(spec: &mut proto::job::JobSpec) -> Result<(), Failure> {
    spec.inline_case_files(|_, path| read_case_file(path))
        .map_err(|e| Failure::Input(anyhow!(e)))
}

/// A case file's text, refused beyond the size a spec may carry (before reading it all).
fn read_case_file(path: &Path) -> Result<String, String> {
    use std::io::Read;
    let limit = sim_core::env::MAX_CASE_TEXT_BYTES;
    let file =
        std::fs::File::open(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let mut text = String::new();
    file.take(limit as u64 + 1)
        .read_to_string(&mut text)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    if text.len() > limit {
        return Err(format!(
            "{}: larger than {limit} bytes, the most a job spec carries",
            path.display()
        ));
    }
    Ok(text)
}

/// Reads a job file; an `environment` that names a file is read relative to the working
/// directory and sent inline.
pub(crate) fn read_spec(path: &Path) -> Result<proto::job::JobSpec, Failure> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let resolve = |name: &str| -> Result<sim_core::env::EnvConfig, String> {
        let text = std::fs::read_to_string(name).map_err(|e| format!("cannot read {name}: {e}"))?;
        sim_core::env::EnvConfig::from_toml(&text, name).map_err(|e| e.to_string())
    };
    proto::job::JobSpec::from_toml(&text, Some(&resolve))
        .map_err(|e| Failure::Input(anyhow!("{}: {e}", path.display())))
}

/// Runs `fidvr submit`: prints the job id alone on its last line.
pub fn submit(args: SubmitArgs) -> Result<(), Failure> {
    let mut spec = read_spec(&args.spec)?;
    if !args.data_dir_files {
        inline_case_files(&mut spec)?;
    }
    let name = args.name.clone().unwrap_or_else(|| {
        args.spec
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default()
    });
    let limit = coordinator::service::MAX_NAME_BYTES;
    if name.len() > limit {
        return Err(Failure::Input(anyhow!(
            "--name: {} bytes, at most {limit}",
            name.len()
        )));
    }
    let spec_toml = spec.to_toml();
    let resume_checkpoint = match &args.resume_checkpoint {
        None => Vec::new(),
        Some(path) => read_submitted_checkpoint(path, &spec)?,
    };
    runtime()?.block_on(async {
        let mut c = args.client.connect().await?;
        let reply = c
            .submit(v1::SubmitRequest {
                spec_toml,
                name,
                resume_checkpoint,
            })
            .await
            .map_err(|s| match &args.resume_checkpoint {
                // The coordinator names the wire field: name the file it came from.
                Some(path)
                    if s.code() == tonic::Code::InvalidArgument
                        && s.message().starts_with("resume_checkpoint:") =>
                {
                    Failure::Input(anyhow!(
                        "{}: INVALID_ARGUMENT: {}",
                        path.display(),
                        s.message()
                    ))
                }
                // tonic refuses a message over the server's decode limit before any handler.
                Some(path) if s.code() == tonic::Code::OutOfRange => Failure::Input(anyhow!(
                    "{}: the coordinator refuses a submission this large ({}); its \
                     --max-submit-mib sets the limit",
                    path.display(),
                    s.message()
                )),
                _ => status_error(s),
            })?
            .into_inner();
        println!("{}", reply.job_id);
        Ok(())
    })
}

/// The checkpoint a submission continues from, checked here so that a wrong file is named
/// before anything is sent: a checkpoint of the spec's training config (the coordinator
/// checks it again, with its environment, scenario set and size), with iterations left.
fn read_submitted_checkpoint(path: &Path, spec: &proto::job::JobSpec) -> Result<Vec<u8>, Failure> {
    let (bytes, cp) = crate::train::open_resume_checkpoint(path)?;
    crate::train::check_resume_config(
        path,
        &cp,
        &spec.train,
        "submit the spec the job was started with (only `iterations` may change)",
    )?;
    let done = cp.optimizer.iteration();
    if done >= spec.train.iterations {
        return Err(Failure::Input(anyhow!(
            "{}: the checkpoint already has {done} iterations and the spec asks for {}: \
             raise `iterations` to train on",
            path.display(),
            spec.train.iterations
        )));
    }
    Ok(bytes)
}

/// Arguments of `fidvr watch`.
#[derive(Debug, clap::Args)]
pub struct WatchArgs {
    #[command(flatten)]
    client: ClientArgs,
    /// Job id.
    job: String,
}

/// One line of progress.
pub(crate) fn progress_line(p: &v1::Progress) -> String {
    let m: serde_json::Value = serde_json::from_str(&p.metrics_json).unwrap_or_default();
    let eval = match (m["eval_reward"].as_f64(), m["eval_failed"].as_u64()) {
        (Some(r), Some(f)) => format!(", policy {r:.1} ({f} failed)"),
        _ => String::new(),
    };
    if p.iteration == 0 {
        format!("start{eval}, {} episodes", m["episodes"])
    } else {
        format!(
            "iteration {}/{}: mean direction reward {:.1}{eval}, {} episodes, {:.1} s",
            p.iteration,
            p.iterations,
            m["mean_reward"].as_f64().unwrap_or(f64::NAN),
            m["episodes"],
            m["wall_s"].as_f64().unwrap_or(0.0)
        )
    }
}

/// Follows a job's progress stream; calls `each` per metrics line; returns the final status.
pub(crate) async fn follow(
    c: &mut Jobs,
    job: &str,
    mut each: impl FnMut(&v1::Progress),
) -> Result<v1::JobStatus, Failure> {
    let mut stream = c
        .watch(v1::JobRef {
            job_id: job.to_string(),
        })
        .await
        .map_err(status_error)?
        .into_inner();
    loop {
        match stream.message().await.map_err(status_error)? {
            Some(p) => {
                if let Some(s) = p.final_status {
                    return Ok(s);
                }
                each(&p);
            }
            None => {
                return Err(Failure::Computation(anyhow!(
                    "the coordinator closed the stream before job {job} ended"
                )))
            }
        }
    }
}

/// A bar of iterations on stderr when it is a terminal, hidden otherwise.
pub(crate) fn iteration_bar(len: u64, terminal: bool) -> anyhow::Result<indicatif::ProgressBar> {
    let bar = indicatif::ProgressBar::new(len);
    if terminal {
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:30} iteration {pos}/{len}, {msg}, eta {eta}",
            )
            .map_err(|e| anyhow!(e))?,
        );
    } else {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    Ok(bar)
}

/// Runs `fidvr watch`: exit 0 when the job succeeds, 1 when it fails or is cancelled.
pub fn watch(args: WatchArgs) -> Result<(), Failure> {
    runtime()?.block_on(async {
        let mut c = args.client.connect().await?;
        let terminal = std::io::stderr().is_terminal();
        let bar = iteration_bar(0, terminal)?;
        let status = follow(&mut c, &args.job, |p| {
            if terminal {
                bar.set_length(p.iterations);
                bar.set_position(p.iteration);
                bar.set_message(progress_line(p));
            } else {
                println!("{}", progress_line(p));
            }
        })
        .await?;
        bar.finish_and_clear();
        let state = state_name(status.state);
        println!(
            "job {} {state} at iteration {}/{}{}",
            status.job_id,
            status.iteration,
            status.iterations,
            if status.message.is_empty() {
                String::new()
            } else {
                format!(": {}", status.message)
            }
        );
        if status.state == v1::JobState::Succeeded as i32 {
            Ok(())
        } else {
            Err(Failure::Computation(anyhow!(
                "job {} {state}",
                status.job_id
            )))
        }
    })
}

/// Arguments of `fidvr jobs`.
#[derive(Debug, clap::Args)]
pub struct JobsArgs {
    #[command(flatten)]
    client: ClientArgs,
}

/// Runs `fidvr jobs`: one line per job, every page of the coordinator's listing in turn.
///
/// Writes through a locked stdout and stops quietly when the reader goes away
/// (`fidvr jobs | head`): a closed pipe is the reader's choice, not an error.
pub fn jobs(args: JobsArgs) -> Result<(), Failure> {
    use std::io::Write;
    runtime()?.block_on(async {
        let mut c = args.client.connect().await?;
        let stdout = std::io::stdout();
        let mut out = stdout.lock();
        let mut emit = |line: String| -> Result<bool, Failure> {
            match writeln!(out, "{line}") {
                Ok(()) => Ok(true),
                Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(false),
                Err(e) => Err(Failure::Computation(anyhow!(
                    "cannot write the listing: {e}"
                ))),
            }
        };
        if !emit(format!(
            "{:<10} {:<10} {:<20} {:>11} {:>10} {:>12} {:>7}  name",
            "job", "state", "method", "iteration", "episodes", "eval reward", "failed"
        ))? {
            return Ok(());
        }
        let mut page_token = String::new();
        loop {
            let list = c
                .list(v1::ListRequest {
                    page_size: 0,
                    page_token: page_token.clone(),
                })
                .await
                .map_err(status_error)?
                .into_inner();
            for j in list.jobs {
                let line = format!(
                    "{:<10} {:<10} {:<20} {:>11} {:>10} {:>12} {:>7}  {}",
                    j.job_id,
                    state_name(j.state),
                    j.method,
                    format!("{}/{}", j.iteration, j.iterations),
                    j.episodes,
                    j.eval_reward.map(|r| format!("{r:.1}")).unwrap_or_default(),
                    j.eval_failed.map(|f| f.to_string()).unwrap_or_default(),
                    j.name
                );
                if !emit(line)? {
                    return Ok(());
                }
            }
            if list.next_page_token.is_empty() {
                break;
            }
            page_token = list.next_page_token;
        }
        match out.flush() {
            Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(Failure::Computation(
                anyhow!("cannot write the listing: {e}"),
            )),
            _ => Ok(()),
        }
    })
}

/// Arguments of `fidvr fetch-policy`.
#[derive(Debug, clap::Args)]
pub struct FetchArgs {
    #[command(flatten)]
    client: ClientArgs,
    /// Job id.
    job: String,
    /// Where to write the policy (JSON).
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
}

/// Runs `fidvr fetch-policy`.
pub fn fetch_policy(args: FetchArgs) -> Result<(), Failure> {
    runtime()?.block_on(async {
        let mut c = args.client.connect().await?;
        let p = c
            .get_policy(v1::JobRef {
                job_id: args.job.clone(),
            })
            .await
            .map_err(status_error)?
            .into_inner();
        std::fs::write(&args.out, &p.policy_json)
            .with_context(|| format!("cannot write {}", args.out.display()))?;
        eprintln!(
            "{} policy of job {} at iteration {} written to {}",
            if p.r#final { "final" } else { "latest" },
            args.job,
            p.iteration,
            args.out.display()
        );
        Ok(())
    })
}

/// Arguments of `fidvr cancel`.
#[derive(Debug, clap::Args)]
pub struct CancelArgs {
    #[command(flatten)]
    client: ClientArgs,
    /// Job id.
    job: String,
}

/// Runs `fidvr cancel`.
pub fn cancel(args: CancelArgs) -> Result<(), Failure> {
    runtime()?.block_on(async {
        let mut c = args.client.connect().await?;
        let s = c
            .cancel(v1::JobRef {
                job_id: args.job.clone(),
            })
            .await
            .map_err(status_error)?
            .into_inner();
        println!("job {}: {}", s.job_id, state_name(s.state));
        Ok(())
    })
}

/// Arguments of `fidvr evaluate-job`.
#[derive(Debug, clap::Args)]
pub struct EvaluateJobArgs {
    #[command(flatten)]
    client: ClientArgs,
    /// Job id.
    job: String,
    /// Scenario set (train, test) or one scenario id.
    #[arg(long, default_value = "test")]
    set: String,
    /// For a policy with latents: rollouts spent searching the latent of a scenario it was
    /// not trained on (0: the mean training latent; the coordinator accepts at most 1000).
    /// The same budget gives the same results as `fidvr evaluate`.
    #[arg(long, value_name = "N", default_value_t = 24)]
    adaptation_budget: u32,
    /// Print the per-scenario results as JSON (`outcomes` as in `fidvr evaluate --json`).
    #[arg(long)]
    json: bool,
    /// Also write the per-scenario results to this CSV file (the columns of `fidvr evaluate
    /// --csv`).
    #[arg(long, value_name = "FILE")]
    csv: Option<PathBuf>,
}

/// What `fidvr evaluate-job --json` prints.
#[derive(serde::Serialize)]
struct JobEvaluation<'a> {
    job: &'a str,
    iteration: u64,
    set: &'a str,
    adaptation_budget: u32,
    scenarios: usize,
    failed: u32,
    failed_sustained: u32,
    failed_paper_rule: u32,
    mean_reward: f64,
    adaptation_rollouts: u64,
    /// Network solutions short of the tolerance, in all, and the scenarios that had any.
    unconverged_network_solutions: usize,
    scenarios_with_unconverged_network_solutions: usize,
    outcomes: &'a [Outcome],
}

/// Runs `fidvr evaluate-job`: the job's policy on a scenario set, on the workers.
pub fn evaluate_job(args: EvaluateJobArgs) -> Result<(), Failure> {
    runtime()?.block_on(async {
        let mut c = args.client.connect().await?;
        let r = c
            .evaluate(v1::EvaluateRequest {
                job_id: args.job.clone(),
                scenarios: args.set.clone(),
                adaptation_budget: args.adaptation_budget,
            })
            .await
            .map_err(status_error)?
            .into_inner();
        let mut outcomes = Vec::with_capacity(r.results.len());
        let mut scenarios = Vec::with_capacity(r.results.len());
        for s in &r.results {
            let e = s.evaluation.clone().ok_or_else(|| {
                Failure::Computation(anyhow!(
                    "the coordinator sent no evaluation for {} (is it older than this client?)",
                    s.scenario_id
                ))
            })?;
            outcomes.push(Outcome {
                id: s.scenario_id.clone(),
                evaluation: proto::convert::evaluation_from_wire(e)
                    .map_err(|e| Failure::Computation(anyhow!(e)))?,
                mpc: None,
            });
            scenarios.push(FaultScenario::by_id(&s.scenario_id).ok_or_else(|| {
                Failure::Computation(anyhow!("unknown scenario {:?} in the reply", s.scenario_id))
            })?);
        }
        if let Some(path) = &args.csv {
            write_csv(path, &scenarios, &outcomes)?;
        }
        let (unconverged, with_unconverged) = crate::evaluate::unconverged_totals(&outcomes);
        if args.json {
            let report = JobEvaluation {
                job: &args.job,
                iteration: r.iteration,
                set: &args.set,
                adaptation_budget: args.adaptation_budget,
                scenarios: outcomes.len(),
                failed: r.failed,
                failed_sustained: r.failed_sustained,
                failed_paper_rule: r.failed_paper_rule,
                mean_reward: r.mean_reward,
                adaptation_rollouts: r.adaptation_rollouts,
                unconverged_network_solutions: unconverged,
                scenarios_with_unconverged_network_solutions: with_unconverged,
                outcomes: &outcomes,
            };
            println!(
                "{}",
                serde_json::to_string_pretty(&report).map_err(anyhow::Error::from)?
            );
            return Ok(());
        }
        for o in &outcomes {
            let e = &o.evaluation.outcome;
            println!(
                "{:<24} reward {:>10.1}  shed {:>7.1} MW  {}{}{}",
                o.id,
                e.reward,
                e.shed_mw,
                if e.failed { "FAILED" } else { "recovered" },
                if e.failed_sustained == Some(true) { ", fails the sustained check" } else { "" },
                if e.failed_paper_rule { ", fails the paper's rule" } else { "" },
            );
        }
        println!(
            "job {} at iteration {} on {}: mean reward {:.1}, {} of {} failed ({} the sustained check, {} the paper's rule); {} adaptation rollouts",
            args.job,
            r.iteration,
            args.set,
            r.mean_reward,
            r.failed,
            r.results.len(),
            r.failed_sustained,
            r.failed_paper_rule,
            r.adaptation_rollouts
        );
        if let Some(line) = crate::evaluate::unconverged_line(&outcomes) {
            println!("{line}");
        }
        Ok(())
    })
}
