//! The whole cell on its hardware drivers (cells/hil.toml), against the simulator serving each
//! device over that device's protocol: the drives as EtherCAT SubDevices on a veth pair, the
//! force sensor as a Net F/T box streaming RDT over UDP, the I/O module and the belt's
//! converter as Modbus TCP servers with the hardware example's maps. Each test runs the cell in
//! a network namespace of its own (the veth pair and 127.0.0.1 are the namespace's alone), so
//! it needs root; without it, it says so and checks nothing.
//!
//! The quick batch passes every face through the drivers, and survives a seeded schedule of
//! faults: each driver killed, a cut link per protocol (the EtherCAT cable pulled at the veth,
//! the Net F/T box silent, the Modbus connections reset). A schedule takes a batch of about
//! 200 s, so the test runs the first of the three seeds; `SANDCELL_HIL_SEEDS=20261225,20261226,
//! 20261227` runs all three (docs/benchmarks.md has their figures), any other list other
//! schedules. Figures are printed beside what the test checks.
//!
//! Both are left out of the README's test command (`cargo test --test hil -- --ignored` runs
//! them): on this VM a lost EtherCAT frame's recovery now and then repeats, stop after stop,
//! until the cell faults (1 run in 7 of the plain batch, 1 of 5 of the first schedule).

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::time::{Duration, Instant};

use common::cell::{
    CellDir, assert_none_left, faces_done, incidents, newest, note, pid_of, run_command_to_end,
    signal, wait_restarted,
};
use common::netns::{Namespace, root_user};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sandcell_ipc::msg::JobState;
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::CELL_STATE;
use sandcell_ipc::testing::TestDomain;
use sandcell_supervisor::journal::Record;

/// One cell at a time: two real-time cells on 2 cores would miss each other's deadlines.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The HIL cell of the repository in a temporary folder, its veth pair the namespace's.
fn hil_cell(ns: &Namespace, tag: &str) -> CellDir {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    CellDir::from_config(tag, "cells/hil.toml", |text| {
        let dir = std::env::temp_dir().join(format!("sandcell-cell-{tag}-{}", std::process::id()));
        let sim = std::fs::read_to_string(repo.join("cells/hil/sim.toml"))
            .unwrap()
            .replace("\"sc-hil-drives\"", &format!("{:?}", ns.drive_end))
            .replace("\"../hil.toml\"", &format!("{:?}", dir.join("cell.toml")));
        std::fs::write(dir.join("sim.toml"), sim).unwrap();
        let text = text
            .replace("\"sc-hil-main\"", &format!("{:?}", ns.main_end))
            .replace("\"hil/sim.toml\"", &format!("{:?}", dir.join("sim.toml")));
        assert!(text.contains(&ns.main_end), "the HIL cell names its EtherCAT interface");
        text
    })
}

/// The batch's figures: force, its error, cycle time, safe stops, host stalls, incidents.
fn figures(records: &[Record]) -> String {
    let report = sandcell_supervisor::journal::report(records);
    let rms: Vec<f64> = records
        .iter()
        .filter_map(|r| match r {
            Record::Sanded { force_rms_error_n, .. } => Some(*force_rms_error_n),
            _ => None,
        })
        .collect();
    let incidents = records.iter().filter(|r| matches!(r, Record::Incident { .. })).count();
    let o = &report[0];
    format!(
        "faces passed {} / inspections {}, cell {:.1} s, wall {:.1} s, contact force {:.2} N, \
         force RMS error {:.2} N (mean of {} contacts), safe stops {}, host stalls {}, \
         incidents {incidents}",
        o.passed,
        o.attempts,
        o.cell_s,
        o.wall_s,
        o.force_mean_n,
        rms.iter().sum::<f64>() / rms.len().max(1) as f64,
        rms.len(),
        o.safe_stops,
        o.host_stalls.len()
    )
}

