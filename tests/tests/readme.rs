//! The README opens with two commands that must work on a fresh machine: the main job on the
//! shipped default case, and the test command. The test command is what `.ci/run` runs (checked
//! here textually); the main job is run for real, through the binary it names.

use fidvr_tests::{fidvr, readme_commands, repo_root};

#[test]
fn readme_opens_with_the_main_job_and_the_test_command() {
    let cmds = readme_commands();
    assert_eq!(cmds.len(), 2, "{cmds:?}");
    let ci = std::fs::read_to_string(repo_root().join(".ci/run")).unwrap();
    let test_cmd = cmds[1].trim();
    assert!(
        ci.lines().any(|l| l.trim().starts_with(test_cmd)),
        ".ci/run must run the README's test command `{test_cmd}`"
    );
}

#[test]
fn readme_main_job_runs() {
    let main_job = readme_commands().remove(0);
    // `cargo run --release -p cli -- ARGS`: run the already-built binary with ARGS.
    let (_, args) = main_job.split_once(" -- ").expect("cargo run ... -- ARGS");
    let mut args: Vec<&str> = args.split_whitespace().collect();
    // A second run of the tests finds the first one's outputs, which `train` refuses to
    // overwrite without `--force` (a user's rerun should be refused; the test's may replace).
    args.push("--force");
    let out = fidvr(&args);
    assert!(
        out.status.success(),
        "README main job failed: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    // The main job trains a policy and reports its score before and after.
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("trained GuidedMetaEsTam for 30 iterations")
            && stdout.contains("at the start"),
        "{stdout}"
    );
}
