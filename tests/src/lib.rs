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

/// The commands of a README section's `console` blocks (from its `## ` heading to the next):
/// each `$ ` line (continuation lines joined; a trailing `# comment` and `&` dropped), with
/// the lines printed after it up to the next `$ ` line or the end of the block.
pub fn readme_console_blocks(section: &str) -> Vec<(String, Vec<String>)> {
    let readme = std::fs::read_to_string(repo_root().join("README.md")).expect("README.md");
    let start = readme
        .find(&format!("\n## {section}\n"))
        .unwrap_or_else(|| panic!("README has no section {section:?}"));
    let body = &readme[start + 1..];
    let body = &body[..body[3..].find("\n## ").map_or(body.len(), |e| e + 3)];
    let mut commands: Vec<(String, Vec<String>)> = Vec::new();
    let mut rest = body;
    while let Some(open) = rest.find("```console\n") {
        let block = &rest[open + 11..];
        let close = block.find("```").expect("closed console block");
        let mut continued = false;
        let first = commands.len();
        for line in block[..close].lines() {
            if let Some(command) = line.strip_prefix("$ ") {
                commands.push((String::new(), Vec::new()));
                continued = true;
                commands.last_mut().unwrap().0.push_str(command.trim());
            } else if continued {
                commands.last_mut().unwrap().0.push(' ');
                commands.last_mut().unwrap().0.push_str(line.trim());
            } else if commands.len() > first {
                commands.last_mut().unwrap().1.push(line.to_string());
            }
            if continued {
                let command = &mut commands.last_mut().unwrap().0;
                continued = command.ends_with('\\');
                if continued {
                    command.pop();
                }
            }
        }
        rest = &block[close + 3..];
    }
    for (command, _) in &mut commands {
        if let Some(k) = command.find(" #") {
            command.truncate(k);
        }
        let bare = command.trim_end().trim_end_matches('&').trim_end().len();
        command.truncate(bare);
    }
    commands
}

/// A line of output with what differs between runs and machines blanked: wall-clock times
/// and thread counts (`(26.5 ms wall)` and `0.86 s wall on 2 threads` become `(? ms wall)`
/// and `? s wall on ? threads`; commands use every core unless told), and a converged power
/// flow's residual (`max mismatch 3.695e-11 pu` becomes `max mismatch ? pu`: rounding noise
/// below the tolerance, which any change to the solver's arithmetic moves without changing the
/// solution).
pub fn without_wall_times(line: &str) -> String {
    let mut out = String::new();
    let words: Vec<&str> = line.split(' ').collect();
    for (k, w) in words.iter().enumerate() {
        let next = words.get(k + 1).copied().unwrap_or("");
        let then = words.get(k + 2).copied().unwrap_or("");
        let residual = k >= 2 && words[k - 2] == "max" && words[k - 1] == "mismatch";
        let threads = k >= 2
            && words[k - 2].starts_with("wall")
            && words[k - 1] == "on"
            && next.starts_with("thread");
        let timed =
            residual || threads || (next == "ms" || next == "s") && then.starts_with("wall");
        let digits = w.trim_start_matches('(');
        if k > 0 {
            out.push(' ');
        }
        if timed && !digits.is_empty() && digits.parse::<f64>().is_ok() {
            out.push_str(&w[..w.len() - digits.len()]);
            out.push('?');
        } else {
            out.push_str(w);
        }
    }
    out
}

/// A child process killed (SIGKILL) when dropped, so a failing test leaves nothing running.
#[derive(Debug)]
pub struct Proc {
    /// The child.
    pub child: std::process::Child,
    /// What it is (for messages).
    pub name: String,
    /// Where its stderr goes.
    pub log: PathBuf,
}

