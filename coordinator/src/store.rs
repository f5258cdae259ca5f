//! Jobs: their records in memory and on disk.
//!
//! Layout of the state directory:
//! ```text
//! state-dir/
//!   incarnation            coordinator starts so far (batch ids carry it)
//!   endpoints.json         the addresses this run listens on
//!   jobs/<id>/job.json     the record: spec, state, progress
//!   jobs/<id>/checkpoint.json   the last checkpoint, sealed with its SHA-256 (atomic writes)
//!   jobs/<id>/checkpoint-policy.json   the policy of that checkpoint (what `GetPolicy` serves
//!                               after a restart, a failure or a cancellation)
//!   jobs/<id>/metrics.jsonl     one line per closed iteration (0: the start evaluation)
//!   jobs/<id>/policy.json       the trained policy, once the job succeeded
//!   jobs/<id>/job.json.damaged  a record that could not be read, set aside at start
//!   jobs/<id>.incomplete/       a job directory without job.json (a crash while it was
//!                               created), moved aside at start; its number stays taken
//! ```
//! Every file is written to a temporary name, synced, renamed, and the directory synced, so a
//! crash never leaves a torn one and a failed write leaves no temporary file behind.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use proto::Bytes;

use proto::v1;
use serde::{Deserialize, Serialize};
use tokio::sync::watch;

/// A job's life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum State {
    /// Waiting for its turn.
    Queued,
    /// Training (resumed from its checkpoint after a restart).
    Running,
    /// Done; the policy is in `policy.json`.
    Succeeded,
    /// Stopped by an error (in `message`).
    Failed,
    /// Stopped by a user.
    Cancelled,
}

impl State {
    /// Whether the job has ended.
    pub fn terminal(self) -> bool {
        matches!(self, State::Succeeded | State::Failed | State::Cancelled)
    }

    /// The wire enum.
    pub fn to_wire(self) -> v1::JobState {
        match self {
            State::Queued => v1::JobState::Queued,
            State::Running => v1::JobState::Running,
            State::Succeeded => v1::JobState::Succeeded,
            State::Failed => v1::JobState::Failed,
            State::Cancelled => v1::JobState::Cancelled,
        }
    }
}

/// What `job.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobRecord {
    /// Id (`job-0001`).
    pub id: String,
    /// Submission order.
    pub seq: u64,
    /// User's name for it.
    pub name: String,
    /// State.
    pub state: State,
    /// Why it failed or was cancelled.
    pub message: String,
    /// The self-contained spec (TOML), case files inline (hundreds of kB): shared, so that
    /// a snapshot of the record (every status, listing and lease asks for one) copies none.
    pub spec_toml: Arc<str>,
    /// Digest of the case files, as this coordinator read them.
    pub case_digest: String,
    /// Method (for listings).
    pub method: String,
    /// Iterations completed and in all.
    pub iteration: u64,
    /// In all.
    pub iterations: u64,
    /// Episodes run.
    pub episodes: u64,
    /// Latest evaluation on the training scenarios.
    pub eval_reward: Option<f64>,
    /// Failed scenarios in it.
    pub eval_failed: Option<u32>,
}

impl JobRecord {
    /// The wire status.
    pub fn to_wire(&self) -> v1::JobStatus {
        v1::JobStatus {
            job_id: self.id.clone(),
            name: self.name.clone(),
            state: self.state.to_wire() as i32,
            iteration: self.iteration,
            iterations: self.iterations,
            method: self.method.clone(),
            message: bounded(&self.message, MAX_MESSAGE_CHARS),
            episodes: self.episodes,
            eval_reward: self.eval_reward,
            eval_failed: self.eval_failed,
        }
    }
}

/// Longest failure message a status carries (the record keeps all of it).
const MAX_MESSAGE_CHARS: usize = 4096;

/// `text`, cut at `max` characters with a mark.
fn bounded(text: &str, max: usize) -> String {
    match text.char_indices().nth(max) {
        None => text.to_string(),
        Some((at, _)) => format!("{} [...]", &text[..at]),
    }
}

