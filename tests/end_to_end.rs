//! Whole batches through every real service (scan → model → plan → sand → inspect), checked
//! in the journal: a batch of three watch boxes in lockstep, the simulator's second object (the
//! hex box), and one watch box in real time (1 kHz on the wall clock, the 1 kHz processes at
//! SCHED_FIFO where the machine grants it). The quick cell's coat wears ten times faster than
//! the default cell's, so each face is sanded for 5 s. In real time the controller is stopped
//! for 20 ms in contact and a stray publishes joint commands for two faces; the drives brake,
//! the face is recovered, and the simulator obeys only the controller. An object with a face the
//! cell cannot reach (an overhang) is sanded everywhere else, across a stop and a resume, and
//! reported as `sandcell run --json` events.

mod common;

use std::collections::BTreeSet;
use std::path::Path;
use std::sync::Mutex;
use std::time::Duration;

use common::cell::{CellDir, faces_done, wait_for};
use common::spawn;
use sandcell_ipc::testing::TestDomain;
use sandcell_supervisor::journal::Record;

/// One batch at a time: each uses both cores, and the real-time one needs them.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// What the journal of a finished batch says, checked for completeness.
struct Batch {
    records: Vec<Record>,
}

/// Runs the quick cell changed by `edit` to its end.
fn run_batch(tag: &str, edit: impl FnOnce(String) -> String) -> Batch {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let domain = TestDomain::new(tag);
    let cell = CellDir::with(tag, edit);
    let config = cell.config();
    let mut supervisor = spawn(&domain, "supervisor", &["run", "--config", &config]);
    supervisor.wait_success(Duration::from_secs(1200));
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
    Batch { records: cell.journal() }
}

impl Batch {
    /// Checks the journal of a batch of `objects` objects with `faces` sandable faces each:
    /// started, every object started, planned, every face done once and passed, every object
    /// done, ended "done"; every contact at 25 N on average. Prints the figures.
    fn check(&self, objects: u32, faces: usize) {
        let r = &self.records;
        // The journal's first record names its writer; the batch's first one starts it.
        let first = r.iter().find(|x| !matches!(x, Record::Opened { .. }));
        assert!(matches!(first, Some(Record::BatchStarted { .. })), "{first:?}");
        assert!(
            matches!(r.last(), Some(Record::BatchEnded { how, .. }) if how == "done"),
            "{:?}",
            r.last()
        );
        for object in 0..objects {
            let started = r
                .iter()
                .filter(|x| matches!(x, Record::ObjectStarted { object: o } if *o == object));
            assert_eq!(started.count(), 1, "object {object} started once");
            assert!(
                r.iter().any(|x| matches!(x, Record::Planned { object: o, .. } if *o == object)),
                "object {object} planned"
            );
            let done: Vec<(u32, bool)> = r
                .iter()
                .filter_map(|x| match x {
                    Record::FaceDone { object: o, face, passed, .. } if *o == object => {
                        Some((*face, *passed))
                    }
                    _ => None,
                })
                .collect();
            let unique: BTreeSet<u32> = done.iter().map(|(f, _)| *f).collect();
            assert_eq!(done.len(), faces, "object {object}: {done:?}");
            assert_eq!(unique.len(), faces, "object {object}: a face done twice: {done:?}");
            let failures: Vec<String> = r
                .iter()
                .filter_map(|x| match x {
                    Record::Inspected {
                        object: o,
                        face,
                        attempt,
                        passed: false,
                        reasons,
                        displacement_mm,
                        ..
                    } if *o == object => Some(format!(
                        "face {face} attempt {attempt}: {reasons} ({displacement_mm:.3} mm)"
                    )),
                    _ => None,
                })
                .collect();
            assert!(
                done.iter().all(|(_, passed)| *passed),
                "object {object}: {done:?}: {failures:#?}"
            );
            let (cell_s, wall_s) = r
                .iter()
                .find_map(|x| match x {
                    Record::ObjectDone { object: o, cell_s, wall_s } if *o == object => {
                        Some((*cell_s, *wall_s))
                    }
                    _ => None,
                })
                .unwrap_or_else(|| panic!("object {object} not done"));
            let inspections = r
                .iter()
                .filter(|x| matches!(x, Record::Inspected { object: o, .. } if *o == object))
                .count();
            println!(
                "object {}: {faces} faces passed in {inspections} inspections, {cell_s:.1} s cell \
                 time, {wall_s:.1} s wall time",
                object + 1
            );
            assert!(cell_s > 0.0 && wall_s > 0.0);
        }
        let forces: Vec<f64> = r
            .iter()
            .filter_map(|x| match x {
                Record::Sanded { force_mean_n, .. } => Some(*force_mean_n),
                _ => None,
            })
            .collect();
        assert!(forces.len() >= faces * objects as usize);
        assert!(forces.iter().all(|f| (f + 25.0).abs() < 1.0), "{forces:?}");
        let incidents = r.iter().filter(|x| matches!(x, Record::Incident { .. })).count();
        println!(
            "{} contacts at 25 N (mean of means {:.2} N), {incidents} incidents",
            forces.len(),
            forces.iter().sum::<f64>() / forces.len() as f64
        );
    }
}

