//! Helpers shared by the CLI end-to-end tests: run the built `fidvr` from the repository root.

#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Command, Output};

/// The repository root (the tests run `fidvr` there, so `data/` and `configs/` resolve).
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Runs `fidvr` with `args` from the repository root.
pub fn fidvr(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fidvr"))
        .args(args)
        .current_dir(repo_root())
        .output()
        .expect("spawn fidvr")
}

/// The process's stderr as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}
