//! A resumed batch knows its part: the faces done before a stop are found again in the new scan
//! by where they are on the part, not by their numbers (the modeler made to number the faces
//! otherwise: exactly the undone faces are sanded, each once); another part put in the gripper
//! after a stop is left at the dock and the cell pauses with the reason, a plain `resume` takes
//! the part on the dock and scans it again, and `resume --as-new-part` sands it from the start.
//! (A changed cell config: `tests/supervisor.rs`.)

mod common;

use std::path::Path;
use std::process::Stdio;
use std::time::Duration;

use common::cell::{CellDir, cell_command, faces_done, wait_for};
use common::{spawn, spawn_env};
use sandcell_ipc::msg::{IoInput, JobState};
use sandcell_ipc::testing::TestDomain;
use sandcell_supervisor::control;
use sandcell_supervisor::journal::{FaceGeometry, FaceTolerance, Record, report};

/// One batch at a time: each uses both cores.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Runs the quick cell until three faces are done, then stops it with SIGTERM.
fn three_faces_then_stop(domain: &TestDomain, cell: &CellDir) {
    let mut supervisor = spawn(domain, "supervisor", &["run", "--config", &cell.config()]);
    wait_for("three faces done", Duration::from_secs(300), || {
        faces_done(&cell.journal()).len() >= 3
    });
    // SAFETY: plain syscall on the process this test started.
    assert_eq!(unsafe { libc::kill(supervisor.pid() as libc::pid_t, libc::SIGTERM) }, 0);
    assert!(!supervisor.wait_exit(Duration::from_secs(120)).success(), "stopped unfinished");
}

/// The geometry of every face done, in order, with its position among the records.
fn done_geometry(records: &[Record]) -> Vec<(usize, u32, FaceGeometry)> {
    records
        .iter()
        .enumerate()
        .filter_map(|(i, r)| match r {
            Record::FaceDone { face, geometry: Some(g), .. } => Some((i, *face, *g)),
            _ => None,
        })
        .collect()
}

fn same_face(a: &FaceGeometry, b: &FaceGeometry) -> bool {
    a.distance(b, &FaceTolerance::for_registration(0.0)).is_some()
}

#[test]
fn a_batch_resumed_on_a_rescan_that_numbers_the_faces_otherwise_sands_exactly_the_undone_faces() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let domain = TestDomain::new("renum");
    let cell = CellDir::new("renum");
    three_faces_then_stop(&domain, &cell);
    let before = done_geometry(&cell.journal());
    assert!(before.len() >= 3, "{before:?}");

    let mut again = spawn_env(
        &domain,
        "supervisor",
        &["run", "--config", &cell.config()],
        Stdio::null(),
        &[("SANDCELL_MODELER_FACE_ORDER", "5")],
    );
    again.wait_success(Duration::from_secs(600));
    let records = cell.journal();
    let resumed = records.iter().position(|r| matches!(r, Record::Resumed { .. })).unwrap();

    // The re-scan numbered the faces otherwise: ids that were done before are planned again,
    // now naming other faces.
    let planned: Vec<u32> = records[resumed..]
        .iter()
        .find_map(|r| match r {
            Record::Planned { order, .. } => Some(order.clone()),
            _ => None,
        })
        .unwrap();
    assert!(
        before.iter().any(|(_, face, _)| planned.contains(face)),
        "the faces were renumbered: done {before:?}, planned {planned:?}"
    );
    assert_eq!(planned.len(), 13 - before.len(), "the undone faces only: {planned:?}");

    // Every face of the part done once: 13 faces, no two the same; none done before sanded
    // again.
    let done = done_geometry(&records);
    assert_eq!(done.len(), 13, "{done:?}");
    for (i, a) in done.iter().enumerate() {
        for b in &done[i + 1..] {
            assert!(!same_face(&a.2, &b.2), "a face done twice: {a:?} and {b:?}");
        }
    }
    for record in &records[resumed..] {
        if let Record::Inspected { geometry, .. } = record {
            let g = geometry.as_ref().expect("this build journals where a face is");
            assert!(
                !before.iter().any(|(_, _, done)| same_face(done, g)),
                "a face done before was sanded again: {record:?}"
            );
        }
    }
    let lines = report(&records);
    assert_eq!((lines[0].passed, lines[0].rework, lines[0].done), (13, 0, true), "{lines:?}");
    assert!(matches!(records.last(), Some(Record::BatchEnded { how, .. }) if how == "done"));
    assert!(domain.domain().leftovers().is_empty(), "{:?}", domain.domain().leftovers());
}

