//! The cell's solid bodies (CELL.md §2): what the object must not run into, and the gripper that
//! holds it. Plain boxes, so that the scanner simulation renders the same bodies the planner
//! checks for collisions; the object's own convex hull comes from its model.

use nalgebra::{Isometry3, Point3, Translation3, Vector2, Vector3};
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

// `CellBodies::default()`, the bodies of the default belt and scanner, is in `geometry.rs`
// beside those defaults.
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

/// The gripper that holds a convex object whose vertices in O are `vertices`: a holder plate
/// under the object's bottom and four jaws clamping the plate, all below the bottom and inside
/// its footprint (the bottom face), so that no face is shadowed from the belt and no part of
/// the gripper stands out beyond a side. In O.
pub fn gripper_boxes(vertices: &[Point3<f64>]) -> Vec<BoxBody> {
    let (min, max) = vertices
        .iter()
        .fold((Vector3::repeat(f64::MAX), Vector3::repeat(f64::MIN)), |(lo, hi), p| {
            (lo.inf(&p.coords), hi.sup(&p.coords))
        });
    let centre = (min + max) / 2.0;
    let half = (max - min) / 2.0;
    let (plate_h, jaw_t, jaw_w, jaw_h) = (0.006, 0.003, 0.010, 0.008);
    let bottom = min.z;
    // Three quarters of the bounding box, shrunk until its corners are inside the footprint
    // with 5 % to spare (a hexagon's slanted sides cut a bounding-box rectangle's corners).
    let scale = footprint_edges(vertices, bottom)
        .iter()
        .map(|(n, d)| {
            let reach = n.x.abs() * half.x * 0.75 + n.y.abs() * half.y * 0.75;
            0.95 * (d - n.dot(&centre.xy())) / reach
        })
        .fold(1.0_f64, f64::min)
        .max(0.1);
    let plate = [half.x * 0.75 * scale, half.y * 0.75 * scale];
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

/// The edges of the convex footprint (the vertices at height `bottom`) as half-planes
/// n · p ≤ d with outward unit normals; empty when fewer than three vertices lie there.
fn footprint_edges(vertices: &[Point3<f64>], bottom: f64) -> Vec<(Vector2<f64>, f64)> {
    let mut ring: Vec<Vector2<f64>> =
        vertices.iter().filter(|v| (v.z - bottom).abs() < 1e-6).map(|v| v.xy().coords).collect();
    if ring.len() < 3 {
        return Vec::new();
    }
    let centroid = ring.iter().sum::<Vector2<f64>>() / ring.len() as f64;
    ring.sort_by(|a, b| {
        let angle = |p: &Vector2<f64>| (p.y - centroid.y).atan2(p.x - centroid.x);
        angle(a).total_cmp(&angle(b))
    });
    (0..ring.len())
        .filter_map(|i| {
            let (a, b) = (ring[i], ring[(i + 1) % ring.len()]);
            let edge = b - a;
            // Counter-clockwise order: the outward normal is the edge turned clockwise.
            let n = Vector2::new(edge.y, -edge.x).try_normalize(1e-12)?;
            Some((n, n.dot(&a)))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_gripper_stays_below_the_bottom_and_inside_the_footprint() {
        let (min, max) = (Vector3::new(-0.06, -0.045, 0.0), Vector3::new(0.06, 0.045, 0.06));
        let corners: Vec<Point3<f64>> = (0..8)
            .map(|i| {
                let pick = |bit: i32, lo: f64, hi: f64| if i & bit != 0 { hi } else { lo };
                Point3::new(pick(1, min.x, max.x), pick(2, min.y, max.y), pick(4, min.z, max.z))
            })
            .collect();
        for body in gripper_boxes(&corners) {
            let (lo, hi) = body.corners();
            assert!(hi[2] <= 1e-12, "{}: top at {}", body.name, hi[2]);
            assert!(lo[0] >= min.x && hi[0] <= max.x, "{}: x {lo:?}..{hi:?}", body.name);
            assert!(lo[1] >= min.y && hi[1] <= max.y, "{}: y {lo:?}..{hi:?}", body.name);
        }
    }

    #[test]
    fn under_a_hexagon_the_holder_plate_stays_inside_every_side() {
        // A hexagonal prism 0.100 m across flats, flats facing ±y: its bounding-box rectangle
        // would stand out beyond the four slanted sides.
        let mut vertices = Vec::new();
        for k in 0..6 {
            let angle = std::f64::consts::FRAC_PI_3 * k as f64;
            let r = 0.050 / (std::f64::consts::FRAC_PI_6).cos();
            for z in [0.0, 0.05] {
                vertices.push(Point3::new(r * angle.cos(), r * angle.sin(), z));
            }
        }
        let edges = footprint_edges(&vertices, 0.0);
        assert_eq!(edges.len(), 6);
        for body in gripper_boxes(&vertices) {
            let (lo, hi) = body.corners();
            for corner in [[lo[0], lo[1]], [lo[0], hi[1]], [hi[0], lo[1]], [hi[0], hi[1]]] {
                for (n, d) in &edges {
                    let inside = d - n.dot(&Vector2::from(corner));
                    assert!(inside > 0.0, "{}: corner {corner:?} {inside} outside", body.name);
                }
            }
        }
    }
}
