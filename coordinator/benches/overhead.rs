//! Coordinator overhead per training iteration, without simulation: the paper's sizes (N = 128
//! directions, m = 12 scenarios per direction and sign: 3,072 tasks; a 28,000-parameter LSTM
//! policy; a 16-gradient guided subspace) and 64 workers simulated by fake tasks that answer at
//! once. One iteration: the trainer's batch, the published parameter version (encoded as a
//! worker would fetch it), the wire tasks, leases of 48 tasks to each worker in turn, 3,072
//! reports with observation statistics, the reduction in task order, and the guided update
//! (thin QR of the subspace). Target: under 5 ms.
//!
//! `cargo bench -p coordinator --bench overhead`

use std::time::Duration;

use coordinator::pool::{LeaseOutcome, Pool};
use criterion::{criterion_group, criterion_main, Criterion};
use es_core::train::{Progress, TrainConfig, Trainer};
use proto::v1;
use sim_core::scenario::ScenarioSet;

const OBSERVATION: usize = 140;
const ACTIONS: usize = 46;
const WORKERS: usize = 64;

fn trainer() -> Trainer {
    let config = TrainConfig::from_toml(
        r#"
method = "guided-es"
iterations = 1000000
scenarios_per_direction = 12
eval_every = 1000000
[optimizer]
directions = 128
top_directions = 64
subspace = 16
seed = 1
"#,
    )
    .unwrap();
    let index: Vec<usize> = (0..ACTIONS).collect();
    let mut t = Trainer::new(
        config,
        OBSERVATION,
        ACTIONS,
        index,
        ScenarioSet::Train.scenarios(),
        1,
    )
    .unwrap();
    // Past the start evaluation.
    let b = t.next_batch().unwrap();
    let outcomes: Vec<_> = b.tasks.iter().map(|_| fake(false, 0.0)).collect();
    t.complete(&outcomes).unwrap();
    t
}

fn fake(stats: bool, reward: f64) -> es_core::work::TaskOutcome {
    es_core::work::TaskOutcome {
        reward,
        failed: false,
        steps: 100,
        shed_mw: 0.0,
        stats: stats.then(|| es_core::RunningStat {
            n: 100,
            mean: vec![1.0; OBSERVATION],
            m2: vec![0.5; OBSERVATION],
        }),
        evaluation: None,
    }
}

/// The service's part of an iteration: publish and encode the version, build the wire tasks,
/// lease them to the fake workers, take their reports, collect the outcomes in order.
fn service_round(
    trainer: &Trainer,
    batch: &es_core::train::Batch,
    pool: &Pool,
    workers: &[String],
) -> Vec<es_core::work::TaskOutcome> {
    // The version every worker fetches once: encoded here as the server would.
    let version = proto::convert::version_to_wire("job-0001", trainer.context());
    let encoded = proto::convert::encode_version(&version);
    std::hint::black_box(encoded.len());
    let ids: Vec<String> = trainer.scenarios().iter().map(|s| s.id.clone()).collect();
    let tasks: Vec<v1::Task> = batch
        .tasks
        .iter()
        .map(|t| proto::convert::task_to_wire(t, batch.version, &ids[t.scenario]))
        .collect();
    let (_, mut rx) = pool.open("job-0001", tasks, OBSERVATION);
    let digest = |_: &str| Some("d".to_string());
    let per_worker = batch.tasks.len().div_ceil(workers.len());
    loop {
        let mut any = false;
        for w in workers {
            if let LeaseOutcome::Tasks(ts) = pool.lease(w, per_worker, digest) {
                any = true;
                let results: Vec<v1::TaskResult> = ts
                    .iter()
                    .map(|t| {
                        let d = t.perturbation.as_ref().map_or(0, |p| p.direction);
                        let r = -f64::from((d * 7 + t.index) % 13);
                        proto::convert::outcome_to_wire(t, &fake(t.record_stats, r))
                    })
                    .collect();
                pool.report(w, results);
            }
        }
        if !any {
            break;
        }
    }
    rx.try_recv().unwrap().unwrap()
}

/// One iteration through the pool with fake workers; returns the closed iteration.
fn iteration(trainer: &mut Trainer, pool: &Pool, workers: &[String]) -> u64 {
    let batch = trainer.next_batch().unwrap();
    let outcomes = service_round(trainer, &batch, pool, workers);
    match trainer.complete(&outcomes).unwrap() {
        Some(Progress::Iteration(m)) => m.iteration,
        other => panic!("{other:?}"),
    }
}

fn bench(c: &mut Criterion) {
    let mut trainer = trainer();
    let pool = Pool::new(1, Duration::from_secs(600), Duration::from_secs(600));
    let workers: Vec<String> = (0..WORKERS)
        .map(|k| {
            let id = pool.register(16, format!("node{k}"));
            pool.declare(&id, &[("job-0001".into(), "d".into())]);
            id
        })
        .collect();
    // Fill the guided subspace first (16 gradients), as in a long run.
    for _ in 0..16 {
        iteration(&mut trainer, &pool, &workers);
    }
    let version = proto::convert::version_to_wire("job-0001", trainer.context());
    eprintln!(
        "policy parameters: {}, guided basis: {} vectors, encoded version: {} bytes, tasks per \
         iteration: 3072, workers: {WORKERS}",
        trainer.shape().n_params(),
        version.basis_k,
        proto::convert::encode_version(&version).len()
    );
    let mut g = c.benchmark_group("coordinator");
    g.sample_size(30);
    g.bench_function("iteration_n128_m12_64_workers", |b| {
        b.iter(|| iteration(&mut trainer, &pool, &workers))
    });
    // The service's part alone (the same batch every time; no update).
    let batch = trainer.next_batch().unwrap();
    g.bench_function("service_only_n128_m12_64_workers", |b| {
        b.iter(|| service_round(&trainer, &batch, &pool, &workers))
    });
    let outcomes = service_round(&trainer, &batch, &pool, &workers);
    trainer.complete(&outcomes).unwrap();
    // The same iteration without the service: the trainer's batch and update alone (the
    // perturbation regeneration and the subspace QR of the ES update), to separate what the
    // service adds.
    g.bench_function("update_only_n128_m12", |b| {
        b.iter(|| {
            let batch = trainer.next_batch().unwrap();
            let outcomes: Vec<_> = batch
                .tasks
                .iter()
                .enumerate()
                .map(|(i, t)| fake(t.record_stats, -((i % 13) as f64)))
                .collect();
            trainer.complete(&outcomes).unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
