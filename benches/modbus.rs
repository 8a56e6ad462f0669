//! The I/O module and the belt's converter over Modbus TCP, against pymodbus (PyPI) serving the
//! example maps of `cells/modbus.toml` on loopback (`tests/modbus/cell_devices.py`). Prints
//! Markdown tables.
//!
//! - One exchange's round trip (the driver's client: a read of the coupler's nine discrete
//!   inputs, of its four read-back coils, of the converter's registers) and a whole poll of
//!   each device as the driver runs it, p50/p99/max, idle and beside `stress-ng --cpu 2`.
//! - From an input's change at the server (the emergency-stop chain opened while the robot
//!   sands a face) to the cell state's safe stop, through the driver, the supervisor and the
//!   brake, in the quick cell on Modbus (lockstep); and from the server's death in contact to
//!   the safe stop.
//!
//! `cargo bench --bench modbus` or `cargo bench --bench modbus -- --smoke`. Needs python3 with
//! pip (pymodbus is installed into cargo's temporary folder).

#[path = "common.rs"]
mod common;
#[path = "../tests/common/modbus.rs"]
#[allow(dead_code)]
mod modbus;
#[path = "../tests/common/netns.rs"]
#[allow(dead_code)]
mod netns;
#[path = "summary.rs"]
mod summary;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{Proc, quantiles, stress_ng};
use modbus::{Devices, free_ports};
use sandcell_ipc::msg::{CellState, JobState};
use sandcell_ipc::port::Receiver;
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::CELL_STATE;
use sandcell_ipc::testing::TestDomain;
use sandcell_modbus::client::Client;
use sandcell_modbus::config::{BeltMap, IoMap};
use sandcell_modbus::device::{BeltDevice, IoDevice};

/// The example cell on free ports in a folder of the benchmark's own.
struct Cell {
    dir: PathBuf,
    config: String,
    io: IoMap,
    belt: BeltMap,
}

