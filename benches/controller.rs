//! The controller's costs: compute time per tick (in process, against the simulated world),
//! and, across processes in realtime mode, the joint-state-to-command latency and the ticks
//! without a timely command, idle and with both cores loaded, with and without real-time
//! scheduling. Writes the data of a plot like the paper's Fig. 11 (z_q and u over one sanding
//! run) to `target/controller_fig11.csv`. Prints Markdown tables.
//!
//! `cargo bench --bench controller` (full) or `cargo bench --bench controller -- --smoke`.

#[path = "common.rs"]
mod common;
#[path = "summary.rs"]
mod summary;

use common::{Proc, quantiles};

use std::io::Write;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use nalgebra::Point3;
use sandcell_controller::executor::{
    ContactSpec, Executor, ExecutorParams, Inputs, Kind, Segment, Waypoint,
};
use sandcell_ipc::msg::{CommandMode, DeviceOp, DeviceRequest, JointCommand};
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::{JOINT_COMMAND, JOINT_STATE, ROBOT_COMMAND, SENSOR_COMMAND};
use sandcell_ipc::testing::TestDomain;
use sandcell_planner::poses::{FaceTarget, sanding_pose};
use sandcell_sim::SimConfig;
use sandcell_sim::dynamics::State;
use sandcell_sim::object::Object;
use sandcell_sim::world::World;

/// One row of the Fig. 11 data: cell time from the start of the contact phase (s), z_q, u.
type Fig11Row = (f64, [f64; 4], [f64; 4]);

/// Sands the top face in process for `seconds`; the executor's compute time per tick (ns),
/// free motion and contact, and the Fig. 11 rows (t, z_q, u).
fn in_process(seconds: f64) -> (Vec<u64>, Vec<u64>, Vec<Fig11Row>) {
    let object =
        Object::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("objects/watch_box.toml"))
            .expect("watch box");
    let top = object.faces.iter().find(|f| f.name == "top").expect("top face").clone();
    let config = SimConfig::default();
    let geometry = config.geometry.clone();
    let target = FaceTarget { name: top.name.clone(), normal: top.normal, centroid: top.centroid };
    let contact = sanding_pose(&geometry, &target, object.coat_m, 0.0).expect("reachable");
    let mut standoff = contact;
    standoff[0] -= 0.01;
    let station = [0.0; 4];
    let mut world = World::new(config, object.clone());
    world.set_state(State { q: station.into(), qd: nalgebra::Vector4::zeros() });
    world.bias_sensor();
    world.release().expect("the emergency-stop chain is closed");
    let mut exec = Executor::new(&geometry, &ExecutorParams::default()).expect("executor");
    let limits = &geometry.limits;
    let path = |vias: &[[f64; 4]], velocity: &[f64; 4]| -> Vec<Waypoint> {
        sandcell_planner::trajectory::time_scale(vias, velocity, &limits.acceleration, 1e-3)
            .expect("limits")
            .iter()
            .map(|s| Waypoint { t_s: s.t_s, q: s.q, qd: s.qd, qdd: s.qdd })
            .collect()
    };
    let mut slow = limits.velocity;
    slow[0] = 0.01;
    let reference = Point3::from(top.centroid.coords + top.normal * object.coat_m);
    let segments = [
        Segment {
            id: 1,
            kind: Kind::Free,
            reference: Point3::origin(),
            waypoints: path(&[station, standoff, station, standoff], &limits.velocity),
            contact: None,
        },
        Segment {
            id: 2,
            kind: Kind::Approach,
            reference,
            waypoints: path(&[standoff, contact], &slow),
            contact: None,
        },
        Segment {
            id: 3,
            kind: Kind::Sand,
            reference,
            waypoints: Vec::new(),
            contact: Some(ContactSpec {
                force_n: -25.0,
                duration_s: seconds,
                feed: vec![(0.0, 0.0), (15.0, 0.5e-3), (30.0, 1.0e-3), (40.0, 1.2e-3)],
            }),
        },
    ];
    let (mut free, mut contact_ns, mut fig) = (Vec::new(), Vec::new(), Vec::new());
    for segment in segments {
        let sanding = segment.kind == Kind::Sand;
        exec.execute(segment).expect("accepted");
        let started_ns = world.cell_time_ns();
        loop {
            let state = world.joint_state();
            let wrench = world.wrench();
            let inputs = Inputs {
                cell_time_ns: state.stamp.cell_time_ns,
                q: state.q,
                qd: state.qd,
                braked: false,
                torque_off: false,
                watchdog: false,
                wrench: Some((wrench.force, wrench.torque, wrench.stamp.cell_time_ns)),
                sensor_fault: false,
            };
            let started = Instant::now();
            let (command, report) = exec.tick(&inputs, 1e-3);
            let ns = started.elapsed().as_nanos() as u64;
            let tau = command.torque.expect("no safe stop");
            if sanding {
                contact_ns.push(ns);
                fig.push(((state.stamp.cell_time_ns - started_ns) as f64 * 1e-9, command.z_q, tau));
            } else {
                free.push(ns);
            }
            world.apply_command(&JointCommand {
                tick: state.tick,
                tau,
                mode: CommandMode::Torque.code(),
                ..Default::default()
            });
            world.step();
            if report.is_some() {
                break;
            }
        }
    }
    (free, contact_ns, fig)
}

