//! The robot as EtherCAT drives, checked against a MainDevice no one here wrote: SOEM,
//! through the `pysoem` package from PyPI (installed by the test into a temporary folder).
//! Each test makes a network namespace of its own with a veth pair inside and runs everything
//! there; nothing outside the namespace is touched.
//!
//! - The emulated drives alone (in a thread of the test): SOEM scans the segment, finds four
//!   drives with their identity, reads their SII and their PDO mapping over CoE, finds
//!   distributed clocks, maps the process data, brings them to OP, walks a drive's CiA 402
//!   state machine to operation enabled and sees its joint move under a commanded torque.
//! - The simulator serving its robot as EtherCAT drives (`sandcell service sim --ethercat`):
//!   in lockstep the same start-up, and a torque step on x whose every sample is the position
//!   the simulator's own world predicts for the same commands; in realtime the joint moving
//!   in wall time, and a MainDevice that falls silent tripping the drives' watchdog (SAFE-OP
//!   with 0x001B, the drive faulted with 0x8130) and recovering them.
//! - The cell's driver (`sandcell_ethercat::driver`) against the emulated drives: the scan,
//!   a wrong identity, a missing SubDevice and a missing interface refused with what is wrong,
//!   a faulted drive walked to operation enabled, a torque step.
//! - The driver's process (`sandcell service ethercat`) driving the simulator's drives in
//!   lockstep: released, a torque step on x moves it as the simulator's own robot over
//!   iceoryx2 moves for the same commands, within an encoder count, and every state carries
//!   the simulator's cell time.
//! - The driver's process and the simulator's drives in realtime: the drives' cable cut for
//!   50 ms stops them at the first lost frame, every lost frame counted, the drives' watchdog
//!   cuts their torque, and the supervisor's release brings them back to operation enabled.
//! - The quick batch with the robot on EtherCAT in lockstep, through a cut cable and a drive
//!   fault.
//!
//! Needs root (namespaces, raw sockets), as CI has; elsewhere it says so and passes.

mod common;

use std::process::Stdio;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::TempFolder;
use common::netns::{Namespace, enter, pip_install, root_user};
use sandcell_ethercat::al::AlState;
use sandcell_ethercat::cia402::AxisScale;
use sandcell_ethercat::emulator::sii::Identity;
use sandcell_ethercat::emulator::{Drive, DriveSpec, Segment};
use sandcell_ethercat::link::RawLink;
use sandcell_ipc::msg::{
    CommandMode, DeviceOp, DeviceRequest, DriveStatus, JointCommand, ServiceState,
};
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::{
    HEARTBEAT, JOINT_COMMAND, JOINT_STATE, ROBOT_COMMAND, ROBOT_STATUS, WRENCH,
};
use sandcell_ipc::testing::TestDomain;
use sandcell_sim::config::SimConfig;
use sandcell_sim::drives::DriveCoupling;
use sandcell_sim::object::Object;
use sandcell_sim::world::World;

/// One test at a time: each runs a segment and a MainDevice flat out (and the realtime one a
/// simulator at real-time priority).
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

const VENDOR: u32 = 0x0000_0AB5;
const PRODUCT: u32 = 0x5343_0402;

fn specs() -> Vec<DriveSpec> {
    (0..4)
        .map(|i| DriveSpec {
            identity: Identity { vendor: VENDOR, product: PRODUCT, revision: 3, serial: 100 + i },
            alias: 0,
            name: "sandcell servo drive".to_owned(),
            scale: AxisScale {
                counts_per_unit: 1e6,
                rated_torque_nm: 1.0,
                effort_per_motor_torque: 10.0,
            },
            max_torque_per_mille: 3000,
        })
        .collect()
}

const EMULATOR_SCRIPT: &str = r#"
import json, sys, time
import pysoem

m = pysoem.Master()
m.open(sys.argv[1])
out = {"found": m.config_init()}
out["slaves"] = [
    {"man": s.man, "id": s.id, "rev": s.rev, "name": s.name,
     "identity": int.from_bytes(s.sdo_read(0x1018, 2), "little"),
     "rx": s.sdo_read(0x1C12, 1).hex(), "rx_entries": s.sdo_read(0x1600, 0)[0]}
    for s in m.slaves]
out["dc"] = m.config_dc()
out["iomap"] = m.config_map()
out["safeop"] = m.state_check(pysoem.SAFEOP_STATE, 2_000_000)
m.state = pysoem.OP_STATE
m.send_processdata()
m.receive_processdata(2000)
m.write_state()
deadline = time.time() + 5
while time.time() < deadline:
    m.send_processdata()
    m.receive_processdata(2000)
    if m.state_check(pysoem.OP_STATE, 1000) == pysoem.OP_STATE:
        break
out["op"] = m.read_state()
out["states"] = [s.state for s in m.slaves]

def exchange(controlword, torque):
    for s in m.slaves:
        s.output = controlword.to_bytes(2, "little") + torque.to_bytes(2, "little", signed=True) + bytes([10, 0])
    m.send_processdata()
    wkc = m.receive_processdata(2000)
    s = m.slaves[0].input
    return wkc, int.from_bytes(s[0:2], "little"), int.from_bytes(s[2:6], "little", signed=True)

walk = [exchange(cw, 0) for cw in (0x06, 0x07, 0x0F)]
out["walk"] = [status for _, status, _ in walk]
out["expected_wkc"] = m.expected_wkc
before = exchange(0x0F, 0)[2]
moved = [exchange(0x0F, 200)[2] for _ in range(10)]
out["positions"] = [before] + moved
m.state = pysoem.INIT_STATE
m.write_state()
m.close()
print(json.dumps(out))
"#;

