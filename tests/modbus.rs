//! The I/O module and the belt's converter over Modbus TCP, checked against an implementation
//! no one here wrote: pymodbus (PyPI, installed by the test) serves the example maps of
//! `cells/modbus.toml` on loopback with the model of `tests/modbus/cell_devices.py` behind them.
//!
//! - every point of both maps read and written through the driver, values and inversions as
//!   mapped; the heartbeat's exchange times;
//! - an exception response and a slow server reported as such; a wrong map refused at start
//!   naming the entry (the driver and `sandcell modbus read`);
//! - the quick batch with `io` and `belt` on Modbus: the server killed while the robot sands a
//!   face, a safe stop after 3 missed polls, the cell goes on by itself once the server is back,
//!   and every face passes.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::Started;
use common::cell::{CellDir, faces_done};
use common::modbus::{Devices, free_ports};
use sandcell_ipc::msg::{
    BeltOp, BeltRequest, BeltState, CellState, DeviceReply, Heartbeat, IoInput, IoLink, IoOutput,
    IoRequest, JobState, ReplyCode,
};
use sandcell_ipc::port::Receiver;
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::{
    BELT_COMMAND, BELT_STATE, CELL_STATE, HEARTBEAT, IO_COMMAND, IO_STATE,
};
use sandcell_ipc::testing::TestDomain;
use sandcell_supervisor::journal::Record;

/// The example cell on free ports, with `edit` applied.
fn modbus_cell(tag: &str, edit: impl FnOnce(String) -> String) -> CellDir {
    let (io, belt) = free_ports();
    CellDir::from_config(tag, "cells/modbus.toml", |text| {
        edit(
            text.replace("127.0.0.1:1502", &format!("127.0.0.1:{io}"))
                .replace("127.0.0.1:1503", &format!("127.0.0.1:{belt}")),
        )
    })
}

/// The driver's config from a cell's two maps, written beside it.
fn driver_config(cell: &CellDir) -> String {
    let text = std::fs::read_to_string(cell.config()).unwrap();
    driver_config_of(&text, &cell.0.join("modbus.toml"))
}

/// The driver's config from the two maps of the cell config `text`, written to `path`.
fn driver_config_of(text: &str, path: &Path) -> String {
    let table: toml::Table = toml::from_str(text).unwrap();
    let devices = table["devices"].as_table().unwrap();
    let mut config = toml::Table::new();
    config.insert("io".into(), devices["io"]["modbus"].clone());
    config.insert("belt".into(), devices["belt"]["modbus"].clone());
    std::fs::write(path, toml::to_string(&config).unwrap()).unwrap();
    path.display().to_string()
}

/// The newest sample of `receiver` for which `done` holds, within `timeout`.
fn until<
    T: Copy + std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + sandcell_ipc::msg::Stamped,
>(
    receiver: &Receiver<T>,
    what: &str,
    timeout: Duration,
    mut done: impl FnMut(&T) -> bool,
) -> T {
    let deadline = Instant::now() + timeout;
    let mut last = None;
    loop {
        while let Some(sample) = receiver.receive().unwrap() {
            let value = *sample.payload();
            if done(&value) {
                return value;
            }
            last = Some(value);
        }
        assert!(Instant::now() < deadline, "{what}: not within {timeout:?}; last: {last:?}");
        let _ = receiver.wait(Duration::from_millis(20));
    }
}

/// The driver's heartbeat for which `done` holds.
fn beat(beats: &Receiver<Heartbeat>, what: &str, done: impl Fn(&Heartbeat) -> bool) -> Heartbeat {
    until(beats, what, Duration::from_secs(20), |b| b.service.as_str() == "modbus" && done(b))
}

