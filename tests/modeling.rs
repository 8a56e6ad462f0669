//! The modeler's core on simulated scans: the 8 + 1 views of CELL.md §1 give the object's faces.

mod common;

use sandcell_modeler::{ModelParams, View, build_model};
use sandcell_pointcloud::Cloud;
use sandcell_sim::world::World;

fn check_model(object_file: &str) {
    let (world, views) = common::scan_set(object_file);
    let model =
        build_model(&views, &world.config().geometry, &ModelParams::default()).expect("model");
    let object = world.object();
    let coat = object.coat_m;
    let sandable: Vec<_> = model.faces.iter().filter(|f| f.sandable).collect();
    println!(
        "{object_file}: {} sandable faces of {} truth",
        sandable.len(),
        object.sandable_faces().count()
    );
    assert_eq!(sandable.len(), object.sandable_faces().count(), "sandable faces");
    for (_, truth) in object.sandable_faces() {
        let found = sandable
            .iter()
            .max_by(|a, b| a.normal.dot(&truth.normal).total_cmp(&b.normal.dot(&truth.normal)))
            .unwrap();
        let angle = found.normal.dot(&truth.normal).clamp(-1.0, 1.0).acos().to_degrees();
        // The scanner sees the coated surface, `coat` above the substrate.
        let offset_error = (found.offset - (truth.offset + coat)).abs();
        let area_error = (found.area_m2 - truth.area_m2).abs() / truth.area_m2;
        println!(
            "  {:<16} angle {angle:.3}°  plane {:.3} mm  area {:+.2} %",
            truth.name,
            offset_error * 1e3,
            (found.area_m2 / truth.area_m2 - 1.0) * 100.0
        );
        assert!(angle < 1.0, "{}: normal off by {angle}°", truth.name);
        assert!(offset_error < 0.3e-3, "{}: plane off by {} mm", truth.name, offset_error * 1e3);
        assert!(area_error < 0.05, "{}: area off by {} %", truth.name, area_error * 100.0);
    }
    for report in &model.views {
        let angle = report.correction.rotation.angle().to_degrees();
        let shift = report.correction.translation.vector.norm();
        println!(
            "  view {}: kept {} of {}, correction {:.4} mm {:.4}°, rmse {:.3} mm",
            report.view,
            report.kept,
            report.raw,
            shift * 1e3,
            angle,
            report.rmse_m * 1e3
        );
        // The joint angles of a simulated view are exact: any correction is registration error.
        assert!(shift < 0.2e-3 && angle < 0.1, "view {}: {report:?}", report.view);
        assert!(report.rmse_m < 0.2e-3, "view {}: {report:?}", report.view);
    }
}

#[test]
fn the_watch_box_is_modeled_with_its_13_faces() {
    check_model("watch_box.toml");
}

#[test]
fn the_hex_box_is_modeled_with_its_faces() {
    check_model("hex_box.toml");
}

/// Its +x side leans out 15° (the planner leaves it out: θ1 cannot reach −15°), but the scanner
/// sees it and the model has it.
#[test]
fn the_overhang_box_is_modeled_with_its_overhanging_side() {
    check_model("overhang_box.toml");
}

/// A view of the box in the object frame, cut to the field limits and cleaned.
fn object_frame_view(world: &World, view: &View) -> Vec<[f32; 3]> {
    use nalgebra::Point3;
    use sandcell_pointcloud::sor::statistical_outlier_removal;
    let params = ModelParams::default();
    let object_from_world =
        sandcell_cell::world_from_object(&world.config().geometry, &view.q).inverse();
    let mut local = Cloud::default();
    for p in &view.cloud.points {
        let q = object_from_world * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        local.push([q.x as f32, q.y as f32, q.z as f32], 0.0);
    }
    let local = local.select(&params.field_limits.inside(&local));
    let kept = statistical_outlier_removal(&local, &params.sor).unwrap();
    sandcell_pointcloud::filter::voxel_grid(&local.select(&kept), 0.001).points
}

#[test]
fn icp_recovers_a_10_degree_20_mm_offset_between_two_views_and_refuses_unrelated_clouds() {
    use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
    use sandcell_pointcloud::icp::{IcpMethod, IcpParams, Target, icp};
    use sandcell_pointcloud::normals::estimate_normals;

    let (world, views) = common::scan_set("watch_box.toml");
    let target_points = object_frame_view(&world, &views[0]);
    let source_true = object_frame_view(&world, &views[1]);
    let offset = Isometry3::from_parts(
        Translation3::new(0.020, 0.0, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 10f64.to_radians()),
    );
    let source: Vec<[f32; 3]> = source_true
        .iter()
        .map(|p| {
            let q = offset * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            [q.x as f32, q.y as f32, q.z as f32]
        })
        .collect();
    let normals = estimate_normals(&target_points, 20, [0.0, 0.0, 1.0]);
    let target = Target::new(target_points, normals).unwrap();
    // Coarse to fine: point-to-point from far, then point-to-plane close in.
    let mut transform = Isometry3::identity();
    for (method, reach, keep) in [
        (IcpMethod::PointToPoint, 0.05, 0.7),
        (IcpMethod::PointToPlane, 0.01, 0.9),
        (IcpMethod::PointToPlane, 0.002, 0.9),
    ] {
        let params = IcpParams {
            method,
            max_correspondence_m: reach,
            keep_fraction: keep,
            max_iterations: 100,
            ..IcpParams::default()
        };
        transform = icp(&source, &target, transform, &params).unwrap().transform;
    }
    let final_params = IcpParams { max_correspondence_m: 0.002, ..IcpParams::default() };
    let result = icp(&source, &target, transform, &final_params).unwrap();
    let error = result.transform * offset;
    let (angle, shift) = (error.rotation.angle().to_degrees(), error.translation.vector.norm());
    println!(
        "recovered 10°/20 mm to {angle:.4}° and {:.4} mm, rmse {:.3} mm",
        shift * 1e3,
        result.rmse_m * 1e3
    );
    assert!(result.converged, "{result:?}");
    assert!(angle < 0.05 && shift < 0.1e-3, "error {angle}°, {} mm", shift * 1e3);

    // An unrelated cloud (the hex box seen from elsewhere) does not converge.
    let (hex_world, hex_views) = common::scan_set("hex_box.toml");
    let unrelated = object_frame_view(&hex_world, &hex_views[4]);
    let shifted: Vec<[f32; 3]> = unrelated.iter().map(|p| [p[0] + 0.3, p[1], p[2]]).collect();
    let result = icp(&shifted, &target, Isometry3::identity(), &final_params).unwrap();
    assert!(!result.converged, "{result:?}");
}