#[test]
fn soem_finds_four_emulated_drives_maps_them_reaches_op_and_moves_a_joint() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    if !root_user() {
        println!("not root: no network namespace of the test's own, nothing checked");
        return;
    }
    let dir = TempFolder::new("soem-emulator");
    let site = pip_install(&dir.0, "pysoem");

    let ns = Namespace::new("soem");
    let stop = Arc::new(AtomicBool::new(false));
    let drives = emulated_drives(&ns.name, &ns.drive_end, stop.clone(), specs(), &[]);

    let python = ns
        .command("python3")
        .args(["-c", EMULATOR_SCRIPT, &ns.main_end])
        .env("PYTHONPATH", &site)
        .output()
        .unwrap();
    stop.store(true, Ordering::Relaxed);
    let (frames, exchanges, dropped) = drives.join().unwrap();
    let stdout = String::from_utf8_lossy(&python.stdout);
    assert!(python.status.success(), "{}\n{stdout}", String::from_utf8_lossy(&python.stderr));
    let out: serde_json::Value = serde_json::from_str(stdout.trim()).expect("SOEM's report");
    assert_eq!(out["found"], 4, "{out}");
    for slave in out["slaves"].as_array().unwrap() {
        assert_eq!(
            (slave["man"].as_u64(), slave["id"].as_u64()),
            (Some(VENDOR.into()), Some(PRODUCT.into())),
            "{slave}"
        );
        assert_eq!(slave["rev"], 3);
        assert_eq!(slave["name"], "sandcell servo drive");
        assert_eq!(slave["identity"].as_u64(), Some(PRODUCT.into()), "0x1018:02 over CoE");
        assert_eq!(slave["rx"], "0016", "0x1C12:01 = 0x1600");
        assert_eq!(slave["rx_entries"], 4);
    }
    assert_eq!(out["dc"], 1, "distributed clocks found: {out}");
    assert_eq!(out["iomap"], 4 * (6 + 14), "the mapping SOEM read over CoE: {out}");
    assert_eq!(out["safeop"], 4, "SAFE-OP");
    assert_eq!(out["op"], 8, "OP: {out}");
    assert!(out["states"].as_array().unwrap().iter().all(|s| s == 8), "{out}");
    let walk: Vec<u64> =
        out["walk"].as_array().unwrap().iter().map(|s| s.as_u64().unwrap() & 0x6F).collect();
    assert_eq!(walk, [0x21, 0x23, 0x27], "ready to switch on, switched on, operation enabled");
    // 200 ‰ of 1 N·m through 10 N per N·m: 2 N, 2 µm (2 counts) per exchange.
    let positions: Vec<i64> =
        out["positions"].as_array().unwrap().iter().map(|p| p.as_i64().unwrap()).collect();
    let steps: Vec<i64> = positions.windows(2).map(|w| w[1] - w[0]).collect();
    assert_eq!(steps, vec![2; 10], "{positions:?}");
    assert!(exchanges >= 14 && frames > exchanges, "{frames} frames, {exchanges} exchanges");
    assert_eq!(dropped, 0);
}

/// SOEM against the simulator: start-up, then every exchange logged (controlword and torque
/// sent to axis 1, working counter, statusword and position back).
const SIM_SCRIPT: &str = r#"
import json, sys, time
import pysoem

m = pysoem.Master()
m.open(sys.argv[1])
deadline = time.time() + 30
found = 0
while time.time() < deadline and found != 4:
    found = m.config_init()
m.config_dc()
iomap = m.config_map()
safeop = m.state_check(pysoem.SAFEOP_STATE, 2_000_000)
log = []

def exchange(controlword, torque):
    for i, s in enumerate(m.slaves):
        t = torque if i == 0 else 0
        s.output = controlword.to_bytes(2, "little") + t.to_bytes(2, "little", signed=True) + bytes([10, 0])
    m.send_processdata()
    wkc = m.receive_processdata(50_000)
    s = m.slaves[0].input
    log.append([controlword, torque, wkc, int.from_bytes(s[0:2], "little"), int.from_bytes(s[2:6], "little", signed=True)])

exchange(0, 0)
m.state = pysoem.OP_STATE
m.write_state()
for _ in range(500):
    exchange(0, 0)
    if m.state_check(pysoem.OP_STATE, 1000) == pysoem.OP_STATE:
        break
op = m.read_state()
for cw in (0x06, 0x07, 0x0F):
    exchange(cw, 0)
for _ in range(200):
    exchange(0x0F, 100)
m.state = pysoem.INIT_STATE
m.write_state()
m.close()
print(json.dumps({"found": found, "iomap": iomap, "safeop": safeop, "op": op, "expected_wkc": m.expected_wkc, "log": log}))
"#;

#[test]
fn soem_drives_the_simulated_robot_and_every_position_is_the_one_the_simulator_predicts() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    if !root_user() {
        println!("not root: no network namespace of the test's own, nothing checked");
        return;
    }
    let (out, domain) = soem_against_the_simulator("lockstep", SIM_SCRIPT);
    assert_eq!(out["found"], 4, "{out}");
    assert_eq!(out["iomap"], 4 * (6 + 14), "{out}");
    assert_eq!((out["safeop"].as_u64(), out["op"].as_u64()), (Some(4), Some(8)), "{out}");
    let log: Vec<[i64; 5]> = serde_json::from_value(out["log"].clone()).unwrap();
    assert!(log.iter().all(|e| e[2] == 12), "every exchange read and wrote all four drives");

    // The same commands on the simulator's own world, through the same drive application.
    let config = SimConfig::default();
    let object = Object::load(&config.object).unwrap();
    let mut world = World::at_power_on(config.clone(), object);
    let mut drives: Vec<Drive> = config.ethercat.drives.iter().cloned().map(Drive::new).collect();
    for drive in &mut drives {
        for to in [AlState::PreOp, AlState::SafeOp, AlState::Op] {
            drive.al_changed(to, (6, 14)).unwrap();
        }
    }
    let mut coupling = DriveCoupling::default();
    DriveCoupling::feedback(&world, &mut drives);
    let scale = config.ethercat.drives[0].scale;
    let mut moved = 0;
    for (k, [controlword, torque, _, status, position]) in log.iter().copied().enumerate() {
        for (i, drive) in drives.iter_mut().enumerate() {
            let mut outputs = [0u8; 6];
            outputs[0..2].copy_from_slice(&(controlword as u16).to_le_bytes());
            let t = if i == 0 { torque as i16 } else { 0 };
            outputs[2..4].copy_from_slice(&t.to_le_bytes());
            outputs[4] = 10;
            drive.write_outputs(&outputs);
            drive.cycle();
        }
        coupling.tick(&mut world, &mut drives);
        let mut inputs = [0u8; 14];
        drives[0].read_inputs(&mut inputs);
        let predicted = i32::from_le_bytes(inputs[2..6].try_into().unwrap());
        let predicted_status = u16::from_le_bytes([inputs[0], inputs[1]]);
        assert_eq!(
            (status as u16 & 0x6F, position as i32),
            (predicted_status & 0x6F, predicted),
            "exchange {k}: SOEM read what the world predicts"
        );
        moved = moved.max((position as i32 - log[0][4] as i32).abs());
    }
    // 100 ‰ on x: 40 N for 200 ms moves the carriage by millimetres.
    assert!(scale.position(moved) > 1e-3, "x moved {} m", scale.position(moved));
    assert!(domain.domain().leftovers().is_empty(), "{:?}", domain.domain().leftovers());
}

