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

use crate::coat::Coat;
use crate::object::Object;

/// The kinematic quantities contact needs.
#[derive(Debug, Clone, Copy)]
pub struct Motion {
    /// world_from_object.
    pub pose: Isometry3<f64>,
    /// The point where the θ1 and θ2 axes meet, in W.
    pub head: Vector3<f64>,
    /// Joint velocities.
    pub qd: Vector4<f64>,
    /// θ1, rad (orients the θ2 axis).
    pub theta1: f64,
}

impl Motion {
    /// Velocity in W of a point `p` (W) rigidly attached to the object.
    pub fn point_velocity(&self, p: &Vector3<f64>) -> Vector3<f64> {
        let (s1, c1) = self.theta1.sin_cos();
        let omega = Vector3::y() * self.qd[2] + Vector3::new(s1, 0.0, c1) * self.qd[3];
        Vector3::new(self.qd[0], self.qd[1], 0.0) + omega.cross(&(p - self.head))
    }

    /// Generalised joint force of a force `f` (W) applied at `p` (W).
    pub fn joint_force(&self, p: &Vector3<f64>, f: &Vector3<f64>) -> Vector4<f64> {
        let (s1, c1) = self.theta1.sin_cos();
        let moment = (p - self.head).cross(f);
        Vector4::new(f.x, f.y, moment.y, moment.dot(&Vector3::new(s1, 0.0, c1)))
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

/// Computes the contact of the object with the belt.
pub fn contact(belt: &Belt, object: &Object, coat: &Coat, motion: &Motion) -> Contact {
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
        return Contact { depth_m: depth, ..Contact::default() };
    }

    // Coat cells of faces turned towards the belt, on their coated surface.
    let mut candidates: Vec<(usize, usize, f64, Vector3<f64>)> = Vec::new();
    for (g, grid) in coat.faces.iter().enumerate() {
        let normal = object.faces[grid.face].normal;
        if (pose.rotation * normal).x <= 0.05 {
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
        return Contact { depth_m: depth, ..Contact::default() };
    }
    let depth_rate = motion.point_velocity(&deepest).x;
    let normal_force = (belt.stiffness_n_m * depth + belt.damping_n_s_m * depth_rate).max(0.0);
    let belt_velocity = Vector3::new(0.0, 0.0, -belt.speed_m_s);
    let origin = pose.translation.vector;
    let mut out = Contact { depth_m: depth, normal_force_n: normal_force, ..Contact::default() };
    let mut apply = |p: &Vector3<f64>, f_n: f64| -> f64 {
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
        for &(g, c, d, p) in &candidates {
            let area = coat.faces[g].cells[c].area_m2;
            let share = normal_force * d * area / weight;
            let sliding = apply(&p, share);
            out.patch.push(PatchCell {
                grid: g,
                cell: c,
                pressure_pa: share / area,
                sliding_m_s: sliding,
            });
        }
    } else {
        // An edge or corner of the substrate touches: the force acts there, nothing is worn.
        apply(&deepest, normal_force);
    }
    out
}

/// Preston's law: each cell in contact loses `K_p · p · v · dt` of coat.
pub fn wear(coat: &mut Coat, patch: &[PatchCell], preston_per_pa: f64, dt_s: f64) {
    for cell in patch {
        let c = &mut coat.faces[cell.grid].cells[cell.cell];
        c.thickness_m =
            (c.thickness_m - preston_per_pa * cell.pressure_pa * cell.sliding_m_s * dt_s).max(0.0);
    }
}
