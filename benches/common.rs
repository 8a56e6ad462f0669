//! What several benchmarks share: latency quantiles, child processes stopped by their pid, and
//! the load beside a run.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

/// p50, p99 and the maximum of `ns`, in µs (zeros for no samples).
pub fn quantiles(mut ns: Vec<u64>) -> (f64, f64, f64) {
    if ns.is_empty() {
        return (0.0, 0.0, 0.0);
    }
    ns.sort_unstable();
    let q = |p: f64| ns[((ns.len() - 1) as f64 * p).round() as usize] as f64 / 1000.0;
    (q(0.5), q(0.99), *ns.last().unwrap() as f64 / 1000.0)
}

/// A child process of the benchmark, stopped by its pid (SIGTERM) and waited for when
/// dropped, also when the benchmark panics.
#[derive(Debug)]
pub struct Proc(pub Child);

impl Drop for Proc {
    fn drop(&mut self) {
        // SAFETY: plain syscall on a child this benchmark started.
        unsafe { libc::kill(self.0.id() as libc::pid_t, libc::SIGTERM) };
        let _ = self.0.wait();
    }
}

/// Starts `stress-ng --cpu 2` beside the benchmark (stopped when dropped); `None`, said on
/// stdout, when it cannot be started.
pub fn stress_ng() -> Option<Proc> {
    match Command::new("stress-ng")
        .args(["--cpu", "2", "--cpu-method", "matrixprod", "--quiet"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
    {
        Ok(child) => Some(Proc(child)),
        Err(error) => {
            println!(
                "stress-ng cannot be started ({error}): install it (`apt-get install stress-ng`; \
                 benches/run does); the loaded runs are skipped"
            );
            None
        }
    }
}

/// The cell config `cells/NAME` with its paths made absolute, its state in `state` and its
/// domain `domain`.
pub fn config_copy(name: &str, dir: &Path, domain: &str) -> PathBuf {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(repo.join("cells").join(name)).expect("cell config");
    let text: String = text
        .replace("\"../", &format!("\"{}/", repo.display()))
        .replace("\"quick/", &format!("\"{}/cells/quick/", repo.display()))
        .lines()
        .map(|line| {
            if line.starts_with("state-dir") {
                format!("state-dir = {:?}", dir.join("state"))
            } else if line.starts_with("domain") {
                format!("domain = {domain:?}")
            } else {
                line.to_owned()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    let path = dir.join("cell.toml");
    std::fs::write(&path, text).expect("config copy");
    path
}
