//! Iterative Closest Point registration: point-to-point (closed form by SVD) and point-to-plane
//! (linearised least squares), with trimmed correspondences and explicit convergence criteria.

use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{
    Isometry3, Matrix3, Matrix6, Point3, Rotation3, Translation3, UnitQuaternion, Vector3, Vector6,
};

/// Which error ICP minimises.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IcpMethod {
    /// Sum of squared point distances.
    PointToPoint,
    /// Sum of squared distances along the target's normals (needs target normals).
    PointToPlane,
}

/// ICP settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpParams {
    /// Error minimised.
    pub method: IcpMethod,
    /// Iterations at most.
    pub max_iterations: usize,
    /// Pairs farther apart than this are not correspondences, m.
    pub max_correspondence_m: f64,
    /// Fraction of the closest correspondences kept each iteration (trimmed ICP), 0..=1.
    pub keep_fraction: f64,
    /// Converged when the RMSE changes by less than this fraction between iterations.
    pub relative_rmse_change: f64,
    /// Converged only if the final RMSE is at most this, m.
    pub max_rmse_m: f64,
    /// Converged only if at least this fraction of the source found a correspondence.
    pub min_overlap: f64,
}

impl Default for IcpParams {
    fn default() -> Self {
        Self {
            method: IcpMethod::PointToPlane,
            max_iterations: 60,
            max_correspondence_m: 0.01,
            keep_fraction: 0.9,
            relative_rmse_change: 1e-5,
            max_rmse_m: 0.5e-3,
            min_overlap: 0.3,
        }
    }
}

/// How a registration ended.
#[derive(Debug, Clone, PartialEq)]
pub struct IcpResult {
    /// `target_from_source`.
    pub transform: Isometry3<f64>,
    /// RMS distance of the kept correspondences at the end (along the normals for
    /// point-to-plane), m.
    pub rmse_m: f64,
    /// Fraction of the source with a correspondence at the end.
    pub overlap: f64,
    /// Iterations run.
    pub iterations: usize,
    /// Whether the criteria were met.
    pub converged: bool,
}

/// ICP cannot run at all.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum IcpError {
    /// A cloud has fewer than 3 points.
    #[error(
        "ICP needs at least 3 points in each cloud (source {source_points}, target {target_points})"
    )]
    TooFewPoints {
        /// Points in the source.
        source_points: usize,
        /// Points in the target.
        target_points: usize,
    },
    /// Point-to-plane without normals.
    #[error("point-to-plane ICP needs one normal per target point ({normals} for {points} points)")]
    MissingNormals {
        /// Normals given.
        normals: usize,
        /// Target points.
        points: usize,
    },
}

/// A target cloud prepared for repeated registrations.
#[derive(Debug)]
pub struct Target {
    points: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
    tree: ImmutableKdTree<f32, 3>,
}

impl Target {
    /// Builds the search tree; `normals` may be empty for point-to-point only.
    pub fn new(points: Vec<[f32; 3]>, normals: Vec<[f32; 3]>) -> Result<Self, IcpError> {
        let tree = ImmutableKdTree::new_from_slice(&points).map_err(|_| {
            IcpError::TooFewPoints { source_points: 0, target_points: points.len() }
        })?;
        Ok(Self { points, normals, tree })
    }

    /// Points.
    pub fn points(&self) -> &[[f32; 3]] {
        &self.points
    }
}

fn v(p: &[f32; 3]) -> Vector3<f64> {
    Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))
}