/// SOEM against the simulator in realtime: the joint moves under a torque; the MainDevice
/// falls silent longer than the drives' sync manager watchdog; then recovers them.
const REALTIME_SCRIPT: &str = r#"
import json, sys, time
import pysoem

m = pysoem.Master()
m.open(sys.argv[1])
deadline = time.time() + 30
found = 0
while time.time() < deadline and found != 4:
    found = m.config_init()
m.config_map()
m.state_check(pysoem.SAFEOP_STATE, 2_000_000)

def exchange(controlword, torque):
    for i, s in enumerate(m.slaves):
        t = torque if i == 0 else 0
        s.output = controlword.to_bytes(2, "little") + t.to_bytes(2, "little", signed=True) + bytes([10, 0])
    m.send_processdata()
    wkc = m.receive_processdata(50_000)
    s = m.slaves[0].input
    return wkc, int.from_bytes(s[0:2], "little"), int.from_bytes(s[2:6], "little", signed=True)

def to_op():
    # OP asked for with the error acknowledged, again while the drives are not there (a
    # watchdog that ran out again, the exchanges held off by a loaded machine, sets it again).
    for k in range(2000):
        if k % 50 == 0:
            for s in m.slaves:
                s.state = pysoem.OP_STATE | 0x10
                s.write_state()
        exchange(0, 0)
        time.sleep(0.001)
        if m.state_check(pysoem.OP_STATE, 1000) == pysoem.OP_STATE:
            return True
    return False

def enable():
    for cw in (0x80, 0x00, 0x06, 0x07, 0x0F):
        exchange(cw, 0)
        time.sleep(0.002)
    return exchange(0x0F, 0)[1]

out = {"op": to_op(), "enabled": enable()}
start = exchange(0x0F, 100)[2]
t_end = time.time() + 0.2
while time.time() < t_end:
    _, _, position = exchange(0x0F, 100)
    time.sleep(0.001)
out["moved"] = position - start
# Silent for longer than the 100 ms watchdog: the stimulus.
time.sleep(0.3)
m.read_state()
out["after_silence"] = [[s.state, s.al_status] for s in m.slaves]
out["error_code"] = int.from_bytes(m.slaves[0].sdo_read(0x603F, 0), "little")
out["statusword"] = exchange(0, 0)[1]
out["recovered_op"] = to_op()
out["recovered"] = enable()
m.state = pysoem.INIT_STATE
m.write_state()
m.close()
print(json.dumps(out))
"#;

#[test]
fn in_realtime_the_simulated_drives_follow_wall_time_and_a_silent_maindevice_trips_their_watchdog()
{
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    if !root_user() {
        println!("not root: no network namespace of the test's own, nothing checked");
        return;
    }
    let (out, domain) = soem_against_the_simulator("realtime", REALTIME_SCRIPT);
    let enabled = |key: &str| out[key].as_u64().map(|s| s & 0x6F);
    assert_eq!(out["op"], true, "{out}");
    assert_eq!(enabled("enabled"), Some(0x27), "operation enabled: {out}");
    let moved = SimConfig::default().ethercat.drives[0]
        .scale
        .position(out["moved"].as_i64().unwrap() as i32);
    assert!(moved > 1e-4, "x moved {moved} m under 40 N in 200 ms: {out}");
    for drive in out["after_silence"].as_array().unwrap() {
        assert_eq!(drive[0], 0x14, "SAFE-OP with the error flag: {out}");
        assert_eq!(drive[1], 0x001B, "sync manager watchdog: {out}");
    }
    assert_eq!(out["error_code"], 0x8130, "the drive lost its outputs: {out}");
    assert_eq!(out["statusword"].as_u64().map(|s| s & 0x4F), Some(0x08), "fault: {out}");
    assert_eq!(out["recovered_op"], true, "{out}");
    assert_eq!(enabled("recovered"), Some(0x27), "enabled again after the fault reset: {out}");
    assert!(domain.domain().leftovers().is_empty(), "{:?}", domain.domain().leftovers());
}

/// Runs `sandcell service sim --clock CLOCK --ethercat` and SOEM's `script` against it in a
/// network namespace of the test's own; SOEM's report, and the simulator's domain (the
/// simulator stopped by SIGTERM and gone).
fn soem_against_the_simulator(clock: &str, script: &str) -> (serde_json::Value, TestDomain) {
    let dir = TempFolder::new(&format!("soem-{clock}"));
    let site = pip_install(&dir.0, "pysoem");
    let ns = Namespace::new(&format!("ec{clock}"));
    let domain = TestDomain::new(&format!("ec{}", &clock[..4]));
    let mut sim = ns.command(env!("CARGO_BIN_EXE_sandcell"));
    sim.args(["service", "sim", "--clock", clock, "--ethercat", &ns.drive_end])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .env("SANDCELL_LOG", "warn");
    for (key, value) in domain.env() {
        sim.env(key, value);
    }
    let mut sim = common::Started(sim.spawn().expect("the simulator in the namespace"));
    let python = ns
        .command("python3")
        .args(["-c", script, &ns.main_end])
        .env("PYTHONPATH", &site)
        .output()
        .unwrap();
    let status = terminate(&mut sim.0);
    let stdout = String::from_utf8_lossy(&python.stdout);
    assert!(python.status.success(), "{}\n{stdout}", String::from_utf8_lossy(&python.stderr));
    assert!(status.success(), "the simulator stopped on SIGTERM: {status}");
    let out = serde_json::from_str(stdout.trim()).expect("SOEM's report");
    (out, domain)
}

