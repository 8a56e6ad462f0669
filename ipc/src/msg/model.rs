//! The object model: the planar faces the modeler found.

use iceoryx2::prelude::ZeroCopySend;

use super::{Stamp, impl_stamped};

/// The most faces an object model holds.
pub const MAX_FACES: usize = 64;
/// The most vertices of one face's boundary polygon.
pub const MAX_POLYGON_VERTICES: usize = 32;

/// One planar face of the object, in the object frame O (origin at the bottom centre of the
/// object, +z up; CELL.md §3).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("sandcell/Face")]
pub struct Face {
    /// Outward unit normal n of the face plane, in O.
    pub normal: [f64; 3],
    /// Plane offset d of `n·p = d` for points p of the face, m.
    pub offset_m: f64,
    /// Centroid of the face polygon, in O, m.
    pub centroid: [f64; 3],
    /// Area of the face polygon, m².
    pub area_m2: f64,
    /// RMS distance of the face's points from the fitted plane, m.
    pub fit_rms_m: f64,
    /// Number of measured points the face was fitted to.
    pub point_count: u64,
    /// Boundary polygon, counter-clockwise seen from outside (along −n), in O, m. Only the
    /// first `vertex_count` entries are valid.
    pub vertices: [[f64; 3]; MAX_POLYGON_VERTICES],
    /// Number of valid entries of `vertices`.
    pub vertex_count: u32,
    /// Stable id of the face within its model (its index in [`ObjectModel::faces`]).
    pub face_id: u32,
    /// 1 for a face to sand, 0 for the face the gripper holds.
    pub sandable: u32,
    /// Always 0.
    pub reserved: u32,
}

impl Default for Face {
    fn default() -> Self {
        Self {
            normal: [0.0; 3],
            offset_m: 0.0,
            centroid: [0.0; 3],
            area_m2: 0.0,
            fit_rms_m: 0.0,
            point_count: 0,
            vertices: [[0.0; 3]; MAX_POLYGON_VERTICES],
            vertex_count: 0,
            face_id: 0,
            sandable: 0,
            reserved: 0,
        }
    }
}

impl Face {
    /// The valid vertices of the boundary polygon.
    pub fn polygon(&self) -> &[[f64; 3]] {
        &self.vertices[..(self.vertex_count as usize).min(MAX_POLYGON_VERTICES)]
    }
}

/// The object model, published by the modeler once per scan set.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("sandcell/ObjectModel")]
pub struct ObjectModel {
    /// Sequence number and times.
    pub stamp: Stamp,
    /// Unique id of this model within the cell's run.
    pub model_id: u64,
    /// The scan set the model was built from.
    pub scan_set_id: u64,
    /// Worst per-view registration RMS error, m.
    pub registration_rms_m: f64,
    /// Number of valid entries of `faces`.
    pub face_count: u32,
    /// Always 0.
    pub reserved: u32,
    /// The faces; only the first `face_count` are valid.
    pub faces: [Face; MAX_FACES],
}

impl Default for ObjectModel {
    fn default() -> Self {
        Self {
            stamp: Stamp::default(),
            model_id: 0,
            scan_set_id: 0,
            registration_rms_m: 0.0,
            face_count: 0,
            reserved: 0,
            faces: [Face::default(); MAX_FACES],
        }
    }
}

impl ObjectModel {
    /// The valid faces.
    pub fn faces(&self) -> &[Face] {
        &self.faces[..(self.face_count as usize).min(MAX_FACES)]
    }
}

impl_stamped!(ObjectModel);
