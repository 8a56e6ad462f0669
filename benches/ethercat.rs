//! The robot over EtherCAT, measured against the simulator's emulated drives
//! (`sandcell service sim --ethercat`) on a veth pair in a network namespace of the
//! benchmark's own. Prints Markdown tables.
//!
//! - The process-data round trip of the driver's bus (ethercrab with its own frame thread),
//!   one exchange per 1 ms cycle on absolute deadlines, as the driver's loop runs it: with and
//!   without real-time priority, idle and beside `stress-ng --cpu 2`; p50/p99/max, the cycles
//!   that began late (a wake-up more than a period late) and the frames lost.
//! - A joint command to the joint state it gives, through the driver's process and the
//!   emulated drives, against the simulator's own robot over iceoryx2, in the same run: in
//!   lockstep from a command's publication to the next state's arrival (one plant tick in
//!   between); in realtime a state's age when the controller has it (its cycle's deadline to
//!   its arrival).
//!
//! `cargo bench --bench ethercat` (100,000 cycles per round-trip row) or
//! `cargo bench --bench ethercat -- --smoke`. Needs root (a network namespace, raw sockets);
//! elsewhere it says so and measures nothing.

#[path = "common.rs"]
mod common;
#[path = "../tests/common/netns.rs"]
#[allow(dead_code)]
mod netns;
#[path = "summary.rs"]
mod summary;

use std::process::Stdio;
use std::time::{Duration, Instant};

use common::{Proc, quantiles, stress_ng};
use netns::{Namespace, enter, root_user};
use sandcell_ethercat::driver::EthercatConfig;
use sandcell_ethercat::driver::axis::Outputs;
use sandcell_ethercat::driver::bus::Bus;
use sandcell_ipc::msg::{CommandMode, DriveStatus, JointCommand, ServiceState};
use sandcell_ipc::runtime::{
    RealtimeConfig, Ticker, create_node, enable_realtime, mono_now_ns, normal_scheduling,
};
use sandcell_ipc::services::{HEARTBEAT, JOINT_COMMAND, JOINT_STATE, ROBOT_STATUS};
use sandcell_ipc::testing::TestDomain;

/// One round-trip run's figures.
struct RoundTrip {
    /// Exchange round trips, ns.
    ns: Vec<u64>,
    /// Cycles that began more than a period late.
    late: u64,
    /// Frames that did not come back.
    lost: u64,
}

/// `cycles` exchanges at 1 kHz from a thread in `ns`, at real-time priority or not.
fn round_trip(ns: &Namespace, cycles: u64, realtime: bool) -> RoundTrip {
    let config = EthercatConfig { interface: ns.main_end.clone(), ..EthercatConfig::default() };
    std::thread::scope(|scope| {
        scope
            .spawn(|| {
                enter(&ns.name);
                // Before the bus: its frame thread inherits the scheduling.
                if realtime {
                    let status = enable_realtime(&RealtimeConfig::default());
                    assert!(status.fifo_priority.is_some(), "SCHED_FIFO: {:?}", status.problems);
                } else {
                    normal_scheduling().expect("normal scheduling");
                }
                let mut bus = Bus::start(&config).expect("the emulated drives in OP");
                let outputs = vec![Outputs::default(); config.axes.len()];
                let mut run =
                    RoundTrip { ns: Vec::with_capacity(cycles as usize), late: 0, lost: 0 };
                let mut ticker = Ticker::new(config.cycle_us * 1000);
                for _ in 0..cycles {
                    run.late += ticker.wait().missed;
                    let started = mono_now_ns();
                    match bus.exchange(&outputs) {
                        Ok(_) => run.ns.push(mono_now_ns() - started),
                        Err(_) => run.lost += 1,
                    }
                }
                run
            })
            .join()
            .expect("the round-trip thread")
    })
}

