//! The README opens with two commands that must work on a fresh machine: the main job on the
//! shipped default case, and the test command. The test command is what `.ci/run` runs (checked
//! here textually); the main job is run for real, through the binary it names.

use fidvr_tests::{
    fidvr, readme_commands, readme_console_blocks, repo_root, temp_dir, without_wall_times,
};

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
    // The main job teaches something: the trained policy is clearly better than it started
    // (mean training reward up by 10 % of its magnitude, or fewer failed scenarios) and better
    // than the UVLS relays on the same scenarios. (Not than the threshold rule: since that rule
    // no longer sheds on the faulted snapshot at the clearing time, it scores -6897 with 6
    // failed, a hair ahead of the 40-iteration policy's -6931 with 8; the README says so.)
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout
        .lines()
        .find(|l| l.starts_with("trained GuidedMetaEsTam for 40 iterations"))
        .unwrap_or_else(|| panic!("no summary line: {stdout}"));
    // The worked example shows this run's line, its wall time aside.
    let untimed = |l: &str| match (l.find(" in "), l.find(" s: ")) {
        (Some(a), Some(b)) if a < b => format!("{}{}", &l[..a], &l[b + 2..]),
        _ => l.to_string(),
    };
    let shown = readme_console_blocks("Worked example")
        .into_iter()
        .find(|(c, _)| c.starts_with("fidvr train"))
        .expect("the worked example's training");
    assert_eq!(untimed(line), untimed(&shown.1.join("\n")), "README: train");
    let (end, start) = scores(line);
    assert!(
        end.0 - start.0 >= 0.1 * start.0.abs() || end.1 < start.1,
        "not clearly better than at the start: {line}"
    );
    let out = fidvr(&["evaluate", "--policy", "uvls", "--set", "train", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let (reward, failed) = (
        v["mean_reward"].as_f64().unwrap(),
        v["failed"].as_u64().unwrap(),
    );
    assert!(
        end.0 > reward && end.1 <= failed,
        "not better than uvls ({reward:.1}, {failed} failed): {line}"
    );
}

/// `(reward, failed)` at the end and at the start, from the summary line of `fidvr train`:
/// "... mean reward over the 36 training scenarios R (F failed), from R0 (F0 failed) at the
/// start; ...".
fn scores(line: &str) -> ((f64, u64), (f64, u64)) {
    let pair = |text: &str| -> (f64, u64) {
        let (r, rest) = text.trim().split_once(" (").expect("R (F failed)");
        let f = rest.split_once(' ').expect("F failed").0;
        (r.parse().expect("a reward"), f.parse().expect("a count"))
    };
    let after = line
        .split_once("training scenarios ")
        .expect("the training score")
        .1;
    let (end, start) = after.split_once(", from ").expect("the start's score");
    (pair(end), pair(start))
}

/// The worked example shows real output: every command in its console blocks but the
/// training (the main job, run above) prints exactly the lines shown, wall times aside, and
/// `...` stands for lines left out.
#[test]
fn the_worked_examples_output_is_what_its_commands_print() {
    let dir = temp_dir("worked-example");
    let blocks = readme_console_blocks("Worked example");
    assert!(blocks.len() >= 5, "{blocks:?}");
    let mut checked = 0;
    for (command, shown) in blocks {
        let args: Vec<String> = command
            .split_whitespace()
            .map(|a| match a.strip_prefix("out/") {
                Some(rest) => dir.join(rest).to_string_lossy().into_owned(),
                None => a.to_string(),
            })
            .collect();
        assert_eq!(args[0], "fidvr", "{command}");
        if args[1] == "train" {
            continue;
        }
        let args: Vec<&str> = args[1..].iter().map(String::as_str).collect();
        let out = fidvr(&args);
        let stdout = String::from_utf8_lossy(&out.stdout).replace(dir.to_str().unwrap(), "out");
        assert!(
            out.status.success(),
            "{command}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let printed: Vec<String> = stdout.lines().map(without_wall_times).collect();
        let mut at = 0;
        let mut skipping = false;
        for line in &shown {
            if line == "..." {
                skipping = true;
                continue;
            }
            let want = without_wall_times(line);
            let found = printed[at..].iter().position(|p| *p == want);
            match found {
                Some(k) if k == 0 || skipping => at += k + 1,
                _ => panic!(
                    "`{command}`: the README shows\n  {want}\nwhere the command prints\n  {}",
                    printed[at..].join("\n  ")
                ),
            }
            skipping = false;
        }
        assert!(
            at == printed.len() || skipping,
            "`{command}` prints more than the README shows:\n  {}",
            printed[at..].join("\n  ")
        );
        checked += 1;
    }
    assert_eq!(checked, 5, "the worked example's quick commands");
}
