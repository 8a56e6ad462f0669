//! # sandcell-inspector: is the coat gone?
//!
//! The plain core of the inspector service (CELL.md §6), without IPC. For one face of the
//! object model it selects the face's points in the scan before sanding and in the scan after
//! (near the face's plane, inside its polygon shrunk by a margin so the edges do not count),
//! and measures:
//!
//! - the fraction of overexposed points after sanding (glossy coat saturates the camera);
//! - the robust mean displacement of the surface along the outward normal from before to after
//!   (trimmed means; about −0.2 mm when the coat is gone);
//! - the coverage of the face by points after sanding (occupied 5 mm cells of the polygon).
//!
//! The face passes when the overexposed fraction is below its threshold, the surface moved
//! inwards by at least the required displacement, and the coverage is enough to judge.

use nalgebra::{Point3, Vector3};

pub mod service;

/// Inspection thresholds and selection settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InspectParams {
    /// Pass only below this overexposed fraction, 0..1.
    pub max_overexposed_fraction: f64,
    /// Pass only if the surface moved inwards by at least this, m.
    pub min_displacement_m: f64,
    /// Pass only if at least this fraction of the face is covered by points, 0..1.
    pub min_coverage: f64,
    /// Points within this distance of the plane belong to the face, m.
    pub band_m: f64,
    /// The polygon is shrunk by this margin before selecting, m.
    pub edge_margin_m: f64,
    /// Cell edge for the coverage, m.
    pub coverage_cell_m: f64,
    /// Fraction trimmed from each end for the robust mean.
    pub trim: f64,
    /// Intensity at or above which a point is overexposed.
    pub overexposed_intensity: f32,
}

impl Default for InspectParams {
    fn default() -> Self {
        Self {
            max_overexposed_fraction: 0.02,
            min_displacement_m: 0.15e-3,
            min_coverage: 0.5,
            band_m: 1.5e-3,
            edge_margin_m: 3e-3,
            coverage_cell_m: 5e-3,
            trim: 0.1,
            overexposed_intensity: 1.0,
        }
    }
}

/// The face to judge, object frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FaceGeometry {
    /// Outward unit normal.
    pub normal: Vector3<f64>,
    /// `normal · p = offset`, m.
    pub offset: f64,
    /// Boundary polygon (convex), counter-clockwise seen from outside.
    pub polygon: Vec<Point3<f64>>,
}

/// Why a face failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FailReason {
    /// Too many overexposed points: coat left.
    Overexposed,
    /// The surface did not move inwards enough.
    NotMoved,
    /// Too little of the face is covered by points to judge it.
    LowCoverage,
}

/// The judgement of one face.
#[derive(Debug, Clone, PartialEq)]
pub struct Inspection {
    /// Overexposed fraction after sanding.
    pub overexposed_fraction: f64,
    /// Robust mean signed displacement along the outward normal, m.
    pub displacement_m: f64,
    /// Coverage after sanding.
    pub coverage: f64,
    /// Face points before.
    pub points_before: usize,
    /// Face points after.
    pub points_after: usize,
    /// Empty when the face passed.
    pub reasons: Vec<FailReason>,
}

impl Inspection {
    /// True when the face passed.
    pub fn passed(&self) -> bool {
        self.reasons.is_empty()
    }

    /// Why, in words (empty when passed).
    pub fn explain(&self, params: &InspectParams) -> String {
        self.reasons
            .iter()
            .map(|reason| match reason {
                FailReason::Overexposed => format!(
                    "{:.1} % of the face is overexposed (limit {:.1} %): coat left",
                    self.overexposed_fraction * 100.0,
                    params.max_overexposed_fraction * 100.0
                ),
                FailReason::NotMoved => format!(
                    "the surface moved {:+.3} mm (needs ≤ −{:.3} mm)",
                    self.displacement_m * 1e3,
                    params.min_displacement_m * 1e3
                ),
                FailReason::LowCoverage => format!(
                    "only {:.0} % of the face is covered by points (needs {:.0} %)",
                    self.coverage * 100.0,
                    params.min_coverage * 100.0
                ),
            })
            .collect::<Vec<_>>()
            .join("; ")
    }
}

/// Inspection could not judge.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum InspectError {
    /// The polygon is degenerate.
    #[error("the face's polygon has {0} vertices; the object model is damaged")]
    BadPolygon(usize),
    /// A scan has no points on the face.
    #[error(
        "the {scan} scan has no points on the face (checked {checked} points): was the face turned to the scanner?"
    )]
    NoFacePoints {
        /// "before" or "after".
        scan: &'static str,
        /// Points looked at.
        checked: usize,
    },
}

/// A point with its intensity, object frame.
pub type Sample = ([f32; 3], f32);

struct Frame {
    origin: Vector3<f64>,
    u: Vector3<f64>,
    v: Vector3<f64>,
    polygon: Vec<(f64, f64)>,
}