/// One job in memory.
#[derive(Debug)]
pub struct Job {
    /// The record (persisted on every change of state or progress).
    pub record: Mutex<JobRecord>,
    /// The metrics lines so far (what `Watch` replays).
    pub history: Mutex<Vec<(u64, String)>>,
    /// Bumped on every change (watchers wait on it).
    pub changed: watch::Sender<u64>,
    /// Set to cancel.
    pub cancel: watch::Sender<bool>,
    /// The training parameter versions workers may fetch (the last few), each encoded once
    /// when published: every fetch is answered with the same bytes.
    pub versions: Mutex<Vec<(u64, Bytes)>>,
    /// The versions of running evaluations, each removed when its evaluation ends; kept apart
    /// so that no number of evaluations can evict a training version.
    pub eval_versions: Mutex<BTreeMap<u64, Bytes>>,
    /// The policy at the last closed iteration, with that iteration (what `GetPolicy` and
    /// `Evaluate` serve while the job runs).
    pub policy: Mutex<Option<(u64, Arc<Vec<u8>>)>>,
    /// Its directory.
    pub dir: PathBuf,
    /// The record's case digest, which never changes: read by every lease without the
    /// record's lock (which `update` holds through a write to disk).
    case_digest: Arc<str>,
}

impl Job {
    fn new(record: JobRecord, dir: PathBuf, history: Vec<(u64, String)>) -> Job {
        Job {
            case_digest: record.case_digest.as_str().into(),
            record: Mutex::new(record),
            history: Mutex::new(history),
            changed: watch::channel(0).0,
            cancel: watch::channel(false).0,
            versions: Mutex::new(Vec::new()),
            eval_versions: Mutex::new(BTreeMap::new()),
            policy: Mutex::new(None),
            dir,
        }
    }

    /// A copy of the record.
    pub fn snapshot(&self) -> JobRecord {
        lock(&self.record).clone()
    }

    /// The digest of the job's case files (what every lease checks a worker's against).
    pub fn case_digest(&self) -> String {
        self.case_digest.to_string()
    }

    /// Changes the record, persists it, and wakes the watchers.
    ///
    /// # Errors
    /// The record could not be written.
    pub fn update(&self, f: impl FnOnce(&mut JobRecord)) -> std::io::Result<()> {
        {
            // Written under the lock, so the file never ends older than memory when two
            // updates race (the runner's and a user's cancel).
            let mut r = lock(&self.record);
            f(&mut r);
            write_atomic(
                &self.dir.join("job.json"),
                serde_json::to_vec_pretty(&*r)?.as_slice(),
            )?;
        }
        self.changed.send_modify(|n| *n += 1);
        Ok(())
    }

    /// Appends a metrics line (to memory and `metrics.jsonl`).
    ///
    /// # Errors
    /// The file could not be written.
    pub fn push_metrics(&self, iteration: u64, line: String) -> std::io::Result<()> {
        use std::io::Write;
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.dir.join("metrics.jsonl"))?;
        writeln!(f, "{line}")?;
        f.sync_data()?;
        lock(&self.history).push((iteration, line));
        self.changed.send_modify(|n| *n += 1);
        Ok(())
    }

    /// Keeps the metrics of iterations up to `iteration` (what a resumed run continues from).
    ///
    /// # Errors
    /// The file could not be rewritten.
    pub fn truncate_metrics(&self, iteration: u64) -> std::io::Result<()> {
        let mut h = lock(&self.history);
        h.retain(|(i, _)| *i <= iteration);
        let text: String = h.iter().map(|(_, l)| format!("{l}\n")).collect();
        write_atomic(&self.dir.join("metrics.jsonl"), text.as_bytes())
    }

    /// Publishes an evaluation's parameter version for as long as the returned guard lives.
    pub fn publish_eval(self: &Arc<Self>, v: &v1::VersionData) -> EvalVersion {
        let version = v.version;
        let data = proto::convert::encode_version(v);
        lock(&self.eval_versions).insert(version, data);
        EvalVersion {
            job: self.clone(),
            version,
        }
    }

    /// Publishes a training parameter version (keeping the last four).
    pub fn publish(&self, v: &v1::VersionData) {
        // Encoded before the lock is taken (megabytes with a guided subspace).
        let data = proto::convert::encode_version(v);
        let mut vs = lock(&self.versions);
        vs.retain(|(version, _)| *version != v.version);
        vs.push((v.version, data));
        if vs.len() > 4 {
            vs.remove(0);
        }
    }

    /// Drops the training versions (megabytes each with a guided subspace): a job that ended
    /// publishes none again, and an evaluation of it publishes its own.
    pub fn release_versions(&self) {
        *lock(&self.versions) = Vec::new();
    }

    /// A published version, encoded (a `VersionData`).
    pub fn version(&self, version: u64) -> Option<Bytes> {
        let training = lock(&self.versions)
            .iter()
            .find(|(v, _)| *v == version)
            .map(|(_, data)| data.clone());
        training.or_else(|| lock(&self.eval_versions).get(&version).cloned())
    }

    /// The policy of the last checkpoint, with its iteration (none before the first).
    ///
    /// # Errors
    /// The file exists but cannot be read.
    pub fn checkpoint_policy(&self) -> std::io::Result<Option<(u64, Vec<u8>)>> {
        let path = self.dir.join(CHECKPOINT_POLICY);
        match std::fs::read(&path) {
            Ok(bytes) => {
                let iteration = serde_json::from_slice::<serde_json::Value>(&bytes)
                    .ok()
                    .and_then(|v| v.get("provenance")?.get("iteration")?.as_u64())
                    .unwrap_or(0);
                Ok(Some((iteration, bytes)))
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e),
        }
    }
}

