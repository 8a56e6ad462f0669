//! The point cloud type.

/// A point cloud: positions (m) and normalised intensities, structure of arrays.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Cloud {
    /// Positions, m.
    pub points: Vec<[f32; 3]>,
    /// Intensity per point, 0..1 (≥ 1 saturated); same length as `points`.
    pub intensity: Vec<f32>,
}

impl Cloud {
    /// A cloud with room for `n` points.
    pub fn with_capacity(n: usize) -> Self {
        Self { points: Vec::with_capacity(n), intensity: Vec::with_capacity(n) }
    }

    /// Appends a point.
    pub fn push(&mut self, point: [f32; 3], intensity: f32) {
        self.points.push(point);
        self.intensity.push(intensity);
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when the cloud has no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The points at `indices`, in that order.
    pub fn select(&self, indices: &[usize]) -> Self {
        Self {
            points: indices.iter().map(|&i| self.points[i]).collect(),
            intensity: indices.iter().map(|&i| self.intensity[i]).collect(),
        }
    }

    /// Indices of the points whose three coordinates are finite.
    pub fn finite_indices(&self) -> Vec<usize> {
        (0..self.len()).filter(|&i| self.points[i].iter().all(|c| c.is_finite())).collect()
    }
}
