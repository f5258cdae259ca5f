//! # coordinator: jobs, parameters, task leasing, checkpoints
//!
//! Holds every job's training state (policy parameters, latents, guided subspace, optimizer
//! and normalization statistics, inside `es_core::train::Trainer`), hands rollout tasks to
//! workers as leases ([`pool`]), reduces their outcomes in task order, and checkpoints
//! ([`store`], [`runner`]). Serves the `Jobs` and `Workers` gRPC services ([`service`]) and
//! `/metrics`, `/healthz`, `/readyz` over HTTP ([`http`]).
//!
//! Architecture invariant: the coordinator never simulates; everything it knows of a worker
//! comes through `proto`.

pub mod data;
pub mod http;
pub mod metrics;
pub mod pool;
pub mod runner;
pub mod service;
pub mod store;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use proto::v1::jobs_server::JobsServer;
use proto::v1::workers_server::WorkersServer;
use tokio::sync::{watch, Notify};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Identity, Server, ServerTlsConfig};

/// How a coordinator runs.
#[derive(Debug, Clone)]
pub struct CoordinatorConfig {
    /// gRPC address (port 0: any free port; see [`Running::grpc_addr`]).
    pub listen: SocketAddr,
    /// HTTP address of `/metrics`, `/healthz`, `/readyz` (none: not served).
    pub http_listen: Option<SocketAddr>,
    /// State directory (jobs, checkpoints).
    pub state_dir: PathBuf,
    /// Directory whose case files a job may name by relative path (none: a job carries its
    /// case texts inline, and the coordinator opens no file a client names).
    pub data_dir: Option<PathBuf>,
    /// Server certificate and key (PEM): TLS on both services.
    pub tls: Option<(Vec<u8>, Vec<u8>)>,
    /// CA (PEM) that client certificates must chain to; clients may then present one.
    pub client_ca: Option<Vec<u8>>,
    /// Workers must present a client certificate.
    pub require_worker_cert: bool,
    /// Bearer token of the job API.
    pub job_token: Option<String>,
    /// Bearer token of the worker API.
    pub worker_token: Option<String>,
    /// Serve beyond loopback without TLS, a job token or a worker credential (each missing one
    /// is warned about).
    pub allow_insecure: bool,
    /// Lease deadline: a leased task is re-issued this long after it was handed out
    /// (heartbeats keep a worker registered, not its leases).
    pub lease_timeout: Duration,
    /// A worker silent this long is lost.
    pub worker_timeout: Duration,
    /// Most coordinator memory one job may need (its estimate, see
    /// `TrainConfig::memory_estimate`), bytes.
    pub max_job_memory_bytes: u64,
    /// Largest `Submit` request decoded, bytes: a spec and the checkpoint it resumes from.
    pub max_submit_bytes: usize,
}

impl CoordinatorConfig {
    /// Defaults for a state directory, on loopback.
    pub fn local(state_dir: PathBuf) -> CoordinatorConfig {
        CoordinatorConfig {
            listen: SocketAddr::from(([127, 0, 0, 1], 0)),
            http_listen: None,
            state_dir,
            data_dir: None,
            tls: None,
            client_ca: None,
            require_worker_cert: false,
            job_token: None,
            worker_token: None,
            allow_insecure: false,
            lease_timeout: Duration::from_secs(600),
            worker_timeout: Duration::from_secs(10),
            max_job_memory_bytes: DEFAULT_MAX_JOB_MEMORY_MIB << 20,
            max_submit_bytes: proto::MAX_SUBMIT_BYTES,
        }
    }
}

/// Default of `--max-job-memory-mib`.
pub const DEFAULT_MAX_JOB_MEMORY_MIB: u64 = 4096;

