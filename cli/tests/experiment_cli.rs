//! `fidvr experiment` end to end on the smoke preset: every method trains, every policy and
//! baseline is evaluated, the report, tables, figures and CSVs are written; a rerun refuses
//! the occupied directory, `--resume` keeps what is finished, and the tables follow from the
//! per-scenario CSVs.

mod common;

use common::*;

fn csv_rows(path: &std::path::Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(String::from).collect())
        .collect()
}

#[test]
fn the_smoke_experiment_writes_the_report_and_resumes() {
    let dir = std::env::temp_dir().join(format!("fidvr-experiment-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let d = dir.to_str().unwrap();
    let args = [
        "experiment",
        "--config",
        "configs/experiments/smoke.toml",
        "--out",
        d,
    ];
    let out = fidvr(&args);
    assert!(out.status.success(), "{}", stderr(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("5 runs, 7 controllers on 36 scenarios"),
        "{stdout}"
    );
    // The report with both tables and the paper's numbers beside ours.
    let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
    for needle in [
        "## Table II",
        "## Table III",
        "| guided-meta-es-tam | 1 |",
        "-1.890e3",
        "0.63 s",
        "### The paper's ranking, step by step",
        "| guided-meta-es-mask | guided-meta-es-tam |",
        "### How hard the test scenarios are",
        "### Where the simulation is approximate",
    ] {
        assert!(report.contains(needle), "{needle} missing:\n{report}");
    }
    // Every figure, readable (not an empty canvas).
    let figures = [
        "training-reward.png",
        "training-failed.png",
        "test-rewards.png",
        "remaining-load.png",
        "mask-criterion.png",
    ];
    for f in figures {
        let len = std::fs::metadata(dir.join("figures").join(f))
            .unwrap()
            .len();
        assert!(len > 10_000, "{f}: {len} bytes");
    }
    let voltages: Vec<_> = std::fs::read_dir(dir.join("figures"))
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with("voltages-"))
        .collect();
    assert_eq!(voltages.len(), 1, "one hard scenario");
    // The tables follow from the per-scenario CSVs: the mean reward of one run, recomputed.
    let tam = csv_rows(&dir.join("eval/guided-meta-es-tam-seed-1.csv"));
    assert_eq!(tam.len(), 36);
    // Each row records how many network solutions stopped short of the tolerance.
    assert!(tam
        .iter()
        .all(|r| r.len() == 9 && r[8].parse::<usize>().is_ok()));
    let mean = tam
        .iter()
        .map(|r| r[1].parse::<f64>().unwrap())
        .sum::<f64>()
        / 36.0;
    let failed = tam.iter().filter(|r| r[2] == "true").count() as f64;
    let table = csv_rows(&dir.join("table2.csv"));
    assert_eq!(table.len(), 7, "5 methods and 2 baselines");
    let row = table.iter().find(|r| r[0] == "guided-meta-es-tam").unwrap();
    assert!((row[2].parse::<f64>().unwrap() - mean).abs() < 1e-9 * mean.abs());
    assert_eq!(row[6].parse::<f64>().unwrap(), failed);
    // Each run is a `fidvr train` output whose policy says what it is.
    let policy: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("runs/guided-es/seed-1/policy.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(policy["provenance"]["method"], "guided-es");
    assert_eq!(policy["provenance"]["iteration"], 2);
    assert!(dir.join("runs/guided-es/seed-1/training.png").is_file());

    // The directory is not overwritten by accident; --resume finds everything done.
    let again = fidvr(&args);
    assert_eq!(again.status.code(), Some(2), "{}", stderr(&again));
    assert!(stderr(&again).contains("--resume"), "{}", stderr(&again));
    let mut resume = args.to_vec();
    resume.push("--resume");
    let resumed = fidvr(&resume);
    assert!(resumed.status.success(), "{}", stderr(&resumed));
    let log = stderr(&resumed);
    assert_eq!(log.matches("trained already").count(), 5, "{log}");
    assert_eq!(log.matches("evaluated already").count(), 7, "{log}");
    assert_eq!(
        csv_rows(&dir.join("table2.csv")),
        table,
        "the same tables from the same CSVs"
    );
    // The four steps of the paper's order present here (no MPC in the smoke preset).
    let ranking = csv_rows(&dir.join("ranking.csv"));
    assert_eq!(ranking.len(), 4, "{ranking:?}");
    assert_eq!(
        (ranking[0][0].as_str(), ranking[0][1].as_str()),
        ("ars", "guided-es")
    );
    // An evaluation cut short resumes from its progress file: the scenarios there are not
    // run again, and the rows are the same.
    let uvls = std::fs::read_to_string(dir.join("eval/uvls.csv")).unwrap();
    let first_three: String = uvls.split_inclusive('\n').take(4).collect();
    std::fs::write(dir.join("eval/uvls.partial"), first_three).unwrap();
    std::fs::remove_file(dir.join("eval/uvls.csv")).unwrap();
    let continued = fidvr(&resume);
    assert!(continued.status.success(), "{}", stderr(&continued));
    assert!(
        stderr(&continued).contains("uvls: 3 of 36 scenarios taken from"),
        "{}",
        stderr(&continued)
    );
    assert_eq!(
        std::fs::read_to_string(dir.join("eval/uvls.csv")).unwrap(),
        uvls
    );
    assert!(
        !dir.join("eval/uvls.partial").exists(),
        "the progress file has served"
    );
    // A per-scenario CSV written before the unconverged count was kept is still read (not
    // evaluated again), the same tables follow, and the report says the count is unknown.
    let legacy: String = uvls
        .lines()
        .map(|l| format!("{}\n", &l[..l.rfind(',').unwrap()]))
        .collect();
    std::fs::write(dir.join("eval/uvls.csv"), &legacy).unwrap();
    let old_files = fidvr(&resume);
    assert!(old_files.status.success(), "{}", stderr(&old_files));
    assert_eq!(
        stderr(&old_files).matches("evaluated already").count(),
        7,
        "{}",
        stderr(&old_files)
    );
    assert_eq!(csv_rows(&dir.join("table2.csv")), table);
    let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(
        report.contains("Not recorded for uvls (results written before"),
        "{report}"
    );
    // A resume with another config is refused.
    let other = dir.join("other.toml");
    let text = std::fs::read_to_string(repo_root().join("configs/experiments/smoke.toml"))
        .unwrap()
        .replace("seeds = [1]", "seeds = [2]");
    std::fs::write(&other, text).unwrap();
    let changed = fidvr(&[
        "experiment",
        "--config",
        other.to_str().unwrap(),
        "--out",
        d,
        "--resume",
    ]);
    assert_eq!(changed.status.code(), Some(2), "{}", stderr(&changed));
    assert!(
        stderr(&changed).contains("another config"),
        "{}",
        stderr(&changed)
    );
    // --force starts afresh, removing only what the experiment wrote.
    std::fs::write(dir.join("notes.md"), "a user's own file").unwrap();
    let mut force = args.to_vec();
    force.push("--force");
    let forced = fidvr(&force);
    assert!(forced.status.success(), "{}", stderr(&forced));
    assert!(!stderr(&forced).contains("trained already"));
    assert!(dir.join("notes.md").is_file(), "--force keeps other files");
    assert!(dir.join("report.md").is_file());
    std::fs::remove_dir_all(&dir).ok();
}