fn sandable_faces(object_file: &str) -> usize {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("objects").join(object_file);
    let object = sandcell_sim::object::Object::load(&path).unwrap();
    object.faces.iter().filter(|f| f.sandable).count()
}

#[test]
fn a_batch_of_three_watch_boxes_in_lockstep_passes_every_face() {
    let batch = run_batch("e2ethree", |t| t.replace("objects = 1", "objects = 3"));
    batch.check(3, sandable_faces("watch_box.toml"));
}

#[test]
fn the_simulators_second_object_the_hex_box_passes_every_face() {
    let batch = run_batch("e2ehex", |t| t.replace("watch_box.toml", "hex_box.toml"));
    batch.check(1, sandable_faces("hex_box.toml"));
}

/// One watch box in real time. On a host that stalls the cell now and then (the virtual
/// machine of docs/benchmarks.md stalls it for several milliseconds) the simulator slips its
/// cell time over its own stalls, and a safe stop the host alone caused (a late command or
/// state) is recovered against its own budget: the batch passes every face. In contact the
/// controller is stopped for 20 ms: the drives brake within 5 ms of its last command and the
/// face is recovered.
#[test]
fn one_watch_box_in_real_time_passes_every_face_through_a_controller_stopped_in_contact() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let domain = TestDomain::new("e2ert");
    let cell =
        CellDir::with("e2ert", |t| t.replace("clock = \"lockstep\"", "clock = \"realtime\""));
    let config = cell.config();
    let mut supervisor = spawn(&domain, "supervisor", &["run", "--config", &config]);
    wait_for("a face done", Duration::from_secs(600), || {
        !faces_done(&cell.journal()).is_empty() || supervisor.exited()
    });
    let state = sandcell_supervisor::control::cell_state(domain.domain(), Duration::from_secs(5));
    let controller = state
        .ok()
        .and_then(|s| s.services().iter().find(|s| s.name.as_str() == "controller").map(|s| s.pid));
    let braked_after = controller.map(|pid| stop_in_contact(&domain, pid, &mut supervisor));
    // A stray publishing joint commands for two faces: a real-time drive takes commands as they
    // come, so only its check of the publisher keeps it to the controller's.
    let stray = common::stray::Stray::start(&domain);
    let done = faces_done(&cell.journal()).len();
    wait_for("two more faces done", Duration::from_secs(600), || {
        faces_done(&cell.journal()).len() >= done + 2 || supervisor.exited()
    });
    let sent = stray.stop();
    let status = supervisor.wait_exit(Duration::from_secs(1200));
    let batch = Batch { records: cell.journal() };
    let me = std::process::id();
    let (publishers, reports) =
        common::stray::sim_publishers(&cell.0.join("state/logs/sim.log"), me);
    println!("the stray sent {sent} joint commands; the simulator counted {publishers:?}");
    assert!(sent > 0, "the stray sent nothing");
    assert_eq!(reports, 1, "the stray reported once in the simulator's log");
    let stray = publishers.iter().find(|p| p.0 == me).expect("the stray counted");
    assert!(!stray.1 && stray.2 > 0 && stray.2 <= sent, "{publishers:?}");
    // The controller's publisher, and a restarted controller's: never the stray's.
    let obeyed: Vec<u32> = publishers.iter().filter(|p| p.1).map(|p| p.0).collect();
    assert!(
        !obeyed.contains(&me) && controller.is_some_and(|c| obeyed.contains(&c)),
        "the controller ({controller:?}) obeyed, the stray ({me}) not: {publishers:?}"
    );
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
    let incidents: Vec<&str> = batch
        .records
        .iter()
        .filter_map(|r| match r {
            Record::Incident { what, .. } if what.contains("segment") => Some(what.as_str()),
            _ => None,
        })
        .collect();
    let host = sandcell_supervisor::journal::HOST_STALL_PREFIX;
    let stalls = incidents.iter().filter(|what| what.starts_with(host)).count();
    println!(
        "safe stops on the way: {} ({stalls} host stalls); the drives braked {:?} ms after the \
         stopped controller's last command",
        incidents.len(),
        braked_after
    );
    let braked_after = braked_after.expect("the controller's pid in the cell state");
    assert!(braked_after <= 5 + 1, "braked {braked_after} ms after the last command's state");
    assert!(
        incidents.iter().any(|what| what.starts_with(host) && what.contains("drive watchdog")),
        "the stopped controller's stop is journalled as a host stall: {incidents:?}"
    );
    for what in &incidents {
        assert!(what.starts_with(host), "a safe stop for another cause than the host: {what}");
    }
    assert!(status.success(), "the batch did not finish: {:?}", batch.records.last());
    batch.check(1, sandable_faces("watch_box.toml"));
}