impl Frame {
    fn new(face: &FaceGeometry) -> Self {
        let n = face.normal;
        // u along the polygon's longest edge: the coverage grid then tiles a narrow face (a
        // chamfer strip) along its length instead of cutting across it.
        let longest = (0..face.polygon.len())
            .map(|i| face.polygon[(i + 1) % face.polygon.len()] - face.polygon[i])
            .max_by(|a, b| a.norm_squared().total_cmp(&b.norm_squared()))
            .map(|e| e - n * n.dot(&e))
            .filter(|e| e.norm() > 1e-9);
        let helper = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
        let u = longest.unwrap_or(helper - n * n.dot(&helper)).normalize();
        let v = n.cross(&u);
        let origin = n * face.offset;
        let polygon = face
            .polygon
            .iter()
            .map(|p| ((p.coords - origin).dot(&u), (p.coords - origin).dot(&v)))
            .collect();
        Self { origin, u, v, polygon }
    }

    fn uv(&self, p: &Vector3<f64>) -> (f64, f64) {
        ((p - self.origin).dot(&self.u), (p - self.origin).dot(&self.v))
    }

    /// Signed distance of a 2-D point inside the convex polygon to its boundary (positive
    /// inside).
    fn inset(&self, (x, y): (f64, f64)) -> f64 {
        let n = self.polygon.len();
        let area2: f64 = (0..n)
            .map(|i| {
                let (a, b) = (self.polygon[i], self.polygon[(i + 1) % n]);
                a.0 * b.1 - b.0 * a.1
            })
            .sum();
        let sign = area2.signum();
        (0..n)
            .map(|i| {
                let (a, b) = (self.polygon[i], self.polygon[(i + 1) % n]);
                let (ex, ey) = (b.0 - a.0, b.1 - a.1);
                let length = (ex * ex + ey * ey).sqrt().max(1e-12);
                sign * (ex * (y - a.1) - ey * (x - a.0)) / length
            })
            .fold(f64::MAX, f64::min)
    }
}

/// Signed heights above the plane of the scan's points on the face, with their intensity and
/// in-plane position.
fn face_points(
    face: &FaceGeometry,
    frame: &Frame,
    scan: &[Sample],
    params: &InspectParams,
) -> Vec<(f64, f32, (f64, f64))> {
    scan.iter()
        .filter_map(|(p, intensity)| {
            if !p.iter().all(|c| c.is_finite()) {
                return None;
            }
            let p = Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            let height = face.normal.dot(&p) - face.offset;
            if height.abs() > params.band_m {
                return None;
            }
            let uv = frame.uv(&p);
            (frame.inset(uv) >= params.edge_margin_m).then_some((height, *intensity, uv))
        })
        .collect()
}

fn trimmed_mean(mut values: Vec<f64>, trim: f64) -> f64 {
    values.sort_by(f64::total_cmp);
    let cut = ((values.len() as f64) * trim.clamp(0.0, 0.49)) as usize;
    let kept = &values[cut..values.len() - cut];
    kept.iter().sum::<f64>() / kept.len().max(1) as f64
}