/// The file beside a checkpoint with its policy.
pub const CHECKPOINT_POLICY: &str = "checkpoint-policy.json";

/// An evaluation's published version; dropping it unpublishes the version.
#[derive(Debug)]
pub struct EvalVersion {
    job: Arc<Job>,
    version: u64,
}

impl Drop for EvalVersion {
    fn drop(&mut self) {
        lock(&self.job.eval_versions).remove(&self.version);
    }
}

/// What a sealed checkpoint file starts with; the SHA-256 (hex) of the checkpoint's JSON
/// follows, then `CHECKPOINT_MIDDLE`, the JSON, and `}`.
const CHECKPOINT_PREFIX: &str = "{\"sha256\":\"";
const CHECKPOINT_MIDDLE: &str = "\",\"checkpoint\":";

fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// A checkpoint's file bytes: its JSON sealed with its SHA-256, so that a damaged file is
/// refused on load instead of resuming from wrong numbers.
pub fn seal_checkpoint(cp: &es_core::train::Checkpoint) -> Vec<u8> {
    let body = serde_json::to_vec(cp).expect("a checkpoint serializes");
    let mut out = Vec::with_capacity(body.len() + 96);
    out.extend_from_slice(CHECKPOINT_PREFIX.as_bytes());
    out.extend_from_slice(sha256_hex(&body).as_bytes());
    out.extend_from_slice(CHECKPOINT_MIDDLE.as_bytes());
    out.extend_from_slice(&body);
    out.push(b'}');
    out
}

/// Reads a checkpoint file: a sealed one (its checksum verified) or a plain checkpoint JSON
/// (what older versions wrote and what a user may hand in).
///
/// # Errors
/// A checksum that does not match, or JSON that is not a checkpoint.
pub fn open_checkpoint(bytes: &[u8]) -> Result<es_core::train::Checkpoint, String> {
    let prefix = CHECKPOINT_PREFIX.as_bytes();
    if let Some(rest) = bytes.strip_prefix(prefix) {
        let (hex, rest) = rest.split_at_checked(64).ok_or("truncated checksum")?;
        let body = rest
            .strip_prefix(CHECKPOINT_MIDDLE.as_bytes())
            .and_then(|b| b.strip_suffix(b"}"))
            .ok_or("not a sealed checkpoint (damaged envelope)")?;
        if sha256_hex(body).as_bytes() != hex {
            return Err(
                "its SHA-256 does not match the one it was written with (the file is damaged)"
                    .into(),
            );
        }
        return parse_checkpoint(body);
    }
    parse_checkpoint(bytes)
}