#[test]
fn every_point_of_both_maps_is_read_and_written_through_the_driver() {
    let domain = TestDomain::new("modbus-points");
    let cell = modbus_cell("modbus-points", |t| t);
    let mut devices = Devices::start(&cell.config());
    let config = driver_config(&cell);
    let node = create_node("modbus-test", domain.domain()).unwrap();
    let io_states = IO_STATE.receiver(&node, 64).unwrap();
    let belt_states = BELT_STATE.receiver(&node, 64).unwrap();
    let beats = HEARTBEAT.receiver(&node, 64).unwrap();
    let io = IO_COMMAND.client(&node).unwrap();
    let belt = BELT_COMMAND.client(&node).unwrap();
    let _driver = common::spawn(&domain, "modbus", &["service", "modbus", "--config", &config]);
    beat(&beats, "the driver ready", |b| b.state == sandcell_ipc::msg::ServiceState::Ready.code());

    // Inputs: the model's levels, the emergency-stop chain through its inverted contact.
    let idle = until(&io_states, "the first state", Duration::from_secs(10), |s| {
        s.link() == Some(IoLink::Ok)
    });
    for (input, on) in [
        (IoInput::GripperOpen, true),
        (IoInput::GripperClosed, false),
        (IoInput::PartPresent, true),
        (IoInput::AirOk, true),
        (IoInput::EstopClosed, true),
        (IoInput::DoorClosed, true),
        (IoInput::BackPlateExtended, false),
        (IoInput::Reset, false),
    ] {
        assert_eq!(idle.input(input), on, "{input:?}: {}", idle.describe());
    }
    // Every input, held the other way at the server, reads so through its point.
    for input in IoInput::ALL {
        let now = until(&io_states, "a state", Duration::from_secs(5), |_| true);
        let level = !now.input(*input);
        devices.send(&format!("hold {} {}", input.name(), u8::from(level)));
        until(&io_states, input.name(), Duration::from_secs(5), |s| s.input(*input) == level);
        devices.send(&format!("release {}", input.name()));
        until(&io_states, input.name(), Duration::from_secs(5), |s| s.input(*input) != level);
    }

    // Outputs: each set through the driver, confirmed by its read-back, and the model's
    // cylinders follow their valves.
    let set = |outputs: &[(IoOutput, bool)], id: u64| {
        let reply: DeviceReply =
            io.call(IoRequest::set(id, outputs), Duration::from_secs(5)).unwrap();
        assert_eq!(reply.status.code, ReplyCode::Ok.code(), "{}", reply.status.message.as_str());
    };
    for (k, output) in IoOutput::ALL.iter().enumerate() {
        let off = if *output == IoOutput::GripperClose {
            vec![(IoOutput::GripperOpen, false)]
        } else {
            vec![]
        };
        let mut on = off.clone();
        on.push((*output, true));
        set(&on, 10 + k as u64);
        let state = until(&io_states, output.name(), Duration::from_secs(5), |s| s.output(*output));
        assert!(state.output(*output), "{}", state.describe());
        set(&[(*output, false)], 20 + k as u64);
        until(&io_states, output.name(), Duration::from_secs(5), |s| !s.output(*output));
    }
    set(&[(IoOutput::GripperClose, true)], 30);
    until(&io_states, "gripper closed", Duration::from_secs(5), |s| {
        s.input(IoInput::GripperClosed) && !s.input(IoInput::GripperOpen)
    });
    set(&[(IoOutput::BackPlateExtend, true)], 31);
    until(&io_states, "plate extended", Duration::from_secs(5), |s| {
        s.input(IoInput::BackPlateExtended)
    });
    let both = io
        .call(IoRequest::set(32, &[(IoOutput::GripperOpen, true)]), Duration::from_secs(5))
        .unwrap();
    assert!(both.status.message.as_str().contains("both"), "{}", both.status.message.as_str());

    // The converter: set-point, run, the ramp to speed, a fault, its reset, stop.
    let call = |op: BeltOp, hz: f64, id: u64| -> DeviceReply {
        let request = BeltRequest { request_id: id, setpoint_hz: hz, op: op.code(), reserved: 0 };
        belt.call(request, Duration::from_secs(5)).unwrap()
    };
    let reply = call(BeltOp::SetSpeed, 50.0, 40);
    assert_eq!(reply.status.code, ReplyCode::Ok.code(), "{}", reply.status.message.as_str());
    until(&belt_states, "set-point", Duration::from_secs(5), |s| {
        (s.setpoint_hz - 50.0).abs() < 1e-9
    });
    assert_eq!(call(BeltOp::Run, 0.0, 41).status.code, ReplyCode::Ok.code());
    let ramping = until(&belt_states, "running", Duration::from_secs(5), BeltState::running);
    assert!(ramping.frequency_hz < 50.0, "{}", ramping.describe());
    let at_speed = until(&belt_states, "at speed", Duration::from_secs(10), BeltState::at_speed);
    assert!((at_speed.frequency_hz - 50.0).abs() <= 0.5, "{}", at_speed.describe());
    devices.send("fault 7");
    until(&belt_states, "fault", Duration::from_secs(5), |s| s.fault() == Some(7));
    let refused = call(BeltOp::Run, 0.0, 42);
    assert!(refused.status.message.as_str().contains("reset the fault"), "{:?}", refused.status);
    assert_eq!(call(BeltOp::ResetFault, 0.0, 43).status.code, ReplyCode::Ok.code());
    until(&belt_states, "reset", Duration::from_secs(5), |s| s.fault().is_none() && !s.running());
    assert_eq!(call(BeltOp::Stop, 0.0, 44).status.code, ReplyCode::Ok.code());
    let high = call(BeltOp::SetSpeed, 90.0, 45);
    assert!(high.status.message.as_str().contains("maximum of 60"), "{:?}", high.status);

    // Every exchange's round trip: the longest and the mean since the previous heartbeat.
    let timed = beat(&beats, "exchange times", |b| b.max_tick_ns > 0);
    assert!(timed.mean_tick_ns > 0 && timed.mean_tick_ns <= timed.max_tick_ns, "{timed:?}");
    assert_eq!(timed.fault.as_str(), "", "no fault while both answer");
}

