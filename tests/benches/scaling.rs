//! End-to-end training throughput on the real environment through the whole service path
//! (`fidvr train`: a loopback coordinator, in-process workers over gRPC): episodes per second
//! with 1 and with 2 workers of one thread each, median of three runs, and their ratio
//! (target: at least 1.9).
//!
//! `cargo bench -p fidvr-tests --bench scaling` (after `cargo build --release -p cli`);
//! `FIDVR_SCALING_WORKERS=1,2,4,8` measures more worker counts on a larger machine.

use fidvr_tests::{fidvr, temp_dir};

const SPEC: &str = r#"
environment = "rlgc"
method = "ars"
iterations = 6
scenarios_per_direction = 2
eval_every = 1000
checkpoint_every = 1000
[policy]
lstm = 8
fc = 8
init = "no-shedding"
[optimizer]
directions = 32
top_directions = 16
sigma = 0.5
step_size = 0.05
seed = 7
"#;

/// Episodes per second over iterations 2..=5 (after the start evaluation and the first
/// iteration, whose workers are still building their environments).
fn rate(workers: usize, run: usize) -> f64 {
    let dir = temp_dir(&format!("scaling-{workers}-{run}"));
    let spec = dir.join("spec.toml");
    std::fs::write(&spec, SPEC).unwrap();
    let w = workers.to_string();
    let out = fidvr(&[
        "train",
        "--config",
        spec.to_str().unwrap(),
        "--out",
        dir.to_str().unwrap(),
        "--threads",
        &w,
        "--workers",
        &w,
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(dir.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let at = |i: u64| {
        let l = lines
            .iter()
            .find(|l| l["iteration"].as_u64() == Some(i))
            .unwrap();
        (
            l["episodes"].as_f64().unwrap(),
            l["wall_s"].as_f64().unwrap(),
        )
    };
    // The last iteration carries the final evaluation: stop before it.
    let (e1, t1) = at(1);
    let (e3, t3) = at(5);
    (e3 - e1) / (t3 - t1)
}

/// The machine's own scaling, without the service: `fidvr evaluate` on the 136 test scenarios
/// with 1 and 2 threads (median of three wall times each).
fn raw_scaling() -> f64 {
    let time = |threads: &str| {
        let mut t: Vec<f64> = (0..3)
            .map(|_| {
                let start = std::time::Instant::now();
                let out = fidvr(&[
                    "evaluate",
                    "--set",
                    "test",
                    "--policy",
                    "none",
                    "--threads",
                    threads,
                ]);
                assert!(out.status.success());
                start.elapsed().as_secs_f64()
            })
            .collect();
        t.sort_by(f64::total_cmp);
        t[1]
    };
    time("1") / time("2")
}

fn main() {
    println!(
        "this machine, 2 threads / 1 thread without the service (fidvr evaluate): {:.2}x",
        raw_scaling()
    );
    let counts: Vec<usize> = std::env::var("FIDVR_SCALING_WORKERS")
        .ok()
        .map(|s| s.split(',').filter_map(|x| x.trim().parse().ok()).collect())
        .unwrap_or_else(|| vec![1, 2]);
    let mut medians = Vec::new();
    for &w in &counts {
        let mut r: Vec<f64> = (0..3).map(|k| rate(w, k)).collect();
        r.sort_by(f64::total_cmp);
        println!(
            "{w} worker(s): {:.1} episodes/s (median of {:.1}, {:.1}, {:.1})",
            r[1], r[0], r[1], r[2]
        );
        medians.push(r[1]);
    }
    for (w, m) in counts.iter().zip(&medians).skip(1) {
        println!("{w} workers / 1 worker: {:.2}x", m / medians[0]);
    }
}
