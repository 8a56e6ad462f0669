//! The radial-basis-function network `Ŵ θ(q, q̇, q̇_r, q̈_r)` that learns, on line, the robot's
//! unknown `M(q) q̈_r + C(q, q̇) q̇_r + g(q)` (paper eq. 13), with the update law of eq. 20 and a
//! projection that keeps every row of Ŵ inside a ball.
//!
//! Input scaling: `q` by the joint range (−1 … 1 over the limits), `q̇` and `q̇_r` by the
//! velocity limits, `q̈_r` by the acceleration limits, clamped to ±2 for the Gaussians. Centres: the origin
//! and `centres − 1` points of the 16-dimensional Halton sequence (bases 2, 3, 5, …, 53) spread
//! over [−1, 1]¹⁶, fixed and the same in every run. Activations `exp(−‖s − c‖² / (2σ²))` with
//! one width σ for all; then the 16 scaled inputs themselves (linear terms, which carry the
//! near-constant inertia of the prismatic axes times q̈_r and the viscous friction) and one
//! constant activation 1 (a bias that carries offsets such as gravity at the current pose).

use nalgebra::{DMatrix, DVector, Vector4};
use sandcell_cell::JointLimits;
use serde::{Deserialize, Serialize};

/// Inputs of the network.
pub const INPUTS: usize = 16;

/// Bound of a scaled input as a linear activation.
const LINEAR_BOUND: f64 = 100.0;

const PRIMES: [u32; INPUTS] = [2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53];

/// The network's shape and learning.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct RbfParams {
    /// Gaussian nodes (the bias node comes on top).
    pub centres: usize,
    /// Width σ of every node, in scaled input units.
    pub width: f64,
    /// Learning rates L_j (diagonal, one per joint).
    pub learning: [f64; 4],
    /// Largest norm of each row Ŵ_j [N, N, N·m, N·m per unit activation].
    pub weight_bound: [f64; 4],
}

impl Default for RbfParams {
    fn default() -> Self {
        Self {
            centres: 48,
            width: 2.0,
            learning: [4000.0, 4000.0, 40.0, 4.0],
            weight_bound: [400.0, 400.0, 40.0, 10.0],
        }
    }
}

fn halton(index: u32, base: u32) -> f64 {
    let (mut f, mut r, mut i) = (1.0, 0.0, index);
    while i > 0 {
        f /= f64::from(base);
        r += f * f64::from(i % base);
        i /= base;
    }
    r
}

/// The network and its weights.
#[derive(Debug, Clone, PartialEq)]
pub struct Rbf {
    params: RbfParams,
    centres: Vec<[f64; INPUTS]>,
    offset: [f64; INPUTS],
    scale: [f64; INPUTS],
    /// Ŵ: one row per joint, one column per activation (bias last).
    weights: DMatrix<f64>,
}

impl Rbf {
    /// A network with zero weights for a robot with `limits`.
    pub fn new(params: &RbfParams, limits: &JointLimits) -> Self {
        let mut centres = vec![[0.0; INPUTS]];
        centres.extend((1..params.centres.max(1) as u32).map(|i| {
            let mut c = [0.0; INPUTS];
            for (d, v) in c.iter_mut().enumerate() {
                *v = 2.0 * halton(i, PRIMES[d]) - 1.0;
            }
            c
        }));
        let mut offset = [0.0; INPUTS];
        let mut scale = [1.0; INPUTS];
        for j in 0..4 {
            offset[j] = 0.5 * (limits.min[j] + limits.max[j]);
            scale[j] = 2.0 / (limits.max[j] - limits.min[j]);
            scale[4 + j] = 1.0 / limits.velocity[j];
            scale[8 + j] = 1.0 / limits.velocity[j];
            scale[12 + j] = 1.0 / limits.acceleration[j];
        }
        let nodes = centres.len() + INPUTS + 1;
        Self { params: params.clone(), centres, offset, scale, weights: DMatrix::zeros(4, nodes) }
    }

    /// θ(q, q̇, q̇_r, q̈_r).
    pub fn activations(
        &self,
        q: &Vector4<f64>,
        qd: &Vector4<f64>,
        qd_r: &Vector4<f64>,
        qdd_r: &Vector4<f64>,
    ) -> DVector<f64> {
        // Scaled inputs: the linear activations (bounded only against runaway values), and
        // clamped to ±2 for the Gaussians.
        let mut linear = [0.0; INPUTS];
        for j in 0..4 {
            for (k, v) in [q[j], qd[j], qd_r[j], qdd_r[j]].into_iter().enumerate() {
                let d = 4 * k + j;
                linear[d] =
                    ((v - self.offset[d]) * self.scale[d]).clamp(-LINEAR_BOUND, LINEAR_BOUND);
            }
        }
        let s = linear.map(|v| v.clamp(-2.0, 2.0));
        let inv = 1.0 / (2.0 * self.params.width * self.params.width);
        let n = self.centres.len();
        let mut theta = DVector::zeros(n + INPUTS + 1);
        for (i, c) in self.centres.iter().enumerate() {
            let d2: f64 = s.iter().zip(c).map(|(a, b)| (a - b) * (a - b)).sum();
            theta[i] = (-d2 * inv).exp();
        }
        for (d, v) in linear.iter().enumerate() {
            theta[n + d] = *v;
        }
        theta[n + INPUTS] = 1.0;
        theta
    }

    /// Ŵ θ.
    pub fn output(&self, theta: &DVector<f64>) -> Vector4<f64> {
        let out = &self.weights * theta;
        Vector4::new(out[0], out[1], out[2], out[3])
    }

    /// One step of eq. 20, `Ŵ_jᵀ += −L_j θ z_qj · dt`, then the projection onto the bound; rows
    /// marked `frozen` keep their weights.
    pub fn update(
        &mut self,
        theta: &DVector<f64>,
        z_q: &Vector4<f64>,
        dt: f64,
        frozen: &[bool; 4],
    ) {
        for j in (0..4).filter(|j| !frozen[*j]) {
            let rate = self.params.learning[j] * z_q[j] * dt;
            let mut row = self.weights.row_mut(j);
            row -= theta.transpose() * rate;
            let norm = row.norm();
            let bound = self.params.weight_bound[j];
            if norm > bound {
                row *= bound / norm;
            }
        }
    }

    /// The weights Ŵ (4 × nodes).
    pub fn weights(&self) -> &DMatrix<f64> {
        &self.weights
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_update_moves_the_output_against_z_and_the_projection_bounds_it() {
        let limits = JointLimits::default();
        let mut net = Rbf::new(&RbfParams::default(), &limits);
        let (q, zero) = (Vector4::new(0.3, 0.0, 0.5, 1.0), Vector4::zeros());
        let theta = net.activations(&q, &zero, &zero, &zero);
        assert_eq!(theta.len(), 48 + 16 + 1);
        assert!(theta.iter().all(|a| (-100.0..=100.0).contains(a)));
        // z_q > 0 (faster than the reference): the learned torque drops.
        net.update(&theta, &Vector4::new(0.01, 0.0, 0.0, 0.0), 1e-3, &[false; 4]);
        assert!(net.output(&theta)[0] < 0.0);
        for _ in 0..100_000 {
            net.update(&theta, &Vector4::new(1.0, 0.0, 0.0, 0.0), 1e-3, &[false; 4]);
        }
        assert!(net.weights().row(0).norm() <= 400.0 + 1e-9);
    }
}
