//! Linear segments with parabolic blends (Spong): accelerate at `a_max`, cruise at `v_max`,
//! decelerate; triangular when the move is too short to reach `v_max`. Several joints move
//! together along the straight line between their end points, finishing at the same time.

/// One joint's profile from rest at `q0` to rest at `q1`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Profile {
    /// Start position.
    pub q0: f64,
    /// End position.
    pub q1: f64,
    /// Total duration, s.
    pub duration_s: f64,
    /// Blend (acceleration) time, s.
    pub blend_s: f64,
    /// Cruise velocity (signed), units/s.
    pub velocity: f64,
    /// Blend acceleration (signed), units/s².
    pub acceleration: f64,
}

/// The limits of a profile are not usable.
#[derive(Debug, Clone, thiserror::Error, PartialEq)]
#[error(
    "joint {joint}: velocity limit {velocity} and acceleration limit {acceleration} must be positive and finite"
)]
pub struct LimitError {
    /// The joint.
    pub joint: usize,
    /// Its velocity limit.
    pub velocity: f64,
    /// Its acceleration limit.
    pub acceleration: f64,
}

impl Profile {
    /// The fastest profile within `v_max` and `a_max` (Spong: t_b = v_max / a_max; triangular
    /// with t_b = √(D / a_max) when D < v_max² / a_max).
    pub fn fastest(q0: f64, q1: f64, v_max: f64, a_max: f64) -> Self {
        let distance = (q1 - q0).abs();
        let sign = if q1 >= q0 { 1.0 } else { -1.0 };
        if distance == 0.0 {
            return Self {
                q0,
                q1,
                duration_s: 0.0,
                blend_s: 0.0,
                velocity: 0.0,
                acceleration: 0.0,
            };
        }
        if distance < v_max * v_max / a_max {
            let blend = (distance / a_max).sqrt();
            Self {
                q0,
                q1,
                duration_s: 2.0 * blend,
                blend_s: blend,
                velocity: sign * a_max * blend,
                acceleration: sign * a_max,
            }
        } else {
            let blend = v_max / a_max;
            Self {
                q0,
                q1,
                duration_s: distance / v_max + blend,
                blend_s: blend,
                velocity: sign * v_max,
                acceleration: sign * a_max,
            }
        }
    }

    /// Position, velocity and acceleration at time `t` (clamped to the profile).
    pub fn sample(&self, t: f64) -> (f64, f64, f64) {
        if self.duration_s == 0.0 {
            return (self.q1, 0.0, 0.0);
        }
        let t = t.clamp(0.0, self.duration_s);
        let (tb, tf, a, v) = (self.blend_s, self.duration_s, self.acceleration, self.velocity);
        if t < tb {
            (self.q0 + 0.5 * a * t * t, a * t, a)
        } else if t <= tf - tb {
            (self.q0 + 0.5 * a * tb * tb + v * (t - tb), v, 0.0)
        } else {
            let r = tf - t;
            (self.q1 - 0.5 * a * r * r, a * r, -a)
        }
    }
}

