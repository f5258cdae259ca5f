//! The `Jobs` service of an in-process coordinator, without workers: what `Submit` refuses,
//! what a job keeps once it ends, how a `Watch` ends on shutdown.

use std::path::PathBuf;
use std::time::Duration;

use coordinator::{CoordinatorConfig, Running};
use es_core::train::Trainer;
use proto::job::JobSpec;
use proto::v1;
use proto::v1::jobs_server::Jobs;
use tonic::{Code, Request};

const SMOKE: &str = include_str!("../../configs/smoke.toml");

fn state_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("fidvr-coord-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

async fn start(dir: &std::path::Path) -> Running {
    coordinator::start(CoordinatorConfig::local(dir.to_path_buf()))
        .await
        .expect("the coordinator starts")
}

fn jobs(r: &Running) -> coordinator::service::JobsService {
    coordinator::service::JobsService(r.shared.clone())
}

async fn submit(r: &Running, checkpoint: Vec<u8>) -> Result<String, tonic::Status> {
    jobs(r)
        .submit(Request::new(v1::SubmitRequest {
            spec_toml: SMOKE.into(),
            name: String::new(),
            resume_checkpoint: checkpoint,
        }))
        .await
        .map(|r| r.into_inner().job_id)
}

/// A fresh checkpoint of the smoke job, as JSON.
fn smoke_checkpoint() -> serde_json::Value {
    let spec = JobSpec::from_toml(SMOKE, None).unwrap();
    let (info, index) = coordinator::runner::environment_info(&spec).unwrap();
    let t = Trainer::new(
        spec.train.clone(),
        info.observation_size,
        info.action_size,
        index,
        spec.scenario_list(),
        1,
    )
    .unwrap();
    serde_json::to_value(&t.checkpoint).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_resume_checkpoint_out_of_the_specs_bounds_is_refused_by_field() {
    let dir = state_dir("resume");
    let r = start(&dir).await;
    let good = smoke_checkpoint();
    let refused = |edit: fn(&mut serde_json::Value), field: &'static str| {
        let mut cp = good.clone();
        edit(&mut cp);
        let bytes = serde_json::to_vec(&cp).unwrap();
        let r = &r;
        async move {
            let e = submit(r, bytes).await.expect_err(field);
            assert_eq!(e.code(), Code::InvalidArgument, "{field}: {e}");
            assert!(
                e.message().starts_with("resume_checkpoint: ") && e.message().contains(field),
                "{field}: {}",
                e.message()
            );
        }
    };
    // The optimizer runs on its embedded config: 400000 directions there ballooned the
    // coordinator while the spec's (checked) config said 4.
    refused(
        |cp| cp["optimizer"]["config"]["directions"] = 400_000.into(),
        "checkpoint.optimizer.config",
    )
    .await;
    refused(
        |cp| {
            cp["stats"]["m2"].as_array_mut().unwrap().pop();
        },
        "checkpoint.stats.m2",
    )
    .await;
    refused(
        |cp| {
            let latents = cp["latents"]["latents"].as_object_mut().unwrap();
            let first = latents.values_mut().next().unwrap();
            *first = serde_json::json!([0.0, 0.0, 0.0]);
        },
        "checkpoint.latents",
    )
    .await;
    refused(
        |cp| cp["optimizer"]["subspace"]["n"] = 5.into(),
        "checkpoint.optimizer.subspace",
    )
    .await;
    refused(
        |cp| cp["optimizer"]["subspace"]["gradients"] = serde_json::json!([[1.0, 2.0]]),
        "checkpoint.optimizer.subspace",
    )
    .await;
    refused(
        |cp| {
            cp["optimizer"]["subspace"]["basis"] = serde_json::json!([1.0, 2.0]);
            cp["optimizer"]["subspace"]["basis_k"] = 1.into();
        },
        "checkpoint.optimizer.subspace",
    )
    .await;
    // The checkpoint as written is taken.
    let id = submit(&r, serde_json::to_vec(&good).unwrap())
        .await
        .expect("a consistent checkpoint is accepted");
    assert!(dir.join("jobs").join(&id).join("checkpoint.json").exists());
    tokio::time::timeout(Duration::from_secs(60), r.shutdown())
        .await
        .expect("the coordinator stops");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Waits until `f` holds, for at most a minute.
async fn eventually(what: &str, f: impl Fn() -> bool) {
    for _ in 0..600 {
        if f() {
            return;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    panic!("{what}: not within a minute");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_ended_job_keeps_no_parameter_versions() {
    let dir = state_dir("versions");
    let r = start(&dir).await;
    let id = submit(&r, Vec::new()).await.unwrap();
    let job = r.shared.store.get(&id).unwrap();
    let published = || !coordinator::store::lock(&job.versions).is_empty();
    // Running, its first version published for workers (there are none).
    eventually("the first version is published", published).await;
    jobs(&r)
        .cancel(Request::new(v1::JobRef { job_id: id.clone() }))
        .await
        .unwrap();
    eventually("the job is cancelled", || {
        job.snapshot().state == coordinator::store::State::Cancelled
    })
    .await;
    // Freed with the job, where they stayed until a restart (119 MB a job at 5.9M
    // parameters).
    eventually("the versions are freed", || !published()).await;
    tokio::time::timeout(Duration::from_secs(60), r.shutdown())
        .await
        .expect("the coordinator stops");
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_watch_ends_when_the_coordinator_shuts_down() {
    let dir = state_dir("watch");
    let r = start(&dir).await;
    let id = submit(&r, Vec::new()).await.unwrap();
    let job = r.shared.store.get(&id).unwrap();
    eventually("the job runs", || {
        job.snapshot().state == coordinator::store::State::Running
    })
    .await;
    let mut client = proto::v1::jobs_client::JobsClient::connect(format!("http://{}", r.grpc_addr))
        .await
        .unwrap();
    let mut stream = client
        .watch(v1::JobRef { job_id: id.clone() })
        .await
        .unwrap()
        .into_inner();
    // The job stays running after its shutdown checkpoint; the stream waited on it, and the
    // server's graceful stop on the stream.
    tokio::time::timeout(Duration::from_secs(60), r.shutdown())
        .await
        .expect("the coordinator stops with a watch open");
    let end = loop {
        match stream.message().await {
            Ok(Some(_)) => continue,
            Ok(None) => panic!("the stream ended without saying why"),
            Err(e) => break e,
        }
    };
    assert_eq!(end.code(), Code::Unavailable, "{end}");
    assert!(end.message().contains("shutting down"), "{end}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn evaluation_version_ids_do_not_repeat_across_restarts() {
    let dir = state_dir("eval-ids");
    let mut seen = Vec::new();
    for _ in 0..2 {
        let r = start(&dir).await;
        seen.push(r.shared.next_eval_version());
        seen.push(r.shared.next_eval_version());
        r.shutdown().await;
    }
    assert!(seen.iter().all(|v| v >> 63 == 0), "{seen:?}");
    let unique: std::collections::HashSet<_> = seen.iter().collect();
    assert_eq!(unique.len(), 4, "{seen:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
