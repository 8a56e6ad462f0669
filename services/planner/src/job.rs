//! The plan of a whole job on one object: the poses of every face, the face order, and the
//! trajectory segments the controller executes.
//!
//! Every face is inspected before and after it is sanded (CELL.md §1 step 5), so the robot
//! goes scan station → belt → scan station for each face. The motions that depend on the order
//! are therefore those between the inspection poses of consecutive faces; the cost of a
//! transition a → b in the order (paper eq. 12 over the planned paths) is that move plus face
//! b's own round trip to the belt, so the order's cost is the cost of the whole job's motion.

use nalgebra::{Point3, Vector3};
use sandcell_cell::{CellGeometry, Joints};

use crate::collision::{Collision, CollisionModel, ModelError, Phase};
use crate::config::{OrderMethod, PlannerConfig};
use crate::order::{OrderError, Tour, genetic, held_karp};
use crate::path::{path_cost, straight_line};
use crate::poses::{FaceTarget, Unreachable, inspection_pose, sanding_pose};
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
    /// Faces that cannot be presented to the belt.
    #[error("{}", .0.iter().map(ToString::to_string).collect::<Vec<_>>().join("; "))]
    Unreachable(Vec<Unreachable>),
    /// A face's sanding poses collide.
    #[error("face {face_id} cannot be sanded: at its {pose} pose {collision}")]
    PoseCollides {
        /// The face.
        face_id: u32,
        /// Which pose.
        pose: &'static str,
        /// What collides.
        collision: Collision,
    },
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
    cost: Vec<Vec<f64>>,
    order: OrderReport,
}

impl JobPlan {
    /// Plans the job on an object with these faces (and convex hull points, O) from `start`.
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
        let poses = face_poses(geometry, config, &model, &faces, start[3])?;
        let mut plan = Self {
            config: config.clone(),
            model,
            faces,
            poses,
            cost: Vec::new(),
            order: OrderReport {
                order: Vec::new(),
                cost: 0.0,
                genetic_cost: None,
                optimum_cost: None,
            },
        };
        let cost = plan.build_cost_matrix(start)?;
        let n = plan.faces.len();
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

    /// The faces, as given.
    pub fn faces(&self) -> &[JobFace] {
        &self.faces
    }

    /// The poses of each face (same indices as [`JobPlan::faces`]).
    pub fn poses(&self) -> &[FacePoses] {
        &self.poses
    }

    /// The order.
    pub fn order(&self) -> &OrderReport {
        &self.order
    }

    /// The order's cost matrix: node 0 the start, node i face i − 1.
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

    fn index(&self, face_id: u32) -> Result<usize, PlanError> {
        self.faces.iter().position(|f| f.face_id == face_id).ok_or(PlanError::UnknownFace(face_id))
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

    /// Cost matrix over node 0 = `start` and node i = face i − 1 (see the module docs).
    fn build_cost_matrix(&self, start: &Joints) -> Result<Vec<Vec<f64>>, PlanError> {
        let n = self.faces.len();
        let step = self.config.transition.max_step_m;
        let reach = self.model.reach_m();
        let w = &self.config.weights;
        let mut round = Vec::with_capacity(n);
        for (face, poses) in self.faces.iter().zip(&self.poses) {
            let name = &face.target.name;
            let out = self.transition(
                &format!("scan station → face {name:?}"),
                &poses.inspect,
                &poses.standoff,
            )?;
            let back = self.transition(
                &format!("face {name:?} → scan station"),
                &poses.standoff,
                &poses.inspect,
            )?;
            let press = path_cost(&straight_line(&poses.standoff, &poses.contact, reach, step), w);
            round.push(self.transition_cost(&out) + self.transition_cost(&back) + 2.0 * press);
        }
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

/// The poses of every face; unreachable faces are all named in one error.
fn face_poses(
    geometry: &CellGeometry,
    config: &PlannerConfig,
    model: &CollisionModel,
    faces: &[JobFace],
    near_theta2: f64,
) -> Result<Vec<FacePoses>, PlanError> {
    let mut out = Vec::with_capacity(faces.len());
    let mut unreachable = Vec::new();
    let (mut near_sand, mut near_inspect) = (near_theta2, near_theta2);
    for face in faces {
        let contact = match sanding_pose(geometry, &face.target, 0.0, near_sand) {
            Ok(q) => q,
            Err(e) => {
                unreachable.push(e);
                continue;
            }
        };
        near_sand = contact[3];
        let standoff = [contact[0] - config.standoff_m, contact[1], contact[2], contact[3]];
        let inspect = inspection_pose(geometry, &face.target, near_inspect);
        near_inspect = inspect[3];
        for (pose, q, phase) in [
            ("standoff", &standoff, Phase::Free),
            ("contact", &contact, Phase::Contact),
            ("inspection", &inspect, Phase::Free),
        ] {
            model.check(q, phase).map_err(|collision| PlanError::PoseCollides {
                face_id: face.face_id,
                pose,
                collision,
            })?;
        }
        let press =
            straight_line(&standoff, &contact, model.reach_m(), config.transition.max_step_m);
        model.check_path(&press, Phase::Contact).map_err(|(_, collision)| {
            PlanError::PoseCollides { face_id: face.face_id, pose: "approach", collision }
        })?;
        out.push(FacePoses { contact, standoff, inspect });
    }
    if unreachable.is_empty() { Ok(out) } else { Err(PlanError::Unreachable(unreachable)) }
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
    let model = CollisionModel::new(
        geometry,
        &config.scan_envelope.corners(),
        config.margin_m,
        config.contact_margin_m,
    )?;
    let what = format!("to scan view {view}");
    let transition = Planner::new(&model, config.transition)
        .plan(from, &goal)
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