/// Emulated drives of `specs` in a thread of the test, in namespace `ns` on `end`, until
/// `stop`; a plant that moves each joint 1 µm per exchange and per newton. `faulted` drives
/// start faulted. The thread returns the frames, exchanges and dropped frames it saw.
fn emulated_drives(
    ns: &str,
    end: &str,
    stop: Arc<AtomicBool>,
    specs: Vec<DriveSpec>,
    faulted: &[usize],
) -> std::thread::JoinHandle<(u64, u64, u64)> {
    let (ns, end, faulted) = (ns.to_owned(), end.to_owned(), faulted.to_vec());
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let thread = std::thread::spawn(move || {
        enter(&ns);
        let link = RawLink::open(&end).expect("the drives' end of the veth pair");
        let mut segment = Segment::new(specs, true);
        for &axis in &faulted {
            segment.drives_mut()[axis]
                .raise_fault(sandcell_ethercat::cia402::error_code::OVER_CURRENT);
        }
        ready_tx.send(()).unwrap();
        let start = Instant::now();
        let now = move || start.elapsed().as_nanos() as u64;
        let mut buffer = vec![0u8; 2048];
        let (mut frames, mut exchanges, mut dropped) = (0u64, 0u64, 0u64);
        let mut positions = [0.0f64; 4];
        while !stop.load(Ordering::Relaxed) {
            let answered = segment
                .answer(
                    &link,
                    &mut buffer,
                    Duration::from_millis(10),
                    &now,
                    &mut dropped,
                    &mut |drives| {
                        for (drive, q) in drives.iter_mut().zip(&mut positions) {
                            let effort = drive.effort().unwrap_or(0.0);
                            *q += effort * 1e-6;
                            drive.set_feedback(*q, 0.0, effort);
                        }
                    },
                )
                .expect("the drives' link");
            if let Some(processed) = answered {
                frames += 1;
                exchanges += u64::from(processed.exchange);
            }
            segment.poll(now());
        }
        (frames, exchanges, dropped)
    });
    ready_rx.recv_timeout(Duration::from_secs(10)).expect("the drives' link opened");
    thread
}

#[test]
fn the_driver_starts_the_segment_and_walks_a_faulted_drive_to_operation_enabled() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    use sandcell_ethercat::driver::EthercatConfig;
    use sandcell_ethercat::driver::axis::{Intent, Outputs, controlword};
    use sandcell_ethercat::driver::bus::{self, Bus, StartError};
    if !root_user() {
        println!("not root: no network namespace of the test's own, nothing checked");
        return;
    }
    let ns = Namespace::new("ecdrv");
    let stop = Arc::new(AtomicBool::new(false));
    let cell = sandcell_ethercat::emulator::SegmentConfig::default().drives;
    let drives = emulated_drives(&ns.name, &ns.drive_end, stop.clone(), cell, &[1]);
    // The driver's side: this thread joins the namespace.
    enter(&ns.name);
    let config = EthercatConfig { interface: ns.main_end.clone(), ..EthercatConfig::default() };

    let found = bus::scan(&config).expect("a scan");
    assert_eq!(found.len(), 4, "{found:?}");
    assert!(
        found.iter().all(|f| f.identity.product == config.axes[0].identity.product
            && f.name == "sandcell servo drive"),
        "{found:?}"
    );
    let table = sandcell_ethercat::driver::scan::table(&found);
    assert!(table.lines().count() == 5 && table.contains("sandcell servo drive"), "{table}");

    let mut wrong = config.clone();
    wrong.axes[2].identity.product = 0x1234;
    let error = Bus::start(&wrong).unwrap_err();
    assert!(matches!(error, StartError::Identity { axis: 2, position: 2, .. }), "{error}");
    let text = error.to_string();
    assert!(text.contains("product 0x00001234") && text.contains("product 0x53430402"), "{text}");
    let mut missing = config.clone();
    missing.axes[3].position = Some(7);
    let error = Bus::start(&missing).unwrap_err();
    assert!(matches!(error, StartError::Missing { axis: 3, found: 4, .. }), "{error}");
    let error = Bus::start(&EthercatConfig { interface: "sc-none-such0".into(), ..config.clone() })
        .unwrap_err();
    assert!(matches!(error, StartError::NoInterface(_)), "{error}");

    let mut bus = Bus::start(&config).expect("the segment in OP");
    let mut outputs = vec![Outputs::default(); 4];
    let mut walk = Vec::new();
    for _ in 0..20 {
        let exchanged = bus.exchange(&outputs).expect("an exchange");
        assert_eq!(exchanged.wkc, bus.expected_wkc, "all four drives read and written");
        assert!(exchanged.in_op.iter().all(|op| *op));
        walk.push(exchanged.inputs[1].state());
        for (out, inputs) in outputs.iter_mut().zip(&exchanged.inputs) {
            out.controlword = controlword(inputs.state(), Intent::Drive, true, out.controlword);
        }
    }
    use sandcell_ethercat::cia402::DriveState::*;
    let mut seen: Vec<_> = walk.iter().flatten().copied().collect();
    seen.dedup();
    let from_fault = [
        FaultReactionActive,
        Fault,
        SwitchOnDisabled,
        ReadyToSwitchOn,
        SwitchedOn,
        OperationEnabled,
    ];
    assert!(
        seen.ends_with(&from_fault) && seen.len() <= from_fault.len() + 1,
        "axis 2 from its fault to operation enabled, one transition per cycle: {seen:?}"
    );
    // A torque step on x: 10 ‰ of 400 N, 4 µm per exchange in the test's plant.
    outputs[0].target_torque = 10;
    let before = bus.exchange(&outputs).unwrap().inputs[0].position;
    let after = bus.exchange(&outputs).unwrap().inputs[0].position;
    let scale = config.axes[0].scale;
    assert!(
        (scale.position(after - before) - 4e-6).abs() < 2.0 / scale.counts_per_unit,
        "{before} → {after}"
    );
    stop.store(true, Ordering::Relaxed);
    drives.join().unwrap();
}

