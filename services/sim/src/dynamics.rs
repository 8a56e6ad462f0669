//! The robot's rigid-body dynamics `M(q)q̈ + C(q,q̇)q̇ + g(q) = u + τ_e − τ_f`, from a Lagrangian
//! model of the four joints. The controller never sees these parameters.
//!
//! Bodies: the x carriage (moves in x), the y carriage (x and y), the θ1 stage (a body whose
//! centre of mass is offset from the θ1 axis, so gravity loads θ1), and the θ2 body (turntable,
//! gripper, holder and object) with a full inertia tensor whose product of inertia couples θ1
//! and θ2. With `s1 = sin θ1`, … the kinetic energy gives
//!
//! ```text
//! M_xx = m_x + m_y + m_1 + m_2          M_yy = m_y + m_1 + m_2
//! M_x1 = m_1 (−a_1 s1 + b_1 c1) + m_2 l_2 c1
//! M_11 = I_1 + m_1 (a_1² + b_1²) + m_2 l_2² + I_xx s2² + I_yy c2²
//! M_12 = I_xz s2                        M_22 = I_zz
//! g_1  = −g (m_1 (a_1 c1 + b_1 s1) + m_2 l_2 s1)
//! ```
//!
//! and C from the Christoffel symbols of M, so `Ṁ − 2C` is skew-symmetric.

use nalgebra::{Matrix4, Vector4};
use serde::{Deserialize, Serialize};

/// Standard gravity, m/s².
pub const GRAVITY: f64 = 9.81;

/// Dynamic parameters of the robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct RobotParams {
    /// Mass of the x carriage, kg.
    pub mass_x_kg: f64,
    /// Mass of the y carriage, kg.
    pub mass_y_kg: f64,
    /// Mass of the θ1 stage, kg.
    pub mass_stage_kg: f64,
    /// Centre of mass of the θ1 stage in its frame, along its x and z axes, m.
    pub stage_com_m: [f64; 2],
    /// Inertia of the θ1 stage about the θ1 axis through its centre of mass, kg·m².
    pub stage_inertia_kg_m2: f64,
    /// Mass of the θ2 body (turntable, gripper, holder, object), kg.
    pub mass_head_kg: f64,
    /// Distance of the θ2 body's centre of mass from the θ1 axis along the tool z axis, m.
    pub head_com_m: f64,
    /// Inertia tensor of the θ2 body about its centre of mass in its frame: [I_xx, I_yy, I_zz,
    /// I_xz], kg·m².
    pub head_inertia_kg_m2: [f64; 4],
    /// Viscous friction per joint [N·s/m, N·s/m, N·m·s/rad, N·m·s/rad].
    pub viscous: [f64; 4],
    /// Coulomb friction per joint [N, N, N·m, N·m].
    pub coulomb: [f64; 4],
    /// Velocity below which Coulomb friction is smoothed (tanh), [m/s, m/s, rad/s, rad/s].
    pub coulomb_smoothing: [f64; 4],
    /// Stiffness of the hard stops beyond the joint limits [N/m, N/m, N·m/rad, N·m/rad].
    pub stop_stiffness: [f64; 4],
    /// Damping of the hard stops [N·s/m, N·s/m, N·m·s/rad, N·m·s/rad].
    pub stop_damping: [f64; 4],
}

impl Default for RobotParams {
    fn default() -> Self {
        Self {
            mass_x_kg: 18.0,
            mass_y_kg: 12.0,
            mass_stage_kg: 4.0,
            stage_com_m: [0.03, -0.04],
            stage_inertia_kg_m2: 0.02,
            mass_head_kg: 2.5,
            head_com_m: 0.05,
            head_inertia_kg_m2: [0.006, 0.008, 0.005, 0.0008],
            viscous: [20.0, 20.0, 0.5, 0.1],
            coulomb: [8.0, 8.0, 0.4, 0.1],
            coulomb_smoothing: [1e-3, 1e-3, 1e-2, 1e-2],
            stop_stiffness: [1.0e6, 1.0e6, 1.0e3, 1.0e3],
            stop_damping: [2.0e3, 2.0e3, 5.0, 1.0],
        }
    }
}

/// A robot state: joint positions and velocities.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    /// Joint positions [m, m, rad, rad].
    pub q: Vector4<f64>,
    /// Joint velocities [m/s, m/s, rad/s, rad/s].
    pub qd: Vector4<f64>,
}

