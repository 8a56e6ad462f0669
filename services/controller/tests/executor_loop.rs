//! The executor in closed loop with the simulator's world: a face sanded through the planner's
//! segments (transition, approach, contact, retract), and a stalled wrench stream in contact.

use std::path::Path;

use nalgebra::Point3;
use sandcell_controller::executor::{
    ContactSpec, Ending, Executor, ExecutorParams, Inputs, Kind, Phase, Report, Segment, Waypoint,
};
use sandcell_ipc::msg::{CommandMode, JointCommand};
use sandcell_planner::config::PlannerConfig;
use sandcell_planner::job::{self, JobPlan, job_face};
use sandcell_sim::SimConfig;
use sandcell_sim::dynamics::State;
use sandcell_sim::object::Object;
use sandcell_sim::world::World;

const DT: f64 = 1e-3;

struct Cell {
    world: World,
    exec: Executor,
    plan: JobPlan,
    object: Object,
    /// Ticks from now on for which the wrench is not refreshed.
    stall_wrench: bool,
    last_wrench: Option<([f64; 3], [f64; 3], u64)>,
    /// Contact time of a sanding segment, s.
    contact_s: f64,
}

impl Cell {
    fn new() -> Self {
        let object = Object::load(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("../../objects/watch_box.toml"),
        )
        .unwrap();
        let config = PlannerConfig::default();
        let faces = object
            .sandable_faces()
            .map(|(i, f)| job_face(i as u32, f.name.clone(), f.normal, f.centroid))
            .collect();
        let start = config.geometry.scan_views(sandcell_cell::SCAN_TURNS)[0];
        let plan = JobPlan::new(&config, &object.vertices, faces, &start).unwrap();
        let mut world = World::new(SimConfig::default(), object.clone());
        world.set_state(State { q: start.into(), qd: nalgebra::Vector4::zeros() });
        world.bias_sensor();
        world.release().expect("the emergency-stop chain is closed");
        let exec = Executor::new(&config.geometry, &ExecutorParams::default()).unwrap();
        Self { world, exec, plan, object, stall_wrench: false, last_wrench: None, contact_s: 5.0 }
    }

    fn segment(&self, id: u64, planned: &job::Segment) -> Segment {
        let waypoints = planned
            .samples
            .iter()
            .map(|s| Waypoint { t_s: s.t_s, q: s.q, qd: s.qd, qdd: s.qdd })
            .collect();
        let (kind, contact) = match planned.kind {
            job::SegmentKind::Transition | job::SegmentKind::Retract => (Kind::Free, None),
            job::SegmentKind::Approach => (Kind::Approach, None),
            job::SegmentKind::Sand => {
                let c = &self.plan.config().contact;
                (
                    Kind::Sand,
                    Some(ContactSpec {
                        force_n: c.force_n,
                        duration_s: self.contact_s,
                        feed: c.feed.clone(),
                    }),
                )
            }
        };
        let reference = match (planned.kind, planned.face_id) {
            (job::SegmentKind::Transition, _) | (_, None) => Point3::origin(),
            (_, Some(id)) => {
                let f = &self.object.faces[id as usize];
                Point3::from(f.centroid.coords + f.normal * self.object.coat_m)
            }
        };
        Segment { id, kind, reference, waypoints, contact }
    }

    /// One tick: read the world, run the executor, command, step.
    fn step(&mut self) -> (sandcell_controller::executor::Command, Option<Report>) {
        let state = self.world.joint_state();
        let wrench = self.world.wrench();
        if !self.stall_wrench {
            self.last_wrench = Some((wrench.force, wrench.torque, wrench.stamp.cell_time_ns));
        }
        let inputs = Inputs {
            cell_time_ns: state.stamp.cell_time_ns,
            q: state.q,
            qd: state.qd,
            braked: state.drive_flags & sandcell_ipc::msg::drive_flags::BRAKED != 0,
            torque_off: state.drive_flags & sandcell_ipc::msg::drive_flags::SAFE_TORQUE_OFF != 0,
            watchdog: state.drive_flags & sandcell_ipc::msg::drive_flags::WATCHDOG_TRIPPED != 0,
            wrench: self.last_wrench,
            sensor_fault: false,
        };
        let (command, report) = self.exec.tick(&inputs, DT);
        let values = command.z_q.iter().chain(command.torque.iter().flatten());
        assert!(values.into_iter().all(|v| v.is_finite()), "non-finite output {command:?}");
        let wire = match command.torque {
            Some(tau) => JointCommand {
                tick: state.tick,
                tau,
                mode: CommandMode::Torque.code(),
                ..Default::default()
            },
            None => JointCommand {
                tick: state.tick,
                mode: CommandMode::Brake.code(),
                ..Default::default()
            },
        };
        self.world.apply_command(&wire);
        self.world.step();
        (command, report)
    }