/// Drives the robot of `domain` in lockstep as the controller would, by cell time: held on its
/// power-on brakes until 100 ms (brake-mode commands), then 10 ms of zero torque, then x
/// pushed with 40 N for 300 ms. Released at `release_ms`: the simulator's own robot at 100 ms
/// (waiting for the reply before the 100 ms command: released, it would take the brake-mode
/// commands as a new brake), EtherCAT drives at once (their release walks them to switched
/// on while the commands keep them braked, and the first torque command enables them). The x
/// position of every state from 110 ms on; whether every such state's cell time was the
/// newest wrench's (the simulator's clock); the newest robot status.
fn torque_step(domain: &TestDomain, release_ms: u64) -> (Vec<f64>, bool, Option<DriveStatus>) {
    const BRAKED_MS: u64 = 100;
    const PUSH_MS: u64 = BRAKED_MS + 10;
    let node = create_node("torque-step", domain.domain()).unwrap();
    let states = JOINT_STATE.receiver(&node, 16).unwrap();
    let wrenches = WRENCH.receiver(&node, 64).unwrap();
    let statuses = ROBOT_STATUS.receiver(&node, 16).unwrap();
    let mut commands = JOINT_COMMAND.sender(&node).unwrap();
    let robot = ROBOT_COMMAND.client(&node).unwrap();
    let release = DeviceRequest { request_id: 1, op: DeviceOp::Release.code(), arg: 0 };
    let (mut pending, mut released) = (None, false);
    let (mut xs, mut same_clock) = (Vec::new(), true);
    let (mut wrench_ns, mut status) = (None, None);
    let deadline = Instant::now() + Duration::from_secs(60);
    while xs.len() < 301 {
        assert!(Instant::now() < deadline, "no 301 states in 60 s: released {released}, {xs:?}");
        let Some(sample) = states.receive().unwrap() else {
            states.wait(Duration::from_millis(10)).unwrap();
            continue;
        };
        let state = *sample.payload();
        while let Some(w) = wrenches.receive().unwrap() {
            wrench_ns = Some(w.payload().stamp.cell_time_ns);
        }
        if let Some(s) = statuses.latest().unwrap() {
            status = Some(s);
        }
        let ms = state.stamp.cell_time_ns / 1_000_000;
        if !released && ms >= release_ms && release_ms > 0 {
            let reply = robot.call(release, Duration::from_secs(10)).unwrap();
            assert!(reply.status.is_ok(), "release: {}", reply.status.message.as_str());
            released = true;
        } else if !released && ms >= release_ms && pending.is_none() {
            // Sent again at the next state until a server takes it.
            pending = Some(robot.request(release).unwrap()).filter(|p| p.reached_a_server());
        }
        if let Some(reply) = pending.as_ref().and_then(|p| p.receive().unwrap()) {
            assert!(reply.status.is_ok(), "release: {}", reply.status.message.as_str());
            (released, pending) = (true, None);
        }
        let mut command = JointCommand { tick: state.tick, ..JointCommand::default() };
        if ms < BRAKED_MS {
            command.mode = CommandMode::Brake.code();
        } else {
            assert!(released, "the robot was not released within {BRAKED_MS} ms of cell time");
            command.mode = CommandMode::Torque.code();
            if ms >= PUSH_MS {
                command.tau[0] = 40.0;
                xs.push(state.q[0]);
                same_clock &= wrench_ns == Some(state.stamp.cell_time_ns);
            }
        }
        commands.send(command).unwrap();
    }
    (xs, same_clock, status)
}

/// Stops a process this test started (SIGTERM) and waits for it: its exit status.
fn terminate(child: &mut std::process::Child) -> std::process::ExitStatus {
    // SAFETY: plain syscall on a process this test started.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
    child.wait().unwrap()
}

#[test]
fn the_driver_drives_the_simulators_drives_in_lockstep_as_the_simulator_drives_its_own_robot() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    if !root_user() {
        println!("not root: no network namespace of the test's own, nothing checked");
        return;
    }
    // The reference: the simulator's robot over iceoryx2.
    let direct = TestDomain::new("ecref");
    let mut sim = common::spawn(&direct, "sim", &["service", "sim", "--clock", "lockstep"]);
    let (reference, _, _) = torque_step(&direct, 100);
    common::stop(&mut sim);

    // The same robot behind its emulated drives, driven by the cell's EtherCAT driver.
    let ns = Namespace::new("eclock");
    let domain = TestDomain::new("eclock");
    let run = |args: &[&str]| {
        let mut command = ns.command(env!("CARGO_BIN_EXE_sandcell"));
        command.args(args).stdin(Stdio::null()).stdout(Stdio::null()).stderr(Stdio::inherit());
        command.env("SANDCELL_LOG", "warn").envs(domain.env());
        common::Started(command.spawn().unwrap())
    };
    let node = create_node("eclock-watch", domain.domain()).unwrap();
    let beats = HEARTBEAT.receiver(&node, 64).unwrap();
    let mut drives = run(&["service", "sim", "--clock", "lockstep", "--ethercat", &ns.drive_end]);
    // The driver scans once at start: the drives answer first.
    let pid = drives.0.id();
    common::cell::wait_for("the simulator's drives", Duration::from_secs(30), || {
        let mut ready = false;
        while let Some(beat) = beats.receive().unwrap() {
            let beat = beat.payload();
            ready |= beat.pid == pid && beat.state() == Some(ServiceState::Ready);
        }
        ready
    });
    drop((beats, node));
    let mut driver = run(&[
        "service",
        "ethercat",
        "--clock",
        "lockstep",
        "--no-realtime",
        "--interface",
        &ns.main_end,
    ]);
    let (through, same_clock, status) = torque_step(&domain, 0);
    assert!(terminate(&mut driver.0).success(), "the driver stopped on SIGTERM");
    assert!(terminate(&mut drives.0).success(), "the simulator stopped on SIGTERM");

    assert!(same_clock, "every state's cell time is the simulator's");
    let status = status.expect("the driver's robot/status");
    assert_eq!((status.lost_frames, status.wkc_errors), (0, 0), "{status:?}");
    assert!(status.cycles > 300 && status.stopped == 0, "{status:?}");
    // Equal within the encoder's quantization: each position over EtherCAT is within half a
    // count, a displacement within one (the torque, 100 ‰ of 400 N, is exact).
    let count =
        1.0 / sandcell_ethercat::driver::EthercatConfig::default().axes[0].scale.counts_per_unit;
    let moved = reference[300] - reference[0];
    assert!(moved > 1e-3, "40 N for 300 ms moves x by millimetres: {moved}");
    let mut largest = 0.0f64;
    for (k, (a, b)) in reference.iter().zip(&through).enumerate() {
        let (a, b) = (a - reference[0], b - through[0]);
        assert!((a - b).abs() <= count, "tick {k}: {a} m directly, {b} m over EtherCAT");
        largest = largest.max((a - b).abs());
    }
    println!(
        "x moved {:.3} mm in 300 ms; over EtherCAT within {:.2} encoder counts of the direct run",
        moved * 1e3,
        largest / count
    );
    for domain in [&direct, &domain] {
        assert!(domain.domain().leftovers().is_empty(), "{:?}", domain.domain().leftovers());
    }
}

