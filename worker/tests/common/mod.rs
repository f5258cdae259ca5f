//! A fake coordinator for the worker's tests: it serves the smoke job [`JOB`] to one worker
//! and hands the test every result that worker reports. What each fake does differently is a
//! [`Script`]; the `Workers` service around it, and the start-up, are written once here.

use std::sync::Arc;
use std::time::Duration;

use proto::job::JobSpec;
use proto::v1;
use proto::v1::workers_server::{Workers, WorkersServer};
use sim_core::env::EnvInfo;
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;
use tonic::{Request, Response, Status};

pub const JOB: &str = "job-0001";

/// What a fake decides; the defaults are those of a coordinator that never forgets a worker.
pub trait Script: Send + Sync + 'static {
    /// The worker id of a new registration.
    fn register(&self) -> String {
        "w-test".into()
    }

    /// Whether a heartbeat tells `worker_id` to register anew.
    fn heartbeat(&self, _worker_id: &str) -> bool {
        false
    }

    /// Whether a lease tells `worker_id` to register anew; asked before the worker is told to
    /// join [`JOB`], as a coordinator checks the registration first.
    fn forgets(&self, _worker_id: &str) -> bool {
        false
    }

    /// The tasks of a lease by `worker_id`, which has [`JOB`] ready; empty while there are none.
    fn tasks(&self, worker_id: &str) -> Vec<v1::Task>;

    /// The encoded parameter version of a fetch (every task names the same one).
    fn version(&self) -> proto::Bytes;

    /// Told of each fetch of [`JOB`].
    fn fetched_job(&self) {}

    /// Told of each report's results, before the test sees them.
    fn reported(&self, _results: &[v1::TaskResult]) {}
}

/// The smoke job and the environment it runs on, as the worker will build it.
pub fn smoke() -> (JobSpec, EnvInfo) {
    let spec = JobSpec::from_toml(include_str!("../../../configs/smoke.toml"), None)
        .expect("the smoke spec parses");
    let env = sim_core::env::FidvrEnv::new(&spec.env).expect("the smoke environment builds");
    let info = env.info().clone();
    (spec, info)
}

struct Coordinator<S> {
    script: Arc<S>,
    job: v1::JobContext,
    reports: mpsc::UnboundedSender<v1::TaskResult>,
}

#[tonic::async_trait]
impl<S: Script> Workers for Coordinator<S> {
    async fn register(
        &self,
        _: Request<v1::RegisterRequest>,
    ) -> Result<Response<v1::RegisterReply>, Status> {
        Ok(Response::new(v1::RegisterReply {
            worker_id: self.script.register(),
            heartbeat_ms: 1000,
        }))
    }

    async fn heartbeat(
        &self,
        r: Request<v1::HeartbeatRequest>,
    ) -> Result<Response<v1::HeartbeatReply>, Status> {
        let reregister = self.script.heartbeat(&r.into_inner().worker_id);
        Ok(Response::new(v1::HeartbeatReply { reregister }))
    }

    async fn lease(
        &self,
        request: Request<v1::LeaseRequest>,
    ) -> Result<Response<v1::LeaseReply>, Status> {
        let req = request.into_inner();
        let reply = if self.script.forgets(&req.worker_id) {
            v1::LeaseReply {
                reregister: true,
                ..Default::default()
            }
        } else if !req.ready_jobs.iter().any(|d| d.job_id == JOB) {
            v1::LeaseReply {
                join_job: JOB.into(),
                ..Default::default()
            }
        } else {
            v1::LeaseReply {
                tasks: self.script.tasks(&req.worker_id),
                // Soon back while there are none, and no lease runs out within a test.
                retry_after_ms: 50,
                lease_ms: 60_000,
                ..Default::default()
            }
        };
        Ok(Response::new(reply))
    }

    async fn report(
        &self,
        request: Request<v1::ReportRequest>,
    ) -> Result<Response<v1::ReportReply>, Status> {
        let results = request.into_inner().results;
        self.script.reported(&results);
        let accepted = results.len() as u32;
        for r in results {
            // Gone only once the test has stopped the worker, when no result matters.
            let _ = self.reports.send(r);
        }
        Ok(Response::new(v1::ReportReply {
            accepted,
            ..Default::default()
        }))
    }

    async fn fetch_job(&self, _: Request<v1::JobRef>) -> Result<Response<v1::JobContext>, Status> {
        self.script.fetched_job();
        Ok(Response::new(self.job.clone()))
    }

    async fn fetch_version(
        &self,
        _: Request<v1::VersionRef>,
    ) -> Result<Response<v1::EncodedVersion>, Status> {
        Ok(Response::new(v1::EncodedVersion {
            version_data: self.script.version(),
        }))
    }

    async fn leave(
        &self,
        _: Request<v1::LeaveRequest>,
    ) -> Result<Response<v1::LeaveReply>, Status> {
        Ok(Response::new(v1::LeaveReply::default()))
    }
}

/// A one-thread worker running against a fake coordinator.
pub struct Served {
    reported: mpsc::UnboundedReceiver<v1::TaskResult>,
    stop: watch::Sender<bool>,
    pub worker: JoinHandle<Result<(), worker::WorkerError>>,
}

/// Serves `script` with the smoke job of `spec` and `info`, and starts a worker against it.
pub async fn serve<S: Script>(script: Arc<S>, spec: &JobSpec, info: &EnvInfo) -> Served {
    let (reports, reported) = mpsc::unbounded_channel();
    let coordinator = Coordinator {
        script,
        job: v1::JobContext {
            job_id: JOB.into(),
            spec_toml: spec.to_toml(),
            case_digest: info.case_digest.clone(),
        },
        reports,
    };
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(
        tonic::transport::Server::builder()
            .add_service(WorkersServer::new(coordinator))
            .serve_with_incoming(tokio_stream::wrappers::TcpListenerStream::new(listener)),
    );
    let (stop, shutdown) = watch::channel(false);
    let worker = tokio::spawn(worker::run(
        worker::WorkerConfig::new(format!("http://{addr}"), 1),
        shutdown,
    ));
    Served {
        reported,
        stop,
        worker,
    }
}

impl Served {
    /// The next result the worker reports.
    pub async fn next(&mut self) -> v1::TaskResult {
        tokio::time::timeout(Duration::from_secs(120), self.reported.recv())
            .await
            .expect("a report within two minutes")
            .expect("the fake coordinator is up")
    }

    /// Asks the worker to stop, and fails unless it does, cleanly.
    pub async fn stop(self) {
        self.stop.send(true).unwrap();
        tokio::time::timeout(Duration::from_secs(60), self.worker)
            .await
            .expect("the worker stops")
            .unwrap()
            .unwrap();
    }
}