/// `sandcell` with `args` in `ns`, in `domain`, its errors on ours.
fn sandcell(ns: &Namespace, domain: &TestDomain, args: &[&str]) -> Proc {
    let mut command = ns.command(env!("CARGO_BIN_EXE_sandcell"));
    command.args(args).stdin(Stdio::null()).stdout(Stdio::null()).stderr(Stdio::inherit());
    command.env("SANDCELL_LOG", "warn").envs(domain.env());
    Proc(command.spawn().expect("sandcell"))
}

/// Waits until the process `pid` of `domain` beats ready.
fn wait_ready(domain: &TestDomain, pid: u32) {
    let node = create_node("ecbench-ready", domain.domain()).expect("node");
    let beats = HEARTBEAT.receiver(&node, 64).expect("heartbeats");
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        while let Some(beat) = beats.receive().expect("heartbeat") {
            let beat = beat.payload();
            if beat.pid == pid && beat.state() == Some(ServiceState::Ready) {
                return;
            }
        }
        assert!(Instant::now() < deadline, "process {pid} not ready within 30 s");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Which robot the controller of [`through`] drives.
#[derive(Clone, Copy, PartialEq)]
enum Robot {
    /// The simulator's own, over iceoryx2.
    Iceoryx2,
    /// The driver's process and the emulated drives.
    Ethercat,
}

impl Robot {
    fn name(self) -> &'static str {
        match self {
            Self::Iceoryx2 => "simulator over iceoryx2",
            Self::Ethercat => "driver + emulated drives over EtherCAT",
        }
    }
}

/// A controller of the benchmark answering every joint state of `robot` with a brake-mode
/// command (the robot stays on its brakes; every cycle's exchange and state run all the same)
/// for `samples` states after a warm-up: in lockstep each command's publication to the next
/// state's arrival, in realtime each state's age at arrival (ns); with EtherCAT, the driver's
/// newest status.
fn through(
    ns: &Namespace,
    robot: Robot,
    clock: &str,
    samples: usize,
) -> (Vec<u64>, Option<DriveStatus>) {
    const WARM_UP: usize = 500;
    let domain = TestDomain::new(&format!("ecb{}", &clock[..2]));
    let mut processes = Vec::new();
    match robot {
        Robot::Iceoryx2 => {
            processes.push(sandcell(ns, &domain, &["service", "sim", "--clock", clock]))
        }
        Robot::Ethercat => {
            let sim = sandcell(
                ns,
                &domain,
                &["service", "sim", "--clock", clock, "--ethercat", &ns.drive_end],
            );
            wait_ready(&domain, sim.0.id());
            processes.push(sim);
            let interface = ns.main_end.as_str();
            processes.push(sandcell(
                ns,
                &domain,
                &["service", "ethercat", "--clock", clock, "--interface", interface],
            ));
        }
    }
    let node = create_node("ecbench-controller", domain.domain()).expect("node");
    let states = JOINT_STATE.receiver(&node, 16).expect("states");
    let statuses = ROBOT_STATUS.receiver(&node, 16).expect("statuses");
    let mut commands = JOINT_COMMAND.sender(&node).expect("commands");
    let lockstep = clock == "lockstep";
    let (mut sent, mut measured, mut seen) = (None::<(u64, u64)>, Vec::with_capacity(samples), 0);
    let deadline = Instant::now() + Duration::from_secs(60 + samples as u64 / 500);
    while measured.len() < samples {
        assert!(
            Instant::now() < deadline,
            "{}: {} of {samples} states",
            robot.name(),
            measured.len()
        );
        let Some(sample) = states.receive().expect("state") else {
            states.wait(Duration::from_millis(10)).expect("wait");
            continue;
        };
        let arrived = mono_now_ns();
        let state = *sample.payload();
        seen += 1;
        if seen > WARM_UP {
            if lockstep {
                if let Some((tick, at)) = sent
                    && state.tick == tick + 1
                {
                    measured.push(arrived - at);
                }
            } else {
                measured.push(arrived.saturating_sub(state.stamp.cell_time_ns));
            }
        }
        let command = JointCommand {
            tick: state.tick,
            mode: CommandMode::Brake.code(),
            ..JointCommand::default()
        };
        commands.send(command).expect("command");
        sent = Some((state.tick, mono_now_ns()));
    }
    let status = statuses.latest().expect("status");
    drop((states, statuses, commands, node));
    // The driver before the drives it drives.
    while let Some(process) = processes.pop() {
        drop(process);
    }
    assert!(domain.domain().leftovers().is_empty(), "{:?}", domain.domain().leftovers());
    (measured, status)
}

