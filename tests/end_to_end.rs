//! Whole batches through every real service (scan → model → plan → sand → inspect), checked
//! in the journal: a batch of three watch boxes in lockstep, the simulator's second object (the
//! hex box), and one watch box in real time (1 kHz on the wall clock, the 1 kHz processes at
//! SCHED_FIFO where the machine grants it). The quick cell's coat wears ten times faster than
//! the default cell's, so each face is sanded for 5 s.

mod common;

use std::collections::BTreeSet;
use std::path::Path;
use std::sync::Mutex;
use std::time::Duration;

use common::cell::CellDir;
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
        assert!(matches!(r.first(), Some(Record::BatchStarted { .. })), "{:?}", r.first());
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

/// On a host that meets the cell's real-time limits (a late controller trips the drives' 5 ms
/// watchdog, a late drive the controller's 3 ms staleness limit) this batch passes every face.
/// On a virtual machine that stalls for several milliseconds now and then (docs/benchmarks.md)
/// the cell safe-stops and recovers, and may end in a fault after too many safe stops on one
/// face: then the fault must be exactly that, and everything done before it must hold.
#[test]
fn one_watch_box_in_real_time_passes_every_face_or_faults_only_on_the_hosts_real_time_limits() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let domain = TestDomain::new("e2ert");
    let cell =
        CellDir::with("e2ert", |t| t.replace("clock = \"lockstep\"", "clock = \"realtime\""));
    let config = cell.config();
    let mut supervisor = spawn(&domain, "supervisor", &["run", "--config", &config]);
    let status = supervisor.wait_exit(Duration::from_secs(1200));
    let batch = Batch { records: cell.journal() };
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
    let stops: Vec<&str> = batch
        .records
        .iter()
        .filter_map(|r| match r {
            Record::Incident { what, .. } if what.contains("segment") => Some(what.as_str()),
            _ => None,
        })
        .collect();
    println!("safe stops on the way: {}", stops.len());
    for stop in &stops {
        assert!(
            stop.contains("drives braked") || stop.contains("stale joint state"),
            "a safe stop for another cause: {stop}"
        );
    }
    if status.success() {
        batch.check(1, sandable_faces("watch_box.toml"));
        return;
    }
    let Some(Record::BatchEnded { how, reason }) = batch.records.last() else {
        panic!("the batch neither finished nor recorded its end: {:?}", batch.records.last());
    };
    assert_eq!(how, "fault", "{reason}");
    assert!(
        reason.contains("safe stops on one face")
            && (reason.contains("drives braked") || reason.contains("stale joint state")),
        "a fault for another cause: {reason}"
    );
    let done: Vec<(u32, bool)> = common::cell::faces_done(&batch.records);
    let unique: BTreeSet<u32> = done.iter().map(|(f, _)| *f).collect();
    assert_eq!(unique.len(), done.len(), "a face done twice: {done:?}");
    assert!(done.iter().all(|(_, passed)| *passed), "{done:?}");
    println!(
        "this host misses the cell's real-time limits: {} of 13 faces passed before the fault \
         ({reason})",
        done.len()
    );
}
