//! The plan of a whole job on one object: the poses of every face, the face order, and the
//! trajectory segments the controller executes.
//!
//! Every face is inspected before and after it is sanded (CELL.md §1 step 5), so the robot
//! goes scan station → belt → scan station for each face. The motions that depend on the order
//! are therefore those between the inspection poses of consecutive faces; the cost of a
//! transition a → b in the order (paper eq. 12 over the planned paths) is that move plus face
//! b's own round trip to the belt, so the order's cost is the cost of the whole job's motion.
//!
//! A face the cell cannot sand (a pose it needs is outside the joint limits or collides, or no
//! free path leads to the belt and back: [`Unreachable`]) is left out of the plan with its
//! reason; the others are ordered and planned as usual. An object none of whose faces can be
//! sanded has an empty order.

use nalgebra::{Point3, Vector3};
use sandcell_cell::{CellGeometry, Joints};

use crate::collision::{CollisionModel, ModelError, Phase};
use crate::config::{OrderMethod, PlannerConfig};
use crate::order::{OrderError, Tour, genetic, held_karp};
use crate::path::{path_cost, straight_line};
use crate::poses::{FaceTarget, inspection_pose, sanding_pose};
use crate::reach::{FacePose, Leg, Unreachable, check_limits};
use crate::trajectory::{TimedPose, time_scale};
use crate::transition::{Method, Planner, Transition, TransitionError};

/// A face of the model to sand.
#[derive(Debug, Clone, PartialEq)]
pub struct JobFace {
    /// The model's face id.
    pub face_id: u32,
    /// The face.
    pub target: FaceTarget,
}

/// Where the robot stands for one face.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FacePoses {
    /// The face's centre touches the belt surface (δ = 0).
    pub contact: Joints,
    /// The same, `standoff` short of the belt: where the approach starts and the retract ends.
    pub standoff: Joints,
    /// At the scan station, the face turned to the scanner.
    pub inspect: Joints,
}

/// What a segment does (mirrors the wire's segment kinds).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SegmentKind {
    /// Free motion.
    Transition,
    /// Towards the belt until first contact.
    Approach,
    /// The contact phase.
    Sand,
    /// Away from the belt.
    Retract,
}

/// One trajectory segment.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// What it does.
    pub kind: SegmentKind,
    /// The face it leads to or sands; `None` for the scan station's first view.
    pub face_id: Option<u32>,
    /// The samples (for `Sand`: the contact pose, held while the controller presses).
    pub samples: Vec<TimedPose>,
    /// How its path was found (free motion).
    pub method: Option<Method>,
    /// For `Sand`: the joint x at which the face's centre meets the belt surface, m.
    pub contact_x_m: f64,
}

/// A face of the job the plan leaves out, and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("face {name:?} cannot be sanded: {reason}")]
pub struct UnreachableFace {
    /// The model's face id.
    pub face_id: u32,
    /// The face's name.
    pub name: String,
    /// Why.
    pub reason: Unreachable,
}

/// The order chosen and how it compares.
#[derive(Debug, Clone, PartialEq)]
pub struct OrderReport {
    /// Indices into the job's faces, in sanding order.
    pub order: Vec<usize>,
    /// Its cost (eq. 12 over the job's planned motion).
    pub cost: f64,
    /// The genetic algorithm's cost, when it ran.
    pub genetic_cost: Option<f64>,
    /// The exact optimum, when Held–Karp ran.
    pub optimum_cost: Option<f64>,
}

impl OrderReport {
    /// The GA's relative gap to the optimum, when both ran.
    pub fn genetic_gap(&self) -> Option<f64> {
        let (g, o) = (self.genetic_cost?, self.optimum_cost?);
        Some(if o > 0.0 { g / o - 1.0 } else { 0.0 })
    }
}