/// Once the robot presses on a face, stops the controller (`pid`) for 20 ms; how many ticks
/// (ms of cell time) after the joint state its last command answered the drives braked.
fn stop_in_contact(domain: &TestDomain, pid: u32, supervisor: &mut common::Proc) -> u64 {
    use sandcell_ipc::msg::{ControlPhase, drive_flags};
    use sandcell_ipc::services::{CONTROLLER_STATUS, JOINT_COMMAND, JOINT_STATE};
    let node = sandcell_ipc::runtime::create_node("test-stopper", domain.domain()).unwrap();
    let status = CONTROLLER_STATUS.receiver(&node, 64).unwrap();
    let states = JOINT_STATE.receiver(&node, 4096).unwrap();
    let commands = JOINT_COMMAND.receiver(&node, 4096).unwrap();
    wait_for("the robot pressing on a face", Duration::from_secs(600), || {
        let mut pressing = false;
        while let Some(s) = status.receive().unwrap() {
            pressing = s.payload().phase == ControlPhase::Contact.code()
                && s.payload().contact_force_n < -20.0;
        }
        pressing || supervisor.exited()
    });
    while states.receive().unwrap().is_some() {}
    let mut last_answered = None;
    while let Some(c) = commands.receive().unwrap() {
        last_answered = Some(c.payload().tick);
    }
    // SAFETY: plain syscalls on a process of the test's cell.
    assert_eq!(unsafe { libc::kill(pid as libc::pid_t, libc::SIGSTOP) }, 0);
    std::thread::sleep(Duration::from_millis(20));
    // SAFETY: as above.
    assert_eq!(unsafe { libc::kill(pid as libc::pid_t, libc::SIGCONT) }, 0);
    let mut braked = None;
    let deadline = std::time::Instant::now() + Duration::from_secs(1);
    while braked.is_none() && std::time::Instant::now() < deadline {
        while let Some(s) = states.receive().unwrap() {
            let state = *s.payload();
            if braked.is_none() && state.drive_flags & drive_flags::WATCHDOG_TRIPPED != 0 {
                braked = Some(state.tick);
                // Every command published before the drives braked is in the queue by now.
                while let Some(c) = commands.receive().unwrap() {
                    if c.payload().stamp.publish_mono_ns <= state.stamp.publish_mono_ns {
                        last_answered = Some(c.payload().tick);
                    }
                }
            }
        }
        states.wait(Duration::from_millis(5)).unwrap();
    }
    let braked = braked.expect("the drives braked while the controller was stopped");
    let answered = last_answered.expect("a command of the controller before it stopped");
    braked - answered
}

/// The JSON events of a `sandcell run --json`, each checked to be one object with an `event`.
fn events(lines: &[String]) -> Vec<serde_json::Value> {
    lines
        .iter()
        .map(|l| {
            let event: serde_json::Value =
                serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON: {l:?} ({e})"));
            assert!(event["event"].is_string() && event["wall_s"].is_number(), "{event}");
            event
        })
        .collect()
}

fn named<'a>(events: &'a [serde_json::Value], name: &str) -> Vec<&'a serde_json::Value> {
    events.iter().filter(|e| e["event"] == name).collect()
}

