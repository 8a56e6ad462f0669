//! Statistical Outlier Removal with the semantics of PCL's `pcl::StatisticalOutlierRemoval`
//! (PCL 1.13), so that a cloud filtered here keeps exactly the points PCL keeps:
//!
//! - for every finite point, the mean of the distances to its `k` nearest neighbours, the point
//!   itself excluded (a search for k + 1, dropping the first);
//! - the mean and the sample (N − 1) standard deviation of those mean distances over the finite
//!   points;
//! - a point is kept when its mean distance is `≤ mean + std_mul · stddev`.
//!
//! Non-finite points are handled as PCL does: they get a mean distance of 0, which counts in the
//! sums but not in N, and so they are kept. Squared neighbour distances are computed in `f32`
//! in the order PCL's FLANN search adds them, the per-point mean in `f64` then stored as `f32`,
//! the statistics in `f64`, as PCL does, so borderline points fall on the same side.

use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

use crate::Cloud;

/// Factor on the previous point's squared (k + 1)-th neighbour distance for the next point's
/// radius query (1.15² would be the radius; measured fastest on the table scene).
const RADIUS_SLACK: f32 = 1.15;

/// Parameters of the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SorParams {
    /// Neighbours per point (PCL's `mean_k`; the paper uses 50).
    pub k: usize,
    /// Standard-deviation multiplier (PCL's `std_dev_mul`; the paper uses 1.0).
    pub std_mul: f64,
}

impl Default for SorParams {
    fn default() -> Self {
        Self { k: 50, std_mul: 1.0 }
    }
}

/// The filter could not run.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SorError {
    /// Too few finite points for `k` neighbours each.
    #[error(
        "statistical outlier removal needs more than k = {k} finite points, the cloud has {finite}; \
         lower k or check the field limits"
    )]
    TooFewPoints {
        /// Neighbours asked for.
        k: usize,
        /// Finite points in the cloud.
        finite: usize,
    },
    /// k is 0.
    #[error("statistical outlier removal needs k ≥ 1 neighbours")]
    ZeroK,
}

