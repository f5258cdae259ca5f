//! `fidvr powerflow` end to end: summary, JSON, CSV, exit codes and error messages.

mod common;

use common::*;

const CASE: &str = "data/ieee300/IEEE300Bus_modified_noHVDC_v2.raw";

#[test]
fn summary_reports_convergence_losses_and_voltage_extremes() {
    let out = fidvr(&["powerflow", CASE, "--enforce-q-limits"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("converged   yes"), "{stdout}");
    assert!(
        stdout.contains("17 generator bus(es) at a reactive limit"),
        "{stdout}"
    );
    assert!(stdout.contains("min 0.8585 pu at bus 121"), "{stdout}");
    assert!(stdout.contains("losses"), "{stdout}");
}

#[test]
fn json_has_the_documented_fields_and_matches_andes() {
    let out = fidvr(&["powerflow", CASE, "--enforce-q-limits", "--json"]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("valid JSON");
    assert_eq!(v["converged"], true);
    assert!(v["iterations"].as_u64().unwrap() >= 1);
    assert!(v["max_mismatch_pu"].as_f64().unwrap() < 1e-8);
    assert!((v["total_load_mw"].as_f64().unwrap() - 22570.2).abs() < 0.1);
    assert!(v["total_gen_mw"].as_f64().unwrap() > 22570.2);
    let buses = v["buses"].as_array().unwrap();
    assert_eq!(buses.len(), 369);
    let b121 = buses.iter().find(|b| b["id"] == 121).unwrap();
    for key in ["id", "name", "base_kv", "zone", "vm_pu", "va_deg"] {
        assert!(!b121[key].is_null(), "bus record lacks {key}");
    }
    // ANDES: bus 121 at 0.85851107 pu.
    assert!((b121["vm_pu"].as_f64().unwrap() - 0.85851107).abs() < 1e-5);
}

#[test]
fn csv_output_has_one_row_per_bus() {
    let path = std::env::temp_dir().join(format!("fidvr-buses-{}.csv", std::process::id()));
    let out = fidvr(&["powerflow", CASE, "--out", path.to_str().unwrap()]);
    assert!(out.status.success());
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::remove_file(&path).ok();
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        "bus,name,base_kv,zone,area,vm_pu,va_deg,control"
    );
    assert_eq!(lines.count(), 369);
}

#[test]
fn scenarios_converge_from_the_cli() {
    for s in ["pf1", "pf2", "pf3", "pf4"] {
        let out = fidvr(&["powerflow", CASE, "--scenario", s, "--enforce-q-limits"]);
        assert!(
            out.status.success(),
            "{s}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let out = fidvr(&["powerflow", CASE, "--scenario", "pf9"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown scenario \"pf9\""));
}

#[test]
fn non_convergence_exits_1_with_the_mismatch_history() {
    let out = fidvr(&["powerflow", CASE, "--max-iterations", "1"]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("did not converge"), "{stderr}");
    assert!(stderr.contains("mismatch history"), "{stderr}");
    // Iterations 0 and 1 of round 0 are listed.
    assert!(stderr.contains("\n  0   0 "), "{stderr}");
    assert!(stderr.contains("\n  0   1 "), "{stderr}");
}

#[test]
fn malformed_case_exits_2_naming_file_line_record_and_field() {
    let text = std::fs::read_to_string(repo_root().join(CASE)).unwrap();
    let bad = text.replacen(" 0.00100, 0.00600,0.00000", " 0.00100, 1.0.0,0.00000", 1);
    assert_ne!(bad, text);
    let dir = std::env::temp_dir().join(format!("fidvr-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("ieee300.raw");
    std::fs::write(&path, bad).unwrap();
    let out = fidvr(&["powerflow", path.to_str().unwrap()]);
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("ieee300.raw:643: branch record: field X expected a number, got \"1.0.0\""),
        "{stderr}"
    );
}

#[test]
fn missing_file_exits_2() {
    let out = fidvr(&["powerflow", "data/does-not-exist.raw"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot read"));
}

/// Options that cannot work and a file with no buses are refused (exit 2), not run: a zero
/// tolerance never converged, a huge iteration limit with a tight tolerance hung, and a header
/// alone "converged" with min voltage inf.
#[test]
fn impossible_options_and_an_empty_case_are_refused() {
    let raw = "data/ieee39/IEEE39bus_v30.raw";
    for args in [
        ["powerflow", raw, "--tolerance", "0"],
        ["powerflow", raw, "--tolerance", "nan"],
        ["powerflow", raw, "--max-iterations", "100000000"],
    ] {
        let out = fidvr(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
    }
    let dir = std::env::temp_dir().join(format!("fidvr-pf-empty-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let header = dir.join("header.raw");
    std::fs::write(&header, "0, 100.0, 30\ntitle\ntitle\n").unwrap();
    let out = fidvr(&["powerflow", header.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("no bus records"), "{}", stderr(&out));
    std::fs::remove_dir_all(&dir).ok();
}
