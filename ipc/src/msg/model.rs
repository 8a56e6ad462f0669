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

    /// Where the face points in the object frame, for people.
    pub fn direction(&self) -> FaceDirection {
        FaceDirection::of(self.normal)
    }
}

/// Where a face points in the object frame O (+z up, the object held on its bottom face), as a
/// person names it: `top`, `side, 60°`, `chamfer, 60° / 45° up`, `overhang, 0° / 15° down`,
/// `bottom`. Azimuths are measured in the xy plane from +x towards +y, 0–359°; a normal within
/// [`FaceDirection::LEVEL_DEG`] of the horizontal is a side, within that of the vertical a top
/// or bottom.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaceDirection {
    /// Facing up (+z).
    Top,
    /// Facing down (−z).
    Bottom,
    /// Facing sideways.
    Side {
        /// Azimuth of the normal, degrees.
        azimuth_deg: u32,
    },
    /// Between a side and the top.
    Chamfer {
        /// Azimuth of the normal, degrees.
        azimuth_deg: u32,
        /// Elevation of the normal above the horizontal, degrees.
        up_deg: u32,
    },
    /// Between a side and the bottom: the face leans out over its lower edge.
    Overhang {
        /// Azimuth of the normal, degrees.
        azimuth_deg: u32,
        /// Depression of the normal below the horizontal, degrees.
        down_deg: u32,
    },
}

impl FaceDirection {
    /// How far from the horizontal or the vertical a normal may lean and still count as a
    /// side, a top or a bottom, degrees.
    pub const LEVEL_DEG: f64 = 5.0;

    /// The direction of an outward normal given in O (need not be unit length).
    pub fn of(normal: [f64; 3]) -> Self {
        let [x, y, z] = normal;
        let horizontal = x.hypot(y);
        let elevation = z.atan2(horizontal).to_degrees();
        let azimuth_deg = (y.atan2(x).to_degrees().round() as i64).rem_euclid(360) as u32;
        let level = Self::LEVEL_DEG;
        if elevation >= 90.0 - level {
            Self::Top
        } else if elevation <= level - 90.0 {
            Self::Bottom
        } else if elevation.abs() < level {
            Self::Side { azimuth_deg }
        } else if elevation > 0.0 {
            Self::Chamfer { azimuth_deg, up_deg: elevation.round() as u32 }
        } else {
            Self::Overhang { azimuth_deg, down_deg: (-elevation).round() as u32 }
        }
    }
}

impl std::fmt::Display for FaceDirection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Top => f.write_str("top"),
            Self::Bottom => f.write_str("bottom"),
            Self::Side { azimuth_deg } => write!(f, "side, {azimuth_deg}°"),
            Self::Chamfer { azimuth_deg, up_deg } => {
                write!(f, "chamfer, {azimuth_deg}° / {up_deg}° up")
            }
            Self::Overhang { azimuth_deg, down_deg } => {
                write!(f, "overhang, {azimuth_deg}° / {down_deg}° down")
            }
        }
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

    /// The face with id `face_id`, if the model has it.
    pub fn face(&self, face_id: u32) -> Option<&Face> {
        self.faces().iter().find(|f| f.face_id == face_id)
    }
}

impl_stamped!(ObjectModel);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faces_are_named_by_where_they_point() {
        let named = |n: [f64; 3]| FaceDirection::of(n).to_string();
        assert_eq!(named([0.0, 0.0, 1.0]), "top");
        assert_eq!(named([0.0, 0.0, -2.0]), "bottom");
        assert_eq!(named([1.0, 0.0, 0.0]), "side, 0°");
        let (s, c) = 60f64.to_radians().sin_cos();
        assert_eq!(named([c, s, 0.01]), "side, 60°");
        assert_eq!(named([0.0, -1.0, 0.0]), "side, 270°");
        let up = 45f64.to_radians();
        assert_eq!(named([c * up.cos(), s * up.cos(), up.sin()]), "chamfer, 60° / 45° up");
        let down = 15f64.to_radians();
        assert_eq!(named([down.cos(), 0.0, -down.sin()]), "overhang, 0° / 15° down");
    }
}