#[test]
fn a_face_the_cell_cannot_reach_is_reported_and_every_other_face_passes_across_a_resume() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let domain = TestDomain::new("e2eover");
    let cell = CellDir::with("e2eover", |t| t.replace("watch_box.toml", "overhang_box.toml"));
    let config = cell.config();
    let sandable = sandable_faces("overhang_box.toml");

    // Two faces done, then SIGTERM: the batch stops and keeps its journal.
    let mut first = spawn(&domain, "supervisor", &["run", "--config", &config, "--json"]);
    wait_for("two faces done", Duration::from_secs(300), || faces_done(&cell.journal()).len() >= 2);
    // SAFETY: plain syscall on the process this test started.
    assert_eq!(unsafe { libc::kill(first.pid() as libc::pid_t, libc::SIGTERM) }, 0);
    let (status, lines) = first.lines_until_exit(Duration::from_secs(60));
    assert!(!status.success(), "a stopped batch is not done");
    let before = events(&lines);
    let planned = named(&before, "planned");
    assert_eq!(planned.len(), 1, "{before:#?}");
    let unreachable = planned[0]["unreachable"].as_array().unwrap();
    assert_eq!(unreachable.len(), 1, "{planned:?}");
    let face = unreachable[0]["face"]["id"].as_u64().unwrap() as u32;
    let direction = unreachable[0]["face"]["direction"].as_str().unwrap().to_owned();
    let reason = unreachable[0]["reason"].as_str().unwrap().to_owned();
    assert!(direction.starts_with("overhang") && direction.ends_with("15° down"), "{direction}");
    assert!(reason.contains("θ1") && reason.contains("limit"), "{reason}");
    assert_eq!(planned[0]["order"].as_array().unwrap().len(), sandable - 1);
    assert!(!named(&before, "face_attempt").is_empty());
    assert!(named(&before, "face_attempt").iter().all(|e| e["face"]["direction"] != "?"));
    assert!(!named(&before, "stopping").is_empty(), "{before:#?}");
    println!("not reachable: face {face} ({direction}): {reason}");

    // Started again: the rest of the object is sanded; the unreachable face never is.
    let mut again = spawn(&domain, "supervisor", &["run", "--config", &config, "--json"]);
    let (status, lines) = again.lines_until_exit(Duration::from_secs(900));
    let after = events(&lines);
    assert!(status.success(), "{after:#?}");
    assert_eq!(named(&after, "batch_resumed").len(), 1);
    // The re-scan may number the faces otherwise: the same face is the one pointing the same way.
    let replanned = named(&after, "planned");
    assert_eq!(replanned[0]["unreachable"][0]["face"]["direction"], direction.as_str());
    assert!(replanned[0]["done_before"].as_u64().unwrap() >= 2);
    let report = named(&after, "report");
    assert_eq!(report[0]["objects"][0]["unreachable"].as_array().unwrap().len(), 1);
    assert_eq!(report[0]["objects"][0]["passed"], sandable as u64 - 1);
    assert_eq!(named(&after, "batch_ended")[0]["done"], true);

    let records = cell.journal();
    let journalled: Vec<&Record> =
        records.iter().filter(|r| matches!(r, Record::Unreachable { .. })).collect();
    assert_eq!(journalled.len(), 1, "journalled once across the resume: {journalled:?}");
    let Record::Unreachable { geometry: Some(unreachable), .. } = journalled[0] else {
        panic!("journalled with where it is: {journalled:?}");
    };
    // Faces by where they are on the part: the unreachable one never sanded, every other once.
    let mut known = vec![*unreachable];
    for r in &records {
        if let Record::Inspected { geometry, .. } = r {
            let g = geometry.as_ref().expect("this build journals where a face is");
            assert_ne!(
                common::cell::part_face(g, &mut known),
                0,
                "the unreachable face was sanded"
            );
        }
    }
    let done = faces_done(&records);
    let faces = common::cell::part_faces_done(&records);
    let unique: BTreeSet<usize> = faces.iter().copied().collect();
    assert_eq!(unique.len(), done.len(), "a face done twice: {done:?}");
    assert_eq!(done.len(), sandable - 1, "{done:?}");
    assert!(done.iter().all(|(_, passed)| *passed), "{done:?}");
    assert!(matches!(records.last(), Some(Record::BatchEnded { how, .. }) if how == "done"));
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
}
