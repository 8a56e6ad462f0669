//! Planar segmentation: RANSAC on point–normal hypotheses, then a least-squares refit.

use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sandcell_pointcloud::normals::plane_normal;

/// Segmentation settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmentParams {
    /// A point belongs to a plane within this distance, m.
    pub distance_m: f64,
    /// … and with its normal within this angle of the plane's, rad.
    pub normal_angle_rad: f64,
    /// Fewest points of a plane.
    pub min_points: usize,
    /// Hypotheses tried per plane.
    pub iterations: usize,
    /// Most planes extracted.
    pub max_planes: usize,
    /// Seed of the hypothesis draws (the segmentation is deterministic).
    pub seed: u64,
}

impl Default for SegmentParams {
    fn default() -> Self {
        Self {
            distance_m: 0.6e-3,
            normal_angle_rad: 15f64.to_radians(),
            min_points: 150,
            iterations: 300,
            max_planes: 48,
            seed: 1,
        }
    }
}

/// One plane found.
#[derive(Debug, Clone, PartialEq)]
pub struct Plane {
    /// Unit normal, pointing away from the cloud's centroid (outward for a convex object).
    pub normal: Vector3<f64>,
    /// `normal · p = offset` on the plane, m.
    pub offset: f64,
    /// Indices of its points.
    pub inliers: Vec<usize>,
    /// RMS distance of its points from it, m.
    pub rms_m: f64,
}

fn v(p: &[f32; 3]) -> Vector3<f64> {
    Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))
}

/// Extracts planes, largest first, until no plane of `min_points` is left.
pub fn segment_planes(
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    params: &SegmentParams,
) -> Vec<Plane> {
    let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
    let centroid = points.iter().map(v).sum::<Vector3<f64>>() / points.len().max(1) as f64;
    let cos_limit = params.normal_angle_rad.cos();
    let mut remaining: Vec<usize> =
        (0..points.len()).filter(|&i| v(&normals[i]).norm() > 0.5).collect();
    let mut planes = Vec::new();
    let fits = |normal: &Vector3<f64>, offset: f64, i: usize| {
        (normal.dot(&v(&points[i])) - offset).abs() <= params.distance_m
            && normal.dot(&v(&normals[i])).abs() >= cos_limit
    };
    while planes.len() < params.max_planes && remaining.len() >= params.min_points {
        // Score hypotheses on a sample of the remaining points.
        let sample: Vec<usize> = (0..remaining.len().min(3000))
            .map(|_| remaining[rng.random_range(0..remaining.len())])
            .collect();
        let mut best: Option<(usize, Vector3<f64>, f64)> = None;
        for _ in 0..params.iterations {
            let seed = remaining[rng.random_range(0..remaining.len())];
            let normal = v(&normals[seed]).normalize();
            let offset = normal.dot(&v(&points[seed]));
            let score = sample.iter().filter(|&&i| fits(&normal, offset, i)).count();
            if best.is_none_or(|b| score > b.0) {
                best = Some((score, normal, offset));
            }
        }
        let Some((_, mut normal, mut offset)) = best else { break };
        // Refit twice on the full set of inliers.
        for _ in 0..2 {
            let inliers: Vec<usize> =
                remaining.iter().copied().filter(|&i| fits(&normal, offset, i)).collect();
            if inliers.len() < 3 {
                break;
            }
            let members: Vec<Vector3<f64>> = inliers.iter().map(|&i| v(&points[i])).collect();
            let Some(refit) = plane_normal(&members) else { break };
            let mean = members.iter().sum::<Vector3<f64>>() / members.len() as f64;
            normal = if refit.dot(&(mean - centroid)) < 0.0 { -refit } else { refit };
            offset = normal.dot(&mean);
        }
        let inliers: Vec<usize> =
            remaining.iter().copied().filter(|&i| fits(&normal, offset, i)).collect();
        if inliers.len() < params.min_points {
            break;
        }
        let rms_m =
            (inliers.iter().map(|&i| (normal.dot(&v(&points[i])) - offset).powi(2)).sum::<f64>()
                / inliers.len() as f64)
                .sqrt();
        let taken: std::collections::HashSet<usize> = inliers.iter().copied().collect();
        remaining.retain(|i| !taken.contains(i));
        planes.push(Plane { normal, offset, inliers, rms_m });
    }
    planes
}