#[test]
fn the_quick_batch_with_the_robot_on_ethercat_sands_every_face_in_lockstep_through_a_cut_link() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    if !root_user() {
        println!("not root: no network namespace of the test's own, nothing checked");
        return;
    }
    let ns = Namespace::new("ecbatch");
    let domain = TestDomain::new("ecbatch");
    let dir = ethercat_cell(&ns, "ecbatch");
    // The cable cut for 50 ms while the third face is sanded: the driver loses its frames,
    // stops the drives, and the face is sanded again once the supervisor releases them. θ1's
    // drive faults (over-current) while the sixth is sanded: stopped, named, reset.
    let done = Arc::new(AtomicBool::new(false));
    let watcher = {
        let (done, cell, env) = (done.clone(), domain.domain().clone(), domain.env());
        let (ns, end) = (ns.name.clone(), ns.main_end.clone());
        std::thread::spawn(move || cut_and_fault_while_sanding(&cell, &env, &ns, &end, &done))
    };
    let (ok, out) = common::cell::run_command_to_end(
        ns.command(env!("CARGO_BIN_EXE_sandcell")),
        &domain,
        &dir.config(),
        Duration::from_secs(900),
    );
    done.store(true, Ordering::Relaxed);
    let (lost_frames, named) = watcher.join().unwrap();
    if !ok {
        let log = |name: &str| {
            let text = std::fs::read_to_string(dir.0.join(format!("state/logs/{name}.log")))
                .unwrap_or_default();
            let lines: Vec<&str> = text.lines().collect();
            lines[lines.len().saturating_sub(40)..].join("\n")
        };
        panic!("{out}\n--- ethercat.log\n{}\n--- sim.log\n{}", log("ethercat"), log("sim"));
    }
    dir.assert_watch_box_batch_done();
    assert!(lost_frames > 0, "the cut cost frames (robot/status)");
    let named = named.expect("robot/status named the drive fault");
    assert!(named.contains("axis 2 (θ1)") && named.contains("0x2310"), "{named}");
    let stops: Vec<String> = dir
        .journal()
        .into_iter()
        .filter_map(|r| match r {
            sandcell_supervisor::journal::Record::Incident { what, .. } => Some(what),
            _ => None,
        })
        .filter(|what| what.contains("drives braked"))
        .collect();
    assert!(!stops.is_empty(), "the lost frames stopped the drives, a safe stop");
    assert!(stops.len() >= 2, "the cut and the drive fault each stopped the drives: {stops:?}");
    println!("while sanding: {lost_frames} frames lost; {named}; recovered: {stops:?}");
    assert!(domain.domain().leftovers().is_empty(), "{:?}", domain.domain().leftovers());
}

/// The quick cell with its robot on the EtherCAT driver at `ns`'s main end, and the simulator
/// serving its drives on the other end.
fn ethercat_cell(ns: &Namespace, tag: &str) -> common::cell::CellDir {
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let quick_sim = repo.join("cells/quick/sim.toml");
    common::cell::CellDir::with(tag, |text| {
        let sim = std::env::temp_dir()
            .join(format!("sandcell-cell-{tag}-{}", std::process::id()))
            .join("sim.toml");
        let drives = format!("\n[ethercat]\ninterface = {:?}\n", ns.drive_end);
        std::fs::write(&sim, std::fs::read_to_string(&quick_sim).unwrap() + &drives).unwrap();
        let robot = format!(
            "[devices.robot]\nbackend = \"ethercat\"\nethercat = {{ interface = {:?} }}",
            ns.main_end
        );
        let text = text
            .replace("[devices.robot]\nbackend = \"sim\"", &robot)
            .replace(&format!("{:?}", quick_sim.display().to_string()), &format!("{sim:?}"));
        assert!(text.contains(&format!("{sim:?}")), "the quick cell names its simulator's config");
        text + "\n[services.ethercat]\nbuiltin = \"ethercat\"\n"
    })
}

