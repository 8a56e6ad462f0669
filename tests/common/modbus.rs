//! pymodbus (PyPI) serving the example maps of `cells/modbus.toml` with the model of
//! `tests/modbus/cell_devices.py` behind them: the Modbus tests' and benchmark's devices.

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{ChildStdin, Command, Stdio};
use std::sync::{OnceLock, mpsc};
use std::time::Duration;

const PYMODBUS: &str = "pymodbus==3.16.3";

/// pymodbus, installed once per build into the tests' own temporary folder.
pub fn pymodbus() -> &'static Path {
    static SITE: OnceLock<PathBuf> = OnceLock::new();
    SITE.get_or_init(|| {
        let site = Path::new(env!("CARGO_TARGET_TMPDIR")).join("pymodbus-3.16.3");
        if !site.join("pymodbus").is_dir() {
            let staging = site.with_extension(format!("part-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&staging);
            let installed = super::netns::pip_install(&staging, PYMODBUS);
            let _ = std::fs::remove_dir_all(&site);
            std::fs::rename(&installed, &site).unwrap();
            let _ = std::fs::remove_dir_all(&staging);
        }
        site
    })
}

/// The example maps served by pymodbus with the cell's model behind them.
pub struct Devices {
    child: std::process::Child,
    stdin: ChildStdin,
    lines: mpsc::Receiver<String>,
}

impl Devices {
    /// The servers of `config`'s maps; the model's machine (cylinders) kept in `state`, so
    /// that servers started again find it where it was, as a real machine's would be.
    pub fn start(config: &str) -> Self {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/modbus/cell_devices.py");
        let state = Path::new(config).with_file_name("machine.json");
        let mut child = Command::new("python3")
            .arg(script)
            .args(["--config", config])
            .arg("--state")
            .arg(state)
            .env("PYTHONPATH", pymodbus())
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("python3 (the test runs pymodbus)");
        let stdin = child.stdin.take().unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let devices = Self { child, stdin, lines };
        let ready = devices.lines.recv_timeout(Duration::from_secs(60));
        assert_eq!(ready.as_deref(), Ok("ready"), "the pymodbus servers did not start");
        devices
    }

    /// Sends a command to the model; the `CLOCK_MONOTONIC` time it took effect, ns.
    pub fn send(&mut self, command: &str) -> u64 {
        writeln!(self.stdin, "{command}").unwrap();
        let line = self.lines.recv_timeout(Duration::from_secs(10)).expect("the model answers");
        line.strip_prefix("ok ").and_then(|t| t.parse().ok()).unwrap_or_else(|| panic!("{line}"))
    }

    /// Kills the servers (SIGKILL: the connections end as on a power cut of the device).
    pub fn kill(self) {
        drop(self);
    }
}

impl Drop for Devices {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Two free loopback ports.
pub fn free_ports() -> (u16, u16) {
    let a = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let b = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    (a.local_addr().unwrap().port(), b.local_addr().unwrap().port())
}