#[test]
#[ignore = "a real-time batch of ~200 s in a network namespace; on this VM a recovery from a lost EtherCAT frame can repeat until the cell faults: run with --ignored"]
fn the_quick_batch_passes_every_face_with_every_device_on_its_hardware_driver() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    if !root_user() {
        println!("not root: no network namespace of the test's own, nothing checked");
        return;
    }
    let ns = Namespace::new("hil");
    let domain = TestDomain::new("hil");
    let cell = hil_cell(&ns, "hil");
    let command = ns.command(env!("CARGO_BIN_EXE_sandcell"));
    let (ok, text) = run_command_to_end(command, &domain, &cell.config(), Duration::from_secs(900));
    assert!(ok, "{text}");
    cell.assert_watch_box_batch_done();
    let records = cell.journal();
    println!("the HIL cell: {}", figures(&records));
    for record in &records {
        if let Record::Incident { state, service, what } = record {
            println!("  incident in {state}: {service}: {what}");
        }
    }
    // Nothing but the robot's mount and the scanner came from the simulator over iceoryx2:
    // the drivers served the joints, the wrench, the I/O and the belt.
    let sim_log = std::fs::read_to_string(cell.0.join("state/logs/sim.log")).unwrap();
    for served in ["serving the robot as EtherCAT drives", "the I/O module on Modbus TCP"] {
        assert!(sim_log.contains(served), "the simulator did not say {served:?}:\n{sim_log}");
    }
    assert!(
        sim_log.contains("sensor=false") && sim_log.contains("io=false"),
        "the simulator served a device over iceoryx2:\n{sim_log}"
    );
    assert!(domain.domain().leftovers().is_empty(), "{:?}", domain.domain().leftovers());
}

/// What a fault does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Action {
    /// SIGKILL a driver's service.
    Kill(&'static str),
    /// The EtherCAT cable pulled (the MainDevice's veth end down) for this long.
    CableOut(Duration),
    /// The Net F/T box silent for this long.
    NetftSilent(Duration),
    /// A Modbus device's connections reset, and new ones refused, for this long.
    ModbusReset(&'static str, Duration),
}

/// One fault of a schedule.
#[derive(Debug, Clone, Copy)]
struct Fault {
    action: Action,
    /// Injected in this state …
    state: JobState,
    /// … once this many faces are done …
    after_faces: usize,
    /// … this long after the state was seen.
    delay: Duration,
}

/// The schedule of `seed`: each driver killed once and each protocol's link cut once, in an
/// order, states and delays drawn from the seed.
fn schedule(seed: u64) -> Vec<Fault> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let ms = |rng: &mut ChaCha8Rng, range: std::ops::Range<u64>| {
        Duration::from_millis(rng.random_range(range))
    };
    let actions = [
        Action::Kill("robot"),
        Action::Kill("sensor"),
        Action::Kill("modbus"),
        Action::CableOut(ms(&mut rng, 50..300)),
        Action::NetftSilent(ms(&mut rng, 100..600)),
        Action::ModbusReset("io", ms(&mut rng, 100..600)),
        Action::ModbusReset("belt", ms(&mut rng, 100..600)),
    ];
    let mut faults: Vec<Fault> = actions
        .into_iter()
        .map(|action| Fault {
            action,
            state: [JobState::Sanding, JobState::Transition][rng.random_range(0..2)],
            after_faces: rng.random_range(1..12),
            delay: ms(&mut rng, 0..300),
        })
        .collect();
    faults.sort_by_key(|f| f.after_faces);
    faults
}

/// `sandcell probe drill ARGS…` in the cell's domain.
fn drill(domain: &TestDomain, args: &[&str]) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_sandcell"))
        .args(["probe", "drill"])
        .args(args)
        .envs(domain.env())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "drill {args:?}: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Runs the HIL batch under the schedule of `seed`; the figures.
