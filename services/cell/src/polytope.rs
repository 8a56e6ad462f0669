//! Convex polytopes given by half-spaces `n·p ≤ d`: their vertices and face polygons. The
//! simulator builds its objects this way, and the modeler its object model from fitted planes.

use nalgebra::{Matrix3, Point3, Vector3};

/// Tolerance for a vertex to satisfy a half-space, m.
const INSIDE_TOLERANCE_M: f64 = 1e-7;
/// Tolerance for a vertex to lie on a face plane, m.
const ON_PLANE_TOLERANCE_M: f64 = 1e-6;

/// One half-space `normal · p ≤ offset` (unit normal, outward).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HalfSpace {
    /// Outward unit normal.
    pub normal: Vector3<f64>,
    /// Offset, m.
    pub offset: f64,
}

/// The face of a polytope on one of its planes.
#[derive(Debug, Clone, PartialEq)]
pub struct PolytopeFace {
    /// Index of the half-space.
    pub plane: usize,
    /// Boundary, counter-clockwise seen from outside.
    pub polygon: Vec<Point3<f64>>,
    /// Area, m².
    pub area_m2: f64,
    /// Centroid of the polygon.
    pub centroid: Point3<f64>,
}

/// Every vertex of `{p : n_i·p ≤ d_i}`: intersections of three planes that satisfy all the
/// half-spaces, without duplicates.
pub fn vertices(planes: &[HalfSpace]) -> Vec<Point3<f64>> {
    let mut out: Vec<Point3<f64>> = Vec::new();
    let n = planes.len();
    for i in 0..n {
        for j in i + 1..n {
            for k in j + 1..n {
                let a = Matrix3::from_rows(&[
                    planes[i].normal.transpose(),
                    planes[j].normal.transpose(),
                    planes[k].normal.transpose(),
                ]);
                if a.determinant().abs() < 1e-9 {
                    continue;
                }
                let Some(inverse) = a.try_inverse() else { continue };
                let p = Point3::from(
                    inverse * Vector3::new(planes[i].offset, planes[j].offset, planes[k].offset),
                );
                let inside =
                    planes.iter().all(|h| h.normal.dot(&p.coords) <= h.offset + INSIDE_TOLERANCE_M);
                if inside && !out.iter().any(|v| (v - p).norm() < 1e-7) {
                    out.push(p);
                }
            }
        }
    }
    out
}

/// The face on each plane that bounds the polytope (planes touching it in fewer than three
/// vertices give no face and are left out).
pub fn faces(planes: &[HalfSpace], vertices: &[Point3<f64>]) -> Vec<PolytopeFace> {
    planes
        .iter()
        .enumerate()
        .filter_map(|(plane, h)| {
            let on: Vec<_> = vertices
                .iter()
                .filter(|v| (h.normal.dot(&v.coords) - h.offset).abs() < ON_PLANE_TOLERANCE_M)
                .copied()
                .collect();
            if on.len() < 3 {
                return None;
            }
            let polygon = order_polygon(on, &h.normal);
            let (area_m2, centroid) = polygon_area_centroid(&polygon, &h.normal);
            Some(PolytopeFace { plane, polygon, area_m2, centroid })
        })
        .collect()
}

/// Orders the vertices of a planar convex polygon counter-clockwise seen from outside.
pub fn order_polygon(mut points: Vec<Point3<f64>>, normal: &Vector3<f64>) -> Vec<Point3<f64>> {
    let centre =
        points.iter().fold(Vector3::zeros(), |acc, p| acc + p.coords) / points.len() as f64;
    let u = (points[0].coords - centre).normalize();
    let v = normal.cross(&u);
    let angle = |p: &Point3<f64>| (p.coords - centre).dot(&v).atan2((p.coords - centre).dot(&u));
    points.sort_by(|a, b| angle(a).total_cmp(&angle(b)));
    points
}

/// Area and centroid of a planar polygon.
pub fn polygon_area_centroid(polygon: &[Point3<f64>], normal: &Vector3<f64>) -> (f64, Point3<f64>) {
    let origin = polygon[0].coords;
    let (mut area, mut weighted) = (0.0, Vector3::zeros());
    for w in 1..polygon.len().saturating_sub(1) {
        let (a, b) = (polygon[w].coords - origin, polygon[w + 1].coords - origin);
        let triangle = 0.5 * a.cross(&b).dot(normal);
        area += triangle;
        weighted += triangle * (origin + polygon[w].coords + polygon[w + 1].coords) / 3.0;
    }
    let centroid = if area.abs() > 0.0 { weighted / area } else { origin };
    (area.abs(), Point3::from(centroid))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_unit_cube_has_eight_vertices_and_six_square_faces() {
        let planes: Vec<HalfSpace> =
            [Vector3::x(), -Vector3::x(), Vector3::y(), -Vector3::y(), Vector3::z(), -Vector3::z()]
                .into_iter()
                .map(|normal| HalfSpace { normal, offset: 0.5 })
                .collect();
        let v = vertices(&planes);
        assert_eq!(v.len(), 8);
        let f = faces(&planes, &v);
        assert_eq!(f.len(), 6);
        for face in f {
            assert!((face.area_m2 - 1.0).abs() < 1e-12);
            assert!((face.centroid.coords - planes[face.plane].normal * 0.5).norm() < 1e-12);
        }
    }
}
