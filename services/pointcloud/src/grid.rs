//! Exact k-nearest-neighbour distances on an adaptive voxel grid, for scans.
//!
//! A scan is a surface: around most points, the 3 × 3 × 3 cells of a grid whose cell is about
//! the k-th neighbour distance hold a few times k points, and the nearest k among them are the
//! nearest k of the cloud as soon as the k-th distance is below the distance from the query to
//! the boundary of the cells searched. A scan's density varies by orders of magnitude (a near
//! object, a far floor), so the cell size adapts: the points are sorted by the Morton code of a
//! fine grid, every coarser cell is a contiguous run of that order, and a region is searched at
//! the coarsest level whose 27-cell neighbourhood holds few enough candidates. Points the grid
//! cannot prove (flying pixels, the edge of the sparse floor) are left to the caller's k-d tree.

/// Bits per axis of a Morton key.
const AXIS_BITS: u32 = 21;

/// Spreads the low 21 bits of `v` to every third bit.
fn spread(v: u64) -> u64 {
    let mut x = v & 0x1f_ffff;
    x = (x | x << 32) & 0x1f_0000_0000_ffff;
    x = (x | x << 16) & 0x1f_0000_ff00_00ff;
    x = (x | x << 8) & 0x100f_00f0_0f00_f00f;
    x = (x | x << 4) & 0x10c3_0c30_c30c_30c3;
    x = (x | x << 2) & 0x1249_2492_4924_9249;
    x
}

fn morton(c: [u64; 3]) -> u64 {
    spread(c[0]) << 2 | spread(c[1]) << 1 | spread(c[2])
}

/// A run of points that share a cell of some level.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Cell {
    /// Level (cell size `fine · 2^level`).
    pub(crate) level: u32,
    /// Integer coordinates at that level.
    pub(crate) coords: [u64; 3],
    /// First point (index into [`Grid::points`]).
    pub(crate) start: usize,
    /// One past the last point.
    pub(crate) end: usize,
}

/// Points in Morton order of a fine grid.
pub(crate) struct Grid {
    origin: [f64; 3],
    fine_m: f64,
    levels: u32,
    keys: Vec<u64>,
    points: Vec<[f32; 3]>,
    original: Vec<u32>,
}

impl Grid {
    /// A grid over `points` with cells from `fine_m` to `fine_m · 2^levels`; `None` when the
    /// cloud spans more fine cells per axis than a key holds (the caller then uses its k-d tree
    /// alone).
    pub(crate) fn new(points: &[[f32; 3]], fine_m: f64, levels: u32) -> Option<Self> {
        if !(fine_m.is_finite() && fine_m > 0.0) || points.is_empty() {
            return None;
        }
        let mut lo = [f64::MAX; 3];
        let mut hi = [f64::MIN; 3];
        for p in points {
            for a in 0..3 {
                lo[a] = lo[a].min(f64::from(p[a]));
                hi[a] = hi[a].max(f64::from(p[a]));
            }
        }
        // One coarsest cell of margin below the lowest point keeps every neighbour's
        // coordinates non-negative.
        let coarsest = fine_m * f64::from(1u32 << levels);
        let origin = lo.map(|l| l - coarsest);
        let span = (0..3).map(|a| (hi[a] - origin[a]) / fine_m).fold(0.0, f64::max);
        if span + 2.0 * f64::from(1u32 << levels) >= f64::from(1u32 << AXIS_BITS) {
            return None;
        }
        let mut grid = Self {
            origin,
            fine_m,
            levels,
            keys: Vec::new(),
            points: Vec::new(),
            original: Vec::new(),
        };
        let mut keyed: Vec<(u64, u32)> = points
            .iter()
            .enumerate()
            .map(|(i, p)| (morton(grid.fine_coords(p)), i as u32))
            .collect();
        keyed.sort_unstable();
        grid.keys = keyed.iter().map(|k| k.0).collect();
        grid.points = keyed.iter().map(|k| points[k.1 as usize]).collect();
        grid.original = keyed.iter().map(|k| k.1).collect();
        Some(grid)
    }

    fn fine_coords(&self, p: &[f32; 3]) -> [u64; 3] {
        [0, 1, 2].map(|a| ((f64::from(p[a]) - self.origin[a]) / self.fine_m).floor() as u64)
    }

    /// The points in Morton order.
    pub(crate) fn points(&self) -> &[[f32; 3]] {
        &self.points
    }

    /// Index, in the points the grid was built from, of each of [`Grid::points`].
    pub(crate) fn original(&self) -> &[u32] {
        &self.original
    }

    /// The occupied cells of the coarsest level, in Morton order.
    pub(crate) fn top_cells(&self) -> Vec<Cell> {
        self.split(self.levels, 0, self.keys.len())
    }

    /// The occupied cells of `level` among the points `start..end` (which must be whole cells
    /// of that level or coarser).
    fn split(&self, level: u32, start: usize, end: usize) -> Vec<Cell> {
        let shift = 3 * level;
        let mut cells = Vec::new();
        let mut at = start;
        while at < end {
            let prefix = self.keys[at] >> shift;
            let stop = at + self.keys[at..end].partition_point(|k| k >> shift == prefix);
            let fine = self.fine_coords(&self.points[at]);
            cells.push(Cell { level, coords: fine.map(|c| c >> level), start: at, end: stop });
            at = stop;
        }
        cells
    }

