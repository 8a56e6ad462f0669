//! Between the wire types of `sandcell-ipc` and the modeler's own types.

use sandcell_ipc::msg::{Face, MAX_FACES, MAX_POLYGON_VERTICES, ObjectModel, Point};
use sandcell_pointcloud::Cloud;

use crate::pipeline::Model;

/// A received cloud slice as a [`Cloud`] (a copy: the view is kept after the sample is released).
pub fn cloud_from_points(points: &[Point]) -> Cloud {
    let mut cloud = Cloud::with_capacity(points.len());
    for p in points {
        cloud.push([p.x, p.y, p.z], p.intensity);
    }
    cloud
}

/// The wire form of a model. Faces beyond [`MAX_FACES`] or polygons beyond
/// [`MAX_POLYGON_VERTICES`] vertices do not fit: the error says so.
pub fn object_model(model: &Model, model_id: u64, scan_set_id: u64) -> Result<ObjectModel, String> {
    if model.faces.len() > MAX_FACES {
        return Err(format!(
            "the model has {} faces, the wire format holds {MAX_FACES}",
            model.faces.len()
        ));
    }
    let mut out = ObjectModel {
        model_id,
        scan_set_id,
        face_count: model.faces.len() as u32,
        ..ObjectModel::default()
    };
    out.registration_rms_m = model.views.iter().map(|v| v.rmse_m).fold(0.0, f64::max);
    for (i, face) in model.faces.iter().enumerate() {
        if face.polygon.len() > MAX_POLYGON_VERTICES {
            return Err(format!(
                "face {i} has {} polygon vertices, the wire format holds {MAX_POLYGON_VERTICES}",
                face.polygon.len()
            ));
        }
        let mut wire = Face {
            normal: face.normal.into(),
            offset_m: face.offset,
            centroid: face.centroid.coords.into(),
            area_m2: face.area_m2,
            fit_rms_m: face.fit_rms_m,
            point_count: face.point_count as u64,
            vertex_count: face.polygon.len() as u32,
            face_id: i as u32,
            sandable: u32::from(face.sandable),
            ..Face::default()
        };
        for (slot, vertex) in wire.vertices.iter_mut().zip(&face.polygon) {
            *slot = vertex.coords.into();
        }
        out.faces[i] = wire;
    }
    Ok(out)
}
