//! A worker against a fake coordinator that counts what the worker asks for: scenario ids
//! beyond the training and test sets, and what a worker forgets when it registers anew.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use es_core::normalizer::RunningStat;
use es_core::work::VersionContext;
use proto::v1;
use proto::v1::workers_server::{Workers, WorkersServer};
use tokio::sync::{mpsc, watch};
use tonic::{Request, Response, Status};

const JOB: &str = "job-0001";

#[derive(Default)]
struct Counts {
    registered: u32,
    fetched_jobs: u32,
    fetched_versions: u32,
    /// The registration whose task was leased.
    leased: u32,
    reported: u32,
}

/// One task per registration, all naming version 3 of one job; with `forget_after_one`, the
/// first registration is forgotten (as a restarted coordinator would) once its task is in.
struct Fake {
    spec_toml: String,
    case_digest: String,
    version: proto::Bytes,
    scenario: &'static str,
    forget_after_one: bool,
    counts: Mutex<Counts>,
    reports: mpsc::UnboundedSender<v1::TaskResult>,
}

impl Fake {
    fn registration(id: &str) -> u32 {
        id.trim_start_matches("w-").parse().unwrap_or(0)
    }
}

#[tonic::async_trait]
impl Workers for Fake {
    async fn register(
        &self,
        _: Request<v1::RegisterRequest>,
    ) -> Result<Response<v1::RegisterReply>, Status> {
        let mut c = self.counts.lock().unwrap();
        c.registered += 1;
        Ok(Response::new(v1::RegisterReply {
            worker_id: format!("w-{}", c.registered),
            heartbeat_ms: 1000,
        }))
    }

    async fn heartbeat(
        &self,
        r: Request<v1::HeartbeatRequest>,
    ) -> Result<Response<v1::HeartbeatReply>, Status> {
        let c = self.counts.lock().unwrap();
        let known = Fake::registration(&r.into_inner().worker_id) == c.registered;
        Ok(Response::new(v1::HeartbeatReply { reregister: !known }))
    }

    async fn lease(
        &self,
        request: Request<v1::LeaseRequest>,
    ) -> Result<Response<v1::LeaseReply>, Status> {
        let req = request.into_inner();
        let mut c = self.counts.lock().unwrap();
        let me = Fake::registration(&req.worker_id);
        if self.forget_after_one && me == 1 && c.reported >= 1 {
            return Ok(Response::new(v1::LeaseReply {
                reregister: true,
                ..Default::default()
            }));
        }
        if !req.ready_jobs.iter().any(|d| d.job_id == JOB) {
            return Ok(Response::new(v1::LeaseReply {
                join_job: JOB.into(),
                ..Default::default()
            }));
        }
        let tasks = if c.leased >= me {
            Vec::new()
        } else {
            c.leased = me;
            vec![v1::Task {
                job_id: JOB.into(),
                batch: u64::from(me),
                index: 0,
                version: 3,
                scenario_id: self.scenario.into(),
                // The smoke policy reads a 2-value latent.
                latent: vec![0.0; 2],
                ..Default::default()
            }]
        };
        Ok(Response::new(v1::LeaseReply {
            tasks,
            retry_after_ms: 50,
            lease_ms: 60_000,
            ..Default::default()
        }))
    }

    async fn report(
        &self,
        request: Request<v1::ReportRequest>,
    ) -> Result<Response<v1::ReportReply>, Status> {
        let results = request.into_inner().results;
        let accepted = results.len() as u32;
        self.counts.lock().unwrap().reported += accepted;
        for r in results {
            let _ = self.reports.send(r);
        }
        Ok(Response::new(v1::ReportReply {
            accepted,
            ..Default::default()
        }))
    }

    async fn fetch_job(&self, _: Request<v1::JobRef>) -> Result<Response<v1::JobContext>, Status> {
        self.counts.lock().unwrap().fetched_jobs += 1;
        Ok(Response::new(v1::JobContext {
            job_id: JOB.into(),
            spec_toml: self.spec_toml.clone(),
            case_digest: self.case_digest.clone(),
        }))
    }

    async fn fetch_version(
        &self,
        _: Request<v1::VersionRef>,
    ) -> Result<Response<v1::EncodedVersion>, Status> {
        self.counts.lock().unwrap().fetched_versions += 1;
        Ok(Response::new(v1::EncodedVersion {
            version_data: self.version.clone(),
        }))
    }