/// A checkpoint's JSON, with its guided subspace's shape checked: its fields are private to
/// `es_core` (which indexes by them without checking), so they are read from the JSON.
fn parse_checkpoint(body: &[u8]) -> Result<es_core::train::Checkpoint, String> {
    let cp: es_core::train::Checkpoint = serde_json::from_slice(body).map_err(|e| e.to_string())?;
    let shape: CheckpointShape = serde_json::from_slice(body).map_err(|e| e.to_string())?;
    let s = shape.optimizer.subspace;
    let n = cp.optimizer.params().len();
    let config = cp.optimizer.config();
    let k_max = match config.method {
        es_core::optimizer::Method::GuidedEs | es_core::optimizer::Method::GuidedMetaEs => {
            config.subspace
        }
        es_core::optimizer::Method::Es | es_core::optimizer::Method::Ars => 0,
    };
    let problem = if s.n != n {
        Some(format!("its dimension is {}, the parameters {n}", s.n))
    } else if s.k_max != k_max {
        Some(format!("it keeps {} vectors, its config {k_max}", s.k_max))
    } else if s.gradients.len() > k_max {
        Some(format!("{} gradients, at most {k_max}", s.gradients.len()))
    } else if let Some(g) = s.gradients.iter().find(|g| g.0 != n) {
        Some(format!("a gradient of {} values, not {n}", g.0))
    } else if s.basis_k > s.gradients.len() || Some(s.basis.0) != n.checked_mul(s.basis_k) {
        Some(format!(
            "a basis of {} values and {} vectors from {} gradients of {n}",
            s.basis.0,
            s.basis_k,
            s.gradients.len()
        ))
    } else {
        None
    };
    match problem {
        Some(p) => Err(format!("field `checkpoint.optimizer.subspace`: {p}")),
        None => Ok(cp),
    }
}

/// What [`parse_checkpoint`] reads of a checkpoint beyond its typed form.
#[derive(Deserialize)]
struct CheckpointShape {
    optimizer: OptimizerShape,
}

#[derive(Deserialize)]
struct OptimizerShape {
    subspace: SubspaceShape,
}

#[derive(Deserialize)]
struct SubspaceShape {
    n: usize,
    k_max: usize,
    gradients: Vec<Counted>,
    basis: Counted,
    basis_k: usize,
}

/// The length of a JSON array, its elements skipped.
struct Counted(usize);

impl<'de> Deserialize<'de> for Counted {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Counted, D::Error> {
        struct Count;
        impl<'de> serde::de::Visitor<'de> for Count {
            type Value = Counted;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("an array")
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut a: A,
            ) -> Result<Counted, A::Error> {
                let mut n = 0;
                while a.next_element::<serde::de::IgnoredAny>()?.is_some() {
                    n += 1;
                }
                Ok(Counted(n))
            }
        }
        d.deserialize_seq(Count)
    }
}

/// Locks, taking over a poisoned lock (every update leaves consistent data).
pub fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Writes `bytes` to `path` through a temporary file and a rename.
///
/// # Errors
/// The file could not be written.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let tmp = path.with_extension("tmp");
    let written = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = written {
        // A full disk must not leave the partial file behind as well.
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    // The rename is durable only once the directory entry is.
    if let Some(dir) = path.parent() {
        let dir = if dir.as_os_str().is_empty() {
            Path::new(".")
        } else {
            dir
        };
        // Some filesystems cannot sync a directory; the rename itself has happened then.
        if let Err(e) = std::fs::File::open(dir).and_then(|d| d.sync_all()) {
            if !matches!(
                e.kind(),
                std::io::ErrorKind::Unsupported | std::io::ErrorKind::InvalidInput
            ) {
                return Err(e);
            }
        }
    }
    Ok(())
}

/// All jobs.
#[derive(Debug)]
pub struct Store {
    /// The state directory.
    pub dir: PathBuf,
    jobs: Mutex<BTreeMap<String, Arc<Job>>>,
    next_seq: Mutex<u64>,
}

