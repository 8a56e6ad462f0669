//! Surface normals by principal component analysis of each point's k nearest neighbours.

use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix3, SymmetricEigen, Vector3};

/// The normal of every point (unit, oriented towards `viewpoint`), from the plane through its
/// `k` nearest neighbours (itself included). A point whose neighbourhood is degenerate gets
/// `[0, 0, 0]`.
pub fn estimate_normals(points: &[[f32; 3]], k: usize, viewpoint: [f32; 3]) -> Vec<[f32; 3]> {
    let Some(k) = NonZero::new(k.max(3).min(points.len())) else {
        return Vec::new();
    };
    let Ok(tree) = ImmutableKdTree::<f32, 3>::new_from_slice(points) else {
        return vec![[0.0; 3]; points.len()];
    };
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).clamp(1, 16);
    let chunk = points.len().div_ceil(threads).max(1);
    std::thread::scope(|scope| {
        let handles: Vec<_> = points
            .chunks(chunk)
            .map(|part| {
                let tree = &tree;
                scope.spawn(move || {
                    part.iter()
                        .map(|p| {
                            let neighbours =
                                tree.query(p).nearest_n::<SquaredEuclidean<f32>>(k).execute();
                            let ns: Vec<Vector3<f64>> = neighbours
                                .iter()
                                .map(|n| {
                                    let q = points[n.item as usize];
                                    Vector3::new(f64::from(q[0]), f64::from(q[1]), f64::from(q[2]))
                                })
                                .collect();
                            let normal = plane_normal(&ns).unwrap_or_else(Vector3::zeros);
                            let to_view = Vector3::new(
                                f64::from(viewpoint[0] - p[0]),
                                f64::from(viewpoint[1] - p[1]),
                                f64::from(viewpoint[2] - p[2]),
                            );
                            let n = if normal.dot(&to_view) < 0.0 { -normal } else { normal };
                            [n.x as f32, n.y as f32, n.z as f32]
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles.into_iter().flat_map(|h| h.join().unwrap_or_default()).collect()
    })
}

/// The unit normal of the least-squares plane through `points` (the eigenvector of the
/// covariance with the smallest eigenvalue); `None` for fewer than 3 points.
pub fn plane_normal(points: &[Vector3<f64>]) -> Option<Vector3<f64>> {
    if points.len() < 3 {
        return None;
    }
    let centroid = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
    let covariance = points.iter().fold(Matrix3::zeros(), |acc, p| {
        let d = p - centroid;
        acc + d * d.transpose()
    });
    let eigen = SymmetricEigen::new(covariance);
    let smallest = eigen.eigenvalues.imin();
    let normal = eigen.eigenvectors.column(smallest).into_owned();
    (normal.norm() > 0.5).then(|| normal.normalize())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plane_s_normals_point_to_the_viewpoint() {
        let points: Vec<[f32; 3]> =
            (0..400).map(|i| [(i % 20) as f32 * 0.01, (i / 20) as f32 * 0.01, 0.3]).collect();
        let normals = estimate_normals(&points, 10, [0.1, 0.1, 1.0]);
        assert_eq!(normals.len(), 400);
        for n in normals {
            assert!((n[2] - 1.0).abs() < 1e-5, "{n:?}");
        }
    }
}
