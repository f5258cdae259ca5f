//! End-to-end training throughput on the real environment through the whole service path
//! (`fidvr train`: a loopback coordinator, in-process workers over gRPC): episodes per second
//! with 1 and with 2 workers of one thread each, median of three runs, and their ratio
//! (target: at least 1.9). Also the service's efficiency: control steps per worker-second
//! inside training iterations (policy, perturbations, observation statistics, gRPC and the
//! coordinator included) against the bare environment's on one thread, stepping the same
//! training scenarios with no control (target: at least 0.9). Steps, not episodes, because
//! training episodes end at different times (the environment stops a failing one early).
//!
//! `cargo bench -p fidvr-tests --bench scaling` (after `cargo build --release -p cli`);
//! `FIDVR_SCALING_WORKERS=1,2,4,8` measures more worker counts on a larger machine.

use fidvr_tests::{fidvr, temp_dir};
use sim_core::env::{EnvConfig, Environment, FidvrEnv};
use sim_core::scenario::ScenarioSet;

const SPEC: &str = r#"
environment = "rlgc"
method = "ars"
iterations = 6
scenarios_per_direction = SCENARIOS
eval_every = 1000
checkpoint_every = 1000
[policy]
lstm = 8
fc = 8
init = "no-shedding"
[optimizer]
directions = DIRECTIONS
top_directions = DIRECTIONS
sigma = SIGMA
step_size = 0.05
seed = 7
"#;

/// Episodes and control steps per second over iterations 2..=5 (after the start evaluation
/// and the first iteration, whose workers are still building their environments).
fn rate(workers: usize, run: usize, sigma: f64, directions: usize, scenarios: usize) -> (f64, f64) {
    let dir = temp_dir(&format!("scaling-{workers}-{run}"));
    let spec = dir.join("spec.toml");
    let text = SPEC
        .replace("SIGMA", &sigma.to_string())
        .replace("DIRECTIONS", &directions.to_string())
        .replace("SCENARIOS", &scenarios.to_string());
    std::fs::write(&spec, text).unwrap();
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
            l["control_steps"].as_f64().unwrap(),
            l["wall_s"].as_f64().unwrap(),
        )
    };
    // The last iteration carries the final evaluation: stop before it.
    let (e1, s1, t1) = at(1);
    let (e3, s3, t3) = at(5);
    ((e3 - e1) / (t3 - t1), (s3 - s1) / (t3 - t1))
}

/// The bare environment on one thread: control steps per second over one pass of the 36
/// training scenarios, each to the environment's end, with the action the "no-shedding" start
/// policy takes (zero weights: `tanh` of its +3 action biases, a sliver of shedding every
/// step, which costs a network re-solution per control step).
fn bare_steps_per_second(env: &mut FidvrEnv) -> f64 {
    let scenarios = ScenarioSet::Train.scenarios();
    let keep = vec![3.0f64.tanh(); env.action_size()];
    let start = std::time::Instant::now();
    let mut steps = 0u64;
    for s in &scenarios {
        env.reset(s).unwrap();
        loop {
            steps += 1;
            if env.step(&keep).done {
                break;
            }
        }
    }
    steps as f64 / start.elapsed().as_secs_f64()
}

/// The middle of three values.
fn median3(mut v: [f64; 3]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[1]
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
    // The service's efficiency: one worker, two directions, every training scenario per
    // direction, perturbations of sigma 1e-9 around the start policy: the same episodes as the
    // bare environment's, so the two differ only by what the service adds. Each training run
    // sits between two bare passes and is compared with their mean: this VM's speed drifts by
    // tens of percent within minutes, and a pair measured back to back shares the drift.
    let mut env = FidvrEnv::new(&EnvConfig::builtin("rlgc").unwrap()).unwrap();
    // A first pass on the fresh environment warms it up and is not counted.
    bare_steps_per_second(&mut env);
    let mut before = bare_steps_per_second(&mut env);
    let mut pairs = Vec::new();
    for k in 0..3 {
        let service = rate(1, k, 1e-9, 2, 36).1;
        let after = bare_steps_per_second(&mut env);
        let bare = 0.5 * (before + after);
        println!(
            "  run {}: bare environment {bare:.0} control steps/s (passes {before:.0} and {after:.0}), inside training iterations {service:.0}: {:.2}",
            k + 1,
            service / bare
        );
        pairs.push((bare, service));
        before = after;
    }
    let ratio = |k: usize| pairs[k].1 / pairs[k].0;
    println!(
        "control steps/s on one core: bare environment {:.0}, inside training iterations {:.0} \
         (medians of three): {:.2} of the bare environment (median of the runs' ratios {:.2}, {:.2}, {:.2})",
        median3([pairs[0].0, pairs[1].0, pairs[2].0]),
        median3([pairs[0].1, pairs[1].1, pairs[2].1]),
        median3([ratio(0), ratio(1), ratio(2)]),
        ratio(0),
        ratio(1),
        ratio(2)
    );
    let mut medians = Vec::new();
    for &w in &counts {
        let mut r: Vec<f64> = (0..3).map(|k| rate(w, k, 0.5, 32, 2).0).collect();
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
