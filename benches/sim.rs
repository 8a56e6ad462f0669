//! The simulator's costs: one 1 kHz tick (dynamics, contact and wear), one capture at each
//! scanner profile, and the lockstep speed-up over real time with a stand-in controller in
//! another process. Prints Markdown tables.
//!
//! `cargo bench --bench sim` (full) or `cargo bench --bench sim -- --smoke`.

#[path = "common.rs"]
mod common;
#[path = "summary.rs"]
mod summary;

use common::quantiles;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use nalgebra::Vector4;
use sandcell_ipc::msg::{CommandMode, JointCommand};
use sandcell_ipc::testing::TestDomain;
use sandcell_sim::SimConfig;
use sandcell_sim::dynamics::State;
use sandcell_sim::object::Object;
use sandcell_sim::scanner::Profile;
use sandcell_sim::world::World;

fn object() -> Object {
    Object::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("objects/watch_box.toml"))
        .expect("watch box")
}

/// Per-tick cost of `ticks` steps, µs (p50, p99, max).
fn tick_cost(in_contact: bool, ticks: usize) -> (f64, f64, f64) {
    let mut world = World::new(SimConfig::default(), object());
    let config = world.config().clone();
    let mut q = [0.3, 0.0, core::f64::consts::FRAC_PI_2, 0.0];
    if in_contact {
        // The top face turned to the belt, pressed by about 1.25 mm (25 N).
        let top = world.object().faces.iter().position(|f| f.name == "top").unwrap();
        let x = world.face_centroid_world(top, &q).x;
        q[0] += config.geometry.belt.x_m + 1.25e-3 + world.object().coat_m - x;
    }
    world.set_state(State { q: Vector4::from(q), qd: Vector4::zeros() });
    world.release().expect("the emergency-stop chain is closed");
    let gravity = config.robot.gravity(&Vector4::from(q));
    let push = if in_contact { 25.0 } else { 0.0 };
    let mut times = Vec::with_capacity(ticks);
    for tick in 0..ticks {
        let command = JointCommand {
            tick: tick as u64,
            tau: [push, 0.0, gravity[2], 0.0],
            mode: CommandMode::Torque.code(),
            ..Default::default()
        };
        let started = Instant::now();
        world.apply_command(&command);
        world.step();
        let _ = world.joint_state();
        let _ = world.wrench();
        times.push(started.elapsed().as_nanos() as u64);
    }
    if in_contact {
        assert!(world.contact().normal_force_n > 1.0, "the bench lost contact");
    }
    quantiles(times)
}

fn capture_cost(profile: Profile, repeats: usize) -> (f64, usize) {
    let mut config = SimConfig::default();
    config.scanner.profile = profile;
    let world = World::new(config, object());
    let mut best = f64::MAX;
    let mut points = 0;
    for capture in 0..repeats {
        let started = Instant::now();
        let (cloud, _) = world.capture(capture as u64);
        best = best.min(started.elapsed().as_secs_f64() * 1000.0);
        points = cloud.len();
    }
    (best, points)
}

fn lockstep_speedup(ticks: u64) -> (f64, f64) {
    let domain = TestDomain::new("simbench");
    let spawn = |args: &[&str]| {
        let mut command = Command::new(env!("CARGO_BIN_EXE_sandcell"));
        command.args(args).stdout(Stdio::null()).stderr(Stdio::inherit());
        for (key, value) in domain.env() {
            command.env(key, value);
        }
        command.env("SANDCELL_LOG", "warn");
        command.spawn().expect("spawn")
    };
    let ticks_arg = ticks.to_string();
    let mut hold = spawn(&["probe", "hold", "--lockstep", "--ticks", &ticks_arg]);
    std::thread::sleep(Duration::from_millis(300));
    let started = Instant::now();
    let status = spawn(&["service", "sim", "--clock", "lockstep", "--max-ticks", &ticks_arg])
        .wait()
        .expect("sim");
    let wall = started.elapsed().as_secs_f64();
    assert!(status.success(), "sim failed");
    assert!(hold.wait().expect("hold").success(), "hold failed");
    (wall, ticks as f64 / 1000.0 / wall)
}

fn main() {
    let smoke = std::env::args().any(|a| a == "--smoke");
    let ticks = if smoke { 2_000 } else { 100_000 };
    let command =
        if smoke { "cargo bench --bench sim -- --smoke" } else { "cargo bench --bench sim" };
    println!("| tick | ticks | p50 µs | p99 µs | max µs |");
    println!("|---|---:|---:|---:|---:|");
    for (label, contact) in [("free motion", false), ("in contact, top face at 25 N", true)] {
        let (p50, p99, max) = tick_cost(contact, ticks);
        println!("| {label} | {ticks} | {p50:.1} | {p99:.1} | {max:.1} |");
        summary::row(
            "simulator tick",
            &format!("{label}, {ticks} ticks: p50 / p99"),
            &format!("{p50:.1} µs / {p99:.1} µs"),
            command,
        );
    }
    println!();
    println!("| capture | points | best of {} ms |", if smoke { 1 } else { 5 });
    println!("|---|---:|---:|");
    for (label, profile) in [("640 × 480", Profile::Standard), ("1920 × 1200", Profile::Fine)] {
        let (ms, points) = capture_cost(profile, if smoke { 1 } else { 5 });
        println!("| {label} | {points} | {ms:.0} |");
    }
    println!();
    let lockstep_ticks = if smoke { 2_000 } else { 30_000 };
    let (wall, speedup) = lockstep_speedup(lockstep_ticks);
    println!("| lockstep run | cell time s | wall time s | speed-up over real time |");
    println!("|---|---:|---:|---:|");
    println!(
        "| simulator + PD hold process | {:.1} | {wall:.2} | {speedup:.1}× |",
        lockstep_ticks as f64 / 1000.0
    );
    summary::row(
        "simulator, lockstep",
        "speed-up over real time (simulator + PD hold process)",
        &format!("{speedup:.1}×"),
        command,
    );
}
