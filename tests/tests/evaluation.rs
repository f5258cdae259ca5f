//! One evaluation everywhere: a policy trained on the cluster (`configs/smoke.toml`, guided
//! meta ES with the trainable mask and two-value latents), evaluated by `fidvr evaluate` on
//! its policy file and by `fidvr evaluate-job` on the coordinator's workers, gives the same
//! per-scenario results bit for bit, with and without test-time adaptation; `fidvr simulate
//! --policy` acts the same; and the adaptation budget is bounded on both sides.

use std::path::Path;

use fidvr_tests::*;

fn ok(args: &[&str]) -> std::process::Output {
    let out = fidvr(args);
    assert!(
        out.status.success(),
        "fidvr {args:?}: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn json(out: &std::process::Output) -> serde_json::Value {
    serde_json::from_slice(&out.stdout).expect("JSON on stdout")
}

/// `fidvr evaluate` of `policy` and `fidvr evaluate-job` of `job` on `set` with `budget`:
/// their CSV files and JSON outcomes.
fn both(
    url: &str,
    job: &str,
    policy: &str,
    dir: &Path,
    set: &str,
    budget: &str,
) -> [(String, serde_json::Value); 2] {
    let name = set.replace('/', "-");
    let local_csv = dir.join(format!("local-{name}-{budget}.csv"));
    let local = json(&ok(&[
        "evaluate",
        "--policy",
        policy,
        "--set",
        set,
        "--adaptation-budget",
        budget,
        "--json",
        "--csv",
        local_csv.to_str().unwrap(),
    ]));
    let cluster_csv = dir.join(format!("cluster-{name}-{budget}.csv"));
    let cluster = json(&ok(&[
        "evaluate-job",
        "--coordinator",
        url,
        job,
        "--set",
        set,
        "--adaptation-budget",
        budget,
        "--json",
        "--csv",
        cluster_csv.to_str().unwrap(),
    ]));
    for (k, v) in [("local", &local), ("cluster", &cluster)] {
        assert_eq!(v["failed"], cluster["failed"], "{k}");
        assert_eq!(v["failed_sustained"], cluster["failed_sustained"], "{k}");
        assert_eq!(v["failed_paper_rule"], cluster["failed_paper_rule"], "{k}");
        assert_eq!(
            v["adaptation_rollouts"], cluster["adaptation_rollouts"],
            "{k}"
        );
        // The totals of network solutions short of the tolerance are the outcomes' sums.
        let outcomes = v["outcomes"].as_array().unwrap();
        let sum: u64 = outcomes
            .iter()
            .map(|o| o["unconverged_network_solutions"].as_u64().unwrap())
            .sum();
        let with = outcomes
            .iter()
            .filter(|o| o["unconverged_network_solutions"].as_u64() > Some(0))
            .count() as u64;
        assert_eq!(v["unconverged_network_solutions"], sum, "{k}");
        assert_eq!(
            v["scenarios_with_unconverged_network_solutions"], with,
            "{k}"
        );
    }
    [
        (
            std::fs::read_to_string(&local_csv).unwrap(),
            local["outcomes"].clone(),
        ),
        (
            std::fs::read_to_string(&cluster_csv).unwrap(),
            cluster["outcomes"].clone(),
        ),
    ]
}

#[test]
fn evaluate_and_evaluate_job_give_the_same_results_bit_for_bit() {
    let dir = temp_dir("one-evaluation");
    let c = start_coordinator(&dir.join("state"), "127.0.0.1:0", &[], "http");
    let _w = start_worker(&c.url, 2, &[], &dir.join("worker.log"));
    let job = submit(&c.url, "configs/smoke.toml", &[]);
    let watched =
        String::from_utf8_lossy(&ok(&["watch", "--coordinator", &c.url, &job]).stdout).into_owned();
    assert!(
        watched.contains(&format!("job {job} succeeded")),
        "{watched}"
    );
    let policy = dir.join("policy.json");
    let p = policy.to_str().unwrap();
    ok(&["fetch-policy", "--coordinator", &c.url, &job, "--out", p]);

    // Training scenarios (their latents), every unseen test scenario with the mean latent,
    // and one unseen scenario adapted within 7 rollouts (a CMA-ES generation of 6 and one
    // candidate more).
    for (set, budget, rollouts) in [
        ("train", "7", 0),
        ("test", "0", 0),
        ("test/pf2/bus3", "7", 7),
    ] {
        let [(local_csv, local), (cluster_csv, cluster)] = both(&c.url, &job, p, &dir, set, budget);
        assert_eq!(local_csv, cluster_csv, "{set} with budget {budget}");
        assert_eq!(local, cluster, "{set} with budget {budget}");
        let outcomes = local.as_array().unwrap();
        assert!(!outcomes.is_empty());
        for o in outcomes {
            assert_eq!(o["adaptation_rollouts"], rollouts, "{o}");
            assert_eq!(o["full_steps"], 100, "{o}");
        }
    }

    // `simulate --policy` on an unseen scenario reads the mean latent and acts as the
    // evaluation does: the same reference reward.
    let s = "test/pf1/bus26";
    let eval = json(&ok(&[
        "evaluate",
        "--policy",
        p,
        "--set",
        s,
        "--adaptation-budget",
        "0",
        "--json",
    ]));
    let out = dir.join("simulate");
    ok(&[
        "simulate",
        "--policy",
        p,
        "--scenario",
        s,
        "--out",
        out.to_str().unwrap(),
    ]);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["total_reward"], eval["outcomes"][0]["reward"]);
    assert_eq!(summary["failed"], eval["outcomes"][0]["failed"]);

    // The budget is bounded, on the coordinator (naming the field) and in the CLI.
    let out = fidvr(&[
        "evaluate-job",
        "--coordinator",
        &c.url,
        &job,
        "--set",
        s,
        "--adaptation-budget",
        "1001",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("INVALID_ARGUMENT") && err.contains("adaptation_budget"),
        "{err}"
    );
    let out = fidvr(&[
        "evaluate",
        "--policy",
        p,
        "--set",
        s,
        "--adaptation-budget",
        "1001",
    ]);
    assert_eq!(out.status.code(), Some(2));
    std::fs::remove_dir_all(&dir).ok();
}
