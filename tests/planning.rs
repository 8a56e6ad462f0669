//! The planner on the watch box: collision-free plans re-checked by an independent method, the
//! repair of a transition through the belt housing, the search in a cluttered cell, the face
//! order against the exact optimum, unreachable faces left out with the reason (the overhang
//! box's leaning side).

use std::path::Path;

use nalgebra::{Isometry3, Point3, Vector3};
use sandcell_cell::{BoxBody, CellGeometry, Joints, gripper_boxes, world_from_object};
use sandcell_planner::collision::{CollisionModel, Phase};
use sandcell_planner::config::PlannerConfig;
use sandcell_planner::job::{
    JobFace, JobPlan, PlanError, SegmentKind, job_face, scan_view_segment,
};
use sandcell_planner::order::{GaParams, genetic, held_karp};
use sandcell_planner::reach::{FacePose, Joint, Unreachable};
use sandcell_planner::transition::{Method, Planner, TransitionParams};
use sandcell_sim::object::Object;

fn watch_box() -> Object {
    Object::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("objects/watch_box.toml")).unwrap()
}

fn faces(object: &Object) -> Vec<JobFace> {
    object
        .sandable_faces()
        .map(|(i, f)| job_face(i as u32, f.name.clone(), f.normal, f.centroid))
        .collect()
}

/// A convex polytope for the separating-axis test: vertices, face normals, edge directions.
struct Polytope {
    vertices: Vec<Point3<f64>>,
    normals: Vec<Vector3<f64>>,
    edges: Vec<Vector3<f64>>,
}

impl Polytope {
    fn of_object(object: &Object) -> Self {
        let edges = object
            .faces
            .iter()
            .flat_map(|f| {
                let n = f.polygon.len();
                (0..n).map(move |k| f.polygon[(k + 1) % n] - f.polygon[k])
            })
            .collect();
        Self {
            vertices: object.vertices.clone(),
            normals: object.faces.iter().map(|f| f.normal).collect(),
            edges,
        }
    }

    fn of_box(body: &BoxBody) -> Self {
        let (lo, hi) = body.corners();
        let mut vertices = Vec::new();
        for x in [lo[0], hi[0]] {
            for y in [lo[1], hi[1]] {
                for z in [lo[2], hi[2]] {
                    vertices.push(Point3::new(x, y, z));
                }
            }
        }
        let axes = vec![Vector3::x(), Vector3::y(), Vector3::z()];
        Self { vertices, normals: axes.clone(), edges: axes }
    }

    fn moved(&self, pose: &Isometry3<f64>) -> Self {
        Self {
            vertices: self.vertices.iter().map(|v| pose * v).collect(),
            normals: self.normals.iter().map(|n| pose.rotation * n).collect(),
            edges: self.edges.iter().map(|e| pose.rotation * e).collect(),
        }
    }

    /// The largest gap between the two along the separating-axis candidates (face normals of
    /// both, cross products of their edges): positive only if they are apart, and never more
    /// than their true distance.
    fn gap(&self, other: &Self) -> f64 {
        let mut axes: Vec<Vector3<f64>> =
            self.normals.iter().chain(&other.normals).copied().collect();
        for a in &self.edges {
            for b in &other.edges {
                let c = a.cross(b);
                if c.norm() > 1e-9 {
                    axes.push(c);
                }
            }
        }
        axes.iter()
            .map(|axis| {
                let axis = axis.normalize();
                let project = |p: &Self| {
                    p.vertices
                        .iter()
                        .map(|v| v.coords.dot(&axis))
                        .fold((f64::MAX, f64::MIN), |(lo, hi), x| (lo.min(x), hi.max(x)))
                };
                let ((a0, a1), (b0, b1)) = (project(self), project(other));
                (b0 - a1).max(a0 - b1)
            })
            .fold(f64::MIN, f64::max)
    }
}

/// The independent check: every moving body against every fixed body by the separating-axis
/// test in f64, with none of the planner's code. Returns the smallest gap and where.
struct Checker {
    geometry: CellGeometry,
    moving: Vec<(String, Polytope)>,
    fixed: Vec<(String, Polytope)>,
}

impl Checker {
    fn new(geometry: &CellGeometry, object: &Object) -> Self {
        let mut moving = vec![("object".to_owned(), Polytope::of_object(object))];
        moving.extend(
            gripper_boxes(&object.vertices).iter().map(|b| (b.name.clone(), Polytope::of_box(b))),
        );
        let fixed = geometry.bodies.all().map(|b| (b.name.clone(), Polytope::of_box(b))).collect();
        Self { geometry: geometry.clone(), moving, fixed }
    }