#[test]
fn exceptions_slow_replies_and_a_wrong_map_are_named() {
    let domain = TestDomain::new("modbus-faults");
    let cell = modbus_cell("modbus-faults", |t| t);
    let mut devices = Devices::start(&cell.config());
    let node = create_node("modbus-test", domain.domain()).unwrap();
    let io_states = IO_STATE.receiver(&node, 64).unwrap();
    let beats = HEARTBEAT.receiver(&node, 64).unwrap();

    // A map that points at a discrete input the coupler does not have: refused at start.
    let wrong_cell = cell.0.join("wrong.toml");
    let good = std::fs::read_to_string(cell.config()).unwrap();
    let wrong = good
        .replace("door_closed = { discrete-input = 6 }", "door_closed = { discrete-input = 40 }");
    assert_ne!(wrong, good);
    std::fs::write(&wrong_cell, &wrong).unwrap();
    let wrong_driver = driver_config_of(&wrong, &cell.0.join("wrong-driver.toml"));
    let log = run_output(&domain, &["service", "modbus", "--config", &wrong_driver]);
    assert!(
        log.contains("inputs.door_closed (discrete input 40)")
            && log.contains("exception 0x02 (illegal data address)"),
        "{log}"
    );
    let wrong_cell = wrong_cell.display().to_string();
    let read = run_output(&domain, &["modbus", "read", "--config", &wrong_cell, "io"]);
    assert!(read.contains("air_ok") && read.contains("refused"), "{read}");
    assert!(read.contains("the device refuses 1 of the map's points"), "{read}");

    // An exception during operation, and a server that answers after 50 ms.
    let _driver =
        common::spawn(&domain, "modbus", &["service", "modbus", "--config", &driver_config(&cell)]);
    beat(&beats, "ready", |b| b.state == sandcell_ipc::msg::ServiceState::Ready.code());
    devices.send("refuse di 6");
    let named = beat(&beats, "the exception", |b| b.fault.as_str().contains("exception"));
    let text = named.fault.as_str();
    assert!(
        text.contains("the I/O module")
            && text.contains("read discrete inputs 0..=8")
            && text.contains("exception 0x02 (illegal data address)"),
        "{text}"
    );
    until(&io_states, "lost", Duration::from_secs(5), |s| s.link() == Some(IoLink::NoReply));
    // A request meanwhile: not carried out, and said so as the device's absence.
    let io = IO_COMMAND.client(&node).unwrap();
    let request = IoRequest::set(1, &[(IoOutput::CycleLamp, true)]);
    let reply: DeviceReply = io.call(request, Duration::from_secs(5)).unwrap();
    assert_eq!(reply.status.code, ReplyCode::Unavailable.code(), "{:?}", reply.status);
    assert!(reply.status.message.as_str().contains("lost after 3 missed polls"), "{reply:?}");
    devices.send("accept di 6");
    beat(&beats, "answering again", |b| b.fault.as_str().is_empty());
    until(&io_states, "back", Duration::from_secs(5), |s| s.link() == Some(IoLink::Ok));

    devices.send("slow 50");
    let slow = beat(&beats, "slow", |b| b.fault.as_str().contains("late"));
    let text = slow.fault.as_str();
    assert!(text.contains("no reply within 20 ms") && text.contains("a reply came"), "{text}");
    until(&io_states, "lost", Duration::from_secs(5), |s| s.link() == Some(IoLink::NoReply));
    devices.send("slow 0");
    beat(&beats, "answering again", |b| b.fault.as_str().is_empty());
}

