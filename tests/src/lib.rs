//! Helpers for the end-to-end tests: they run the real `fidvr` binary as a child process.
//!
//! `cargo test --workspace` builds every binary of the workspace before any test runs, so the
//! binary sits next to the test executable's `deps/` folder. Running this package alone
//! (`cargo test -p fidvr-tests`) needs `cargo build -p cli` first (with the same profile).

use std::path::PathBuf;
use std::process::{Command, Output};

/// Path of the `fidvr` binary built with the same profile as this test.
pub fn fidvr_bin() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let profile_dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("target/<profile>/deps");
    let bin = profile_dir.join(format!("fidvr{}", std::env::consts::EXE_SUFFIX));
    assert!(
        bin.exists(),
        "{} does not exist: run the tests with `cargo test --workspace` (or build the cli package first)",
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