    /// Smallest gap over the pairs checked at `q`; in contact the object may touch the belt.
    fn gap(&self, q: &Joints, contact: bool) -> (f64, String) {
        let pose = world_from_object(&self.geometry, q);
        let mut worst = (f64::MAX, String::new());
        for (m, (moving_name, body)) in self.moving.iter().enumerate() {
            let placed = body.moved(&pose);
            for (f, (fixed_name, fixed)) in self.fixed.iter().enumerate() {
                if contact && m == 0 && f == 0 {
                    continue;
                }
                let gap = placed.gap(fixed);
                if gap < worst.0 {
                    worst = (gap, format!("{moving_name} / {fixed_name}"));
                }
            }
        }
        worst
    }
}

/// Poses between consecutive samples, so that no point of the object moves more than
/// `step_m` between two of them (the samples of one leg lie on a straight line).
fn densified(samples: &[Joints], reach: f64, step_m: f64) -> Vec<Joints> {
    let mut out = vec![samples[0]];
    for pair in samples.windows(2) {
        let dq = [0, 1, 2, 3].map(|j| pair[1][j] - pair[0][j]);
        let motion = dq[0].abs() + dq[1].abs() + reach * (dq[2].abs() + dq[3].abs());
        let n = (motion / step_m).ceil().max(1.0) as usize;
        for k in 1..=n {
            let f = k as f64 / n as f64;
            out.push([0, 1, 2, 3].map(|j| pair[0][j] + f * dq[j]));
        }
    }
    out
}

#[test]
fn every_sample_of_the_watch_box_plan_is_free_when_rechecked_at_four_times_the_density() {
    let object = watch_box();
    let geometry = CellGeometry::default();
    let config = PlannerConfig::default();
    let start = geometry.scan_views(sandcell_cell::SCAN_TURNS)[0];
    let plan = JobPlan::new(&config, &object.vertices, faces(&object), &start).unwrap();
    let report = plan.order();
    assert_eq!(report.order.len(), 13);
    println!("order {:?}: cost {:.6}", report.order, report.cost);
    assert_eq!(report.optimum_cost, Some(report.cost), "13 faces: Held–Karp, exact");
    let checker = Checker::new(&geometry, &object);
    let reach = plan.collision_model().reach_m();
    let step = config.transition.max_step_m / 4.0;
    let (mut checked, mut min_gap, mut repaired) = (0usize, f64::MAX, 0usize);
    let mut q: Joints = start;
    for &i in &report.order {
        let id = plan.faces()[i].face_id;
        let mut segments = vec![plan.to_scan_station(&q, Some(id)).unwrap()];
        let station = plan.poses()[i].inspect;
        segments.extend(plan.sanding_segments(&station, id).unwrap());
        segments.push(plan.to_scan_station(&plan.poses()[i].standoff, Some(id)).unwrap());
        for segment in &segments {
            repaired += usize::from(segment.method == Some(Method::Repaired));
            let poses: Vec<Joints> = segment.samples.iter().map(|s| s.q).collect();
            let contact = segment.kind != SegmentKind::Transition;
            for pose in densified(&poses, reach, step) {
                let (gap, pair) = checker.gap(&pose, contact);
                assert!(gap > 0.0, "face {id} {:?}: {pair} overlap at {pose:?}", segment.kind);
                if !contact {
                    min_gap = min_gap.min(gap);
                }
                checked += 1;
            }
        }
        q = plan.poses()[i].inspect;
    }
    println!(
        "{checked} poses re-checked, smallest free-motion gap {:.2} mm, {repaired} repaired",
        min_gap * 1e3
    );
    assert!(checked > 50_000, "{checked}");
}

#[test]
fn a_transition_whose_straight_line_crosses_the_belt_housing_is_repaired() {
    let object = watch_box();
    let geometry = CellGeometry::default();
    let config = PlannerConfig::default();
    let plan = JobPlan::new(
        &config,
        &object.vertices,
        faces(&object),
        &geometry.scan_views(sandcell_cell::SCAN_TURNS)[0],
    )
    .unwrap();
    // From the standoff of the +x side to that of the +y side: turning a quarter at the belt
    // swings the box's corners into it.
    let names: Vec<&str> = plan.faces().iter().map(|f| f.target.name.as_str()).collect();
    let find = |name: &str| {
        names.iter().position(|n| *n == name).unwrap_or_else(|| panic!("{name} in {names:?}"))
    };
    let (a, b) = (plan.poses()[find("side +x")].standoff, plan.poses()[find("side +y")].standoff);
    let planner = Planner::new(plan.collision_model(), config.transition);
    let hit = planner.check_line(&a, &b, Phase::Free).unwrap_err();
    assert_eq!(hit.fixed, "belt housing", "{hit}");
    let transition = planner.plan(&a, &b).unwrap();
    assert_eq!(transition.method, Method::Repaired);
    assert_eq!(transition.vias.len(), 4, "retract, move, approach: {:?}", transition.vias);
    assert!(transition.vias[1][0] < a[0] && transition.vias[1][1..] == a[1..], "retract along -x");
    let checker = Checker::new(&geometry, &object);
    let samples = transition.samples(plan.collision_model(), config.transition.max_step_m);
    for q in densified(&samples, plan.collision_model().reach_m(), 0.25e-3) {
        assert!(checker.gap(&q, false).0 > 0.0, "{q:?}");
    }
}