impl Proc {
    /// Sends SIGKILL and reaps.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Sends SIGTERM (graceful shutdown) and waits up to `timeout` for the exit status.
    pub fn terminate(&mut self, timeout: std::time::Duration) -> Option<std::process::ExitStatus> {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let start = std::time::Instant::now();
        while start.elapsed() < timeout {
            if let Ok(Some(s)) = self.child.try_wait() {
                return Some(s);
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        None
    }

    /// Its stderr so far.
    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Starts `fidvr ARGS` in the background from the repository root, stderr to `log`.
pub fn spawn_fidvr(name: &str, args: &[&str], log: &std::path::Path) -> Proc {
    let err = std::fs::File::create(log).expect("log file");
    let child = Command::new(fidvr_bin())
        .args(args)
        .current_dir(repo_root())
        .stdout(std::process::Stdio::null())
        .stderr(err)
        .spawn()
        .expect("spawn fidvr");
    Proc {
        child,
        name: name.into(),
        log: log.to_path_buf(),
    }
}

/// A coordinator process and its gRPC URL.
#[derive(Debug)]
pub struct CoordinatorProc {
    /// The process.
    pub proc: Proc,
    /// `http://127.0.0.1:PORT`.
    pub url: String,
    /// gRPC address.
    pub addr: String,
    /// HTTP address (`/metrics`), when served.
    pub http: Option<String>,
}

/// Starts `fidvr coordinator --listen LISTEN --state-dir STATE EXTRA...` and waits until it
/// has written its endpoints (it is serving then).
///
/// # Panics
/// It does not come up within 30 s.
pub fn start_coordinator(
    state: &std::path::Path,
    listen: &str,
    extra: &[&str],
    scheme: &str,
) -> CoordinatorProc {
    let endpoints = state.join("endpoints.json");
    let _ = std::fs::remove_file(&endpoints);
    std::fs::create_dir_all(state).unwrap();
    let s = state.to_str().unwrap();
    let mut args = vec!["coordinator", "--listen", listen, "--state-dir", s];
    args.extend_from_slice(extra);
    let log = state.join(format!(
        "coordinator-{}.log",
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos()
    ));
    let mut proc = spawn_fidvr("coordinator", &args, &log);
    let start = std::time::Instant::now();
    loop {
        if let Ok(text) = std::fs::read_to_string(&endpoints) {
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&text) {
                let addr = v["grpc"].as_str().unwrap().to_string();
                return CoordinatorProc {
                    url: format!("{scheme}://{addr}"),
                    http: v["http"].as_str().map(String::from),
                    addr,
                    proc,
                };
            }
        }
        if let Ok(Some(status)) = proc.child.try_wait() {
            panic!("coordinator exited ({status}): {}", proc.log_text());
        }
        assert!(
            start.elapsed().as_secs() < 30,
            "coordinator did not start: {}",
            proc.log_text()
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

/// Starts `fidvr worker --coordinator URL --threads N EXTRA...`.
pub fn start_worker(url: &str, threads: usize, extra: &[&str], log: &std::path::Path) -> Proc {
    let t = threads.to_string();
    let mut args = vec!["worker", "--coordinator", url, "--threads", &t];
    args.extend_from_slice(extra);
    spawn_fidvr("worker", &args, log)
}

/// Runs `fidvr submit` and returns the job id (its last stdout line).
///
/// # Panics
/// The submission fails.
pub fn submit(url: &str, spec: &str, extra: &[&str]) -> String {
    let mut args = vec!["submit", "--coordinator", url, spec];
    args.extend_from_slice(extra);
    let out = fidvr(&args);
    assert!(
        out.status.success(),
        "submit failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .last()
        .expect("a job id")
        .trim()
        .to_string()
}

/// Writes a job spec into `dir` and returns its path: `configs/smoke.toml` with `changes`
/// (`key = value` lines replacing the ones with the same key).
pub fn smoke_spec(dir: &std::path::Path, name: &str, changes: &[&str]) -> String {
    let mut text = std::fs::read_to_string(repo_root().join("configs/smoke.toml")).unwrap();
    for c in changes {
        let key = c.split('=').next().unwrap().trim();
        let mut replaced = false;
        text = text
            .lines()
            .map(|l| {
                if !replaced && l.split('=').next().map(str::trim) == Some(key) {
                    replaced = true;
                    c.to_string()
                } else {
                    l.to_string()
                }
            })
            .collect::<Vec<_>>()
            .join("\n");
        assert!(replaced, "no key {key} in configs/smoke.toml");
    }
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path.to_str().unwrap().to_string()
}

/// A fresh temporary directory for a test.
pub fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fidvr-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// GET over HTTP/1.1 with the standard library: the whole response, headers included.
///
/// # Panics
/// The address cannot be reached.
pub fn http_get(addr: &str, path: &str) -> String {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    text
}

/// The value of metric `name` in Prometheus text.
///
/// # Panics
/// It is not there.
pub fn metric(text: &str, name: &str) -> f64 {
    text.lines()
        .find(|l| l.starts_with(name) && l[name.len()..].starts_with(' '))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no metric {name} in\n{text}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wall_times_thread_counts_and_residuals_are_blanked_and_nothing_else() {
        assert_eq!(
            without_wall_times("mean shed 715.4 MW; 0.86 s wall on 2 threads"),
            "mean shed 715.4 MW; ? s wall on ? threads"
        );
        assert_eq!(
            without_wall_times("shed 0.0 MW (23.7 ms wall); outputs in out/x"),
            "shed 0.0 MW (? ms wall); outputs in out/x"
        );
        assert_eq!(
            without_wall_times(
                "converged   yes after 9 Newton iterations, max mismatch 3.695e-11 pu, 17"
            ),
            "converged   yes after 9 Newton iterations, max mismatch ? pu, 17"
        );
        let kept = "reward -13434.7 over 62 control steps, failed at 6.2 s, 10 s run";
        assert_eq!(without_wall_times(kept), kept);
    }

    #[test]
    fn the_cluster_examples_commands_are_read_with_their_output() {
        let commands = readme_console_blocks("Cluster setup");
        let find = |c: &str| commands.iter().find(|(k, _)| k.starts_with(c)).unwrap();
        // `&   # twice` is dropped; a command with no output has none.
        let worker = find("fidvr worker");
        assert_eq!(
            worker.0,
            "fidvr worker --coordinator http://127.0.0.1:7070 --threads 1"
        );
        assert!(worker.1.is_empty());
        assert_eq!(find("fidvr submit").1, ["job-0001"]);
        assert!(find("fidvr watch").1.last().unwrap().contains("succeeded"));
    }
}