impl Cell {
    fn new() -> Self {
        let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
        let dir =
            std::env::temp_dir().join(format!("sandcell-modbus-bench-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let (io_port, belt_port) = free_ports();
        let text = std::fs::read_to_string(repo.join("cells/modbus.toml"))
            .unwrap()
            .replace("127.0.0.1:1502", &format!("127.0.0.1:{io_port}"))
            .replace("127.0.0.1:1503", &format!("127.0.0.1:{belt_port}"))
            .replace("\"../target/cell-modbus\"", &format!("{:?}", dir.join("state")))
            .replace("\"../objects/", &format!("\"{}/objects/", repo.display()))
            .replace("\"quick/", &format!("\"{}/cells/quick/", repo.display()));
        let config = dir.join("cell.toml");
        std::fs::write(&config, &text).unwrap();
        let table: toml::Table = toml::from_str(&text).unwrap();
        let devices = table["devices"].as_table().unwrap();
        let map = |device: &str| toml::to_string(&devices[device]["modbus"]).unwrap();
        let io = IoMap::parse(&map("io"), "devices.io.modbus").unwrap();
        let belt = BeltMap::parse(&map("belt"), "devices.belt.modbus").unwrap();
        Self { dir, config: config.display().to_string(), io, belt }
    }
}

impl Drop for Cell {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// `n` timed runs of `exchange`, ns each (a failed one stops the benchmark: the server is ours).
fn timed(n: usize, mut exchange: impl FnMut() -> Result<(), String>) -> Vec<u64> {
    (0..n)
        .map(|_| {
            let start = Instant::now();
            exchange().unwrap_or_else(|e| panic!("exchange failed: {e}"));
            start.elapsed().as_nanos() as u64
        })
        .collect()
}

fn round_trips(cell: &Cell, n: usize, loaded: bool, command: &str) {
    let mut io = Client::new(cell.io.endpoint());
    let mut belt = Client::new(cell.belt.endpoint());
    let mut io_device = IoDevice::new(cell.io.clone());
    let mut belt_device = BeltDevice::new(cell.belt.clone());
    let load = if loaded { "beside stress-ng --cpu 2" } else { "idle" };
    let rows: [(&str, Vec<u64>); 5] = [
        (
            "read 9 discrete inputs",
            timed(n, || io.read_discrete_inputs(0, 9).map(drop).map_err(|e| e.to_string())),
        ),
        (
            "read 4 coils (read-back)",
            timed(n, || io.read_coils(512, 4).map(drop).map_err(|e| e.to_string())),
        ),
        (
            "read the converter's status word and frequency (50-51)",
            timed(n, || belt.read_holding(50, 2).map(drop).map_err(|e| e.to_string())),
        ),
        (
            "I/O module poll (inputs and outputs)",
            timed(n, || match io_device.poll() {
                _ if io_device.health.up() && !io_device.health.lost() => Ok(()),
                _ => Err(io_device.health.fault("the I/O module", "bench").unwrap_or_default()),
            }),
        ),
        (
            "converter poll (every register)",
            timed(n, || match belt_device.poll() {
                _ if belt_device.health.up() && !belt_device.health.lost() => Ok(()),
                _ => Err(belt_device.health.fault("the converter", "bench").unwrap_or_default()),
            }),
        ),
    ];
    for (what, ns) in rows {
        let (p50, p99, max) = quantiles(ns);
        println!("| {what} | {load} | {n} | {p50:.0} | {p99:.0} | {max:.0} |");
        if what.starts_with("I/O module poll") {
            summary::row(
                "Modbus",
                &format!("I/O module poll round trip vs pymodbus, p50 / p99 ({load})"),
                &format!("{p50:.0} / {p99:.0} µs"),
                command,
            );
        }
    }
}

/// `sandcell ARGS…` in `domain`, its output discarded.
fn sandcell(domain: &TestDomain, args: &[&str]) -> Proc {
    let mut command = Command::new(env!("CARGO_BIN_EXE_sandcell"));
    command.args(args).stdin(Stdio::null()).stdout(Stdio::null()).stderr(Stdio::null());
    Proc(command.env("SANDCELL_LOG", "warn").envs(domain.env()).spawn().expect("sandcell"))
}

/// `sandcell cell ARGS… --config CONFIG`, waited for.
fn cell_command(domain: &TestDomain, config: &str, args: &[&str]) -> bool {
    let mut command = Command::new(env!("CARGO_BIN_EXE_sandcell"));
    command.arg("cell").args(args).args(["--config", config]).envs(domain.env());
    command.stdout(Stdio::null()).stderr(Stdio::null());
    command.status().is_ok_and(|s| s.success())
}

/// The first cell state for which `done` holds, within `timeout`.
fn state_until(
    states: &Receiver<CellState>,
    timeout: Duration,
    done: impl Fn(&CellState) -> bool,
) -> Option<CellState> {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        while let Some(sample) = states.receive().expect("cell state") {
            if done(sample.payload()) {
                return Some(*sample.payload());
            }
        }
        let _ = states.wait(Duration::from_millis(5));
    }
    None
}

/// The emergency-stop chain opened at the server while the robot sands: to the safe stop; then
/// released, reset and resumed. `stops` times; then the server killed in contact once.
fn input_to_safe_stop(cell: &Cell, stops: usize, command: &str) {
    let domain = TestDomain::new("mbbench");
    let mut devices = Devices::start(&cell.config);
    let node = create_node("modbus-bench", domain.domain()).expect("node");
    let states = CELL_STATE.receiver(&node, 64).expect("cell state");
    let _supervisor = sandcell(&domain, &["run", "--config", &cell.config]);
    let sanding = |s: &CellState| s.state() == Some(JobState::Sanding);
    let stopped = |s: &CellState| s.state() == Some(JobState::SafeStop);
    let mut estop = Vec::new();
    for _ in 0..stops {
        if state_until(&states, Duration::from_secs(120), sanding).is_none() {
            println!("the cell did not reach a contact within 120 s: no figure");
            return;
        }
        let opened = devices.send("hold estop_closed 0");
        let Some(stop) = state_until(&states, Duration::from_secs(10), stopped) else {
            println!("no safe stop within 10 s of the chain opening: no figure");
            return;
        };
        estop.push(stop.stamp.publish_mono_ns.saturating_sub(opened));
        devices.send("release estop_closed");
        let reset = Instant::now() + Duration::from_secs(10);
        while !cell_command(&domain, &cell.config, &["reset"]) && Instant::now() < reset {
            std::thread::sleep(Duration::from_millis(20));
        }
        cell_command(&domain, &cell.config, &["resume"]);
    }
    let (p50, _, max) = quantiles(estop.clone());
    println!(
        "| emergency-stop chain opened in contact → cell state safe stop | {} | {p50:.0} | {max:.0} |",
        estop.len()
    );
    summary::row(
        "Modbus",
        "input change at the device → safe stop (e-stop chain in contact), p50",
        &format!("{:.1} ms", p50 / 1000.0),
        command,
    );
    // The server's death in contact.
    if state_until(&states, Duration::from_secs(120), sanding).is_some() {
        let killed = sandcell_ipc::runtime::mono_now_ns();
        devices.kill();
        if let Some(stop) = state_until(&states, Duration::from_secs(10), stopped) {
            let ms = stop.stamp.publish_mono_ns.saturating_sub(killed) as f64 / 1e6;
            println!(
                "| server killed in contact → cell state safe stop | 1 | {:.0} | - |",
                ms * 1e3
            );
            summary::row(
                "Modbus",
                "server killed in contact → safe stop (3 missed polls of 10 ms)",
                &format!("{ms:.1} ms"),
                command,
            );
        }
    }
    cell_command(&domain, &cell.config, &["abort"]);
}

fn main() {
    let smoke = std::env::args().any(|a| a == "--smoke");
    let command =
        if smoke { "cargo bench --bench modbus -- --smoke" } else { "cargo bench --bench modbus" };
    let (n, stops) = if smoke { (200, 1) } else { (10_000, 5) };
    let cell = Cell::new();
    {
        let _devices = Devices::start(&cell.config);
        println!(
            "| exchange vs pymodbus on loopback | load | exchanges | p50 µs | p99 µs | max µs |"
        );
        println!("|---|---|---:|---:|---:|---:|");
        round_trips(&cell, n, false, command);
        if let Some(load) = stress_ng() {
            round_trips(&cell, n / 4, true, command);
            drop(load);
        }
    }
    println!();
    println!("| what | stops | p50 µs | max µs |");
    println!("|---|---:|---:|---:|");
    input_to_safe_stop(&cell, stops, command);
}
