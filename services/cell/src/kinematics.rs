//! Forward kinematics of the 4-DOF robot.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::geometry::{CellGeometry, Joints};

/// The point where the θ1 and θ2 axes meet, in W: `(x + head_offset_x, y, z0)`.
pub fn head_origin(geometry: &CellGeometry, q: &Joints) -> Vector3<f64> {
    Vector3::new(q[0] + geometry.head_offset_x_m, q[1], geometry.z0_m)
}

/// The pose of the object frame O in W for joint positions `q`.
pub fn world_from_object(geometry: &CellGeometry, q: &Joints) -> Isometry3<f64> {
    let head = Isometry3::from_parts(
        Translation3::from(head_origin(geometry, q)),
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), q[2])
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q[3]),
    );
    head * Translation3::new(0.0, 0.0, geometry.grasp_offset_m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn upright_object_sits_on_the_head() {
        let g = CellGeometry::default();
        let pose = world_from_object(&g, &[0.2, 0.1, 0.0, 0.0]);
        let origin = pose * Point3::origin();
        assert!((origin - Point3::new(0.3, 0.1, 0.25)).norm() < 1e-12);
    }

    #[test]
    fn tilting_theta1_by_a_right_angle_turns_the_top_towards_the_belt() {
        let g = CellGeometry::default();
        let pose = world_from_object(&g, &[0.0, 0.0, core::f64::consts::FRAC_PI_2, 0.0]);
        let up = pose.rotation * Vector3::z();
        assert!((up - Vector3::x()).norm() < 1e-12);
    }

    #[test]
    fn theta2_turns_about_the_object_vertical_axis() {
        let g = CellGeometry::default();
        let pose = world_from_object(&g, &[0.0, 0.0, 0.0, core::f64::consts::FRAC_PI_2]);
        assert!((pose.rotation * Vector3::x() - Vector3::y()).norm() < 1e-12);
    }

    #[test]
    fn a_scan_set_turns_in_even_steps_and_ends_with_a_tilted_view_within_the_limits() {
        let g = CellGeometry::default();
        let views = g.scan_views(crate::geometry::SCAN_TURNS);
        assert_eq!(views.len(), 9);
        for pair in views[..8].windows(2) {
            assert!((pair[1][3] - pair[0][3] - core::f64::consts::FRAC_PI_4).abs() < 1e-12);
        }
        assert_eq!(views[8][2], g.limits.min[2]);
        assert!(views.iter().all(|q| g.limits.contains(q)));
    }

    #[test]
    fn default_geometry_is_valid_and_bad_values_are_named() {
        assert!(CellGeometry::default().validate().is_ok());
        let mut g = CellGeometry::default();
        g.limits.min[0] = 1.0;
        let error = g.validate().unwrap_err();
        assert_eq!(error.key, "limits.min[0]");
    }
}
