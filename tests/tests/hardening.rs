//! The training service against clients and workers that do not play by the rules, with real
//! processes on loopback: oversized specs, specs naming server files, workers that send
//! non-finite results or hold leases without reporting, floods of evaluations, an insecure
//! setup off loopback, a full disk, damaged state, and a reader that closes `fidvr jobs`'s
//! pipe. Every case ends with the coordinator still serving and the next job succeeding.

use std::path::Path;
use std::time::{Duration, Instant};

use fidvr_tests::*;
use proto::v1;
use v1::jobs_client::JobsClient;
use v1::workers_client::WorkersClient;

type Channel = tonic::transport::Channel;

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

/// The tests here share two cores and time leases: one at a time.
fn serial() -> std::sync::MutexGuard<'static, ()> {
    static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// A one-iteration ARS job: a few dozen episodes.
fn tiny(dir: &Path, name: &str, extra: &[&str]) -> String {
    let mut changes = vec![
        "method = \"ars\"",
        "iterations = 1",
        "eval_every = 1",
        "checkpoint_every = 1",
    ];
    changes.extend_from_slice(extra);
    smoke_spec(dir, name, &changes)
}

async fn jobs(url: &str) -> JobsClient<Channel> {
    JobsClient::connect(url.to_string()).await.unwrap()
}

async fn submit_raw(url: &str, spec: &str, name: &str) -> Result<String, tonic::Status> {
    let text = std::fs::read_to_string(spec).unwrap();
    jobs(url)
        .await
        .submit(v1::SubmitRequest {
            spec_toml: text,
            name: name.into(),
            ..Default::default()
        })
        .await
        .map(|r| r.into_inner().job_id)
}

async fn job_status(url: &str, job: &str) -> v1::JobStatus {
    jobs(url)
        .await
        .get(v1::JobRef { job_id: job.into() })
        .await
        .unwrap()
        .into_inner()
}

