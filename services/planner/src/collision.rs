//! Collision checks of a joint pose (CELL.md §2): the moving bodies (the object's convex hull
//! from its model, the gripper) against the cell's fixed convex bodies (belt housing, scanner
//! housing, floor plate, further obstacles), with GJK (parry3d) and a safety margin.
//!
//! A bounding sphere around each moving body and the fixed boxes' extents skip the pairs that
//! are far apart; the rest go to GJK, which stops as soon as the pair is known to be apart by
//! more than the margin.

use nalgebra::{Isometry3, Point3, Vector3};
use parry3d::math::{Pose, Vector};
use parry3d::query::{ClosestPoints, closest_points};
use parry3d::shape::{ConvexPolyhedron, Cuboid, Shape};
use sandcell_cell::{BoxBody, CellGeometry, Joints, gripper_boxes, world_from_object};

/// What the check is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Free motion: every pair, with the full margin.
    Free,
    /// Sanding (approach, contact, retract): the object may touch the belt; the gripper keeps
    /// the contact margin from it, everything else the full margin.
    Contact,
}

/// Two bodies closer than allowed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("the {moving} comes within {distance_m:.4} m of the {fixed} (allowed: {allowed_m:.4} m)")]
pub struct Collision {
    /// The moving body (object or a gripper part).
    pub moving: String,
    /// The fixed body.
    pub fixed: String,
    /// Their distance, m (0 when they overlap).
    pub distance_m: f64,
    /// The margin they had to keep, m.
    pub allowed_m: f64,
}

/// The collision model cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    /// The object's points do not span a volume.
    #[error("the object's {0} hull points do not span a volume: its convex hull cannot be built")]
    NoHull(usize),
    /// A margin is negative or not finite.
    #[error("collision margin {0} m must be finite and not negative")]
    BadMargin(f64),
}

struct Solid {
    name: String,
    shape: Box<dyn Shape>,
    /// Pose in W (fixed) or O (moving).
    pose: Isometry3<f64>,
    /// Moving: bounding sphere centre (O) and radius; fixed: AABB corners (W).
    centre: Point3<f64>,
    radius: f64,
    min: Vector3<f64>,
    max: Vector3<f64>,
}

fn to_vector(v: &Vector3<f64>) -> Vector {
    Vector::new(v.x as f32, v.y as f32, v.z as f32)
}

fn to_pose(pose: &Isometry3<f64>) -> Pose {
    let q = pose.rotation.quaternion();
    Pose::from_parts(
        to_vector(&pose.translation.vector),
        parry3d::math::Rot3::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32),
    )
}

fn box_solid(body: &BoxBody) -> Solid {
    let (lo, hi) = body.corners();
    let half = Vector3::from(body.half_extents);
    Solid {
        name: body.name.clone(),
        shape: Box::new(Cuboid::new(to_vector(&half))),
        pose: body.pose(),
        centre: Point3::from(body.center),
        radius: half.norm(),
        min: Vector3::from(lo),
        max: Vector3::from(hi),
    }
}

/// The moving and fixed bodies of one object in the cell.
pub struct CollisionModel {
    geometry: CellGeometry,
    fixed: Vec<Solid>,
    moving: Vec<Solid>,
    margin_m: f64,
    contact_margin_m: f64,
    reach_m: f64,
}

impl std::fmt::Debug for CollisionModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CollisionModel")
            .field("fixed", &self.fixed.iter().map(|s| &s.name).collect::<Vec<_>>())
            .field("moving", &self.moving.iter().map(|s| &s.name).collect::<Vec<_>>())
            .field("margin_m", &self.margin_m)
            .field("reach_m", &self.reach_m)
            .finish()
    }
}

impl CollisionModel {
    /// The model for an object whose convex hull passes through `hull` (O), held by the
    /// standard gripper, in the cell of `geometry`. Free motion keeps `margin_m` from every
    /// fixed body; in contact the gripper keeps `contact_margin_m` from the belt.
    pub fn new(
        geometry: &CellGeometry,
        hull: &[Point3<f64>],
        margin_m: f64,
        contact_margin_m: f64,
    ) -> Result<Self, ModelError> {
        for m in [margin_m, contact_margin_m] {
            if !(m.is_finite() && m >= 0.0) {
                return Err(ModelError::BadMargin(m));
            }
        }
        let points: Vec<Vector> = hull.iter().map(|p| to_vector(&p.coords)).collect();
        let shape =
            ConvexPolyhedron::from_convex_hull(&points).ok_or(ModelError::NoHull(hull.len()))?;
        let (lo, hi) = hull
            .iter()
            .fold((Vector3::repeat(f64::MAX), Vector3::repeat(f64::MIN)), |(lo, hi), p| {
                (lo.inf(&p.coords), hi.sup(&p.coords))
            });
        if hull.len() < 4 || (hi - lo).min() <= 0.0 {
            return Err(ModelError::NoHull(hull.len()));
        }
        let centre = Point3::from((lo + hi) / 2.0);
        let radius = hull.iter().map(|p| (p - centre).norm()).fold(0.0, f64::max);
        let mut moving = vec![Solid {
            name: "object".to_owned(),
            shape: Box::new(shape),
            pose: Isometry3::identity(),
            centre,
            radius,
            min: lo,
            max: hi,
        }];
        moving.extend(gripper_boxes(hull).iter().map(box_solid));
        let fixed: Vec<Solid> = geometry.bodies.all().map(box_solid).collect();
        // How far any moving point can be from the head origin (the θ1/θ2 axes), O frame
        // shifted by the grasp offset.
        let grasp = Vector3::new(0.0, 0.0, geometry.grasp_offset_m);
        let reach_m =
            moving.iter().map(|s| (s.centre.coords + grasp).norm() + s.radius).fold(0.0, f64::max);
        Ok(Self { geometry: geometry.clone(), fixed, moving, margin_m, contact_margin_m, reach_m })
    }