/// A job cannot be planned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// Settings out of range.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// The collision model cannot be built.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The model has no sandable face.
    #[error("the model has no sandable face: nothing to plan")]
    NoFaces,
    /// A transition cannot be planned.
    #[error("{what}: {error}")]
    Transition {
        /// Which transition.
        what: String,
        /// Why.
        error: Box<TransitionError>,
    },
    /// The order cannot be computed.
    #[error(transparent)]
    Order(#[from] OrderError),
    /// A face id not in the plan.
    #[error("face {0} is not in the plan")]
    UnknownFace(u32),
    /// A face the plan left out because it cannot be sanded.
    #[error(transparent)]
    Unreachable(Box<UnreachableFace>),
    /// A scan view the scan set does not have.
    #[error("scan view {view} does not exist: the scan set has views 0..{views}")]
    UnknownView {
        /// The view asked for.
        view: usize,
        /// Views in the scan set.
        views: usize,
    },
    /// A segment would be longer than the wire allows.
    #[error("joint limits: {0}")]
    Limits(#[from] crate::lspb::LimitError),
}

/// The plan of a job.
#[derive(Debug)]
pub struct JobPlan {
    config: PlannerConfig,
    model: CollisionModel,
    faces: Vec<JobFace>,
    poses: Vec<FacePoses>,
    unreachable: Vec<UnreachableFace>,
    cost: Vec<Vec<f64>>,
    order: OrderReport,
}

impl JobPlan {
    /// Plans the job on an object with these faces (and convex hull points, O) from `start`:
    /// every face the cell can sand is ordered and planned; the others are left out, each with
    /// its reason ([`JobPlan::unreachable`]).
    pub fn new(
        config: &PlannerConfig,
        hull: &[Point3<f64>],
        faces: Vec<JobFace>,
        start: &Joints,
    ) -> Result<Self, PlanError> {
        config.validate()?;
        let geometry = &config.geometry;
        if faces.is_empty() {
            return Err(PlanError::NoFaces);
        }
        let model = CollisionModel::new(geometry, hull, config.margin_m, config.contact_margin_m)?;
        let given: Vec<u32> = faces.iter().map(|f| f.face_id).collect();
        let (faces, poses, unreachable) = face_poses(geometry, config, &model, faces, start[3]);
        let mut plan = Self {
            config: config.clone(),
            model,
            faces,
            poses,
            unreachable,
            cost: vec![vec![0.0]],
            order: OrderReport {
                order: Vec::new(),
                cost: 0.0,
                genetic_cost: None,
                optimum_cost: None,
            },
        };
        let round = plan.round_trips();
        plan.unreachable.sort_by_key(|u| given.iter().position(|id| *id == u.face_id));
        let n = plan.faces.len();
        if n == 0 {
            return Ok(plan);
        }
        let cost = plan.build_cost_matrix(start, &round)?;
        // Held–Karp alone where it is cheaper than the GA; otherwise the GA, checked against
        // Held–Karp as long as that is tractable.
        let exact_only = config.order == OrderMethod::Auto && n <= config.exact_default_max_faces;
        let exact = if n <= config.exact_max_faces { Some(held_karp(&cost)?) } else { None };
        let ga = match &exact {
            Some(_) if exact_only => None,
            _ => Some(genetic(&cost, &config.genetic)?),
        };
        let best: Tour = match (&exact, &ga) {
            (Some(e), Some(g)) if g.cost < e.cost => g.clone(),
            (Some(e), _) => e.clone(),
            (None, Some(g)) => g.clone(),
            // The GA runs whenever Held–Karp does not.
            (None, None) => genetic(&cost, &config.genetic)?,
        };
        plan.cost = cost;
        plan.order = OrderReport {
            order: best.order.iter().map(|node| node - 1).collect(),
            cost: best.cost,
            genetic_cost: ga.map(|g| g.cost),
            optimum_cost: exact.map(|e| e.cost),
        };
        Ok(plan)
    }

    /// The faces planned (those the cell can sand), in the order given.
    pub fn faces(&self) -> &[JobFace] {
        &self.faces
    }

    /// The poses of each face planned (same indices as [`JobPlan::faces`]).
    pub fn poses(&self) -> &[FacePoses] {
        &self.poses
    }

    /// The faces left out because they cannot be sanded, in the order given, with the reason.
    pub fn unreachable(&self) -> &[UnreachableFace] {
        &self.unreachable
    }

    /// The order over the faces planned (indices into [`JobPlan::faces`]); empty when no face
    /// can be sanded.
    pub fn order(&self) -> &OrderReport {
        &self.order
    }

    /// The order's cost matrix: node 0 the start, node i face i − 1 of [`JobPlan::faces`].
    pub fn cost_matrix(&self) -> &[Vec<f64>] {
        &self.cost
    }

    /// The collision model.
    pub fn collision_model(&self) -> &CollisionModel {
        &self.model
    }

    fn planner(&self) -> Planner<'_> {
        Planner::new(&self.model, self.config.transition)
    }

    /// The index of a face planned; a face left out is refused with its reason.
    fn index(&self, face_id: u32) -> Result<usize, PlanError> {
        if let Some(i) = self.faces.iter().position(|f| f.face_id == face_id) {
            return Ok(i);
        }
        match self.unreachable.iter().find(|u| u.face_id == face_id) {
            Some(left_out) => Err(PlanError::Unreachable(Box::new(left_out.clone()))),
            None => Err(PlanError::UnknownFace(face_id)),
        }
    }

    fn transition(&self, what: &str, from: &Joints, to: &Joints) -> Result<Transition, PlanError> {
        self.planner().plan(from, to).map_err(|error| PlanError::Transition {
            what: what.to_owned(),
            error: Box::new(error),
        })
    }

    fn transition_cost(&self, transition: &Transition) -> f64 {
        path_cost(
            &transition.samples(&self.model, self.config.transition.max_step_m),
            &self.config.weights,
        )
    }

    /// The cost of each face's round trip from its inspection pose to the belt and back; a face
    /// whose trips cannot be planned is moved to the unreachable ones.
    fn round_trips(&mut self) -> Vec<f64> {
        let step = self.config.transition.max_step_m;
        let reach = self.model.reach_m();
        let planner = Planner::new(&self.model, self.config.transition);
        let mut round = Vec::with_capacity(self.faces.len());
        let mut failed = Vec::new();
        for (i, (face, poses)) in self.faces.iter().zip(&self.poses).enumerate() {
            let trip = planner
                .plan(&poses.inspect, &poses.standoff)
                .map_err(|e| (Leg::ToBelt, e))
                .and_then(|out| {
                    let back = planner
                        .plan(&poses.standoff, &poses.inspect)
                        .map_err(|e| (Leg::FromBelt, e))?;
                    Ok((out, back))
                });
            match trip {
                Ok((out, back)) => {
                    let press = straight_line(&poses.standoff, &poses.contact, reach, step);
                    round.push(
                        self.transition_cost(&out)
                            + self.transition_cost(&back)
                            + 2.0 * path_cost(&press, &self.config.weights),
                    );
                }
                Err((leg, error)) => failed.push((
                    i,
                    UnreachableFace {
                        face_id: face.face_id,
                        name: face.target.name.clone(),
                        reason: Unreachable::NoPath { leg, error: Box::new(error) },
                    },
                )),
            }
        }
        for (i, face) in failed.into_iter().rev() {
            self.faces.remove(i);
            self.poses.remove(i);
            self.unreachable.push(face);
        }
        round
    }

    /// Cost matrix over node 0 = `start` and node i = face i − 1 (see the module docs), with
    /// each face's round trip to the belt.
    fn build_cost_matrix(&self, start: &Joints, round: &[f64]) -> Result<Vec<Vec<f64>>, PlanError> {
        let n = self.faces.len();
        let exits: Vec<Joints> =
            std::iter::once(*start).chain(self.poses.iter().map(|p| p.inspect)).collect();
        let mut cost = vec![vec![0.0; n + 1]; n + 1];
        for (a, exit) in exits.iter().enumerate() {
            for b in 1..=n {
                if a == b {
                    continue;
                }
                let name = &self.faces[b - 1].target.name;
                let between = self.transition(
                    &format!("scan station → inspection of face {name:?}"),
                    exit,
                    &self.poses[b - 1].inspect,
                )?;
                cost[a][b] = self.transition_cost(&between) + round[b - 1];
            }
        }
        Ok(cost)
    }

    fn free_segment(
        &self,
        what: &str,
        from: &Joints,
        to: &Joints,
        face_id: Option<u32>,
    ) -> Result<Segment, PlanError> {
        let transition = self.transition(what, from, to)?;
        let limits = &self.model.geometry().limits;
        let samples = time_scale(
            &transition.vias,
            &limits.velocity,
            &limits.acceleration,
            self.config.period_s,
        )?;
        Ok(Segment {
            kind: SegmentKind::Transition,
            face_id,
            samples,
            method: Some(transition.method),
            contact_x_m: 0.0,
        })
    }

    /// A transition from `from` to the scan station: to the inspection pose of `face_id`, or
    /// with `None` to the first scan view.
    pub fn to_scan_station(
        &self,
        from: &Joints,
        face_id: Option<u32>,
    ) -> Result<Segment, PlanError> {
        let (goal, what) = match face_id {
            Some(id) => {
                (self.poses[self.index(id)?].inspect, format!("to the inspection of face {id}"))
            }
            None => (
                self.model.geometry().scan_views(sandcell_cell::SCAN_TURNS)[0],
                "to the scan station".to_owned(),
            ),
        };
        self.free_segment(&what, from, &goal, face_id)
    }

    /// The segments that sand face `face_id` from `from`: transition to its standoff pose,
    /// approach, contact phase, retract to the standoff pose.
    pub fn sanding_segments(&self, from: &Joints, face_id: u32) -> Result<Vec<Segment>, PlanError> {
        let poses = self.poses[self.index(face_id)?];
        let name = &self.faces[self.index(face_id)?].target.name;
        let transition =
            self.free_segment(&format!("to face {name:?}"), from, &poses.standoff, Some(face_id))?;
        let limits = &self.model.geometry().limits;
        let mut slow = limits.velocity;
        slow[0] = slow[0].min(self.config.contact.approach_speed_m_s);
        let approach = time_scale(
            &[poses.standoff, poses.contact],
            &slow,
            &limits.acceleration,
            self.config.period_s,
        )?;
        let retract = time_scale(
            &[poses.contact, poses.standoff],
            &slow,
            &limits.acceleration,
            self.config.period_s,
        )?;
        let at_rest = TimedPose { t_s: 0.0, q: poses.contact, qd: [0.0; 4], qdd: [0.0; 4] };
        let segment = |kind, samples| Segment {
            kind,
            face_id: Some(face_id),
            samples,
            method: None,
            contact_x_m: poses.contact[0],
        };
        Ok(vec![
            transition,
            segment(SegmentKind::Approach, approach),
            segment(SegmentKind::Sand, vec![at_rest]),
            segment(SegmentKind::Retract, retract),
        ])
    }

    /// The contact settings.
    pub fn config(&self) -> &PlannerConfig {
        &self.config
    }
}

