//! `fidvr train` end to end: outputs, thread-count independence, resumption, bad configs.

use std::path::PathBuf;
mod common;

use common::*;

fn params(dir: &std::path::Path) -> serde_json::Value {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("policy.json")).unwrap()).unwrap();
    v["params"].clone()
}

#[test]
fn a_short_run_writes_metrics_checkpoint_and_policy_the_same_on_any_thread_count() {
    let base = std::env::temp_dir().join(format!("fidvr-train-{}", std::process::id()));
    let run = |name: &str, threads: &str, extra: &[&str]| {
        let dir = base.join(name);
        let d = dir.to_str().unwrap().to_string();
        let mut args = vec![
            "train",
            "--config",
            "configs/train/ars.toml",
            "--quick",
            "--iterations",
            "2",
            "--threads",
            threads,
            "--out",
        ];
        args.push(&d);
        args.extend_from_slice(extra);
        let out = fidvr(&args);
        assert!(out.status.success(), "{}", stderr(&out));
        (dir, out)
    };
    let (one, out) = run("one", "1", &[]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("trained Ars for 2 iterations"));
    let (two, _) = run("two", "2", &[]);
    assert_eq!(
        params(&one),
        params(&two),
        "1 and 2 threads give the same policy"
    );
    let metrics = std::fs::read_to_string(one.join("metrics.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = metrics
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3, "the start and two iterations");
    assert_eq!(lines[0]["iteration"], 0);
    assert_eq!(lines[2]["iteration"], 2);
    assert!(
        lines[2]["eval_reward"].is_number(),
        "the last iteration is evaluated"
    );
    assert!(lines[2]["episodes"].as_u64().unwrap() > 36);
    assert!(one.join("checkpoint.json").is_file());
    assert!(
        std::fs::metadata(one.join("training.png")).unwrap().len() > 1000,
        "the run draws its training curve"
    );
    // A directory holding a run is not overwritten by accident.
    let again = fidvr(&[
        "train",
        "--config",
        "configs/train/ars.toml",
        "--quick",
        "--iterations",
        "1",
        "--out",
        one.to_str().unwrap(),
    ]);
    assert_eq!(again.status.code(), Some(2), "{}", stderr(&again));
    assert!(
        stderr(&again).contains("already holds a training run")
            && stderr(&again).contains("--force"),
        "{}",
        stderr(&again)
    );
    let policy: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(one.join("policy.json")).unwrap()).unwrap();
    let provenance = &policy["provenance"];
    assert_eq!(provenance["method"], "ars", "{provenance}");
    assert_eq!(provenance["iteration"], 2);
    assert_eq!(provenance["environment"], "rlgc");
    assert_eq!(provenance["case_digest"].as_str().unwrap().len(), 64);
    // Resuming a finished run to 3 iterations equals a 3-iteration run.
    let three = {
        let dir = base.join("three-direct");
        let d = dir.to_str().unwrap().to_string();
        let out = fidvr(&[
            "train",
            "--config",
            "configs/train/ars.toml",
            "--quick",
            "--iterations",
            "3",
            "--threads",
            "2",
            "--out",
            &d,
        ]);
        assert!(out.status.success(), "{}", stderr(&out));
        dir
    };
    let d = two.to_str().unwrap().to_string();
    let out = fidvr(&[
        "train",
        "--config",
        "configs/train/ars.toml",
        "--quick",
        "--iterations",
        "3",
        "--threads",
        "2",
        "--resume",
        "--out",
        &d,
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(params(&two), params(&three), "resumed equals uninterrupted");
    // Resuming under the same environment name but another integration step is refused, by
    // field, before anything runs: the checkpoint records the settings it was trained under.
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let coarse = base.join("rlgc-120.toml");
    std::fs::write(
        &coarse,
        std::fs::read_to_string(root.join("configs/env/rlgc.toml"))
            .unwrap()
            .replace("steps_per_second = 240", "steps_per_second = 120"),
    )
    .unwrap();
    let out = fidvr(&[
        "train",
        "--config",
        "configs/train/ars.toml",
        "--quick",
        "--iterations",
        "3",
        "--env-config",
        coarse.to_str().unwrap(),
        "--resume",
        "--out",
        one.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("steps_per_second: 240 and 120"),
        "{}",
        stderr(&out)
    );
    // Resuming with another training config is refused by field too (the checkpoint's config
    // used to replace the given one silently, and the summary named the given method).
    let out = fidvr(&[
        "train",
        "--config",
        "configs/train/guided-es.toml",
        "--quick",
        "--iterations",
        "3",
        "--resume",
        "--out",
        one.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("method: \"ars\" and \"guided-es\""),
        "{}",
        stderr(&out)
    );
    std::fs::remove_dir_all(&base).ok();
}

#[test]
fn a_bad_training_config_names_the_field() {
    let dir = std::env::temp_dir().join(format!("fidvr-train-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("bad.toml");
    let text = std::fs::read_to_string(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/train/ars.toml"),
    )
    .unwrap()
    .replace("top_directions = 64", "top_directions = 500");
    std::fs::write(&cfg, text).unwrap();
    let out = fidvr(&[
        "train",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        dir.join("o").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("optimizer.top_directions"),
        "{}",
        stderr(&out)
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn evaluate_runs_a_trained_policy_and_adapts_its_latent_to_an_unseen_scenario() {
    use es_core::mask::MaskKind;
    use es_core::mso::LatentTable;
    use es_core::train::TrainedPolicy;
    use es_core::{LstmPolicy, Normalizer, PolicyShape};
    let dir = std::env::temp_dir().join(format!("fidvr-eval-policy-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // A small untrained policy with a 2-element latent that starts from shedding nothing.
    let shape = PolicyShape {
        observation: 154,
        latent: 2,
        lstm: 4,
        fc: 4,
        actions: 46,
        criteria: 5,
    };
    let policy = LstmPolicy::new(shape);
    let mut params = vec![0.0; shape.n_params()];
    for b in &mut params[policy.action_bias_range()] {
        *b = 3.0;
    }
    let tp = TrainedPolicy {
        shape,
        params,
        normalizer: Normalizer::identity(154),
        mask: MaskKind::Trainable,
        latents: LatentTable::new(2, ["train/pf1/bus3"]),
        provenance: None,
    };
    let file = dir.join("policy.json");
    std::fs::write(&file, serde_json::to_string(&tp).unwrap()).unwrap();
    let f = file.to_str().unwrap();
    let out = fidvr(&[
        "evaluate",
        "--policy",
        f,
        "--set",
        "test/pf1/bus3",
        "--adapt-budget",
        "6",
        "--json",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["scenarios"], 1);
    // Not a training scenario: the latent was searched (one CMA-ES generation of 6 at n = 2).
    assert_eq!(v["outcomes"][0]["adaptation_rollouts"], 6);
    // A training scenario uses its own latent: no search.
    let out = fidvr(&[
        "evaluate",
        "--policy",
        f,
        "--set",
        "train/pf1/bus3",
        "--json",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["outcomes"][0]["adaptation_rollouts"], 0);
    // `simulate` runs the same policy with the same result as `evaluate`.
    let reward = v["outcomes"][0]["reward"].as_f64().unwrap();
    let out_dir = dir.join("episode");
    let out = fidvr(&[
        "simulate",
        "--scenario",
        "train/pf1/bus3",
        "--policy",
        f,
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(
        summary["total_reward"].as_f64().unwrap().to_bits(),
        reward.to_bits()
    );
    // A file that is not a policy.
    std::fs::write(dir.join("junk.json"), "{}").unwrap();
    let out = fidvr(&[
        "evaluate",
        "--policy",
        dir.join("junk.json").to_str().unwrap(),
        "--set",
        "train/pf1/bus3",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("not a trained policy"),
        "{}",
        stderr(&out)
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn thread_and_worker_counts_outside_their_bounds_are_refused_naming_the_flag() {
    let out_dir = std::env::temp_dir().join(format!("fidvr-train-counts-{}", std::process::id()));
    let o = out_dir.to_str().unwrap();
    let train = ["train", "--config", "configs/smoke.toml", "--out", o];
    let experiment = [
        "experiment",
        "--config",
        "configs/experiments/smoke.toml",
        "--out",
        o,
    ];
    let evaluate = ["evaluate", "--set", "train", "--policy", "none"];
    let worker = ["worker", "--coordinator", "http://127.0.0.1:1"];
    let refused = |base: &[&str], extra: &[&str], expected: &[&str]| {
        let mut args = base.to_vec();
        args.extend_from_slice(extra);
        let out = fidvr(&args);
        let e = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {e}");
        for x in expected {
            assert!(e.contains(x), "{args:?}: {x:?} not in {e}");
        }
    };
    // 0 was clamped to 1 worker; 100000 threads hung.
    for base in [&train[..], &experiment[..]] {
        refused(
            base,
            &["--workers", "0"],
            &["--workers", "expected at least 1 worker, got 0"],
        );
        refused(
            base,
            &["--workers", "2000"],
            &["--workers", "expected at most 1024 workers, got 2000"],
        );
        refused(
            base,
            &["--threads", "100000"],
            &["--threads", "expected at most 1024 threads, got 100000"],
        );
        refused(
            base,
            &["--threads", "0"],
            &["--threads", "expected at least 1 thread, got 0"],
        );
        // More workers than threads was clamped to one worker per thread.
        refused(
            base,
            &["--threads", "2", "--workers", "3"],
            &["--workers 3 is more than --threads 2"],
        );
    }
    for base in [&evaluate[..], &worker[..]] {
        refused(
            base,
            &["--threads", "0"],
            &["--threads", "expected at least 1 thread, got 0"],
        );
        refused(
            base,
            &["--threads", "100000"],
            &["--threads", "expected at most 1024 threads, got 100000"],
        );
    }
    assert!(!out_dir.exists(), "a refused command wrote its output");
}

#[test]
fn a_checkpoint_larger_than_two_specs_resumes() {
    // A large policy with a 16-vector guided subspace: after one iteration its checkpoint is
    // about 18 MB of JSON, more than the 16 MiB a submission once had room for (a paper-size
    // run's reaches 19 MB), and resuming must get it to the coordinator all the same.
    let dir = std::env::temp_dir().join(format!("fidvr-big-checkpoint-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    std::fs::create_dir_all(&dir).unwrap();
    let smoke = std::fs::read_to_string(repo_root().join("configs/smoke.toml")).unwrap();
    let big = smoke
        .replace("lstm = 8", "lstm = 184")
        .replace("fc = 8", "fc = 184")
        .replace("subspace = 2", "subspace = 16")
        .replace("iterations = 4", "iterations = 1")
        .replace("eval_every = 4", "eval_every = 100");
    assert_ne!(big, smoke);
    let config = dir.join("big.toml");
    std::fs::write(&config, big).unwrap();
    let (c, out) = (config.to_str().unwrap(), dir.join("out"));
    let o = out.to_str().unwrap();
    let first = fidvr(&["train", "--config", c, "--out", o]);
    assert!(first.status.success(), "{}", stderr(&first));
    let size = std::fs::metadata(out.join("checkpoint.json"))
        .unwrap()
        .len();
    assert!(size > 16 << 20, "the checkpoint has only {size} bytes");
    let resumed = fidvr(&[
        "train",
        "--config",
        c,
        "--out",
        o,
        "--resume",
        "--iterations",
        "2",
    ]);
    assert!(resumed.status.success(), "{}", stderr(&resumed));
    assert!(
        String::from_utf8_lossy(&resumed.stdout)
            .contains("trained GuidedMetaEsTam for 2 iterations"),
        "{}",
        String::from_utf8_lossy(&resumed.stdout)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