/// What the services share.
#[derive(Debug)]
pub struct Shared {
    /// Config.
    pub config: CoordinatorConfig,
    /// Jobs.
    pub store: store::Store,
    /// Tasks.
    pub pool: pool::Pool,
    /// Metrics.
    pub metrics: metrics::Metrics,
    /// A job was submitted.
    pub new_job: Notify,
    /// State loaded and serving.
    pub ready: AtomicBool,
    /// Slots of the evaluations that may run at once.
    pub evaluations: tokio::sync::Semaphore,
    /// The data directory, canonical.
    pub data_dir: Option<data::DataDir>,
    eval_versions: AtomicU64,
    stopping: watch::Receiver<bool>,
}

impl Shared {
    /// A fresh id for an evaluation's parameter version (below bit 63, which the service
    /// sets): the coordinator's incarnation in bits 32 to 62, so that no id repeats across
    /// restarts (a worker caches versions by job and id).
    pub fn next_eval_version(&self) -> u64 {
        self.eval_versions.fetch_add(1, Ordering::Relaxed) & !(1 << 63)
    }

    /// Turns true when the coordinator starts shutting down.
    pub fn stopping(&self) -> watch::Receiver<bool> {
        self.stopping.clone()
    }
}

/// A coordinator that is serving.
#[derive(Debug)]
pub struct Running {
    /// Where gRPC listens.
    pub grpc_addr: SocketAddr,
    /// Where HTTP listens.
    pub http_addr: Option<SocketAddr>,
    /// The shared state.
    pub shared: Arc<Shared>,
    shutdown: watch::Sender<bool>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl Running {
    /// Stops: the running job checkpoints its last closed iteration, the servers stop.
    pub async fn shutdown(self) {
        self.shared.ready.store(false, Ordering::SeqCst);
        self.shutdown.send_replace(true);
        self.shared.pool.close_evaluations();
        for t in self.tasks {
            let _ = t.await;
        }
    }
}

/// A coordinator that cannot start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// The settings.
    #[error("{0}")]
    Config(String),
    /// The state directory.
    #[error("state directory: {0}")]
    State(String),
    /// Binding or TLS.
    #[error("cannot listen on {addr}: {message}")]
    Listen {
        /// Address.
        addr: SocketAddr,
        /// Why.
        message: String,
    },
}

fn bearer(token: Option<String>) -> impl tonic::service::Interceptor + Clone {
    let expected = token.map(|t| format!("Bearer {t}"));
    move |req: tonic::Request<()>| -> Result<tonic::Request<()>, tonic::Status> {
        let Some(want) = &expected else {
            return Ok(req);
        };
        match req
            .metadata()
            .get("authorization")
            .and_then(|v| v.to_str().ok())
        {
            Some(got) if constant_time_eq(got.as_bytes(), want.as_bytes()) => Ok(req),
            Some(_) => Err(tonic::Status::permission_denied("wrong bearer token")),
            None => Err(tonic::Status::unauthenticated(
                "this service needs a bearer token (authorization: Bearer ...)",
            )),
        }
    }
}