/// Profiles for all joints from `q0` to `q1` along the straight line between them: one LSPB
/// in the path parameter s ∈ [0, 1], as fast as the tightest joint allows (velocity
/// `min_j v_j / |Δq_j|`, acceleration `min_j a_j / |Δq_j|`), so every joint starts, blends and
/// finishes together and every sample lies on the line the collision checks sampled.
pub fn synchronised(
    q0: &[f64],
    q1: &[f64],
    v_max: &[f64],
    a_max: &[f64],
) -> Result<Vec<Profile>, LimitError> {
    let (mut v_s, mut a_s) = (f64::INFINITY, f64::INFINITY);
    for j in 0..q0.len() {
        if !(v_max[j].is_finite() && v_max[j] > 0.0 && a_max[j].is_finite() && a_max[j] > 0.0) {
            return Err(LimitError { joint: j, velocity: v_max[j], acceleration: a_max[j] });
        }
        let distance = (q1[j] - q0[j]).abs();
        if distance > 0.0 {
            v_s = v_s.min(v_max[j] / distance);
            a_s = a_s.min(a_max[j] / distance);
        }
    }
    let s = if v_s.is_finite() {
        Profile::fastest(0.0, 1.0, v_s, a_s)
    } else {
        Profile::fastest(0.0, 0.0, 1.0, 1.0)
    };
    Ok((0..q0.len())
        .map(|j| {
            let d = q1[j] - q0[j];
            Profile {
                q0: q0[j],
                q1: q1[j],
                duration_s: s.duration_s,
                blend_s: s.blend_s,
                velocity: d * s.velocity,
                acceleration: d * s.acceleration,
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    const V: [f64; 4] = [0.25, 0.25, 1.5, 3.0];
    const A: [f64; 4] = [1.0, 1.0, 6.0, 12.0];

    fn check(profiles: &[Profile]) {
        let duration = profiles[0].duration_s;
        for (j, p) in profiles.iter().enumerate() {
            assert!((p.duration_s - duration).abs() < 1e-12, "joints finish together");
            let (start, v0, _) = p.sample(0.0);
            let (end, v1, _) = p.sample(duration);
            assert!((start - p.q0).abs() < 1e-12 && (end - p.q1).abs() < 1e-12, "exact end points");
            assert!(v0.abs() < 1e-12 && v1.abs() < 1e-12, "at rest at both ends");
            let steps = 20_000;
            let dt = duration / steps as f64;
            let mut last = p.sample(0.0);
            for k in 1..=steps {
                let now = p.sample(k as f64 * dt);
                assert!(
                    now.2.abs() <= A[j] + 1e-9,
                    "joint {j}: acceleration {} above {}",
                    now.2,
                    A[j]
                );
                assert!(now.1.abs() <= V[j] + 1e-9, "joint {j}: velocity {} above {}", now.1, V[j]);
                // Continuity: position and velocity change by at most their rate times dt.
                assert!((now.0 - last.0).abs() <= V[j] * dt * 1.0001 + 1e-12, "position jumps");
                assert!((now.1 - last.1).abs() <= A[j] * dt * 1.0001 + 1e-12, "velocity jumps");
                last = now;
            }
        }
    }

    #[test]
    fn a_long_move_cruises_and_all_joints_finish_together() {
        let profiles =
            synchronised(&[0.0, 0.0, 0.0, 0.0], &[0.5, -0.2, 1.2, -3.0], &V, &A).unwrap();
        assert!(profiles[0].blend_s < profiles[0].duration_s / 2.0, "trapezoid");
        check(&profiles);
    }

    #[test]
    fn every_sample_lies_on_the_straight_line() {
        let (q0, q1) = ([0.1, 0.2, 0.0, 3.0], [0.5, -0.2, 1.2, -3.0]);
        let profiles = synchronised(&q0, &q1, &V, &A).unwrap();
        let duration = profiles[0].duration_s;
        for k in 0..=100 {
            let t = duration * k as f64 / 100.0;
            let f = (profiles[0].sample(t).0 - q0[0]) / (q1[0] - q0[0]);
            for (j, p) in profiles.iter().enumerate() {
                let on_line = q0[j] + f * (q1[j] - q0[j]);
                assert!((p.sample(t).0 - on_line).abs() < 1e-12, "joint {j} leaves the line");
            }
        }
        // The tightest joint (θ2 here) uses its full velocity.
        assert!((profiles[3].velocity.abs() - V[3]).abs() < 1e-12, "{:?}", profiles[3]);
    }

    #[test]
    fn a_short_move_is_triangular() {
        let p = Profile::fastest(0.0, 0.01, 0.25, 1.0);
        assert!(
            (p.blend_s - (0.01f64).sqrt()).abs() < 1e-12
                && (p.duration_s - 2.0 * p.blend_s).abs() < 1e-12
        );
        check(&synchronised(&[0.0; 4], &[0.01, 0.0, 0.02, -0.01], &V, &A).unwrap());
    }

    #[test]
    fn bad_limits_are_refused() {
        let error = synchronised(&[0.0], &[1.0], &[0.0], &[1.0]).unwrap_err();
        assert_eq!(error.joint, 0);
    }
}
