//! A worker against a fake coordinator that counts what the worker asks for: scenario ids
//! beyond the training and test sets, and what a worker forgets when it registers anew.

mod common;

use std::sync::{Arc, Mutex};

use common::{Script, Served, JOB};
use es_core::normalizer::RunningStat;
use es_core::work::VersionContext;
use proto::v1;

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
    version: proto::Bytes,
    scenario: &'static str,
    forget_after_one: bool,
    counts: Mutex<Counts>,
}

impl Fake {
    fn registration(id: &str) -> u32 {
        id.trim_start_matches("w-").parse().unwrap_or(0)
    }
}

impl Script for Fake {
    fn register(&self) -> String {
        let mut c = self.counts.lock().unwrap();
        c.registered += 1;
        format!("w-{}", c.registered)
    }

    fn heartbeat(&self, worker_id: &str) -> bool {
        Fake::registration(worker_id) != self.counts.lock().unwrap().registered
    }

    fn forgets(&self, worker_id: &str) -> bool {
        self.forget_after_one
            && Fake::registration(worker_id) == 1
            && self.counts.lock().unwrap().reported >= 1
    }

    fn tasks(&self, worker_id: &str) -> Vec<v1::Task> {
        let mut c = self.counts.lock().unwrap();
        let me = Fake::registration(worker_id);
        if c.leased >= me {
            return Vec::new();
        }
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
    }

    fn version(&self) -> proto::Bytes {
        self.counts.lock().unwrap().fetched_versions += 1;
        self.version.clone()
    }

    fn fetched_job(&self) {
        self.counts.lock().unwrap().fetched_jobs += 1;
    }

    fn reported(&self, results: &[v1::TaskResult]) {
        self.counts.lock().unwrap().reported += results.len() as u32;
    }
}

/// Serves a fake coordinator with zero parameters for the smoke policy, and runs a worker
/// against it.
async fn serve(scenario: &'static str, forget_after_one: bool) -> (Arc<Fake>, Served) {
    let (spec, info) = common::smoke();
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
    let fake = Arc::new(Fake {
        version: proto::convert::encode_version(&proto::convert::version_to_wire(JOB, ctx)),
        scenario,
        forget_after_one,
        counts: Mutex::new(Counts::default()),
    });
    let served = common::serve(fake.clone(), &spec, &info).await;
    (fake, served)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_runs_every_scenario_id_the_coordinator_resolves() {
    // `Evaluate` takes any id `FaultScenario::by_id` knows; workers knew only the training
    // and test sets, and answered "unknown scenario".
    let (_fake, mut served) = serve("pf1/no-fault", false).await;
    let r = served.next().await;
    assert_eq!((r.job_id.as_str(), r.batch, r.index), (JOB, 1, 0));
    assert!(r.error.is_empty(), "{}", r.error);
    assert!(r.steps > 0);
    served.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_that_registers_anew_fetches_its_jobs_and_versions_again() {
    // The same (job, version) pair after a new registration may be other parameters (an
    // evaluation id of a restarted coordinator) or another job (another coordinator): the
    // worker ran them on what it had cached.
    let (fake, mut served) = serve("train/pf1/bus3", true).await;
    let first = served.next().await;
    assert!(first.error.is_empty(), "{}", first.error);
    let second = served.next().await;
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
    served.stop().await;
}