/// The poses of every face, checked against the joint limits and for collisions: the faces
/// whose poses can be had with their poses, and the others with the reason.
fn face_poses(
    geometry: &CellGeometry,
    config: &PlannerConfig,
    model: &CollisionModel,
    faces: Vec<JobFace>,
    near_theta2: f64,
) -> (Vec<JobFace>, Vec<FacePoses>, Vec<UnreachableFace>) {
    let mut reachable = Vec::with_capacity(faces.len());
    let mut out = Vec::with_capacity(faces.len());
    let mut unreachable = Vec::new();
    // θ2 at the belt and at the scan station, of the face before.
    let mut near = (near_theta2, near_theta2);
    for face in faces {
        match poses_of(geometry, config, model, &face.target, near) {
            Ok(poses) => {
                near = (poses.contact[3], poses.inspect[3]);
                reachable.push(face);
                out.push(poses);
            }
            Err(reason) => unreachable.push(UnreachableFace {
                face_id: face.face_id,
                name: face.target.name,
                reason,
            }),
        }
    }
    (reachable, out, unreachable)
}

/// The poses of one face, θ2 at the belt and at the scan station nearest `near` (the previous
/// face's); the first pose that cannot be had is the error.
fn poses_of(
    geometry: &CellGeometry,
    config: &PlannerConfig,
    model: &CollisionModel,
    target: &FaceTarget,
    near: (f64, f64),
) -> Result<FacePoses, Unreachable> {
    let contact = sanding_pose(geometry, target, 0.0, near.0)?;
    let standoff = [contact[0] - config.standoff_m, contact[1], contact[2], contact[3]];
    check_limits(&geometry.limits, &standoff, FacePose::Standoff)?;
    let inspect = inspection_pose(geometry, target, near.1);
    check_limits(&geometry.limits, &inspect, FacePose::Inspection)?;
    for (pose, q, phase) in [
        (FacePose::Standoff, &standoff, Phase::Free),
        (FacePose::Contact, &contact, Phase::Contact),
        (FacePose::Inspection, &inspect, Phase::Free),
    ] {
        model.check(q, phase).map_err(|collision| Unreachable::Collision { pose, collision })?;
    }
    let press = straight_line(&standoff, &contact, model.reach_m(), config.transition.max_step_m);
    model
        .check_path(&press, Phase::Contact)
        .map_err(|(_, collision)| Unreachable::Collision { pose: FacePose::Approach, collision })?;
    Ok(FacePoses { contact, standoff, inspect })
}

