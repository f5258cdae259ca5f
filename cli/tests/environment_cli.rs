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