impl Store {
    /// Opens (or creates) a state directory and loads its jobs.
    ///
    /// # Errors
    /// The directory cannot be read (a damaged record is set aside, not an error).
    pub fn open(dir: &Path) -> Result<Store, String> {
        let jobs_dir = dir.join("jobs");
        std::fs::create_dir_all(&jobs_dir)
            .map_err(|e| format!("cannot create {}: {e}", jobs_dir.display()))?;
        let mut jobs = BTreeMap::new();
        let mut next_seq = 1;
        let entries = std::fs::read_dir(&jobs_dir)
            .map_err(|e| format!("cannot read {}: {e}", jobs_dir.display()))?;
        for entry in entries {
            let entry = entry.map_err(|e| e.to_string())?;
            let jdir = entry.path();
            // Every job directory's number stays taken, whatever it holds: a new job must
            // never get another's directory (and resume from its checkpoint).
            let name = entry.file_name().to_string_lossy().into_owned();
            let number = name.strip_prefix("job-").and_then(|n| {
                let digits = n.split('.').next().unwrap_or_default();
                digits.parse::<u64>().ok()
            });
            if let Some(seq) = number {
                next_seq = next_seq.max(seq + 1);
            }
            let path = jdir.join("job.json");
            if !path.exists() {
                let plain = number.is_some() && !name.contains('.');
                if plain && jdir.is_dir() && !jdir.join("job.json.damaged").exists() {
                    // A crash while the job was created (its checkpoint written, its record
                    // not yet): no client was told of it. Moved aside for an operator.
                    let aside = jdir.with_file_name(format!("{name}.incomplete"));
                    tracing::warn!(
                        "{} has no job.json (a submission interrupted by a crash); moved aside \
                         as {} and skipped",
                        jdir.display(),
                        aside.display()
                    );
                    if let Err(e) = std::fs::rename(&jdir, &aside) {
                        tracing::warn!("cannot move {} aside: {e}", jdir.display());
                    }
                }
                continue;
            }
            let rec: JobRecord = match std::fs::read_to_string(&path)
                .map_err(|e| e.to_string())
                .and_then(|t| serde_json::from_str(&t).map_err(|e| e.to_string()))
            {
                Ok(r) => r,
                Err(e) => {
                    // One damaged record must not keep the coordinator (and every other job)
                    // down: it is set aside for an operator to look at. Its id stays taken, so
                    // that no new job gets its directory (and its checkpoint).
                    let aside = jdir.join("job.json.damaged");
                    tracing::warn!(
                        "{} is damaged ({e}); set aside as {} and skipped",
                        path.display(),
                        aside.display()
                    );
                    if let Err(e) = std::fs::rename(&path, &aside) {
                        tracing::warn!("cannot set {} aside: {e}", path.display());
                    }
                    continue;
                }
            };
            let history = std::fs::read_to_string(jdir.join("metrics.jsonl"))
                .unwrap_or_default()
                .lines()
                .filter_map(|l| {
                    let v: serde_json::Value = serde_json::from_str(l).ok()?;
                    Some((v.get("iteration")?.as_u64()?, l.to_string()))
                })
                .collect();
            next_seq = next_seq.max(rec.seq + 1);
            jobs.insert(rec.id.clone(), Arc::new(Job::new(rec, jdir, history)));
        }
        Ok(Store {
            dir: dir.to_path_buf(),
            jobs: Mutex::new(jobs),
            next_seq: Mutex::new(next_seq),
        })
    }