/// The faces of an object model as job faces (its outward normal and centroid, O).
pub fn job_face(
    face_id: u32,
    name: String,
    normal: Vector3<f64>,
    centroid: Point3<f64>,
) -> JobFace {
    JobFace { face_id, target: FaceTarget { name, normal, centroid } }
}
/// The move from `from` to view `view` of the scan set, made before any model exists: every
/// body is checked against the scan envelope (`scan-envelope`, the box any object the cell can
/// model lies in) in place of the object, so the move is safe whatever the object turns out to be.
pub fn scan_view_segment(
    config: &PlannerConfig,
    from: &Joints,
    view: usize,
) -> Result<Segment, PlanError> {
    config.validate()?;
    let geometry = &config.geometry;
    let views = geometry.scan_views(sandcell_cell::SCAN_TURNS);
    let goal = *views.get(view).ok_or(PlanError::UnknownView { view, views: views.len() })?;
    envelope_move(config, from, &goal, format!("to scan view {view}"))
}

/// The move from `from` to the docking pose (`geometry.dock-pose`), where the gripper takes
/// and leaves the parts; checked against the scan envelope like a scan view's, so it is safe
/// with a part in the gripper or none.
pub fn dock_segment(config: &PlannerConfig, from: &Joints) -> Result<Segment, PlanError> {
    config.validate()?;
    envelope_move(config, from, &config.geometry.dock_pose, "to the dock".to_owned())
}