impl RobotParams {
    /// The inertia matrix M(q).
    pub fn mass_matrix(&self, q: &Vector4<f64>) -> Matrix4<f64> {
        let (s1, c1) = q[2].sin_cos();
        let (s2, c2) = q[3].sin_cos();
        let [a1, b1] = self.stage_com_m;
        let (m1, m2, l2) = (self.mass_stage_kg, self.mass_head_kg, self.head_com_m);
        let [ixx, iyy, izz, ixz] = self.head_inertia_kg_m2;
        let mut m = Matrix4::zeros();
        m[(0, 0)] = self.mass_x_kg + self.mass_y_kg + m1 + m2;
        m[(1, 1)] = self.mass_y_kg + m1 + m2;
        let mx1 = m1 * (-a1 * s1 + b1 * c1) + m2 * l2 * c1;
        m[(0, 2)] = mx1;
        m[(2, 0)] = mx1;
        m[(2, 2)] = self.stage_inertia_kg_m2
            + m1 * (a1 * a1 + b1 * b1)
            + m2 * l2 * l2
            + ixx * s2 * s2
            + iyy * c2 * c2;
        m[(2, 3)] = ixz * s2;
        m[(3, 2)] = ixz * s2;
        m[(3, 3)] = izz;
        m
    }

    /// ∂M/∂q_k for k = 0..4 (only θ1 and θ2 appear in M).
    pub fn mass_matrix_derivatives(&self, q: &Vector4<f64>) -> [Matrix4<f64>; 4] {
        let (s1, c1) = q[2].sin_cos();
        let (s2, c2) = q[3].sin_cos();
        let [a1, b1] = self.stage_com_m;
        let (m1, m2, l2) = (self.mass_stage_kg, self.mass_head_kg, self.head_com_m);
        let [ixx, iyy, _, ixz] = self.head_inertia_kg_m2;
        let mut d1 = Matrix4::zeros();
        let dmx1 = m1 * (-a1 * c1 - b1 * s1) - m2 * l2 * s1;
        d1[(0, 2)] = dmx1;
        d1[(2, 0)] = dmx1;
        let mut d2 = Matrix4::zeros();
        d2[(2, 2)] = 2.0 * (ixx - iyy) * s2 * c2;
        d2[(2, 3)] = ixz * c2;
        d2[(3, 2)] = ixz * c2;
        [Matrix4::zeros(), Matrix4::zeros(), d1, d2]
    }

    /// The Coriolis/centrifugal matrix C(q, q̇) from the Christoffel symbols of M.
    pub fn coriolis(&self, q: &Vector4<f64>, qd: &Vector4<f64>) -> Matrix4<f64> {
        let dm = self.mass_matrix_derivatives(q);
        let mut c = Matrix4::zeros();
        for k in 0..4 {
            for j in 0..4 {
                let mut sum = 0.0;
                for i in 0..4 {
                    sum += 0.5 * (dm[i][(k, j)] + dm[j][(k, i)] - dm[k][(i, j)]) * qd[i];
                }
                c[(k, j)] = sum;
            }
        }
        c
    }

    /// Ṁ(q, q̇) = Σ_i ∂M/∂q_i q̇_i.
    pub fn mass_matrix_rate(&self, q: &Vector4<f64>, qd: &Vector4<f64>) -> Matrix4<f64> {
        let dm = self.mass_matrix_derivatives(q);
        (0..4).fold(Matrix4::zeros(), |acc, i| acc + dm[i] * qd[i])
    }

    /// The gravity vector g(q) = ∂V/∂q.
    pub fn gravity(&self, q: &Vector4<f64>) -> Vector4<f64> {
        let (s1, c1) = q[2].sin_cos();
        let [a1, b1] = self.stage_com_m;
        let g1 = -GRAVITY
            * (self.mass_stage_kg * (a1 * c1 + b1 * s1) + self.mass_head_kg * self.head_com_m * s1);
        Vector4::new(0.0, 0.0, g1, 0.0)
    }

    /// Potential energy V(q) relative to θ1 = 0, J.
    pub fn potential_energy(&self, q: &Vector4<f64>) -> f64 {
        let (s1, c1) = q[2].sin_cos();
        let [a1, b1] = self.stage_com_m;
        GRAVITY
            * (self.mass_stage_kg * (-a1 * s1 + b1 * c1 - b1)
                + self.mass_head_kg * self.head_com_m * (c1 - 1.0))
    }

    /// Total energy ½ q̇ᵀMq̇ + V, J.
    pub fn energy(&self, state: &State) -> f64 {
        0.5 * state.qd.dot(&(self.mass_matrix(&state.q) * state.qd))
            + self.potential_energy(&state.q)
    }

    /// Joint friction torque (opposing motion).
    pub fn friction(&self, qd: &Vector4<f64>) -> Vector4<f64> {
        Vector4::from_fn(|j, _| {
            self.viscous[j] * qd[j] + self.coulomb[j] * (qd[j] / self.coulomb_smoothing[j]).tanh()
        })
    }

    /// Hard-stop torque beyond the joint limits.
    pub fn hard_stops(&self, state: &State, min: &[f64; 4], max: &[f64; 4]) -> Vector4<f64> {
        Vector4::from_fn(|j, _| {
            let (q, qd) = (state.q[j], state.qd[j]);
            if q < min[j] {
                self.stop_stiffness[j] * (min[j] - q) - self.stop_damping[j] * qd.min(0.0)
            } else if q > max[j] {
                -self.stop_stiffness[j] * (q - max[j]) - self.stop_damping[j] * qd.max(0.0)
            } else {
                0.0
            }
        })
    }