/// `sandcell ARGS…` in `domain`: what it printed on stdout and stderr (within 20 s).
fn run_output(domain: &TestDomain, args: &[&str]) -> String {
    let mut command = Command::new(env!("CARGO_BIN_EXE_sandcell"));
    command.args(args).envs(domain.env()).stdin(Stdio::null());
    command.stdout(Stdio::piped()).stderr(Stdio::piped());
    let mut child = Started(command.spawn().unwrap());
    let deadline = Instant::now() + Duration::from_secs(20);
    while child.0.try_wait().unwrap().is_none() {
        assert!(Instant::now() < deadline, "sandcell {args:?} still runs");
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut out = String::new();
    std::io::Read::read_to_string(&mut child.0.stdout.take().unwrap(), &mut out).unwrap();
    std::io::Read::read_to_string(&mut child.0.stderr.take().unwrap(), &mut out).unwrap();
    out
}

#[test]
fn a_quick_batch_on_modbus_goes_on_after_the_server_is_killed_in_contact() {
    let domain = TestDomain::new("modbus-batch");
    let cell = modbus_cell("modbus-batch", |t| t);
    let config = cell.config();
    let devices = Devices::start(&config);
    let node = create_node("modbus-test", domain.domain()).unwrap();
    let states = CELL_STATE.receiver(&node, 16).unwrap();
    let io_states = IO_STATE.receiver(&node, 64).unwrap();
    let mut supervisor = common::spawn(&domain, "supervisor", &["run", "--config", &config]);

    // In contact on the third face: the servers die.
    until(&states, "sanding the third face", Duration::from_secs(300), |s: &CellState| {
        s.state() == Some(JobState::Sanding) && faces_done(&cell.journal()).len() >= 2
    });
    devices.kill();
    until(&io_states, "the module lost", Duration::from_secs(10), |s| {
        s.link() == Some(IoLink::NoReply)
    });
    until(&states, "the safe stop", Duration::from_secs(30), |s: &CellState| {
        s.state() == Some(JobState::SafeStop)
    });
    // Back: the cell resumes by itself.
    let _devices = Devices::start(&config);
    supervisor.wait_success(Duration::from_secs(400));
    cell.assert_watch_box_batch_done();
    let records = cell.journal();
    let incidents: Vec<(String, String)> = records
        .iter()
        .filter_map(|r| match r {
            Record::Incident { what, state, .. } if what.contains("does not answer") => {
                Some((state.clone(), what.clone()))
            }
            _ => None,
        })
        .collect();
    // The first: the loss in contact, a safe stop and the face from its transition.
    let (state, what) = incidents.first().unwrap_or_else(|| panic!("no incident: {records:?}"));
    assert!(
        matches!(state.as_str(), "sanding" | "retract")
            && what.contains("SafeStopThen(Transition)"),
        "{state}: {what}"
    );
    assert!(
        incidents.iter().any(|(_, what)| what.contains("lost after 3 missed polls")),
        "{incidents:?}"
    );
}