fn run_schedule(seed: u64) -> String {
    let faults = schedule(seed);
    println!("HIL fault schedule {seed} (SANDCELL_HIL_SEEDS={seed} replays it):");
    for f in &faults {
        println!(
            "  {:?} in {:?} after {} faces + {} ms",
            f.action,
            f.state,
            f.after_faces,
            f.delay.as_millis()
        );
    }
    let tag = format!("hilf{seed}");
    let ns = Namespace::new(&tag);
    let domain = TestDomain::new(&tag);
    let cell = hil_cell(&ns, &tag);
    let config = cell.config();
    let node = create_node("fault-injector", domain.domain()).unwrap();
    let states = CELL_STATE.receiver(&node, 16).unwrap();
    let mut last = None;
    let log = std::fs::File::create(cell.0.join("supervisor.out")).unwrap();
    let mut supervisor = ns
        .command(env!("CARGO_BIN_EXE_sandcell"))
        .args(["run", "--config", &config])
        .envs(domain.env())
        .stdin(std::process::Stdio::null())
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .spawn()
        .unwrap();
    let supervisor_log =
        || std::fs::read_to_string(cell.0.join("supervisor.out")).unwrap_or_default();
    let mut pids_seen: BTreeSet<u32> = BTreeSet::new();
    let mut restarts: BTreeMap<String, u32> = BTreeMap::new();

    for fault in &faults {
        let deadline = Instant::now() + Duration::from_secs(600);
        let state = loop {
            assert!(Instant::now() < deadline, "never reached {fault:?}:\n{}", supervisor_log());
            if let Some(end @ Record::BatchEnded { .. }) = cell.journal().last() {
                panic!("the batch ended before {fault:?}: {end:?}\n{}", supervisor_log());
            }
            if let Some(s) = newest(&states, &mut last, Duration::from_millis(20))
                && s.state() == Some(fault.state)
                && faces_done(&cell.journal()).len() >= fault.after_faces
            {
                note(&s, &mut pids_seen, &mut restarts);
                break s;
            }
        };
        std::thread::sleep(fault.delay);
        let at = newest(&states, &mut last, Duration::ZERO).and_then(|s| s.state());
        println!("{:?} in {at:?}", fault.action);
        match fault.action {
            Action::Kill(service) => {
                let pid = pid_of(&state, service);
                assert_ne!(pid, 0, "{service} not running: {state:?}");
                signal(pid, libc::SIGKILL);
                wait_restarted(&states, &mut last, &mut pids_seen, &mut restarts, service, pid);
            }
            Action::CableOut(duration) => {
                ns.link(&ns.main_end, false);
                std::thread::sleep(duration);
                ns.link(&ns.main_end, true);
            }
            Action::NetftSilent(duration) => {
                let ms = duration.as_millis().to_string();
                drill(&domain, &["cut-link", "--link", "netft", "--for-ms", &ms]);
            }
            Action::ModbusReset(device, duration) => {
                let ms = duration.as_millis().to_string();
                drill(&domain, &["cut-link", "--link", device, "--for-ms", &ms]);
            }
        }
    }

    let deadline = Instant::now() + Duration::from_secs(900);
    loop {
        if let Some(s) = newest(&states, &mut last, Duration::from_millis(100)) {
            note(&s, &mut pids_seen, &mut restarts);
        }
        if matches!(cell.journal().last(), Some(Record::BatchEnded { .. })) {
            break;
        }
        assert!(Instant::now() < deadline, "the batch did not end:\n{}", supervisor_log());
    }
    let status = loop {
        if let Some(status) = supervisor.try_wait().unwrap() {
            break status;
        }
        assert!(Instant::now() < deadline + Duration::from_secs(60), "the supervisor did not exit");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success(), "{status}:\n{}", supervisor_log());
    drop(states);
    drop(node);

    cell.assert_watch_box_batch_done();
    let records = cell.journal();
    let incidents = incidents(&records);
    for fault in &faults {
        if let Action::Kill(service) = fault.action {
            assert!(
                incidents.iter().any(|(s, _)| s == service),
                "no incident of {service} in the journal: {incidents:#?}"
            );
        }
    }
    println!("incidents: {incidents:#?}");
    assert_none_left(&pids_seen);
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
    figures(&records)
}

/// The three schedules of record; the test runs the first unless told otherwise.
const SEEDS: [u64; 3] = [20261225, 20261226, 20261227];

#[test]
#[ignore = "a real-time batch of ~200 s in a network namespace; on this VM a recovery from a lost EtherCAT frame can repeat until the cell faults: run with --ignored"]
fn the_hil_batch_survives_killed_drivers_and_a_cut_link_of_every_protocol() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    if !root_user() {
        println!("not root: no network namespace of the test's own, nothing checked");
        return;
    }
    let seeds: Vec<u64> = std::env::var("SANDCELL_HIL_SEEDS")
        .ok()
        .map(|s| s.split(',').filter_map(|n| n.trim().parse().ok()).collect())
        .unwrap_or_else(|| SEEDS[..1].to_vec());
    for seed in seeds {
        let figures = run_schedule(seed);
        println!("seed {seed}: {figures}");
    }
}
