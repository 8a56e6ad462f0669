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
//!
//! The neighbours come from a voxel grid where it can prove them exact (most points of a
//! scan, [`crate::grid`]) and from a k-d tree (kiddo) for the rest.

use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

use crate::Cloud;
use crate::grid::{Cell, Grid};

/// The grid cell for k-nearest queries of `wanted` neighbours: about the median distance of the
/// `wanted`-th neighbour over an even sample of the points.
fn cell_size(tree: &ImmutableKdTree<f32, 3>, points: &[[f32; 3]], wanted: NonZero<usize>) -> f64 {
    let stride = (points.len() / CELL_SAMPLE).max(1);
    let mut radii: Vec<f64> = points
        .iter()
        .step_by(stride)
        .filter_map(|p| {
            let found = tree.query(p).nearest_n::<SquaredEuclidean<f32>>(wanted).execute();
            found.last().map(|n| f64::from(n.distance).sqrt())
        })
        .collect();
    if radii.is_empty() {
        return 0.0;
    }
    let middle = radii.len() / 2;
    radii.select_nth_unstable_by(middle, f64::total_cmp);
    radii[middle] * CELL_OVER_MEDIAN
}

/// Factor on the previous query's squared (k + 1)-th distance below which a candidate goes to
/// the selection.
const LIMIT_SLACK: f32 = 1.3;

/// Grid cell size over the median (k + 1)-th neighbour distance of a sample of the points.
const CELL_OVER_MEDIAN: f64 = 1.6;

/// Grid levels finer than that cell (for denser regions).
const FINER_LEVELS: u32 = 4;

/// Grid levels in all: cells from 1/16 to 8 times that cell.
const LEVELS: u32 = 7;

/// A region is searched at the coarsest level whose 27 cells hold at most this many candidates
/// per neighbour wanted.
const MAX_CANDIDATES_PER_K: usize = 12;

/// Points sampled for the cell size.
const CELL_SAMPLE: usize = 2000;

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
    let fine = cell_size(&tree, &points, wanted) / f64::from(1u32 << FINER_LEVELS);
    let grid = Grid::new(&points, fine, LEVELS);
    let search = Search { tree: &tree, points: &points, grid: grid.as_ref(), wanted, k };
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).clamp(1, 16);
    // Work in cell order (neighbouring queries share their candidates), split evenly by points.
    let cells: Vec<Cell> = match &grid {
        Some(grid) => grid.top_cells(),
        None => vec![Cell { level: 0, coords: [0; 3], start: 0, end: points.len() }],
    };
    let mut parts: Vec<&[Cell]> = Vec::with_capacity(threads);
    let per_thread = points.len().div_ceil(threads);
    let (mut from, mut count) = (0, 0);
    for (i, cell) in cells.iter().enumerate() {
        count += cell.end - cell.start;
        if count >= per_thread || i + 1 == cells.len() {
            parts.push(&cells[from..=i]);
            (from, count) = (i + 1, 0);
        }
    }
    let results: Vec<Vec<(u32, f32)>> = std::thread::scope(|scope| {
        let handles: Vec<_> = parts.iter().map(|part| scope.spawn(|| search.cells(part))).collect();
        handles.into_iter().map(|h| h.join().unwrap_or_default()).collect()
    });
    let mut distances = vec![0.0f32; cloud.len()];
    for (i, d) in results.into_iter().flatten() {
        distances[finite[i as usize]] = d;
    }
    Ok((distances, finite.len()))
}

/// What the neighbour search of one filter run shares between its threads.
struct Search<'a> {
    tree: &'a ImmutableKdTree<f32, 3>,
    points: &'a [[f32; 3]],
    grid: Option<&'a Grid>,
    wanted: NonZero<usize>,
    k: NonZero<usize>,
}

impl Search<'_> {
    /// The mean neighbour distance of every point of `cells` (with its index in `points`).
    fn cells(&self, cells: &[Cell]) -> Vec<(u32, f32)> {
        let wanted = self.wanted.get();
        let mut out = Vec::with_capacity(cells.iter().map(|c| c.end - c.start).sum());
        let mut ranked = Vec::with_capacity(8 * wanted);
        let Some(grid) = self.grid else {
            for (i, query) in self.points.iter().enumerate() {
                self.by_tree(query, &mut ranked);
                out.push((i as u32, self.mean(&ranked)));
            }
            return out;
        };
        grid.visit(cells, MAX_CANDIDATES_PER_K * wanted, |cell, candidates| {
            // Only candidates within the previous query's (k + 1)-th distance, a little
            // enlarged, go to the selection; when too few do, all of them go.
            let mut limit = f32::INFINITY;
            for at in cell.start..cell.end {
                let query = grid.points()[at];
                ranked.clear();
                if limit.is_finite() {
                    ranked.extend(
                        candidates
                            .iter()
                            .map(|p| squared_distance_f32(&query, p))
                            .filter(|&d| d <= limit),
                    );
                }
                if ranked.len() < wanted {
                    ranked.clear();
                    ranked.extend(candidates.iter().map(|p| squared_distance_f32(&query, p)));
                }
                let proven = ranked.len() >= wanted && {
                    ranked.select_nth_unstable_by(wanted - 1, f32::total_cmp);
                    let reach = grid.guaranteed(&query, cell);
                    reach > 0.0 && f64::from(ranked[wanted - 1]) <= reach * reach
                };
                if proven {
                    ranked.truncate(wanted);
                    ranked.sort_unstable_by(f32::total_cmp);
                } else {
                    self.by_tree(&query, &mut ranked);
                }
                limit = ranked[wanted - 1] * LIMIT_SLACK;
                out.push((grid.original()[at], self.mean(&ranked)));
            }
        });
        out
    }

    /// The k + 1 nearest squared distances by the tree, ranked by PCL's arithmetic.
    fn by_tree(&self, query: &[f32; 3], ranked: &mut Vec<f32>) {
        let found =
            self.tree.query(query).nearest_n::<SquaredEuclidean<f32>>(self.wanted).execute();
        ranked.clear();
        ranked.extend(
            found.iter().map(|n| squared_distance_f32(query, &self.points[n.item as usize])),
        );
        ranked.sort_unstable_by(f32::total_cmp);
    }

    /// The mean of the distances after the first (the point itself), as PCL sums them.
    fn mean(&self, ranked: &[f32]) -> f32 {
        let sum: f64 = ranked.iter().skip(1).map(|&d| f64::from(d).sqrt()).sum();
        (sum / self.k.get() as f64) as f32
    }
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
