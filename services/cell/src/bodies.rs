//! The cell's solid bodies (CELL.md §2): what the object must not run into, and the gripper that
//! holds it. Plain boxes, so that the scanner simulation renders the same bodies the planner
//! checks for collisions; the object's own convex hull comes from its model.

use nalgebra::{Isometry3, Translation3, Vector3};
use serde::{Deserialize, Serialize};

/// An axis-aligned box (in W for the fixed bodies, in O for the gripper).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct BoxBody {
    /// Name, for messages.
    pub name: String,
    /// Centre, m.
    pub center: [f64; 3],
    /// Half the edge lengths, m (all positive).
    pub half_extents: [f64; 3],
}

impl BoxBody {
    fn new(name: &str, center: [f64; 3], half_extents: [f64; 3]) -> Self {
        Self { name: name.to_owned(), center, half_extents }
    }

    /// The box from its lower and upper corners.
    pub fn from_corners(name: &str, min: [f64; 3], max: [f64; 3]) -> Self {
        Self::new(
            name,
            [0, 1, 2].map(|k| 0.5 * (min[k] + max[k])),
            [0, 1, 2].map(|k| 0.5 * (max[k] - min[k])),
        )
    }

    /// The pose of the box's centre in its frame.
    pub fn pose(&self) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(Vector3::from(self.center)), Default::default())
    }

    /// Lower and upper corners.
    pub fn corners(&self) -> ([f64; 3], [f64; 3]) {
        (
            [0, 1, 2].map(|k| self.center[k] - self.half_extents[k]),
            [0, 1, 2].map(|k| self.center[k] + self.half_extents[k]),
        )
    }
}

/// The fixed bodies of the cell, in W.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct CellBodies {
    /// The sanding belt with its back plate and housing; its −x face is the belt surface. The
    /// object touches it only in the contact phase of a sanding segment.
    pub belt_housing: BoxBody,
    /// The structured-light scanner's housing.
    pub scanner_housing: BoxBody,
    /// The floor plate (its top face is z = 0).
    pub floor_plate: BoxBody,
    /// Further obstacles of a particular cell (guards, fixtures, a second machine).
    pub obstacles: Vec<BoxBody>,
}

impl CellBodies {
    /// The defaults for a belt surface at `belt_x` and a scanner at `scanner`.
    pub fn standard(belt_x: f64, scanner: [f64; 3]) -> Self {
        Self {
            belt_housing: BoxBody::from_corners(
                "belt housing",
                [belt_x, -0.20, 0.0],
                [belt_x + 0.16, 0.20, 0.62],
            ),
            scanner_housing: BoxBody::from_corners(
                "scanner housing",
                [scanner[0] - 0.08, scanner[1] - 0.10, scanner[2] - 0.04],
                [scanner[0], scanner[1] + 0.10, scanner[2] + 0.04],
            ),
            floor_plate: BoxBody::from_corners("floor plate", [-0.6, -0.6, -0.01], [1.2, 0.6, 0.0]),
            obstacles: Vec::new(),
        }
    }

    /// Every fixed body: belt housing first, then scanner housing, floor plate, obstacles.
    pub fn all(&self) -> impl Iterator<Item = &BoxBody> {
        [&self.belt_housing, &self.scanner_housing, &self.floor_plate]
            .into_iter()
            .chain(&self.obstacles)
    }
}

impl Default for CellBodies {
    fn default() -> Self {
        Self::standard(crate::Belt::default().x_m, crate::ScannerMount::default().position)
    }
}

/// The gripper that holds an object whose bounding box in O is `min`..`max`: a holder plate
/// under the object's bottom and four jaws clamping the plate, all below the bottom and inside
/// the footprint, so that no face is shadowed from the belt. In O.
pub fn gripper_boxes(min: &Vector3<f64>, max: &Vector3<f64>) -> Vec<BoxBody> {
    let centre = (min + max) / 2.0;
    let half = (max - min) / 2.0;
    let (plate_h, jaw_t, jaw_w, jaw_h) = (0.006, 0.003, 0.010, 0.008);
    let bottom = min.z;
    let plate = [half.x * 0.75, half.y * 0.75];
    // Jaws just outside the plate, never beyond 95 % of the footprint.
    let jaw_x = (plate[0] + jaw_t).min(0.95 * half.x - jaw_t);
    let jaw_y = (plate[1] + jaw_t).min(0.95 * half.y - jaw_t);
    let jaw_z = bottom - jaw_h - 0.002;
    let at = |dx: f64, dy: f64| [centre.x + dx, centre.y + dy, jaw_z];
    vec![
        BoxBody::new(
            "holder plate",
            [centre.x, centre.y, bottom - plate_h],
            [plate[0], plate[1], plate_h],
        ),
        BoxBody::new("jaw +x", at(jaw_x, 0.0), [jaw_t, jaw_w, jaw_h]),
        BoxBody::new("jaw -x", at(-jaw_x, 0.0), [jaw_t, jaw_w, jaw_h]),
        BoxBody::new("jaw +y", at(0.0, jaw_y), [jaw_w, jaw_t, jaw_h]),
        BoxBody::new("jaw -y", at(0.0, -jaw_y), [jaw_w, jaw_t, jaw_h]),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_gripper_stays_below_the_bottom_and_inside_the_footprint() {
        let (min, max) = (Vector3::new(-0.06, -0.045, 0.0), Vector3::new(0.06, 0.045, 0.06));
        for body in gripper_boxes(&min, &max) {
            let (lo, hi) = body.corners();
            assert!(hi[2] <= 1e-12, "{}: top at {}", body.name, hi[2]);
            assert!(lo[0] >= min.x && hi[0] <= max.x, "{}: x {lo:?}..{hi:?}", body.name);
            assert!(lo[1] >= min.y && hi[1] <= max.y, "{}: y {lo:?}..{hi:?}", body.name);
        }
    }

    #[test]
    fn the_belt_housing_starts_at_the_belt_surface() {
        let bodies = CellBodies::default();
        let (lo, _) = bodies.belt_housing.corners();
        assert_eq!(lo[0], crate::CellGeometry::default().belt.x_m);
        assert_eq!(bodies.all().count(), 3);
    }
}