    async fn leave(
        &self,
        _: Request<v1::LeaveRequest>,
    ) -> Result<Response<v1::LeaveReply>, Status> {
        Ok(Response::new(v1::LeaveReply::default()))
    }
}

/// Serves a fake coordinator and runs a one-thread worker against it.
async fn serve(
    scenario: &'static str,
    forget_after_one: bool,
) -> (
    Arc<Fake>,
    mpsc::UnboundedReceiver<v1::TaskResult>,
    watch::Sender<bool>,
    tokio::task::JoinHandle<Result<(), worker::WorkerError>>,
) {
    let spec = proto::job::JobSpec::from_toml(include_str!("../../configs/smoke.toml"), None)
        .expect("the smoke spec parses");
    let env = sim_core::env::FidvrEnv::new(&spec.env).expect("the smoke environment builds");
    let info = env.info().clone();
    let n = spec
        .train
        .policy_shape(info.observation_size, info.action_size)
        .n_params();
    let ctx = VersionContext {
        version: 3,
        seed: 0,
        sigma: 0.0,
        alpha: 1.0,
        basis_k: 0,
        basis: Vec::new(),
        params: vec![0.0; n],
        normalizer: RunningStat::new(info.observation_size).snapshot(),
    };
    let version = proto::convert::encode_version(&proto::convert::version_to_wire(JOB, ctx));
    let (reports, reported) = mpsc::unbounded_channel();
    let fake = Arc::new(Fake {
        spec_toml: spec.to_toml(),
        case_digest: info.case_digest.clone(),
        version,
        scenario,
        forget_after_one,
        counts: Mutex::new(Counts::default()),
        reports,
    });
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(
        tonic::transport::Server::builder()
            .add_service(WorkersServer::from_arc(fake.clone()))
            .serve_with_incoming(tokio_stream::wrappers::TcpListenerStream::new(listener)),
    );
    let (stop, shutdown) = watch::channel(false);
    let worker = tokio::spawn(worker::run(
        worker::WorkerConfig::new(format!("http://{addr}"), 1),
        shutdown,
    ));
    (fake, reported, stop, worker)
}

async fn next(reported: &mut mpsc::UnboundedReceiver<v1::TaskResult>) -> v1::TaskResult {
    tokio::time::timeout(Duration::from_secs(120), reported.recv())
        .await
        .expect("a report within two minutes")
        .expect("the fake coordinator is up")
}

async fn stop(
    stop: watch::Sender<bool>,
    worker: tokio::task::JoinHandle<Result<(), worker::WorkerError>>,
) {
    stop.send(true).unwrap();
    tokio::time::timeout(Duration::from_secs(60), worker)
        .await
        .expect("the worker stops")
        .unwrap()
        .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_runs_every_scenario_id_the_coordinator_resolves() {
    // `Evaluate` takes any id `FaultScenario::by_id` knows; workers knew only the training
    // and test sets, and answered "unknown scenario".
    let (_fake, mut reported, s, worker) = serve("pf1/no-fault", false).await;
    let r = next(&mut reported).await;
    assert_eq!((r.job_id.as_str(), r.batch, r.index), (JOB, 1, 0));
    assert!(r.error.is_empty(), "{}", r.error);
    assert!(r.steps > 0);
    stop(s, worker).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_that_registers_anew_fetches_its_jobs_and_versions_again() {
    // The same (job, version) pair after a new registration may be other parameters (an
    // evaluation id of a restarted coordinator) or another job (another coordinator): the
    // worker ran them on what it had cached.
    let (fake, mut reported, s, worker) = serve("train/pf1/bus3", true).await;
    let first = next(&mut reported).await;
    assert!(first.error.is_empty(), "{}", first.error);
    let second = next(&mut reported).await;
    assert!(second.error.is_empty(), "{}", second.error);
    assert_eq!(second.batch, 2, "the task of the second registration");
    {
        let c = fake.counts.lock().unwrap();
        assert_eq!(c.registered, 2);
        assert_eq!(
            (c.fetched_jobs, c.fetched_versions),
            (2, 2),
            "the job and its version fetched once per registration"
        );
    }
    stop(s, worker).await;
}