    /// Runs ticks until the executor reports the end of the running segment.
    fn run(&mut self, limit: usize, mut each: impl FnMut(&World)) -> Report {
        for _ in 0..limit {
            let (_, report) = self.step();
            each(&self.world);
            if let Some(report) = report {
                return report;
            }
        }
        panic!("no segment end within {limit} ticks");
    }
}

#[test]
fn a_face_is_sanded_through_the_planners_segments() {
    let mut cell = Cell::new();
    let order = cell.plan.order().order.clone();
    let face = cell.plan.faces()[order[0]].face_id;
    let start = cell.world.joint_state().q;
    let to_station = cell.plan.to_scan_station(&start, Some(face)).unwrap();
    let segment = cell.segment(1, &to_station);
    cell.exec.execute(segment).unwrap();
    let report = cell.run(20_000, |_| {});
    assert_eq!(report.ending, Ending::Completed);
    let inspect = cell.world.joint_state().q;
    let planned = cell.plan.sanding_segments(&inspect, face).unwrap();
    let mut reports = Vec::new();
    let mut peak: f64 = 0.0;
    for (k, p) in planned.iter().enumerate() {
        let segment = cell.segment(2 + k as u64, p);
        cell.exec.execute(segment).unwrap();
        let report = cell.run(60_000, |world| peak = peak.max(world.contact().normal_force_n));
        reports.push(report);
    }
    println!("face {face}: {reports:#?}\npeak contact force {peak:.1} N");
    assert!(reports.iter().all(|r| r.ending == Ending::Completed), "{reports:?}");
    let sand = &reports[2];
    assert!((sand.force_mean_n + 25.0).abs() < 0.5, "{sand:?}");
    assert!(sand.force_rms_error_n < 1.5, "{sand:?}");
    assert!(peak < 60.0, "peak {peak} N");
    assert!(cell.world.contact().normal_force_n == 0.0, "retracted from the belt");
}

#[test]
fn between_sanding_and_the_retract_the_contact_is_held_however_long_the_wait() {
    let mut cell = Cell::new();
    let order = cell.plan.order().order.clone();
    let face = cell.plan.faces()[order[0]].face_id;
    let start = cell.world.joint_state().q;
    let to_station = cell.plan.to_scan_station(&start, Some(face)).unwrap();
    cell.exec.execute(cell.segment(1, &to_station)).unwrap();
    assert_eq!(cell.run(20_000, |_| {}).ending, Ending::Completed);
    let inspect = cell.world.joint_state().q;
    let planned = cell.plan.sanding_segments(&inspect, face).unwrap();
    let mut peak: f64 = 0.0;
    for (k, p) in planned.iter().enumerate() {
        cell.exec.execute(cell.segment(2 + k as u64, p)).unwrap();
        let report = cell.run(60_000, |world| peak = peak.max(world.contact().normal_force_n));
        assert_eq!(report.ending, Ending::Completed, "{:?} {report:?}", p.kind);
        // The supervisor takes its time before the next segment: half a second of cell time.
        let mut idle = Vec::new();
        for _ in 0..500 {
            let (command, report) = cell.step();
            assert!(report.is_none() && command.torque.is_some(), "{command:?}");
            idle.push(cell.world.contact().normal_force_n);
            peak = peak.max(cell.world.contact().normal_force_n);
        }
        if p.kind == sandcell_planner::job::SegmentKind::Sand {
            let worst = idle.iter().map(|f| (f - 25.0).abs()).fold(0.0, f64::max);
            println!("after sanding, 500 idle ticks: contact force within {worst:.2} N of 25 N");
            assert!(worst < 3.0, "the contact was not held: {worst} N off");
        }
    }
    println!("peak contact force {peak:.1} N");
    assert!(peak < 60.0, "peak {peak} N");
    assert!(cell.world.contact().normal_force_n == 0.0, "retracted from the belt");
}

#[test]
fn a_stalled_wrench_in_contact_stops_the_robot_within_5_ms_and_it_leaves_the_belt() {
    let mut cell = Cell::new();
    let face = cell.plan.faces()[cell.plan.order().order[0]].face_id;
    let start = cell.world.joint_state().q;
    let to_station = cell.plan.to_scan_station(&start, Some(face)).unwrap();
    let s = cell.segment(1, &to_station);
    cell.exec.execute(s).unwrap();
    cell.run(20_000, |_| {});
    let inspect = cell.world.joint_state().q;
    let planned = cell.plan.sanding_segments(&inspect, face).unwrap();
    for (k, p) in planned[..2].iter().enumerate() {
        let s = cell.segment(2 + k as u64, p);
        cell.exec.execute(s).unwrap();
        cell.run(60_000, |_| {});
    }
    let s = cell.segment(4, &planned[2]);
    cell.exec.execute(s).unwrap();
    // One second of sanding, then the sensor stalls.
    for _ in 0..1000 {
        let (command, report) = cell.step();
        assert_eq!((command.phase, report), (Phase::Contact, None));
    }
    assert!(cell.world.contact().normal_force_n > 20.0);
    cell.stall_wrench = true;
    let stalled = cell.world.cell_time_ns();
    let mut stopped = None;
    for _ in 0..200 {
        let (command, report) = cell.step();
        if command.torque.is_none() && stopped.is_none() {
            stopped = Some(cell.world.cell_time_ns() - stalled);
            let report = report.expect("the sand segment ends with the stop");
            assert!(matches!(report.ending, Ending::SafeStopped(_)), "{report:?}");
        }
    }
    let stopped = stopped.expect("a safe stop");
    println!(
        "safe stop {:.1} ms after the stall; contact force 200 ms later {:.2} N",
        stopped as f64 * 1e-6,
        cell.world.contact().normal_force_n
    );
    assert!(stopped <= 5_000_000, "{stopped} ns");
    assert_eq!(cell.exec.stopped(), sandcell_controller::executor::stop::STALE_WRENCH);
    assert_eq!(cell.world.contact().normal_force_n, 0.0, "off the belt");
}

