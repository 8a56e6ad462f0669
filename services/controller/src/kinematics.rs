//! The controller's task space: where a reference point of the object is, and how joint motion
//! moves it.
//!
//! Task coordinates `x = h(q) = [p_x, p_y, θ1, θ2]`: the world x and y of a reference point c on
//! the object (the centre of the face being sanded, or the object frame's origin in free
//! motion), and the two rotations that hold the face's orientation. `p_x` is the coordinate
//! along the contact normal: a face presented to the belt points along +x. With
//! `p = head(q) + Rot_y(θ1) · Rot_z(θ2) · (c + grasp)`:
//!
//! ```text
//! J(q) = | 1  0  ∂p_x/∂θ1  ∂p_x/∂θ2 |
//!        | 0  1  ∂p_y/∂θ1  ∂p_y/∂θ2 |
//!        | 0  0  1         0        |
//!        | 0  0  0         1        |
//! ```
//!
//! This J is never singular, but the pseudo-inverse is damped (`Jᵀ(JJᵀ + λ²I)⁻¹`) so that a
//! task choice that can be singular stays bounded.

use nalgebra::{Matrix3, Matrix4, Point3, Vector3, Vector4};
use sandcell_cell::{CellGeometry, head_origin};

/// The task map for one reference point.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskMap {
    geometry: CellGeometry,
    /// The reference point in O, m.
    point: Vector3<f64>,
    /// Damping λ of the pseudo-inverse.
    damping: f64,
}

fn rot_y(a: f64) -> (Matrix3<f64>, Matrix3<f64>) {
    let (s, c) = a.sin_cos();
    (
        Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c),
        Matrix3::new(-s, 0.0, c, 0.0, 0.0, 0.0, -c, 0.0, -s),
    )
}

fn rot_z(b: f64) -> (Matrix3<f64>, Matrix3<f64>) {
    let (s, c) = b.sin_cos();
    (
        Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0),
        Matrix3::new(-s, -c, 0.0, c, -s, 0.0, 0.0, 0.0, 0.0),
    )
}

impl TaskMap {
    /// The task map of the point `point` (O frame) with pseudo-inverse damping `damping`.
    pub fn new(geometry: &CellGeometry, point: Point3<f64>, damping: f64) -> Self {
        Self { geometry: geometry.clone(), point: point.coords, damping }
    }

    /// The cell geometry.
    pub fn geometry(&self) -> &CellGeometry {
        &self.geometry
    }

    /// The reference point, O.
    pub fn point(&self) -> Point3<f64> {
        Point3::from(self.point)
    }

    fn arm(&self) -> Vector3<f64> {
        self.point + Vector3::new(0.0, 0.0, self.geometry.grasp_offset_m)
    }

    /// The reference point's world position.
    pub fn position(&self, q: &Vector4<f64>) -> Vector3<f64> {
        let (ry, _) = rot_y(q[2]);
        let (rz, _) = rot_z(q[3]);
        head_origin(&self.geometry, &[q[0], q[1], q[2], q[3]]) + ry * rz * self.arm()
    }

    /// `h(q)`.
    pub fn task(&self, q: &Vector4<f64>) -> Vector4<f64> {
        let p = self.position(q);
        Vector4::new(p.x, p.y, q[2], q[3])
    }

    /// `J(q)`.
    pub fn jacobian(&self, q: &Vector4<f64>) -> Matrix4<f64> {
        let (ry, dry) = rot_y(q[2]);
        let (rz, drz) = rot_z(q[3]);
        let arm = self.arm();
        let d1 = dry * rz * arm;
        let d2 = ry * drz * arm;
        Matrix4::new(
            1.0, 0.0, d1.x, d2.x, //
            0.0, 1.0, d1.y, d2.y, //
            0.0, 0.0, 1.0, 0.0, //
            0.0, 0.0, 0.0, 1.0,
        )
    }

    /// The task motion `(x, ẋ, ẍ)` of the joint motion `(q, q̇, q̈)`: `ẋ = J q̇`,
    /// `ẍ = J q̈ + J̇ q̇` (J̇ by a central difference along q̇).
    pub fn motion(
        &self,
        q: &Vector4<f64>,
        qd: &Vector4<f64>,
        qdd: &Vector4<f64>,
    ) -> (Vector4<f64>, Vector4<f64>, Vector4<f64>) {
        let j = self.jacobian(q);
        let eps = 1e-6;
        let j_rate =
            (self.jacobian(&(q + qd * eps)) - self.jacobian(&(q - qd * eps))) / (2.0 * eps);
        (self.task(q), j * qd, j * qdd + j_rate * qd)
    }

    /// The damped pseudo-inverse `Jᵀ(JJᵀ + λ²I)⁻¹`.
    pub fn pseudo_inverse(&self, j: &Matrix4<f64>) -> Matrix4<f64> {
        let jjt = j * j.transpose() + Matrix4::identity() * (self.damping * self.damping);
        // JJᵀ + λ²I is symmetric positive definite for λ > 0 (and for a full-rank J).
        match jjt.cholesky() {
            Some(chol) => j.transpose() * chol.inverse(),
            None => j.transpose() * jjt.try_inverse().unwrap_or_else(Matrix4::zeros),
        }
    }
}

/// The generalised joint forces τ_e of a wrench measured in the tool frame T (axes of O,
/// origin at O's origin; force in N, torque about that origin in N·m) at joint pose `q`:
/// the force along x and y, the moment about the θ1 axis (world y through the head) and
/// about the θ2 axis (the tool's z).
pub fn joint_forces(
    geometry: &CellGeometry,
    q: &Vector4<f64>,
    force: &Vector3<f64>,
    torque: &Vector3<f64>,
) -> Vector4<f64> {
    let joints = [q[0], q[1], q[2], q[3]];
    let pose = sandcell_cell::world_from_object(geometry, &joints);
    let f = pose.rotation * force;
    let origin = pose.translation.vector;
    let moment = pose.rotation * torque + (origin - head_origin(geometry, &joints)).cross(&f);
    let (s1, c1) = q[2].sin_cos();
    Vector4::new(f.x, f.y, moment.y, moment.dot(&Vector3::new(s1, 0.0, c1)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use sandcell_cell::world_from_object;

    #[test]
    fn the_task_position_is_the_forward_kinematics_and_the_jacobian_its_derivative() {
        let g = CellGeometry::default();
        let map = TaskMap::new(&g, Point3::new(0.06, 0.01, 0.03), 1e-6);
        let q = Vector4::new(0.3, -0.05, 0.7, 1.2);
        let p = world_from_object(&g, &[q[0], q[1], q[2], q[3]]) * map.point();
        assert!((map.position(&q) - p.coords).norm() < 1e-12);
        let j = map.jacobian(&q);
        let eps = 1e-7;
        for k in 0..4 {
            let mut dq = Vector4::zeros();
            dq[k] = eps;
            let numeric = (map.task(&(q + dq)) - map.task(&(q - dq))) / (2.0 * eps);
            assert!(
                (numeric - j.column(k)).norm() < 1e-6,
                "column {k}: {numeric} vs {}",
                j.column(k)
            );
        }
        let inverse = map.pseudo_inverse(&j);
        assert!((inverse * j - Matrix4::identity()).norm() < 1e-6);
    }
}
