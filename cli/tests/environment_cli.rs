//! The FIDVR environment from the command line: one episode with its outputs, env-info and
//! evaluate.

use std::path::PathBuf;
mod common;

use common::*;

#[test]
fn an_episode_writes_actions_rewards_and_the_dynamics_outputs() {
    let dir = std::env::temp_dir().join(format!("fidvr-env-{}", std::process::id()));
    let out = fidvr(&[
        "simulate",
        "--scenario",
        "test/pf1/bus23",
        "--policy",
        "uvls",
        "--env-config",
        "paper",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    for f in [
        "voltages.csv",
        "machines.csv",
        "summary.json",
        "voltages.png",
        "actions.csv",
        "reward.csv",
    ] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    let actions = std::fs::read_to_string(dir.join("actions.csv")).unwrap();
    let header: Vec<&str> = actions.lines().next().unwrap().split(',').collect();
    assert_eq!(header.len(), 47);
    assert_eq!(header[0], "time");
    assert!(header[1].starts_with("shed_mw_"));
    let rewards = std::fs::read_to_string(dir.join("reward.csv")).unwrap();
    let rows: Vec<Vec<f64>> = rewards
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["config"]["name"], "paper");
    assert_eq!(summary["policy"], "uvls");
    assert_eq!(summary["n_motors"], 47);
    assert_eq!(
        summary["control_steps"].as_u64().unwrap() as usize,
        rows.len()
    );
    let total: f64 = rows.iter().map(|r| r[1]).sum();
    assert!((rows.last().unwrap()[2] - total).abs() < 1e-3);
    assert!((summary["total_reward"].as_f64().unwrap() - total).abs() < 1e-3);
    // The voltage file has every bus, the new composite-load buses included.
    let volts = std::fs::read_to_string(dir.join("voltages.csv")).unwrap();
    let head = volts.lines().next().unwrap();
    assert!(head.split(',').any(|c| c == "2000020"), "load bus of 20");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn env_info_describes_the_spaces() {
    let out = fidvr(&["env-info", "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["observation_size"], 154);
    assert_eq!(v["action_size"], 46);
    assert_eq!(v["observation_names"].as_array().unwrap().len(), 154);
    assert_eq!(v["reward"]["voltage_weight"], 30.0);
    assert_eq!(v["reward"]["failure_reward"], -10000.0);
    let out = fidvr(&["env-info", "--env-config", "paper"]);
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("observation 154"));
}

#[test]
fn evaluate_counts_failures_the_same_on_any_number_of_threads() {
    let run = |threads: &str| {
        let out = fidvr(&[
            "evaluate",
            "--set",
            "train",
            "--policy",
            "none",
            "--threads",
            threads,
            "--json",
        ]);
        assert!(out.status.success(), "{}", stderr(&out));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        v
    };
    let one = run("1");
    let two = run("2");
    assert_eq!(one["scenarios"], 36);
    assert_eq!(one["outcomes"], two["outcomes"]);
    assert_eq!(one["failed"], two["failed"]);
    assert!(one["failed"].as_u64().unwrap() >= 30, "{}", one["failed"]);
}

#[test]
fn bad_environment_input_is_reported() {
    let dir = std::env::temp_dir().join(format!("fidvr-env-bad-{}", std::process::id()));
    let d = dir.to_str().unwrap();
    let out = fidvr(&[
        "simulate",
        "--scenario",
        "train/pf1/bus3",
        "--policy",
        "magic",
        "--out",
        d,
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("unknown policy"), "{}", stderr(&out));
    let out = fidvr(&["simulate", "--policy", "none", "--out", d]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("--scenario"), "{}", stderr(&out));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("bad.toml");
    let text = std::fs::read_to_string(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/env/rlgc.toml"),
    )
    .unwrap()
    .replace("max_shed_fraction = 0.2", "max_shed_fraction = 7");
    std::fs::write(&cfg, text).unwrap();
    let out = fidvr(&["env-info", "--env-config", cfg.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("action.max_shed_fraction"),
        "{}",
        stderr(&out)
    );
    let out = fidvr(&["env-info", "--env-config", "nonsense"]);
    assert_eq!(out.status.code(), Some(2));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn an_operating_point_runs_without_a_fault_and_stays_put() {
    let dir = std::env::temp_dir().join(format!("fidvr-no-fault-{}", std::process::id()));
    let d = dir.to_str().unwrap();
    let out = fidvr(&[
        "simulate",
        "--scenario",
        "pf3",
        "--policy",
        "none",
        "--no-fault",
        "--out",
        d,
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    // The relaxed limits are reported once, naming units and amounts.
    let err = stderr(&out);
    assert_eq!(err.matches("controller limits").count(), 1, "{err}");
    assert!(err.contains("pf3 10021_1 IEEET1 VRMAX"), "{err}");
    assert!(
        !err.contains('\u{1b}'),
        "no colour codes when stderr is not a terminal: {err}"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["scenario"]["fault_bus"], serde_json::Value::Null);
    let dv = summary["drift"]["max_observed_voltage_change_pu"]
        .as_f64()
        .unwrap();
    let dw = summary["drift"]["max_speed_change_pu"].as_f64().unwrap();
    assert!(dv < 1e-4 && dw < 1e-5, "{dv} {dw}");
    // The whole 10 s were simulated (the early stop does not apply to a check run).
    let volts = std::fs::read_to_string(dir.join("voltages.csv")).unwrap();
    let t_last: f64 = volts
        .lines()
        .last()
        .unwrap()
        .split(',')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!((t_last - 10.0).abs() < 1e-6, "{t_last}");
    // Without --no-fault an operating point is not a scenario.
    let out = fidvr(&[
        "simulate",
        "--scenario",
        "pf3",
        "--policy",
        "none",
        "--out",
        d,
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("--no-fault"), "{}", stderr(&out));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn evaluate_reports_the_sustained_check_and_the_threshold_rule_beats_no_control() {
    let run = |policy: &str| {
        let out = fidvr(&["evaluate", "--set", "train", "--policy", policy, "--json"]);
        assert!(out.status.success(), "{}", stderr(&out));
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let none = run("none");
    let threshold = run("threshold");
    let ops: Vec<&str> = threshold["by_operating_point"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| g["operating_point"].as_str().unwrap())
        .collect();
    assert_eq!(ops, ["pf1", "pf2", "pf3", "pf4"]);
    for o in threshold["outcomes"].as_array().unwrap() {
        // Every run reached its end, so the sustained check has an answer; a scenario that
        // fails the reference rule (at 6.2 s) is below 0.9 pu inside the sustained window too.
        let sustained = o["failed_sustained"].as_bool().unwrap();
        if o["failed"].as_bool().unwrap() {
            assert!(sustained, "{}", o["id"]);
        }
        assert_eq!(o["full_steps"], 100);
    }
    let mean = |v: &serde_json::Value| v["mean_reward"].as_f64().unwrap();
    let failed = |v: &serde_json::Value| v["failed"].as_u64().unwrap();
    assert!(
        mean(&threshold) > mean(&none),
        "{} {}",
        mean(&threshold),
        mean(&none)
    );
    assert!(failed(&threshold) < failed(&none));
}

#[test]
fn a_case_given_on_the_command_line_replaces_the_base_case() {
    // The shipped RAW by path gives the same bits as the embedded copy.
    let run = |extra: &[&str]| {
        let mut args = vec![
            "evaluate",
            "--set",
            "train/pf2/bus5",
            "--policy",
            "uvls",
            "--json",
        ];
        args.extend_from_slice(extra);
        let out = fidvr(&args);
        assert!(out.status.success(), "{}", stderr(&out));
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()["outcomes"].clone()
    };
    assert_eq!(
        run(&[]),
        run(&["--case", "data/ieee300/IEEE300Bus_modified_noHVDC_v2.raw"])
    );
    // Unknown and unsolvable cases are clear errors.
    let out = fidvr(&["evaluate", "--set", "test", "--case", "missing.raw"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("no such file: missing.raw"),
        "{}",
        stderr(&out)
    );
    let out = fidvr(&[
        "scenarios",
        "--set",
        "test",
        "--case",
        "data/ieee39/IEEE39bus_v30.raw",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("operating point pf4"),
        "{}",
        stderr(&out)
    );
    let out = fidvr(&[
        "evaluate",
        "--set",
        "train",
        "--case",
        "data/ieee39/IEEE39bus_v30.raw",
        "--policy",
        "none",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).starts_with("error: "), "{}", stderr(&out));
    // The base case lists all 136 test scenarios.
    let out = fidvr(&[
        "scenarios",
        "--set",
        "test",
        "--case",
        "data/ieee300/IEEE300Bus_modified_noHVDC_v2.raw",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(String::from_utf8_lossy(&out.stdout).lines().count(), 136);
}

#[test]
fn env_info_measures_the_loadability_of_each_operating_point() {
    let out = fidvr(&["env-info", "--loadability", "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let rows = v.as_array().unwrap();
    assert_eq!(rows.len(), 4);
    for r in rows {
        for key in ["with_q_limits", "without_q_limits"] {
            let l = &r[key];
            let (good, bad) = (
                l["max_factor"].as_f64().unwrap(),
                l["first_failure"].as_f64().unwrap(),
            );
            // A bracket of the nose no wider than the resolution asked for (0.001).
            assert!(
                good >= 1.0 && bad > good && bad - good <= 0.001 + 1e-12,
                "{r}"
            );
        }
    }
    // pf3 (135 %) is the closest to its nose of the four.
    let margin = |k: usize| rows[k]["without_q_limits"]["max_factor"].as_f64().unwrap();
    assert!((0..4).all(|k| margin(2) <= margin(k)));
}

#[test]
fn bad_counts_times_and_policy_files_are_refused_with_a_message() {
    let out = fidvr(&["evaluate", "--threads", "0"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("at least 1"), "{}", stderr(&out));
    let dir = std::env::temp_dir().join(format!("fidvr-bad-policy-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let d = dir.to_str().unwrap();
    let out = fidvr(&[
        "simulate",
        "--case",
        "data/ieee39/IEEE39bus_v30.raw",
        "--dyr",
        "data/ieee39/IEEE39bus.dyr",
        "--t-end=-1",
        "--out",
        d,
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("positive time"), "{}", stderr(&out));
    // A policy whose parameter count does not match its shape: a message, not a panic.
    use es_core::train::TrainedPolicy;
    use es_core::{mask::MaskKind, mso::LatentTable, Normalizer, PolicyShape};
    let shape = PolicyShape {
        observation: 154,
        latent: 0,
        lstm: 2,
        fc: 2,
        actions: 46,
        criteria: 0,
    };
    let tp = TrainedPolicy {
        shape,
        params: vec![0.0; shape.n_params() - 1],
        normalizer: Normalizer::identity(154),
        mask: MaskKind::None,
        latents: LatentTable::new(0, Vec::<&str>::new()),
        provenance: None,
    };
    let file = dir.join("short.json");
    std::fs::write(&file, serde_json::to_string(&tp).unwrap()).unwrap();
    let out = fidvr(&[
        "evaluate",
        "--policy",
        file.to_str().unwrap(),
        "--set",
        "train/pf1/bus3",
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("parameters for a policy of shape"),
        "{}",
        stderr(&out)
    );
    assert!(!stderr(&out).contains("panicked"), "{}", stderr(&out));
    // An environment episode whose recording of every integration step would not fit in
    // memory (each setting within its own bound: 600 s at 100,000 steps per second) is
    // refused before anything is allocated or written.
    let config = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../configs/env/rlgc.toml"
    ))
    .unwrap()
    .replace("steps_per_second = 240", "steps_per_second = 100000")
    .replace("episode_s = 10.0", "episode_s = 600.0");
    let config_file = dir.join("huge.toml");
    std::fs::write(&config_file, config).unwrap();
    let out_dir = dir.join("huge-out");
    let out = fidvr(&[
        "simulate",
        "--policy",
        "none",
        "--env-config",
        config_file.to_str().unwrap(),
        "--scenario",
        "train/pf1/bus3",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("GB") && stderr(&out).contains("steps_per_second"),
        "{}",
        stderr(&out)
    );
    assert!(!out_dir.exists());
    std::fs::remove_dir_all(&dir).ok();
}
