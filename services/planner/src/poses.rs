//! Where the robot must be to present a face: to the belt for sanding, to the scanner for
//! inspection.
//!
//! A face with outward normal n (object frame) points along +x of the world when
//! `Rot_y(θ1) · Rot_z(θ2) · n = x̂`: θ2 = atan2(−n_y, n_x) turns it into the x–z plane, then
//! θ1 = atan2(n_z, √(n_x² + n_y²)) tilts it to +x. A face pointing straight up leaves θ2 free; it
//! takes the θ2 nearest the previous pose. Of the equivalent θ2 ± 2π the one nearest the
//! previous pose is taken. x and y then put the face's centroid on the belt's contact line.

use nalgebra::{Point3, Vector3};
use sandcell_cell::{CellGeometry, Joints, world_from_object};

use crate::reach::{FacePose, Unreachable, check_limits};

/// A face to present, object frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FaceTarget {
    /// Name, for messages.
    pub name: String,
    /// Outward unit normal.
    pub normal: Vector3<f64>,
    /// Centroid of the face polygon, m.
    pub centroid: Point3<f64>,
}

/// The pose that presents `face` with its centroid at the belt plane (`standoff_m` short of it)
/// on the line y = 0, and θ2 nearest `near_theta2`; a joint it would put outside its limits is
/// the error (at the contact pose for `standoff_m` = 0, else at the standoff pose).
pub fn sanding_pose(
    geometry: &CellGeometry,
    face: &FaceTarget,
    standoff_m: f64,
    near_theta2: f64,
) -> Result<Joints, Unreachable> {
    let n = face.normal.normalize();
    let horizontal = (n.x * n.x + n.y * n.y).sqrt();
    let theta1 = n.z.atan2(horizontal);
    let theta2 = if horizontal < 1e-9 { near_theta2 } else { (-n.y).atan2(n.x) };
    let theta2 = nearest_turn(geometry, theta2, near_theta2);
    // With x = y = 0, where does the centroid land? Shift x, y to put it on the belt line.
    let at_zero = world_from_object(geometry, &[0.0, 0.0, theta1, theta2]) * face.centroid;
    let q = [geometry.belt.x_m - standoff_m - at_zero.x, -at_zero.y, theta1, theta2];
    let pose = if standoff_m == 0.0 { FacePose::Contact } else { FacePose::Standoff };
    check_limits(&geometry.limits, &q, pose)?;
    Ok(q)
}

/// Of `theta2 + 2πk` within the limits, the one nearest `near`.
fn nearest_turn(geometry: &CellGeometry, theta2: f64, near: f64) -> f64 {
    let limits = &geometry.limits;
    (-2..=2)
        .map(|k| theta2 + k as f64 * core::f64::consts::TAU)
        .filter(|t| *t >= limits.min[3] && *t <= limits.max[3])
        .min_by(|a, b| (a - near).abs().total_cmp(&(b - near).abs()))
        .unwrap_or(theta2)
}

