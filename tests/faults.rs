//! Faults injected into a running quick batch by a seeded schedule: every service killed
//! (SIGKILL) at a random point of the batch, the simulator and the controller in contact; one
//! service stopped (SIGSTOP) so that it hangs; the supervisor killed and started again. The batch
//! completes, every face is in the journal exactly once and passed, every sample stream's breaks
//! are restarts of its publisher that the cell accounts for (no lost sample within one
//! publisher's life), no process outlives its supervisor, and nothing of the domain is left.
//!
//! The hardware drivers, which run only against their devices in a real-time cell, are killed
//! and hung in a second test, with the cell paused.
//!
//! `SANDCELL_FAULT_SEED=N cargo test --test faults` replays schedule N (the seed is printed).

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Debug;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::cell::{
    CellDir, alive, assert_none_left, faces_done, incidents, newest, note, pid_of, signal,
    wait_restarted,
};
use common::spawn;
use iceoryx2::prelude::ZeroCopySend;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sandcell_ipc::Domain;
use sandcell_ipc::msg::{JobState, Stamp, Stamped};
use sandcell_ipc::port::CellNode;
use sandcell_ipc::port::Receiver;
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::Topic;
use sandcell_ipc::services::{CELL_STATE, CONTROLLER_STATUS, JOINT_COMMAND, JOINT_STATE, WRENCH};
use sandcell_ipc::testing::TestDomain;
use sandcell_supervisor::journal::Record;

/// One cell at a time: the stream checks read 1 kHz streams that a second cell's load could
/// make a reader miss.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// What a fault does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Action {
    /// SIGKILL the service.
    Kill,
    /// SIGSTOP the service: it hangs until the supervisor finds its heartbeat silent.
    Stop,
    /// SIGKILL the supervisor, then start it again.
    KillSupervisor,
}

/// One fault of the schedule.
#[derive(Debug, Clone)]
struct Fault {
    action: Action,
    /// The service (none for the supervisor).
    victim: &'static str,
    /// Injected in this state …
    state: JobState,
    /// … once this many faces are done …
    after_faces: usize,
    /// … this long after the state was seen.
    delay: Duration,
}

/// The schedule of `seed`: each service killed once, one hang, one supervisor kill, at faces
/// drawn from the batch's 13 and delays of up to 300 ms into the state.
fn schedule(seed: u64) -> Vec<Fault> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let delay = |rng: &mut ChaCha8Rng| Duration::from_millis(rng.random_range(0..300));
    let mut faults = vec![
        Fault {
            action: Action::Kill,
            victim: "modeler",
            state: if rng.random_bool(0.5) { JobState::Scanning } else { JobState::Modeling },
            after_faces: 0,
            delay: delay(&mut rng),
        },
        Fault {
            action: Action::Kill,
            victim: "planner",
            state: JobState::Planning,
            after_faces: 0,
            delay: delay(&mut rng),
        },
    ];
    let in_batch = [
        (Action::Kill, "sim", JobState::Sanding),
        (Action::Kill, "controller", JobState::Sanding),
        (Action::Kill, "inspector", JobState::Inspecting),
        if rng.random_bool(0.5) {
            (Action::Stop, "controller", JobState::Sanding)
        } else {
            (Action::Stop, "inspector", JobState::Inspecting)
        },
        (
            Action::KillSupervisor,
            "",
            [JobState::Transition, JobState::Sanding, JobState::Inspecting][rng.random_range(0..3)],
        ),
    ];
    let mut later: Vec<Fault> = in_batch
        .into_iter()
        .map(|(action, victim, state)| Fault {
            action,
            victim,
            state,
            after_faces: rng.random_range(1..12),
            delay: delay(&mut rng),
        })
        .collect();
    later.sort_by_key(|f| f.after_faces);
    faults.extend(later);
    faults
}

/// Breaks in one sample stream, as a reader saw them.
#[derive(Debug, Default, Clone)]
struct StreamLog {
    samples: u64,
    /// The sequence number started again at a lower value: a new publisher.
    restarts: u64,
    /// Sequence numbers skipped within one publisher's life.
    lost: u64,
    last_seq: u64,
}

