//! Contact of the object with the belt: the compliant back plate of CELL.md §2.
//!
//! The penetration δ is the deepest point of the object (its coated surface, or a hull vertex)
//! beyond the belt plane. The back plate pushes back with `F_n = k_e·δ + c_e·δ̇` (never pulling),
//! shared among the coat cells in contact in proportion to their local depth, so a face pressed
//! flat is loaded evenly and a tilted one only where it is deep. The moving belt drags each cell
//! with `μ·F` along its motion relative to the object.

use nalgebra::{Isometry3, Point3, Vector3, Vector4};
use parry3d::shape::SupportMap;
use sandcell_cell::Belt;

use crate::coat::{Coat, FaceCoat};
use crate::object::Object;

/// The kinematic quantities contact needs.
#[derive(Debug, Clone, Copy)]
pub struct Motion {
    /// world_from_object.
    pose: Isometry3<f64>,
    /// The point where the θ1 and θ2 axes meet, in W.
    head: Vector3<f64>,
    /// Joint velocities (the angular velocity below is derived from them: set only by `new`).
    qd: Vector4<f64>,
    /// The θ2 axis in W (θ1 orients it).
    theta2_axis: Vector3<f64>,
    /// Angular velocity of the object, W.
    omega: Vector3<f64>,
}

impl Motion {
    /// The motion of the object at `pose` with the head at `head`, joint velocities `qd` and
    /// θ1 = `theta1` rad.
    pub fn new(pose: Isometry3<f64>, head: Vector3<f64>, qd: Vector4<f64>, theta1: f64) -> Self {
        let (s1, c1) = theta1.sin_cos();
        let theta2_axis = Vector3::new(s1, 0.0, c1);
        let omega = Vector3::y() * qd[2] + theta2_axis * qd[3];
        Self { pose, head, qd, theta2_axis, omega }
    }

    /// Velocity in W of a point `p` (W) rigidly attached to the object.
    pub fn point_velocity(&self, p: &Vector3<f64>) -> Vector3<f64> {
        Vector3::new(self.qd[0], self.qd[1], 0.0) + self.omega.cross(&(p - self.head))
    }

    /// Generalised joint force of a force `f` (W) applied at `p` (W).
    pub fn joint_force(&self, p: &Vector3<f64>, f: &Vector3<f64>) -> Vector4<f64> {
        let moment = (p - self.head).cross(f);
        Vector4::new(f.x, f.y, moment.y, moment.dot(&self.theta2_axis))
    }
}

/// A coat cell in contact.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PatchCell {
    /// Index of the face grid in [`Coat::faces`].
    pub grid: usize,
    /// Index of the cell in that grid.
    pub cell: usize,
    /// Contact pressure, Pa.
    pub pressure_pa: f64,
    /// Sliding speed of the belt over the cell, m/s.
    pub sliding_m_s: f64,
}

/// The contact of one instant.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Contact {
    /// Penetration δ, m (≤ 0: no contact).
    pub depth_m: f64,
    /// Normal force F_n of the back plate, N (≥ 0).
    pub normal_force_n: f64,
    /// Total force on the object, W, N.
    pub force: Vector3<f64>,
    /// Total torque on the object about the object frame's origin, W, N·m.
    pub torque: Vector3<f64>,
    /// Generalised joint forces τ_e of the contact.
    pub joint_force: Vector4<f64>,
    /// The coat cells in contact.
    pub patch: Vec<PatchCell>,
}

/// How far a face's bound may overstate its reach, m: far above the rounding of poses of a
/// tenth of a metre, far below anything that changes a contact.
const BOUND_MARGIN_M: f64 = 1e-9;

/// How far beyond the belt plane a cell of `grid` can be at `pose` (`facing`: the x of its
/// normal in W, > 0), at most: its cells' rectangle's farthest corner, plus the coat at its
/// initial thickness (a coat only wears), plus a margin for rounding.
fn face_reach(
    grid: &FaceCoat,
    pose: &Isometry3<f64>,
    facing: f64,
    initial_m: f64,
    belt: &Belt,
) -> f64 {
    grid.corners.iter().map(|c| (pose * c).x).fold(f64::MIN, f64::max) + facing * initial_m
        - belt.x_m
        + BOUND_MARGIN_M
}

/// The buffer [`contact`] keeps between calls: the coat cells beyond the belt plane, with
/// their depth and position.
#[derive(Debug, Clone, Default)]
pub struct Scratch {
    candidates: Vec<(usize, usize, f64, Vector3<f64>)>,
}

impl Contact {
    /// No contact, the patch's allocation kept.
    pub(crate) fn clear(&mut self, depth_m: f64) {
        let mut patch = std::mem::take(&mut self.patch);
        patch.clear();
        *self = Contact { depth_m, patch, ..Contact::default() };
    }
}

