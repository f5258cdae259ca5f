//! `fidvr simulate` end to end on the 300-bus case.

mod common;

use common::*;

const RAW: &str = "data/ieee300/IEEE300Bus_modified_noHVDC_v2.raw";
const DYR: &str = "data/ieee300/IEEE300_dyn_v2.dyr";

#[test]
fn fault_run_writes_csv_json_and_plot() {
    let dir = std::env::temp_dir().join(format!("fidvr-sim-{}", std::process::id()));
    let out = fidvr(&[
        "simulate",
        "--case",
        RAW,
        "--dyr",
        DYR,
        "--fault-bus",
        "3",
        "--fault-start",
        "1.0",
        "--fault-duration",
        "0.1",
        "--t-end",
        "2",
        "--dt",
        "1/240",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let volts = std::fs::read_to_string(dir.join("voltages.csv")).unwrap();
    let mut lines = volts.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header[0], "time");
    assert_eq!(header.len(), 1 + 369);
    assert!(header.contains(&"3") && header.contains(&"10055"));
    // 2 s at 1/240 s: 480 steps plus the initial row.
    assert_eq!(lines.count(), 481);
    let machines = std::fs::read_to_string(dir.join("machines.csv")).unwrap();
    let mh = machines.lines().next().unwrap();
    assert!(
        mh.starts_with("time,10000_1_speed,10000_1_angle_deg"),
        "{mh}"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["steps"], 480);
    assert_eq!(summary["refactorizations"], 3);
    assert!(summary["wall_time_s"].as_f64().unwrap() > 0.0);
    // The bolted fault pulls bus 3 to almost zero while it lasts.
    assert_eq!(summary["min_voltage_bus"], 3);
    assert!(summary["min_voltage_pu"].as_f64().unwrap() < 0.01);
    let t = summary["min_voltage_time_s"].as_f64().unwrap();
    assert!(t > 1.0 && t <= 1.1 + 1e-9, "{t}");
    assert_eq!(summary["init_warnings"][0]["unit"], "10064_1");
    let png = std::fs::read(dir.join("voltages.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_event_is_an_input_error() {
    let dir = std::env::temp_dir().join(format!("fidvr-sim-bad-{}", std::process::id()));
    let out = fidvr(&[
        "simulate",
        "--case",
        RAW,
        "--dyr",
        DYR,
        "--fault-bus",
        "99999",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("bus 99999 is not in the network"));
    let out = fidvr(&[
        "simulate",
        "--case",
        RAW,
        "--dyr",
        DYR,
        "--fault-bus",
        "3",
        "--fault-start=-1",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("at or after t = 0"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn scenario_sets_list_and_run() {
    let out = fidvr(&["scenarios", "--set", "test"]);
    assert!(out.status.success());
    let ids: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(String::from)
        .collect();
    assert_eq!(ids.len(), 136);
    assert_eq!(ids[0], "test/pf1/bus3");
    let out = fidvr(&["scenarios", "--set", "train", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v.as_array().unwrap().len(), 36);
    assert_eq!(v[7]["id"], "train/pf1/bus23");
    assert_eq!(v[7]["fault_start_s"], 1.0);

    let dir = std::env::temp_dir().join(format!("fidvr-sim-scn-{}", std::process::id()));
    let out = fidvr(&[
        "simulate",
        "--case",
        RAW,
        "--dyr",
        DYR,
        "--scenario",
        "train/pf2/bus23",
        "--t-end",
        "1.5",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["events"][0]["kind"]["fault_on"]["bus"], 23);
    assert_eq!(summary["events"][0]["t"], 1.0);
    assert_eq!(summary["scenario"], "train/pf2/bus23");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn ignored_records_of_one_kind_are_reported_in_one_line() {
    let dir = std::env::temp_dir().join(format!("fidvr-ignored-{}", std::process::id()));
    let out = fidvr(&[
        "simulate",
        "--case",
        "data/ieee300/IEEE300Bus_modified_noHVDC_v2.raw",
        "--dyr",
        "data/ieee300/IEEE300_dyn_cmld_zone1.dyr",
        "--t-end",
        "0.1",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let err = stderr(&out);
    let lines: Vec<&str> = err.lines().filter(|l| l.contains("CMLDBLU2")).collect();
    assert_eq!(lines.len(), 1, "{err}");
    assert!(lines[0].contains("47 CMLDBLU2 record(s) ignored"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

/// Runs that cannot be what the user meant are refused before anything is simulated or
/// allocated: a start that is not an equilibrium, an absurd length, a fault outside the run,
/// and plain-simulation flags given to an environment episode.
#[test]
fn runs_that_cannot_be_meant_are_refused_before_they_start() {
    let dir = std::env::temp_dir().join(format!("fidvr-sim-refused-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let empty = dir.join("empty.dyr");
    std::fs::write(&empty, "").unwrap();
    let out_dir = dir.join("out");
    let out_dir = out_dir.to_str().unwrap();
    let refused = |args: &[&str], says: &str| {
        let out = fidvr(args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
        assert!(stderr(&out).contains(says), "{args:?}: {}", stderr(&out));
    };
    // No dynamic models: every machine's injection is missing from the start.
    refused(
        &[
            "simulate",
            "--case",
            RAW,
            "--dyr",
            empty.to_str().unwrap(),
            "--out",
            out_dir,
        ],
        "the initial state is not an equilibrium",
    );
    // A length that would need terabytes of recording.
    refused(
        &[
            "simulate", "--case", RAW, "--dyr", DYR, "--t-end", "1e9", "--out", out_dir,
        ],
        "steps, more than 2e8",
    );
    refused(
        &[
            "simulate", "--case", RAW, "--dyr", DYR, "--t-end", "1e5", "--out", out_dir,
        ],
        "GB (at most 8 GB)",
    );
    refused(
        &[
            "simulate", "--case", RAW, "--dyr", DYR, "--dt", "100", "--out", out_dir,
        ],
        "longer than --t-end",
    );
    // A fault after the end would silently not happen.
    refused(
        &[
            "simulate",
            "--case",
            RAW,
            "--dyr",
            DYR,
            "--fault-bus",
            "3",
            "--fault-start",
            "20",
            "--out",
            out_dir,
        ],
        "--fault-start 20 s",
    );
    refused(
        &[
            "simulate",
            "--case",
            RAW,
            "--dyr",
            DYR,
            "--fault-bus",
            "3",
            "--fault-x",
            "inf",
            "--out",
            out_dir,
        ],
        "not both zero",
    );
    // The environment episode takes its step and models from its config.
    refused(
        &[
            "simulate",
            "--scenario",
            "train/pf1/bus3",
            "--policy",
            "none",
            "--dt",
            "1/60",
            "--motors",
            "--out",
            out_dir,
        ],
        "--dt, --motors only apply to a plain simulation",
    );
    assert!(!dir.join("out").exists(), "nothing was written");
    std::fs::remove_dir_all(&dir).ok();
}

/// Standard output that cannot be written ends the process with an error, not a panic.
#[test]
fn an_unwritable_standard_output_is_an_error_not_a_panic() {
    let full = std::fs::OpenOptions::new().write(true).open("/dev/full");
    let Ok(full) = full else {
        return; // not a Linux machine
    };
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_fidvr"))
        .args(["scenarios", "--set", "test"])
        .current_dir(repo_root())
        .stdout(full)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(stderr(&out).contains("cannot write to standard output"));
    assert!(!stderr(&out).contains("panicked"), "{}", stderr(&out));
    // A reader that stops early (`| head -1`): a quiet end, status 0.
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_fidvr"))
        .args(["scenarios", "--set", "test"])
        .current_dir(repo_root())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(!stderr(&out).contains("panicked"), "{}", stderr(&out));
}
