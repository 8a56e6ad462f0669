//! The simulator and the controller in realtime on a host that stalls them: a stall of both
//! (the host stopped the machine) slips cell time instead of running the drives blind, and the
//! controller judges a joint state's silence only over time it was running to hear it. The
//! stall is made with SIGSTOP/SIGCONT of both processes.

mod common;

use std::time::{Duration, Instant};

use common::{Proc, spawn, stop};
use sandcell_ipc::msg::{DeviceOp, DeviceRequest, Heartbeat, drive_flags, safety_flags};
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::{
    CONTROLLER_STATUS, HEARTBEAT, JOINT_STATE, ROBOT_COMMAND, SENSOR_COMMAND,
};
use sandcell_ipc::testing::TestDomain;

/// What the streams showed around one stall.
#[derive(Debug)]
struct Seen {
    /// The simulator's newest heartbeat after the stall.
    sim: Heartbeat,
    /// Joint-state ticks missing from the stream (a gap in the drive's tick counter).
    tick_gaps: u64,
    /// A joint state said the drives' watchdog tripped.
    watchdog: bool,
    /// The controller's status showed a safe stop, with its flags.
    stopped: u32,
}

fn signal(process: &Proc, signal: libc::c_int) {
    // SAFETY: plain syscall on a child this test started.
    assert_eq!(unsafe { libc::kill(process.pid() as libc::pid_t, signal) }, 0);
}

/// A realtime simulator (with `extra` arguments) and controller holding the released robot;
/// both stopped for `stall`, then let go; what the streams showed over the next 300 ms.
fn stall_both(tag: &str, extra: &[&str], stall: Duration) -> Seen {
    let domain = TestDomain::new(tag);
    let mut args = vec!["service", "sim", "--clock", "realtime", "--machine-ready"];
    args.extend(extra);
    let mut sim = spawn(&domain, "sim", &args);
    let mut controller =
        spawn(&domain, "controller", &["service", "controller", "--clock", "realtime"]);
    let seen = watch_a_stall(&domain, &sim, &controller, stall);
    stop(&mut controller);
    stop(&mut sim);
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
    seen
}

/// The robot released and held, both processes stopped for `stall`, then what the streams
/// showed.
fn watch_a_stall(domain: &TestDomain, sim: &Proc, controller: &Proc, stall: Duration) -> Seen {
    let node = create_node("test-realtime", domain.domain()).unwrap();
    let states = JOINT_STATE.receiver(&node, 4096).unwrap();
    let status = CONTROLLER_STATUS.receiver(&node, 4096).unwrap();
    let beats = HEARTBEAT.receiver(&node, 1024).unwrap();
    let device =
        |op: DeviceOp| DeviceRequest { request_id: op.code() as u64, op: op.code(), arg: 0 };
    let sensor = SENSOR_COMMAND.client(&node).unwrap();
    assert!(sensor.call(device(DeviceOp::Bias), Duration::from_secs(20)).unwrap().status.is_ok());
    let robot = ROBOT_COMMAND.client(&node).unwrap();
    assert!(robot.call(device(DeviceOp::Release), Duration::from_secs(20)).unwrap().status.is_ok());
    // The controller answers the drives: its status flows and the drives are not braked.
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let holding = status.latest().unwrap().is_some()
            && states.latest().unwrap().is_some_and(|s| s.drive_flags & drive_flags::BRAKED == 0);
        if holding {
            break;
        }
        assert!(Instant::now() < deadline, "the controller does not hold the released robot");
        states.wait(Duration::from_millis(20)).unwrap();
    }
    while states.receive().unwrap().is_some() {}
    while status.receive().unwrap().is_some() {}
    let slips_before = newest_sim_beat(&beats, sim.pid(), |_| true).slips;
    signal(controller, libc::SIGSTOP);
    signal(sim, libc::SIGSTOP);
    std::thread::sleep(stall);
    signal(sim, libc::SIGCONT);
    signal(controller, libc::SIGCONT);
    let (mut last_tick, mut tick_gaps, mut watchdog, mut stopped) =
        (None::<u64>, 0u64, false, 0u32);
    let until = Instant::now() + Duration::from_millis(300);
    while Instant::now() < until {
        while let Some(sample) = states.receive().unwrap() {
            let state = *sample.payload();
            if let Some(last) = last_tick {
                tick_gaps += (state.tick - last).saturating_sub(1);
            }
            last_tick = Some(state.tick);
            watchdog |= state.drive_flags & drive_flags::WATCHDOG_TRIPPED != 0;
        }
        while let Some(sample) = status.receive().unwrap() {
            stopped |= sample.payload().safety_flags;
        }
        states.wait(Duration::from_millis(5)).unwrap();
    }
    let sim_beat = newest_sim_beat(&beats, sim.pid(), |b| b.slips >= slips_before);
    Seen { sim: sim_beat, tick_gaps, watchdog, stopped }
}

/// The simulator's next heartbeat that `accept` takes (a heartbeat comes every 100 ms).
fn newest_sim_beat(
    beats: &sandcell_ipc::port::Receiver<Heartbeat>,
    pid: u32,
    accept: impl Fn(&Heartbeat) -> bool,
) -> Heartbeat {
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let mut newest = None;
        while let Some(sample) = beats.receive().unwrap() {
            if sample.payload().pid == pid {
                newest = Some(*sample.payload());
            }
        }
        if let Some(beat) = newest.filter(|b| accept(b)) {
            return beat;
        }
        assert!(Instant::now() < deadline, "no heartbeat of the simulator");
        beats.wait(Duration::from_millis(50)).unwrap();
    }
}

#[test]
fn a_stall_of_the_whole_cell_slips_cell_time_and_the_drives_and_the_controller_go_on() {
    let seen = stall_both("slip", &[], Duration::from_millis(30));
    println!("{seen:?}");
    assert!(seen.sim.slips >= 1, "no slip: {seen:?}");
    assert!(
        seen.sim.slipped_ns >= 20_000_000,
        "slipped {:.1} ms over a 30 ms stall",
        seen.sim.slipped_ns as f64 * 1e-6
    );
    assert!(seen.sim.max_late_ns >= 20_000_000, "{seen:?}");
    assert_eq!(seen.tick_gaps, 0, "the drive's ticks follow each other: {seen:?}");
    assert!(!seen.watchdog, "the drives' watchdog tripped over the host's stall: {seen:?}");
    assert_eq!(
        seen.stopped & safety_flags::STALE_JOINT_STATE,
        0,
        "the controller took its own stall for a silent drive: {}",
        safety_flags::describe(seen.stopped)
    );
}

#[test]
fn without_slipping_the_same_stall_runs_the_drives_blind_into_their_watchdog() {
    let seen = stall_both("noslip", &["--no-slip"], Duration::from_millis(30));
    println!("{seen:?}");
    assert_eq!(seen.sim.slips, 0, "{seen:?}");
    assert!(seen.watchdog, "the missed ticks were stepped without commands: {seen:?}");
}