/// Computes the contact of the object with the belt into `out` (whose patch's allocation is
/// reused, as is `scratch`'s: a tick in contact allocates nothing).
///
/// A face whose cells cannot reach the belt plane (its bound, the corners of its cells'
/// rectangle at the coat's initial thickness, stays short of it) is passed over without
/// visiting its cells; the result is the one visiting them would give.
pub fn contact(
    belt: &Belt,
    object: &Object,
    coat: &Coat,
    motion: &Motion,
    scratch: &mut Scratch,
    out: &mut Contact,
) {
    let pose = &motion.pose;
    // Deepest hull vertex (the substrate), by parry3d's support map along +x.
    let local_x = pose.rotation.inverse() * Vector3::x();
    let support = object.hull.local_support_point(parry3d::math::Vector::new(
        local_x.x as f32,
        local_x.y as f32,
        local_x.z as f32,
    ));
    let support_w = pose * Point3::new(support.x as f64, support.y as f64, support.z as f64);
    let mut depth = support_w.x - belt.x_m;
    let mut deepest = support_w.coords;
    // The coat adds at most its initial thickness: farther from the belt, nothing touches.
    if depth < -coat.initial_m - 1e-6 {
        out.clear(depth);
        return;
    }

    // Coat cells of faces turned towards the belt, on their coated surface.
    let candidates = &mut scratch.candidates;
    candidates.clear();
    for (g, grid) in coat.faces.iter().enumerate() {
        let normal = object.faces[grid.face].normal;
        let facing = (pose.rotation * normal).x;
        if facing <= 0.05 {
            continue;
        }
        // No cell of this face beyond the plane, none deeper than the deepest so far.
        if face_reach(grid, pose, facing, coat.initial_m, belt) <= depth.min(0.0) {
            continue;
        }
        for (c, cell) in grid.cells.iter().enumerate() {
            let p = pose * (cell.centre + normal * cell.thickness_m);
            let d = p.x - belt.x_m;
            if d > 0.0 {
                candidates.push((g, c, d, p.coords));
            }
            if d > depth {
                depth = d;
                deepest = p.coords;
            }
        }
    }
    if depth <= 0.0 {
        out.clear(depth);
        return;
    }
    let depth_rate = motion.point_velocity(&deepest).x;
    let normal_force = (belt.stiffness_n_m * depth + belt.damping_n_s_m * depth_rate).max(0.0);
    let belt_velocity = Vector3::new(0.0, 0.0, -belt.speed_m_s);
    let origin = pose.translation.vector;
    out.clear(depth);
    out.normal_force_n = normal_force;
    let apply = |out: &mut Contact, p: &Vector3<f64>, f_n: f64| -> f64 {
        let relative = belt_velocity - motion.point_velocity(p);
        let sliding = Vector3::new(0.0, relative.y, relative.z);
        let speed = sliding.norm();
        let friction =
            if speed > 1e-9 { sliding * (belt.friction * f_n / speed) } else { Vector3::zeros() };
        let f = Vector3::new(-f_n, 0.0, 0.0) + friction;
        out.force += f;
        out.torque += (p - origin).cross(&f);
        out.joint_force += motion.joint_force(p, &f);
        speed
    };
    let weight: f64 =
        candidates.iter().map(|&(g, c, d, _)| d * coat.faces[g].cells[c].area_m2).sum();
    if weight > 0.0 {
        for &(g, c, d, p) in candidates.iter() {
            let area = coat.faces[g].cells[c].area_m2;
            let share = normal_force * d * area / weight;
            let sliding = apply(out, &p, share);
            out.patch.push(PatchCell {
                grid: g,
                cell: c,
                pressure_pa: share / area,
                sliding_m_s: sliding,
            });
        }
    } else {
        // An edge or corner of the substrate touches: the force acts there, nothing is worn.
        apply(out, &deepest, normal_force);
    }
}

/// Preston's law: each cell in contact loses `K_p · p · v · dt` of coat.
pub fn wear(coat: &mut Coat, patch: &[PatchCell], preston_per_pa: f64, dt_s: f64) {
    for cell in patch {
        let c = &mut coat.faces[cell.grid].cells[cell.cell];
        c.thickness_m =
            (c.thickness_m - preston_per_pa * cell.pressure_pa * cell.sliding_m_s * dt_s).max(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};
    use rand::{RngExt, SeedableRng};
    use std::path::Path;

    /// The bound that lets `contact` pass a face over is never short of any of its cells, in
    /// any orientation, worn or not.
    #[test]
    fn no_cell_reaches_past_its_face_s_bound() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../objects/watch_box.toml");
        let object = Object::load(&path).unwrap();
        let mut coat = Coat::new(&object, 0.005);
        let belt = Belt::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for round in 0..2000 {
            if round == 1000 {
                // Worn unevenly: some cells bare, some half.
                for (k, cell) in coat.faces.iter_mut().flat_map(|g| g.cells.iter_mut()).enumerate()
                {
                    cell.thickness_m *= [0.0, 0.5, 1.0][k % 3];
                }
            }
            let axis = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            let rotation = UnitQuaternion::from_scaled_axis(axis * 3.0);
            let pose = Isometry3::from_parts(
                Translation3::new(belt.x_m + rng.random_range(-0.1..0.1), 0.0, 0.3),
                rotation,
            );
            for grid in &coat.faces {
                let normal = object.faces[grid.face].normal;
                let facing = (pose.rotation * normal).x;
                if facing <= 0.0 {
                    continue;
                }
                let bound = face_reach(grid, &pose, facing, coat.initial_m, &belt);
                for cell in &grid.cells {
                    let d = (pose * (cell.centre + normal * cell.thickness_m)).x - belt.x_m;
                    assert!(
                        d <= bound,
                        "{}: cell at {d} past its bound {bound}",
                        object.faces[grid.face].name
                    );
                }
                // And close enough to pass faces over: the rectangle adds at most a cut-off corner.
                let farthest = grid
                    .cells
                    .iter()
                    .map(|c| (pose * (c.centre + normal * coat.initial_m)).x - belt.x_m)
                    .fold(f64::MIN, f64::max);
                assert!(
                    bound - farthest < 0.02,
                    "{}: bound {bound}, farthest {farthest}",
                    object.faces[grid.face].name
                );
            }
        }
    }
}