/// Registers `source` to `target` starting from `initial` (`target_from_source`).
pub fn icp(
    source: &[[f32; 3]],
    target: &Target,
    initial: Isometry3<f64>,
    params: &IcpParams,
) -> Result<IcpResult, IcpError> {
    if source.len() < 3 || target.points.len() < 3 {
        return Err(IcpError::TooFewPoints {
            source_points: source.len(),
            target_points: target.points.len(),
        });
    }
    if params.method == IcpMethod::PointToPlane && target.normals.len() != target.points.len() {
        return Err(IcpError::MissingNormals {
            normals: target.normals.len(),
            points: target.points.len(),
        });
    }
    let one = NonZero::new(1).unwrap_or(NonZero::<usize>::MIN);
    let max_sq = (params.max_correspondence_m * params.max_correspondence_m) as f32;
    let mut transform = initial;
    let mut previous_rmse = f64::MAX;
    let mut result =
        IcpResult { transform, rmse_m: f64::MAX, overlap: 0.0, iterations: 0, converged: false };
    for iteration in 1..=params.max_iterations {
        // Correspondences: (source point in target frame, target index, squared distance).
        let mut pairs: Vec<(Vector3<f64>, usize, f32)> = Vec::with_capacity(source.len());
        for p in source {
            let q = transform * Point3::from(v(p));
            let query = [q.x as f32, q.y as f32, q.z as f32];
            let nearest =
                target.tree.query(&query).nearest_n::<SquaredEuclidean<f32>>(one).execute();
            if let Some(n) = nearest.first()
                && n.distance <= max_sq
            {
                pairs.push((q.coords, n.item as usize, n.distance));
            }
        }
        let overlap = pairs.len() as f64 / source.len() as f64;
        if pairs.len() < 6 {
            return Ok(IcpResult {
                transform,
                rmse_m: f64::MAX,
                overlap,
                iterations: iteration,
                converged: false,
            });
        }
        pairs.sort_unstable_by(|a, b| a.2.total_cmp(&b.2));
        pairs.truncate(
            ((pairs.len() as f64 * params.keep_fraction).ceil() as usize).clamp(6, pairs.len()),
        );
        let step = match params.method {
            IcpMethod::PointToPoint => point_to_point(&pairs, target),
            IcpMethod::PointToPlane => point_to_plane(&pairs, target),
        };
        transform = step * transform;
        let rmse = residual(&pairs, &step, target, params.method);
        result =
            IcpResult { transform, rmse_m: rmse, overlap, iterations: iteration, converged: false };
        let change = (previous_rmse - rmse).abs() / previous_rmse.max(1e-12);
        if change < params.relative_rmse_change {
            break;
        }
        previous_rmse = rmse;
    }
    result.converged = result.rmse_m <= params.max_rmse_m && result.overlap >= params.min_overlap;
    Ok(result)
}

/// Kabsch: the rigid motion that best maps the paired source points onto their targets.
fn point_to_point(pairs: &[(Vector3<f64>, usize, f32)], target: &Target) -> Isometry3<f64> {
    let n = pairs.len() as f64;
    let source_mean = pairs.iter().map(|p| p.0).sum::<Vector3<f64>>() / n;
    let target_mean = pairs.iter().map(|p| v(&target.points[p.1])).sum::<Vector3<f64>>() / n;
    let h = pairs.iter().fold(Matrix3::zeros(), |acc, p| {
        acc + (p.0 - source_mean) * (v(&target.points[p.1]) - target_mean).transpose()
    });
    let svd = h.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else { return Isometry3::identity() };
    let mut d = Matrix3::identity();
    if (v_t.transpose() * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let rotation = v_t.transpose() * d * u.transpose();
    let rotation =
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rotation));
    let translation = target_mean - rotation * source_mean;
    Isometry3::from_parts(Translation3::from(translation), rotation)
}

/// One Gauss–Newton step of point-to-plane ICP (small-angle linearisation).
fn point_to_plane(pairs: &[(Vector3<f64>, usize, f32)], target: &Target) -> Isometry3<f64> {
    let mut a = Matrix6::zeros();
    let mut b = Vector6::zeros();
    for (p, t, _) in pairs {
        let q = v(&target.points[*t]);
        let n = v(&target.normals[*t]);
        let row = Vector6::new(0.0, 0.0, 0.0, n.x, n.y, n.z);
        let c = p.cross(&n);
        let row = Vector6::new(c.x, c.y, c.z, row[3], row[4], row[5]);
        let r = n.dot(&(q - p));
        a += row * row.transpose();
        b += row * r;
    }
    let Some(x) = a.cholesky().map(|c| c.solve(&b)) else { return Isometry3::identity() };
    let rotation = UnitQuaternion::from_scaled_axis(Vector3::new(x[0], x[1], x[2]));
    Isometry3::from_parts(Translation3::new(x[3], x[4], x[5]), rotation)
}

