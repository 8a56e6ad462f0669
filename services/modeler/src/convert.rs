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

/// The faces of `model` in another order drawn from `seed` (reversed, then rotated by `seed`),
/// each face's id its new index: the same faces as a re-scan that numbers them otherwise.
pub fn renumber(model: &mut ObjectModel, seed: u64) {
    let n = model.faces().len();
    if n < 2 {
        return;
    }
    let shift = (seed % n as u64) as usize;
    let old: Vec<Face> = model.faces().to_vec();
    for (i, slot) in model.faces[..n].iter_mut().enumerate() {
        *slot = old[(2 * n - 1 - i + shift) % n];
        slot.face_id = i as u32;
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renumbered_faces_are_the_same_faces_under_other_ids() {
        let mut model = ObjectModel { face_count: 5, ..ObjectModel::default() };
        for (i, face) in model.faces[..5].iter_mut().enumerate() {
            face.face_id = i as u32;
            face.offset_m = i as f64;
        }
        renumber(&mut model, 7);
        let offsets: Vec<f64> = model.faces().iter().map(|f| f.offset_m).collect();
        let ids: Vec<u32> = model.faces().iter().map(|f| f.face_id).collect();
        assert_eq!(ids, [0, 1, 2, 3, 4]);
        assert_eq!(offsets, [1.0, 0.0, 4.0, 3.0, 2.0]);
    }
}