/// A directory of the benchmark's, removed when dropped (also when the benchmark panics).
struct TempDir(std::path::PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("sandcell-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        Self(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Sim and controller in realtime for `ticks`, the robot held still by the controller: the
/// latency from each joint state's publication to its command's (µs quantiles), and the
/// share of ticks whose command did not arrive before the next joint state.
fn across_processes(ticks: u64, rt: bool, load: bool) -> ((f64, f64, f64), f64) {
    let domain = TestDomain::new("ctlbench");
    let dir = TempDir::new("ctlbench");
    let sim_config = dir.0.join("sim.toml");
    std::fs::write(&sim_config, format!("clock = \"realtime\"\n[realtime]\nenabled = {rt}\n"))
        .expect("sim config");
    let spawn = |args: &[&str]| {
        let mut command = Command::new(env!("CARGO_BIN_EXE_sandcell"));
        command.args(args).stdout(Stdio::null()).stderr(Stdio::inherit());
        for (key, value) in domain.env() {
            command.env(key, value);
        }
        command.env("SANDCELL_LOG", "warn");
        Proc(command.spawn().expect("spawn"))
    };
    let loaders: Vec<Proc> = if load {
        (0..2)
            .map(|_| {
                Proc(Command::new("sh").args(["-c", "while :; do :; done"]).spawn().expect("load"))
            })
            .collect()
    } else {
        Vec::new()
    };
    let sim_arg = sim_config.to_string_lossy().into_owned();
    let max = (ticks + 3000).to_string();
    let _sim =
        spawn(&["service", "sim", "--config", &sim_arg, "--max-ticks", &max, "--machine-ready"]);
    let mut controller_args = vec!["service", "controller"];
    if !rt {
        controller_args.push("--no-realtime");
    }
    let _controller = spawn(&controller_args);
    let node = create_node("ctlbench", domain.domain()).expect("node");
    let states = JOINT_STATE.receiver(&node, 1024).expect("states");
    let commands = JOINT_COMMAND.receiver(&node, 1024).expect("commands");
    let device = |op: DeviceOp| DeviceRequest { request_id: 1, op: op.code(), arg: 0 };
    let sensor = SENSOR_COMMAND.client(&node).expect("sensor");
    sensor.call(device(DeviceOp::Bias), Duration::from_secs(20)).expect("bias");
    let robot = ROBOT_COMMAND.client(&node).expect("robot");
    robot.call(device(DeviceOp::Release), Duration::from_secs(20)).expect("release");
    // Let both settle, then measure.
    std::thread::sleep(Duration::from_millis(1000));
    while states.receive().expect("drain").is_some() {}
    while commands.receive().expect("drain").is_some() {}
    let mut published = std::collections::HashMap::new();
    let (mut latencies, mut late, mut seen) = (Vec::new(), 0u64, 0u64);
    let mut answered = std::collections::HashMap::new();
    let deadline = Instant::now() + Duration::from_secs(ticks / 1000 + 30);
    while seen < ticks && Instant::now() < deadline {
        while let Some(s) = states.receive().expect("state") {
            published.insert(s.payload().tick, s.payload().stamp.publish_mono_ns);
            seen += 1;
        }
        while let Some(c) = commands.receive().expect("command") {
            answered.insert(c.payload().tick, c.payload().stamp.publish_mono_ns);
        }
        states.wait(Duration::from_millis(5)).expect("wait");
    }
    std::thread::sleep(Duration::from_millis(20));
    while let Some(c) = commands.receive().expect("command") {
        answered.insert(c.payload().tick, c.payload().stamp.publish_mono_ns);
    }
    for (tick, sent) in &published {
        match answered.get(tick) {
            Some(&command) => {
                let latency = command.saturating_sub(*sent);
                latencies.push(latency);
                if latency > 1_000_000 {
                    late += 1;
                }
            }
            None => late += 1,
        }
    }
    drop(loaders);
    (quantiles(latencies), late as f64 / published.len().max(1) as f64)
}

fn main() {
    let smoke = std::env::args().any(|a| a == "--smoke");
    let seconds = if smoke { 2.0 } else { 45.0 };
    let command = if smoke {
        "cargo bench --bench controller -- --smoke"
    } else {
        "cargo bench --bench controller"
    };
    let (free, contact, fig) = in_process(seconds);
    println!("## Compute time per tick (executor and law, in process)\n");
    println!("| phase | ticks | p50 µs | p99 µs | max µs |");
    println!("|---|---:|---:|---:|---:|");
    for (label, ns) in [("free motion", free), ("contact (top face, 25 N)", contact)] {
        let n = ns.len();
        let (p50, p99, max) = quantiles(ns);
        println!("| {label} | {n} | {p50:.1} | {p99:.1} | {max:.1} |");
        summary::row(
            "control tick compute",
            &format!("{label}, {n} ticks: p50 / p99"),
            &format!("{p50:.1} µs / {p99:.1} µs"),
            command,
        );
    }
    let csv = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/controller_fig11.csv");
    if let Ok(mut file) = std::fs::File::create(&csv) {
        let _ = writeln!(file, "t_s,z_q_x,z_q_y,z_q_theta1,z_q_theta2,u_x,u_y,u_theta1,u_theta2");
        for (t, z, u) in &fig {
            let _ = writeln!(
                file,
                "{t:.3},{},{},{},{},{},{},{},{}",
                z[0], z[1], z[2], z[3], u[0], u[1], u[2], u[3]
            );
        }
        println!("\nFig. 11 data: {} rows in {}", fig.len(), csv.display());
    }
    let ticks = if smoke { 2_000 } else { 100_000 };
    println!("\n## Joint state → command across processes, realtime mode, {ticks} ticks\n");
    println!("| scheduling | load | p50 µs | p99 µs | max µs | ticks without a timely command |");
    println!("|---|---|---:|---:|---:|---:|");
    for (rt, load) in [(false, false), (false, true), (true, false), (true, true)] {
        let ((p50, p99, max), late) = across_processes(ticks, rt, load);
        summary::row(
            &format!(
                "control loop across processes, {}, {}",
                if rt { "SCHED_FIFO 50" } else { "normal scheduling" },
                if load { "both cores busy" } else { "idle" }
            ),
            &format!("{ticks} ticks: state → command p50 / p99; ticks without a timely command"),
            &format!("{p50:.1} µs / {p99:.1} µs; {:.3} %", 100.0 * late),
            command,
        );
        println!(
            "| {} | {} | {p50:.1} | {p99:.1} | {max:.1} | {:.3} % |",
            if rt { "SCHED_FIFO 50" } else { "normal" },
            if load { "both cores busy" } else { "idle" },
            100.0 * late
        );
    }
}