    /// The range of points in the cell `coords` of `level`.
    fn range(&self, level: u32, coords: [u64; 3]) -> (usize, usize) {
        let shift = 3 * level;
        let first = morton(coords) << shift;
        let last = first + (1u64 << shift);
        (self.keys.partition_point(|&k| k < first), self.keys.partition_point(|&k| k < last))
    }

    /// The point ranges of the 27 cells around `cell` (itself included), and their total.
    fn neighbourhood(&self, cell: &Cell, ranges: &mut Vec<(usize, usize)>) -> usize {
        ranges.clear();
        let mut total = 0;
        for dx in [-1i64, 0, 1] {
            for dy in [-1i64, 0, 1] {
                for dz in [-1i64, 0, 1] {
                    let c = [
                        cell.coords[0].wrapping_add_signed(dx),
                        cell.coords[1].wrapping_add_signed(dy),
                        cell.coords[2].wrapping_add_signed(dz),
                    ];
                    let (a, b) = self.range(cell.level, c);
                    if b > a {
                        total += b - a;
                        ranges.push((a, b));
                    }
                }
            }
        }
        total
    }

    /// Visits every point once with the cell it is searched in and that cell's candidates (the
    /// points of its 27-cell neighbourhood): the coarsest cell of `cells`' subtree whose
    /// neighbourhood holds at most `max_candidates` points, or the finest level.
    pub(crate) fn visit(
        &self,
        cells: &[Cell],
        max_candidates: usize,
        mut each: impl FnMut(&Cell, &[[f32; 3]]),
    ) {
        let (mut ranges, mut candidates) = (Vec::new(), Vec::new());
        let mut stack: Vec<Cell> = cells.iter().rev().copied().collect();
        while let Some(cell) = stack.pop() {
            let total = self.neighbourhood(&cell, &mut ranges);
            if total > max_candidates && cell.level > 0 {
                stack.extend(self.split(cell.level - 1, cell.start, cell.end).into_iter().rev());
                continue;
            }
            candidates.clear();
            for &(a, b) in &ranges {
                candidates.extend_from_slice(&self.points[a..b]);
            }
            each(&cell, &candidates);
        }
    }

    /// Distance from `query` (in `cell`) to the boundary of the 27-cell cube around it, a
    /// little less for the rounding of the cell coordinates: no point outside is nearer.
    pub(crate) fn guaranteed(&self, query: &[f32; 3], cell: &Cell) -> f64 {
        let size = self.fine_m * f64::from(1u32 << cell.level);
        (0..3)
            .map(|a| {
                let q = f64::from(query[a]) - self.origin[a];
                let below = q - (cell.coords[a] as f64 - 1.0) * size;
                let above = (cell.coords[a] as f64 + 2.0) * size - q;
                below.min(above)
            })
            .fold(f64::MAX, f64::min)
            - 1e-6 * size
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn squared(a: &[f32; 3], b: &[f32; 3]) -> f32 {
        (0..3).map(|k| (a[k] - b[k]) * (a[k] - b[k])).sum()
    }

    #[test]
    fn morton_keys_interleave_the_axes() {
        assert_eq!(morton([1, 0, 0]), 0b100);
        assert_eq!(morton([0, 1, 0]), 0b010);
        assert_eq!(morton([0, 0, 1]), 0b001);
        assert_eq!(morton([3, 0, 0]), 0b100_100);
        let max = (1u64 << AXIS_BITS) - 1;
        assert_eq!(morton([max, max, max]), (1u64 << 63) - 1);
    }

    #[test]
    fn every_point_is_visited_once_and_proven_neighbours_are_the_brute_force_ones() {
        // A dense patch, a sparse sheet and a few isolated points.
        let mut points: Vec<[f32; 3]> = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                points.push([i as f32 * 2e-4, j as f32 * 2e-4, 0.0]);
                let (x, y) = (0.02 + i as f32 * 2e-3, j as f32 * 2.6e-3);
                points.push([x, y, 2e-3 * (x * 300.0).sin()]);
            }
        }
        points.extend([[0.5, 0.5, 0.5], [-0.2, 0.1, 0.0]]);
        let grid = Grid::new(&points, 2.5e-4, 5).unwrap();
        let mut seen = vec![0; points.len()];
        let (mut exact, mut ranked, mut proven) = (Vec::new(), Vec::new(), 0);
        let mut levels = std::collections::BTreeSet::new();
        grid.visit(&grid.top_cells(), 200, |cell, candidates| {
            levels.insert(cell.level);
            for at in cell.start..cell.end {
                let q = grid.points()[at];
                seen[grid.original()[at] as usize] += 1;
                ranked.clear();
                ranked.extend(candidates.iter().map(|p| squared(&q, p)));
                if ranked.len() < 11 {
                    continue;
                }
                ranked.sort_unstable_by(f32::total_cmp);
                let reach = grid.guaranteed(&q, cell);
                if reach > 0.0 && f64::from(ranked[10]) <= reach * reach {
                    exact.clear();
                    exact.extend(points.iter().map(|p| squared(&q, p)));
                    exact.sort_unstable_by(f32::total_cmp);
                    assert_eq!(ranked[..11], exact[..11], "at {q:?}");
                    proven += 1;
                }
            }
        });
        assert!(seen.iter().all(|&n| n == 1), "every point exactly once");
        assert!(levels.len() >= 2, "dense and sparse regions at different levels: {levels:?}");
        assert!(proven > 2800, "{proven} of {}", points.len());
    }
}