/// A collision-free move `what` from `from` to `goal`, every body checked against the scan
/// envelope in place of the object.
fn envelope_move(
    config: &PlannerConfig,
    from: &Joints,
    goal: &Joints,
    what: String,
) -> Result<Segment, PlanError> {
    let geometry = &config.geometry;
    let model = CollisionModel::new(
        geometry,
        &config.scan_envelope.corners(),
        config.margin_m,
        config.contact_margin_m,
    )?;
    let transition = Planner::new(&model, config.transition)
        .plan(from, goal)
        .map_err(|error| PlanError::Transition { what, error: Box::new(error) })?;
    let samples = time_scale(
        &transition.vias,
        &geometry.limits.velocity,
        &geometry.limits.acceleration,
        config.period_s,
    )?;
    Ok(Segment {
        kind: SegmentKind::Transition,
        face_id: None,
        samples,
        method: Some(transition.method),
        contact_x_m: 0.0,
    })
}

#[cfg(test)]
mod tests {
    use sandcell_cell::BoxBody;
    use sandcell_cell::polytope::{self, HalfSpace};

    use super::*;
    use crate::reach::Joint;

    /// The overhang box of `objects/overhang_box.toml`: its vertices and its sandable faces
    /// (ids: the planes' indices in the file; 2 is the side that leans out).
    fn overhang_box() -> (Vec<Point3<f64>>, Vec<JobFace>) {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../objects/overhang_box.toml");
        let file: toml::Table = std::fs::read_to_string(path).unwrap().parse().unwrap();
        let number = |v: &toml::Value| v.as_float().or(v.as_integer().map(|i| i as f64)).unwrap();
        let planes: Vec<(String, Vector3<f64>, f64, bool)> = file["face"]
            .as_array()
            .unwrap()
            .iter()
            .map(|face| {
                let normal: Vec<f64> =
                    face["normal"].as_array().unwrap().iter().map(number).collect();
                let normal = Vector3::new(normal[0], normal[1], normal[2]);
                let sandable = face.get("sandable").is_none_or(|s| s.as_bool().unwrap());
                let name = face["name"].as_str().unwrap().to_owned();
                (name, normal.normalize(), number(&face["offset"]) / normal.norm(), sandable)
            })
            .collect();
        let half_spaces: Vec<HalfSpace> = planes
            .iter()
            .map(|(_, normal, offset, _)| HalfSpace { normal: *normal, offset: *offset })
            .collect();
        let vertices = polytope::vertices(&half_spaces);
        let mut faces: Vec<JobFace> = polytope::faces(&half_spaces, &vertices)
            .into_iter()
            .filter(|f| planes[f.plane].3)
            .map(|f| {
                let (name, normal, _, _) = &planes[f.plane];
                job_face(f.plane as u32, name.clone(), *normal, f.centroid)
            })
            .collect();
        faces.sort_by_key(|f| f.face_id);
        assert_eq!(faces.len(), 13);
        assert_eq!(faces[1].target.name, "overhang +x");
        (vertices, faces)
    }