fn residual(
    pairs: &[(Vector3<f64>, usize, f32)],
    step: &Isometry3<f64>,
    target: &Target,
    method: IcpMethod,
) -> f64 {
    let sum: f64 = pairs
        .iter()
        .map(|(p, t, _)| {
            let moved = step * Point3::from(*p);
            let d = v(&target.points[*t]) - moved.coords;
            match method {
                IcpMethod::PointToPoint => d.norm_squared(),
                IcpMethod::PointToPlane => d.dot(&v(&target.normals[*t])).powi(2),
            }
        })
        .sum();
    (sum / pairs.len() as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::normals::estimate_normals;

    /// Points scattered (deterministically) over three faces of a box corner and a curved cap,
    /// constrained in every direction.
    fn corner() -> Vec<[f32; 3]> {
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f32 / (1u64 << 53) as f32
        };
        let mut points = Vec::new();
        for _ in 0..1500 {
            let (a, b) = (next() * 0.1, next() * 0.1);
            points.push([a, b, 0.0]);
            points.push([a, 0.0, b]);
            points.push([0.0, a, b * 0.8]);
            points.push([a, b, 0.1 + 2.0 * (a - 0.05) * (a - 0.05) + (b - 0.05) * (b - 0.05)]);
        }
        points
    }

    fn moved(points: &[[f32; 3]], t: &Isometry3<f64>) -> Vec<[f32; 3]> {
        points
            .iter()
            .map(|p| {
                let q = t * Point3::from(v(p));
                [q.x as f32, q.y as f32, q.z as f32]
            })
            .collect()
    }

    #[test]
    fn both_methods_recover_a_known_motion() {
        let truth = Isometry3::from_parts(
            Translation3::new(0.004, -0.003, 0.002),
            UnitQuaternion::from_euler_angles(0.02, -0.03, 0.05),
        );
        let target_points = corner();
        let source = moved(&target_points, &truth.inverse());
        let normals = estimate_normals(&target_points, 12, [1.0, 1.0, 1.0]);
        let target = Target::new(target_points, normals).unwrap();
        for method in [IcpMethod::PointToPoint, IcpMethod::PointToPlane] {
            let params = IcpParams {
                method,
                max_correspondence_m: 0.02,
                keep_fraction: 1.0,
                ..IcpParams::default()
            };
            let result = icp(&source, &target, Isometry3::identity(), &params).unwrap();
            let error = result.transform * truth.inverse();
            assert!(result.converged, "{method:?}: {result:?}");
            assert!(error.translation.vector.norm() < 1e-5, "{method:?}: {error:?}");
            assert!(error.rotation.angle() < 1e-4, "{method:?}: {error:?}");
        }
    }

    #[test]
    fn unrelated_clouds_do_not_converge() {
        let target = Target::new(corner(), vec![]).unwrap();
        let far: Vec<[f32; 3]> = corner().iter().map(|p| [p[0] + 5.0, p[1], p[2]]).collect();
        let params = IcpParams { method: IcpMethod::PointToPoint, ..IcpParams::default() };
        let result = icp(&far, &target, Isometry3::identity(), &params).unwrap();
        assert!(!result.converged, "{result:?}");
        let params = IcpParams { method: IcpMethod::PointToPlane, ..IcpParams::default() };
        assert!(matches!(
            icp(&far, &target, Isometry3::identity(), &params),
            Err(IcpError::MissingNormals { .. })
        ));
    }
}