    /// The cell geometry the model was built for.
    pub fn geometry(&self) -> &CellGeometry {
        &self.geometry
    }

    /// The free-motion margin, m.
    pub fn margin_m(&self) -> f64 {
        self.margin_m
    }

    /// The farthest any moving point is from the head origin, m: a joint step `dq` moves no
    /// point more than `|dx| + |dy| + reach · (|dθ1| + |dθ2|)`.
    pub fn reach_m(&self) -> f64 {
        self.reach_m
    }

    /// Checks the pose `q`; the first pair closer than allowed is the error.
    pub fn check(&self, q: &Joints, phase: Phase) -> Result<(), Collision> {
        let world_from_object = world_from_object(&self.geometry, q);
        for (m, moving) in self.moving.iter().enumerate() {
            let centre = world_from_object * moving.centre;
            let pose = world_from_object * moving.pose;
            for (f, fixed) in self.fixed.iter().enumerate() {
                // Belt housing is fixed body 0, the object is moving body 0.
                let allowed = match (phase, m, f) {
                    (Phase::Contact, 0, 0) => continue,
                    (Phase::Contact, _, 0) => self.contact_margin_m,
                    _ => self.margin_m,
                };
                let outside = (fixed.min - centre.coords).sup(&(centre.coords - fixed.max));
                if outside.sup(&Vector3::zeros()).norm() > moving.radius + allowed {
                    continue;
                }
                let near = closest_points(
                    &to_pose(&pose),
                    moving.shape.as_ref(),
                    &to_pose(&fixed.pose),
                    fixed.shape.as_ref(),
                    allowed as f32,
                );
                let touching = match near {
                    Ok(ClosestPoints::Disjoint) => false,
                    Ok(_) => true,
                    // Every pair is convex against a cuboid, which parry supports; should it
                    // not, the pair counts as colliding rather than as free.
                    Err(_) => true,
                };
                if touching {
                    let distance_m = parry3d::query::distance(
                        &to_pose(&pose),
                        moving.shape.as_ref(),
                        &to_pose(&fixed.pose),
                        fixed.shape.as_ref(),
                    )
                    .map_or(0.0, |d| f64::from(d.distance));
                    return Err(Collision {
                        moving: moving.name.clone(),
                        fixed: fixed.name.clone(),
                        distance_m,
                        allowed_m: allowed,
                    });
                }
            }
        }
        Ok(())
    }

    /// Checks every pose of `path`; the first failing sample's index and collision is the error.
    pub fn check_path(&self, path: &[Joints], phase: Phase) -> Result<(), (usize, Collision)> {
        path.iter().enumerate().try_for_each(|(i, q)| self.check(q, phase).map_err(|c| (i, c)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn watch_box_hull() -> Vec<Point3<f64>> {
        let (w, d, h) = (0.06, 0.045, 0.06);
        let mut points = Vec::new();
        for x in [-w, w] {
            for y in [-d, d] {
                for z in [0.0, h] {
                    points.push(Point3::new(x, y, z));
                }
            }
        }
        points
    }

    #[test]
    fn a_pose_far_from_everything_is_free_and_one_in_the_belt_is_named() {
        let geometry = CellGeometry::default();
        let model = CollisionModel::new(&geometry, &watch_box_hull(), 0.005, 0.001).unwrap();
        assert!(model.check(&[0.2, 0.0, 0.0, 0.0], Phase::Free).is_ok());
        // The box's +x side is at x + 0.1 + 0.06; the belt at 0.70.
        assert!(model.check(&[0.534, 0.0, 0.0, 0.0], Phase::Free).is_ok());
        let error = model.check(&[0.537, 0.0, 0.0, 0.0], Phase::Free).unwrap_err();
        assert_eq!((error.moving.as_str(), error.fixed.as_str()), ("object", "belt housing"));
        assert!(error.distance_m < 0.005, "{error}");
        // In contact the object may touch the belt.
        assert!(model.check(&[0.541, 0.0, 0.0, 0.0], Phase::Contact).is_ok());
        // But not so far past it that the gripper reaches the belt (jaws 51 mm ahead of the
        // head, which is 0.1 m ahead of x).
        let error = model.check(&[0.55, 0.0, 0.0, 0.0], Phase::Contact).unwrap_err();
        assert_ne!(error.moving, "object");
    }

    #[test]
    fn a_flat_hull_and_a_negative_margin_are_refused() {
        let geometry = CellGeometry::default();
        let flat: Vec<_> = watch_box_hull().into_iter().filter(|p| p.z == 0.0).collect();
        assert!(matches!(
            CollisionModel::new(&geometry, &flat, 0.005, 0.0),
            Err(ModelError::NoHull(4))
        ));
        assert!(matches!(
            CollisionModel::new(&geometry, &watch_box_hull(), -1.0, 0.0),
            Err(ModelError::BadMargin(_))
        ));
    }
}