    /// Adds a job (queued) and persists it.
    ///
    /// # Errors
    /// Its directory cannot be written.
    pub fn create(
        &self,
        name: String,
        spec_toml: String,
        case_digest: String,
        method: String,
        iterations: u64,
        checkpoint: Option<&[u8]>,
    ) -> std::io::Result<Arc<Job>> {
        std::fs::create_dir_all(self.dir.join("jobs"))?;
        // A directory with anything in it is never reused (another job's files, or what an
        // operator put there): its number is skipped.
        let (seq, id, dir) = loop {
            let seq = {
                let mut s = lock(&self.next_seq);
                let v = *s;
                *s += 1;
                v
            };
            let id = format!("job-{seq:04}");
            let dir = self.dir.join("jobs").join(&id);
            match std::fs::create_dir(&dir) {
                Ok(()) => break (seq, id, dir),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    if std::fs::read_dir(&dir)?.next().is_none() {
                        break (seq, id, dir);
                    }
                    tracing::warn!("{} is not empty: skipping its number", dir.display());
                }
                Err(e) => return Err(e),
            }
        };
        if let Some(cp) = checkpoint {
            write_atomic(&dir.join("checkpoint.json"), cp)?;
        }
        let rec = JobRecord {
            id: id.clone(),
            seq,
            name,
            state: State::Queued,
            message: String::new(),
            spec_toml: spec_toml.into(),
            case_digest,
            method,
            iteration: 0,
            iterations,
            episodes: 0,
            eval_reward: None,
            eval_failed: None,
        };
        let job = Arc::new(Job::new(rec, dir, Vec::new()));
        job.update(|_| {})?;
        lock(&self.jobs).insert(id, job.clone());
        Ok(job)
    }

    /// A job by id.
    pub fn get(&self, id: &str) -> Option<Arc<Job>> {
        lock(&self.jobs).get(id).cloned()
    }

    /// Up to `size` jobs submitted after sequence number `after`, in submission order, and
    /// whether more follow.
    pub fn page(&self, after: u64, size: usize) -> (Vec<Arc<Job>>, bool) {
        let mut v: Vec<Arc<Job>> = self
            .all()
            .into_iter()
            .filter(|j| lock(&j.record).seq > after)
            .collect();
        let more = v.len() > size;
        v.truncate(size);
        (v, more)
    }

    /// Every job, in submission order.
    pub fn all(&self) -> Vec<Arc<Job>> {
        let mut v: Vec<Arc<Job>> = lock(&self.jobs).values().cloned().collect();
        v.sort_by_key(|j| lock(&j.record).seq);
        v
    }

    /// The job to run next: a running one (interrupted by a restart) first, then the oldest
    /// queued one.
    pub fn next_runnable(&self) -> Option<Arc<Job>> {
        let all = self.all();
        all.iter()
            .find(|j| lock(&j.record).state == State::Running)
            .or_else(|| all.iter().find(|j| lock(&j.record).state == State::Queued))
            .cloned()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_published_version_is_encoded_once_and_every_fetch_shares_the_bytes() {
        let dir = std::env::temp_dir().join(format!("fidvr-store-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let store = Store::open(&dir).unwrap();
        let job = store
            .create(
                "n".into(),
                "spec".into(),
                "digest".into(),
                "es".into(),
                3,
                None,
            )
            .unwrap();
        let v = v1::VersionData {
            job_id: job.snapshot().id,
            version: 7,
            sigma: 0.05,
            params: vec![0.25, -1.5, 3.0],
            basis: vec![1.0; 6],
            basis_k: 2,
            ..Default::default()
        };
        job.publish(&v);
        let (a, b) = (job.version(7).unwrap(), job.version(7).unwrap());
        assert_eq!(a.as_ptr(), b.as_ptr(), "two fetches, one buffer");
        let back = proto::convert::decode_version(v1::EncodedVersion { version_data: a }).unwrap();
        assert_eq!(back.params, v.params);
        assert_eq!((back.basis_k, back.basis.len()), (2, 6));
        assert!(job.version(8).is_none());
        // A record snapshot shares the spec text too.
        assert!(Arc::ptr_eq(
            &job.snapshot().spec_toml,
            &job.snapshot().spec_toml
        ));
        assert_eq!(job.case_digest(), "digest");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_job_directory_without_its_record_is_moved_aside_and_its_number_stays_taken() {
        let dir = std::env::temp_dir().join(format!("fidvr-store-crash-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        // A crash between the checkpoint and the record of a submission.
        let stranger = dir.join("jobs/job-0001");
        std::fs::create_dir_all(&stranger).unwrap();
        std::fs::write(stranger.join("checkpoint.json"), b"theirs").unwrap();
        let store = Store::open(&dir).unwrap();
        assert!(!stranger.exists());
        let aside = dir.join("jobs/job-0001.incomplete/checkpoint.json");
        assert_eq!(std::fs::read(&aside).unwrap(), b"theirs");
        // A directory with something in it, made after the store opened, is skipped too.
        std::fs::create_dir_all(dir.join("jobs/job-0002")).unwrap();
        std::fs::write(dir.join("jobs/job-0002/stray"), b"x").unwrap();
        let create = |store: &Store| {
            store
                .create(
                    "n".into(),
                    "spec".into(),
                    "digest".into(),
                    "es".into(),
                    3,
                    None,
                )
                .unwrap()
        };
        let job = create(&store);
        assert_eq!(job.snapshot().id, "job-0003");
        assert!(!job.dir.join("checkpoint.json").exists());
        drop(store);
        // After a restart the set-aside number stays taken.
        let store = Store::open(&dir).unwrap();
        assert!(dir.join("jobs/job-0001.incomplete").exists());
        assert_eq!(create(&store).snapshot().id, "job-0004");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