#[test]
fn in_a_cluttered_cell_the_search_finds_a_way_round_an_obstacle_behind_the_object() {
    let object = watch_box();
    let mut geometry = CellGeometry::default();
    // A guard between the belt and the scan station, in the way of turning the box anywhere in
    // front of the belt at y = 0.
    geometry.bodies.obstacles.push(BoxBody::from_corners(
        "guard",
        [0.45, -0.12, 0.1],
        [0.52, 0.12, 0.45],
    ));
    let faces = faces(&object);
    let model = CollisionModel::new(&geometry, &object.vertices, 0.005, 0.001).unwrap();
    let planner = Planner::new(&model, TransitionParams::default());
    let standoff = |name: &str| {
        let face = faces.iter().find(|f| f.target.name == name).unwrap();
        sandcell_planner::poses::sanding_pose(&geometry, &face.target, 0.01, 0.0).unwrap()
    };
    let (a, b) = (standoff("side +x"), standoff("side +y"));
    let transition = planner.plan(&a, &b).unwrap();
    assert_eq!(transition.method, Method::Searched, "{:?}", transition.vias);
    let checker = Checker::new(&geometry, &object);
    let samples = transition.samples(&model, 1e-3);
    for q in densified(&samples, model.reach_m(), 0.25e-3) {
        let (gap, pair) = checker.gap(&q, false);
        assert!(gap > 0.0, "{pair} at {q:?}");
    }
    println!("searched path: {} vias, {} samples", transition.vias.len(), samples.len());
}

#[test]
fn on_the_watch_box_the_ga_reaches_the_held_karp_optimum_for_95_of_100_seeds() {
    let object = watch_box();
    let geometry = CellGeometry::default();
    let plan = JobPlan::new(
        &PlannerConfig::default(),
        &object.vertices,
        faces(&object),
        &geometry.scan_views(sandcell_cell::SCAN_TURNS)[0],
    )
    .unwrap();
    let cost = plan.cost_matrix();
    let optimum = held_karp(cost).unwrap();
    let (mut optimal, mut worst_gap) = (0, 0.0f64);
    for seed in 0..100 {
        let tour = genetic(cost, &GaParams { seed, ..GaParams::default() }).unwrap();
        let gap = tour.cost / optimum.cost - 1.0;
        worst_gap = worst_gap.max(gap);
        optimal += usize::from(gap < 1e-9);
    }
    println!(
        "watch box: optimum {:.6}, GA optimal for {optimal} of 100 seeds, worst gap {:.3} %",
        optimum.cost,
        worst_gap * 100.0
    );
    assert!(worst_gap < 0.01, "worst gap {:.3} %", worst_gap * 100.0);
    assert!(optimal >= 95, "GA optimal for {optimal} of 100 seeds");
}

#[test]
fn a_face_that_cannot_be_presented_is_left_out_with_the_reason_and_the_rest_is_planned() {
    let object = watch_box();
    let geometry = CellGeometry::default();
    let mut faces = faces(&object);
    faces.push(job_face(
        99,
        "underside lip".into(),
        Vector3::new(1.0, 0.0, -1.0).normalize(),
        Point3::new(0.05, 0.0, 0.005),
    ));
    let plan = JobPlan::new(
        &PlannerConfig::default(),
        &object.vertices,
        faces,
        &geometry.scan_views(sandcell_cell::SCAN_TURNS)[0],
    )
    .unwrap();
    assert_eq!(plan.order().order.len(), 13);
    let [left_out] = plan.unreachable() else { panic!("{:?}", plan.unreachable()) };
    assert_eq!((left_out.face_id, left_out.name.as_str()), (99, "underside lip"));
    assert!(matches!(left_out.reason, Unreachable::JointLimit { .. }), "{left_out}");
    let error = plan.sanding_segments(&plan.poses()[0].inspect, 99).unwrap_err();
    assert!(matches!(error, PlanError::Unreachable(_)), "{error}");
    assert!(error.to_string().contains("\"underside lip\" cannot be sanded: θ1"), "{error}");
}