/// Judges `face` from its scans `before` and `after` sanding (object frame).
pub fn inspect(
    face: &FaceGeometry,
    before: &[Sample],
    after: &[Sample],
    params: &InspectParams,
) -> Result<Inspection, InspectError> {
    if face.polygon.len() < 3 {
        return Err(InspectError::BadPolygon(face.polygon.len()));
    }
    let frame = Frame::new(face);
    // On a face narrower than two margins and a coverage cell (a chamfer strip a few mm
    // wide), the cells are as wide as the strip left inside the margins, so that a row of
    // them tiles it (with u along the face's longest edge).
    let n = frame.polygon.len() as f64;
    let centre = frame.polygon.iter().fold((0.0, 0.0), |(x, y), p| (x + p.0 / n, y + p.1 / n));
    let inner_width = 2.0 * (frame.inset(centre) - params.edge_margin_m);
    let params = &InspectParams {
        coverage_cell_m: params.coverage_cell_m.min(inner_width.max(1e-3)),
        ..*params
    };
    let before_points = face_points(face, &frame, before, params);
    let after_points = face_points(face, &frame, after, params);
    if before_points.is_empty() {
        return Err(InspectError::NoFacePoints { scan: "before", checked: before.len() });
    }
    if after_points.is_empty() {
        return Err(InspectError::NoFacePoints { scan: "after", checked: after.len() });
    }
    let overexposed = after_points.iter().filter(|p| p.1 >= params.overexposed_intensity).count();
    let overexposed_fraction = overexposed as f64 / after_points.len() as f64;
    let displacement_m = trimmed_mean(after_points.iter().map(|p| p.0).collect(), params.trim)
        - trimmed_mean(before_points.iter().map(|p| p.0).collect(), params.trim);
    // Coverage: the cells of a grid over the shrunk polygon that hold at least one point.
    let cell = params.coverage_cell_m;
    let (min_u, max_u) =
        frame.polygon.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let (min_v, max_v) =
        frame.polygon.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.1), b.max(p.1)));
    let (nu, nv) = (
        ((max_u - min_u) / cell).ceil() as usize + 1,
        ((max_v - min_v) / cell).ceil() as usize + 1,
    );
    let mut occupied = vec![false; nu * nv];
    for (_, _, (u, v)) in &after_points {
        let (i, j) = (((u - min_u) / cell) as usize, ((v - min_v) / cell) as usize);
        if i < nu && j < nv {
            occupied[j * nu + i] = true;
        }
    }
    let (mut inside, mut covered) = (0usize, 0usize);
    for j in 0..nv {
        for i in 0..nu {
            let centre = (min_u + (i as f64 + 0.5) * cell, min_v + (j as f64 + 0.5) * cell);
            if frame.inset(centre) >= params.edge_margin_m {
                inside += 1;
                covered += usize::from(occupied[j * nu + i]);
            }
        }
    }
    let coverage = if inside > 0 { covered as f64 / inside as f64 } else { 0.0 };
    let mut reasons = Vec::new();
    if overexposed_fraction >= params.max_overexposed_fraction {
        reasons.push(FailReason::Overexposed);
    }
    if displacement_m > -params.min_displacement_m {
        reasons.push(FailReason::NotMoved);
    }
    if coverage < params.min_coverage {
        reasons.push(FailReason::LowCoverage);
    }
    Ok(Inspection {
        overexposed_fraction,
        displacement_m,
        coverage,
        points_before: before_points.len(),
        points_after: after_points.len(),
        reasons,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> FaceGeometry {
        FaceGeometry {
            normal: Vector3::z(),
            offset: 0.05,
            polygon: vec![
                Point3::new(-0.02, -0.02, 0.05),
                Point3::new(0.02, -0.02, 0.05),
                Point3::new(0.02, 0.02, 0.05),
                Point3::new(-0.02, 0.02, 0.05),
            ],
        }
    }

    fn grid(height: f32, bright_every: usize) -> Vec<Sample> {
        (0..1600)
            .map(|i| {
                let (x, y) = ((i % 40) as f32 * 0.001 - 0.0195, (i / 40) as f32 * 0.001 - 0.0195);
                (
                    [x, y, 0.05 + height],
                    if bright_every > 0 && i % bright_every == 0 { 1.0 } else { 0.4 },
                )
            })
            .collect()
    }

    #[test]
    fn a_face_that_moved_in_and_lost_its_gloss_passes() {
        let result =
            inspect(&square(), &grid(0.0002, 3), &grid(0.0, 0), &InspectParams::default()).unwrap();
        assert!(result.passed(), "{result:?}");
        assert!((result.displacement_m + 0.0002).abs() < 1e-6);
        assert!(result.coverage > 0.9);
    }

    #[test]
    fn a_glossy_unmoved_face_fails_with_both_reasons() {
        let params = InspectParams::default();
        let result = inspect(&square(), &grid(0.0002, 3), &grid(0.0002, 3), &params).unwrap();
        assert_eq!(result.reasons, vec![FailReason::Overexposed, FailReason::NotMoved]);
        assert!(result.explain(&params).contains("overexposed"));
    }

    #[test]
    fn a_narrow_diagonal_strip_fully_seen_is_fully_covered() {
        // A chamfer strip 8.5 mm wide and 60 mm long, diagonal in the plane z = 0.05, seen as
        // a 0.5 mm lattice: the coverage cells narrowed to the strip inside the margins and
        // laid along it still find it fully covered. (The hex box's chamfers in
        // tests/end_to_end.rs are the case that failed with 5 mm cells across the strip.)
        let along = Vector3::new(1.0, 1.0, 0.0).normalize();
        let across = Vector3::new(-1.0, 1.0, 0.0).normalize();
        let c = Vector3::new(0.0, 0.0, 0.05);
        let corner = |a: f64, b: f64| Point3::from(c + along * a + across * b);
        let strip = FaceGeometry {
            normal: Vector3::z(),
            offset: 0.05,
            polygon: vec![
                corner(-0.03, -0.00425),
                corner(0.03, -0.00425),
                corner(0.03, 0.00425),
                corner(-0.03, 0.00425),
            ],
        };
        let scan = |height: f64| -> Vec<Sample> {
            let mut points = Vec::new();
            for i in 0..120 {
                for j in 0..17 {
                    let p = c
                        + along * (-0.03 + 0.0005 * f64::from(i))
                        + across * (-0.004 + 0.0005 * f64::from(j));
                    points.push(([p.x as f32, p.y as f32, (p.z + height) as f32], 0.4));
                }
            }
            points
        };
        let result = inspect(&strip, &scan(0.0002), &scan(0.0), &InspectParams::default()).unwrap();
        assert!(result.coverage > 0.9, "{result:?}");
        assert!(result.passed(), "{result:?}");
    }

    #[test]
    fn a_scan_that_misses_the_face_is_an_error() {
        let away: Vec<Sample> = grid(0.01, 0);
        let error =
            inspect(&square(), &grid(0.0, 0), &away, &InspectParams::default()).unwrap_err();
        assert_eq!(error, InspectError::NoFacePoints { scan: "after", checked: 1600 });
    }
}
