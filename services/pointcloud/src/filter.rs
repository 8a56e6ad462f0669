//! Field limits (crop box) and voxel-grid down-sampling.

use std::collections::HashMap;

use crate::Cloud;

/// An axis-aligned box, m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CropBox {
    /// Lower corner.
    pub min: [f32; 3],
    /// Upper corner.
    pub max: [f32; 3],
}

impl CropBox {
    /// Indices of the finite points inside the box (bounds included).
    pub fn inside(&self, cloud: &Cloud) -> Vec<usize> {
        (0..cloud.len())
            .filter(|&i| {
                let p = cloud.points[i];
                (0..3).all(|d| p[d].is_finite() && p[d] >= self.min[d] && p[d] <= self.max[d])
            })
            .collect()
    }
}

/// Down-samples to one point per occupied voxel of edge `leaf` (m): the centroid of the voxel's
/// finite points and their mean intensity, as PCL's `VoxelGrid` does. Voxels are listed in the
/// order their first point appears.
pub fn voxel_grid(cloud: &Cloud, leaf: f32) -> Cloud {
    assert!(leaf > 0.0 && leaf.is_finite(), "voxel leaf size must be positive");
    let mut slots: HashMap<[i64; 3], usize> = HashMap::new();
    let mut sums: Vec<([f64; 3], f64, u32)> = Vec::new();
    for (p, &intensity) in cloud.points.iter().zip(&cloud.intensity) {
        if !p.iter().all(|c| c.is_finite()) {
            continue;
        }
        let key = [0, 1, 2].map(|d| (p[d] / leaf).floor() as i64);
        let slot = *slots.entry(key).or_insert_with(|| {
            sums.push(([0.0; 3], 0.0, 0));
            sums.len() - 1
        });
        let s = &mut sums[slot];
        for (sum, &c) in s.0.iter_mut().zip(p) {
            *sum += f64::from(c);
        }
        s.1 += f64::from(intensity);
        s.2 += 1;
    }
    let mut out = Cloud::with_capacity(sums.len());
    for (sum, intensity, n) in sums {
        let n = f64::from(n);
        out.push(
            [(sum[0] / n) as f32, (sum[1] / n) as f32, (sum[2] / n) as f32],
            (intensity / n) as f32,
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crop_keeps_the_inside_and_drops_non_finite_points() {
        let mut cloud = Cloud::default();
        cloud.push([0.0, 0.0, 0.0], 0.0);
        cloud.push([2.0, 0.0, 0.0], 0.0);
        cloud.push([f32::NAN, 0.0, 0.0], 0.0);
        let crop = CropBox { min: [-1.0; 3], max: [1.0; 3] };
        assert_eq!(crop.inside(&cloud), vec![0]);
    }

    #[test]
    fn voxel_grid_averages_each_voxel() {
        let mut cloud = Cloud::default();
        cloud.push([0.01, 0.01, 0.01], 0.0);
        cloud.push([0.03, 0.03, 0.03], 1.0);
        cloud.push([0.51, 0.0, 0.0], 0.5);
        let down = voxel_grid(&cloud, 0.1);
        assert_eq!(down.len(), 2);
        assert!((down.points[0][0] - 0.02).abs() < 1e-6 && (down.intensity[0] - 0.5).abs() < 1e-6);
    }
}