/// The scan-station pose that shows `face` to the scanner for inspection: x and y of the scan
/// pose, θ2 turning the face's horizontal direction towards the scanner (nearest
/// `near_theta2`), θ1 tilting its normal to the scanner's elevation as far as the θ1 limits
/// allow (a face pointing up is seen from above at the lower limit).
pub fn inspection_pose(geometry: &CellGeometry, face: &FaceTarget, near_theta2: f64) -> Joints {
    let n = face.normal.normalize();
    let base = geometry.scanner.scan_pose;
    let head = sandcell_cell::head_origin(geometry, &base);
    let to_scanner = Vector3::from(geometry.scanner.position) - head;
    let azimuth = to_scanner.y.atan2(to_scanner.x);
    let elevation = to_scanner.z.atan2(to_scanner.xy().norm());
    let horizontal = n.xy().norm();
    let theta2 = if horizontal < 1e-9 { near_theta2 } else { azimuth - n.y.atan2(n.x) };
    let theta2 = nearest_turn(geometry, theta2, near_theta2);
    let limits = &geometry.limits;
    let theta1 = (elevation - n.z.atan2(horizontal)).clamp(limits.min[2], limits.max[2]);
    [base[0], base[1], theta1, theta2]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn face(name: &str, normal: [f64; 3], centroid: [f64; 3]) -> FaceTarget {
        FaceTarget {
            name: name.into(),
            normal: Vector3::from(normal).normalize(),
            centroid: Point3::from(centroid),
        }
    }

    #[test]
    fn each_pose_turns_its_face_to_the_belt_with_the_centroid_on_the_belt_line() {
        let g = CellGeometry::default();
        let faces = [
            face("top", [0.0, 0.0, 1.0], [0.0, 0.0, 0.06]),
            face("side +x", [1.0, 0.0, 0.0], [0.06, 0.0, 0.03]),
            face("side -y", [0.0, -1.0, 0.0], [0.0, -0.045, 0.03]),
            face("chamfer +x+y", [1.0, 1.0, 0.0], [0.047, 0.047, 0.03]),
            face("top chamfer -x", [-1.0, 0.0, 1.0], [-0.056, 0.0, 0.056]),
        ];
        let mut near = 0.0;
        for f in &faces {
            let q = &sanding_pose(&g, f, 0.0, near).unwrap();
            near = q[3];
            let pose = world_from_object(&g, q);
            let n = pose.rotation * f.normal;
            assert!((n - Vector3::x()).norm() < 1e-9, "{}: normal {n:?}", f.name);
            let c = pose * f.centroid;
            assert!(
                (c.x - g.belt.x_m).abs() < 1e-9 && c.y.abs() < 1e-9,
                "{}: centroid {c:?}",
                f.name
            );
            assert!(g.limits.contains(q), "{}: {q:?}", f.name);
        }
    }

    #[test]
    fn an_inspection_pose_turns_the_face_towards_the_scanner() {
        let g = CellGeometry::default();
        let scanner = Point3::from(g.scanner.position);
        for f in [
            face("side +x", [1.0, 0.0, 0.0], [0.06, 0.0, 0.03]),
            face("chamfer +x+y", [1.0, 1.0, 0.0], [0.047, 0.047, 0.03]),
            face("top chamfer -y", [0.0, -1.0, 1.0], [0.0, -0.041, 0.056]),
        ] {
            let q = inspection_pose(&g, &f, 0.0);
            assert!(g.limits.contains(&q), "{}: {q:?}", f.name);
            let pose = world_from_object(&g, &q);
            let towards = (scanner - pose * f.centroid).normalize();
            let n = pose.rotation * f.normal;
            assert!(n.dot(&towards) > 0.97, "{}: normal {n:?} vs {towards:?}", f.name);
        }
    }

    #[test]
    fn a_face_pointing_down_needs_theta1_below_its_limit() {
        let g = CellGeometry::default();
        let faces = [
            face("top", [0.0, 0.0, 1.0], [0.0, 0.0, 0.06]),
            face("underside", [1.0, 0.0, -1.0], [0.05, 0.0, 0.005]),
        ];
        assert!(sanding_pose(&g, &faces[0], 0.0, 0.0).is_ok());
        let error = sanding_pose(&g, &faces[1], 0.0, 0.0).unwrap_err();
        let Unreachable::JointLimit { pose, joint, value, limit } = error else {
            panic!("{error:?}");
        };
        assert_eq!((pose, joint), (FacePose::Contact, crate::reach::Joint::Theta1));
        assert!((value + core::f64::consts::FRAC_PI_4).abs() < 1e-12, "{value}");
        assert_eq!(limit, g.limits.min[2]);
    }

    #[test]
    fn a_face_the_x_carriage_cannot_bring_to_the_belt_is_beyond_reach() {
        let mut g = CellGeometry::default();
        g.limits.max[0] = 0.3;
        let side = face("side +x", [1.0, 0.0, 0.0], [0.06, 0.0, 0.03]);
        let error = sanding_pose(&g, &side, 0.01, 0.0).unwrap_err();
        let Unreachable::BeyondReach { pose, joint, value, limit } = error else {
            panic!("{error:?}");
        };
        assert_eq!((pose, joint, limit), (FacePose::Standoff, crate::reach::Joint::X, 0.3));
        // The belt at 0.70, the head 0.10 ahead of x, the side 0.06 ahead of the head, 10 mm short.
        assert!((value - 0.53).abs() < 1e-9, "{value}");
        assert!(error.to_string().contains("beyond the carriage's travel"), "{error}");
    }
}
