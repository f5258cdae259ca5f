//! The task pool: open batches of rollout tasks, leases with deadlines, and the collection of
//! results.
//!
//! A job runner opens a batch and awaits it; workers lease its tasks and report outcomes. A
//! lease that outlives its deadline (a hard one: heartbeats keep a worker registered but do
//! not extend its leases), or whose worker stops sending heartbeats, goes back to the front of
//! its batch's queue and is leased again. The first valid result for a task from a worker that
//! held its lease fills its slot; later ones (a re-issued lease finishing twice, a worker from
//! before a restart) are counted and ignored. Outcomes are handed to the runner in task order,
//! so the reduction does not depend on which worker ran what or when.
//!
//! Workers are not trusted: a result from a worker that never held the task's lease is
//! ignored; one that does not fit its task (non-finite rewards, statistics of the wrong size
//! or count, `m2 < 0`, a missing evaluation) is rejected, its task re-leased, and a worker
//! with [`MAX_STRIKES`] rejected results is dropped. A worker reporting that it cannot run a
//! task fails the batch only when [`TASK_ERROR_WORKERS`] different workers (or every worker
//! there is) say so; until then the task goes to another worker.
//!
//! Batch ids carry the coordinator's incarnation in their high bits, so a result from before a
//! restart can never fill a slot of a new batch.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use es_core::work::TaskOutcome;
use proto::convert::ResultError;
use proto::v1;
use tokio::sync::oneshot;

/// Why a batch did not complete.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BatchFailure {
    /// A worker could not run a task (the environment refused the scenario, say).
    #[error("task {index} of batch {batch}: {message}")]
    Task {
        /// Batch id.
        batch: u64,
        /// Task index.
        index: u32,
        /// The worker's message.
        message: String,
    },
    /// The batch was withdrawn (job cancelled, coordinator shutting down).
    #[error("withdrawn")]
    Withdrawn,
}

type Completion = oneshot::Sender<Result<Vec<TaskOutcome>, BatchFailure>>;

/// Rejected results after which a worker is dropped (it must register again).
pub const MAX_STRIKES: u32 = 3;

/// Distinct workers that must report a task as impossible before its batch fails.
pub const TASK_ERROR_WORKERS: usize = 2;

struct OpenBatch {
    job_id: String,
    tasks: Vec<v1::Task>,
    /// Indices waiting for a worker, front first.
    pending: VecDeque<u32>,
    /// Leased indices: worker and deadline.
    leased: HashMap<u32, (String, Instant)>,
    /// Every worker a task was leased to (a re-issued lease's earlier holders may still
    /// answer first).
    holders: HashMap<u32, Vec<String>>,
    /// Workers that reported a task as impossible, with their message.
    task_errors: HashMap<u32, Vec<(String, String)>>,
    results: Vec<Option<TaskOutcome>>,
    remaining: usize,
    observation: usize,
    done: Option<Completion>,
}

/// A worker as the pool sees it.
#[derive(Debug, Clone)]
pub struct WorkerState {
    /// Cores it announced.
    pub cores: u32,
    /// Host name it announced.
    pub hostname: String,
    /// Last message from it.
    pub last_seen: Instant,
    /// Case digests it declared, by job.
    pub digests: HashMap<String, String>,
    /// Results of its that were rejected.
    pub strikes: u32,
}

/// Counters for `/metrics`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PoolCounters {
    /// Results accepted.
    pub accepted: u64,
    /// Results ignored (late, duplicate, or from a worker that did not hold the lease).
    pub ignored: u64,
    /// Results rejected as invalid (their tasks re-leased).
    pub rejected: u64,
    /// Workers dropped for repeated invalid results.
    pub dropped_workers: u64,
    /// Leases re-issued after their deadline or a lost (silent) worker; leases given back by
    /// `Leave` or taken from a dropped worker are not counted.
    pub reissued: u64,
}

#[derive(Default)]
struct Inner {
    next_batch: u64,
    next_worker: u64,
    batches: BTreeMap<u64, OpenBatch>,
    workers: HashMap<String, WorkerState>,
    counters: PoolCounters,
}

/// What a report did with its results.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Reported {
    /// Results taken (a task error counts: it was heard).
    pub accepted: u32,
    /// Late, duplicate, or from a worker that did not hold the lease.
    pub ignored: u32,
    /// Invalid: the task goes to another worker.
    pub rejected: u32,
    /// The worker was dropped for repeated invalid results.
    pub dropped: bool,
}

/// What a lease request gets.
#[derive(Debug, Clone, PartialEq)]
pub enum LeaseOutcome {
    /// Tasks (all of one job).
    Tasks(Vec<v1::Task>),
    /// Work is waiting in a job the worker has not declared.
    Join(String),
    /// Nothing to do now.
    Idle,
    /// The worker is unknown (the coordinator restarted, or it timed out): register again.
    UnknownWorker,
}