    fn start(config: &PlannerConfig) -> Joints {
        config.geometry.scan_views(sandcell_cell::SCAN_TURNS)[0]
    }

    #[test]
    fn a_job_on_the_overhang_box_sands_every_other_face_and_names_the_side_it_cannot_reach() {
        let config = PlannerConfig::default();
        let (hull, faces) = overhang_box();
        let plan = JobPlan::new(&config, &hull, faces, &start(&config)).unwrap();

        // The side leaning out would need θ1 = −15°, below its limit.
        let [left_out] = plan.unreachable() else {
            panic!("one face left out: {:?}", plan.unreachable());
        };
        assert_eq!((left_out.face_id, left_out.name.as_str()), (2, "overhang +x"));
        let Unreachable::JointLimit { pose, joint, value, limit } = left_out.reason else {
            panic!("{:?}", left_out.reason);
        };
        assert_eq!((pose, joint), (FacePose::Contact, Joint::Theta1));
        assert!((value + 15f64.to_radians()).abs() < 1e-12, "{value}");
        assert_eq!(limit, config.geometry.limits.min[2]);
        assert_eq!(
            left_out.reason.to_string(),
            "θ1 would need -0.262 rad at the contact pose, limit -0.170 rad"
        );

        // The other twelve are ordered (Held–Karp: the optimum) and planned.
        let ids: Vec<u32> = plan.faces().iter().map(|f| f.face_id).collect();
        let others: Vec<u32> = (1..=13).filter(|id| *id != 2).collect();
        assert_eq!(ids, others);
        let report = plan.order();
        let mut ordered: Vec<u32> = report.order.iter().map(|&i| ids[i]).collect();
        assert_eq!(report.optimum_cost, Some(report.cost));
        assert!(report.cost > 0.0);
        let mut q = start(&config);
        for &i in &report.order {
            let id = ids[i];
            let to_station = plan.to_scan_station(&q, Some(id)).unwrap();
            assert_eq!(to_station.samples.last().unwrap().q, plan.poses()[i].inspect);
            let segments = plan.sanding_segments(&plan.poses()[i].inspect, id).unwrap();
            let kinds: Vec<SegmentKind> = segments.iter().map(|s| s.kind).collect();
            assert_eq!(
                kinds,
                [
                    SegmentKind::Transition,
                    SegmentKind::Approach,
                    SegmentKind::Sand,
                    SegmentKind::Retract
                ]
            );
            assert!(segments.iter().all(|s| s.face_id == Some(id)));
            q = plan.poses()[i].standoff;
        }
        ordered.sort_unstable();
        assert_eq!(ordered, others);

        // The face left out is refused with its reason.
        for error in [
            plan.sanding_segments(&q, 2).unwrap_err(),
            plan.to_scan_station(&q, Some(2)).unwrap_err(),
        ] {
            assert!(matches!(error, PlanError::Unreachable(ref face) if face.face_id == 2));
            assert_eq!(
                error.to_string(),
                "face \"overhang +x\" cannot be sanded: θ1 would need -0.262 rad at the contact \
                 pose, limit -0.170 rad"
            );
        }
        assert!(matches!(plan.sanding_segments(&q, 99), Err(PlanError::UnknownFace(99))));
    }

