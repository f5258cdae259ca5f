//! The training service with real processes on loopback: a coordinator, worker processes, and
//! the user commands (`submit`, `watch`, `fetch-policy`, `jobs`). The job is
//! `configs/smoke.toml` (the 300-bus environment, guided meta ES with the trainable mask, one
//! MSO round, four iterations), and every run must give the policy file of a one-worker run,
//! byte for byte: with three workers, with a worker killed mid-iteration, with the coordinator
//! killed and restarted, and through `fidvr train`.

use std::path::Path;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use fidvr_tests::*;

fn watch_ok(url: &str, job: &str, extra: &[&str]) -> String {
    let mut args = vec!["watch", "--coordinator", url, job];
    args.extend_from_slice(extra);
    let out = fidvr(&args);
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "watch: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

fn fetch(url: &str, job: &str, out: &Path, extra: &[&str]) -> Vec<u8> {
    let o = out.to_str().unwrap();
    let mut args = vec!["fetch-policy", "--coordinator", url, job, "--out", o];
    args.extend_from_slice(extra);
    let r = fidvr(&args);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    std::fs::read(out).unwrap()
}

/// Lines of a job's metrics file in a coordinator state directory.
fn metrics_lines(state: &Path, job: &str) -> Vec<serde_json::Value> {
    std::fs::read_to_string(state.join("jobs").join(job).join("metrics.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

fn wait_for_iteration(state: &Path, job: &str, iteration: u64, timeout: Duration) {
    let start = Instant::now();
    loop {
        let lines = metrics_lines(state, job);
        if lines
            .iter()
            .any(|l| l["iteration"].as_u64() == Some(iteration))
        {
            return;
        }
        assert!(
            start.elapsed() < timeout,
            "iteration {iteration} did not close within {timeout:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Trains the smoke job with `workers` one-thread worker processes; returns the policy bytes,
/// and what `watch` and `jobs` printed.
fn cluster_run(name: &str, workers: usize) -> (Vec<u8>, String, String) {
    let dir = temp_dir(name);
    let c = start_coordinator(&dir.join("state"), "127.0.0.1:0", &[], "http");
    let _ws: Vec<Proc> = (0..workers)
        .map(|k| start_worker(&c.url, 1, &[], &dir.join(format!("worker{k}.log"))))
        .collect();
    let job = submit(&c.url, "configs/smoke.toml", &[]);
    let watched = watch_ok(&c.url, &job, &[]);
    assert!(watched.contains("iteration 4/4"), "{watched}");
    assert!(
        watched.contains(&format!("job {job} succeeded")),
        "{watched}"
    );
    let jobs = fidvr(&["jobs", "--coordinator", &c.url]);
    let jobs = String::from_utf8_lossy(&jobs.stdout).into_owned();
    (
        fetch(&c.url, &job, &dir.join("policy.json"), &[]),
        watched,
        jobs,
    )
}

/// The tests here share two cores: one at a time keeps their timing (kills mid-iteration)
/// meaningful.
fn serial() -> std::sync::MutexGuard<'static, ()> {
    static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn reference() -> &'static [u8] {
    static REFERENCE: OnceLock<Vec<u8>> = OnceLock::new();
    REFERENCE.get_or_init(|| cluster_run("one-worker", 1).0)
}

#[test]
fn three_workers_give_the_bits_of_one_and_fidvr_train_writes_the_same_file() {
    let _serial = serial();
    let one = reference();
    let (three, watched, jobs) = cluster_run("three-workers", 3);
    assert!(one == three.as_slice(), "3 workers differ from 1");
    // The README's run of the same job shows these lines, iteration times aside.
    let times = |text: &str| -> Vec<String> {
        text.lines()
            .map(|l| match l.rsplit_once(", ") {
                Some((head, t)) if t.ends_with(" s") => format!("{head}, ? s"),
                _ => l.to_string(),
            })
            .collect()
    };
    let shown = readme_console_blocks("Cluster setup");
    let shown = |command: &str| {
        shown
            .iter()
            .find(|(c, _)| c.starts_with(command))
            .unwrap_or_else(|| panic!("the README shows no `{command}`"))
            .1
            .join("\n")
    };
    assert_eq!(
        times(&watched),
        times(&shown("fidvr watch")),
        "README: watch"
    );
    assert_eq!(jobs.trim_end(), shown("fidvr jobs"), "README: jobs");
    let out = temp_dir("train-same-spec");
    let o = out.to_str().unwrap();
    let r = fidvr(&[
        "train",
        "--config",
        "configs/smoke.toml",
        "--out",
        o,
        "--workers",
        "2",
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let local = std::fs::read(out.join("policy.json")).unwrap();
    assert!(
        one == local.as_slice(),
        "fidvr train differs from the cluster run"
    );
    let text = String::from_utf8_lossy(one);
    for word in ["job-", "127.0.0.1", "localhost"] {
        assert!(!text.contains(word), "the policy file holds {word:?}");
    }
}

#[test]
fn a_worker_killed_mid_iteration_and_another_started_later_change_nothing() {
    let _serial = serial();
    let one = reference();
    let dir = temp_dir("kill-worker");
    let state = dir.join("state");
    let c = start_coordinator(
        &state,
        "127.0.0.1:0",
        &["--worker-timeout-s", "1.5", "--http-listen", "127.0.0.1:0"],
        "http",
    );
    let mut a = start_worker(&c.url, 1, &[], &dir.join("a.log"));
    let _b = start_worker(&c.url, 1, &[], &dir.join("b.log"));
    let job = submit(&c.url, "configs/smoke.toml", &[]);
    // The start evaluation is done: the first iteration's latent searches (216 episodes) are
    // running, and worker a holds a lease: a one-thread worker holds at most two (one running,
    // one waiting), so three in flight means both hold some.
    wait_for_iteration(&state, &job, 0, Duration::from_secs(120));
    let http = c.http.clone().unwrap();
    let start = Instant::now();
    while metric(&http_get(&http, "/metrics"), "fidvr_tasks_in_flight") < 3.0 {
        assert!(
            start.elapsed().as_secs() < 60,
            "both workers never held a lease"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    a.kill();
    std::thread::sleep(Duration::from_secs(3));
    let _c = start_worker(&c.url, 1, &[], &dir.join("c.log"));
    watch_ok(&c.url, &job, &[]);
    assert!(one == fetch(&c.url, &job, &dir.join("policy.json"), &[]).as_slice());
    let metrics = http_get(c.http.as_deref().unwrap(), "/metrics");
    let reissued = metric(&metrics, "fidvr_leases_reissued");
    assert!(
        reissued >= 1.0,
        "the lost worker's lease was re-issued:\n{metrics}"
    );
    assert!(
        metric(&metrics, "fidvr_episodes_total") >= 320.0,
        "{metrics}"
    );
}

#[test]
fn a_coordinator_killed_and_restarted_resumes_from_its_checkpoint() {
    let _serial = serial();
    let one = reference();
    let dir = temp_dir("kill-coordinator");
    let state = dir.join("state");
    let mut c = start_coordinator(&state, "127.0.0.1:0", &[], "http");
    let addr = c.addr.clone();
    let _ws: Vec<Proc> = (0..2)
        .map(|k| start_worker(&c.url, 1, &[], &dir.join(format!("w{k}.log"))))
        .collect();
    let job = submit(&c.url, "configs/smoke.toml", &[]);
    wait_for_iteration(&state, &job, 2, Duration::from_secs(120));
    c.proc.kill();
    // Same address: the workers reconnect and register again.
    let c2 = start_coordinator(&state, &addr, &[], "http");
    watch_ok(&c2.url, &job, &[]);
    assert!(one == fetch(&c2.url, &job, &dir.join("policy.json"), &[]).as_slice());
    let its: Vec<u64> = metrics_lines(&state, &job)
        .iter()
        .map(|l| l["iteration"].as_u64().unwrap())
        .collect();
    assert_eq!(its, [0, 1, 2, 3, 4], "every iteration once, none repeated");
    assert!(
        c2.proc.log_text().contains("resuming at iteration"),
        "{}",
        c2.proc.log_text()
    );
}

/// Raw bytes as a gRPC message, to send what no client would.
#[derive(Debug, Clone, Copy)]
struct Raw;

impl tonic::codec::Codec for Raw {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = Raw;
    type Decoder = Raw;
    fn encoder(&mut self) -> Raw {
        Raw
    }
    fn decoder(&mut self) -> Raw {
        Raw
    }
}

impl tonic::codec::Encoder for Raw {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn encode(
        &mut self,
        item: Vec<u8>,
        dst: &mut tonic::codec::EncodeBuf<'_>,
    ) -> Result<(), tonic::Status> {
        use bytes::BufMut;
        dst.put_slice(&item);
        Ok(())
    }
}

impl tonic::codec::Decoder for Raw {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn decode(
        &mut self,
        src: &mut tonic::codec::DecodeBuf<'_>,
    ) -> Result<Option<Vec<u8>>, tonic::Status> {
        use bytes::Buf;
        Ok(Some(src.copy_to_bytes(src.remaining()).to_vec()))
    }
}

#[test]
fn malformed_specs_and_garbage_get_clear_errors_and_the_coordinator_keeps_serving() {
    let _serial = serial();
    let dir = temp_dir("garbage");
    let c = start_coordinator(&dir.join("state"), "127.0.0.1:0", &[], "http");
    let cases: [(&[&str], &[&str]); 4] = [
        (&["iterations = 0"], &["INVALID_ARGUMENT", "iterations"]),
        (&["method = \"sgd\""], &["INVALID_ARGUMENT", "method"]),
        (
            &["scenarios = \"nowhere\""],
            &["INVALID_ARGUMENT", "scenarios"],
        ),
        (&["sigma = -1.0"], &["INVALID_ARGUMENT", "optimizer.sigma"]),
    ];
    for (k, (changes, expected)) in cases.iter().enumerate() {
        let spec = smoke_spec(&dir, &format!("bad{k}.toml"), changes);
        // The client validates too; send the text as is through the raw API to see the
        // coordinator's own answer.
        let text = std::fs::read_to_string(&spec).unwrap();
        let status = rt().block_on(async {
            let mut jobs = proto::v1::jobs_client::JobsClient::connect(c.url.clone())
                .await
                .unwrap();
            jobs.submit(proto::v1::SubmitRequest {
                spec_toml: text,
                ..Default::default()
            })
            .await
            .unwrap_err()
        });
        let shown = format!("{:?} {}", status.code(), status.message());
        assert_eq!(status.code(), tonic::Code::InvalidArgument, "{shown}");
        for e in expected.iter().skip(1) {
            assert!(status.message().contains(e), "{changes:?}: {shown}");
        }
        // And through the CLI: exit 2 with the field named.
        let out = fidvr(&["submit", "--coordinator", &c.url, &spec]);
        assert_eq!(out.status.code(), Some(2), "{changes:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(expected[1]), "{changes:?}: {err}");
    }
    // Not TOML at all, with its line.
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "method = \"ars\"\niterations = [\n").unwrap();
    let out = fidvr(&["submit", "--coordinator", &c.url, bad.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("line"),
        "{out:?}"
    );
    // Garbage on the socket, garbage protobuf, and nonsense worker calls.
    {
        use std::io::{Read, Write};
        let mut s = std::net::TcpStream::connect(&c.addr).unwrap();
        s.write_all(b"\x00\x01garbage that is not HTTP/2 \xff\xfe\r\n\r\n")
            .unwrap();
        s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let mut buf = Vec::new();
        let _ = s.read_to_end(&mut buf);
    }
    rt().block_on(async {
        let ch = tonic::transport::Endpoint::from_shared(c.url.clone())
            .unwrap()
            .connect()
            .await
            .unwrap();
        let mut grpc = tonic::client::Grpc::new(ch.clone());
        grpc.ready().await.unwrap();
        let path = tonic::codegen::http::uri::PathAndQuery::from_static("/fidvr.v1.Jobs/Submit");
        let r = grpc
            .unary(tonic::Request::new(vec![0xff; 40]), path, Raw)
            .await;
        assert!(r.is_err(), "garbage protobuf is refused");
        let mut w = proto::v1::workers_client::WorkersClient::new(ch.clone());
        let e = w
            .register(proto::v1::RegisterRequest {
                version: "0.0.0-other".into(),
                cores: 1,
                hostname: "x".into(),
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::FailedPrecondition, "{e:?}");
        let e = w
            .lease(proto::v1::LeaseRequest {
                worker_id: "w-nobody".into(),
                max_tasks: 0,
                ready_jobs: vec![],
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
        let e = w
            .fetch_version(proto::v1::VersionRef {
                job_id: "job-9999".into(),
                version: 3,
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::NotFound, "{e:?}");
        let r = w
            .report(proto::v1::ReportRequest {
                worker_id: "w-nobody".into(),
                results: vec![proto::v1::TaskResult {
                    job_id: "job-9999".into(),
                    batch: 77,
                    reward: 1.0,
                    ..Default::default()
                }],
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!((r.accepted, r.ignored), (0, 1));
        // A spec over the size limit.
        let mut jobs = proto::v1::jobs_client::JobsClient::new(ch);
        let e = jobs
            .submit(proto::v1::SubmitRequest {
                spec_toml: "#".repeat(3 << 20),
                ..Default::default()
            })
            .await
            .unwrap_err();
        assert!(
            matches!(
                e.code(),
                tonic::Code::InvalidArgument
                    | tonic::Code::OutOfRange
                    | tonic::Code::ResourceExhausted
            ),
            "{e:?}"
        );
    });
    // Still serving.
    let out = fidvr(&["jobs", "--coordinator", &c.url]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Beyond loopback without TLS or a token: refused, and said so.
    let out = fidvr(&[
        "coordinator",
        "--listen",
        "0.0.0.0:0",
        "--state-dir",
        dir.join("open").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("beyond loopback"),
        "{out:?}"
    );
}

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

#[test]
fn tls_tokens_and_worker_certificates_guard_the_two_apis() {
    let _serial = serial();
    use rcgen::{BasicConstraints, CertificateParams, CertifiedIssuer, IsCa, KeyPair};
    let dir = temp_dir("tls");
    let mut ca_params = CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    let ca = CertifiedIssuer::self_signed(ca_params, KeyPair::generate().unwrap()).unwrap();
    let server_key = KeyPair::generate().unwrap();
    let server = CertificateParams::new(vec!["localhost".to_string(), "127.0.0.1".to_string()])
        .unwrap()
        .signed_by(&server_key, &ca)
        .unwrap();
    let client_key = KeyPair::generate().unwrap();
    let client = CertificateParams::new(vec!["worker".to_string()])
        .unwrap()
        .signed_by(&client_key, &ca)
        .unwrap();
    let write = |name: &str, text: String| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_string()
    };
    let ca_pem = write("ca.pem", ca.pem());
    let cert = write("server.pem", server.pem());
    let key = write("server.key", server_key.serialize_pem());
    let wcert = write("worker.pem", client.pem());
    let wkey = write("worker.key", client_key.serialize_pem());
    let job_token = write("job.token", "job-secret-7f3a\n".into());
    let worker_token = write("worker.token", "worker-secret-91c2\n".into());
    let c = start_coordinator(
        &dir.join("state"),
        "127.0.0.1:0",
        &[
            "--tls-cert",
            &cert,
            "--tls-key",
            &key,
            "--client-ca",
            &ca_pem,
            "--require-worker-cert",
            "--job-token-file",
            &job_token,
            "--worker-token-file",
            &worker_token,
        ],
        "https",
    );
    let url = c.url.replace("127.0.0.1", "localhost");
    let spec = smoke_spec(
        &dir,
        "tiny.toml",
        &["method = \"ars\"", "iterations = 1", "eval_every = 1"],
    );
    let submit_with = |token: Option<&str>| {
        let mut args = vec!["submit", "--coordinator", &url, "--ca", &ca_pem, &spec];
        if let Some(t) = token {
            args.extend_from_slice(&["--token-file", t]);
        }
        fidvr(&args)
    };
    let out = submit_with(None);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("UNAUTHENTICATED"),
        "{out:?}"
    );
    let out = submit_with(Some(&worker_token));
    assert_eq!(out.status.code(), Some(2), "a worker cannot submit jobs");
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("PERMISSION_DENIED"),
        "{out:?}"
    );
    // Plain HTTP/2 against the TLS port fails.
    let plain = c.url.replace("https://", "http://");
    let out = fidvr(&["jobs", "--coordinator", &plain, "--token-file", &job_token]);
    assert!(!out.status.success());
    let out = submit_with(Some(&job_token));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let job = String::from_utf8_lossy(&out.stdout)
        .lines()
        .last()
        .unwrap()
        .trim()
        .to_string();
    // A worker without a client certificate is refused and exits.
    let mut nocert = start_worker(
        &url,
        1,
        &["--ca", &ca_pem, "--token-file", &worker_token],
        &dir.join("nocert.log"),
    );
    let start = Instant::now();
    let status = loop {
        if let Some(s) = nocert.child.try_wait().unwrap() {
            break s;
        }
        assert!(start.elapsed().as_secs() < 30, "{}", nocert.log_text());
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(!status.success());
    assert!(
        nocert.log_text().contains("client certificate"),
        "{}",
        nocert.log_text()
    );
    let _w = start_worker(
        &url,
        2,
        &[
            "--ca",
            &ca_pem,
            "--cert",
            &wcert,
            "--key",
            &wkey,
            "--token-file",
            &worker_token,
        ],
        &dir.join("worker.log"),
    );
    watch_ok(&url, &job, &["--ca", &ca_pem, "--token-file", &job_token]);
    let policy = fetch(
        &url,
        &job,
        &dir.join("policy.json"),
        &["--ca", &ca_pem, "--token-file", &job_token],
    );
    assert!(policy.starts_with(b"{\"shape\""));
}

#[test]
fn sigterm_makes_a_worker_give_back_its_leases_and_the_coordinator_checkpoint() {
    let _serial = serial();
    let one = reference();
    let dir = temp_dir("sigterm");
    let state = dir.join("state");
    // Lost workers would only be noticed after two minutes: progress within that proves the
    // leases came back on shutdown.
    let extra = ["--worker-timeout-s", "120"];
    let mut c = start_coordinator(&state, "127.0.0.1:0", &extra, "http");
    let addr = c.addr.clone();
    let mut a = start_worker(&c.url, 1, &[], &dir.join("a.log"));
    let _b = start_worker(&c.url, 1, &[], &dir.join("b.log"));
    let job = submit(&c.url, "configs/smoke.toml", &[]);
    wait_for_iteration(&state, &job, 0, Duration::from_secs(120));
    let status = a
        .terminate(Duration::from_secs(40))
        .expect("the worker exits on SIGTERM");
    assert!(status.success(), "{}", a.log_text());
    assert!(
        a.log_text().contains("left the coordinator"),
        "{}",
        a.log_text()
    );
    wait_for_iteration(&state, &job, 2, Duration::from_secs(90));
    let status = c
        .proc
        .terminate(Duration::from_secs(30))
        .expect("the coordinator exits");
    assert!(status.success(), "{}", c.proc.log_text());
    assert!(
        c.proc.log_text().contains("checkpointed for shutdown"),
        "{}",
        c.proc.log_text()
    );
    let c2 = start_coordinator(&state, &addr, &extra, "http");
    watch_ok(&c2.url, &job, &[]);
    assert!(one == fetch(&c2.url, &job, &dir.join("policy.json"), &[]).as_slice());
}

#[test]
fn a_cancelled_job_ends_cancelled_and_evaluate_runs_the_policy_on_the_workers() {
    let _serial = serial();
    let dir = temp_dir("cancel-evaluate");
    let state = dir.join("state");
    let c = start_coordinator(&state, "127.0.0.1:0", &[], "http");
    let _w = start_worker(&c.url, 2, &[], &dir.join("w.log"));
    let long = smoke_spec(&dir, "long.toml", &["iterations = 50"]);
    let job = submit(&c.url, &long, &[]);
    let tiny = smoke_spec(
        &dir,
        "tiny.toml",
        &["method = \"ars\"", "iterations = 1", "eval_every = 1"],
    );
    let queued = submit(&c.url, &tiny, &[]);
    wait_for_iteration(&state, &job, 1, Duration::from_secs(120));
    let out = fidvr(&["cancel", "--coordinator", &c.url, &job]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = fidvr(&["watch", "--coordinator", &c.url, &job]);
    assert_eq!(
        out.status.code(),
        Some(1),
        "watch fails for a cancelled job"
    );
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("cancelled"),
        "{out:?}"
    );
    // The queued job runs next; its final evaluation and the Evaluate RPC (run by the
    // workers) agree on the training scenarios.
    watch_ok(&c.url, &queued, &[]);
    let last = metrics_lines(&state, &queued).pop().unwrap();
    let eval = last["eval_reward"].as_f64().unwrap();
    let out = fidvr(&[
        "evaluate-job",
        "--coordinator",
        &c.url,
        &queued,
        "--set",
        "train",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains(&format!("mean reward {eval:.1}")),
        "{eval}: {text}"
    );
    let listed =
        String::from_utf8_lossy(&fidvr(&["jobs", "--coordinator", &c.url]).stdout).into_owned();
    assert!(
        listed.contains("cancelled") && listed.contains("succeeded"),
        "{listed}"
    );
}

#[test]
fn a_cancelled_job_submitted_again_from_its_checkpoint_gives_the_bits_of_an_uninterrupted_run() {
    let _serial = serial();
    let one = reference();
    let dir = temp_dir("resubmit");
    let state = dir.join("state");
    let c = start_coordinator(&state, "127.0.0.1:0", &[], "http");
    let mut w = start_worker(&c.url, 2, &[], &dir.join("w.log"));
    // The smoke job with more iterations: only the count may differ from the spec it is
    // continued with.
    let long = smoke_spec(&dir, "long.toml", &["iterations = 50"]);
    let job = submit(&c.url, &long, &[]);
    wait_for_iteration(&state, &job, 2, Duration::from_secs(120));
    // With its worker gone the job stops where it is, however slow the machine.
    w.kill();
    let out = fidvr(&["cancel", "--coordinator", &c.url, &job]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let start = Instant::now();
    while !String::from_utf8_lossy(&fidvr(&["jobs", "--coordinator", &c.url]).stdout)
        .contains("cancelled")
    {
        assert!(start.elapsed().as_secs() < 60, "the job never ended");
        std::thread::sleep(Duration::from_millis(50));
    }
    let checkpoint = state.join("jobs").join(&job).join("checkpoint.json");
    let cp = checkpoint.to_str().unwrap();
    let done = metrics_lines(&state, &job)
        .iter()
        .filter_map(|l| l["iteration"].as_u64())
        .max()
        .unwrap();
    assert_eq!(done, 2, "the job went on without its worker");

    // Refused here, naming the file, before anything is sent: not a checkpoint, another
    // config, nothing left to train.
    let refused = |spec: &str, file: &str, words: &[&str]| {
        let out = fidvr(&[
            "submit",
            "--coordinator",
            &c.url,
            spec,
            "--resume-checkpoint",
            file,
        ]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{stderr}");
        for w in words.iter().chain(&[file]) {
            assert!(stderr.contains(w), "{w:?} missing: {stderr}");
        }
    };
    let garbage = dir.join("garbage.json");
    std::fs::write(&garbage, "{\"not\": \"a checkpoint\"}").unwrap();
    refused(
        "configs/smoke.toml",
        garbage.to_str().unwrap(),
        &["is not a checkpoint"],
    );
    let reseeded = smoke_spec(&dir, "reseeded.toml", &["seed = 12345"]);
    refused(&reseeded, cp, &["another config", "seed"]);
    let short = smoke_spec(&dir, "short.toml", &[&format!("iterations = {done}")]);
    refused(&short, cp, &["already has", "raise `iterations`"]);

    // The coordinator's own refusals name the file too (here: the environment it was
    // trained on, another integration step).
    let coarse = dir.join("coarse.toml");
    let rlgc = std::fs::read_to_string(repo_root().join("configs/env/rlgc.toml")).unwrap();
    std::fs::write(
        &coarse,
        rlgc.replace("steps_per_second = 240", "steps_per_second = 120"),
    )
    .unwrap();
    let other_env = smoke_spec(
        &dir,
        "other-env.toml",
        &[&format!("environment = {:?}", coarse.to_str().unwrap())],
    );
    refused(
        &other_env,
        cp,
        &[
            "INVALID_ARGUMENT",
            "resume_checkpoint: ",
            "steps_per_second",
        ],
    );
    let other_set = smoke_spec(&dir, "other-set.toml", &["scenarios = \"test\""]);
    refused(
        &other_set,
        cp,
        &[
            "checkpoint.latents",
            "trained on 36 scenarios, not on the 136",
        ],
    );

    // The smoke spec from the checkpoint: the uninterrupted run's policy, byte for byte.
    let _w = start_worker(&c.url, 2, &[], &dir.join("w2.log"));
    let resumed = submit(&c.url, "configs/smoke.toml", &["--resume-checkpoint", cp]);
    let watched = watch_ok(&c.url, &resumed, &[]);
    assert!(watched.contains("iteration 4/4"), "{watched}");
    assert!(one == fetch(&c.url, &resumed, &dir.join("policy.json"), &[]).as_slice());
    let its: Vec<u64> = metrics_lines(&state, &resumed)
        .iter()
        .map(|l| l["iteration"].as_u64().unwrap())
        .collect();
    assert_eq!(
        its,
        ((done + 1)..=4).collect::<Vec<_>>(),
        "only the iterations left"
    );
}

#[test]
fn a_submission_over_the_coordinators_size_limit_is_refused_naming_the_file_and_the_flag() {
    let _serial = serial();
    let dir = temp_dir("submit-size");
    // A guided run's checkpoint after one iteration: a few MB of JSON.
    let big = smoke_spec(
        &dir,
        "big.toml",
        &[
            "lstm = 64",
            "fc = 64",
            "subspace = 16",
            "iterations = 1",
            "eval_every = 100",
        ],
    );
    let out = dir.join("out");
    let r = fidvr(&["train", "--config", &big, "--out", out.to_str().unwrap()]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let checkpoint = out.join("checkpoint.json");
    let size = std::fs::metadata(&checkpoint).unwrap().len();
    assert!(size > 2 << 20, "only {size} bytes");
    let c = start_coordinator(
        &dir.join("state"),
        "127.0.0.1:0",
        &["--max-submit-mib", "1"],
        "http",
    );
    let more = smoke_spec(
        &dir,
        "more.toml",
        &[
            "lstm = 64",
            "fc = 64",
            "subspace = 16",
            "iterations = 2",
            "eval_every = 100",
        ],
    );
    let cp = checkpoint.to_str().unwrap();
    let r = fidvr(&[
        "submit",
        "--coordinator",
        &c.url,
        &more,
        "--resume-checkpoint",
        cp,
    ]);
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(cp) && stderr.contains("--max-submit-mib"),
        "{stderr}"
    );
    // The same submission without the checkpoint fits, and the coordinator goes on serving.
    submit(&c.url, &more, &[]);
}