#[test]
fn cell_check_of_a_paused_cell_on_ethercat_finds_every_drive_in_op() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    if !root_user() {
        println!("not root: no network namespace of the test's own, nothing checked");
        return;
    }
    let ns = Namespace::new("eccheck");
    let domain = TestDomain::new("eccheck");
    let dir = ethercat_cell(&ns, "eccheck");
    let config = dir.config();
    let mut supervisor = ns
        .command(env!("CARGO_BIN_EXE_sandcell"))
        .args(["run", "--paused", "--config", &config])
        .envs(domain.env())
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    common::cell::wait_for("paused with every service healthy", Duration::from_secs(120), || {
        sandcell_supervisor::control::cell_state(domain.domain(), Duration::from_secs(2)).is_ok_and(
            |s| {
                s.state() == Some(sandcell_ipc::msg::JobState::Paused)
                    && s.services()
                        .iter()
                        .all(|h| h.health == sandcell_ipc::msg::Health::Healthy.code())
            },
        )
    });
    let (ok, text) = common::cell::cell_command(&domain, &config, &["check"]);
    let (aborted, why) = common::cell::cell_command(&domain, &config, &["abort"]);
    assert!(aborted, "{why}");
    let deadline = std::time::Instant::now() + Duration::from_secs(120);
    let status = loop {
        if let Some(status) = supervisor.try_wait().unwrap() {
            break status;
        }
        if std::time::Instant::now() > deadline {
            let _ = supervisor.kill();
            panic!("the aborted cell did not end within 120 s");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(!status.success(), "aborted");
    assert!(ok, "{text}");
    println!("{text}");
    let robot = text.lines().find(|l| l.contains(" robot: ")).unwrap_or_else(|| panic!("{text}"));
    assert!(
        robot.starts_with("ok ") && robot.contains("(backend ethercat); 4 of 4 drives in OP"),
        "{robot}"
    );
    assert!(domain.domain().leftovers().is_empty(), "{:?}", domain.domain().leftovers());
}

/// Takes `end` down for 50 ms once the cell of `domain` sands its third face, and drills an
/// over-current on θ1's drive once it sands its sixth; until `done`: the most frames
/// `robot/status` reported lost, and the first fault it named with 0x2310.
fn cut_and_fault_while_sanding(
    domain: &sandcell_ipc::Domain,
    env: &[(&'static str, String)],
    ns: &str,
    end: &str,
    done: &AtomicBool,
) -> (u64, Option<String>) {
    use sandcell_ipc::msg::JobState;
    use sandcell_ipc::services::CELL_STATE;
    let node = create_node("link-cutter", domain).unwrap();
    let states = CELL_STATE.receiver(&node, 16).unwrap();
    let statuses = ROBOT_STATUS.receiver(&node, 16).unwrap();
    let (mut cut, mut faulted, mut lost, mut named) = (false, false, 0, None);
    while !done.load(Ordering::Relaxed) {
        let sanding = states.latest().unwrap().filter(|s| s.state == JobState::Sanding.code());
        if let Some(state) = sanding
            && !cut
            && state.face_position >= 2
        {
            let link = |up: &str| {
                let status = std::process::Command::new("ip")
                    .args(["-n", ns, "link", "set", end, up])
                    .status()
                    .unwrap();
                assert!(status.success(), "ip link set {end} {up}");
            };
            link("down");
            std::thread::sleep(Duration::from_millis(50));
            link("up");
            cut = true;
        }
        if let Some(state) = sanding
            && cut
            && !faulted
            && state.face_position >= 5
        {
            let out = std::process::Command::new(env!("CARGO_BIN_EXE_sandcell"))
                .args(["probe", "drill", "drive-fault", "--axis", "2"])
                .envs(env.iter().map(|(k, v)| (*k, v.as_str())))
                .output()
                .unwrap();
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
            faulted = true;
        }
        while let Some(status) = statuses.receive().unwrap() {
            let status = status.payload();
            lost = lost.max(status.lost_frames);
            if named.is_none() && status.fault.as_str().contains("0x2310") {
                named = Some(status.fault.as_str().to_owned());
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    (lost, named)
}

/// The driver's process and the simulator's drives, both in realtime at real-time priority,
/// the drives held by a controller of the test (gravity compensation and damping at every
/// state). The drives' end of the cable is cut for 50 ms: the driver's frames are lost and it
/// stops the drives at the first lost frame; the drives, without process data for longer than
/// their sync manager watchdog, turn their torque off (SAFE-OP, error 0x8130) and the driver
/// counts the working counter they give back then; the supervisor's release brings them back
/// to OP and operation enabled.
///
/// The host stalls processes for several ms now and then: the command timeout is widened to
/// 50 ms (the test's controller is not a real-time thread), the frame timeout and the drives'
/// watchdog are the cell's.
#[test]
fn in_realtime_the_driver_stops_at_a_cut_cable_the_drives_watchdog_cuts_torque_and_a_release_recovers()
 {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    if !root_user() {
        println!("not root: no network namespace of the test's own, nothing checked");
        return;
    }
    let ns = Namespace::new("ecrt");
    let domain = TestDomain::new("ecrtc");
    let dir = TempFolder::new("ethercat-realtime");
    let config = dir.0.join("ethercat.toml");
    std::fs::write(&config, format!("interface = {:?}\ncommand-timeout-ms = 50\n", ns.main_end))
        .unwrap();
    let run = |args: &[&str]| {
        let mut command = ns.command(env!("CARGO_BIN_EXE_sandcell"));
        command.args(args).stdin(Stdio::null()).stdout(Stdio::null()).stderr(Stdio::inherit());
        command.env("SANDCELL_LOG", "warn").envs(domain.env());
        common::Started(command.spawn().unwrap())
    };
    let node = create_node("ecrt-watch", domain.domain()).unwrap();
    let beats = HEARTBEAT.receiver(&node, 64).unwrap();
    let statuses = ROBOT_STATUS.receiver(&node, 64).unwrap();
    let robot = ROBOT_COMMAND.client(&node).unwrap();
    let mut drives = run(&["service", "sim", "--clock", "realtime", "--ethercat", &ns.drive_end]);
    let pid = drives.0.id();
    common::cell::wait_for("the simulator's drives", Duration::from_secs(30), || {
        let mut ready = false;
        while let Some(beat) = beats.receive().unwrap() {
            let beat = beat.payload();
            ready |= beat.pid == pid && beat.state() == Some(ServiceState::Ready);
        }
        ready
    });
    let mut driver = run(&["service", "ethercat", "--config", &config.display().to_string()]);
    let done = Arc::new(AtomicBool::new(false));
    let controller = {
        let (done, cell) = (done.clone(), domain.domain().clone());
        std::thread::spawn(move || hold_the_robot(&cell, &done))
    };

    // Every status seen, the newest last.
    let mut seen: Vec<DriveStatus> = Vec::new();
    // Waits for a status that meets `meets`, taking them in order from the oldest not yet
    // seen; on time-out the statuses since `from`.
    let wait = |seen: &mut Vec<DriveStatus>,
                what: &str,
                from: usize,
                meets: &dyn Fn(&DriveStatus) -> bool| {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            while let Some(status) = statuses.receive().unwrap() {
                seen.push(*status.payload());
                if meets(seen.last().unwrap()) {
                    return *seen.last().unwrap();
                }
            }
            assert!(
                Instant::now() < deadline,
                "{what}: not within 10 s; {} statuses, those since the step: {:#?}",
                seen.len(),
                &seen[from.min(seen.len())..]
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    };
    // The newest status, once there is one.
    let newest = |seen: &mut Vec<DriveStatus>| {
        let first = wait(seen, "a status", 0, &|_| true);
        while let Some(status) = statuses.receive().unwrap() {
            seen.push(*status.payload());
        }
        seen.last().copied().unwrap_or(first)
    };
    let release = |id| {
        let request = DeviceRequest { request_id: id, op: DeviceOp::Release.code(), arg: 0 };
        let reply = robot.call(request, Duration::from_secs(10)).unwrap();
        assert!(reply.status.is_ok(), "release: {}", reply.status.message.as_str());
    };
    let driving = |s: &DriveStatus| {
        s.stopped == 0 && s.in_op == 0xF && s.statusword.iter().all(|w| w & 0x6F == 0x27)
    };
    wait(&mut seen, "the driver's robot/status", 0, &|_| true);
    release(1);
    wait(&mut seen, "the drives enabled", 0, &driving);
    // A stop of the host's before the cut (a stall longer than the frame timeout) is released.
    let mut id = 2;
    let before = loop {
        std::thread::sleep(Duration::from_millis(300));
        let status = newest(&mut seen);
        if driving(&status) {
            break status;
        }
        release(id);
        id += 1;
    };

    ns.link(&ns.drive_end, false);
    std::thread::sleep(Duration::from_millis(50));
    ns.link(&ns.drive_end, true);
    let cut = seen.len();
    // The stop, then the drives' watchdog seen once the frames come back.
    let tripped = wait(&mut seen, "the drives out of OP after the cut", cut, &|s| {
        s.in_op != 0xF && s.wkc_errors > before.wkc_errors
    });
    let stop = seen[cut..].iter().find(|s| s.stopped == 1).copied().expect("a stop after the cut");
    release(id);
    let recovered = wait(&mut seen, "the drives enabled again", cut, &driving);
    // And the watchdog does not trip again; a stop of the host's after the release (a stall
    // longer than the frame timeout) may come, and is not the cut's.
    std::thread::sleep(Duration::from_millis(300));
    let after = newest(&mut seen);
    done.store(true, Ordering::Relaxed);
    let held = controller.join().unwrap();
    assert!(terminate(&mut driver.0).success(), "the driver stopped on SIGTERM");
    assert!(terminate(&mut drives.0).success(), "the simulator stopped on SIGTERM");

    let fault = stop.fault.as_str();
    assert!(fault.contains("process-data frame was lost"), "stopped for the cut: {fault}");
    // The stop is latched on the first bad exchange: the next one carries the quick stop.
    let bad = |s: &DriveStatus| s.wkc_errors;
    assert!(
        bad(&stop) - bad(&before) <= 2 && stop.quick_stops == before.quick_stops + 1,
        "stopped within two cycles of the first lost frame: {before:?} → {stop:?}"
    );
    assert!(tripped.lost_frames > before.lost_frames, "{tripped:?}");
    assert!(
        tripped.wkc_errors - before.wkc_errors >= tripped.lost_frames - before.lost_frames,
        "every lost frame a working-counter error: {tripped:?}"
    );
    for axis in 0..4 {
        assert_eq!(tripped.in_op & (1 << axis), 0, "axis {axis} out of OP: {tripped:?}");
        assert_eq!(tripped.error_code[axis], 0x8130, "the drive lost its outputs: {tripped:?}");
    }
    assert!(tripped.stopped == 1, "still stopped until released: {tripped:?}");
    assert!(
        recovered.error_code.iter().all(|c| *c == 0)
            && recovered.fault.as_str().is_empty()
            && recovered.quick_stops == stop.quick_stops,
        "driving again since the release: {recovered:?}"
    );
    let host_stops = after.quick_stops - recovered.quick_stops;
    assert!(
        after.in_op == 0xF && after.error_code.iter().all(|c| *c == 0),
        "in OP, no drive fault since the release: {after:?}"
    );
    assert!(
        driving(&after) || after.fault.as_str().contains("process-data frame was lost"),
        "driving, or stopped by a stall of the host's: {after:?}"
    );
    assert!(held > 500, "the test's controller answered {held} states");
    println!(
        "cut 50 ms: {} frames lost, {} working-counter errors, stopped at {} bad exchanges; \
         {} late cycles, worst round trip {} µs in the last 100 ms; released: {}; \
         stops of the host's after the release: {host_stops}",
        recovered.lost_frames - before.lost_frames,
        recovered.wkc_errors - before.wkc_errors,
        bad(&stop) - bad(&before),
        after.late_cycles,
        after.max_round_trip_ns / 1000,
        recovered.statusword.iter().map(|w| format!("{w:#06x}")).collect::<Vec<_>>().join(" "),
    );
    drop((beats, statuses, robot, node));
    assert!(domain.domain().leftovers().is_empty(), "{:?}", domain.domain().leftovers());
}

/// The test's controller in realtime: at every joint state of `domain`, a torque command that
/// holds the robot where it is (gravity compensation and damping, as the simulator's model
/// gives them), until `done`; the states it answered.
fn hold_the_robot(domain: &sandcell_ipc::Domain, done: &AtomicBool) -> u64 {
    use nalgebra::Vector4;
    let node = create_node("ecrt-controller", domain).unwrap();
    let states = JOINT_STATE.receiver(&node, 16).unwrap();
    let mut commands = JOINT_COMMAND.sender(&node).unwrap();
    let robot = SimConfig::default().robot;
    let damping = [200.0, 150.0, 2.0, 0.5];
    let mut answered = 0;
    while !done.load(Ordering::Relaxed) {
        let Some(sample) = states.receive().unwrap() else {
            states.wait(Duration::from_millis(10)).unwrap();
            continue;
        };
        let state = *sample.payload();
        let gravity = robot.gravity(&Vector4::from(state.q));
        let mut command = JointCommand {
            tick: state.tick,
            mode: CommandMode::Torque.code(),
            ..JointCommand::default()
        };
        for j in 0..4 {
            command.tau[j] = gravity[j] - damping[j] * state.qd[j];
        }
        commands.send(command).unwrap();
        answered += 1;
    }
    answered
}