/// What an address beyond loopback needs: TLS (the bearer tokens and job specs would travel in
/// cleartext otherwise), a job token (anyone who reaches it could submit jobs), and a worker
/// credential, a token of its own or a required client certificate (anyone could register as
/// a worker, read every job's spec and forge results). Missing ones are refused, or, with
/// `allow_insecure`, each warned about. On loopback only local users reach it.
fn check_security(config: &CoordinatorConfig) -> Result<(), StartError> {
    if config.job_token.is_some() && config.job_token == config.worker_token {
        return Err(StartError::Config(
            "the job token and the worker token must differ (a worker must not submit jobs)".into(),
        ));
    }
    if config.client_ca.is_some() && config.tls.is_none() {
        return Err(StartError::Config(
            "a client CA needs TLS (--tls-cert/--tls-key)".into(),
        ));
    }
    if config.require_worker_cert && config.client_ca.is_none() {
        return Err(StartError::Config(
            "requiring worker certificates needs a client CA".into(),
        ));
    }
    // (what, why it matters)
    let mut missing: Vec<(&str, &str)> = Vec::new();
    if config.tls.is_none() {
        missing.push((
            "TLS (--tls-cert/--tls-key)",
            "bearer tokens and job specs travel in cleartext",
        ));
    }
    if config.job_token.is_none() {
        missing.push((
            "a job token (--job-token-file)",
            "anyone who reaches it can submit jobs",
        ));
    }
    if config.worker_token.is_none() && !config.require_worker_cert {
        missing.push((
            "a worker credential (--worker-token-file, or --require-worker-cert with --client-ca)",
            "anyone who reaches it can register as a worker, read job specs and report results",
        ));
    }
    if missing.is_empty() {
        return Ok(());
    }
    let what = missing.iter().map(|m| m.0).collect::<Vec<_>>().join(", ");
    if config.listen.ip().is_loopback() {
        tracing::info!(
            "serving on loopback without {what} (beyond loopback the coordinator needs them)"
        );
        return Ok(());
    }
    if !config.allow_insecure {
        let why = missing
            .iter()
            .map(|(w, y)| format!("without {w} {y}"))
            .collect::<Vec<_>>()
            .join("; ");
        return Err(StartError::Config(format!(
            "refusing to serve {} beyond loopback: {why}. Give them, or --allow-insecure on a \
             network where that is acceptable",
            config.listen
        )));
    }
    for (w, y) in missing {
        tracing::warn!(
            "serving {} without {w} (--allow-insecure): {y}",
            config.listen
        );
    }
    Ok(())
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Opens the state directory, binds, and serves until [`Running::shutdown`].
///
/// # Errors
/// Unsafe settings, an unreadable state directory, an address in use, bad TLS material.
pub async fn start(config: CoordinatorConfig) -> Result<Running, StartError> {
    check_security(&config)?;
    let data_dir = config
        .data_dir
        .as_deref()
        .map(data::DataDir::open)
        .transpose()
        .map_err(StartError::Config)?;
    if let Some(d) = &data_dir {
        tracing::info!(
            "jobs may name case files under {} (read-only, at most {} bytes each)",
            d.root().display(),
            data::MAX_DATA_FILE_BYTES
        );
    }
    std::fs::create_dir_all(&config.state_dir)
        .map_err(|e| StartError::State(format!("{}: {e}", config.state_dir.display())))?;
    let incarnation_path = config.state_dir.join("incarnation");
    let incarnation: u32 = std::fs::read_to_string(&incarnation_path)
        .ok()
        .and_then(|t| t.trim().parse().ok())
        .unwrap_or(0)
        + 1;
    store::write_atomic(&incarnation_path, incarnation.to_string().as_bytes())
        .map_err(|e| StartError::State(e.to_string()))?;
    let store = store::Store::open(&config.state_dir).map_err(StartError::State)?;
    let pool = pool::Pool::new(incarnation, config.lease_timeout, config.worker_timeout);
    let (shutdown, shutdown_rx) = watch::channel(false);
    let shared = Arc::new(Shared {
        store,
        pool,
        metrics: metrics::Metrics::new(),
        new_job: Notify::new(),
        ready: AtomicBool::new(false),
        evaluations: tokio::sync::Semaphore::new(service::MAX_EVALUATIONS),
        data_dir,
        eval_versions: AtomicU64::new(u64::from(incarnation & 0x7fff_ffff) << 32),
        stopping: shutdown_rx.clone(),
        config: config.clone(),
    });
    let listener = tokio::net::TcpListener::bind(config.listen)
        .await
        .map_err(|e| StartError::Listen {
            addr: config.listen,
            message: e.to_string(),
        })?;
    let grpc_addr = listener.local_addr().map_err(|e| StartError::Listen {
        addr: config.listen,
        message: e.to_string(),
    })?;
    // Parameter versions are megabytes: HTTP/2's default 64 KiB windows would make every fetch
    // wait on flow-control round trips.
    let mut server = Server::builder()
        .initial_stream_window_size(Some(8 << 20))
        .initial_connection_window_size(Some(32 << 20))
        .tcp_nodelay(true);
    if let Some((cert, key)) = &config.tls {
        let mut tls = ServerTlsConfig::new().identity(Identity::from_pem(cert, key));
        if let Some(ca) = &config.client_ca {
            tls = tls
                .client_ca_root(Certificate::from_pem(ca))
                .client_auth_optional(true);
        }
        server = server.tls_config(tls).map_err(|e| StartError::Listen {
            addr: grpc_addr,
            message: format!("TLS: {e}"),
        })?;
    }
    // Requests are a spec (at most MAX_SPEC_BYTES) and perhaps a checkpoint to resume
    // (MAX_SUBMIT_BYTES in all); replies carry parameter versions.
    let jobs = InterceptedService::new(
        JobsServer::new(service::JobsService(shared.clone()))
            .max_decoding_message_size(config.max_submit_bytes)
            .max_encoding_message_size(proto::MAX_MESSAGE_BYTES),
        bearer(config.job_token.clone()),
    );
    let workers = InterceptedService::new(
        WorkersServer::new(service::WorkersService(shared.clone()))
            .max_decoding_message_size(proto::MAX_MESSAGE_BYTES)
            .max_encoding_message_size(proto::MAX_MESSAGE_BYTES),
        bearer(config.worker_token.clone()),
    );
    let mut tasks = Vec::new();
    let mut rx = shutdown_rx.clone();
    let incoming = tokio_stream::wrappers::TcpListenerStream::new(listener);
    let router = server.add_service(jobs).add_service(workers);
    tasks.push(tokio::spawn(async move {
        let stop = async move {
            let _ = rx.wait_for(|s| *s).await;
        };
        if let Err(e) = router.serve_with_incoming_shutdown(incoming, stop).await {
            tracing::error!("gRPC server: {e}");
        }
    }));
    let http_addr = match config.http_listen {
        None => None,
        Some(addr) => {
            let (addr, task) = http::serve(addr, shared.clone(), shutdown_rx.clone())
                .await
                .map_err(|e| StartError::Listen {
                    addr,
                    message: e.to_string(),
                })?;
            tasks.push(task);
            Some(addr)
        }
    };
    // Leases and lost workers.
    {
        let (shared, mut rx) = (shared.clone(), shutdown_rx.clone());
        tasks.push(tokio::spawn(async move {
            let period = (shared.pool.worker_timeout / 4).max(Duration::from_millis(20));
            let mut tick = tokio::time::interval(period);
            loop {
                tokio::select! {
                    _ = tick.tick() => { shared.pool.reap(); }
                    _ = rx.changed() => return,
                }
            }
        }));
    }
    tasks.push(tokio::spawn(runner::scheduler(
        shared.clone(),
        shutdown_rx.clone(),
    )));
    let endpoints = serde_json::json!({
        "grpc": grpc_addr.to_string(),
        "http": http_addr.map(|a| a.to_string()),
        "tls": config.tls.is_some(),
        "pid": std::process::id(),
    });
    store::write_atomic(
        &config.state_dir.join("endpoints.json"),
        endpoints.to_string().as_bytes(),
    )
    .map_err(|e| StartError::State(e.to_string()))?;
    shared.ready.store(true, Ordering::SeqCst);
    tracing::info!(
        "coordinator listening on {grpc_addr} (gRPC{}){}",
        if config.tls.is_some() { ", TLS" } else { "" },
        http_addr
            .map(|a| format!(", {a} (HTTP: /metrics /healthz /readyz)"))
            .unwrap_or_default()
    );
    Ok(Running {
        grpc_addr,
        http_addr,
        shared,
        shutdown,
        tasks,
    })
}