/// Mean distance of every point to its `k` nearest neighbours (0 for non-finite points), and
/// the number of finite points.
pub fn mean_neighbour_distances(cloud: &Cloud, k: usize) -> Result<(Vec<f32>, usize), SorError> {
    let k = NonZero::new(k).ok_or(SorError::ZeroK)?;
    let finite = cloud.finite_indices();
    if finite.len() <= k.get() {
        return Err(SorError::TooFewPoints { k: k.get(), finite: finite.len() });
    }
    let points: Vec<[f32; 3]> = finite.iter().map(|&i| cloud.points[i]).collect();
    let tree: ImmutableKdTree<f32, 3> = ImmutableKdTree::new_from_slice(&points)
        .map_err(|_| SorError::TooFewPoints { k: k.get(), finite: finite.len() })?;
    let wanted = NonZero::new(k.get() + 1).unwrap_or(k);
    let mut distances = vec![0.0f32; cloud.len()];
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).clamp(1, 16);
    let chunk = finite.len().div_ceil(threads);
    let parts: Vec<Vec<f32>> = std::thread::scope(|scope| {
        let handles: Vec<_> = finite
            .chunks(chunk)
            .map(|indices| {
                let (tree, points) = (&tree, &points);
                scope.spawn(move || {
                    let mut neighbours = Vec::with_capacity(4 * wanted.get());
                    let mut ranked: Vec<f32> = Vec::with_capacity(4 * wanted.get());
                    // Squared radius expected to hold k + 1 neighbours: the previous point's
                    // (k + 1)-th distance, a little enlarged. Neighbouring points of a scan have
                    // similar neighbourhoods, and a radius query is about twice as fast as a
                    // k-nearest query; when it finds too few, the k-nearest query answers.
                    let mut radius2 = f32::INFINITY;
                    indices
                        .iter()
                        .map(|&i| {
                            let query = cloud.points[i];
                            neighbours.clear();
                            if radius2.is_finite() {
                                let found = tree
                                    .query(&query)
                                    .within::<SquaredEuclidean<f32>>(radius2)
                                    .unsorted()
                                    .execute();
                                neighbours.extend(found.iter().map(|n| n.item as usize));
                            }
                            if neighbours.len() < wanted.get() {
                                neighbours.clear();
                                let found = tree
                                    .query(&query)
                                    .nearest_n::<SquaredEuclidean<f32>>(wanted)
                                    .execute();
                                neighbours.extend(found.iter().map(|n| n.item as usize));
                            }
                            // The k + 1 nearest, sorted by PCL's own distance arithmetic.
                            ranked.clear();
                            ranked.extend(
                                neighbours
                                    .iter()
                                    .map(|&n| squared_distance_f32(&query, &points[n])),
                            );
                            let last = wanted.get() - 1;
                            ranked.select_nth_unstable_by(last, f32::total_cmp);
                            ranked.truncate(wanted.get());
                            ranked.sort_unstable_by(f32::total_cmp);
                            radius2 = ranked[last] * RADIUS_SLACK;
                            let sum: f64 =
                                ranked.iter().skip(1).map(|&d| f64::from(d).sqrt()).sum();
                            (sum / k.get() as f64) as f32
                        })
                        .collect::<Vec<f32>>()
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap_or_default()).collect()
    });
    for (&i, d) in finite.iter().zip(parts.into_iter().flatten()) {
        distances[i] = d;
    }
    Ok((distances, finite.len()))
}

/// Squared distance in `f32`, summed x, y, z in order as FLANN's L2 does.
fn squared_distance_f32(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    let mut sum = 0.0f32;
    for (x, y) in a.iter().zip(b) {
        let diff = x - y;
        sum += diff * diff;
    }
    sum
}

/// The threshold `mean + std_mul · stddev` over the mean distances, as PCL computes it.
pub fn threshold(distances: &[f32], finite: usize, std_mul: f64) -> f64 {
    let (mut sum, mut sq_sum) = (0.0f64, 0.0f64);
    for &d in distances {
        sum += f64::from(d);
        sq_sum += f64::from(d * d);
    }
    let n = finite as f64;
    let mean = sum / n;
    let variance = (sq_sum - sum * sum / n) / (n - 1.0);
    mean + std_mul * variance.sqrt()
}

/// Indices of the points kept, in order.
pub fn statistical_outlier_removal(
    cloud: &Cloud,
    params: &SorParams,
) -> Result<Vec<usize>, SorError> {
    let (distances, finite) = mean_neighbour_distances(cloud, params.k)?;
    let limit = threshold(&distances, finite, params.std_mul);
    Ok((0..cloud.len()).filter(|&i| f64::from(distances[i]) <= limit).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_isolated_point_is_removed_and_a_grid_is_kept() {
        let mut cloud = Cloud::default();
        for i in 0..400 {
            cloud.push([(i % 20) as f32 * 0.01, (i / 20) as f32 * 0.01, 0.0], 0.0);
        }
        cloud.push([1.0, 1.0, 1.0], 0.0);
        let kept = statistical_outlier_removal(&cloud, &SorParams { k: 8, std_mul: 1.0 }).unwrap();
        assert!(!kept.contains(&400));
        assert!(kept.len() >= 300);
    }

    #[test]
    fn non_finite_points_are_kept_as_pcl_keeps_them_and_do_not_count_in_n() {
        let mut cloud = Cloud::default();
        for i in 0..100 {
            cloud.push([i as f32 * 0.01, 0.0, 0.0], 0.0);
        }
        cloud.push([f32::NAN, 0.0, 0.0], 0.0);
        let (distances, finite) = mean_neighbour_distances(&cloud, 4).unwrap();
        assert_eq!(finite, 100);
        assert_eq!(distances[100], 0.0);
        let kept = statistical_outlier_removal(&cloud, &SorParams { k: 4, std_mul: 1.0 }).unwrap();
        assert!(kept.contains(&100));
    }

    #[test]
    fn too_few_points_is_a_clear_error() {
        let mut cloud = Cloud::default();
        cloud.push([0.0; 3], 0.0);
        let error = statistical_outlier_removal(&cloud, &SorParams::default()).unwrap_err();
        assert_eq!(error, SorError::TooFewPoints { k: 50, finite: 1 });
        assert!(
            statistical_outlier_removal(&Cloud::default(), &SorParams { k: 0, std_mul: 1.0 })
                .is_err()
        );
    }
}