#[test]
fn another_part_in_the_gripper_pauses_the_resumed_batch_until_the_operator_takes_it_as_new() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let domain = TestDomain::new("wrongpart");
    let cell = CellDir::new("wrongpart");
    let config = cell.config();
    three_faces_then_stop(&domain, &cell);
    let stopped = faces_done(&cell.journal());

    // The hex box in the gripper now.
    let hex_box = Path::new(env!("CARGO_MANIFEST_DIR")).join("objects/hex_box.toml");
    let mut again = spawn_env(
        &domain,
        "supervisor",
        &["run", "--config", &config],
        Stdio::null(),
        &[("SANDCELL_SIM_PART", hex_box.to_str().unwrap())],
    );
    // Paused with the part left at the dock: the gripper open, a part on the dock.
    let paused = |reason: &mut String| {
        control::cell_state(domain.domain(), Duration::from_secs(2)).is_ok_and(|s| {
            *reason = s.fault.as_str().to_owned();
            let at_dock = [IoInput::GripperOpen, IoInput::PartPresent]
                .iter()
                .all(|i| s.io_inputs & i.bit() != 0);
            s.state() == Some(JobState::Paused) && !reason.is_empty() && at_dock
        })
    };
    let mut reason = String::new();
    wait_for("paused for the part", Duration::from_secs(300), || paused(&mut reason));
    assert!(
        reason.starts_with("the part in the gripper is not the one being sanded: ")
            && reason.contains(&format!(" of {} done faces found", stopped.len())),
        "{reason}"
    );
    assert_eq!(faces_done(&cell.journal()), stopped, "nothing sanded on the other part");

    // A plain resume scans it again: still not the part, paused again.
    let wrong = |records: &[Record]| {
        let wrong = |r: &&Record| matches!(r, Record::Incident { what, .. } if what.contains("not the one being sanded"));
        records.iter().filter(wrong).count()
    };
    assert_eq!(wrong(&cell.journal()), 1, "one incident for the pause");
    let (ok, text) = cell_command(&domain, &config, &["resume"]);
    assert!(ok, "{text}");
    wait_for("scanned again and paused again", Duration::from_secs(300), || {
        wrong(&cell.journal()) >= 2 && paused(&mut reason)
    });
    assert_eq!(faces_done(&cell.journal()), stopped, "nothing sanded on the other part");

    // Taken as a new part: sanded from the start.
    let (ok, text) = cell_command(&domain, &config, &["resume", "--as-new-part"]);
    assert!(ok, "{text}");
    again.wait_success(Duration::from_secs(600));
    let records = cell.journal();
    let new_part = records.iter().position(|r| matches!(r, Record::NewPart { object: 0 })).unwrap();
    let hex = sandcell_sim::object::Object::load(&hex_box).unwrap();
    let sandable = hex.faces.iter().filter(|f| f.sandable).count();
    let done = faces_done(&records[new_part..]);
    assert_eq!(done.len(), sandable, "every face of the hex box: {done:?}");
    let mut faces: Vec<u32> = done.iter().map(|(face, _)| *face).collect();
    faces.sort_unstable();
    faces.dedup();
    assert_eq!(faces.len(), sandable, "each face once: {done:?}");
    // Each face judged on the new part's own scans, and the report counts them all. Whether a
    // face passes is the sanding's (tests/end_to_end.rs sands the hex box): a narrow chamfer
    // of the part taken from the dock has come out just short of the displacement now and
    // then, and is then reworked and counted as rework, as the cell should.
    let judged =
        records[new_part..].iter().filter(|r| matches!(r, Record::Inspected { .. })).count();
    assert!(judged >= sandable, "{judged} inspections for {sandable} faces");
    let lines = report(&records);
    let shown: Vec<&Record> = records[new_part..]
        .iter()
        .filter(|r| matches!(r, Record::Inspected { passed: false, .. } | Record::Incident { .. }))
        .collect();
    assert_eq!(
        (lines[0].passed + lines[0].rework) as usize,
        sandable,
        "the report counts the new part: {lines:?}; failed inspections and incidents: {shown:?}"
    );
    assert!(domain.domain().leftovers().is_empty(), "{:?}", domain.domain().leftovers());
}