fn main() {
    let smoke = std::env::args().any(|a| a == "--smoke");
    let command = if smoke {
        "cargo bench --bench ethercat -- --smoke"
    } else {
        "cargo bench --bench ethercat"
    };
    if !root_user() {
        println!("not root: no network namespace of the benchmark's own, nothing measured");
        return;
    }
    let (cycles, loaded_cycles, samples) =
        if smoke { (2_000, 1_000, 1_000) } else { (100_000, 20_000, 20_000) };

    let ns = Namespace::new("ecbench");
    let domain = TestDomain::new("ecbrt");
    let drives = sandcell(
        &ns,
        &domain,
        &["service", "sim", "--clock", "realtime", "--ethercat", &ns.drive_end],
    );
    wait_ready(&domain, drives.0.id());
    println!(
        "| process-data round trip, 1 kHz | cycles | p50 µs | p99 µs | max µs | late cycles | lost frames |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|");
    for (label, realtime, loaded) in [
        ("SCHED_FIFO 50, idle", true, false),
        ("normal scheduling, idle", false, false),
        ("SCHED_FIFO 50, beside stress-ng --cpu 2", true, true),
        ("normal scheduling, beside stress-ng --cpu 2", false, true),
    ] {
        let load = if loaded { stress_ng() } else { None };
        if loaded && load.is_none() {
            continue;
        }
        let n = if loaded { loaded_cycles } else { cycles };
        let run = round_trip(&ns, n, realtime);
        drop(load);
        let (p50, p99, max) = quantiles(run.ns);
        println!(
            "| {label} | {n} | {p50:.0} | {p99:.0} | {max:.0} | {} | {} |",
            run.late, run.lost
        );
        summary::row(
            "EtherCAT round trip (veth, emulated drives)",
            &format!("{label}, {n} cycles: p50 / p99 / max; late cycles, lost frames"),
            &format!("{p50:.0} / {p99:.0} / {max:.0} µs; {} late, {} lost", run.late, run.lost),
            command,
        );
    }
    drop(drives);

    println!();
    println!(
        "| joint command → joint state | clock | samples | p50 µs | p99 µs | max µs | driver: late cycles, lost frames |"
    );
    println!("|---|---|---:|---:|---:|---:|---|");
    for clock in ["lockstep", "realtime"] {
        for robot in [Robot::Iceoryx2, Robot::Ethercat] {
            let (measured, status) = through(&ns, robot, clock, samples);
            let (p50, p99, max) = quantiles(measured);
            let driver = status.map_or("–".to_owned(), |s| {
                format!("{} of {} cycles late, {} lost", s.late_cycles, s.cycles, s.lost_frames)
            });
            let what = if clock == "lockstep" {
                "a command's publication → the next state's arrival"
            } else {
                "a state's age at the controller (its cycle's deadline → arrival)"
            };
            println!(
                "| {} | {clock} | {samples} | {p50:.0} | {p99:.0} | {max:.0} | {driver} |",
                robot.name()
            );
            summary::row(
                "robot: joint command → joint state",
                &format!("{clock}, {}: {what}, p50 / p99", robot.name()),
                &format!("{p50:.0} µs / {p99:.0} µs"),
                command,
            );
        }
    }
    assert!(domain.domain().leftovers().is_empty(), "{:?}", domain.domain().leftovers());
}