/// Waits until the job has ended; its final status.
async fn wait_end(url: &str, job: &str, timeout: Duration) -> v1::JobStatus {
    let start = Instant::now();
    loop {
        let s = job_status(url, job).await;
        let state = v1::JobState::try_from(s.state).unwrap();
        if matches!(
            state,
            v1::JobState::Succeeded | v1::JobState::Failed | v1::JobState::Cancelled
        ) {
            return s;
        }
        assert!(
            start.elapsed() < timeout,
            "job {job} still {state:?} after {timeout:?}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

fn succeeded(s: &v1::JobStatus) -> bool {
    s.state == v1::JobState::Succeeded as i32
}

/// The tiny job with an `[environment]` table: the `rlgc` config naming `raw` as its case file.
fn naming_raw(dir: &Path, raw: &str) -> String {
    let spec = tiny(dir, "named.toml", &[]);
    let text: String = std::fs::read_to_string(&spec)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with("environment ="))
        .map(|l| format!("{l}\n"))
        .collect();
    let env = std::fs::read_to_string(repo_root().join("configs/env/rlgc.toml")).unwrap();
    let mut table = format!("\n[environment]\nraw = \"{raw}\"\n");
    for l in env.lines() {
        match l.strip_prefix('[') {
            Some(rest) => table.push_str(&format!("[environment.{rest}\n")),
            None => table.push_str(&format!("{l}\n")),
        }
    }
    std::fs::write(&spec, text + &table).unwrap();
    spec
}

/// A worker speaking the raw protocol: registers, and leases what a real one would.
struct FakeWorker {
    client: WorkersClient<Channel>,
    id: String,
}

impl FakeWorker {
    async fn register(url: &str) -> FakeWorker {
        let mut client = WorkersClient::connect(url.to_string()).await.unwrap();
        let id = client
            .register(v1::RegisterRequest {
                cores: 1,
                version: proto::VERSION.into(),
                hostname: "fake".into(),
            })
            .await
            .unwrap()
            .into_inner()
            .worker_id;
        FakeWorker { client, id }
    }

    /// Leases until it gets tasks of `job` (declared with the coordinator's own digest).
    async fn lease(&mut self, job: &str, max_tasks: u32) -> Vec<v1::Task> {
        let digest = self
            .client
            .fetch_job(v1::JobRef { job_id: job.into() })
            .await
            .unwrap()
            .into_inner()
            .case_digest;
        let start = Instant::now();
        loop {
            let r = self
                .client
                .lease(v1::LeaseRequest {
                    worker_id: self.id.clone(),
                    max_tasks,
                    ready_jobs: vec![v1::JobDigest {
                        job_id: job.into(),
                        case_digest: digest.clone(),
                    }],
                })
                .await
                .unwrap()
                .into_inner();
            if !r.tasks.is_empty() {
                return r.tasks;
            }
            assert!(!r.reregister, "the coordinator forgot the fake worker");
            assert!(start.elapsed().as_secs() < 60, "no task to lease");
            tokio::time::sleep(Duration::from_millis(u64::from(r.retry_after_ms.max(20)))).await;
        }
    }

    async fn report(&mut self, results: Vec<v1::TaskResult>) -> v1::ReportReply {
        self.client
            .report(v1::ReportRequest {
                worker_id: self.id.clone(),
                results,
            })
            .await
            .unwrap()
            .into_inner()
    }
}

/// A result that looks right for `task` except for `reward`.
fn result_with_reward(task: &v1::Task, reward: f64) -> v1::TaskResult {
    v1::TaskResult {
        job_id: task.job_id.clone(),
        batch: task.batch,
        index: task.index,
        reward,
        steps: 1,
        ..Default::default()
    }
}

fn assert_invalid(status: &tonic::Status, code: tonic::Code, names: &[&str]) {
    let shown = format!("{:?}: {}", status.code(), status.message());
    assert_eq!(status.code(), code, "{shown}");
    for n in names {
        assert!(status.message().contains(n), "{n:?} not named: {shown}");
    }
}

#[test]
fn oversized_specs_are_refused_by_field_and_a_job_that_cannot_be_prepared_fails_alone() {
    let _serial = serial();
    let dir = temp_dir("bounded-specs");
    let state = dir.join("state");
    let mut c = start_coordinator(&state, "127.0.0.1:0", &[], "http");
    let addr = c.addr.clone();
    let rt = rt();
    let cases: [(&[&str], &[&str]); 5] = [
        (&["lstm = 1000000"], &["policy.lstm", "1024"]),
        (&["fc = 1000000"], &["policy.fc", "1024"]),
        (&["directions = 16777215"], &["optimizer.directions"]),
        (&["latent_dim = 100000"], &["mso.latent_dim"]),
        (&["iterations = 100000000"], &["iterations"]),
    ];
    for (k, (changes, names)) in cases.iter().enumerate() {
        let spec = smoke_spec(&dir, &format!("big{k}.toml"), changes);
        let e = rt.block_on(submit_raw(&c.url, &spec, "")).unwrap_err();
        assert_invalid(&e, tonic::Code::InvalidArgument, names);
    }
    // Every size within its bound, together far beyond the coordinator's memory.
    let spec = smoke_spec(
        &dir,
        "huge.toml",
        &["lstm = 1024", "fc = 1024", "subspace = 1024"],
    );
    let e = rt.block_on(submit_raw(&c.url, &spec, "")).unwrap_err();
    assert_invalid(
        &e,
        tonic::Code::ResourceExhausted,
        &["policy.lstm", "--max-job-memory-mib"],
    );
    let ok = tiny(&dir, "tiny.toml", &[]);
    let e = rt
        .block_on(submit_raw(&c.url, &ok, &"n".repeat(2 << 20)))
        .unwrap_err();
    assert_invalid(&e, tonic::Code::InvalidArgument, &["name", "256"]);

    // A job already in the store that cannot be prepared (as if an older coordinator had
    // accepted it): the coordinator starts, fails that job with its reason, runs the next.
    let bad = rt.block_on(submit_raw(&c.url, &ok, "stored")).unwrap();
    c.proc.kill();
    let record = state.join("jobs").join(&bad).join("job.json");
    let text = std::fs::read_to_string(&record).unwrap();
    assert!(text.contains("lstm = 8"), "{text}");
    std::fs::write(&record, text.replace("lstm = 8", "lstm = 1000000")).unwrap();
    let c2 = start_coordinator(&state, &addr, &[], "http");
    let _w = start_worker(&c2.url, 2, &[], &dir.join("w.log"));
    let s = rt.block_on(wait_end(&c2.url, &bad, Duration::from_secs(60)));
    assert_eq!(s.state, v1::JobState::Failed as i32, "{s:?}");
    assert!(s.message.contains("policy.lstm"), "{s:?}");
    let next = rt.block_on(submit_raw(&c2.url, &ok, "next")).unwrap();
    let s = rt.block_on(wait_end(&c2.url, &next, Duration::from_secs(180)));
    assert!(succeeded(&s), "{s:?}");
}

#[test]
fn the_coordinator_opens_no_file_a_client_names_and_echoes_no_content() {
    let _serial = serial();
    let dir = temp_dir("no-files");
    let rt = rt();
    let c = start_coordinator(&dir.join("state"), "127.0.0.1:0", &[], "http");
    for path in ["/etc/passwd", "/dev/zero", "/proc/self/environ"] {
        let spec = naming_raw(&dir, path);
        let e = rt.block_on(submit_raw(&c.url, &spec, "")).unwrap_err();
        assert_invalid(&e, tonic::Code::InvalidArgument, &["environment.raw"]);
        assert!(!e.message().contains("root:"), "{}", e.message());
    }
    drop(c);

    // With a data directory: only regular files under it, nothing else, promptly.
    let data = dir.join("data");
    std::fs::create_dir_all(&data).unwrap();
    std::fs::write(dir.join("secret.raw"), "SECRET-4417, 100.0\n").unwrap();
    std::os::unix::fs::symlink(dir.join("secret.raw"), data.join("escape.raw")).unwrap();
    std::os::unix::fs::symlink("/dev/zero", data.join("zero.raw")).unwrap();
    let fifo = data.join("pipe.raw");
    assert!(std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    std::fs::write(data.join("garbage.raw"), "SECRET-4417, not a case\n").unwrap();
    let d = data.to_str().unwrap();
    let c = start_coordinator(
        &dir.join("state2"),
        "127.0.0.1:0",
        &["--data-dir", d],
        "http",
    );
    for name in [
        "../secret.raw",
        "escape.raw",
        "zero.raw",
        "pipe.raw",
        "garbage.raw",
        "/etc/passwd",
    ] {
        let spec = naming_raw(&dir, name);
        let t0 = Instant::now();
        let e = rt.block_on(submit_raw(&c.url, &spec, "")).unwrap_err();
        assert!(t0.elapsed() < Duration::from_secs(10), "{name}: blocked");
        assert_invalid(&e, tonic::Code::InvalidArgument, &["environment.raw"]);
        assert!(!e.message().contains("SECRET"), "{name}: {}", e.message());
    }
    // Still serving, and a job carrying its case inline (what `fidvr submit` sends) runs.
    let _w = start_worker(&c.url, 2, &[], &dir.join("w.log"));
    let job = submit(&c.url, &tiny(&dir, "tiny.toml", &[]), &[]);
    let s = rt.block_on(wait_end(&c.url, &job, Duration::from_secs(180)));
    assert!(succeeded(&s), "{s:?}");
}

#[test]
fn bad_results_are_rejected_their_sender_dropped_and_the_job_still_succeeds() {
    let _serial = serial();
    let dir = temp_dir("bad-results");
    let c = start_coordinator(
        &dir.join("state"),
        "127.0.0.1:0",
        &["--http-listen", "127.0.0.1:0"],
        "http",
    );
    let rt = rt();
    let spec = tiny(&dir, "tiny.toml", &["iterations = 2"]);
    let job = rt.block_on(submit_raw(&c.url, &spec, "")).unwrap();
    rt.block_on(async {
        let mut fake = FakeWorker::register(&c.url).await;
        let tasks = fake.lease(&job, 4).await;
        assert!(tasks.len() >= 3, "{} tasks", tasks.len());
        // A stranger (registered, but holding nothing) reporting a plausible result: ignored.
        let mut stranger = FakeWorker::register(&c.url).await;
        let r = stranger
            .report(vec![result_with_reward(&tasks[0], -100.0)])
            .await;
        assert_eq!((r.accepted, r.ignored, r.rejected), (0, 1, 0), "{r:?}");
        // Non-finite rewards: rejected, and after repeated ones the worker is dropped.
        let r = fake
            .report(vec![result_with_reward(&tasks[0], f64::INFINITY)])
            .await;
        assert_eq!((r.accepted, r.rejected, r.dropped), (0, 1, false), "{r:?}");
        let mut bad_stats = result_with_reward(&tasks[1], -100.0);
        bad_stats.stats = Some(v1::RunningStat {
            n: 1,
            mean: vec![0.0; 3],
            m2: vec![-1.0; 3],
        });
        let r = fake.report(vec![bad_stats]).await;
        assert_eq!((r.accepted, r.rejected), (0, 1), "{r:?}");
        let r = fake
            .report(vec![result_with_reward(&tasks[2], f64::NAN)])
            .await;
        assert_eq!(r.rejected, 1, "{r:?}");
        assert!(r.dropped, "three bad results drop the worker: {r:?}");
        // Dropped: told to register again, and its later results count for nothing.
        let reply = fake
            .client
            .lease(v1::LeaseRequest {
                worker_id: fake.id.clone(),
                max_tasks: 1,
                ready_jobs: vec![],
            })
            .await
            .unwrap()
            .into_inner();
        assert!(reply.reregister, "{reply:?}");
        let r = fake
            .report(vec![result_with_reward(&tasks[3 % tasks.len()], -1.0)])
            .await;
        assert_eq!(r.accepted, 0, "{r:?}");
    });
    let _w = start_worker(&c.url, 2, &[], &dir.join("w.log"));
    let s = rt.block_on(wait_end(&c.url, &job, Duration::from_secs(180)));
    assert!(succeeded(&s), "{s:?}");
    let policy = fidvr(&[
        "fetch-policy",
        "--coordinator",
        &c.url,
        &job,
        "--out",
        dir.join("policy.json").to_str().unwrap(),
    ]);
    assert!(policy.status.success());
    let text = std::fs::read_to_string(dir.join("policy.json")).unwrap();
    assert!(!text.contains("null"), "a non-finite value in the policy");
    let m = http_get(c.http.as_deref().unwrap(), "/metrics");
    assert!(metric(&m, "fidvr_results_rejected") >= 3.0, "{m}");
    assert!(metric(&m, "fidvr_workers_dropped") >= 1.0, "{m}");
}

#[test]
fn a_worker_that_heartbeats_but_never_reports_loses_its_leases() {
    let _serial = serial();
    let dir = temp_dir("lease-deadline");
    let c = start_coordinator(
        &dir.join("state"),
        "127.0.0.1:0",
        &["--lease-timeout-s", "3", "--http-listen", "127.0.0.1:0"],
        "http",
    );
    let rt = rt();
    let job = rt
        .block_on(submit_raw(&c.url, &tiny(&dir, "tiny.toml", &[]), ""))
        .unwrap();
    let url = c.url.clone();
    let held = rt.block_on(async {
        let mut fake = FakeWorker::register(&url).await;
        let tasks = fake.lease(&job, 8).await;
        // Alive, as far as heartbeats go, for the rest of the test.
        let (mut client, id) = (fake.client.clone(), fake.id.clone());
        tokio::spawn(async move {
            loop {
                let _ = client
                    .heartbeat(v1::HeartbeatRequest {
                        worker_id: id.clone(),
                    })
                    .await;
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        });
        tasks.len()
    });
    assert!(held > 0);
    let _w = start_worker(&c.url, 2, &[], &dir.join("w.log"));
    let s = rt.block_on(wait_end(&c.url, &job, Duration::from_secs(180)));
    assert!(succeeded(&s), "{s:?}");
    let m = http_get(c.http.as_deref().unwrap(), "/metrics");
    assert!(metric(&m, "fidvr_leases_reissued") >= 1.0, "{m}");
}

#[test]
fn a_flood_of_evaluations_leaves_training_progressing() {
    let _serial = serial();
    let dir = temp_dir("evaluate-flood");
    let c = start_coordinator(&dir.join("state"), "127.0.0.1:0", &[], "http");
    let _w = start_worker(&c.url, 2, &[], &dir.join("w.log"));
    let rt = rt();
    let spec = smoke_spec(&dir, "six.toml", &["iterations = 6", "eval_every = 6"]);
    let job = rt.block_on(submit_raw(&c.url, &spec, "")).unwrap();
    let (ended, outcomes) = rt.block_on(async {
        // Wait for the first checkpointed policy: Evaluate has something to run.
        let start = Instant::now();
        while job_status(&c.url, &job).await.iteration < 1 {
            assert!(start.elapsed().as_secs() < 120, "no first iteration");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        // More loops than may evaluate at once, each asking for one scenario over and over.
        let loops: Vec<_> = (0..20)
            .map(|_| {
                let (url, job, stop) = (c.url.clone(), job.clone(), stop.clone());
                tokio::spawn(async move {
                    let mut codes = Vec::new();
                    let mut client = jobs(&url).await;
                    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                        let r = client
                            .evaluate(v1::EvaluateRequest {
                                job_id: job.clone(),
                                scenarios: "train/pf2/bus5".into(),
                                adaptation_budget: 0,
                            })
                            .await;
                        codes.push(r.map(|_| tonic::Code::Ok).unwrap_or_else(|e| e.code()));
                        if codes.len() > 200 {
                            break;
                        }
                    }
                    codes
                })
            })
            .collect();
        let ended = wait_end(&c.url, &job, Duration::from_secs(300)).await;
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let mut outcomes = Vec::new();
        for l in loops {
            outcomes.extend(l.await.unwrap());
        }
        (ended, outcomes)
    });
    assert!(succeeded(&ended), "{ended:?}");
    assert_eq!(ended.iteration, 6);
    // Beyond the concurrent limit a call is refused at once rather than queued; the job's end
    // does not abort the evaluations running then.
    assert!(
        outcomes.iter().all(|c| matches!(
            c,
            tonic::Code::Ok | tonic::Code::ResourceExhausted | tonic::Code::FailedPrecondition
        )),
        "{outcomes:?}"
    );
    assert!(
        outcomes.contains(&tonic::Code::ResourceExhausted),
        "{outcomes:?}"
    );
}

#[test]
fn off_loopback_the_worker_api_needs_a_credential_and_tokens_need_tls() {
    let _serial = serial();
    let dir = temp_dir("insecure");
    let token = dir.join("job.token");
    std::fs::write(&token, "job-secret-1\n").unwrap();
    let wtoken = dir.join("worker.token");
    std::fs::write(&wtoken, "worker-secret-2\n").unwrap();
    let (t, wt) = (token.to_str().unwrap(), wtoken.to_str().unwrap());
    let state = dir.join("state");
    let s = state.to_str().unwrap();
    let refused = |extra: &[&str], expect: &[&str]| {
        let mut args = vec!["coordinator", "--listen", "0.0.0.0:0", "--state-dir", s];
        args.extend_from_slice(extra);
        let out = fidvr(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{extra:?}: {err}");
        for e in expect {
            assert!(err.contains(e), "{extra:?}: {e:?} not said: {err}");
        }
    };
    // A job token alone: cleartext tokens, and an open worker API.
    refused(&["--job-token-file", t], &["TLS", "worker credential"]);
    // Both tokens, no TLS: they would travel in cleartext.
    refused(
        &["--job-token-file", t, "--worker-token-file", wt],
        &["TLS", "cleartext"],
    );
    // Accepted with --allow-insecure, warned about, and the worker API still wants its token.
    let c = start_coordinator(
        &state,
        "0.0.0.0:0",
        &[
            "--job-token-file",
            t,
            "--worker-token-file",
            wt,
            "--allow-insecure",
        ],
        "http",
    );
    let port = c.addr.rsplit(':').next().unwrap().to_string();
    let url = format!("http://127.0.0.1:{port}");
    std::thread::sleep(Duration::from_millis(200));
    assert!(
        c.proc.log_text().contains("without TLS"),
        "{}",
        c.proc.log_text()
    );
    let e = rt().block_on(async {
        let mut w = WorkersClient::connect(url.clone()).await.unwrap();
        w.register(v1::RegisterRequest {
            cores: 1,
            version: proto::VERSION.into(),
            hostname: "x".into(),
        })
        .await
        .unwrap_err()
    });
    assert_eq!(e.code(), tonic::Code::Unauthenticated, "{e:?}");
}

#[test]
fn listings_page_and_a_closed_pipe_ends_fidvr_jobs_quietly() {
    let _serial = serial();
    let dir = temp_dir("paging");
    let c = start_coordinator(&dir.join("state"), "127.0.0.1:0", &[], "http");
    let rt = rt();
    let spec = tiny(&dir, "tiny.toml", &[]);
    let mut ids = Vec::new();
    for k in 0..7 {
        let name = format!("{k}-{}", "x".repeat(250));
        ids.push(rt.block_on(submit_raw(&c.url, &spec, &name)).unwrap());
    }
    let pages = rt.block_on(async {
        let mut client = jobs(&c.url).await;
        let e = client
            .list(v1::ListRequest {
                page_size: 5000,
                page_token: String::new(),
            })
            .await
            .unwrap_err();
        assert_invalid(&e, tonic::Code::InvalidArgument, &["page_size"]);
        let e = client
            .list(v1::ListRequest {
                page_size: 2,
                page_token: "not-a-token".into(),
            })
            .await
            .unwrap_err();
        assert_invalid(&e, tonic::Code::InvalidArgument, &["page_token"]);
        let mut pages = Vec::new();
        let mut token = String::new();
        loop {
            let page = client
                .list(v1::ListRequest {
                    page_size: 3,
                    page_token: token,
                })
                .await
                .unwrap()
                .into_inner();
            assert!(page.jobs.len() <= 3);
            pages.push(
                page.jobs
                    .iter()
                    .map(|j| j.job_id.clone())
                    .collect::<Vec<_>>(),
            );
            if page.next_page_token.is_empty() {
                break pages;
            }
            token = page.next_page_token;
        }
    });
    assert_eq!(pages.len(), 3, "{pages:?}");
    assert_eq!(pages.concat(), ids, "every job once, in submission order");
    // `fidvr jobs` pages through all of them.
    let out = fidvr(&["jobs", "--coordinator", &c.url]);
    let listed = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success());
    for id in &ids {
        assert!(listed.contains(id.as_str()), "{id}: {listed}");
    }
    // A reader that is gone before the first line (`fidvr jobs | head -0`).
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = std::process::Command::new(fidvr_bin())
        .args(["jobs", "--coordinator", &c.url])
        .stdout(writer)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn a_full_disk_fails_its_job_durably_and_damaged_state_is_set_aside() {
    let _serial = serial();
    let dir = temp_dir("storage");
    let state = dir.join("state");
    let mut c = start_coordinator(&state, "127.0.0.1:0", &[], "http");
    let addr = c.addr.clone();
    let rt = rt();
    let spec = tiny(&dir, "tiny.toml", &[]);
    // No worker yet: the first checkpoint's temporary file will be written to a full disk.
    let two = tiny(&dir, "two.toml", &["iterations = 2"]);
    let full = rt.block_on(submit_raw(&c.url, &two, "full")).unwrap();
    let job_dir = state.join("jobs").join(&full);
    std::os::unix::fs::symlink("/dev/full", job_dir.join("checkpoint.tmp")).unwrap();
    let _w = start_worker(&c.url, 2, &[], &dir.join("w.log"));
    let s = rt.block_on(wait_end(&c.url, &full, Duration::from_secs(180)));
    assert_eq!(s.state, v1::JobState::Failed as i32, "{s:?}");
    assert!(s.message.contains("cannot checkpoint"), "{s:?}");
    assert!(
        std::fs::symlink_metadata(job_dir.join("checkpoint.tmp")).is_err(),
        "the temporary file is removed"
    );
    // The next job runs; a cancelled one still has a policy (its last checkpoint's).
    let next = rt.block_on(submit_raw(&c.url, &spec, "next")).unwrap();
    let s = rt.block_on(wait_end(&c.url, &next, Duration::from_secs(180)));
    assert!(succeeded(&s), "{s:?}");
    let long = smoke_spec(&dir, "long.toml", &["iterations = 50"]);
    let cancelled = rt.block_on(submit_raw(&c.url, &long, "long")).unwrap();
    let policy_of = |url: &str, job: &str| {
        rt.block_on(async {
            jobs(url)
                .await
                .get_policy(v1::JobRef { job_id: job.into() })
                .await
        })
    };
    rt.block_on(async {
        let start = Instant::now();
        while job_status(&c.url, &cancelled).await.iteration < 2 {
            assert!(start.elapsed().as_secs() < 180, "no second iteration");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        jobs(&c.url)
            .await
            .cancel(v1::JobRef {
                job_id: cancelled.clone(),
            })
            .await
            .unwrap();
        wait_end(&c.url, &cancelled, Duration::from_secs(60)).await;
    });
    let p = policy_of(&c.url, &cancelled).unwrap().into_inner();
    assert!(
        !p.r#final && p.iteration >= 2,
        "{} {}",
        p.r#final,
        p.iteration
    );
    c.proc.kill();

    // Durable: the failure is in the record. Then damage: one record unreadable, and a
    // checkpoint whose checksum no longer matches its content.
    let record = std::fs::read_to_string(job_dir.join("job.json")).unwrap();
    assert!(record.contains("cannot checkpoint"), "{record}");
    std::fs::write(state.join("jobs").join(&next).join("job.json"), "{ torn").unwrap();
    let cp = state.join("jobs").join(&cancelled).join("checkpoint.json");
    let sealed = std::fs::read_to_string(&cp).unwrap();
    // One digit of the content changed: still JSON, no longer what was sealed.
    let from = sealed.find("\"checkpoint\"").unwrap();
    let k = from + sealed[from..].find(|ch: char| ch.is_ascii_digit()).unwrap();
    let mut bytes = sealed.into_bytes();
    bytes[k] = if bytes[k] == b'1' { b'2' } else { b'1' };
    std::fs::write(&cp, &bytes).unwrap();
    let c2 = start_coordinator(&state, &addr, &[], "http");
    assert!(
        state
            .join("jobs")
            .join(&next)
            .join("job.json.damaged")
            .exists(),
        "the damaged record is set aside"
    );
    assert!(
        c2.proc.log_text().contains("damaged"),
        "{}",
        c2.proc.log_text()
    );
    // After the restart the cancelled job still serves its last checkpoint's policy.
    let p2 = policy_of(&c2.url, &cancelled).unwrap().into_inner();
    assert_eq!(p2.iteration, p.iteration);
    assert_eq!(p2.policy_json, p.policy_json);
    // A checkpoint that fails its checksum is refused when given to resume a job.
    let e = rt
        .block_on(async {
            jobs(&c2.url)
                .await
                .submit(v1::SubmitRequest {
                    spec_toml: std::fs::read_to_string(&long).unwrap(),
                    resume_checkpoint: bytes.clone(),
                    ..Default::default()
                })
                .await
        })
        .unwrap_err();
    assert_invalid(
        &e,
        tonic::Code::InvalidArgument,
        &["resume_checkpoint", "SHA-256"],
    );
    let job = submit(&c2.url, &spec, &[]);
    let _w2 = start_worker(&c2.url, 2, &[], &dir.join("w2.log"));
    let s = rt.block_on(wait_end(&c2.url, &job, Duration::from_secs(180)));
    assert!(succeeded(&s), "{s:?}");
}