/// The pool (shared; cheap to clone).
#[derive(Clone)]
pub struct Pool {
    inner: Arc<Mutex<Inner>>,
    /// A lease is re-issued this long after it was handed out, whatever the heartbeats.
    pub lease_timeout: Duration,
    /// A worker silent this long is lost and its leases re-issued.
    pub worker_timeout: Duration,
}

impl std::fmt::Debug for Pool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pool")
            .field("lease_timeout", &self.lease_timeout)
            .field("worker_timeout", &self.worker_timeout)
            .finish_non_exhaustive()
    }
}

impl Pool {
    /// An empty pool; `incarnation` distinguishes this coordinator run's batch ids.
    pub fn new(incarnation: u32, lease_timeout: Duration, worker_timeout: Duration) -> Pool {
        Pool {
            inner: Arc::new(Mutex::new(Inner {
                next_batch: u64::from(incarnation) << 32,
                ..Default::default()
            })),
            lease_timeout,
            worker_timeout,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        // A panic while holding the lock leaves consistent data (every update is a few field
        // writes), so a poisoned lock is taken over.
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Registers a worker; returns its id.
    pub fn register(&self, cores: u32, hostname: String) -> String {
        let mut g = self.lock();
        g.next_worker += 1;
        let id = format!(
            "w{}-{}-{}",
            g.next_batch >> 32,
            g.next_worker,
            unguessable(g.next_worker)
        );
        g.workers.insert(
            id.clone(),
            WorkerState {
                cores,
                hostname,
                last_seen: Instant::now(),
                digests: HashMap::new(),
                strikes: 0,
            },
        );
        id
    }

    /// Notes a sign of life; `false` when the worker is unknown. It keeps the worker
    /// registered, not its leases: a worker that heartbeats but never reports loses its tasks
    /// at their deadline.
    pub fn heartbeat(&self, worker: &str) -> bool {
        let mut g = self.lock();
        let Some(w) = g.workers.get_mut(worker) else {
            return false;
        };
        w.last_seen = Instant::now();
        true
    }

    /// Records the case digests a worker declared.
    pub fn declare(&self, worker: &str, digests: &[(String, String)]) {
        let mut g = self.lock();
        if let Some(w) = g.workers.get_mut(worker) {
            for (job, d) in digests {
                w.digests.insert(job.clone(), d.clone());
            }
        }
    }

    /// Up to `max` tasks for `worker`, from the oldest open batch of a job whose case digest it
    /// declared equal to `expected_digest(job)`.
    pub fn lease(
        &self,
        worker: &str,
        max: usize,
        expected_digest: impl Fn(&str) -> Option<String>,
    ) -> LeaseOutcome {
        let mut g = self.lock();
        let now = Instant::now();
        let deadline = now + self.lease_timeout;
        let Some(w) = g.workers.get_mut(worker) else {
            return LeaseOutcome::UnknownWorker;
        };
        w.last_seen = now;
        let cores = w.cores as usize;
        // Each open batch with the digest its job expects, asked once per batch and lease:
        // the lookup may read the job's record, and a lease must not cost a lookup per worker.
        struct Open {
            id: u64,
            job: String,
            pending: usize,
            expected: Option<String>,
            /// Whether this worker declared the job, and with the expected digest.
            declared: bool,
            ready: bool,
        }
        let mine = &g.workers[worker].digests;
        let open: Vec<Open> = g
            .batches
            .iter()
            .filter(|(_, b)| !b.pending.is_empty())
            .map(|(&id, b)| {
                let expected = expected_digest(&b.job_id);
                let declared = mine.get(&b.job_id);
                Open {
                    id,
                    job: b.job_id.clone(),
                    pending: b.pending.len(),
                    ready: declared.is_some_and(|d| expected.as_deref() == Some(d.as_str())),
                    declared: declared.is_some(),
                    expected,
                }
            })
            .collect();
        // Workers ask for a task to keep waiting beside each running one. That helps only
        // while there is work for everyone: while the open batches hold no more pending tasks
        // than the workers able to run them have cores, a worker gets only as many as it has
        // cores not already busy, so no batch waits for a second episode on one worker while
        // another sits idle.
        let all_cores: usize = g
            .workers
            .values()
            .filter(|w| {
                open.iter().any(|o| {
                    w.digests
                        .get(&o.job)
                        .is_some_and(|d| o.expected.as_deref() == Some(d.as_str()))
                })
            })
            .map(|w| w.cores as usize)
            .sum();
        let pending: usize = open.iter().map(|o| o.pending).sum();
        let max = if pending > all_cores {
            max
        } else {
            let held = g
                .batches
                .values()
                .flat_map(|b| b.leased.values())
                .filter(|(owner, _)| owner == worker)
                .count();
            max.min(cores.saturating_sub(held))
        };
        let mut join = None;
        for o in &open {
            if !o.ready {
                if !o.declared {
                    join.get_or_insert_with(|| o.job.clone());
                }
                continue;
            }
            // (Present: the map has not changed since `open` was taken from it.)
            let Some(b) = g.batches.get_mut(&o.id) else {
                continue;
            };
            let mut out = Vec::with_capacity(max.min(b.pending.len()));
            let mut passed = Vec::new();
            while out.len() < max {
                let Some(i) = b.pending.pop_front() else {
                    break;
                };
                if b.results[i as usize].is_some() {
                    // A re-issued copy whose earlier holder answered meanwhile.
                    continue;
                }
                if b.task_errors
                    .get(&i)
                    .is_some_and(|e| e.iter().any(|(w, _)| w == worker))
                {
                    // It said it cannot run this one: another worker gets it.
                    passed.push(i);
                    continue;
                }
                b.leased.insert(i, (worker.to_string(), deadline));
                let holders = b.holders.entry(i).or_default();
                if !holders.iter().any(|h| h == worker) {
                    holders.push(worker.to_string());
                }
                out.push(b.tasks[i as usize].clone());
            }
            for i in passed.into_iter().rev() {
                b.pending.push_front(i);
            }
            if out.is_empty() {
                continue;
            }
            return LeaseOutcome::Tasks(out);
        }
        match join {
            Some(j) => LeaseOutcome::Join(j),
            None => LeaseOutcome::Idle,
        }
    }

    /// Takes results; see the module doc for what is ignored and rejected.
    pub fn report(&self, worker: &str, results: Vec<v1::TaskResult>) -> Reported {
        let mut g = self.lock();
        if let Some(w) = g.workers.get_mut(worker) {
            w.last_seen = Instant::now();
        }
        let mut out = Reported::default();
        for r in results {
            // Workers that could run the task (they declared its job): a task error fails the
            // batch once TASK_ERROR_WORKERS of them, or all, have reported it. Counted only for
            // a task error: for every result it was a scan of all workers (a third of the
            // service's time per iteration with 64 workers).
            let eligible = if r.error.is_empty() {
                0
            } else {
                g.workers
                    .values()
                    .filter(|w| w.digests.contains_key(&r.job_id))
                    .count()
            };
            let Some(b) = g.batches.get_mut(&r.batch) else {
                out.ignored += 1;
                continue;
            };
            let index = r.index;
            let i = index as usize;
            let held = b
                .holders
                .get(&index)
                .is_some_and(|h| h.iter().any(|x| x == worker));
            if b.job_id != r.job_id || i >= b.results.len() || b.results[i].is_some() || !held {
                out.ignored += 1;
                continue;
            }
            let batch = r.batch;
            match proto::convert::outcome_from_wire(r, &b.tasks[i], b.observation) {
                Ok(o) => {
                    // A copy re-queued after a lost lease stays in `pending`; leasing skips
                    // filled slots.
                    b.results[i] = Some(o);
                    b.leased.remove(&index);
                    b.remaining -= 1;
                    out.accepted += 1;
                    if b.remaining == 0 {
                        let b = g.batches.remove(&batch).expect("present");
                        let done: Vec<TaskOutcome> =
                            b.results.into_iter().map(|o| o.expect("filled")).collect();
                        if let Some(tx) = b.done {
                            // The runner may have gone (job cancelled): nothing to do then.
                            let _ = tx.send(Ok(done));
                        }
                    }
                }
                Err(ResultError::Task(message)) => {
                    out.accepted += 1;
                    let errors = b.task_errors.entry(index).or_default();
                    if !errors.iter().any(|(w, _)| w == worker) {
                        errors.push((worker.to_string(), message.clone()));
                    }
                    let heard = errors.len();
                    if heard >= TASK_ERROR_WORKERS.min(eligible.max(1)) {
                        let b = g.batches.remove(&batch).expect("present");
                        if let Some(tx) = b.done {
                            let _ = tx.send(Err(BatchFailure::Task {
                                batch,
                                index,
                                message,
                            }));
                        }
                    } else {
                        tracing::warn!(
                            worker,
                            batch,
                            index,
                            "a worker cannot run a task ({message}); it goes to another worker"
                        );
                        requeue_one(b, index, worker);
                    }
                }
                Err(ResultError::Invalid(message)) => {
                    out.rejected += 1;
                    tracing::warn!(worker, batch, index, "result rejected: {message}");
                    requeue_one(b, index, worker);
                    // (Once dropped, a worker's remaining results strike nothing.)
                    if let Some(w) = g.workers.get_mut(worker) {
                        w.strikes += 1;
                        if w.strikes >= MAX_STRIKES {
                            tracing::warn!(worker, "dropped after {MAX_STRIKES} rejected results; its leases are re-issued");
                            g.workers.remove(worker);
                            requeue(&mut g, |owner, _| owner == worker);
                            // Nor does it fill any slot it held: its later results are ignored.
                            for b in g.batches.values_mut() {
                                for h in b.holders.values_mut() {
                                    h.retain(|x| x != worker);
                                }
                            }
                            g.counters.dropped_workers += 1;
                            out.dropped = true;
                            fail_stalled(&mut g);
                        }
                    }
                }
            }
        }
        g.counters.accepted += u64::from(out.accepted);
        g.counters.ignored += u64::from(out.ignored);
        g.counters.rejected += u64::from(out.rejected);
        out
    }

    /// A worker leaves: its leases go back to the front of their queues. Returns how many.
    pub fn leave(&self, worker: &str) -> u32 {
        let mut g = self.lock();
        g.workers.remove(worker);
        let n = requeue(&mut g, |owner, _| owner == worker);
        fail_stalled(&mut g);
        n as u32
    }

    /// Re-issues expired leases and drops silent workers; returns the leases re-issued.
    pub fn reap(&self) -> usize {
        let mut g = self.lock();
        let now = Instant::now();
        let timeout = self.worker_timeout;
        let lost: Vec<String> = g
            .workers
            .iter()
            .filter(|(_, w)| now.duration_since(w.last_seen) > timeout)
            .map(|(id, _)| id.clone())
            .collect();
        for id in &lost {
            tracing::warn!(worker = %id, "worker lost (no heartbeat for {timeout:?}); its leases are re-issued");
            g.workers.remove(id);
        }
        let n = requeue(&mut g, |owner, deadline| {
            deadline <= now || lost.iter().any(|l| l == owner)
        });
        g.counters.reissued += n as u64;
        if !lost.is_empty() {
            fail_stalled(&mut g);
        }
        n
    }

    /// Opens a batch of `tasks` (their `batch` and `index` fields are set here) for `job_id`,
    /// whose observation has `observation` values; the receiver gets the outcomes in task
    /// order.
    pub fn open(
        &self,
        job_id: &str,
        mut tasks: Vec<v1::Task>,
        observation: usize,
    ) -> (
        u64,
        oneshot::Receiver<Result<Vec<TaskOutcome>, BatchFailure>>,
    ) {
        let (tx, rx) = oneshot::channel();
        let mut g = self.lock();
        g.next_batch += 1;
        let id = g.next_batch;
        for (i, t) in tasks.iter_mut().enumerate() {
            t.batch = id;
            t.index = i as u32;
            t.job_id = job_id.to_string();
        }
        let n = tasks.len();
        if n == 0 {
            let _ = tx.send(Ok(Vec::new()));
            return (id, rx);
        }
        g.batches.insert(
            id,
            OpenBatch {
                job_id: job_id.to_string(),
                pending: (0..n as u32).collect(),
                leased: HashMap::new(),
                holders: HashMap::new(),
                task_errors: HashMap::new(),
                results: (0..n).map(|_| None).collect(),
                remaining: n,
                observation,
                tasks,
                done: Some(tx),
            },
        );
        (id, rx)
    }

    /// Withdraws one batch, if it is still open (its runner sees [`BatchFailure::Withdrawn`]).
    pub fn close(&self, batch: u64) {
        self.withdraw_where(|id, _| id == batch);
    }

    /// Withdraws every open training batch of `job_id` (its runner sees
    /// [`BatchFailure::Withdrawn`]). Evaluations of the job go on: each has its own pinned
    /// version, and its caller waits for it (its `Evaluate` call closes it when it ends).
    pub fn withdraw(&self, job_id: &str) {
        self.withdraw_where(|_, b| b.job_id == job_id && !is_evaluation(b));
    }

    /// Withdraws every open evaluation (shutdown: their `Evaluate` calls end with ABORTED
    /// instead of holding the server's graceful stop until workers that are gone answer).
    pub fn close_evaluations(&self) {
        self.withdraw_where(|_, b| is_evaluation(b));
    }

    /// Removes the open batches that `pick` selects, telling each one's waiter.
    fn withdraw_where(&self, pick: impl Fn(u64, &OpenBatch) -> bool) {
        let mut g = self.lock();
        let ids: Vec<u64> = g
            .batches
            .iter()
            .filter(|(id, b)| pick(**id, b))
            .map(|(id, _)| *id)
            .collect();
        for id in ids {
            if let Some(b) = g.batches.remove(&id) {
                if let Some(done) = b.done {
                    let _ = done.send(Err(BatchFailure::Withdrawn));
                }
            }
        }
    }

    /// Workers connected, tasks leased, tasks waiting.
    pub fn gauges(&self) -> (usize, usize, usize) {
        let g = self.lock();
        let leased = g.batches.values().map(|b| b.leased.len()).sum();
        let pending = g.batches.values().map(|b| b.pending.len()).sum();
        (g.workers.len(), leased, pending)
    }

    /// Counters.
    pub fn counters(&self) -> PoolCounters {
        self.lock().counters
    }

    /// The workers, by id.
    pub fn workers(&self) -> Vec<(String, WorkerState)> {
        let g = self.lock();
        let mut v: Vec<_> = g
            .workers
            .iter()
            .map(|(k, w)| (k.clone(), w.clone()))
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }
}

/// Whether a batch is an `Evaluate` call's (its tasks are evaluations).
fn is_evaluation(b: &OpenBatch) -> bool {
    b.tasks.first().is_some_and(|t| t.evaluation)
}

/// Puts task `index` of `b` back at the front of its queue after `reporter` gave it up (a bad
/// result or a task error). A live lease of another worker stays: that worker is on it.
fn requeue_one(b: &mut OpenBatch, index: u32, reporter: &str) {
    match b.leased.get(&index) {
        Some((owner, _)) if owner != reporter => return,
        Some(_) => {
            b.leased.remove(&index);
        }
        None => {}
    }
    if !b.pending.contains(&index) {
        b.pending.push_front(index);
    }
}

/// Fails every batch with a task that no registered worker is left to try: every worker
/// that declared its job has reported the task impossible. A report checks its own task
/// (`TASK_ERROR_WORKERS`, or every worker there is); this is the same check once workers have
/// left, been lost or been dropped, which a batch would otherwise wait on forever. With no
/// worker of the job registered at all, the batch waits for one.
fn fail_stalled(g: &mut Inner) {
    let mut stalled = Vec::new();
    for (&id, b) in &g.batches {
        let eligible: Vec<&String> = g
            .workers
            .iter()
            .filter(|(_, w)| w.digests.contains_key(&b.job_id))
            .map(|(w, _)| w)
            .collect();
        if eligible.is_empty() {
            continue;
        }
        let mut errors: Vec<_> = b.task_errors.iter().collect();
        errors.sort_by_key(|(i, _)| **i);
        for (&index, errs) in errors {
            if b.results[index as usize].is_some() {
                continue;
            }
            if eligible
                .iter()
                .all(|w| errs.iter().any(|(reporter, _)| reporter == *w))
            {
                let message = errs.first().map(|e| e.1.clone()).unwrap_or_default();
                stalled.push((id, index, message));
                break;
            }
        }
    }
    for (batch, index, message) in stalled {
        tracing::warn!(
            batch,
            index,
            "every worker left for a task reported it impossible: its batch fails"
        );
        if let Some(b) = g.batches.remove(&batch) {
            if let Some(tx) = b.done {
                let _ = tx.send(Err(BatchFailure::Task {
                    batch,
                    index,
                    message,
                }));
            }
        }
    }
}

/// 128 bits no other worker can predict, for worker ids: a worker id is what `Report` and
/// `Leave` trust, so a counter alone would let one worker speak for another. SipHash keyed
/// by the process's random `RandomState` keys.
fn unguessable(n: u64) -> String {
    use std::hash::{BuildHasher, Hasher};
    let half = |salt: u64| {
        let mut h = std::collections::hash_map::RandomState::new().build_hasher();
        h.write_u64(n);
        h.write_u64(salt);
        h.finish()
    };
    format!("{:016x}{:016x}", half(1), half(2))
}

/// Puts the leases matching `expired(owner, deadline)` back at the front of their queues (in
/// index order); returns how many.
fn requeue(g: &mut Inner, expired: impl Fn(&str, Instant) -> bool) -> usize {
    let mut n = 0;
    for b in g.batches.values_mut() {
        let mut back: Vec<u32> = b
            .leased
            .iter()
            .filter(|(_, (owner, deadline))| expired(owner, *deadline))
            .map(|(i, _)| *i)
            .collect();
        back.sort_unstable();
        for i in back.iter().rev() {
            b.leased.remove(i);
            b.pending.push_front(*i);
        }
        n += back.len();
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    fn task() -> v1::Task {
        v1::Task {
            scenario_id: "train/pf1/bus1".into(),
            ..Default::default()
        }
    }

    fn result(t: &v1::Task, reward: f64) -> v1::TaskResult {
        v1::TaskResult {
            job_id: t.job_id.clone(),
            batch: t.batch,
            index: t.index,
            reward,
            ..Default::default()
        }
    }

    fn rep(accepted: u32, ignored: u32) -> Reported {
        Reported {
            accepted,
            ignored,
            ..Default::default()
        }
    }

    fn digest(_: &str) -> Option<String> {
        Some("d".into())
    }

    #[tokio::test]
    async fn a_lease_looks_up_each_open_batch_once_however_many_workers_there_are() {
        // The service's lookup reads the job's record: a lease that asked once per worker
        // and batch cost 64 lookups on a 64-worker cluster, under the pool's lock.
        let pool = Pool::new(1, Duration::from_secs(60), Duration::from_secs(60));
        let workers: Vec<String> = (0..50)
            .map(|k| {
                let id = pool.register(4, format!("w{k}"));
                pool.declare(&id, &[("j".into(), "d".into())]);
                id
            })
            .collect();
        let _one = pool.open("j", vec![task(); 10], 0);
        let _two = pool.open("j", vec![task(); 10], 0);
        let calls = std::cell::Cell::new(0);
        let counted = |_: &str| {
            calls.set(calls.get() + 1);
            Some("d".to_string())
        };
        match pool.lease(&workers[7], 2, counted) {
            LeaseOutcome::Tasks(t) => assert_eq!(t.len(), 2),
            other => panic!("{other:?}"),
        }
        assert_eq!(calls.get(), 2);
    }

    #[tokio::test]
    async fn a_worker_leases_ahead_only_while_there_is_work_for_everyone() {
        let pool = Pool::new(1, Duration::from_secs(60), Duration::from_secs(60));
        // Two one-core workers, each asking for a task to run and one to keep waiting.
        let a = pool.register(1, "a".into());
        let b = pool.register(1, "b".into());
        pool.declare(&a, &[("j".into(), "d".into())]);
        pool.declare(&b, &[("j".into(), "d".into())]);
        let count = |o: LeaseOutcome| match o {
            LeaseOutcome::Tasks(t) => t.len(),
            _ => 0,
        };
        // Five tasks: more than the two cores, so a may take its waiting task too.
        let _five = pool.open("j", vec![task(); 5], 0);
        assert_eq!(count(pool.lease(&a, 2, digest)), 2);
        // Three left, still more than two cores.
        assert_eq!(count(pool.lease(&b, 2, digest)), 2);
        // One left: only a worker with a free core gets it, and neither has one.
        assert_eq!(count(pool.lease(&a, 2, digest)), 0);
        assert_eq!(count(pool.lease(&b, 2, digest)), 0);
        // A batch of two for two idle workers: one each, not both to the first that asks.
        let pool = Pool::new(2, Duration::from_secs(60), Duration::from_secs(60));
        let a = pool.register(1, "a".into());
        let b = pool.register(1, "b".into());
        pool.declare(&a, &[("j".into(), "d".into())]);
        pool.declare(&b, &[("j".into(), "d".into())]);
        let _two = pool.open("j", vec![task(); 2], 0);
        assert_eq!(count(pool.lease(&a, 2, digest)), 1);
        assert_eq!(count(pool.lease(&b, 2, digest)), 1);
    }

    #[tokio::test]
    async fn outcomes_come_in_task_order_whoever_ran_them() {
        let pool = Pool::new(1, Duration::from_secs(60), Duration::from_secs(60));
        let a = pool.register(2, "a".into());
        let b = pool.register(2, "b".into());
        assert_eq!(pool.lease(&a, 2, digest), LeaseOutcome::Idle);
        let (_, rx) = pool.open("j", vec![task(); 4], 0);
        assert_eq!(pool.lease(&a, 2, digest), LeaseOutcome::Join("j".into()));
        pool.declare(&a, &[("j".into(), "d".into())]);
        pool.declare(&b, &[("j".into(), "d".into())]);
        let LeaseOutcome::Tasks(ta) = pool.lease(&a, 2, digest) else {
            panic!()
        };
        let LeaseOutcome::Tasks(tb) = pool.lease(&b, 2, digest) else {
            panic!()
        };
        assert_eq!(pool.lease(&b, 2, digest), LeaseOutcome::Idle);
        // b finishes first, and reports one result twice.
        assert_eq!(
            pool.report(&b, vec![result(&tb[1], 3.0), result(&tb[0], 2.0)]),
            rep(2, 0)
        );
        assert_eq!(pool.report(&b, vec![result(&tb[1], 3.0)]), rep(0, 1));
        assert_eq!(
            pool.report(&a, vec![result(&ta[0], 0.0), result(&ta[1], 1.0)]),
            rep(2, 0)
        );
        let out = rx.await.unwrap().unwrap();
        let rewards: Vec<f64> = out.iter().map(|o| o.reward).collect();
        assert_eq!(rewards, [0.0, 1.0, 2.0, 3.0]);
        // Late results of a closed batch are ignored.
        assert_eq!(pool.report(&a, vec![result(&ta[0], 9.0)]), rep(0, 1));
    }

    #[tokio::test]
    async fn a_lost_workers_leases_are_reissued_and_a_mismatched_digest_gets_nothing() {
        let pool = Pool::new(1, Duration::from_secs(60), Duration::from_millis(50));
        let a = pool.register(1, "a".into());
        pool.declare(&a, &[("j".into(), "d".into())]);
        let (_, rx) = pool.open("j", vec![task(); 2], 0);
        let LeaseOutcome::Tasks(ta) = pool.lease(&a, 2, digest) else {
            panic!()
        };
        assert_eq!(ta.len(), 2);
        std::thread::sleep(Duration::from_millis(80));
        let b = pool.register(1, "b".into());
        pool.declare(&b, &[("j".into(), "other".into())]);
        assert_eq!(pool.reap(), 2);
        assert_eq!(pool.lease(&a, 2, digest), LeaseOutcome::UnknownWorker);
        assert_eq!(
            pool.lease(&b, 2, digest),
            LeaseOutcome::Idle,
            "wrong case files"
        );
        let c = pool.register(1, "c".into());
        pool.declare(&c, &[("j".into(), "d".into())]);
        let LeaseOutcome::Tasks(tc) = pool.lease(&c, 5, digest) else {
            panic!()
        };
        assert_eq!(
            (tc[0].index, tc[1].index),
            (0, 1),
            "re-issued in index order"
        );
        // The lost worker's late result still counts once; the re-issued copy is then ignored.
        assert_eq!(pool.report(&a, vec![result(&ta[0], 5.0)]), rep(1, 0));
        assert_eq!(
            pool.report(&c, vec![result(&tc[0], 5.0), result(&tc[1], 6.0)]),
            rep(1, 1)
        );
        assert_eq!(rx.await.unwrap().unwrap().len(), 2);
    }

    #[tokio::test]
    async fn a_task_error_fails_the_batch_and_withdraw_ends_it() {
        let pool = Pool::new(1, Duration::from_secs(60), Duration::from_secs(60));
        let a = pool.register(1, "a".into());
        pool.declare(&a, &[("j".into(), "d".into())]);
        let (_, rx) = pool.open("j", vec![task(); 2], 0);
        let LeaseOutcome::Tasks(ta) = pool.lease(&a, 1, digest) else {
            panic!()
        };
        let mut r = result(&ta[0], 0.0);
        r.error = "scenario unknown".into();
        pool.report(&a, vec![r]);
        assert!(matches!(rx.await.unwrap(), Err(BatchFailure::Task { .. })));
        let (_, rx) = pool.open("j", vec![task(); 2], 0);
        pool.withdraw("j");
        assert_eq!(rx.await.unwrap(), Err(BatchFailure::Withdrawn));
    }

    fn ready(pool: &Pool, name: &str) -> String {
        let w = pool.register(1, name.into());
        pool.declare(&w, &[("j".into(), "d".into())]);
        w
    }

    fn leased(pool: &Pool, w: &str, n: usize) -> Vec<v1::Task> {
        match pool.lease(w, n, digest) {
            LeaseOutcome::Tasks(t) => t,
            other => panic!("{other:?}"),
        }
    }

    #[tokio::test]
    async fn only_a_holder_of_the_lease_fills_a_slot() {
        let pool = Pool::new(1, Duration::from_secs(60), Duration::from_secs(60));
        let a = ready(&pool, "a");
        let b = ready(&pool, "b");
        let (_, rx) = pool.open("j", vec![task(); 2], 0);
        let ta = leased(&pool, &a, 1);
        // b holds task 1, not task 0; an unregistered id holds nothing.
        let tb = leased(&pool, &b, 1);
        assert_eq!(pool.report(&b, vec![result(&ta[0], 7.0)]), rep(0, 1));
        assert_eq!(pool.report("w9-99", vec![result(&ta[0], 7.0)]), rep(0, 1));
        assert_eq!(pool.report(&a, vec![result(&ta[0], 1.0)]), rep(1, 0));
        assert_eq!(pool.report(&b, vec![result(&tb[0], 2.0)]), rep(1, 0));
        let out = rx.await.unwrap().unwrap();
        assert_eq!(out.iter().map(|o| o.reward).collect::<Vec<_>>(), [1.0, 2.0]);
        assert_eq!(pool.counters().ignored, 2);
    }

    #[tokio::test]
    async fn invalid_results_are_rejected_re_leased_and_a_repeat_offender_dropped() {
        let pool = Pool::new(1, Duration::from_secs(60), Duration::from_secs(60));
        let bad = ready(&pool, "bad");
        let mut stats_task = task();
        stats_task.record_stats = true;
        let (_, rx) = pool.open("j", vec![task(), stats_task], 2);
        let t = leased(&pool, &bad, 2);
        let stat = |n: u64, m2: f64| v1::RunningStat {
            n,
            mean: vec![0.0; 2],
            m2: vec![m2; 2],
        };
        let with_stats = |n: u64, m2: f64| {
            let mut r = result(&t[1], 0.0);
            r.steps = 3;
            r.stats = Some(stat(n, m2));
            r
        };
        let negative_m2 = with_stats(3, -1.0);
        let wrong_count = with_stats(5, 1.0);
        let r = pool.report(&bad, vec![result(&t[0], f64::INFINITY), negative_m2]);
        assert_eq!((r.accepted, r.rejected, r.dropped), (0, 2, false));
        // Both went back to the queue; a third bad result drops the worker.
        let again = leased(&pool, &bad, 1);
        let mut nan = result(&again[0], 0.0);
        nan.reward = f64::NAN;
        let r = pool.report(&bad, vec![nan, wrong_count]);
        assert!(r.dropped && r.rejected >= 1, "{r:?}");
        assert_eq!(pool.lease(&bad, 1, digest), LeaseOutcome::UnknownWorker);
        assert_eq!(pool.counters().dropped_workers, 1);
        // What it still holds counts for nothing now.
        assert_eq!(pool.report(&bad, vec![result(&t[0], -1.0)]), rep(0, 1));
        // A good worker finishes the batch with valid results.
        let good = ready(&pool, "good");
        let t = leased(&pool, &good, 2);
        assert_eq!(t.len(), 2);
        let (plain, stats) = if t[0].record_stats {
            (&t[1], &t[0])
        } else {
            (&t[0], &t[1])
        };
        let mut ok = result(stats, -2.0);
        ok.steps = 3;
        ok.stats = Some(stat(3, 0.5));
        assert_eq!(pool.report(&good, vec![result(plain, -1.0), ok]), rep(2, 0));
        let out = rx.await.unwrap().unwrap();
        assert_eq!(out[0].reward, -1.0);
        assert_eq!(out[1].stats.as_ref().unwrap().n, 3);
    }

    #[tokio::test]
    async fn a_task_error_goes_to_another_worker_before_it_fails_the_batch() {
        let pool = Pool::new(1, Duration::from_secs(60), Duration::from_secs(60));
        let a = ready(&pool, "a");
        let b = ready(&pool, "b");
        let (_, rx) = pool.open("j", vec![task()], 0);
        let ta = leased(&pool, &a, 1);
        let mut r = result(&ta[0], 0.0);
        r.error = "cannot build the scenario".into();
        assert_eq!(pool.report(&a, vec![r.clone()]), rep(1, 0));
        // a's word alone does not fail the job: b gets the task.
        let tb = leased(&pool, &b, 1);
        assert_eq!(tb[0].index, 0);
        r.batch = tb[0].batch;
        assert_eq!(pool.report(&b, vec![r]), rep(1, 0));
        assert!(matches!(rx.await.unwrap(), Err(BatchFailure::Task { .. })));
    }

    #[tokio::test]
    async fn a_task_error_fails_the_batch_when_the_other_worker_leaves_or_is_lost() {
        for lost in [false, true] {
            let pool = Pool::new(1, Duration::from_secs(60), Duration::from_millis(50));
            let a = ready(&pool, "a");
            let b = ready(&pool, "b");
            let (_, mut rx) = pool.open("j", vec![task()], 0);
            let ta = leased(&pool, &a, 1);
            let mut r = result(&ta[0], 0.0);
            r.error = "cannot build the scenario".into();
            assert_eq!(pool.report(&a, vec![r]), rep(1, 0));
            // b could still run it: the batch waits.
            assert_eq!(pool.reap(), 0);
            assert!(rx.try_recv().is_err(), "b is still there");
            if lost {
                std::thread::sleep(Duration::from_millis(80));
                assert!(pool.heartbeat(&a));
                pool.reap();
            } else {
                pool.leave(&b);
            }
            // a is the only worker left, and it cannot run the task: the job fails, where it
            // waited forever.
            match rx.try_recv() {
                Ok(Err(BatchFailure::Task { index, message, .. })) => {
                    assert_eq!((index, message.as_str()), (0, "cannot build the scenario"));
                }
                other => panic!("lost {lost}: {other:?}"),
            }
        }
    }

    #[tokio::test]
    async fn heartbeats_do_not_extend_a_lease_past_its_deadline() {
        let pool = Pool::new(1, Duration::from_millis(60), Duration::from_secs(60));
        let a = ready(&pool, "a");
        let (_, _rx) = pool.open("j", vec![task()], 0);
        leased(&pool, &a, 1);
        for _ in 0..4 {
            std::thread::sleep(Duration::from_millis(25));
            assert!(pool.heartbeat(&a));
        }
        assert_eq!(pool.reap(), 1, "the lease ended at its deadline");
        let b = ready(&pool, "b");
        assert_eq!(leased(&pool, &b, 1)[0].index, 0);
    }

    #[tokio::test]
    async fn a_task_error_is_not_leased_back_to_its_reporter_nor_steals_a_live_lease() {
        let pool = Pool::new(1, Duration::from_secs(60), Duration::from_secs(60));
        let a = ready(&pool, "a");
        let b = ready(&pool, "b");
        let (_, rx) = pool.open("j", vec![task(); 2], 0);
        let ta = leased(&pool, &a, 1);
        let mut err = result(&ta[0], 0.0);
        err.error = "cannot build".into();
        assert_eq!(pool.report(&a, vec![err.clone()]), rep(1, 0));
        // a gets task 1, not task 0 back; b gets task 0.
        let ta2 = leased(&pool, &a, 2);
        assert_eq!(ta2.iter().map(|t| t.index).collect::<Vec<_>>(), [1]);
        let tb = leased(&pool, &b, 2);
        assert_eq!(tb.iter().map(|t| t.index).collect::<Vec<_>>(), [0]);
        // a's second word on task 0 (it held it once) does not take b's live lease away.
        assert_eq!(pool.report(&a, vec![err]), rep(1, 0));
        assert_eq!(pool.gauges().1, 2, "both leases live");
        assert_eq!(pool.report(&b, vec![result(&tb[0], 1.0),]), rep(1, 0));
        assert_eq!(pool.report(&a, vec![result(&ta2[0], 2.0)]), rep(1, 0));
        let out = rx.await.unwrap().unwrap();
        assert_eq!(out.iter().map(|o| o.reward).collect::<Vec<_>>(), [1.0, 2.0]);
        // Worker ids carry 128 unpredictable bits: two pools never agree.
        let other = Pool::new(1, Duration::from_secs(60), Duration::from_secs(60));
        let c = other.register(1, "a".into());
        assert_ne!(c, a);
        assert_eq!(c.rsplit('-').next().unwrap().len(), 32, "{c}");
    }
}