/// The cell's sequence: the scan set's moves, a long wait at rest (the model is built, the job
/// planned), then every face in the planned order.
#[test]
fn after_the_scan_and_a_long_wait_every_face_of_the_watch_box_is_sanded_in_order() {
    sand_every_face(5.0);
}

/// The same with the paper's 45 s of contact per face: each face's coat is gone before its
/// contact ends, and the next faces must still be sanded square.
#[test]
fn every_face_sanded_for_the_papers_45_s_is_cleared_and_stays_square() {
    sand_every_face(45.0);
}

fn sand_every_face(contact_s: f64) {
    let mut cell = Cell::new();
    cell.contact_s = contact_s;
    let order = cell.plan.order().order.clone();
    let mut id = 1;
    let mut lines = Vec::new();
    let config = PlannerConfig::default();
    for view in 0..=sandcell_cell::SCAN_TURNS {
        let start = cell.world.joint_state().q;
        let segment = sandcell_planner::job::scan_view_segment(&config, &start, view).unwrap();
        cell.exec.execute(cell.segment(id, &segment)).unwrap();
        id += 1;
        assert_eq!(cell.run(30_000, |_| {}).ending, Ending::Completed, "scan view {view}");
    }
    // 30 s holding still: without motion the network must not drift.
    for _ in 0..30_000 {
        let (command, report) = cell.step();
        assert!(report.is_none() && command.torque.is_some(), "{command:?}");
    }
    for &i in &order {
        let face = cell.plan.faces()[i].face_id;
        let start = cell.world.joint_state().q;
        let to_station = cell.plan.to_scan_station(&start, Some(face)).unwrap();
        cell.exec.execute(cell.segment(id, &to_station)).unwrap();
        id += 1;
        assert_eq!(cell.run(30_000, |_| {}).ending, Ending::Completed, "face {face}: to station");
        let mut peak: f64 = 0.0;
        let mut sand = None;
        let mut sand_end_tilt = f64::NAN;
        {
            let start = cell.world.joint_state().q;
            let planned = cell.plan.sanding_segments(&start, face).unwrap();
            for p in &planned {
                cell.exec.execute(cell.segment(id, p)).unwrap();
                id += 1;
                let report =
                    cell.run(60_000, |world| peak = peak.max(world.contact().normal_force_n));
                assert_eq!(
                    report.ending,
                    Ending::Completed,
                    "face {face} {:?}: {report:?}",
                    p.kind
                );
                if p.kind == sandcell_planner::job::SegmentKind::Sand {
                    sand = Some(report);
                    // How far θ1/θ2 are from the planned contact pose when the contact ends.
                    let q = cell.world.joint_state().q;
                    let end = p.samples.last().map_or(q, |s| s.q);
                    sand_end_tilt = (q[2] - end[2]).abs().max((q[3] - end[3]).abs());
                }
            }
        }
        let sand = sand.unwrap();
        let tilt = sand_end_tilt;
        let cleared = cell
            .world
            .coat()
            .faces
            .iter()
            .find(|g| g.face == face as usize)
            .map_or(f64::NAN, |g| g.cleared_fraction(1e-6));
        lines.push(format!(
            "face {face:>2}: {:.2} ± {:.2} N, peak {peak:.1} N, cleared {:.1} % (tilt at the end {:.4} rad)",
            sand.force_mean_n,
            sand.force_std_n,
            cleared * 100.0,
            tilt
        ));
        assert!((sand.force_mean_n + 25.0).abs() < 1.0, "face {face}: {sand:?}");
        assert!(tilt < 1e-3, "face {face}: θ off the contact pose by {tilt} rad");
        if contact_s >= 45.0 {
            assert!(cleared > 0.99, "face {face}: only {:.1} % cleared", cleared * 100.0);
        }
        assert!(peak < 60.0, "face {face}: peak {peak} N");
    }
    println!("{}", lines.join("\n"));
}