impl StreamLog {
    fn saw(&mut self, stamp: &Stamp) {
        self.samples += 1;
        if self.last_seq != 0 {
            if stamp.seq <= self.last_seq {
                self.restarts += 1;
            } else {
                self.lost += stamp.seq - self.last_seq - 1;
            }
        }
        self.last_seq = stamp.seq;
    }
}

/// What a reader saw of each 1 kHz stream so far.
type StreamLogs = Arc<Mutex<BTreeMap<&'static str, StreamLog>>>;

/// Reads the 1 kHz streams until `stop`, keeping what it saw of each in `logs`.
fn watch_streams(domain: Domain, stop: Arc<AtomicBool>, logs: StreamLogs) {
    fn drain<T: Debug + Copy + ZeroCopySend + Stamped>(
        receiver: &Receiver<T>,
        log: &mut StreamLog,
    ) {
        while let Ok(Some(sample)) = receiver.receive() {
            log.saw(sample.payload().stamp());
        }
    }
    fn open<T: Debug + Copy + ZeroCopySend + Stamped>(
        node: &CellNode,
        topic: &'static Topic<T>,
    ) -> Receiver<T> {
        topic.receiver(node, 1024).expect("a stream's receiver")
    }
    let node = create_node("fault-watch", &domain).unwrap();
    let joint_state = open(&node, &JOINT_STATE);
    let wrench = open(&node, &WRENCH);
    let command = open(&node, &JOINT_COMMAND);
    let status = open(&node, &CONTROLLER_STATUS);
    while !stop.load(Ordering::Relaxed) {
        {
            let mut logs = logs.lock().unwrap_or_else(|e| e.into_inner());
            drain(&joint_state, logs.entry("joint_state").or_default());
            drain(&wrench, logs.entry("wrench").or_default());
            drain(&command, logs.entry("joint_command").or_default());
            drain(&status, logs.entry("controller_status").or_default());
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// [`watch_streams`] in a thread of its own.
struct Watcher {
    stop: Arc<AtomicBool>,
    logs: StreamLogs,
    thread: std::thread::JoinHandle<()>,
}

impl Watcher {
    fn start(domain: &TestDomain) -> Watcher {
        let stop = Arc::new(AtomicBool::new(false));
        let logs = StreamLogs::default();
        let thread = {
            let (domain, stop, logs) = (domain.domain().clone(), Arc::clone(&stop), logs.clone());
            std::thread::spawn(move || watch_streams(domain, stop, logs))
        };
        Watcher { stop, logs, thread }
    }

    /// What it has seen of `stream` so far.
    fn seen(&self, stream: &str) -> StreamLog {
        let logs = self.logs.lock().unwrap_or_else(|e| e.into_inner());
        logs.get(stream).cloned().unwrap_or_default()
    }

    /// Stops it: what it saw of each stream.
    fn finish(self) -> BTreeMap<&'static str, StreamLog> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.join().unwrap();
        std::mem::take(&mut *self.logs.lock().unwrap_or_else(|e| e.into_inner()))
    }
}

/// Waits until the stream reader has seen wrenches of the force-sensor driver started after
/// `restarts` restarts (a new driver's sequence numbers start again, which the reader counts).
fn streaming_since(watcher: &Watcher, restarts: u64) {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let wrench = watcher.seen("wrench");
        assert!(wrench.restarts <= restarts, "more restarts of the wrench stream: {wrench:?}");
        if wrench.samples > 0 && wrench.restarts == restarts {
            return;
        }
        assert!(Instant::now() < deadline, "no wrench of the running driver: {wrench:?}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn a_batch_survives_a_seeded_schedule_of_killed_hung_and_restarted_processes() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let seed: u64 =
        std::env::var("SANDCELL_FAULT_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(20261215);
    let faults = schedule(seed);
    println!("fault schedule {seed} (SANDCELL_FAULT_SEED={seed} replays it):");
    for f in &faults {
        println!(
            "  {:?} {} in {:?} after {} faces + {} ms",
            f.action,
            if f.victim.is_empty() { "supervisor" } else { f.victim },
            f.state,
            f.after_faces,
            f.delay.as_millis()
        );
    }

    let domain = TestDomain::new("faults");
    let cell = CellDir::new("faults");
    let config = cell.config();
    let watcher = Watcher::start(&domain);
    let node = create_node("fault-injector", domain.domain()).unwrap();
    let states = CELL_STATE.receiver(&node, 16).unwrap();
    let mut last = None;
    let mut supervisor = spawn(&domain, "supervisor", &["run", "--config", &config]);
    // Every pid a service of the cell had, for the orphan check.
    let mut pids_seen: BTreeSet<u32> = BTreeSet::new();
    // Restarts per service within each supervisor's life (its own count), summed.
    let mut restarts_before: BTreeMap<String, u32> = BTreeMap::new();
    let mut restarts_now: BTreeMap<String, u32> = BTreeMap::new();
    let mut supervisor_starts = 1;

    for fault in &faults {
        let deadline = Instant::now() + Duration::from_secs(300);
        let state = loop {
            assert!(Instant::now() < deadline, "never reached {fault:?}");
            if let Some(end @ Record::BatchEnded { .. }) = cell.journal().last() {
                panic!("the batch ended before {fault:?}: {end:?}");
            }
            if let Some(s) = newest(&states, &mut last, Duration::from_millis(20)) {
                note(&s, &mut pids_seen, &mut restarts_now);
                if s.state() == Some(fault.state)
                    && faces_done(&cell.journal()).len() >= fault.after_faces
                    && (fault.victim.is_empty() || pid_of(&s, fault.victim) != 0)
                {
                    break s;
                }
            }
        };
        std::thread::sleep(fault.delay);
        let at = newest(&states, &mut last, Duration::ZERO).and_then(|s| s.state());
        match fault.action {
            Action::Kill | Action::Stop => {
                let pid = pid_of(&state, fault.victim);
                signal(
                    pid,
                    if fault.action == Action::Kill { libc::SIGKILL } else { libc::SIGSTOP },
                );
                println!("{:?} {} (pid {pid}) in {at:?}", fault.action, fault.victim);
                // Back: a new process of the service with a fresh heartbeat.
                let (seen, restarts) = (&mut pids_seen, &mut restarts_now);
                wait_restarted(&states, &mut last, seen, restarts, fault.victim, pid);
            }
            Action::KillSupervisor => {
                let services: Vec<u32> = state.services().iter().map(|s| s.pid).collect();
                signal(supervisor.pid(), libc::SIGKILL);
                println!("SIGKILL supervisor (pid {}) in {at:?}", supervisor.pid());
                let deadline = Instant::now() + Duration::from_secs(2);
                while services.iter().any(|p| alive(*p)) {
                    assert!(Instant::now() < deadline, "services outlived the supervisor");
                    std::thread::sleep(Duration::from_millis(20));
                }
                supervisor.wait_exit(Duration::from_secs(5));
                for (name, n) in std::mem::take(&mut restarts_now) {
                    *restarts_before.entry(name).or_default() += n;
                }
                last = None;
                supervisor = spawn(&domain, "supervisor", &["run", "--config", &config]);
                supervisor_starts += 1;
            }
        }
    }

    // The rest of the batch, watching the pids and restart counts on the way.
    let deadline = Instant::now() + Duration::from_secs(600);
    loop {
        if let Some(s) = newest(&states, &mut last, Duration::from_millis(100)) {
            note(&s, &mut pids_seen, &mut restarts_now);
        }
        if matches!(cell.journal().last(), Some(Record::BatchEnded { .. })) {
            break;
        }
        assert!(Instant::now() < deadline, "the batch did not end");
    }
    supervisor.wait_success(Duration::from_secs(60));
    let streams = watcher.finish();
    drop(states);
    drop(node);

    // The journal: done, every face exactly once and passed, a resume after the supervisor's kill.
    let records = cell.journal();
    assert!(
        matches!(records.last(), Some(Record::BatchEnded { how, .. }) if how == "done"),
        "{:?}",
        records.last()
    );
    assert!(records.iter().any(|r| matches!(r, Record::Resumed { .. })), "no resume recorded");
    let done = faces_done(&records);
    // Faces by where they are on the part: a re-scan after a resume may number them otherwise.
    let faces: BTreeSet<usize> = common::cell::part_faces_done(&records).into_iter().collect();
    assert_eq!(done.len(), 13, "{done:?}");
    assert_eq!(faces.len(), 13, "a face done twice: {done:?}");
    assert!(done.iter().all(|(_, passed)| *passed), "{done:?}");
    let incidents = incidents(&records);
    for fault in faults.iter().filter(|f| f.action != Action::KillSupervisor) {
        assert!(
            incidents.iter().any(|(service, _)| service == fault.victim),
            "no incident of {} in the journal: {incidents:#?}",
            fault.victim
        );
    }
    println!("incidents: {incidents:#?}");

    // Streams: every break is a restart of its publisher that the cell counted.
    for (name, n) in restarts_now {
        *restarts_before.entry(name).or_default() += n;
    }
    let publisher = |stream: &str| {
        if stream.starts_with("joint_state") || stream == "wrench" { "sim" } else { "controller" }
    };
    for (stream, log) in &streams {
        let service = publisher(stream);
        let accounted = restarts_before.get(service).copied().unwrap_or(0) + supervisor_starts - 1;
        println!(
            "{stream}: {} samples, {} restarts of {service} (the cell counted {accounted}), {} lost",
            log.samples, log.restarts, log.lost
        );
        assert!(log.samples > 10_000, "{stream}: {log:?}");
        assert_eq!(log.lost, 0, "{stream}: samples lost within one publisher's life");
        assert!(log.restarts <= u64::from(accounted), "{stream}: a restart the cell did not count");
        let injected = faults
            .iter()
            .filter(|f| f.victim == service || f.action == Action::KillSupervisor)
            .count() as u64;
        assert!(
            log.restarts >= injected,
            "{stream}: {} restarts for {injected} faults",
            log.restarts
        );
    }

    // No orphan, nothing left.
    assert_none_left(&pids_seen);
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
    println!(
        "{} service processes over the batch, none left; nothing of the domain left",
        pids_seen.len()
    );
}

/// The hardware drivers (a Net F/T force-sensor driver against a fake device, a file scanner)
/// killed and hung in a real-time cell that waits paused: each is found dead or hung, restarted
/// and journalled; the wrench stream's only breaks are the driver's restarts; no process is
/// left and nothing of the domain.
#[test]
fn killed_and_hung_drivers_are_restarted_and_their_streams_resume() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    use sandcell_ipc::services::SENSOR_STATUS;
    use sandcell_pointcloud::{Cloud, pcd};

    let fake =
        sandcell_netft::fake::FakeNetFt::start("127.0.0.1:0".parse().unwrap(), 1000).unwrap();
    let domain = TestDomain::new("drivers");
    let cell = CellDir::with("drivers", |text| {
        text.replace("clock = \"lockstep\"", "clock = \"realtime\"")
            .replace(
                "[devices.sensor]\nbackend = \"sim\"",
                &format!(
                    "[devices.sensor]\nbackend = \"netft\"\nnetft = {{ address = \"{}\", bind = \
                     \"127.0.0.1:0\", http-port = {} }}\n\n[services.sensor]\nbuiltin = \"netft\"",
                    fake.addr(),
                    fake.http_addr().port()
                ),
            )
            .replace(
                "[devices.scanner]\nbackend = \"sim\"",
                "[devices.scanner]\nbackend = \"files\"\nfiles = { folder = \"scans\" }\n\n\
                 [services.scanner]\nbuiltin = \"scanner-files\"",
            )
    });
    let scans = cell.0.join("scans");
    std::fs::create_dir_all(&scans).unwrap();
    let mut view = Cloud::default();
    for i in 0..2000 {
        view.push([0.3 + i as f32 * 1e-5, 0.0, 0.3], 0.5);
    }
    pcd::write_pcd(&scans.join("v0.pcd"), &view, pcd::Encoding::Binary).unwrap();
    std::fs::write(scans.join("views.toml"), "[[view]]\nfile = \"v0.pcd\"\nq = [0, 0, 0, 0]\n")
        .unwrap();
    let config = cell.config();
    assert!(std::fs::read_to_string(&config).unwrap().contains("scanner-files"));

    let watcher = Watcher::start(&domain);
    let node = create_node("fault-injector", domain.domain()).unwrap();
    let states = CELL_STATE.receiver(&node, 16).unwrap();
    let sensor_status = SENSOR_STATUS.receiver(&node, 16).unwrap();
    let mut last = None;
    let mut supervisor = spawn(&domain, "supervisor", &["run", "--config", &config, "--paused"]);
    let mut pids_seen: BTreeSet<u32> = BTreeSet::new();
    let mut restarts: BTreeMap<String, u32> = BTreeMap::new();
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        assert!(Instant::now() < deadline, "never paused with both drivers running");
        if let Some(s) = newest(&states, &mut last, Duration::from_millis(50)) {
            note(&s, &mut pids_seen, &mut restarts);
            if s.state() == Some(JobState::Paused)
                && pid_of(&s, "sensor") != 0
                && pid_of(&s, "scanner") != 0
            {
                break;
            }
        }
    }
    let faults = [("sensor", libc::SIGKILL), ("sensor", libc::SIGSTOP), ("scanner", libc::SIGKILL)];
    let mut sensor_faults = 0;
    for (victim, sig) in faults {
        // Streaming before each fault: the stream reader has seen the running driver's wrenches
        // (a reader may never get the samples of a publisher that is gone), so each restart of
        // the driver shows in the stream.
        streaming_since(&watcher, sensor_faults);
        if victim == "sensor" {
            sensor_faults += 1;
        }
        let pid = pid_of(&last.unwrap(), victim);
        signal(pid, sig);
        println!("signal {sig} to {victim} (pid {pid})");
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            assert!(Instant::now() < deadline, "{victim} not restarted");
            if let Some(s) = newest(&states, &mut last, Duration::from_millis(50)) {
                note(&s, &mut pids_seen, &mut restarts);
                let new = pid_of(&s, victim);
                let healthy = s.services().iter().any(|h| {
                    h.name.as_str() == victim
                        && h.health == sandcell_ipc::msg::Health::Healthy.code()
                });
                // Back, and ready (the sensor biased and streaming): the next fault hits a
                // running driver.
                if new != 0 && new != pid && alive(new) && healthy {
                    break;
                }
            }
        }
        assert!(!alive(pid), "{victim} (pid {pid}) outlived its fault");
    }
    // The restarted driver streams again: its wrenches, and a fresh status from it.
    streaming_since(&watcher, sensor_faults);
    while sensor_status.receive().unwrap().is_some() {}
    let deadline = Instant::now() + Duration::from_secs(5);
    let status = loop {
        if let Some(sample) = sensor_status.receive().unwrap() {
            break *sample.payload();
        }
        assert!(
            Instant::now() < deadline,
            "no status from the restarted driver: {:?}",
            fake.stats()
        );
        sensor_status.wait(Duration::from_millis(20)).unwrap();
    };
    assert!(status.received > 0, "{status:?}");
    assert!(fake.stats().streaming);

    let (ok, text) = common::cell::cell_command(&domain, &config, &["abort"]);
    assert!(ok, "{text}");
    let _ = supervisor.wait_exit(Duration::from_secs(60));
    let streams = watcher.finish();
    drop((states, sensor_status, node));

    let incidents = incidents(&cell.journal());
    println!("incidents: {incidents:#?}");
    let count = |service: &str| incidents.iter().filter(|(s, _)| s == service).count();
    assert_eq!(count("sensor"), 2, "{incidents:#?}");
    assert_eq!(count("scanner"), 1, "{incidents:#?}");
    assert!(
        incidents.iter().any(|(s, what)| s == "sensor" && what.contains("no heartbeat")),
        "the stopped driver is found hung by its silent heartbeat: {incidents:#?}"
    );
    let wrench = &streams["wrench"];
    println!(
        "wrench: {} samples, {} restarts of the driver (the cell counted {}), {} lost",
        wrench.samples,
        wrench.restarts,
        restarts.get("sensor").copied().unwrap_or(0),
        wrench.lost
    );
    assert_eq!(wrench.restarts, 2, "{wrench:?}");
    assert_eq!(u64::from(restarts.get("sensor").copied().unwrap_or(0)), 2);
    assert_eq!(wrench.lost, 0, "{wrench:?}");
    assert_none_left(&pids_seen);
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
}
