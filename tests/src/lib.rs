//! Helpers for the end-to-end tests: they run the real `fidvr` binary as a child process.
//!
//! Cargo builds a package's binaries before running the workspace's tests whenever that package
//! has integration tests, which `cli` does, so under `cargo test --workspace` the binary sits next
//! to this test executable's `deps/` folder.

use std::path::PathBuf;
use std::process::{Command, Output};

/// Path of the `fidvr` binary built with the same profile as this test.
///
/// # Panics
/// When the binary has not been built (run the tests with `cargo test --workspace`).
pub fn fidvr_bin() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let profile_dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("target/<profile>/deps");
    let bin = profile_dir.join(format!("fidvr{}", std::env::consts::EXE_SUFFIX));
    assert!(
        bin.exists(),
        "{} does not exist: run the tests with `cargo test --workspace`",
        bin.display()
    );
    bin
}

/// The repository root.
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Runs `fidvr` with `args` from the repository root.
pub fn fidvr(args: &[&str]) -> Output {
    Command::new(fidvr_bin())
        .args(args)
        .current_dir(repo_root())
        .output()
        .expect("spawn fidvr")
}

/// The commands of the README's first code block, one per line.
pub fn readme_commands() -> Vec<String> {
    let readme = std::fs::read_to_string(repo_root().join("README.md")).expect("README.md");
    let start = readme
        .find("```sh\n")
        .expect("README starts with a sh code block")
        + 6;
    let end = start + readme[start..].find("```").expect("closed code block");
    readme[start..end]
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(String::from)
        .collect()
}
