//! A worker against a coordinator whose parameter version does not decode: the task comes
//! back as a task error naming the version (the coordinator's quorum then decides), and the
//! worker goes on serving.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use proto::v1;
use proto::v1::workers_server::{Workers, WorkersServer};
use tokio::sync::{mpsc, watch};
use tonic::{Request, Response, Status};

const JOB: &str = "job-0001";

/// Answers as a coordinator would, except that its one parameter version is junk.
struct Junk {
    spec_toml: String,
    case_digest: String,
    leased: Mutex<bool>,
    reports: mpsc::UnboundedSender<v1::TaskResult>,
}

#[tonic::async_trait]
impl Workers for Junk {
    async fn register(
        &self,
        _: Request<v1::RegisterRequest>,
    ) -> Result<Response<v1::RegisterReply>, Status> {
        Ok(Response::new(v1::RegisterReply {
            worker_id: "w-test".into(),
            heartbeat_ms: 1000,
        }))
    }

    async fn heartbeat(
        &self,
        _: Request<v1::HeartbeatRequest>,
    ) -> Result<Response<v1::HeartbeatReply>, Status> {
        Ok(Response::new(v1::HeartbeatReply::default()))
    }

    async fn lease(
        &self,
        request: Request<v1::LeaseRequest>,
    ) -> Result<Response<v1::LeaseReply>, Status> {
        let req = request.into_inner();
        if !req.ready_jobs.iter().any(|d| d.job_id == JOB) {
            return Ok(Response::new(v1::LeaseReply {
                join_job: JOB.into(),
                ..Default::default()
            }));
        }
        let mut leased = self.leased.lock().unwrap();
        let tasks = if *leased {
            Vec::new()
        } else {
            *leased = true;
            vec![v1::Task {
                job_id: JOB.into(),
                batch: 1,
                index: 0,
                version: 3,
                perturbation: Some(v1::Perturbation {
                    direction: 0,
                    sign: 1.0,
                }),
                scenario_id: "train/pf1/bus3".into(),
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
        for r in results {
            let _ = self.reports.send(r);
        }
        Ok(Response::new(v1::ReportReply {
            accepted,
            ..Default::default()
        }))
    }

    async fn fetch_job(&self, _: Request<v1::JobRef>) -> Result<Response<v1::JobContext>, Status> {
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
        Ok(Response::new(v1::EncodedVersion {
            // A length-delimited field whose length runs past the end.
            version_data: proto::Bytes::from_static(b"\x0a\xff\x01junk"),
        }))
    }

    async fn leave(
        &self,
        _: Request<v1::LeaveRequest>,
    ) -> Result<Response<v1::LeaveReply>, Status> {
        Ok(Response::new(v1::LeaveReply::default()))
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_undecodable_parameter_version_comes_back_as_the_tasks_error() {
    let spec = proto::job::JobSpec::from_toml(include_str!("../../configs/smoke.toml"), None)
        .expect("the smoke spec parses");
    let case_digest = sim_core::env::FidvrEnv::new(&spec.env)
        .expect("the smoke environment builds")
        .info()
        .case_digest
        .clone();
    let (reports, mut reported) = mpsc::unbounded_channel();
    let junk = Arc::new(Junk {
        spec_toml: spec.to_toml(),
        case_digest,
        leased: Mutex::new(false),
        reports,
    });
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(
        tonic::transport::Server::builder()
            .add_service(WorkersServer::from_arc(junk))
            .serve_with_incoming(tokio_stream::wrappers::TcpListenerStream::new(listener)),
    );
    let (stop, shutdown) = watch::channel(false);
    let worker = tokio::spawn(worker::run(
        worker::WorkerConfig::new(format!("http://{addr}"), 1),
        shutdown,
    ));
    let r = tokio::time::timeout(Duration::from_secs(120), reported.recv())
        .await
        .expect("a report within two minutes")
        .expect("the fake coordinator is up");
    assert_eq!((r.job_id.as_str(), r.batch, r.index), (JOB, 1, 0));
    assert!(
        r.error.contains("parameter version 3") && r.error.contains("not a parameter version"),
        "{}",
        r.error
    );
    // The worker is still serving: it stops cleanly when asked.
    assert!(!worker.is_finished());
    stop.send(true).unwrap();
    tokio::time::timeout(Duration::from_secs(60), worker)
        .await
        .expect("the worker stops")
        .unwrap()
        .unwrap();
}