#[test]
fn the_overhang_box_is_sanded_on_every_face_but_its_overhang_and_every_sample_is_free() {
    let object =
        Object::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("objects/overhang_box.toml"))
            .unwrap();
    let geometry = CellGeometry::default();
    let config = PlannerConfig::default();
    let start = geometry.scan_views(sandcell_cell::SCAN_TURNS)[0];
    let plan = JobPlan::new(&config, &object.vertices, faces(&object), &start).unwrap();
    let overhang = object.faces.iter().position(|f| f.name == "overhang +x").unwrap() as u32;
    let [left_out] = plan.unreachable() else { panic!("{:?}", plan.unreachable()) };
    assert_eq!(left_out.face_id, overhang);
    let Unreachable::JointLimit { pose, joint, value, limit } = left_out.reason else {
        panic!("{left_out}");
    };
    assert_eq!((pose, joint, limit), (FacePose::Contact, Joint::Theta1, geometry.limits.min[2]));
    assert!((value + 15f64.to_radians()).abs() < 1e-9, "{left_out}");
    println!("{left_out}");
    let report = plan.order();
    let mut ordered: Vec<u32> = report.order.iter().map(|&i| plan.faces()[i].face_id).collect();
    ordered.sort_unstable();
    let others: Vec<u32> =
        object.sandable_faces().map(|(i, _)| i as u32).filter(|i| *i != overhang).collect();
    assert_eq!(ordered, others);
    let checker = Checker::new(&geometry, &object);
    let reach = plan.collision_model().reach_m();
    let step = config.transition.max_step_m / 4.0;
    let mut q: Joints = start;
    for &i in &report.order {
        let id = plan.faces()[i].face_id;
        let mut segments = vec![plan.to_scan_station(&q, Some(id)).unwrap()];
        segments.extend(plan.sanding_segments(&plan.poses()[i].inspect, id).unwrap());
        segments.push(plan.to_scan_station(&plan.poses()[i].standoff, Some(id)).unwrap());
        for segment in &segments {
            let poses: Vec<Joints> = segment.samples.iter().map(|s| s.q).collect();
            let contact = segment.kind != SegmentKind::Transition;
            for pose in densified(&poses, reach, step) {
                let (gap, pair) = checker.gap(&pose, contact);
                assert!(gap > 0.0, "face {id} {:?}: {pair} overlap at {pose:?}", segment.kind);
            }
        }
        q = plan.poses()[i].inspect;
    }
}

#[test]
fn the_moves_through_the_scan_views_are_free_for_the_watch_box_and_need_no_model() {
    let object = watch_box();
    let geometry = CellGeometry::default();
    let config = PlannerConfig::default();
    let checker = Checker::new(&geometry, &object);
    let views = geometry.scan_views(sandcell_cell::SCAN_TURNS);
    // From the simulator's start pose (the drives' rest) through every view and back to the first.
    let mut q: Joints = [0.0, 0.0, 0.0, 0.0];
    let mut checked = 0;
    for view in (0..views.len()).chain([0]) {
        let segment = scan_view_segment(&config, &q, view).unwrap();
        let poses: Vec<Joints> = segment.samples.iter().map(|s| s.q).collect();
        assert_eq!(*poses.last().unwrap(), views[view]);
        for pose in densified(&poses, 0.3, config.transition.max_step_m / 4.0) {
            let (gap, pair) = checker.gap(&pose, false);
            assert!(gap > 0.0, "view {view}: {pair} overlap at {pose:?}");
            checked += 1;
        }
        q = views[view];
    }
    assert!(checked > 1000, "{checked}");
    let error = scan_view_segment(&config, &q, views.len()).unwrap_err();
    assert!(error.to_string().contains("scan view 9 does not exist"), "{error}");
}

#[test]
fn a_robot_stopped_in_contact_first_leaves_the_belt_along_minus_x() {
    let object = watch_box();
    let geometry = CellGeometry::default();
    let config = PlannerConfig::default();
    let start = geometry.scan_views(sandcell_cell::SCAN_TURNS)[0];
    let plan = JobPlan::new(&config, &object.vertices, faces(&object), &start).unwrap();
    let checker = Checker::new(&geometry, &object);
    for (i, face) in plan.faces().iter().enumerate() {
        // Pressed 1 mm into the belt, as a safe stop during sanding leaves it.
        let mut pressed = plan.poses()[i].contact;
        pressed[0] += 0.001;
        let segment = plan.to_scan_station(&pressed, Some(face.face_id)).unwrap();
        let poses: Vec<Joints> = segment.samples.iter().map(|s| s.q).collect();
        assert_eq!(poses[0], pressed);
        // The first leg moves x alone, backwards.
        let first_turn = poses.iter().position(|q| q[1..] != pressed[1..]).unwrap();
        assert!(poses[first_turn - 1][0] < pressed[0] - 0.01, "face {}", face.face_id);
        for (k, pose) in
            densified(&poses, plan.collision_model().reach_m(), 0.0005).iter().enumerate()
        {
            let leaving = pose[1..] == pressed[1..];
            let (gap, pair) = checker.gap(pose, leaving);
            assert!(gap > 0.0, "face {} sample {k}: {pair} overlap at {pose:?}", face.face_id);
        }
    }
}