    #[test]
    fn with_the_belt_walled_off_no_face_is_reachable_the_order_is_empty_and_each_face_says_why() {
        let mut config = PlannerConfig::default();
        // A guard across the whole front of the belt, 40 mm to 100 mm short of it.
        config.geometry.bodies.obstacles.push(BoxBody::from_corners(
            "guard",
            [0.60, -0.30, 0.0],
            [0.66, 0.30, 0.60],
        ));
        let (hull, faces) = overhang_box();
        let plan = JobPlan::new(&config, &hull, faces, &start(&config)).unwrap();
        assert!(plan.faces().is_empty() && plan.poses().is_empty());
        assert!(plan.order().order.is_empty());
        assert_eq!(plan.order().cost, 0.0);
        let ids: Vec<u32> = plan.unreachable().iter().map(|f| f.face_id).collect();
        assert_eq!(ids, (1..=13).collect::<Vec<u32>>(), "every face, in the order given");
        for face in plan.unreachable() {
            match &face.reason {
                Unreachable::JointLimit { joint: Joint::Theta1, .. } if face.face_id == 2 => {}
                Unreachable::Collision { pose: FacePose::Standoff, collision }
                    if face.face_id != 2 =>
                {
                    assert_eq!(
                        (collision.moving.as_str(), collision.fixed.as_str()),
                        ("object", "guard")
                    );
                    // The object reaches back through the guard.
                    assert_eq!(collision.distance_m, 0.0);
                    assert_eq!(
                        face.reason.to_string(),
                        "at the standoff pose the object overlaps the guard (it must keep 5.0 mm \
                         from it)"
                    );
                }
                other => panic!("face {}: {other:?}", face.face_id),
            }
        }
        // Nothing to sand; the robot can still go to the scan station.
        assert!(matches!(
            plan.sanding_segments(&start(&config), 1),
            Err(PlanError::Unreachable(_))
        ));
        assert!(plan.to_scan_station(&start(&config), None).is_ok());
    }
}