    /// Joint accelerations for the net generalised force `tau` (input, contact, friction and
    /// stops already summed).
    pub fn acceleration(&self, state: &State, tau: &Vector4<f64>) -> Vector4<f64> {
        let m = self.mass_matrix(&state.q);
        let rhs = tau - self.coriolis(&state.q, &state.qd) * state.qd - self.gravity(&state.q);
        // M is symmetric positive definite for physical parameters; Cholesky cannot fail then.
        m.cholesky().map(|c| c.solve(&rhs)).unwrap_or_else(Vector4::zeros)
    }
}

/// One classical Runge–Kutta step of `dt` seconds with `tau(state)` evaluated at every stage.
pub fn rk4_step(
    params: &RobotParams,
    state: &State,
    dt: f64,
    mut tau: impl FnMut(&State) -> Vector4<f64>,
) -> State {
    let mut derivative = |s: &State| {
        let force = tau(s);
        (s.qd, params.acceleration(s, &force))
    };
    let shift = |s: &State, k: &(Vector4<f64>, Vector4<f64>), h: f64| State {
        q: s.q + k.0 * h,
        qd: s.qd + k.1 * h,
    };
    let k1 = derivative(state);
    let k2 = derivative(&shift(state, &k1, dt / 2.0));
    let k3 = derivative(&shift(state, &k2, dt / 2.0));
    let k4 = derivative(&shift(state, &k3, dt));
    State {
        q: state.q + (k1.0 + 2.0 * k2.0 + 2.0 * k3.0 + k4.0) * (dt / 6.0),
        qd: state.qd + (k1.1 + 2.0 * k2.1 + 2.0 * k3.1 + k4.1) * (dt / 6.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    fn random_state(rng: &mut impl RngExt) -> State {
        State {
            q: Vector4::new(
                rng.random_range(0.0..0.6),
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.17..1.75),
                rng.random_range(-3.5..3.5),
            ),
            qd: Vector4::from_fn(|_, _| rng.random_range(-3.0..3.0)),
        }
    }

    #[test]
    fn mass_matrix_is_symmetric_positive_definite_and_mdot_minus_2c_is_skew() {
        let params = RobotParams::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..1000 {
            let s = random_state(&mut rng);
            let m = params.mass_matrix(&s.q);
            assert!((m - m.transpose()).abs().max() < 1e-15, "M not symmetric");
            let eigen = m.symmetric_eigenvalues();
            assert!(eigen.min() > 0.0, "M not positive definite: {eigen}");
            let n = params.mass_matrix_rate(&s.q, &s.qd) - 2.0 * params.coriolis(&s.q, &s.qd);
            assert!((n + n.transpose()).abs().max() < 1e-12, "Ṁ − 2C not skew-symmetric");
        }
    }

    #[test]
    fn derivatives_of_m_match_finite_differences() {
        let params = RobotParams::default();
        let q = Vector4::new(0.3, 0.1, 0.7, -1.2);
        let dm = params.mass_matrix_derivatives(&q);
        for k in 0..4 {
            let h = 1e-6;
            let mut qp = q;
            qp[k] += h;
            let mut qm = q;
            qm[k] -= h;
            let numeric = (params.mass_matrix(&qp) - params.mass_matrix(&qm)) / (2.0 * h);
            assert!((numeric - dm[k]).abs().max() < 1e-8, "∂M/∂q{k}");
            let dv = (params.potential_energy(&qp) - params.potential_energy(&qm)) / (2.0 * h);
            assert!((dv - params.gravity(&q)[k]).abs() < 1e-7, "g[{k}] = ∂V/∂q{k}");
        }
    }

    #[test]
    fn energy_is_conserved_without_friction_and_input() {
        let params = RobotParams { viscous: [0.0; 4], coulomb: [0.0; 4], ..RobotParams::default() };
        let mut state =
            State { q: Vector4::new(0.3, 0.0, 0.6, 0.0), qd: Vector4::new(0.05, -0.04, 1.0, 2.5) };
        let e0 = params.energy(&state);
        let kinetic0 = 0.5 * state.qd.dot(&(params.mass_matrix(&state.q) * state.qd));
        let dt = 1e-3 / 4.0;
        for _ in 0..40_000 {
            state = rk4_step(&params, &state, dt, |_| Vector4::zeros());
        }
        let e1 = params.energy(&state);
        // Relative to the initial kinetic energy, which is stricter than relative to the total
        // (whose potential part depends on the chosen reference height).
        assert!(((e1 - e0) / kinetic0).abs() < 1e-3, "energy drifted from {e0} J to {e1} J");
    }
}
